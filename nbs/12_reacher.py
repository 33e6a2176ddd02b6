# %% [markdown]
# # 7-DOF reacher: the paper's claims, measured
#
# > KSRL against MPC-PSRL, KSRL with networks on all data, SAC and DDPG on the 7-DOF reacher (MuJoCo, 150 steps, 30 planned episodes), with the oracle and the learned reward, on evaluation seeds nobody tuned on; claim → figure → table → caveat.

# %%
#| hide
from nbdev.showdoc import show_doc

# %%
import tempfile
from pathlib import Path
import numpy as np
import matplotlib.pyplot as plt
import torch
from ksrl.envs import REACHER_KINEMATICS
from ksrl.runs import read_metrics, mean_return
from ksrl.report import (HEADLINE, VERDICT_RULES, check_tiny_claims, claim_groups, claims_rows, format_claims_rows,
                         grid_state, model_free, model_free_text, paired_text, plot_task, plot_which_points,
                         public_pairs, public_text, side_by_side, verdicts, which_points_means, which_points_verdict)
torch.set_num_threads(1)
TASK = "reacher"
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
# The grid is `specs/claims-reacher.toml` (`ksrl sweep specs/claims-reacher.toml`): the headline (MPC-PSRL, KSRL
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
print(grid_state(SPEC, ROOT, history=[Path("..") / "results" / "agents"]))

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
# The claims table for this task (the README's rows for reacher): final return and mean return over all planned episodes
# (IQM [95% interval]), final dictionary size as a share of MPC-PSRL's, total wall-clock, posterior-variance ratio and the
# probability that KSRL's mean return beats MPC-PSRL's (rliable's probability of improvement, with its interval).

# %%
rows = claims_rows(ROOT, TASK)
print(format_claims_rows(rows) if rows else "no finished headline runs committed yet")
q = {(r["reward"], r["algo"]): r for r in rows}
print(paired_text(rows))

# %%
#| hide
# the numbers the text below quotes (it must change when the committed runs do)
_keys = [("oracle", "mpc-psrl"), ("oracle", "ksrl"), ("learned", "mpc-psrl"), ("learned", "ksrl")]
assert all(q[k]["seeds"] == 5 for k in _keys)
assert round(q["oracle", "ksrl"]["size_share"], 3) == 0.106
assert [round(q[k]["mean_value"], 1) for k in _keys] == [-41.5, -56.0, -165.8, -446.2]
assert [round(q[k]["paired"]["mean"], 1) for k in [_keys[1], _keys[3]]] == [-14.5, -280.4]
assert q["oracle", "ksrl"]["paired"]["hi"] < 0 and q["learned", "ksrl"]["paired"]["hi"] < 0
_all = [("oracle", "ksrl-all-data"), ("learned", "ksrl-all-data")]
assert [round(q[k]["mean_value"], 1) for k in _all] == [-52.7, -505.3]
assert [round(q[k]["paired"]["mean"], 1) for k in _all] == [-11.2, -339.6]
assert all(q[k]["paired"]["hi"] < 0 for k in _all)
_seedwise = {rw: [mean_return(read_metrics(ROOT / f"headline{sfx}" / "ksrl" / f"s{sd}"))
                  - mean_return(read_metrics(ROOT / f"headline{sfx}" / "mpc-psrl" / f"s{sd}"))
                  for sd in range(100, 105)] for rw, sfx in [("oracle", ""), ("learned", "-learned")]}
assert all(d < 0 for d in _seedwise["oracle"] + _seedwise["learned"])       # lower on every seed, both rewards
assert [round(x, 1) for x in _seedwise["oracle"]] == [-13.5, -13.8, -8.0, -26.3, -10.8]

