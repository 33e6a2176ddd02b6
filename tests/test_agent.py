"Tests of ksrl.agent: every algorithm and environment runs with tiny budgets; resume after a real interruption; bad input."
import json, math, os, signal, subprocess, sys, time
from pathlib import Path
import numpy as np, pytest, torch
from ksrl.agent import ALGOS, AgentConfig, ThinConfig, default_config, size_floor, stein_matrix, points_and_scores, u_statistic
from ksrl.runs import train, read_metrics
from ksrl.models import DynamicsModel, ModelConfig, RewardModel
from ksrl.envs import random_transitions

TINY = dict(max_steps=20, cem=dict(popsize=20, elites=4, horizon=5, iterations=2), model=dict(hidden=16, epochs=1, min_steps=10),
            reward_model=dict(hidden=16, epochs=1, min_steps=10), thin=dict(floor_c=0.05))
TIMING = {"plan_s", "train_s", "thin_s", "wall_s", "metric_s"}

def strip(rows): return json.dumps([{k: v for k, v in r.items() if k not in TIMING} for r in rows])

@pytest.mark.parametrize("env", ["cartpole", "pendulum", "reacher", "pusher"])
@pytest.mark.parametrize("algo", ["mpc-psrl", "ksrl"])
def test_every_env_and_algo_runs(env, algo, tmp_path):
    rows = train(env, algo, episodes=2, out=tmp_path / "run", progress=False, **{**TINY, "max_steps": 8})
    assert [r["episode"] for r in rows] == [0, 1, 2]
    assert len(read_metrics(tmp_path / "run")) == 3 and (tmp_path / "run" / "config.json").exists()
    cfg = json.loads((tmp_path / "run" / "config.json").read_text())
    assert cfg["config"]["env"] == env and "commit" in cfg
    if algo == "mpc-psrl": assert [r["dictionary_size"] for r in rows] == [8, 16, 24]
    else: assert all(min(r["floor"], r["transitions"]) <= r["dictionary_size"] <= r["transitions"] for r in rows)

@pytest.mark.parametrize("algo", ["random", "fifo"])
def test_same_size_ablations_follow_the_floor(algo):
    rows = train("cartpole", algo, episodes=3, progress=False, **TINY)
    assert [r["dictionary_size"] for r in rows[1:]] == [min(r["floor"], r["transitions"]) for r in rows[1:]]

@pytest.mark.parametrize("reward_data,reward_in_h", [("dictionary", False), ("all", False), ("dictionary", True)])
def test_learned_reward_runs(reward_data, reward_in_h):
    tiny = {**TINY, "thin": {**TINY["thin"], "reward_in_h": reward_in_h}}
    rows = train("cartpole", "ksrl", episodes=2, oracle_reward=False, reward_data=reward_data, progress=False, **tiny)
    assert len(rows) == 3 and all(math.isfinite(r["return"]) for r in rows)

def test_resume_after_a_real_interruption_gives_the_same_rows(tmp_path):
    code = ("import sys, json; from ksrl.runs import train; "
            f"train('cartpole', 'ksrl', episodes=8, out=sys.argv[1], resume=sys.argv[2] == '1', progress=False, **json.loads(sys.argv[3]))")
    args = [sys.executable, "-c", code]
    straight = tmp_path / "straight"; cut = tmp_path / "cut"
    subprocess.run(args + [str(straight), "0", json.dumps(TINY)], check=True)
    p = subprocess.Popen(args + [str(cut), "0", json.dumps(TINY)])
    t0 = time.time()
    while time.time() - t0 < 120:
        if (cut / "metrics.csv").exists() and len(read_metrics(cut)) >= 3: break
        time.sleep(0.02)
    p.send_signal(signal.SIGKILL); p.wait()
    n_cut = len(read_metrics(cut))
    subprocess.run(args + [str(cut), "1", json.dumps(TINY)], check=True)
    assert strip(read_metrics(cut)) == strip(read_metrics(straight))
    assert [r["episode"] for r in read_metrics(cut)] == list(range(9))
    assert n_cut < 9 or pytest.skip("the run finished before it could be interrupted")

