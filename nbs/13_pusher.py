# %% [markdown]
# # 7-DOF pusher: the paper's claims, measured
#
# > KSRL against MPC-PSRL, KSRL with networks on all data, SAC and DDPG on the 7-DOF pusher (MuJoCo, 150 steps, 200 planned episodes), with the oracle and the learned reward, on evaluation seeds nobody tuned on; claim → figure → table → caveat.

# %%
#| hide
from nbdev.showdoc import show_doc

# %%
import json, math, tempfile, tomllib
from pathlib import Path
import numpy as np
import matplotlib.pyplot as plt
import torch
from ksrl.experiments import load_spec, plan_sweep
from ksrl.report import (HEADLINE, VERDICT_RULES, claim_groups, claims_rows, format_claims_rows, plot_task, plot_which_points,
                         tiny_claims_sweep, verdicts)
torch.set_num_threads(1)
TASK = "pusher"
SPEC = Path("..") / "specs" / f"claims-{TASK}.toml"       # the notebook runs in nbs/
ROOT = (Path("..") / "results" / "claims" / TASK).resolve()   # the committed runs of that spec

# %% [markdown]
# ## The claims, and how they are measured
#
# The paper claims, for KSRL against its dense parent MPC-PSRL:
#
# * **(a)** a model about 80% smaller at equal return;
# * **(b)** up to 50% less wall-clock;
# * **(c)** posterior variance and KSD that converge like the dense model's.
#
# The grid is `specs/claims-pusher.toml` (`ksrl sweep specs/claims-pusher.toml`): the headline (MPC-PSRL, KSRL
# paper-literal — networks and learned reward fitted on the dictionary — and KSRL with its networks on all data, each
# with the oracle and the learned reward, on the evaluation seeds 100–104); the wall-clock pairs under the public
# training schedule (each seed's two runs side by side on the two workers); SAC and DDPG at the same environment-step
# budget (and one run each at 10×); and the which-points rules at KSRL's size. Every model-based run uses the planner the
# planner comparison chose for the task (`05_planning`). The verdicts follow fixed rules, stated before the numbers:

# %%
print(VERDICT_RULES)
spec_text = SPEC.read_text()
print("\n".join(l for l in spec_text.splitlines()[:8] if l.startswith("#")))

# %% [markdown]
# ## Where the grid stands
#
# The state of every job of the spec in the committed results (finished / partial / new), and the estimated single-core
# time left, from the per-episode times of runs already done:

# %%
_, jobs = load_spec(SPEC, root=ROOT)
plan = plan_sweep(jobs, history=[ROOT, Path("..") / "results" / "agents"])
blocks = {}
for r in plan:
    b = Path(r["job"].folder).relative_to(ROOT).parts[0]
    blocks.setdefault(b, []).append(r)
print(f"{'block':18} {'jobs':>4} {'finished':>8} {'partial':>7} {'new':>4}  {'estimated hours left':>20}")
for b, rs in blocks.items():
    n = {s: sum(r["state"] == s for r in rs) for s in ("finished", "partial", "new")}
    known = [r["est_s"] for r in rs if r["state"] != "finished" and r["est_s"] is not None and not math.isnan(r["est_s"])]
    unknown = sum(r["state"] != "finished" for r in rs) - len(known)
    print(f"{b:18} {len(rs):4d} {n['finished']:8d} {n['partial']:7d} {n['new']:4d}  {sum(known) / 3600:20.1f}"
          + (f"  (+ {unknown} jobs with no estimate)" if unknown else ""))

# %% [markdown]
# ## Claim (a): a smaller model at equal return
#
# The headline runs, oracle reward then learned reward: return, dictionary size, return against wall-clock, the
# like-for-like KSD and the posterior variance per episode (IQM over seeds, 95% stratified-bootstrap band), and where an
# episode's time goes.

# %%
for reward in ("oracle", "learned"):
    if claim_groups(ROOT, "headline", reward):
        fig = plot_task(ROOT, TASK, reward)
        plt.show()
    else: print(f"{reward} reward: no finished headline runs committed yet (ksrl sweep specs/claims-{TASK}.toml)")

# %% [markdown]
# The claims table for this task (the README's rows for pusher): final return and mean return over all planned episodes
# (IQM [95% interval]), final dictionary size as a share of MPC-PSRL's, total wall-clock, posterior-variance ratio and the
# probability that KSRL's mean return beats MPC-PSRL's (rliable's probability of improvement, with its interval).

# %%
rows = claims_rows(ROOT, TASK)
print(format_claims_rows(rows) if rows else "no finished headline runs committed yet")
q = {(r["reward"], r["algo"]): r for r in rows}
for key in [k for k in q if k[1] != "mpc-psrl" and q[k]["paired"]]:
    d = q[key]["paired"]
    print(f"{key[0]:7} {HEADLINE[key[1]]:27} mean return minus MPC-PSRL's, seed by seed: {d['mean']:+7.1f} "
          f"[{d['lo']:+7.1f}, {d['hi']:+7.1f}] (95%, {d['n']} seeds)")

# %% [markdown]
# **The model-free baselines** learn from the env's reward with stable-baselines3's defaults, at the same (K + 1) × H steps,
# and once at 10× the steps:

# %%
from ksrl.runs import read_metrics, mean_return
mf = claim_groups(ROOT, "model-free", names=["sac", "ddpg"])
mf_mean = {n: float(np.mean([mean_return(read_metrics(d)) for d in ds])) for n, ds in mf.items()}
for n, ds in mf.items():
    print(f"{n.upper():4} at the budget: mean return over the planned episodes {mf_mean[n]:7.1f} (mean of {len(ds)} seeds)")
ref = {n: read_metrics(ROOT / "model-free-10x" / n / "s100") for n in ("sac", "ddpg")
       if (ROOT / "model-free-10x" / n / "s100" / "metrics.csv").exists()}