# %% [markdown]
# **What the headline runs show** (5 evaluation seeds, iCEM at 507 sequences a step, light training schedule):
#
# * **On the reacher claim (a) does not hold, with either reward.** KSRL keeps 10.6% of the transitions (491 of 4,650)
#   and its mean return over the 30 planned episodes is lower than MPC-PSRL's on every seed: with the oracle reward
#   −56.0 against −41.5 (paired difference −14.5, 95% interval [−23.2, −5.8]; seed by seed −13.5, −13.8, −8.0, −26.3,
#   −10.8), with the learned reward −446 against −166 (−280.4 [−320.8, −240.1]).
# * The final episodes are closer (IQM −40.2 against −35.8 with the oracle reward, −68.4 against −66.1 with the learned
#   one): KSRL learns more slowly and then catches up, as on the pendulum. With the learned reward its reward model is
#   fitted on the 491 kept transitions and takes most of the run to become useful.
# * **Networks on all data do not close the gap.** With the oracle reward the all-data variant returns −52.7 on average,
#   also lower than MPC-PSRL on every seed (−11.2 [−15.9, −6.5]). With the learned reward it does worse than KSRL
#   (−505 on average; −339.6 [−430.0, −249.1]). So on the reacher the loss comes from the posterior's 491 points, not
#   from the networks' training data.
# * *Caveat.* The size is the floor's, not the KSD budget's (the budget never binds; `02_budget`), so this measures
#   "the floor's coreset against all data". Five seeds; the planner was chosen with MPC-PSRL and the oracle reward
#   (`05_planning`).

# %% [markdown]
# **The model-free baselines** learn from the env's reward with stable-baselines3's defaults, at the same (K + 1) × H steps,
# and once at 10× the steps:

# %%
mf_mean, ref = model_free(ROOT)
print(model_free_text(ROOT, TASK))

# %%
#| hide
assert round(mf_mean["sac"]) == -771 and round(mf_mean["ddpg"]) == -3231      # quoted below
assert [round(float(ref[n][-10:].mean()), 1) for n in ("sac", "ddpg")] == [-62.4, -3205.9]
_random = [read_metrics(ROOT / "headline" / "mpc-psrl" / f"s{sd}")[0]["return"] for sd in range(100, 105)]
assert all(-1510 < x < -1400 for x in _random)                                 # the random episode, about -1,400 to -1,500
assert all(x < -3000 for x in ref["ddpg"])                                     # DDPG at 10x: never better than -3,000
_q = (torch.rand(20000, 7, generator=torch.Generator().manual_seed(0)) * 2 - 1) * 6.3
assert 0.85 < float(REACHER_KINEMATICS(_q).norm(dim=-1).max()) < 0.93         # the arm's reach, quoted below
_blocks = [float(ref["sac"][i:i + 31].mean()) for i in range(0, 310, 31)]
assert _blocks[0] < -700 and _blocks[1] > -170 and _blocks[-1] > -70             # SAC at 10x: by blocks of 31 episodes

# %% [markdown]
# At the model-based budget (31 episodes, 4,650 steps) SAC returns −771 on average over the planned episodes, better than
# the random episode (about −1,400 to −1,500, almost all of it the action cost of uniform torques in ±20) and far below
# every model-based agent (−42 to −56 with the oracle reward). Given ten times the steps it gets to −62.4 over its last 10
# episodes (by blocks of 31 episodes: −761, −159, …, −65): still below MPC-PSRL's mean over 30 planned episodes (−41.5)
# after ten times the experience. DDPG (stable-baselines3's defaults, with Gaussian exploration noise of a tenth of the
# torque limit) does not learn the reacher at all: about −3,230 at the budget and −3,206 at 10×, never above −3,000, far
# below the random episode. −21.5 a step can come only from the action cost: the fingertip stays within 0.92 m of the
# base (forward kinematics over random joint angles) and the goal within about 0.65 m of it, so the distance term is
# at most about 2.5 a step, and the action cost is then at least 19 of the 28 it reaches at the ±20 limits
# (0.01 × 7 × 20²). Its policy sits near the torque limits. The model-free baselines are not tuned per task, by the grid's rule; a tuned DDPG
# (smaller learning rate, a penalty on saturation) might do better, and was not tried.

# %% [markdown]
# ## Claim (b): wall-clock, under the public training schedule
#
# Under the light schedule (every headline run) training is a small share of an episode, so a smaller dictionary cannot
# save much; under MPC-PSRL's public schedule (100 or 50 epochs over the training set after every episode) training grows
# with the data. The pairs ran side by side on the same machine (the two Ray workers), seed by seed.

# %%
print(public_text(ROOT))

# %%
#| hide
_split = {a: [sum(r["plan_s"] for r in read_metrics(ROOT / "headline" / a / f"s{sd}"))
              / sum(r["wall_s"] for r in read_metrics(ROOT / "headline" / a / f"s{sd}")) for sd in range(100, 105)]
          for a in ("mpc-psrl", "ksrl")}