def test_existing_folder_needs_resume_or_force_and_loses_nothing(tmp_path):
    train("cartpole", "ksrl", episodes=1, out=tmp_path, progress=False, **TINY)
    before = (tmp_path / "metrics.csv").read_text()
    with pytest.raises(ValueError, match="already holds files"): train("cartpole", "ksrl", episodes=1, out=tmp_path, progress=False, **TINY)
    with pytest.raises(ValueError, match="another config"):
        train("cartpole", "mpc-psrl", episodes=2, out=tmp_path, resume=True, progress=False, **TINY)
    with pytest.raises(ValueError, match="not both"): train("cartpole", "ksrl", out=tmp_path, resume=True, force=True, **TINY)
    assert (tmp_path / "metrics.csv").read_text() == before
    meta = json.loads((tmp_path / "config.json").read_text())
    (tmp_path / "config.json").write_text(json.dumps(meta))         # a run saved before a field existed, say: other bytes
    saved = (tmp_path / "config.json").read_bytes()
    train("cartpole", "ksrl", episodes=1, out=tmp_path, resume=True, progress=False, **TINY)   # finished: nothing to do
    assert (tmp_path / "config.json").read_bytes() == saved                                     # and nothing rewritten
    rows = train("cartpole", "ksrl", episodes=2, out=tmp_path, resume=True, progress=False, **TINY)   # episodes may grow
    assert len(rows) == 3 and (tmp_path / "metrics.csv").read_text().startswith(before.splitlines()[0])
    after = json.loads((tmp_path / "config.json").read_text())
    assert after["commit"] == meta["commit"] and after["written"] == meta["written"] and after["config"]["episodes"] == 2
    assert [r["from_episode"] for r in after["resumed"]] == [2]                                 # the resume is recorded

@pytest.mark.parametrize("kw,exc,match", [
    (dict(env="mountaincar"), ValueError, "`env`"), (dict(algo="sac"), ValueError, "`algo`"),
    (dict(episodes=0), ValueError, "`episodes`"), (dict(episodes=1.5), TypeError, "`episodes`"),
    (dict(thin=dict(alpha=2.0)), ValueError, "`alpha`"), (dict(thin=dict(bogus=1)), ValueError, "unknown setting `bogus`"),
    (dict(cem=dict(popsize="many")), TypeError, "`popsize`"), (dict(oracle_reward=1), TypeError, "`oracle_reward`"),
    (dict(reward_target="shaped"), ValueError, "`reward_target`"),
    (dict(reward_clip=1), TypeError, "`reward_clip`"),
    (dict(device="gpu0"), ValueError, "`device`"), (dict(reward_data="some"), ValueError, "`reward_data`"),
    (dict(thin=dict(reward_in_h=True)), ValueError, "needs a learned reward"), (dict(thin=dict(reward_in_h=1)), TypeError, "`reward_in_h`")])
def test_bad_config_is_refused_before_any_work(kw, exc, match, tmp_path):
    kw = {"env": "cartpole", "algo": "ksrl", **kw}
    with pytest.raises(exc, match=match): train(out=tmp_path / "x", progress=False, **kw)
    assert not (tmp_path / "x").exists()

def test_cli_usage_errors(tmp_path):
    run = lambda *a: subprocess.run([sys.executable, "-m", "ksrl.cli", *a], capture_output=True, text=True, env={**os.environ, "IN_TEST": ""})
    r = run("train", "--env", "cartpole", "--algo", "ksrl", "--out", str(tmp_path), "--set", "thin.alpha=3")
    assert r.returncode == 2 and "`alpha`" in r.stderr
    r = run("train", "--env", "nope", "--algo", "ksrl", "--out", str(tmp_path))
    assert r.returncode == 2 and "invalid choice" in r.stderr

def test_size_floor_units():
    tc = ThinConfig(alpha=0.5, floor_c=1.0)
    assert size_floor(tc, 3, 600) == math.ceil(math.sqrt(600 ** 1.5 * math.log(600)) * (1 - 1e-12))
    te = ThinConfig(alpha=0.5, floor_c=1.0, floor_unit="episodes")
    assert size_floor(te, 3, 600) == math.ceil(math.sqrt(3 ** 1.5 * math.log(3)))