for n, r in ref.items():
    R = np.array([x["return"] for x in r])
    print(f"{n.upper():4} at 10x ({len(R)} episodes, seed 100): last 10 episodes {R[-10:].mean():7.1f}")

# %% [markdown]
# ## Claim (b): wall-clock, under the public training schedule
#
# Under the light schedule (every headline run) training is a small share of an episode, so a smaller dictionary cannot
# save much; under MPC-PSRL's public schedule (100 or 50 epochs over the training set after every episode) training grows
# with the data. The pairs ran side by side on the same machine (the two Ray workers), seed by seed.

# %%
pub = claim_groups(ROOT, "public-schedule", names=["mpc-psrl", "ksrl"])
if len(pub) == 2:
    from ksrl.runs import read_metrics, mean_return
    for name, dirs in pub.items():
        for d in dirs:
            r = read_metrics(d)
            parts = {k: sum(x[k] for x in r) / 60 for k in ("wall_s", "plan_s", "train_s", "thin_s", "metric_s")}
            print(f"{HEADLINE[name]:9} {d.name}: wall {parts['wall_s']:6.1f} min (plan {parts['plan_s']:5.1f}, train "
                  f"{parts['train_s']:5.1f}, thin {parts['thin_s']:4.1f}, metrics {parts['metric_s']:4.1f}), "
                  f"mean return {mean_return(r):7.1f}")
else: print("no finished public-schedule pair committed yet")
times = ROOT / "public-schedule" / "run_times.json"      # tools/run_times.py: when each run started and ended
if times.exists():
    from datetime import datetime, timedelta
    t = json.loads(times.read_text())
    span = lambda k: (datetime.fromisoformat(t[k]["starts"][-1]),
                      datetime.fromisoformat(t[k]["starts"][-1]) + timedelta(seconds=t[k]["ends"][-1][1]))
    for s in sorted({k.split("/")[1] for k in t}):
        a, b = f"mpc-psrl/{s}", f"ksrl/{s}"
        if all(k in t and t[k]["ends"] and t[k]["ends"][-1][0] == "finished" for k in (a, b)):
            (a0, a1), (b0, b1) = span(a), span(b)
            both = max(0.0, (min(a1, b1) - max(a0, b0)).total_seconds())
            print(f"pair {s}: ran side by side for {both:.0f} s of KSRL's {(b1 - b0).total_seconds():.0f} s "
                  f"and MPC-PSRL's {(a1 - a0).total_seconds():.0f} s")

# %% [markdown]
# ## Claim (c): posterior variance and KSD
#
# The fourth and fifth panels of the figures above: `post_var` (epistemic variance of Δs at the episode's state-actions
# over the random episode's Var(Δs)) and `ksd_dense` (every dictionary under the same all-data posterior and kernel). The
# table's `post_var` column is KSRL's final value over MPC-PSRL's, seed by seed.

# %% [markdown]
# ## Which points, at KSRL's size
#
# Every rule keeps exactly KSRL's number of transitions each episode; only *which* differs. If the rules all return about
# the same, it is the size, not KSD's choice, that matters.

# %%
if claim_groups(ROOT, "which-points"):
    fig = plot_which_points(ROOT, TASK)
    plt.show()
else: print("no finished which-points runs committed yet")

# %%
wp = {n: float(np.mean([mean_return(read_metrics(d)) for d in ds if d.name in ("s100", "s101", "s102")]))
      for n, ds in {**claim_groups(ROOT, "headline", "oracle", names=["mpc-psrl", "ksrl"]),
                    **claim_groups(ROOT, "which-points")}.items()}
for n, v in sorted(wp.items(), key=lambda kv: -kv[1]): print(f"{n:16} mean return {v:7.1f} (seeds 100-102)")

# %% [markdown]
# ## Verdicts
#
# By the rules stated at the top, from the committed runs (a claim is "not measured" where its runs are missing):

# %%
for c, (verdict, why) in verdicts(rows).items():
    print(f"({c}) {verdict}: {why}")

# %% [markdown]
# ## Appendix: the code path, on a tiny fresh sweep
#
# Every figure and table below is drawn by the same functions from a fresh sweep of this spec at tiny budgets (two seeds
# per block, two planned episodes of 12 steps, tiny networks and planners), run here without Ray. This is what the test
# run executes; the figures above are drawn from the full runs.

# %%
with tempfile.TemporaryDirectory() as tmp:
    res = tiny_claims_sweep(SPEC, tmp)
    failed = [(r["folder"], r["error"]) for r in res if r["status"] != "finished"]
    assert not failed, failed
    rows = claims_rows(tmp, TASK, reps=200)
    assert {(r["reward"], r["algo"]) for r in rows} == {(w, a) for w in ("oracle", "learned") for a in HEADLINE}
    mpc = [r for r in rows if r["algo"] == "mpc-psrl"]
    assert all(r["size_share"] == 1 and r["post_var_ratio"] == 1 for r in mpc)       # MPC-PSRL against itself
    assert all(0 < r["size_share"] <= 1 for r in rows)                                 # no dictionary beyond the data
    v = verdicts(rows)
    assert set(v) == set("abc") and all(x[0] in ("holds", "partly", "does not hold", "not measured") for x in v.values())
    fig = plot_task(tmp, TASK, reps=100)
    assert len(fig.axes) >= 6 and all(ax.get_title() for ax in fig.axes[:6])
    plt.close(fig)
    fig = plot_which_points(tmp, TASK)
    assert len(fig.axes[0].get_legend().get_texts()) == 9                             # 7 rules, KSRL, MPC-PSRL
    plt.close(fig)
print(f"tiny sweep: {len(res)} runs, every figure and table drawn")