assert all(0.9 < x < 0.97 for v in _split.values() for x in v)          # planning is 90-97% of every headline run

# %% [markdown]
# *Under the light schedule* (the headline runs) there is nothing for a smaller dictionary to save on the reacher:
# planning takes 90–97% of every run's wall-clock, and KSRL's runs took as long as MPC-PSRL's (5.6 against 5.5 min
# with the oracle reward, IQM over seeds; 9.7 against 10.0 with the learned one). The all-data variant's 6.9 min is
# not a cost of that variant: two of its runs (seeds 101 and 102, 8.0 and 8.7 min) ran while this notebook and a test
# run were executed on the same two cores. Claim (b) is about MPC-PSRL's public schedule; those pairs are the spec's
# second block.

# %%
#| hide
_p100 = {r["algo"]: r for r in public_pairs(ROOT) if r["seed"] == "s100"}
assert [round(_p100[a]["wall_s"], 1) for a in ("ksrl", "mpc-psrl")] == [5.9, 8.5]
assert [round(_p100[a]["train_s"], 1) for a in ("ksrl", "mpc-psrl")] == [0.4, 3.2]
assert [round(_p100[a]["mean_return"], 1) for a in ("ksrl", "mpc-psrl")] == [-50.2, -36.9]
_p101 = {r["algo"]: r for r in public_pairs(ROOT) if r["seed"] == "s101"}
assert [round(_p101[a]["wall_s"], 1) for a in ("ksrl", "mpc-psrl")] == [8.0, 10.7]
assert [round(_p101[a]["mean_return"], 1) for a in ("ksrl", "mpc-psrl")] == [-63.1, -43.2]
_p102 = {r["algo"]: r for r in public_pairs(ROOT) if r["seed"] == "s102"}
assert [round(_p102[a]["wall_s"], 1) for a in ("ksrl", "mpc-psrl")] == [7.8, 11.0]
assert [round(_p102[a]["mean_return"], 1) for a in ("ksrl", "mpc-psrl")] == [-47.3, -41.9]
# the resumed pair: its two cut-off stretches count to the end of the last episode each finished (lower bounds)
assert tuple(round(x) for x in side_by_side(ROOT)["s102"]) == (449, 470, 670, 2)
assert "pair s102: ran side by side for at least 449 s of KSRL's 470 s" in public_text(ROOT)
_pp = {}
for r in public_pairs(ROOT): _pp.setdefault(r["seed"], {})[r["algo"]] = r
assert [round(100 * _pp[sd]["ksrl"]["wall_s"] / _pp[sd]["mpc-psrl"]["wall_s"]) for sd in ("s100", "s101", "s102")] == [70, 75, 71]
assert all(_pp[sd]["ksrl"]["mean_return"] < _pp[sd]["mpc-psrl"]["mean_return"] for sd in _pp)

# %% [markdown]
# **The first pair** (seed 100). KSRL's run took 70% of MPC-PSRL's wall-clock
# (5.9 against 8.5 min), ran entirely beside it, and trained for 0.4 min against 3.2 min. Its mean return was lower:
# −50.2 against −36.9, as in the headline runs. The seed-101 pair ran while notebooks and tests ran on the same two
# cores: 8.0 against 10.7 min (75%), mean return −63.1 against −43.2. The seed-102 pair was cut off by the end of a
# session at 20 and 16 of its 31 episodes and resumed in the next (from the committed hand-off, both runs restarted at
# the same second). Its first stretches' ends are not in the log (the machine stopped them), but the episodes they
# finished bound them below: of KSRL's at least 470 s, at least 449 s ran beside MPC-PSRL (all 142 s of its second
# stretch among them), and MPC-PSRL's last 214 s ran beside the model-free SAC runs. It took 7.8
# against 11.0 min (71%), mean return −47.3 against −41.9. Over the three pairs KSRL's wall-clock is 70–75% of
# MPC-PSRL's and its return is lower on every seed: on the reacher the public schedule's saving is about a quarter,
# half the paper's "up to 50%", because planning, which a smaller dictionary does not make cheaper, is most of an
# episode even under the public schedule (5.3–6.7 of MPC-PSRL's 8.5–11.0 min).

