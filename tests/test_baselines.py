"Tests of ksrl.baselines: SAC and DDPG run two short episodes on every task, write the agents' columns, resume exactly; the harness dispatches them."
import json, math, textwrap
from pathlib import Path
import pytest
from ksrl.runs import METRICS, read_metrics
from ksrl.baselines import BASELINES, baseline_config, train_baseline
from ksrl.experiments import SpecError, load_spec, sweep_spec

TINY = dict(episodes=2, max_steps=10, learning_starts=5)

@pytest.mark.parametrize("env", ["cartpole", "pendulum", "reacher", "pusher"])
@pytest.mark.parametrize("algo", BASELINES)
def test_two_short_episodes_on_every_task(env, algo, tmp_path):
    rows = train_baseline(env, algo, out=tmp_path, progress=False, seed=1, **TINY)
    assert [r["episode"] for r in rows] == [0, 1, 2] and [r["steps"] for r in rows] == [10, 10, 10]
    assert all(math.isfinite(r["return"]) for r in rows)
    header = (tmp_path / "metrics.csv").read_text().splitlines()[0].split(",")
    assert header == METRICS
    saved = read_metrics(tmp_path)
    assert [r["transitions"] for r in saved] == [10, 20, 30] and all(math.isnan(r["post_var"]) for r in saved)
    meta = json.loads((tmp_path / "config.json").read_text())
    assert meta["config"]["env"] == env and meta["sb3"]["buffer_size"] == 30 and "code_hash" in meta

def test_seeded_runs_repeat_and_seeds_differ():
    a = train_baseline("pendulum", "sac", progress=False, seed=0, **TINY)
    b = train_baseline("pendulum", "sac", progress=False, seed=0, **TINY)
    c = train_baseline("pendulum", "sac", progress=False, seed=1, **TINY)
    assert [r["return"] for r in a] == [r["return"] for r in b] != [r["return"] for r in c]

def test_resume_after_an_interruption_and_a_finished_run_is_left_alone(tmp_path):
    straight = train_baseline("pendulum", "ddpg", progress=False, **TINY)
    def stop(rows):
        if len(rows) == 2: raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt): train_baseline("pendulum", "ddpg", out=tmp_path, progress=False, callback=stop, **TINY)
    assert len(read_metrics(tmp_path)) == 2
    resumed = train_baseline("pendulum", "ddpg", out=tmp_path, resume=True, progress=False, **TINY)
    assert [r["return"] for r in resumed] == [r["return"] for r in straight]
    (tmp_path / "checkpoint.pt").unlink()            # a finished run whose checkpoint was removed: nothing to do
    before = (tmp_path / "metrics.csv").read_text()
    assert len(train_baseline("pendulum", "ddpg", out=tmp_path, resume=True, progress=False, **TINY)) == 3
    assert (tmp_path / "metrics.csv").read_text() == before
    with pytest.raises(ValueError, match="other settings"):
        train_baseline("pendulum", "ddpg", out=tmp_path, resume=True, progress=False, **{**TINY, "seed": 4})

def test_bad_settings_are_named():
    with pytest.raises(ValueError, match="unknown setting `thin`"): baseline_config("cartpole", "sac", thin={"alpha": 0})
    with pytest.raises(ValueError, match="`action_noise`"): baseline_config("cartpole", "ddpg", action_noise=3)

def test_specs_dispatch_sac_and_ddpg(tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text(textwrap.dedent("""\
        root = "runs"
        [[grid]]
        tasks = ["cartpole"]
        algos = ["sac", "ddpg"]
        seeds = [0]
        episodes = 1
        set = {max_steps = 10, learning_starts = 5}
        """))
    res = sweep_spec(spec, base=tmp_path, workers=2, progress=False)
    assert len(res["finished"]) == 2 and not res["failed"], res
    for algo in ("sac", "ddpg"):
        run = tmp_path / "runs" / "cartpole" / algo / "s0"
        assert len(read_metrics(run)) == 2 and not (run / "checkpoint.pt").exists()
    spec.write_text(spec.read_text().replace("learning_starts", "cem.popsize"))
    with pytest.raises(SpecError, match=r"spec.toml:7: .*unknown setting `cem`"): load_spec(spec, base=tmp_path)
    spec.write_text(spec.read_text().replace('seeds = [0]', 'seeds = [0]\nrewards = ["learned"]'))
    with pytest.raises(SpecError, match="learns from the env's reward"): load_spec(spec, base=tmp_path)
