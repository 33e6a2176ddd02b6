"Tests of tools/rollout_overflow.py: a sane model never overflows, an exploding one always does, a run folder is read."
import importlib.util, json, math, subprocess, sys
from pathlib import Path
import pytest, torch
from ksrl.agent import PSRLAgent, default_config
from ksrl.runs import train

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("rollout_overflow", ROOT / "tools" / "rollout_overflow.py")
ro = importlib.util.module_from_spec(spec)
spec.loader.exec_module(ro)
TINY = dict(max_steps=20, cem=dict(popsize=20, elites=4, horizon=5, iterations=2),
            model=dict(hidden=16, epochs=1, min_steps=10), thin=dict(floor_c=0.05))

def trained_agent():
    agent = PSRLAgent(default_config("cartpole", "mpc-psrl", **TINY))
    agent.run_episode()
    return agent

def test_a_sane_model_never_overflows():
    assert ro.overflow_share(trained_agent(), draws=2, starts=3, sequences=10) == 0.0

@pytest.mark.parametrize("blowup, share", [(math.inf, 1.0), (2.0, 0.0)])
def test_the_share_counts_exactly_the_overflowing_rollouts(blowup, share):
    agent = trained_agent()
    agent.model.step_sampler = lambda *a, **k: (lambda s, u: s * blowup + 1.0)   # inf: every state overflows at once
    assert ro.overflow_share(agent, draws=2, starts=3, sequences=10, horizon=5) == share

def test_half_the_rollouts_overflowing_reads_one_half():
    agent = trained_agent()
    def sampler(*a, **k):
        return lambda s, u: torch.where(u[:, :1] > 0, s * math.inf, s)   # the sequences whose first action is > 0
    agent.model.step_sampler = sampler
    got = ro.overflow_share(agent, draws=4, starts=5, sequences=400, horizon=1)
    assert abs(got - 0.5) < 0.03, got

def test_the_command_reads_a_run_folder(tmp_path):
    train("cartpole", "mpc-psrl", episodes=1, out=tmp_path / "run", progress=False, **TINY)
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "rollout_overflow.py"), str(tmp_path / "run")],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert "after episode 1, dictionary 40 of 40: 0.0% of random-action rollouts overflow" in r.stdout, r.stdout

def test_the_small_copy_reads_like_the_run_and_is_no_checkpoint(tmp_path):
    train("cartpole", "ksrl", episodes=2, out=tmp_path / "run", progress=False, **TINY)
    ro.keep(tmp_path / "run", tmp_path / "copy")
    assert sorted(p.name for p in (tmp_path / "copy").iterdir()) == ["config.json", "metrics.csv", "snapshot.pt"]
    a, b = ro.load(tmp_path / "run"), ro.load(tmp_path / "copy")
    assert len(b.data["S"]) == 20 and json.dumps(a.rows) == json.dumps(b.rows)   # NaN != NaN: compare as text
    few = dict(draws=2, starts=3, sequences=10)
    assert ro.overflow_share(a, **few) == ro.overflow_share(b, **few)
    with pytest.raises(FileExistsError): ro.keep(tmp_path / "run", tmp_path / "copy")

def test_the_slope_is_the_jacobian_norm_by_finite_differences():
    agent = trained_agent()
    f = ro.mean_step(agent)
    with torch.no_grad():
        s, a = torch.as_tensor(agent.data["S"][3], dtype=torch.float64), torch.as_tensor(agent.data["A"][3])
        m = agent.model
        mu = lambda x: (x + m.predict_next(x[None].float(), a[None].float())[0][0] - x.float().double())   # s' of the mean
        assert torch.allclose(f(s.float(), a.float()).double(), mu(s), atol=1e-4)          # the map is the posterior mean
        h = 1e-3
        J = torch.stack([(mu(s + h * e) - mu(s - h * e)) / (2 * h) for e in torch.eye(len(s), dtype=torch.float64)], 1)
    auto = torch.autograd.functional.jacobian(lambda x: f(x, a.float()), s.float())
    assert torch.allclose(auto.double(), J, atol=2e-2), (auto, J)
    one = ro.step_slope(agent, points=1)                                  # the first state of the last episode
    J0 = torch.autograd.functional.jacobian(lambda x: f(x, torch.as_tensor(agent.data["A"][0], dtype=torch.float32)),
                                            torch.as_tensor(agent.data["S"][0], dtype=torch.float32))
    assert math.isclose(one, float(torch.linalg.matrix_norm(J0, 2)), rel_tol=1e-6)

def test_weight_norms_and_a_linear_blowup(tmp_path):
    agent = trained_agent()
    assert ro.weight_norms(agent) == [float(p.detach().norm()) for p in agent.model.net.parameters() if p.ndim == 2]
    before = ro.step_slope(agent, points=5)
    with torch.no_grad():
        agent.model.blr.mean[:-1] *= 10                                   # every output weight x10: Δs's slope x10
    assert ro.step_slope(agent, points=5) > 3 * before
    train("cartpole", "mpc-psrl", episodes=1, out=tmp_path / "run", progress=False, **TINY)
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "rollout_overflow.py"), "--slopes", str(tmp_path / "run")],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0 and "after episode 1, weight norms " in r.stdout and "at 2x the state" in r.stdout, r