# %% [markdown]
# ## Claim (c): posterior variance and KSD
#
# The fourth and fifth panels of the figures above: `post_var` (epistemic variance of Δs at the episode's state-actions
# over the random episode's Var(Δs)) and `ksd_dense` (every dictionary under the same all-data posterior and kernel). The
# table's `post_var` column is KSRL's final value over MPC-PSRL's, seed by seed.

# %%
#| hide
assert round(q["oracle", "ksrl"]["post_var_ratio"], 1) == 16.2
assert [round(q["oracle", a]["post_var_trend"], 2) for a in ("mpc-psrl", "ksrl")] == [0.03, 1.88]
assert [round(q["oracle", a]["ksd_dense_trend"], 2) for a in ("mpc-psrl", "ksrl")] == [1.05, 0.91]

# %% [markdown]
# **What the curves show** (oracle reward). MPC-PSRL's posterior variance falls by a factor of about 30 over the planned
# episodes (last over first, median over seeds: 0.03). KSRL's hardly falls. On seeds 100–102 it ends at a third to two
# thirds of its episode-1 value; on seeds 103–104 it ends above it, because episode 1 happened to stay near the random
# data. The median of last over first is 1.88, and KSRL ends 16.2 times MPC-PSRL's variance, above the $N/n = 9.5$ that
# an unweighted coreset's $1/n$ scaling predicts.
#
# The dictionary explains most of this. KSRL's dictionary sits at the size floor: 201 points at episode 1 and 491 at
# the end, a factor of 2.4. MPC-PSRL's data grow from 300 to 4,650, a factor of 15.5. A BLR's variance can fall only as
# fast as its points grow. The like-for-like KSD changes little for either (last over first 1.05 and 0.91). With the
# learned reward KSRL's variance does fall (0.04), but it still ends 11.4 times MPC-PSRL's, and its KSD rises (1.29).
# On the reacher, KSRL's posterior does not converge like the dense one's.

# %%
#| hide
_m = {(a, sd): read_metrics(ROOT / "headline" / a / f"s{sd}") for a in ("mpc-psrl", "ksrl") for sd in range(100, 105)}
_dsz = {a: [(_m[a, sd][1]["dictionary_size"], _m[a, sd][-1]["dictionary_size"]) for sd in range(100, 105)]
        for a in ("mpc-psrl", "ksrl")}
assert set(_dsz["ksrl"]) == {(201, 491)} and set(_dsz["mpc-psrl"]) == {(300, 4650)}     # quoted above
assert round(q["learned", "ksrl"]["post_var_trend"], 2) == 0.04
assert round(q["learned", "ksrl"]["post_var_ratio"], 1) == 11.4
assert round(q["learned", "ksrl"]["ksd_dense_trend"], 2) == 1.29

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
wp = which_points_means(ROOT)
for n, v in wp.items():
    print(f"{n:16} mean return {v:7.1f} (seeds 100-102)")

# %%
#| hide
assert [round(wp[n], 1) for n in ("mpc-psrl", "kcenter", "ksrl", "stein-thin", "random", "fifo")] == \
       [-40.6, -48.4, -52.4, -52.4, -69.3, -83.2]
assert [round(wp[n], 1) for n in ("zero-sa", "kernel-thinning", "compress++")] == [-60.5, -63.9, -70.7]
_wp_seed = {n: [mean_return(read_metrics(ROOT / ("headline" if n == "ksrl" else "which-points") / n / f"s{sd}"))
                for sd in (100, 101, 102)] for n in ("ksrl", "random", "kcenter")}
assert all(k > r for k, r in zip(_wp_seed["ksrl"], _wp_seed["random"]))       # KSD's choice beats random on every seed
assert all(c > k for c, k in zip(_wp_seed["kcenter"], _wp_seed["ksrl"]))      # and k-center beats KSD's on every seed
assert {read_metrics(ROOT / "which-points" / n / f"s{sd}")[-1]["dictionary_size"]
        for n in ("random", "fifo", "kcenter", "zero-sa") for sd in (100, 101, 102)} == {491}

