"tools/handoff.py: unfinished runs go to handoff/ and come back on a fresh machine; finished ones are dropped."
import json, shutil, subprocess, sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TOOL = ROOT / "tools" / "handoff.py"

def make_run(folder: Path, episodes: int, rows: int, checkpoint: bytes | None):
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"config": {"episodes": episodes}}))
    (folder / "metrics.csv").write_text("episode,return\n" + "".join(f"{i},{-i}.5\n" for i in range(rows)))
    if checkpoint is not None: (folder / "checkpoint.pt").write_bytes(checkpoint)

def tool(*args, cwd):
    r = subprocess.run([sys.executable, str(TOOL), *args, "--results", "results", "--handoff", "handoff"],
                       cwd=cwd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return r.stdout

def test_handoff_round_trip(tmp_path):
    make_run(tmp_path / "results/pusher/a/s0", episodes=4, rows=3, checkpoint=b"state of episode 2")
    make_run(tmp_path / "results/pusher/a/s1", episodes=4, rows=5, checkpoint=None)          # finished
    out = tool("save", cwd=tmp_path)
    assert "saved pusher/a/s0 (3/5 episodes)" in out and "s1" not in out
    assert (tmp_path / "handoff/pusher/a/s0/checkpoint.pt").read_bytes() == b"state of episode 2"
    assert not (tmp_path / "handoff/pusher/a/s1").exists()
    # a fresh machine: results/ holds only what was committed (no checkpoint, no partial run)
    shutil.rmtree(tmp_path / "results/pusher/a/s0")
    out = tool("save", cwd=tmp_path)                   # save before restore must not lose the only copy
    assert "kept pusher/a/s0" in out and (tmp_path / "handoff/pusher/a/s0/checkpoint.pt").exists()
    out = tool("restore", cwd=tmp_path)
    assert "restored pusher/a/s0 (3/5 episodes)" in out
    assert (tmp_path / "results/pusher/a/s0/checkpoint.pt").read_bytes() == b"state of episode 2"
    assert (tmp_path / "results/pusher/a/s0/metrics.csv").read_text().count("\n") == 4
    # the run moves on there: restoring again keeps the newer state
    (tmp_path / "results/pusher/a/s0/checkpoint.pt").write_bytes(b"state of episode 3")
    (tmp_path / "results/pusher/a/s0/metrics.csv").write_text("episode,return\n" + "0,0\n1,0\n2,0\n3,0\n")
    assert "kept pusher/a/s0" in tool("restore", cwd=tmp_path)
    assert (tmp_path / "results/pusher/a/s0/checkpoint.pt").read_bytes() == b"state of episode 3"
    # it finishes (the harness deletes the checkpoint): the next save drops the hand-off
    (tmp_path / "results/pusher/a/s0/checkpoint.pt").unlink()
    (tmp_path / "results/pusher/a/s0/metrics.csv").write_text("episode,return\n" + "".join(f"{i},0\n" for i in range(5)))
    assert "dropped pusher/a/s0: finished in results/" in tool("save", cwd=tmp_path)
    assert not (tmp_path / "handoff/pusher/a/s0").exists()
    assert "restored" not in tool("restore", cwd=tmp_path)

def test_handoff_names_a_missing_results_folder(tmp_path):
    r = subprocess.run([sys.executable, str(TOOL), "list", "--results", str(tmp_path / "nope")], capture_output=True, text=True)
    assert r.returncode == 2 and "--results" in r.stderr and "is not a folder" in r.stderr

def test_handoff_leaves_out_a_checkpoint_too_large_for_git(tmp_path):
    make_run(tmp_path / "results/pusher/sac/s0", episodes=4, rows=2, checkpoint=b"x" * (3 * 2**20))     # 3 MB
    make_run(tmp_path / "results/pusher/ksrl/s0", episodes=4, rows=2, checkpoint=b"x" * 1000)
    out = tool("save", "--max-mb", "2", cwd=tmp_path)
    assert "not saved pusher/sac/s0 (2/5 episodes): its checkpoint is 3 MB, over --max-mb 2" in out
    assert "saved pusher/ksrl/s0 (2/5 episodes)" in out
    assert not (tmp_path / "handoff/pusher/sac").exists()
    assert (tmp_path / "handoff/pusher/ksrl/s0/checkpoint.pt").exists()
    out = tool("save", cwd=tmp_path)                                                   # the default, 50 MB, takes it
    assert "not saved" not in out and "saved pusher/sac/s0 (2/5 episodes)" in out
    assert (tmp_path / "handoff/pusher/sac/s0/checkpoint.pt").stat().st_size == 3 * 2**20
    r = subprocess.run([sys.executable, str(TOOL), "save", "--max-mb", "0", "--results", "results"], cwd=tmp_path,
                       capture_output=True, text=True)
    assert r.returncode == 2 and "--max-mb must be a positive number of megabytes, got 0.0" in r.stderr
