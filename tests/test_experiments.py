"Tests of ksrl.experiments: specs expand and fail early with their line; the old scripts' specs find their runs; a two-job spec runs on a local Ray."
import json, subprocess, sys, textwrap, time
from pathlib import Path
import pytest
from ksrl.runs import read_metrics
from ksrl.experiments import SpecError, load_spec, plan_sweep, sweep_spec, job_config, LOG

ROOT = Path(__file__).resolve().parents[1]
SPECS = sorted((ROOT / "specs").glob("*.toml"))
OLD_SCRIPTS = ["fixes", "conditional_more", "all_data_networks", "extra_seeds", "paper_cem_learned", "planning_reward",
               "reward_clip", "reward_prior", "corrected",
               "floor", "floor-conditional", "agents", "ablations", "paper_cem_pendulum"]   # these five: the old sweeps
TINY = """\
    [set]
    max_steps = 20
    cem = {popsize = 20, elites = 4, horizon = 5, iterations = 2}
    model = {hidden = 16, epochs = 1, min_steps = 10}
    thin = {floor_c = 0.05}
    """

def write(tmp_path, text):
    p = tmp_path / "spec.toml"
    p.write_text(textwrap.dedent(text))
    return p

def committed_runs():
    "Run folders (holding metrics.csv) tracked by git under results/."
    out = subprocess.run(["git", "ls-files", "results"], cwd=ROOT, capture_output=True, text=True).stdout.split()
    return {ROOT / Path(f).parent for f in out if f.endswith("metrics.csv")}

def test_every_old_script_has_a_spec():
    assert {p.stem for p in SPECS} >= set(OLD_SCRIPTS)

@pytest.mark.parametrize("name", OLD_SCRIPTS)
def test_old_script_spec_lists_its_committed_runs_as_finished(name):
    "Each spec's dry run: every committed run under its folders is a job, finished, made with the spec's settings."
    spec, jobs = load_spec(ROOT / "specs" / f"{name}.toml", base=ROOT)
    plan = {r["job"].folder: r for r in plan_sweep(jobs)}
    assert not [str(f) for f, r in plan.items() if r["differs"]], "a folder holds a run of other settings"
    committed = committed_runs()
    mine = {f for f in committed if f in plan}
    assert mine or name in ("corrected", "reward_prior") or pytest.fail(f"{name}: no committed run is one of its jobs")
    for f in mine:
        state = plan[f]["state"]
        assert state == "finished" or (name in ("corrected", "floor-conditional") and state == "partial"), f"{f}: {state}"

def test_the_specs_cover_the_committed_runs_of_the_scripts():
    "Every committed run under results/ belongs to some spec (the old scripts and the old hard-coded sweeps are specs now)."
    folders = {j.folder for p in SPECS for j in load_spec(p, base=ROOT)[1]}
    diagnostics = ROOT / "results" / "diagnostics"     # model snapshots (tools/rollout_overflow.py --keep), not runs
    missing = sorted(str(f.relative_to(ROOT)) for f in committed_runs() - folders if not f.is_relative_to(diagnostics))
    assert not missing, f"committed runs that no spec describes: {missing}"

def test_unknown_names_and_wrong_types_fail_before_any_job_with_their_line(tmp_path):
    base = 'root = "r"\n[[grid]]\ntasks = ["cartpole"]\nalgos = ["ksrl"]\nseeds = [0]\n'
    for text, line, what in [(base.replace('"cartpole"', '"mountaincar"'), 3, "unknown task 'mountaincar'"),
                             (base.replace('"ksrl"', '"ppo"'), 4, "unknown algo 'ppo'"),
                             (base + 'set = {"thin.flor_c" = 1}\n', 6, "unknown setting `flor_c`"),
                             (base + "[grid.set]\nmodel.hidden = 2.5\n", 7, "`hidden` must be of type int")]:
        with pytest.raises(SpecError) as e: sweep_spec(write(tmp_path, text), base=tmp_path, progress=False)
        assert f"spec.toml:{line}:" in str(e.value) and what in str(e.value), str(e.value)
        assert not (tmp_path / "r").exists()           # nothing ran, no folder made

def test_two_job_spec_runs_on_a_local_ray(tmp_path):
    "Two tiny jobs through a local Ray (about 16 s with Ray's start on a quiet 2-core machine; timed, not asserted: shared machines vary)."
    spec = write(tmp_path, 'root = "runs"\n' + TINY + '[[grid]]\ntasks = ["cartpole"]\nalgos = ["mpc-psrl", "ksrl"]\nseeds = [0]\nepisodes = 2\n')
    t0 = time.time()
    res = sweep_spec(spec, base=tmp_path, workers=2, progress=False)
    took = time.time() - t0
    assert len(res["finished"]) == 2 and not res["failed"], res
    print(f"two tiny jobs through a local Ray: {took:.0f} s")
    for r in res["finished"]:
        assert len(read_metrics(r["folder"])) == 3 and not (Path(r["folder"]) / "checkpoint.pt").exists()
        assert (Path(r["folder"]) / LOG).read_text().count("== finished") == 1
    again = sweep_spec(spec, base=tmp_path, workers=2, progress=False)
    assert len(again["skipped"]) == 2 and not again["finished"]