def test_conditional_score_is_unbiased_joint_is_not():
    S, A, S2, _ = random_transitions("pendulum", 300, seed=0)
    m = DynamicsModel(3, 1, ModelConfig(hidden=32, epochs=5), seed=0).fit_transitions(S, A, S2, torch.Generator().manual_seed(0))
    S, A = S[:150], A[:150]
    mu, var = m.predict_next(S, A)
    g, vals = torch.Generator().manual_seed(1), {"conditional": [], "joint": []}
    for _ in range(12):
        S2s = (mu + var.sqrt() * torch.randn(mu.shape, generator=g, dtype=mu.dtype)).numpy()
        for k in vals: vals[k].append(u_statistic(stein_matrix(*points_and_scores(m, S, A, S2s, k), 3, ThinConfig(score=k))))
    c, j = np.array(vals["conditional"]), np.array(vals["joint"])
    assert abs(c.mean()) < 3 * c.std(ddof=1) / np.sqrt(12) + 1e-3
    assert j.mean() > 3 * j.std(ddof=1) / np.sqrt(12)

def _reward_setup(n=80):
    S, A, S2, R = random_transitions("pendulum", 300, seed=0)
    m = DynamicsModel(3, 1, ModelConfig(hidden=16, epochs=3), seed=0).fit_transitions(S, A, S2, torch.Generator().manual_seed(0))
    rm = RewardModel(3, 1, ModelConfig(hidden=16, epochs=3), seed=1).fit_rewards(S, A, S2, R, torch.Generator().manual_seed(0))
    return m, rm, S[:n], A[:n], S2[:n], R[:n]

def test_joint_score_with_reward_is_the_gradient_of_the_joint_log_density():
    "Finite differences of log p(e | s, a) + log p(e_r | s, a, s'(s, a, e)) in every coordinate of h = (s, a, e, e_r)."
    m, rm, S, A, S2, R = _reward_setup(6)
    H, sc = points_and_scores(m, S, A, S2, "joint", (rm, R))
    mu0, var0 = m.predict_next(S, A); sig = var0.mean(0).sqrt().numpy()
    mr0, vr0 = rm.predict(np.hstack([S, A, S2])); sr = vr0.mean(0).sqrt().numpy()
    def logp(h):   # the density of h's last 3 + 1 coordinates given its first 4, from the models' own predict
        s, a, e, er = h[:, :3], h[:, 3:4], h[:, 4:7], h[:, 7:]
        mu, var = (t.numpy() for t in m.predict_next(s, a)); s2 = mu + sig * e
        mr, vr = (t.numpy() for t in rm.predict(np.hstack([s, a, s2])))
        return (-0.5 * ((sig * e) ** 2 / var + np.log(var))).sum(1) + (-0.5 * ((sr * er) ** 2 / vr + np.log(vr))).sum(1)
    fd = np.zeros_like(H)
    for j in range(H.shape[1]):
        d = np.zeros(H.shape[1]); d[j] = 1e-4
        fd[:, j] = (logp(H + d) - logp(H - d)) / 2e-4
    assert np.allclose(sc, fd, rtol=2e-3, atol=2e-3 * np.abs(fd).max())   # float32 networks: finite differences at 1e-4

def test_conditional_score_with_reward_is_unbiased():
    m, rm, S, A, S2, _ = _reward_setup(120)
    mu, var = m.predict_next(S, A)
    g, vals = torch.Generator().manual_seed(1), []
    for _ in range(12):
        S2s = (mu + var.sqrt() * torch.randn(mu.shape, generator=g, dtype=mu.dtype)).numpy()
        mr, vr = rm.predict(np.hstack([S, A, S2s]))
        Rs = (mr + vr.sqrt() * torch.randn(mr.shape, generator=g, dtype=mr.dtype)).numpy()
        vals.append(u_statistic(stein_matrix(*points_and_scores(m, S, A, S2s, "conditional", (rm, Rs)), 4, ThinConfig(score="conditional"))))
    c = np.array(vals)
    assert abs(c.mean()) < 3 * c.std(ddof=1) / np.sqrt(12) + 1e-3

def test_learned_reward_probe_runs_and_resumes(tmp_path):
    from ksrl.report import learned_reward_probe
    run = tmp_path / "run"
    train("cartpole", "mpc-psrl", episodes=2, oracle_reward=False, out=run, progress=False, **TINY)
    out = tmp_path / "probe.json"
    rows = learned_reward_probe(run, 6, out=out, seeds=(0,), steps=5)
    assert [r["condition"] for r in rows] == ["dynamics all, reward all", "dynamics KSD, reward all", "dynamics all, reward KSD",
                                              "dynamics random, reward all", "dynamics KSD, reward KSD"]
    assert all(math.isfinite(r["return"]) for r in rows) and rows[0]["dynamics_points"] == rows[0]["reward_points"] == 60
    assert 6 <= rows[1]["dynamics_points"] < 60 and rows[1]["reward_points"] == 60
    before = out.read_text()
    assert learned_reward_probe(run, 6, out=out, seeds=(0,), steps=5) == rows and out.read_text() == before   # nothing recomputed
    train("cartpole", "mpc-psrl", episodes=1, out=tmp_path / "oracle", progress=False, **TINY)
    with pytest.raises(ValueError, match="learned reward"): learned_reward_probe(tmp_path / "oracle", 6, seeds=(0,), steps=5)

