"tools/run_times.py: the start and end of every stretch of a run, from its run.log, including one cut off mid-episode."
import importlib.util, json, subprocess, sys
from pathlib import Path

TOOL = Path(__file__).resolve().parents[1] / "tools" / "run_times.py"

def _load():
    spec = importlib.util.spec_from_file_location("run_times", TOOL)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod

def _log(folder: Path, text: str):
    folder.mkdir(parents=True)
    (folder / "run.log").write_text(text)

def test_stretches_of_a_resumed_run(tmp_path):
    # cut off at 12:39 mid-episode: the bar's line has no newline, and the resumed run's stamp is appended to it
    _log(tmp_path / "ksrl" / "s1",
         "== 2026-12-22 12:23:25 reacher ksrl (ksrl) oracle seed 1 [spec.toml:47]\n"
         "episode 16 steps:  99%|#| 149/150 [00:19<00:00, 11.09it/s]\x1b[A"
         "== 2026-12-22 12:48:54 reacher ksrl (ksrl) oracle seed 1 [spec.toml:47]\n"
         "episode 30 steps: 100%|#| 150/150\r\n== finished after 142 s\n")
    _log(tmp_path / "mpc-psrl" / "s1",
         "== 2026-12-22 12:00:00 reacher mpc-psrl (mpc-psrl) oracle seed 1 [spec.toml:47]\n== finished after 60 s\n")
    out = _load().run_times(tmp_path)
    assert out["ksrl/s1"]["starts"] == ["2026-12-22 12:23:25", "2026-12-22 12:48:54"]
    assert out["ksrl/s1"]["ends"] == [("finished", 142)]
    assert out["ksrl/s1"]["segments"] == [dict(start="2026-12-22 12:23:25", status=None, seconds=None),
                                          dict(start="2026-12-22 12:48:54", status="finished", seconds=142)]
    assert out["mpc-psrl/s1"]["segments"] == [dict(start="2026-12-22 12:00:00", status="finished", seconds=60)]

def test_command_writes_the_summary(tmp_path):
    _log(tmp_path / "ksrl" / "s2", "== 2026-12-22 10:00:00 x [s.toml:1]\n== partial after 5 s\n")
    subprocess.run([sys.executable, str(TOOL), str(tmp_path)], check=True, capture_output=True)
    saved = json.loads((tmp_path / "run_times.json").read_text())
    assert saved["ksrl/s2"]["segments"] == [dict(start="2026-12-22 10:00:00", status="partial", seconds=5)]