# %% [markdown]
# **What the rules show** (seeds 100–102, 491 of 4,650 transitions for every rule): on the reacher *which* points
# matters, and KSD's choice is good but not the best. KSRL's dictionary (−52.4) beats a random one of the same size
# (−69.3) on every seed, by 14 to 20, and greedy Stein thinning does the same as KSRL (−52.4). k-center, which spreads
# the kept points over the state-action space without any kernel or score, does better still (−48.4, above KSRL on every
# seed) and closes about two thirds of the gap to all the data (MPC-PSRL −40.6). The zero-(s, a)-score Stein kernel
# (−60.5) and kernel thinning (−63.9) lie between KSRL and random, Compress++ is no better than random (−70.7), and the
# newest points only (FIFO, −83.2) are worst. So at this size the choice of points is worth about 17 in return over a
# random buffer, and a plain covering rule is worth about 4 more than KSD thinning. *Caveat:* three seeds each; the size
# is KSRL's (the floor's), not a KSD budget's.

# %% [markdown]
# ## Verdicts
#
# By the rules stated at the top, from the committed runs (a claim is "not measured" where its runs are missing):

# %%
for c, (verdict, why) in verdicts(rows).items():
    print(f"({c}) {verdict}: {why}")
print("(which points) {}: {}".format(*which_points_verdict(ROOT)))

# %% [markdown]
# ## Appendix: the code path, on a tiny fresh sweep
#
# Every figure and table below is drawn by the same functions from a fresh sweep of this spec at tiny budgets (two seeds
# per block, two planned episodes of 12 steps, tiny networks and planners), run here without Ray. This is what the test
# run executes; the figures above are drawn from the full runs.

# %%
with tempfile.TemporaryDirectory() as tmp:
    n_runs = check_tiny_claims(SPEC, TASK, tmp)
print(f"tiny sweep: {n_runs} runs, every figure and table drawn")

# %% [markdown]
# ## Appendix: the tuning runs

# %%
from ksrl.runs import read_metrics
from ksrl.report import run_dirs
RESULTS = Path("..") / "results" / "agents"     # the committed tuning runs (seeds 0-2), from nbs/


# %% [markdown]
# ### The 7-DOF tasks before and after the posterior fixes (reacher and pusher)
#
# Before the fixes, KSRL's first thinned dictionaries on the reacher and the pusher held 52 points for 201 features, and
# outputs that never move (the goal, the untouched object) kept their prior in original units (`04_models`): KSRL did as
# badly as random actions in episodes 2–10 and recovered in the first episode whose model saw more than 201 points. The
# same runs with both fixes (`specs/corrected.toml`, item 1: oracle reward, `LIGHT_CEM`, seeds 0–2; MPC-PSRL is
# re-run too, since the pinned constant outputs change its model as well). *Which code made them:* every run of
# `results/agents/corrected/` records its commit and `code_differs_from_head: false`; 19 of them record "<commit>+dirty"
# because files outside `ksrl/` (notebooks, tests) had uncommitted edits when they started, and their `code_hash` equals
# the hash of that commit's `ksrl/*.py` (checked by `tests/test_repo.py`), so each ran exactly its commit's package code:

# %%
def run_returns(sub) -> dict:
    return {d.name: [r["return"] for r in read_metrics(d)] for d in run_dirs(RESULTS / sub)}

fig, ax = plt.subplots(1, 2, figsize=(13, 4))
early = {}
for a, env, K in [(ax[0], "reacher", 30), (ax[1], "pusher", 20)]:
    for label, sub, style in [("KSRL, before the fixes", f"envs/{env}/ksrl", "C1--"),
                              ("MPC-PSRL, before", f"envs/{env}/mpc-psrl", "k--"),
                              ("KSRL, corrected", f"corrected/{env}/ksrl", "C1-"),
                              ("MPC-PSRL, corrected", f"corrected/{env}/mpc-psrl", "k-")]:
        runs = {sd: v for sd, v in run_returns(sub).items() if len(v) >= K + 1}
        if not runs:
            continue
        y = np.array([v[:K + 1] for v in runs.values()])
        a.plot(range(K + 1), y.mean(0), style, label=f"{label} ({len(runs)} seeds)")
        a.fill_between(range(K + 1), y.min(0), y.max(0), color="C1" if style.startswith("C1") else "k", alpha=0.08)
        early[env, label] = {sd: (float(np.mean(v[2:11])), v[0]) for sd, v in runs.items()}
    a.axvspan(2, 10, color="gray", alpha=0.07)
    a.set(title=f"{env}, oracle reward: return per episode (mean over seeds, band min–max)",
          xlabel="episode (0: random actions)", ylabel="return", yscale="symlog" if env == "reacher" else "linear")
    a.legend(fontsize=7)