def test_learned_reward_fits_the_planners_reward_or_the_envs():
    from ksrl.agent import PSRLAgent, default_config
    from ksrl.envs import reward_fn
    for env, target in [("cartpole", "planning"), ("cartpole", "env"), ("pendulum", "planning")]:
        ag = PSRLAgent(default_config(env, "ksrl", oracle_reward=False, reward_target=target, max_steps=30))
        ep, _ = ag.rollout(0); ag.append(ep)
        D, got = ag.data, ag.reward_signal(slice(None))
        if env == "cartpole" and target == "planning":   # cos(theta) - 0.01 x^2 on each observed transition, not the 0/1 reward
            want = reward_fn(env, planning=True)(*(torch.from_numpy(D[k]) for k in ("S", "A", "S2"))).numpy().reshape(-1, 1)
            assert not np.array_equal(got, D["R"])
        else: want = D["R"]                               # elsewhere the planner's reward is the env's
        np.testing.assert_allclose(got, want, rtol=1e-12)
        assert got.shape == (len(D["S"]), 1)


def test_reward_clip_bounds_the_sampled_reward_by_the_rewards_seen():
    "reward_clip=True: the planner's sampled reward lies in [min, max] of the rewards observed; the same draw unclipped leaves it."
    from ksrl.agent import PSRLAgent, default_config
    outs = {}
    for clip in (False, True):
        ag = PSRLAgent(default_config("pendulum", "mpc-psrl", oracle_reward=False, reward_clip=clip, max_steps=40))
        ep, _ = ag.rollout(0); ag.dictionary = ag.append(ep); ag.fit()
        _, rew = ag.sample_models()
        g = torch.Generator().manual_seed(1)
        S = torch.randn(500, 3, generator=g) * 5; A = torch.randn(500, 1, generator=g) * 5; S2 = torch.randn(500, 3, generator=g) * 5
        with torch.inference_mode(): outs[clip] = rew(S, A, S2)
        seen = ag.reward_signal(slice(None))
    lo, hi = float(seen.min()), float(seen.max())
    assert ((outs[False] < lo) | (outs[False] > hi)).any()          # far from the data the free draw leaves the range...
    torch.testing.assert_close(outs[True], outs[False].clamp(lo, hi))   # ...and the clipped one is that draw, clamped


# -- faults review: nothing lost, nothing silent (a test per finding) ------------------------------------------------------
import gymnasium as gym
from ksrl import agent as _agent

def test_resume_repairs_a_finished_runs_short_or_garbled_metrics(tmp_path):
    train("cartpole", "ksrl", episodes=2, out=tmp_path, progress=False, **TINY)
    good = (tmp_path / "metrics.csv").read_text()
    for broken in [good.splitlines(True)[0] + good.splitlines(True)[1], "garbage,,\n1,2", ""]:
        (tmp_path / "metrics.csv").write_text(broken)           # as a kill between checkpoint and csv would leave it, or worse
        rows = train("cartpole", "ksrl", episodes=2, out=tmp_path, resume=True, progress=False, **TINY)
        assert len(rows) == 3 and (tmp_path / "metrics.csv").read_text() == good

def test_resume_without_checkpoint_refuses_unless_the_run_is_finished(tmp_path):
    train("cartpole", "ksrl", episodes=2, out=tmp_path, progress=False, **TINY)
    (tmp_path / "checkpoint.pt").unlink()
    rows = train("cartpole", "ksrl", episodes=2, out=tmp_path, resume=True, progress=False, **TINY)   # finished: nothing to do
    assert len(rows) == 3
    with pytest.raises(ValueError, match="checkpoint.pt is missing while metrics.csv holds 3 episodes"):
        train("cartpole", "ksrl", episodes=3, out=tmp_path, resume=True, progress=False, **TINY)
    assert len(read_metrics(tmp_path)) == 3