def test_cli_dry_run_and_bad_spec(tmp_path):
    spec = write(tmp_path, 'root = "runs"\n' + TINY + '[[grid]]\ntasks = ["pendulum"]\nalgos = ["random"]\nseeds = [0, 1]\n')
    r = subprocess.run([sys.executable, "-m", "ksrl.cli", "sweep", str(spec), "--dry-run"], cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode == 0 and "2 jobs: 0 finished, 0 partial, 2 new" in r.stdout, r.stdout + r.stderr
    spec.write_text(spec.read_text().replace('"random"', '"randm"'))
    r = subprocess.run([sys.executable, "-m", "ksrl.cli", "sweep", str(spec), "--dry-run"], cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode == 2 and "spec.toml:9: grid block 1: `algos`: unknown algo 'randm'" in r.stderr, r.stderr
    h = subprocess.run([sys.executable, "-m", "ksrl.cli", "sweep", "--help"], capture_output=True, text=True).stdout
    assert "[[grid]]" in h and "--address" in h and "Ray" in h

# Every finished run keeps metrics.csv, config.json and small summaries; the checkpoints once committed are gone from the
# tree (git history keeps them), and whatever 06 read from them comes from saved summaries.
PENDING_CHECKPOINTS: set = set()

def test_finished_runs_under_results_hold_no_committed_checkpoint():
    tracked = subprocess.run(["git", "ls-files", "results"], cwd=ROOT, capture_output=True, text=True).stdout.split()
    bad = []
    for f in tracked:
        if not f.endswith("checkpoint.pt") or not (ROOT / f).exists(): continue
        run = ROOT / Path(f).parent
        cfg = json.loads((run / "config.json").read_text())["config"]
        if (run / "metrics.csv").exists() and len(read_metrics(run)) >= cfg["episodes"] + 1: bad.append(str(Path(f).parent))
    assert not set(bad) - PENDING_CHECKPOINTS, f"finished runs with a committed checkpoint: {sorted(set(bad) - PENDING_CHECKPOINTS)}"

def test_the_harness_deletes_a_finished_runs_checkpoint_and_keeps_an_unfinished_one(tmp_path):
    from ksrl.experiments import finish_run
    from ksrl.runs import train
    tiny = dict(max_steps=10, cem=dict(popsize=20, elites=4, horizon=5, iterations=2), model=dict(hidden=16, epochs=1, min_steps=10))
    train("cartpole", "random", episodes=1, out=tmp_path, progress=False, **tiny)
    assert (tmp_path / "checkpoint.pt").exists()
    assert not finish_run(tmp_path, 3) and (tmp_path / "checkpoint.pt").exists()     # 2 of 3 episodes: kept
    assert finish_run(tmp_path, 2) and not (tmp_path / "checkpoint.pt").exists()     # finished: deleted
    assert (tmp_path / "metrics.csv").exists() and (tmp_path / "config.json").exists()

def test_a_partial_run_is_resumed_not_restarted(tmp_path):
    "A run stopped after its first planned episode (checkpoint kept) is continued by the sweep: its first rows stay as they were."
    from ksrl.runs import train
    spec = write(tmp_path, 'root = "runs"\n' + TINY + '[[grid]]\ntasks = ["cartpole"]\nalgos = ["ksrl"]\nseeds = [0]\nepisodes = 2\n')
    _, (job,) = load_spec(spec, base=tmp_path)
    kw = job.kwargs()
    kw["episodes"] = 1
    train(out=job.folder, progress=False, **kw)                       # 2 of the spec's 3 episodes
    first = (job.folder / "metrics.csv").read_text().splitlines()[:3]
    assert [r["state"] for r in plan_sweep([job])] == ["partial"]
    res = sweep_spec(spec, base=tmp_path, workers=1, progress=False)
    assert len(res["finished"]) == 1, res
    assert (job.folder / "metrics.csv").read_text().splitlines()[:3] == first and len(read_metrics(job.folder)) == 3
    meta = json.loads((job.folder / "config.json").read_text())
    assert meta["resumed"][0]["from_episode"] == 2 and not (job.folder / "checkpoint.pt").exists()

def test_ray_not_starting_is_one_message_not_a_traceback(tmp_path):
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    spec = write(tmp_path, 'root = "runs"\n' + TINY + '[[grid]]\ntasks = ["cartpole"]\nalgos = ["random"]\nseeds = [0]\nepisodes = 1\n')
    r = subprocess.run([sys.executable, "-m", "ksrl.cli", "sweep", str(spec), "--address", f"127.0.0.1:{port}"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("ksrl: error: Ray did not start (joining the cluster at")
    assert not (tmp_path / "runs").exists()                  # no job started, no folder made
