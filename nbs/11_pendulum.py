# %% [markdown]
# # Pendulum swing-up: the paper's claims, measured
#
# > KSRL against MPC-PSRL, KSRL with networks on all data, SAC and DDPG on pendulum swing-up (200 steps, 15 planned episodes), with the oracle and the learned reward, on evaluation seeds nobody tuned on; claim → figure → table → caveat.

# %%
#| hide
from nbdev.showdoc import show_doc

# %%
import tempfile
from pathlib import Path
import numpy as np
import matplotlib.pyplot as plt
import torch
from ksrl.runs import read_metrics, mean_return
from ksrl.report import (HEADLINE, VERDICT_RULES, check_tiny_claims, claim_groups, claims_rows, format_claims_rows,
                         grid_state, model_free, model_free_text, paired_text, plot_task, plot_which_points,
                         public_pairs, public_text, verdicts, which_points_means, which_points_verdict)
torch.set_num_threads(1)
TASK = "pendulum"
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
# The grid is `specs/claims-pendulum.toml` (`ksrl sweep specs/claims-pendulum.toml`): the headline (MPC-PSRL, KSRL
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
# The claims table for this task (the README's rows for pendulum): final return and mean return over all planned episodes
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
assert round(q["oracle", "ksrl"]["size_share"], 2) == 0.11 and q["oracle", "mpc-psrl"]["seeds"] == 5
_keys = [("oracle", "mpc-psrl"), ("oracle", "ksrl"), ("oracle", "ksrl-all-data"),
         ("learned", "mpc-psrl"), ("learned", "ksrl"), ("learned", "ksrl-all-data")]
assert [round(q[k]["mean_value"]) for k in _keys] == [-459, -457, -455, -526, -666, -587]
_keys = [("oracle", "ksrl"), ("learned", "ksrl"), ("learned", "ksrl-all-data")]
assert [round(q[k]["paired"]["mean"], 1) for k in _keys] == [2.4, -140.0, -60.5]
assert q["oracle", "ksrl"]["paired"]["lo"] < 0 < q["oracle", "ksrl"]["paired"]["hi"]
assert q["learned", "ksrl"]["paired"]["hi"] < 0

# %% [markdown]
# **What the headline runs show** (5 evaluation seeds, iCEM at 126 sequences a step, light training schedule):
#
# * **With the oracle reward the paper's claim (a) holds on the pendulum**: KSRL keeps 11% of the transitions (363 of
#   3,200) and its mean return over the planned episodes is MPC-PSRL's (−457 against −459; paired difference +2.4,
#   95% interval [−42.8, +47.5]); every algorithm ends near −360. Networks on all data change nothing here (−455).
# * **With the learned reward it does not**: KSRL's mean return is −666 against MPC-PSRL's −526, lower on every seed
#   (−140.0 [−186.4, −93.6]). Training the networks on all data halves the gap (−587; −60.5, an interval through 0). The
#   final episodes are close (−372 against −362, IQM): KSRL with a learned reward learns more slowly, then catches up.
# * *Caveat.* KSRL's learned reward model is fitted on the dictionary only (the paper's model complexity); both agents
#   share the planner and the model classes, so the gap comes from what the models are fitted on. Five seeds.

# %% [markdown]
# **The model-free baselines** learn from the env's reward with stable-baselines3's defaults, at the same 16 × 200 steps,
# and once at 10× the steps:

# %%
mf_mean, ref = model_free(ROOT)
print(model_free_text(ROOT, TASK))

# %%
#| hide
assert round(mf_mean["sac"]) == -1517 and round(mf_mean["ddpg"]) == -1309      # quoted below
assert [round(float(ref[n][-10:].mean()), 1) for n in ("sac", "ddpg")] == [-346.5, -334.0]