@pytest.mark.parametrize("what", ["config.json", "checkpoint.pt", "checkpoint-mismatch"])
def test_a_broken_run_file_is_named_with_what_force_would_do(what, tmp_path):
    train("cartpole", "ksrl", episodes=1, out=tmp_path, progress=False, **TINY)
    if what == "config.json": (tmp_path / "config.json").write_text("{not json")
    elif what == "checkpoint.pt": (tmp_path / "checkpoint.pt").write_bytes(b"\x00garbage")
    else:
        d = torch.load(tmp_path / "checkpoint.pt", weights_only=False); del d["model"]; torch.save(d, tmp_path / "checkpoint.pt")
    name = "config.json" if what == "config.json" else "checkpoint.pt"
    with pytest.raises(ValueError, match=rf"{name}.*`force`"):
        train("cartpole", "ksrl", episodes=2, out=tmp_path, resume=True, progress=False, **TINY)

class _Poisoned(gym.Wrapper):
    def __init__(self, env, what, at=3): super().__init__(env); self.what, self.at, self.i = what, at, 0
    def reset(self, **kw): self.i = 0; return self.env.reset(**kw)
    def step(self, a):
        obs, r, term, trunc, info = self.env.step(a); self.i += 1
        if self.i == self.at:
            if self.what == "nan-obs": obs = obs * np.nan
            elif self.what == "huge-obs": obs = obs + 1e30
            elif self.what == "inf-reward": r = math.inf
            else: r = math.nan
        return obs, r, term, trunc, info

@pytest.mark.parametrize("what", ["nan-obs", "huge-obs", "inf-reward", "nan-reward"])
def test_non_finite_environment_output_stops_the_run_naming_the_step(what, tmp_path, monkeypatch):
    train("cartpole", "ksrl", episodes=1, out=tmp_path, progress=False, **TINY)
    before = (tmp_path / "metrics.csv").read_text(); ck = (tmp_path / "checkpoint.pt").read_bytes()
    make = _agent.make_env
    monkeypatch.setattr(_agent, "make_env", lambda name: _Poisoned(make(name), what))
    with pytest.raises(ValueError, match=r"task 'cartpole', episode 2, step 2"):
        train("cartpole", "ksrl", episodes=2, out=tmp_path, resume=True, progress=False, **TINY)
    assert (tmp_path / "metrics.csv").read_text() == before and (tmp_path / "checkpoint.pt").read_bytes() == ck

@pytest.mark.parametrize("kw,match", [
    (dict(seed=2 ** 64), "`seed` must be an integer in"), (dict(seed=-1), "`seed`"),
    (dict(model=dict(weight_decay=math.inf)), "`weight_decay` must be a finite"),
    (dict(thin=dict(lengthscale=1e-200)), "`lengthscale` must be 'median' or a number in"),
    (dict(cem=dict(horizon=1_000_000_000)), "horizon"),
    (dict(device="meta"), "`device`"), (dict(schedule="fast"), "`schedule`"),
    (dict(schedule="public", model=dict(epochs=7)), "schedule='public'"),
    (dict(thin=dict(feature_floor="yes")), "`feature_floor`"), (dict(thin=dict(score="zero")), "`score`")])
def test_settings_that_would_fail_later_are_refused_up_front(kw, match, tmp_path):
    with pytest.raises((ValueError, TypeError), match=match): train("cartpole", "ksrl", out=tmp_path / "x", progress=False, **kw)
    assert not (tmp_path / "x").exists()

def test_numpy_integer_seed_is_a_seed():
    rows = train("cartpole", "ksrl", episodes=1, seed=np.int64(1), progress=False, **TINY)
    assert rows == train("cartpole", "ksrl", episodes=1, seed=1, progress=False, **TINY) or \
        json.dumps([{k: v for k, v in r.items() if k not in TIMING} for r in rows]) == \
        json.dumps([{k: v for k, v in r.items() if k not in TIMING} for r in train("cartpole", "ksrl", episodes=1, seed=1, progress=False, **TINY)])

def test_cuda_without_cuda_is_refused():
    if torch.cuda.is_available(): pytest.skip("this machine has CUDA")
    with pytest.raises(ValueError, match="no CUDA device"): default_config(device="cuda")

def _cli(*a):
    return subprocess.run([sys.executable, "-m", "ksrl.cli", *a], capture_output=True, text=True, env={**os.environ, "MPLBACKEND": "Agg"})

