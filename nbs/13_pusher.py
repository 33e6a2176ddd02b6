# %% [markdown]
# # 7-DOF pusher: the paper's claims, measured
#
# > KSRL against MPC-PSRL, KSRL with networks on all data, SAC and DDPG on the 7-DOF pusher (MuJoCo, 150 steps, 200 planned episodes), with the oracle and the learned reward, on evaluation seeds nobody tuned on; claim → figure → table → caveat.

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
print("\n".join(l for l in spec_text.split("\nname =")[0].splitlines() if l.startswith("#")))   # its header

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
# The claims table for this task (the README's rows for pusher): final return and mean return over all planned episodes
# (IQM [95% interval]), final dictionary size as a share of MPC-PSRL's, total wall-clock, posterior-variance ratio and the
# probability that KSRL's mean return beats MPC-PSRL's (rliable's probability of improvement, with its interval).

# %%
rows = claims_rows(ROOT, TASK)
print(format_claims_rows(rows) if rows else "no finished headline runs committed yet")
q = {(r["reward"], r["algo"]): r for r in rows}
print(paired_text(rows))

# %% [markdown]
# **The model-free baselines** learn from the env's reward with stable-baselines3's defaults, at the same (K + 1) × H steps,
# and once at 10× the steps:

# %%
mf_mean, ref = model_free(ROOT)
print(model_free_text(ROOT, TASK))

# %% [markdown]
# ## Claim (b): wall-clock, under the public training schedule
#
# Under the light schedule (every headline run) training is a small share of an episode, so a smaller dictionary cannot
# save much; under MPC-PSRL's public schedule (100 or 50 epochs over the training set after every episode) training grows
# with the data. The pairs ran side by side on the same machine (the two Ray workers), seed by seed.

# %%
print(public_text(ROOT))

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
wp = which_points_means(ROOT)
for n, v in wp.items():
    print(f"{n:16} mean return {v:7.1f} (seeds 100-102)")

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