# %% [markdown]
# At the model-based budget SAC (−1517) and DDPG (−1309) are far from every model-based agent (−459 to −666): 16
# episodes are too few for them on the swing-up. Given ten times the steps both reach the model-based agents' final
# level (last 10 episodes: SAC −346.5, DDPG −334.0, against about −360 for the last planned episode of the model-based
# runs).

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
_pub = {a: [r for r in public_pairs(ROOT) if r["algo"] == a] for a in ("ksrl", "mpc-psrl")}
_share = [k["wall_s"] / m["wall_s"] for k, m in zip(_pub["ksrl"], _pub["mpc-psrl"])]
assert [round(x, 2) for x in _share] == [0.42, 0.42, 0.42]
assert [round(r["mean_return"]) for r in _pub["ksrl"]] == [-389, -450, -573]
assert [round(r["mean_return"]) for r in _pub["mpc-psrl"]] == [-386, -529, -628]

# %% [markdown]
# **What the pairs show.** Under the public schedule (100 epochs over the training set after every episode) KSRL's runs
# took 42% of MPC-PSRL's wall-clock in each of the three pairs (63 / 150 s, 68 / 162 s, 73 / 172 s): training costs
# 18–21 s on 363 points against 105–123 s on all the data. Its mean return was not lower: −389 / −450 / −573 against
# MPC-PSRL's −386 / −529 / −628. So on the pendulum claim (b) holds as the paper states it — at the public schedule.
# *Caveat:* under this package's light schedule (the headline runs) the two take about the same time, planning
# dominating; and the pairs ran beside other work (load in `results/claims/machine_load.log`).

# %% [markdown]
# ## Claim (c): posterior variance and KSD
#
# The fourth and fifth panels of the figures above: `post_var` (epistemic variance of Δs at the episode's state-actions
# over the random episode's Var(Δs)) and `ksd_dense` (every dictionary under the same all-data posterior and kernel). The
# table's `post_var` column is KSRL's final value over MPC-PSRL's, seed by seed.

# %%
#| hide
assert round(q["oracle", "ksrl"]["post_var_ratio"], 1) == 8.7
assert round(q["oracle", "ksrl"]["post_var_trend"], 2) == 0.44
assert round(q["oracle", "mpc-psrl"]["post_var_trend"], 2) == 0.08
assert [round(q["oracle", a]["ksd_dense_trend"], 2) for a in ("mpc-psrl", "ksrl")] == [1.07, 1.78]

# %% [markdown]
# **What the curves show.** MPC-PSRL's posterior variance falls by a factor of about 12 over the planned episodes
# (last over first: 0.08), KSRL's by about 2 (0.44), ending 8.7 times MPC-PSRL's (oracle reward). The like-for-like KSD
# rises for both — the all-data posterior it is measured under sharpens as data arrive — but KSRL's rises more (1.78
# against 1.07). KSRL's posterior does not converge like the dense one's on the pendulum either, although its return
# (oracle) is the same.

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
assert [round(wp[n], 1) for n in ("mpc-psrl", "ksrl", "random", "fifo")] == [-459.8, -460.8, -522.2, -924.0]
assert sorted(wp, key=wp.get)[:2] == ["fifo", "random"]
assert max(wp[n] for n in ("zero-sa", "stein-thin", "kcenter")) > wp["kernel-thinning"] > wp["random"]

# %% [markdown]
# **What the rules show** (seeds 100–102, 363 of 3,200 transitions for every rule): here *which* points matters. KSD
# thinning's dictionary (−460.8) does as well as all the data (MPC-PSRL −459.8), and so do the rules that spread the
# kept points over the state-action space or fit the Stein kernel greedily (zero-(s, a) score −463.7, greedy Stein
# thinning −464.3, k-center −466.8); kernel thinning and Compress++ are a little behind (−493.1, −487.8), a random subset
# further (−522.2), and the newest points only (FIFO, −924.0) fail. Unlike on cart-pole, where a random dictionary was
# as good, on the pendulum the choice of points is worth about 60 in return at this size. *Caveat:* three seeds each.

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