@pytest.mark.parametrize("key", ["seed", "episodes", "env", "algo", "oracle_reward", "device"])
def test_cli_set_of_a_key_with_its_own_option_names_the_option(key, tmp_path):
    r = _cli("train", "--env", "cartpole", "--algo", "ksrl", "--out", str(tmp_path / "x"), "--set", f"{key}=1")
    assert r.returncode == 2 and f"`{key}` has its own option" in r.stderr and "multiple values" not in r.stderr

def test_cli_plot_writes_where_it_says_and_refuses_bad_paths_and_runs(tmp_path):
    run = tmp_path / "run"
    train("cartpole", "ksrl", episodes=1, out=run, progress=False, **TINY)
    r = _cli("plot", str(run), "--out", str(tmp_path / "figure"))
    assert r.returncode == 2 and "figure extension" in r.stderr and not list(tmp_path.glob("figure*"))
    r = _cli("plot", str(run), "--out", str(tmp_path / "fig.png"))
    assert r.returncode == 0 and f"wrote {tmp_path / 'fig.png'}" in r.stdout and (tmp_path / "fig.png").exists()
    r = _cli("plot", str(run), "--out", str(tmp_path / "nowhere" / "fig.png"))
    assert r.returncode == 2 and "does not exist" in r.stderr
    only0 = tmp_path / "only0"; train("cartpole", "ksrl", episodes=1, out=only0, progress=False, **TINY)
    text = (only0 / "metrics.csv").read_text().splitlines(True); (only0 / "metrics.csv").write_text("".join(text[:2]))
    assert _cli("plot", str(only0), "--out", str(tmp_path / "o.png")).returncode == 0        # just the random episode: drawn
    (only0 / "metrics.csv").write_text(text[0])                                               # header only: nothing to draw
    r = _cli("plot", str(only0), "--out", str(tmp_path / "h.png")); assert r.returncode == 2 and "nothing to plot" in r.stderr
    (only0 / "metrics.csv").write_text(text[0] + text[1].replace(text[1].split(",")[1], "abc", 1))
    r = _cli("plot", str(only0), "--out", str(tmp_path / "n.png")); assert r.returncode == 2 and "not a number" in r.stderr
    (only0 / "config.json").unlink()
    r = _cli("plot", str(only0), "--out", str(tmp_path / "c.png")); assert r.returncode == 2 and "config.json" in r.stderr and "missing" in r.stderr

def test_demo_never_deletes_a_run_it_did_not_write(tmp_path):
    from ksrl.cli import run_rl_demo
    train("cartpole", "ksrl", episodes=1, out=tmp_path / "ksrl", progress=False, **TINY)
    before = (tmp_path / "ksrl" / "metrics.csv").read_bytes()
    with pytest.raises(ValueError, match="holds a run the demo did not write"): run_rl_demo(episodes=1, out=tmp_path, progress=False, **TINY)
    assert (tmp_path / "ksrl" / "metrics.csv").read_bytes() == before and not (tmp_path / "mpc-psrl").exists()

@pytest.mark.parametrize("planner", ["cem", "icem"])
def test_planner_setting_chooses_the_planner_and_counts_its_evaluations(planner):
    tiny = {**TINY, "icem": dict(popsize=20, elites=4, horizon=5, iterations=2)}
    rows = train("cartpole", "mpc-psrl", episodes=1, planner=planner, progress=False, **tiny)
    from ksrl.planning import evaluations_per_step, CEMConfig, ICEMConfig
    cfg = CEMConfig(**TINY["cem"]) if planner == "cem" else ICEMConfig(**tiny["icem"])
    assert rows[0]["evaluations"] == 0 and 0 < rows[1]["evaluations"] <= evaluations_per_step(cfg)

def test_unknown_planner_is_refused():
    with pytest.raises(ValueError, match="`planner` must be one of"): default_config(planner="mppi")
    with pytest.raises(ValueError, match="`icem.horizon` must be at most"): default_config(icem=dict(horizon=500))

def test_resuming_a_finished_run_never_rewrites_it_with_columns_it_did_not_have(tmp_path):
    train("cartpole", "ksrl", episodes=1, out=tmp_path, progress=False, **TINY)
    d = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    for r in d["rows"]: r.pop("evaluations")                     # a run made before the column existed
    torch.save(d, tmp_path / "checkpoint.pt")
    from ksrl.runs import metrics_text
    (tmp_path / "metrics.csv").write_text(metrics_text(d["rows"]))
    before = (tmp_path / "metrics.csv").read_bytes()
    train("cartpole", "ksrl", episodes=1, out=tmp_path, resume=True, progress=False, **TINY)
    assert (tmp_path / "metrics.csv").read_bytes() == before and b"evaluations" not in before