fig.tight_layout()
plt.show()
SEEDS = ("s0", "s1", "s2")
print(f"{'task':8} {'run':24} " + " ".join(f"{'seed ' + sd[1:]:>9}" for sd in SEEDS)
      + "   (mean return of episodes 2-10)")
for (env, label), v in early.items():
    print(f"{env:8} {label:24} " + " ".join(f"{v[sd][0]:9.1f}" if sd in v else f"{'':9}" for sd in SEEDS))
# the corrected KSRL is more than halfway from random actions to MPC-PSRL, on every seed
for env in ("reacher", "pusher"):
    ks, mp = early.get((env, "KSRL, corrected"), {}), early.get((env, "MPC-PSRL, corrected"), {})
    assert len(ks) == 3 and len(mp) == 3, (env, len(ks), len(mp))
    assert all(ks[sd][0] > (ks[sd][1] + mp[sd][0]) / 2 for sd in ks), (env, ks, mp)
    old = early[env, "KSRL, before the fixes"]
    # ... which the runs before the fixes were not
    assert not all(old[sd][0] > (old[sd][1] + mp[sd][0]) / 2 for sd in old)

# %% [markdown]
# **What the re-runs show.** The collapse is gone. Over episodes 2–10 KSRL now averages −192 / −169 / −170 on the
# reacher (seeds 0–2; before the fixes −1,421 / −1,457 / −1,455, about the random episode's −1,400) against MPC-PSRL's
# −147 / −146 / −146, and −184 / −187 / −182 on the pusher (before: −284 on its one seed; the random episode −280)
# against MPC-PSRL's −154 / −139 / −137. KSRL still trails: with 491 of 4,650 transitions on the reacher its mean over all
# 30 planned episodes is −156 against −139 (mean over the seeds), and with 359 of 3,150 on the pusher −164 against −135 —
# these are tuning seeds, and the claims' runs report on evaluation seeds. The demo (`python3 dev.py demo`, cart-pole, 5 episodes,
# seed 0) now keeps the feature floor of 201 points from the second episode on and returns 83, 147, 34, 148, 46 (last 3:
# 76) against MPC-PSRL's 83, 200, 187, 200, 200 (196): no longer the collapse to 13, but 201 points for 201 features is
# the least a BLR can be fitted on, and five episodes are too few for the size floor to rise above it.

# %% [markdown]
# **Posterior variance and KSD, like for like.** The paper claims KSRL's posterior variance "converges like the dense
# model's". For an unweighted coreset of $n$ of the $N$ transitions, the BLR's epistemic variance scales like $1/n$
# ($\Sigma\approx\sigma^2(Z^\top Z)^{-1}$ and $Z^\top Z$ grows with the points), so it should sit near $N/n$ times the dense
# model's: the claim can only mean the same *decay* at a level $N/n$ higher, not the same value (a weighted coreset, each
# point counted $N/n$ times, would aim at the same value). On the corrected reacher runs, at the last episode:

# %%
print(f"{'seed':>4} {'post_var KSRL / MPC-PSRL':>25} {'N / n':>6} {'ksd_dense KSRL':>15} {'MPC-PSRL':>9} "
      f"{'KSRL post_var, episode 1 -> 30':>31}")
pv = []
for sd in ("s0", "s1", "s2"):
    k = read_metrics(RESULTS / "corrected/reacher/ksrl" / sd)
    m = read_metrics(RESULTS / "corrected/reacher/mpc-psrl" / sd)
    ratio = k[-1]["post_var"] / m[-1]["post_var"]
    Nn = m[-1]["dictionary_size"] / k[-1]["dictionary_size"]
    pv.append((ratio, Nn, k[1]["post_var"] / k[-1]["post_var"], m[1]["post_var"] / m[-1]["post_var"]))
    print(f"{sd:>4} {ratio:25.2f} {Nn:6.2f} {k[-1]['ksd_dense']:15.4f} {m[-1]['ksd_dense']:9.4f} "
          f"{k[1]['post_var']:14.4f} -> {k[-1]['post_var']:.5f}")
# an unweighted coreset: about N/n times the dense variance
assert all(Nn / 3 < ratio < 3 * Nn for ratio, Nn, _, _ in pv)
assert all(dk > 3 and dm > 3 for _, _, dk, dm in pv)                  # and both decay over the run

# %% [markdown]
#