@pytest.mark.parametrize("rule", ["ksd_thin", "stein_thin", "kernel_thinning", "compress++", "random"])
def test_every_dictionary_rule_runs_at_ksrls_size(rule):
    tiny = {**TINY, "model": {**TINY["model"], "hidden": 8}, "thin": {**TINY["thin"], "rule": rule}}
    rows = train("cartpole", "ksrl", episodes=2, progress=False, **tiny)
    ref = train("cartpole", "ksrl", episodes=2, progress=False, **{**tiny, "thin": {**tiny["thin"], "rule": "ksd_thin"}})
    assert [r["dictionary_size"] for r in rows[:2]] == [r["dictionary_size"] for r in ref[:2]]   # the same size as KSD thinning's
    assert all(math.isfinite(r["ksd_kept"]) for r in rows[1:])

def test_dictionary_rules_are_the_experiments_rules():
    from ksrl.agent import DICTIONARY_RULES
    from ksrl.experiments import RULES
    assert DICTIONARY_RULES == RULES
    with pytest.raises(ValueError, match="`rule` must be one of"): default_config(thin=dict(rule="herding"))


def test_config_differences_names_the_keys_and_fills_new_settings_from_defaults():
    "One comparison for `train`'s resume and `ksrl sweep`: the keys that differ, `episodes` left out, new settings defaulted."
    from dataclasses import asdict
    from ksrl.agent import AgentConfig
    from ksrl.runs import config_differences
    a = asdict(default_config("cartpole", "ksrl"))
    assert config_differences(a, asdict(default_config("cartpole", "ksrl", thin=dict(alpha=0.0), episodes=30))) == ["thin.alpha"]
    old = json.loads(json.dumps(a))
    del old["thin"]["feature_floor"]                                  # a run saved before the setting existed
    assert config_differences(old, a, defaults=asdict(AgentConfig())) == []
    off = asdict(default_config("cartpole", "ksrl", thin=dict(feature_floor=False)))
    assert config_differences(old, off, defaults=asdict(AgentConfig())) == ["thin.feature_floor"]
    assert config_differences(old, off) == []                          # without defaults: only keys named in both

def test_a_model_whose_rollouts_all_overflow_is_counted_not_fatal():
    # the pusher's public-schedule KSRL s100 failed this way at episode 182: every rollout of a planning step overflowed
    from ksrl.agent import PSRLAgent
    agent = PSRLAgent(default_config("cartpole", "ksrl", **TINY))
    assert agent.run_episode()["diverged"] == 0.0                # the random episode plans nothing
    agent.model.step_sampler = lambda *a, **k: (lambda s, u: s * math.inf)   # every predicted state overflows
    row = agent.run_episode()
    assert row["diverged"] == 1.0 and row["evaluations"] > 0 and math.isfinite(row["return"])
    assert agent.run_episode()["diverged"] == 1.0

def test_a_model_that_never_overflows_records_zero_diverged():
    rows = train("cartpole", "mpc-psrl", episodes=2, progress=False, **TINY)
    assert [r["diverged"] for r in rows] == [0.0, 0.0, 0.0]

def test_an_old_run_resumed_by_newer_code_gets_the_new_column_from_then_on(tmp_path):
    train("cartpole", "ksrl", episodes=1, out=tmp_path, progress=False, **TINY)
    d = torch.load(tmp_path / "checkpoint.pt", weights_only=False)
    for r in d["rows"]: r.pop("diverged")                        # a run made before the column existed, unfinished
    torch.save(d, tmp_path / "checkpoint.pt")
    from ksrl.runs import metrics_text
    (tmp_path / "metrics.csv").write_text(metrics_text(d["rows"]))
    assert b"diverged" not in (tmp_path / "metrics.csv").read_bytes()
    train("cartpole", "ksrl", episodes=3, out=tmp_path, resume=True, progress=False, **TINY)
    got = read_metrics(tmp_path)
    assert [r["episode"] for r in got] == [0, 1, 2, 3]
    assert all(math.isnan(r["diverged"]) for r in got[:2]) and [r["diverged"] for r in got[2:]] == [0.0, 0.0]
