# %% [markdown]
# # Cart-pole swing-up: the paper's claims, measured
#
# > KSRL against MPC-PSRL, KSRL with networks on all data, SAC and DDPG on continuous cart-pole (swing-up, 200 steps, 15 planned episodes), with the oracle and the learned reward, on evaluation seeds nobody tuned on; claim → figure → table → caveat.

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
from ksrl.runs import read_metrics, mean_return
from ksrl.report import (HEADLINE, VERDICT_RULES, check_tiny_claims, claim_groups, claims_rows, format_claims_rows,
                         grid_state, model_free, model_free_text, paired_text, plot_task, plot_which_points,
                         public_pairs, public_text, verdicts, which_points_means, which_points_verdict)
torch.set_num_threads(1)
TASK = "cartpole"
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
# The grid is `specs/claims-cartpole.toml` (`ksrl sweep specs/claims-cartpole.toml`): the headline (MPC-PSRL, KSRL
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
# ### The plan for all four tasks
#
# The whole claims grid, estimated before it ran (`ksrl sweep --dry-run` per spec, from the per-episode times of the
# committed runs; "no estimate" where no earlier run matches a job's task and algorithm). On this 2-core machine the
# specs run in the background through Ray with 2 workers, cart-pole and the pendulum first; the 7-DOF tasks follow
# their planner comparison (`specs/planners-7dof.toml`).

# %%
total = 0.0
for t in ["cartpole", "pendulum", "reacher", "pusher"]:
    _, js = load_spec(Path("..") / "specs" / f"claims-{t}.toml", root=Path("..") / "results" / "claims" / t)
    pl = plan_sweep(js, history=[Path("..") / "results"])
    left = [r for r in pl if r["state"] != "finished"]
    est = sum(r["est_s"] for r in left if r["est_s"] is not None and not math.isnan(r["est_s"])) / 3600
    none = sum(r["est_s"] is None or math.isnan(r["est_s"]) for r in left)
    total += est
    print(f"{t:9} {len(pl):4d} jobs, {len(pl) - len(left):4d} finished; {est:6.1f} single-core hours left"
          + (f" (+ {none} jobs with no estimate)" if none else ""))
print(f"all      {total:6.1f} single-core hours left, {total / 2:.1f} h on 2 workers")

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
    else:
        print(f"{reward} reward: no finished headline runs committed yet (ksrl sweep specs/claims-{TASK}.toml)")

# %% [markdown]
# The claims table for this task (the README's rows for cartpole): final return and mean return over all planned episodes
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
assert [round(q[k]["mean_value"], 1) for k in [("oracle", "mpc-psrl"), ("oracle", "ksrl"), ("learned", "mpc-psrl"),
        ("learned", "ksrl"), ("learned", "ksrl-all-data")]] == [172.4, 148.5, 48.4, 18.5, 38.2]
assert [round(q[k]["paired"]["mean"], 1)
        for k in [("oracle", "ksrl"), ("learned", "ksrl"), ("learned", "ksrl-all-data")]] == [-23.9, -29.8, -10.1]
assert q["learned", "ksrl"]["paired"]["hi"] < 0 < q["oracle", "ksrl"]["paired"]["hi"]
assert round(q["oracle", "ksrl"]["post_var_ratio"]) == 23 and round(q["oracle", "ksrl"]["ksd_dense_trend"], 2) == 1.32

# %% [markdown]
# **What the headline runs show** (5 evaluation seeds, iCEM at 126 sequences a step, light training schedule):
#
# * **With the oracle reward, KSRL keeps 11% of the transitions (363 of 3,200) and every algorithm ends at the maximum
#   return**, but KSRL gets there later: its mean return over the 15 planned episodes is 148.5 against MPC-PSRL's 172.4
#   (means over seeds), a paired difference of −23.9 with a 95% interval of [−57.7, +9.9]. One seed (101) lags far
#   behind. Training the networks on all data (KSRL, networks on all data) does not close the gap with the oracle reward.
# * **With the learned reward every agent does badly** on these seeds with this planner — MPC-PSRL's mean return is
#   48.4 — and KSRL (18.5) is below MPC-PSRL on every seed: −29.8 [−47.3, −12.4]. Its all-data variant is closer (38.2;
#   −10.1, an interval through 0).
# * *Caveat.* The planner was chosen with the oracle reward (05_planning). Cart-pole's learned reward fits the sparse 0/1
#   env reward, and on the tuning seeds with the light CEM MPC-PSRL's learned-reward runs reached about 150 over their
#   last 3 episodes (the appendix below): iCEM at 126 sequences may simply be too few for a sparse reward. The
#   learned-reward rows compare two weak agents; they do not say the paper's learned-reward result fails on its own
#   planner. Five seeds give wide intervals: the oracle difference is not significant either way.

# %% [markdown]
# **The model-free baselines** learn from the env's 0/1 reward (the one cart-pole's learned-reward agents fit) with
# stable-baselines3's defaults, at the same 16 × 200 steps, and once at 10× the steps:

# %%
mf_mean, ref = model_free(ROOT)
print(model_free_text(ROOT, TASK))
assert round(mf_mean["sac"], 1) == 47.3 and round(mf_mean["ddpg"], 1) == 23.6      # quoted below
assert int(np.flatnonzero(ref["sac"] >= 200)[0]) == 17 and (ref["sac"][-10:] == 200).all()
assert round(float(ref["ddpg"][-10:].mean()), 1) == 8.6

# %% [markdown]
# SAC at the model-based budget (47.3) is where MPC-PSRL is with a learned reward (48.4) and far below it with the oracle
# reward (172.4); given ten times the steps SAC solves the task (first 200 at episode 17, 200 in every one of its last 10
# episodes), DDPG does not (8.6 over its last 10). The model-based
# agents' lead over SAC on these seeds, with this planner, comes with the oracle reward.

# %% [markdown]
# ## Claim (b): wall-clock, under the public training schedule
#
# Under the light schedule (every headline run) training is a small share of an episode, so a smaller dictionary cannot
# save much; under MPC-PSRL's public schedule (100 or 50 epochs over the training set after every episode) training grows
# with the data. The pairs ran side by side on the same machine (the two Ray workers), seed by seed.

# %%
print(public_text(ROOT))

# %% [markdown]
# **What the pairs show.** Under the public schedule KSRL's runs took 27–48% of MPC-PSRL's wall-clock (70 / 144 s,
# 85 / 318 s, 102 / 346 s), because training — 100 epochs over the training set after every episode — costs 15–23 s on
# KSRL's 363 points against 91–201 s on all 3,200. KSRL's mean return was lower on all three seeds (166.5 / 129.9 / 164.4
# against 173.7 / 171.6 / 176.5). *Caveat:* the pairs overlapped only partly (printed above) and the machine's load moved
# between 2 and 11 while they ran (`results/claims/machine_load.log`), so single ratios carry that noise; under the light
# schedule (the headline runs) training is a small part of an episode and planning, the same for both, dominates.

# %% [markdown]
# ## Claim (c): posterior variance and KSD
#
# The fourth and fifth panels of the figures above: `post_var` (epistemic variance of Δs at the episode's state-actions
# over the random episode's Var(Δs)) and `ksd_dense` (every dictionary under the same all-data posterior and kernel). The
# table's `post_var` column is KSRL's final value over MPC-PSRL's, seed by seed.

# %% [markdown]
# **What the curves show.** MPC-PSRL's posterior variance falls by a factor of about 25 over the 15 episodes and its
# like-for-like KSD falls too; KSRL's posterior variance falls by only about half (it ends 23 times MPC-PSRL's, with the
# oracle reward) and its like-for-like KSD *rises* (last over first planned episode: 1.32) — the dictionary kept at the
# size floor drifts away from the posterior of all the data. So KSRL's posterior does not converge like the dense one's
# here; its final KSD is within 2× of MPC-PSRL's only because both are small numbers on a log scale.

# %% [markdown]
# ## Which points, at KSRL's size
#
# Every rule keeps exactly KSRL's number of transitions each episode; only *which* differs. If the rules all return about
# the same, it is the size, not KSD's choice, that matters.

# %%
if claim_groups(ROOT, "which-points"):
    fig = plot_which_points(ROOT, TASK)
    plt.show()
else:
    print("no finished which-points runs committed yet")

# %%
wp = which_points_means(ROOT)
for n, v in wp.items():
    print(f"{n:16} mean return {v:7.1f} (seeds 100-102)")
assert round(wp["ksrl"], 1) == 138.1 and round(wp["random"], 1) == 155.0 and round(wp["mpc-psrl"], 1) == 166.4
assert sorted(wp, key=wp.get)[:2] == ["fifo", "ksrl"]        # the two lowest: the newest points, and KSD thinning
assert round(wp["zero-sa"], 1) == 143.2

# %% [markdown]
# **What the rules show** (seeds 100–102, 363 of 3,200 transitions for every rule): KSD thinning's dictionary (138.1) does
# worse than a uniformly random one of the same size (155.0), worse than kernel thinning, k-center, Compress++ and
# greedy Stein thinning on the same Stein kernel, and is beaten only by keeping the newest points (FIFO); the joint
# kernel with an exactly-zero (s, a) score (143.2) sits next to it. On cart-pole it
# is the *size* of the dictionary that matters — every rule at 363 points stays within 33 of MPC-PSRL's 166.4 — not
# which points KSD's greedy removal picks. *Caveat:* three seeds each; the spread between seeds (seed 101 is the hard one
# for every rule) is as large as the gaps between rules.

# %% [markdown]
# ## Verdicts
#
# By the rules stated at the top, from the committed runs (a claim is "not measured" where its runs are missing):

# %%
for c, (verdict, why) in verdicts(rows).items():
    print(f"({c}) {verdict}: {why}")
print("(which points) {}: {}".format(*which_points_verdict(ROOT)))

# %% [markdown]
# ## Appendix: the runs, and how the configuration was found
#
# Everything below is drawn from run folders committed under `results/agents/` (their `metrics.csv` and `config.json`,
# which records the commit that made them), produced by these commands:
#
# ```bash
# .venv/bin/ksrl sweep specs/floor.toml    # cart-pole, oracle reward: the floor sweep
# .venv/bin/ksrl sweep specs/agents.toml   # the other environments, the learned reward
# .venv/bin/ksrl sweep specs/fixes.toml    # the fixes tried for the targets first missed
# ```
#
# Both use a lighter planner than the paper's (`LIGHT_CEM`: popsize 100, 10 elites, horizon 20, 3 iterations, against
# 500/50/30/5 for cart-pole): one planning step then costs ≈ 20 ms instead of ≈ 210 ms on one core of this machine,
# which is what makes ~65 runs fit on two cores. Rerunning a command skips finished runs and resumes interrupted ones.

# %%
import types
from ksrl.agent import (EPISODES, SCHEDULES, PSRLAgent, ThinConfig, default_config, points_and_scores, size_floor,
                        stein_matrix)
from ksrl.envs import reward_fn
from ksrl.runs import (read_metrics, mean_return, first_at, last_return, paired_difference, THRESHOLDS, read_config,
                       load_agent, _atomic_write)
from ksrl.report import (run_dirs, floor_sweep_table, plot_floor_sweep, env_table, format_env_table, summarize,
                         format_summary, schedule_split, format_schedule_split, which_points, learned_reward_probe,
                         plot_runs)
RESULTS = Path("..") / "results" / "agents"     # the committed tuning runs (seeds 0-2), from nbs/

# %%
sweep_root = RESULTS / "cartpole-floor"
if run_dirs(sweep_root):
    fig, tab = plot_floor_sweep(sweep_root)
    print(f"{'algo':9} {'c':>5} {'α':>4} {'seeds':>5} {'ep':>3} {'final |D|':>9} {'last-3 return (min..max)':>26} "
          f"{'mean, all ep.':>13} {'first ≥ 150':>11} {'wall min':>8}")
    for r in tab:
        print(f"{r['algo']:9} {r['c'] if r['c'] is not None else '':>5} "
              f"{r['alpha'] if r['alpha'] is not None else '':>4} {r['seeds']:5d} "
              f"{r['episodes']:3d} {r['size']:9.0f} {r['ret']:10.1f} ({r['ret_min']:5.1f}..{r['ret_max']:5.1f}) "
              f"{r['mean_ret']:13.1f} {r['first_at']:11.1f} {r['wall'] / 60:8.2f}")
    on = [(r["dictionary_size"] == min(r["floor"], r["transitions"]))
          for d in run_dirs(sweep_root / "ksrl") for r in read_metrics(d)[1:]]
    print(f"KSRL episodes that ended on the size floor: {sum(on)} of {len(on)}")
else:
    print(f"no runs under {sweep_root} yet: run the sweep command above")

# %% [markdown]
# **What the floor sweep shows** (cart-pole, oracle reward, 15 episodes after the random one, 3 seeds; MPC-PSRL ends with
# all 3,200 transitions):
#
# * **The floor's constant and α set the size, and the size sets the return.** Every KSRL run ended exactly on its floor:
#   the KSD budget never stopped thinning earlier. Below ≈ 150 points the agent does not learn to balance (α = 0:
#   17–81 points, returns 14–63); from ≈ 360 points on it matches MPC-PSRL.
# * **KSRL reaches MPC-PSRL's return with 11% of its data**: $c=0.3$, $\alpha=\tfrac12$ keeps 363 transitions and returned
#   200 over the last 3 episodes on all 3 seeds, as MPC-PSRL did. That is the default (`ThinConfig`): the smallest
#   dictionary in the sweep whose every seed matched MPC-PSRL. The paper's "≈ 80% smaller model at equal return"
#   holds here, and more — *if* the floor is set for it; the theory's own floor ($c=1$ with $f$ in episodes, evaluated at
#   $k+1=16$: 14 points after 15 episodes) is far too small to learn from.
# * **Which points KSD keeps matters, a little, at and above ≈ 360 points**: at the same sizes, a random subset returned
#   186 (min 157 over seeds) at 363 points and 183 (min 149) at 605, against KSRL's 200 and 192. At 121 points
#   random did better (145 vs 114): there KSRL's seeds split (24 to 164).
# * **α matters only through the size it implies.** Points of different α at similar sizes (α = 0, $c=1$: 161 points,
#   178; α = ½, $c=0.1$: 121 points, 114) lie on one noisy curve.
#
# The next cell shows *why* the score matters this much: on the data of a finished MPC-PSRL run, the **conditional**
# (unbiased) KSD keeps a tight cluster of states (spread about half the data's) and a model refitted on it is
# 15–150 times worse (one-step error) than one refitted on a random subset of the same size; the **joint** (paper-literal, biased)
# score keeps points spread *wider* than the data and its refitted model is as good as or better than random. The
# reason is in the Stein kernel: with the operator on $e$ only, isolated points cost their diagonal $k_0(h,h)>0$ while
# neighbours can cancel each other (negative cross terms), so greedy removal strips the periphery first. The joint
# score's $(s,a)$ part, $\nabla_{s,a}\log p(e\mid s,a)$, is large where the predictive variance changes fast — at the edge
# of the data — so it protects exactly those points. An unbiased discrepancy is not what makes a good coreset for
# *learning*; the partial sweep with the conditional score (seed 0, `results/agents/cartpole-floor-conditional`)
# returned 34 at 121 points and 119 at 363, against the joint score's 114 and 200.

# %% [markdown]
# ### Every environment: returns against the targets, and where the time goes
#
# The targets this package set its agents, each over the last episodes of 3 seeds (mean over seeds): cart-pole
# ≥ 150 over the last 3 with the oracle and with the learned reward; pendulum better than −400 over the last 3; reacher
# better than −60 over the last 5 (30 episodes); the pusher's learning curve over 20 episodes (one seed; its 200 episodes
# belong to the experiments). The time split is the total over a run, mean over seeds. Beside last-$k$, every table
# reports the mean return over all planned episodes (cart-pole's oracle return saturates at 200, so last-3 cannot rank
# methods; the mean over episodes is the regret the theory bounds) and the first episode at the task's threshold
# (`THRESHOLDS`). On cart-pole, **oracle and learned rewards are not the same task**: the oracle planner is given the
# shaped $\cos\theta-0.01x^2$, the learned reward model fits the sparse 0/1 env reward; returns are always the env's.

# %%
tab = env_table([RESULTS, RESULTS / "envs"])
print(format_env_table(tab) if tab else "no runs yet: ksrl sweep specs/floor.toml and specs/agents.toml")

# %% [markdown]
# **What the table shows** (3 seeds, the pusher and the paper-CEM reacher 1; `LIGHT_CEM` planner unless said; the
# tables are recomputed from the committed runs each time this notebook runs):
#
# * **Cart-pole, oracle reward: both targets met.** KSRL 200 over the last 3 episodes on every seed with 363 of 3,200
#   transitions (11%; target ≤ 25%), MPC-PSRL 200.
# * **Pendulum: met with a 30-step look-ahead.** With MPC-PSRL's public horizon of 30 (`pendulum-horizon-30`, `specs/fixes.toml`
#   item 2) MPC-PSRL reaches −362 and KSRL −379 over the last 3 (worst seeds −366 and −395), KSRL with 363 of 3,200
#   transitions. With 20 steps (1 s of look-ahead) neither did (−615 and −770), nor with the paper's pendulum CEM
#   (100/5/20/5: −942 and −881): a swing-up needs more than a second of planning, whatever the population.
# * **Reacher: met with the paper's CEM** (400/40/25/5, seed 0, `envs-paper-cem/reacher`, `specs/fixes.toml` item 3): MPC-PSRL
#   −40.6 and KSRL −43.1 over the last 5 of 30 (MPC-PSRL's public log: −30.5 over its last 10), KSRL with 491 of 4,650
#   transitions (11%). With `LIGHT_CEM` (100 samples for a 7 × 20-dimensional plan) both plateaued at −136 and −142: the
#   planner was the limit. One seed only: a 30-episode run at the paper's CEM costs 28–42 minutes on one core.
# * **Cart-pole, learned reward: MPC-PSRL 150 (just at the target; worst seed 113); KSRL met only with its networks trained
#   on all data** — 174 (seeds 121–200) with the conditional score, 363 of 3,200 transitions (11%) holding the dynamics
#   posterior. With every model on the dictionary, as the paper defines KSRL, not met: 16 at the defaults, at best 113 (the
#   conditional score at the floor $c=1$, 38% of the data, over the 25% allowed). The
#   figure at the end of this notebook has every configuration; the probe there locates the cause: refitting on a
#   finished MPC-PSRL run's data, planning with dynamics *and* reward fitted on a KSD-thinned subset of 363 returns 23
#   (KSRL's own level), dynamics on the subset and the reward on all data 53, the reward on the subset 97, and a *random*
#   subset of the same size for the dynamics 138, against 158 with everything. KSD thinning (joint score) keeps the
#   spread-out, post-failure states: 1.1% of its points carry reward 1 against 43% of the data. So both halves of the
#   model suffer, the dynamics most: a coreset chosen for the dynamics' KSD is a bad coreset for finding the reward.
# * **Pusher (20 episodes, 1 seed):** both learn (−280 random to −117 MPC-PSRL, −138 KSRL, mean of the last 5); KSRL
#   starts learning later (episode ≈ 11), as on the reacher.
# * **Wall-clock: KSRL is not faster.** Planning is 85–90% of every run and costs the same whatever the dictionary.
#   KSRL's training is cheaper (reacher: 18 s against 33 s in total), its thinning costs 1–2 s per run, and the totals
#   come out about equal (reacher 3.92 against 3.93 minutes; pendulum, horizon 30: 1.97 against 2.14). Where KSRL's
#   planning looked slower (cart-pole 1.57 against 1.27 minutes in the sweep; the paper-CEM reacher 2,459 s against 1,616 s),
#   the runs shared the machine with other work: within one sweep KSRL's step varied from 15 to 57 ms between episodes and
#   seeds, and on the same states, interleaved, KSRL's and MPC-PSRL's sampled models plan in the same time
#   (`tools/plan_step_probe.py` on the learned-reward checkpoints prints the per-step times; no cell here reruns it). The paper's "up to 50% less wall-clock" does not hold here: the
#   model's size is not what the time is spent on.
#
# Two ablations of KSRL on cart-pole at the defaults (`specs/ablations.toml`, 3 seeds): the conditional score instead of
# the joint one returned 156 (worst seed 119) against 200; training the network on all data, the BLR on the dictionary
# (`net_data="all"`), returned 177 (worst 159) — it did not help, so the results use the dictionary for both, as the paper does.

# %% [markdown]
# ### The training schedule, and where the time goes
#
# Under the light schedule training is a few seconds per run, and planning — the same for any dictionary — is nearly all
# the time. Under the public schedule (100 epochs on cart-pole, 50 on the 7-DOF tasks, over the training set after every
# episode) training grows with the dictionary, and the pusher's MPC-PSRL trains on up to 30,000 transitions. `schedule_split`
# measures one episode's parts at given data sizes, for MPC-PSRL (trained on all $n$ transitions) and for KSRL (trained on
# its floor, thinning $|\mathcal D|+H$ candidates): network and BLR training under each schedule, KSD thinning, and the
# planning of one episode ($H$ steps at the measured time per step). The metrics (`ksd_dense`, `post_var`) are excluded
# from the run's wall-clock. Rows are appended to a JSON file as they finish, so an interrupted measurement resumes.

# %%
tiny_split = schedule_split("cartpole", sizes=(400,), plan_steps=2,
                            cem=dict(popsize=20, elites=4, horizon=5, iterations=2), progress=False)
print(format_schedule_split(tiny_split))
assert {(r["schedule"], r["algo"]) for r in tiny_split} == {(a, b) for a in SCHEDULES for b in ("mpc-psrl", "ksrl")}
assert all(r["dictionary"] <= r["n"] for r in tiny_split) and {r["epochs"] for r in tiny_split} == {5, 100}
split_file = Path("..") / "results" / "bench" / "schedule_split.json"   # python tools/schedule_split.py (full sizes)
if split_file.exists():
    split = json.loads(split_file.read_text())
    print(f"\n{split[0]['env']}, random transitions, 1 torch thread, planner {split[0]['planner']} "
          f"(tools/schedule_split.py):")
    print(format_schedule_split(split))

# %% [markdown]
# **What it shows** (the pusher, `tools/schedule_split.py` at commit 03e1f22, 1 torch thread, `LIGHT_CEM`; the machine was
# shared, load average 3.9–6.6 on 2 cores, so absolute seconds are 2–3× a quiet machine's; each MPC-PSRL row and its KSRL
# row ran back to back at the same load). Planning costs the same for both, 22 s an episode here. Training does not:
#
# * under the **light** schedule MPC-PSRL's training grows from 2.5 s (1,500 transitions) to 90 s (30,000), KSRL's from
#   2.2 to 4.8 s on its floor of 201 to 2,196 points, so late in a pusher run KSRL's episode costs **25%** of MPC-PSRL's;
# * under the **public** schedule (50 epochs over the training set) MPC-PSRL trains 27 s at 1,500 and 622 s at 30,000
#   transitions an episode, KSRL 6 and 34 s: KSRL's episode costs 58%, 34% and **9%** of MPC-PSRL's at the three sizes.
#
# So the wall-clock claim ("up to 50% less") can hold — but only where training, not planning, dominates: on long runs
# with growing data, and more so under the public schedule. On cart-pole's 3,200 transitions, under the light schedule,
# training is a few seconds a run (6.5 s for MPC-PSRL, seed 0) and planning is everything. Under the public schedule the
# cart-pole pair (`specs/corrected.toml` item 4, seed 0, the two runs side by side on the two cores) trained 106 s (MPC-PSRL)
# against 20 s (KSRL) and planned 61 against 70 s: KSRL's run took 92 s, **55%** of MPC-PSRL's 168 s — but returned a mean
# of 98 over the 15 episodes against 173: 100 epochs an episode on 363 points fit the dictionary, not the task. The claims'
# runs measure both schedules side by side on every task.

# %%
paper_cem = env_table([RESULTS / "envs-paper-cem"])
if paper_cem:
    print("with the paper's CEM (pendulum 100/5/20/5, reacher 400/40/25/5):")
    print(format_env_table(paper_cem))
for name in ["cartpole-conditional-score", "cartpole-net-on-all-data", "cartpole-learned-reward-on-all-data",
             "cartpole-learned-reward-r-in-h", "cartpole-learned-reward-net-on-all-data"]:
    rows = summarize(run_dirs(RESULTS / "envs" / name))
    if rows:
        print(name)
        print(format_summary(rows))

# %%
for task in ["cartpole-learned-reward", "pendulum", "pendulum-horizon-30", "reacher", "pusher",
             "../envs-paper-cem/reacher"]:
    dirs = run_dirs(RESULTS / "envs" / task)
    if dirs:
        plot_runs(dirs, title=f"{task}, tuning seeds, LIGHT_CEM unless the folder says the paper's CEM: "
                              "per-episode curves, mean ± std over seeds")
        plt.show()

# %% [markdown]
# ### A KSD budget that binds
#
# Every run above used `eps_scale = 1`, and every KSRL episode ended on its size floor: as run, KSRL was greedy KSD removal
# down to a size schedule. Here the budget $\epsilon_k=\epsilon_0k^{-(1+\alpha)}$, $\epsilon_0$ = `eps_scale` × the mean Stein
# diagonal, goes over five decades at the lowest floor ($c=0.05$, so the feature floor of 201 points is the real minimum),
# on cart-pole with the oracle reward, 3 tuning seeds (`specs/corrected.toml`, item 2), beside the floor-set default
# ($c=0.3$) and MPC-PSRL:

# %% [markdown]
# *Which code made them.* Some of the runs of `results/agents/corrected/cartpole-eps` and `cartpole-rules` record "<commit>+dirty": files outside `ksrl/` (notebooks, tests) had
# uncommitted edits when they started. Each records `code_differs_from_head: false` and a `code_hash` equal to the hash
# of its commit's `ksrl/*.py` (recomputed from git history by
# `tests/test_repo.py::test_runs_with_a_dirty_commit_were_made_by_that_commits_ksrl`), so each ran exactly the package
# code of the commit it names. The cell lists them.

# %%
for cfg_path in sorted((Path("..") / "results" / "agents" / "corrected").glob("cartpole-*/*/s*/config.json")):
    meta = json.loads(cfg_path.read_text())
    if meta["commit"].endswith("+dirty"):
        assert meta["code_differs_from_head"] is False
        print(f"{cfg_path.parent.relative_to(Path('..') / 'results' / 'agents')}: {meta['commit'][:8]}+dirty, "
              f"code hash {meta['code_hash']}")


# %%
def group_stats(sub, env="cartpole") -> dict:
    "Summary of the finished runs (all the task's planned episodes) under `sub`."
    runs = [rows for rows in (read_metrics(d) for d in run_dirs(RESULTS / sub)) if len(rows) >= EPISODES[env] + 1]
    if not runs:
        return {}
    on_floor = [r["dictionary_size"] == min(r["floor"], r["transitions"]) for rows in runs for r in rows[1:]]
    return dict(seeds=len(runs), size=float(np.mean([rows[-1]["dictionary_size"] for rows in runs])),
                last3=float(np.mean([last_return(rows, 3) for rows in runs])),
                mean_all=float(np.mean([mean_return(rows) for rows in runs])),
                first=(float(np.nanmean([first_at(rows, THRESHOLDS[env]) for rows in runs]))
                       if any(not math.isnan(first_at(rows, THRESHOLDS[env])) for rows in runs) else math.nan),
                on_floor=float(np.mean(on_floor)), ksd_dense=float(np.mean([rows[-1]["ksd_dense"] for rows in runs])),
                mean_all_seeds=[mean_return(rows) for rows in runs],
                wall=float(np.mean([sum(r["wall_s"] for r in rows) for rows in runs])))

EPS = [0.0001, 0.001, 0.01, 0.1, 1]
eps_rows = {f"eps_scale {e:g}": group_stats(f"corrected/cartpole-eps/ksrl-eps{e:g}") for e in EPS}
eps_rows["floor-set default, c = 0.3"] = group_stats("corrected/cartpole-eps/ksrl-c0.3")
eps_rows["MPC-PSRL"] = group_stats("corrected/cartpole-eps/mpc-psrl")
print(f"{'KSRL (c = 0.05 unless said)':28} {'seeds':>5} {'final |D|':>9} {'episodes on the floor':>21} {'last-3':>7} "
      f"{'mean, all':>9} {'first ≥ 150':>11}")
for name, r in eps_rows.items():
    if r:
        print(f"{name:28} {r['seeds']:5d} {r['size']:9.0f} {r['on_floor']:21.0%} {r['last3']:7.1f} "
              f"{r['mean_all']:9.1f} {r['first']:11.1f}")
done_eps = [e for e in EPS if eps_rows[f"eps_scale {e:g}"]]
print("budgets with finished runs:", done_eps, "seeds:", {e: eps_rows[f"eps_scale {e:g}"]["seeds"] for e in done_eps})
# the budget never binds: every run ends every episode on its floor, and runs of one seed are the same run, draw for draw
assert len(done_eps) >= 2 and all(eps_rows[f"eps_scale {e:g}"]["on_floor"] == 1.0 for e in done_eps)
for sd in range(3):
    per = [read_metrics(RESULTS / f"corrected/cartpole-eps/ksrl-eps{e:g}/s{sd}") for e in done_eps
           if (RESULTS / f"corrected/cartpole-eps/ksrl-eps{e:g}/s{sd}/metrics.csv").exists()]
    per = [rows for rows in per if len(rows) == 16]
    assert len({tuple(r["return"] for r in rows) for rows in per}) <= 1


# %% [markdown]
# Every budget gives **the same run**, draw for draw (five budgets × 3 seeds): the budget never stopped a removal. The reason is in what
# greedy removal does to the V-statistic. The budget lets thinning go on while $\mathrm{KSD}^2$ of the rest stays below
# $\rho^2+\epsilon$, $\rho^2$ the candidates' own $\mathrm{KSD}^2$; but each greedy step removes the point whose removal
# *lowers* $\mathrm{KSD}^2$ most, and on these data that lowers it all the way down to the floor. So no $\epsilon\ge0$ can
# bind above the floor: the path of $\mathrm{KSD}^2$ against the size, on the candidates of a short cart-pole run, falls
# below $\rho^2$ at once and climbs back above it only far below the feature floor:

# %%
def ksd2_path(K) -> np.ndarray:
    "KSD² (V-statistic) of the rest after each greedy removal, from all n points down to 2: entry i is the size n - i."
    K = np.asarray(K, dtype=np.float64)
    n = len(K)
    r, diag, alive = K.sum(1), np.diag(K).copy(), np.ones(n, dtype=bool)
    total, out = r.sum(), [r.sum() / n ** 2]
    for size in range(n - 1, 1, -1):
        gain = np.where(alive, 2 * r - diag, -np.inf)            # Σ' = Σ - (2 r_j - K_jj): remove the largest gain
        j = int(np.argmax(gain))
        total -= gain[j]
        alive[j] = False
        r = r - K[:, j]
        out.append(total / size ** 2)
    return np.array(out)

ag_path = PSRLAgent(default_config("cartpole", "mpc-psrl", episodes=3,
                                   cem=dict(popsize=30, elites=5, horizon=10, iterations=2)))
for _ in range(4):                                        # the random episode and 3 planned ones: 800 candidates
    ag_path.run_episode()
D_ = ag_path.data
ag_path.model.fit_posterior_transitions(D_["S"], D_["A"], D_["S2"])
K_path = stein_matrix(*points_and_scores(ag_path.model, D_["S"], D_["A"], D_["S2"], "joint"), 4,
                      ThinConfig()).numpy()
path = ksd2_path(K_path)
sizes = len(K_path) - np.arange(len(path))
above = sizes[path > path[0]]
first_above = int(above.max()) if len(above) and above.max() < len(K_path) else None
floor_here = size_floor(ThinConfig(), 4, len(K_path), features=201)
fig, ax = plt.subplots(figsize=(7, 3.6))
ax.plot(sizes, path, label="KSD² of the rest, greedy removal")
ax.axhline(path[0], color="k", ls="--", lw=1, label="ρ², the candidates' KSD²")
ax.axvline(floor_here, color="C2", ls=":", label=f"KSRL's floor here ({floor_here})")
ax.set(xscale="log", yscale="log", xlabel="dictionary size (points kept)", ylabel="KSD² (V-statistic)",
       title=f"cart-pole, {len(K_path)} candidates: KSD² along greedy removal")
ax.legend(fontsize=7)
fig.tight_layout()
plt.show()
print(f"KSD² of all {len(K_path)} candidates {path[0]:.4f}; minimum {path.min():.4f} "
      f"at {sizes[path.argmin()]} points; "
      f"at the floor ({floor_here}) {path[sizes == floor_here][0]:.4f}; "
      f"above ρ² again only below {first_above} points")
# at the floor the rest's KSD² is still below the candidates': no ε ≥ 0 binds
assert path[sizes == floor_here][0] < path[0]
assert first_above is not None and first_above < floor_here / 2

# %% [markdown]
# ### Which points: the joint score against what it reduces to
#
# At KSRL's size (the floor-set default, $c=0.3$: 363 of 3,200 transitions at the end), five ways to choose the dictionary
# (`specs/corrected.toml`, item 3; cart-pole, oracle reward, 3 tuning seeds): the joint score (KSRL's default), the
# same kernel with an exactly-zero $(s,a)$ score, farthest-point selection on $(s,a)$ with no Stein kernel, the conditional
# score, and a uniformly random subset. `ksd_dense` is the like-for-like KSD of each final dictionary:

# %%
rule_rows = {"KSRL, joint score": group_stats("corrected/cartpole-eps/ksrl-c0.3"),
             "zero (s, a) score": group_stats("corrected/cartpole-rules/zero-sa"),
             "k-center on (s, a)": group_stats("corrected/cartpole-rules/kcenter"),
             "conditional score": group_stats("corrected/cartpole-rules/conditional"),
             "random subset": group_stats("corrected/cartpole-rules/random"),
             "MPC-PSRL (all data)": eps_rows["MPC-PSRL"]}
print(f"{'rule':22} {'seeds':>5} {'final |D|':>9} {'last-3':>7} {'mean, all':>9} {'first ≥ 150':>11} "
      f"{'ksd_dense':>9} {'vs joint: paired diff. of mean, all [95%]':>42}")
for name, r in rule_rows.items():
    if not r:
        continue
    j = rule_rows["KSRL, joint score"]
    pd_ = (paired_difference(r["mean_all_seeds"], j["mean_all_seeds"])
           if j and r is not j and len(r["mean_all_seeds"]) == len(j["mean_all_seeds"]) >= 2 else None)
    diff = f"{pd_['mean']:+7.1f} [{pd_['lo']:+7.1f}, {pd_['hi']:+7.1f}]" if pd_ else ""
    print(f"{name:22} {r['seeds']:5d} {r['size']:9.0f} {r['last3']:7.1f} {r['mean_all']:9.1f} {r['first']:11.1f} "
          f"{r['ksd_dense']:9.4f} {diff:>42}")
if all(rule_rows[k] and rule_rows[k]["seeds"] == 3 for k in rule_rows):
    # every rule at the same size
    assert len({round(rule_rows[k]["size"]) for k in rule_rows if k != "MPC-PSRL (all data)"}) == 1
else:
    print("not every rule has its 3 finished runs yet:", {k: v.get("seeds", 0) for k, v in rule_rows.items()})


# %% [markdown]
# **What the rules show** (tuning seeds, 363 of 3,200 transitions for every rule): the joint score — KSRL's default —
# does *not* beat what it reduces to. Over all 15 planned episodes it averages 121 (174, 41, 149: seed 1 never balances),
# the zero-$(s,a)$-score kernel 141, the conditional score 140, while farthest-point selection on $(s,a)$, with no Stein
# kernel at all, averages 162 and a uniformly random subset 161, against MPC-PSRL's 181 on all the data. With three seeds
# the paired intervals are wide (k-center minus joint: +40, 95% interval −139 to +220), so the ranking is a tendency, not
# a result; what they do rule out is that KSD's choice of points is what makes a 363-point dictionary work. The paper's
# score is, at best, a space-filling design criterion here — and a plain space-filling rule does as well without it.

# %% [markdown]
# ### Which points does KSD thinning keep?
#
# A controlled look at one thinning step, free of the feedback loop of a run: take the data and the model of a finished
# MPC-PSRL run (all 3,200 transitions, the model fitted on all of them), thin the data to a given size with KSD
# thinning (the agent's `thin`) and, for comparison, uniformly at random; then compare the kept points' residuals
# $|e|$ and states with the data's, and refit a fresh model on each subset and measure its one-step error on all the
# data (the subset's own points included, so the random subset is not favoured by seeing more of the data's regions).

# %%
def saved_summary(path, compute):
    """A small JSON summary of runs: read from `path` when it is there, else `compute()`d (which needs the runs'
    checkpoints, kept only while a run is unfinished) and saved. Finished runs keep metrics.csv, config.json and such
    summaries."""
    path = Path(path)
    if path.exists():
        return json.loads(path.read_text())
    out = compute()
    _atomic_write(path, lambda p: p.write_text(json.dumps(out, indent=1)))
    return out

ckpt_run = RESULTS / "cartpole-floor" / "mpc-psrl" / "s0"
wp_rows = saved_summary(RESULTS / "cartpole-floor" / "which_points.json",    # computed from ckpt_run's checkpoint
                        lambda: [{**which_points(ckpt_run, size, tc=ThinConfig(score=score)), "score": score,
                                  "requested": size}
                                 for score in ("conditional", "joint") for size in (121, 605)])
wp = {(r["score"], r["requested"]): r for r in wp_rows}
print(f"{'score':12} {'size':>5} {'mean |e| kept':>13} {'(all)':>6} {'state spread kept (x, xdot, th, thdot)':>40} "
      f"{'refit error':>11}")
for (score, size), r in wp.items():
    print(f"{score:12} {size:5d} {r['absE_ksd']:13.3f} {r['absE_all']:6.3f} {str(r['state_spread_ksd']):>40} "
          f"{r['refit_error_ksd']:11.4f}")
    if score == "joint":
        print(f"{'random':12} {size:5d} {r['absE_random']:13.3f} {r['absE_all']:6.3f} "
              f"{str(r['state_spread_random']):>40} {r['refit_error_random']:11.4f}")
print(f"{'all data':12} {r['n']:5d} {'':13} {'':6} {str(r['state_spread_all']):>40}")
for size in (121, 605):   # the conditional KSD keeps a cluster; its refitted model is far worse than a random subset's
    assert wp["conditional", size]["refit_error_ksd"] > wp["conditional", size]["refit_error_random"]
    assert np.mean(wp["conditional", size]["state_spread_ksd"]) < np.mean(wp["conditional", size]["state_spread_all"])

# %% [markdown]
# **KSRL with the learned reward.** KSD thinning looks at the dynamics only. In cart-pole the reward is 1 until the pole
# falls or the cart leaves the track and 0 afterwards (absorbing), and most of what an agent that fails sees is the
# far-away drift after a failure — exactly the spread-out points the joint score keeps. A reward model fitted on the
# dictionary sees almost nothing but zeros (below); one fitted on all data did no better (the ablation above), so this
# is a symptom of the failure, not its only cause:

# %%
learned = RESULTS / "envs" / "cartpole-learned-reward"
def zero_shares():
    out = []
    for algo in ("ksrl", "mpc-psrl"):
        for d in run_dirs(learned / algo):
            ag = load_agent(d)
            R = ag.data["R"][:, 0]
            out.append(dict(algo=algo, seed=d.name, all=float(np.mean(R == 0)),
                            dictionary=float(np.mean(R[ag.dictionary] == 0)), size=len(ag.dictionary)))
    return out
for z in saved_summary(learned / "zero_reward_share.json", zero_shares):   # computed from the runs' checkpoints
    print(f"{z['algo']:9} {z['seed']}: share of zero-reward transitions — all data {z['all']:.3f}, "
          f"dictionary {z['dictionary']:.3f} ({z['size']} points)")
    if z["algo"] == "ksrl":
        assert z["dictionary"] >= z["all"]

# %% [markdown]
# **Which dictionary breaks planning with the learned reward?** A controlled probe on the data of a finished MPC-PSRL run
# with the learned reward (seed 0, 3,200 transitions; its policy balances): refit fresh models on parts of those data and
# plan one episode with each, 3 seeds per condition. KSD thinning of all the data to the KSRL dictionary's size (363)
# with the agent's `thin`, against all the data and against a random subset of the same size:

# %%
probe_file = RESULTS / "envs" / "cartpole-learned-reward" / "probe.json"
probe_run = RESULTS / "envs" / "cartpole-learned-reward" / "mpc-psrl" / "s0"
# the committed rows; the checkpoint only for missing ones
if probe_file.exists() or (probe_run / "checkpoint.pt").exists():
    # loads the committed rows; computes only what is missing
    probe = learned_reward_probe(probe_run, 363, out=probe_file)
    by = {}
    for r in probe:
        by.setdefault(r["condition"], []).append(r["return"])
    print(f"{'condition':30} {'returns (3 seeds)':>22} {'mean':>6}")
    for name, v in by.items():
        print(f"{name:30} {str([round(x) for x in v]):>22} {np.mean(v):6.1f}")
else:
    print(f"{probe_run}/checkpoint.pt is not there: run `specs/agents.toml` first")


# %% [markdown]
# **What the learned reward tells the planner.** Each run's reward model as its last episode left it, five posterior
# draws evaluated on every transition of that run: the mean draw where the env's reward was 1, and the 99th percentile
# where the next state had left the bounds (true reward 0); also the share of reward-1 transitions in the dictionary the
# reward model is fitted on. The planner keeps the action sequence whose predicted states score highest, so a draw that
# scores failure states above balancing ones steers the pole over.

# %%
def reward_draws(run_dir, draws: int = 5, seed: int = 0, prior_var: float | None = None) -> dict:
    """A learned-reward run's final reward model: the mean draw on its reward-1 transitions, the 99th percentile on
    those that left the bounds. `prior_var`: first refit the reward BLR (network kept) on the same data with this prior
    variance."""
    ag = load_agent(run_dir)
    D = ag.data
    R = D["R"].ravel()
    X = [torch.from_numpy(D[k]).float() for k in ("S", "A", "S2")]
    if prior_var is not None:
        idx = ag.dictionary if ag.cfg.reward_data == "dictionary" else np.arange(len(R))
        ag.reward_model.blr.prior_var = prior_var
        ag.reward_model.fit_posterior(torch.cat([x[idx] for x in X], -1),
                                      torch.from_numpy(ag.reward_signal(idx)).float())
    with torch.inference_mode():
        outside = reward_fn("cartpole")(*X).numpy() == 0             # the Markov 0/1 reward of s': 0 once out of bounds
        g = torch.Generator().manual_seed(seed)
        P = np.stack([ag.reward_model.reward_sampler(g)(*X).numpy() for _ in range(draws)])
    return dict(size=len(ag.dictionary), ones_share=float(R[ag.dictionary].mean()), on_ones=float(P[:, R == 1].mean()),
                outside_99=float(np.percentile(P[:, outside], 99)))

print(f"{'run (learned reward, LIGHT_CEM)':30} {'seed':>4} {'dictionary':>10} {'r = 1 in it':>11} "
      f"{'draw on r = 1':>13} {'outside, 99%':>12} | {'refit, prior var 1 / 0.01: r = 1, outside 99%':>45}")
def all_reward_draws():
    return [dict(label=label, seed=d.name, own=reward_draws(d), refit1=reward_draws(d, prior_var=1.0),
                 refit001=reward_draws(d, prior_var=0.01))
            for label, sub in [("MPC-PSRL", "cartpole-learned-reward/mpc-psrl"),
                               ("KSRL, joint score (default)", "cartpole-learned-reward/ksrl"),
                               ("KSRL, conditional score", "cartpole-learned-reward-conditional/ksrl")]
            for d in run_dirs(RESULTS / "envs" / sub)]
# computed from the runs' checkpoints
for row in saved_summary(RESULTS / "envs" / "reward_draws.json", all_reward_draws):
    label, r, r1, r01 = row["label"], row["own"], row["refit1"], row["refit001"]
    d = types.SimpleNamespace(name=row["seed"])
    # refitting with the run's own prior changes nothing, up to the arithmetic's precision: the draws go through float32
    # features (a sum of 200 float32 products per entry, whose rounding differs between CPUs' vector units) and an
    # iterated noise estimate stopped at a relative change of 1e-8; the 99th percentile of a heavy tail amplifies both.
    # Measured on two x86-64 machines: at most 8e-5; a wrong prior or the wrong data moves these numbers by 1e-2 or
    # more.
    assert all(np.isclose(r[k], r1[k], rtol=1e-3, atol=1e-3) for k in r), (r, r1)
    print(f"{label:30} {d.name:>4} {r['size']:10d} {r['ones_share']:11.1%} {r['on_ones']:13.2f} "
          f"{r['outside_99']:12.2f} | "
          f"{r1['on_ones']:13.2f} {r1['outside_99']:6.2f} / {r01['on_ones']:6.2f} {r01['outside_99']:6.2f}")

# %% [markdown]
# On MPC-PSRL's 3,200 transitions every draw scores the failure states (99th percentile 0.68–0.80) below the states
# it should keep (0.89–0.95). The joint score's dictionaries hold 0–2% reward-1 transitions, so their reward model has
# hardly seen a reward and its draws stay near 0 everywhere: the planner has nothing to aim at. The conditional score keeps
# 11–24%, but on 363 points its draws reach 0.92–2.60 on failure states, at or above what they give the states to keep.
# That looked like the cause, and it is not: a reward prior variance of 0.01 instead of 1 brings those draws below the
# reward-1 ones (last column), yet the runs with that prior (and each draw clipped to the range of the rewards seen)
# returned *less* (29 against 77, the figure below), and clipping alone did not help either.

# %% [markdown]
# **Every fix tried for the learned reward, in one figure.** Each row is one configuration on cart-pole with the learned
# reward (3 seeds, `LIGHT_CEM` unless the label says "paper's planner"): the mean over seeds of the return over the last 3
# episodes (bar: min–max over seeds), best on top, the final dictionary size in brackets. The commands: `specs/agents.toml` (the defaults),
# `specs/fixes.toml` (items 1 and 4–9), `specs/planning_reward.toml` (the reward model fitting the planner's cos θ − 0.01x²
# instead of the env's 0/1 reward), `specs/paper_cem_learned.toml` (CEM 500/50/30/5, seed 0 only), `specs/reward_clip.toml`,
# `specs/reward_prior.toml`, `specs/conditional_more.toml` and `specs/all_data_networks.toml`, all in `specs/`. Configurations with fewer
# than 3 finished seeds are drawn hollow. "Networks on all data": both networks (dynamics and reward) and the reward BLR are
# fitted on every transition seen; only the dynamics BLR — the posterior that Thompson sampling draws from — is on the
# dictionary.

# %%
LEARNED_VARIANTS = [   # (label, folder under results/agents/envs)
    ("MPC-PSRL", "cartpole-learned-reward/mpc-psrl"), ("KSRL (defaults)", "cartpole-learned-reward/ksrl"),
    ("KSRL, reward residual in h", "cartpole-learned-reward-r-in-h/ksrl"),
    ("KSRL, network on all data", "cartpole-learned-reward-net-on-all-data/ksrl"),
    ("KSRL, reward model on all data", "cartpole-learned-reward-on-all-data/ksrl"),
    ("KSRL, conditional score", "cartpole-learned-reward-conditional/ksrl"),
    ("KSRL, conditional, reward on all data", "cartpole-learned-reward-conditional-reward-on-all-data/ksrl"),
    ("KSRL, conditional, reward residual in h", "cartpole-learned-reward-conditional-r-in-h/ksrl"),
    ("KSRL, floor c = 0.5", "cartpole-learned-reward-floor/ksrl-c0.5"),
    ("KSRL, floor c = 1", "cartpole-learned-reward-floor/ksrl-c1"),
    ("KSRL, conditional, floor c = 1", "cartpole-learned-reward-floor/ksrl-conditional-c1"),
    ("random dictionary, KSRL's size", "cartpole-learned-reward-floor/random-c0.3"),
    ("MPC-PSRL, planner's reward learned", "cartpole-learned-planning-reward/mpc-psrl"),
    ("KSRL, planner's reward learned", "cartpole-learned-planning-reward/ksrl"),
    ("MPC-PSRL, paper's planner", "../envs-paper-cem/cartpole-learned-reward/mpc-psrl"),
    ("KSRL, conditional, paper's planner", "../envs-paper-cem/cartpole-learned-reward/ksrl-conditional"),
    ("MPC-PSRL, reward clipped", "cartpole-learned-reward-clip/mpc-psrl"),
    ("KSRL, conditional, reward clipped", "cartpole-learned-reward-clip/ksrl-conditional"),
    ("KSRL, conditional, reward prior 0.01, clipped", "cartpole-learned-reward-prior/ksrl-conditional"),
    ("KSRL, conditional, floor c = 0.6", "cartpole-learned-reward-conditional-more/c0.6"),
    ("KSRL, conditional, networks on all data", "cartpole-learned-reward-conditional-more/net-all"),
    ("KSRL, conditional, dynamics network on all data", "cartpole-learned-reward-all-data-networks/cond-net-all"),
    ("KSRL, joint, networks on all data", "cartpole-learned-reward-all-data-networks/joint-all"),
    ("KSRL, conditional, 500 steps per fit", "cartpole-learned-reward-all-data-networks/cond-steps")]

def variant_rows(root, last=3, episodes=15):
    out = []
    for label, sub in LEARNED_VARIANTS:
        runs = [read_metrics(d) for d in run_dirs(Path(root) / sub)]
        runs = [rows for rows in runs if len(rows) == episodes + 1]          # finished runs only
        if not runs:
            continue
        ret = [last_return(rows, last) for rows in runs]
        # seconds over the run, mean over seeds
        total = lambda key: float(np.mean([sum(r[key] for r in rows) for rows in runs]))
        out.append(dict(label=label, seeds=len(runs),
                        size=float(np.mean([rows[-1]["dictionary_size"] for rows in runs])),
                        ret=float(np.mean(ret)), lo=min(ret), hi=max(ret), train_s=total("train_s"),
                        wall_s=total("wall_s")))
    return out

vrows = variant_rows(RESULTS / "envs")
print(f"{'configuration':48} {'seeds':>5} {'size':>6} {'last-3 return':>13} {'min':>5} {'max':>5} {'train s':>8} "
      f"{'wall s':>7}")
for v in vrows:
    print(f"{v['label']:48} {v['seeds']:5d} {v['size']:6.0f} {v['ret']:13.1f} {v['lo']:5.0f} {v['hi']:5.0f} "
          f"{v['train_s']:8.1f} {v['wall_s']:7.0f}")
if vrows:   # one row per configuration, best return on top; the final dictionary size is in the label
    order = sorted(vrows, key=lambda v: v["ret"])
    fig, ax = plt.subplots(figsize=(11, 0.32 * len(order) + 1.2))
    for y, v in enumerate(order):
        c = "C1" if v["label"].startswith("MPC") else ("C2" if v["label"].startswith("random") else "C0")
        ax.errorbar(v["ret"], y, xerr=[[v["ret"] - v["lo"]], [v["hi"] - v["ret"]]], fmt="o", color=c, capsize=2,
                    elinewidth=0.8, mfc=c if v["seeds"] >= 3 else "white")
    tick = lambda v: f"{v['label']}  [{v['size']:,.0f} pts" + ("" if v["seeds"] >= 3 else f", {v['seeds']} seed") + "]"
    ax.set_yticks(range(len(order)), [tick(v) for v in order], fontsize=8)
    ax.axvline(150, color="k", ls=":", lw=1, label="target: 150")
    ax.legend(loc="lower right", fontsize=8)
    ax.set_xlim(0, 210)
    ax.set_ylim(-0.7, len(order) - 0.3)
    ax.set_xlabel("return, mean of the last 3 episodes (marker: mean over seeds; bar: min–max; hollow: < 3 seeds)",
                  fontsize=9)
    ax.set_title("cart-pole, learned reward: every configuration tried [final dictionary size; all data = 3,200]",
                 fontsize=10)
    fig.tight_layout()
    plt.show()
    mpc = next(v for v in vrows if v["label"] == "MPC-PSRL")
    full = [v for v in vrows if v["label"].startswith("KSRL") and v["seeds"] >= 3]
    # every model fitted on the dictionary (the paper's KSRL)
    on_dict = [v for v in full if "on all data" not in v["label"]]
    best, best_dict = max(full, key=lambda v: v["ret"]), max(on_dict, key=lambda v: v["ret"])
    print(f"best KSRL configuration: {best['label']} ({best['ret']:.0f} at {best['size']:.0f} points); "
          f"with every model on the dictionary: {best_dict['label']} ({best_dict['ret']:.0f}); "
          f"MPC-PSRL {mpc['ret']:.0f}")
    # what the text below says: only the networks-on-all-data configuration reaches the target, under 25% of
    # MPC-PSRL's size
    assert best_dict["ret"] < 150 <= best["ret"] and best["label"] == "KSRL, conditional, networks on all data"
    assert best["size"] <= 0.25 * mpc["size"]

# %% [markdown]
# **What the figure says.** With everything fitted on the dictionary, as the paper's model complexity $|\mathcal D_k|$
# asks, no KSRL configuration reaches the target of 150 with the learned reward; MPC-PSRL, with all 3,200 transitions, is
# just at it (150; seeds 113–193). One configuration does reach it: **the conditional score with both networks trained on
# all the data**, the dictionary (363 of 3,200 transitions, 11%) holding only the dynamics posterior — 174 (seeds 121–200).
# Three more seeds (below) temper it: 122 on seeds 3–5 (35–194), against MPC-PSRL's 152 there, so over six seeds this KSRL
# averages 148 and MPC-PSRL 151 — it matches the dense model, and both sit at the threshold.
#
# * **The data the networks learn from is what the learned reward needs, and both networks need it.** The dynamics network
#   on all data alone gives 68, the reward model on all data alone 87; together 174. Giving the dictionary-trained networks
#   the same number of Adam steps instead (500 an episode, what the all-data networks get at the end) does not help (see
#   "500 steps per fit"): it is the data, not the optimisation. With the joint score the same change gives 96 (seeds 20–146).
# * **The score matters next.** The conditional score does better than the joint one at every size tried — 77 at 363 points,
#   113 at 1,209 — and beats a random dictionary of the same size (29 at 363). The joint score's dictionaries hold almost no
#   reward-1 transitions (the table above), so its reward model learns next to nothing.
# * **More points on the dictionary alone are not enough within the 25% the target allows**: the conditional score at
#   $c=0.6$ (726 points, 23%) gives 72; at $c=1$ (1,209, 38%) 113.
# * **Not the planner, not the reward's extrapolation.** The paper's planner (CEM 500/50/30/5, seed 0) was worse than the
#   light one for both algorithms (MPC-PSRL 76 against 193, KSRL 17 against 42) at 8× and 18× the planning time (below).
#   Bounding the reward draws (clipping, a smaller prior) did not help, above.
# * Learning the planner's shaped reward ($\cos\theta-0.01x^2$) instead of the env's 0/1 reward is worse for both algorithms
#   (MPC-PSRL 70, KSRL 11): after a failure the cart drifts far, and the $-0.01x^2$ term, large there, dominates the fit.
#   So the learned reward fits the env's reward (`reward_target="env"`, the default, as the paper's $r\sim R^*(s,a)$).
#
# So the coreset carries the *posterior* well — a BLR on 11% of the transitions matches the dense model — but not the
# *representation*: networks trained on 363 points do not learn features a planner can use with a sparse learned reward.
# (With the oracle reward they do, above.) The defaults stay as the paper defines KSRL — every model on the
# dictionary, the joint score — and the learned-reward recipe that works is
# `--set thin.score=conditional --set thin.net_data=all --set reward_data=all`. Its networks cost what MPC-PSRL's do to
# train (19.5 s a run against 19.5 s; 14.0 s at KSRL's defaults; the table's "train s"), so it gives up the paper's compute
# argument — which planning, ~85% of the wall-clock, dominates anyway (above) — but not its model-size one. The clipped
# reward (`reward_clip=True`) stays an option, off by default: it left MPC-PSRL where it was (157 against 150, within the
# seeds' spread) and KSRL lower (45 against 77).

# %% [markdown]
# **Three more seeds** (3–5, `specs/extra_seeds.toml`) of MPC-PSRL and of the configuration that reached the target,
# to check that seeds 0–2 were not lucky (reported beside them; the figure and the target use seeds 0–2). They were, in
# part: seed 5 is KSRL's worst run (35), while MPC-PSRL's three stay above 100.

# %%
extra = RESULTS / "envs" / "cartpole-learned-reward-extra-seeds"
for label, sub in [("MPC-PSRL", "mpc-psrl"), ("KSRL, conditional, networks on all data", "ksrl-net-all")]:
    runs = [(d.name, read_metrics(d)) for d in run_dirs(extra / sub)]
    runs = [(n, rows) for n, rows in runs if len(rows) == 16]                   # finished runs only
    if runs:
        ret = [last_return(rows) for _, rows in runs]
        first = next(v for v in vrows if v["label"] == label)                    # seeds 0-2, from the figure's table
        print(f"{label:40} seeds {', '.join(n for n, _ in runs)}: last-3 returns {[round(r) for r in ret]}, "
              f"mean {np.mean(ret):.1f}; "
              f"final dictionary {runs[0][1][-1]['dictionary_size']:.0f}; over seeds 0-2 and these: "
              f"{(3 * first['ret'] + sum(ret)) / (3 + len(ret)):.1f}")

# %% [markdown]
# The paper's planner against the light one, seed 0, both with the learned reward (`specs/paper_cem_learned.toml` against
# `specs/agents.toml` and `specs/fixes.toml` item 5): the return over the last 3 episodes and the planning time of the run.

# %%
for label, paper, light in [("MPC-PSRL", "cartpole-learned-reward/mpc-psrl/s0", "cartpole-learned-reward/mpc-psrl/s0"),
                            ("KSRL, conditional", "cartpole-learned-reward/ksrl-conditional/s0",
                             "cartpole-learned-reward-conditional/ksrl/s0")]:
    a, b = read_metrics(RESULTS / "envs-paper-cem" / paper), read_metrics(RESULTS / "envs" / light)
    pa, pb = sum(r["plan_s"] for r in a), sum(r["plan_s"] for r in b)
    print(f"{label:18} paper's CEM 500/50/30/5: {last_return(a):5.1f} ({pa:5.0f} s planning); "
          f"LIGHT_CEM 100/10/20/3: {last_return(b):5.1f} ({pb:4.0f} s); planning time x{pa / pb:.1f}")

# %% [markdown]
# **Longer runs?** One seed of each over 30 episodes instead of 15 (`specs/fixes.toml` item 10: MPC-PSRL, and KSRL with the
# conditional score at the default floor), to test the guess above:

# %%
long = RESULTS / "envs" / "cartpole-learned-reward-30-episodes"
for algo in ("mpc-psrl", "ksrl"):
    for d in run_dirs(long / algo):
        rows = read_metrics(d)
        ret = [r["return"] for r in rows]
        print(f"{algo:9} {d.name}: {len(rows) - 1} episodes; "
              f"mean return over episodes 13-15 {np.mean(ret[13:16]):5.1f}, "
              f"over the last 3 {np.mean(ret[-3:]):5.1f}, the last 10 {np.mean(ret[-10:]):5.1f}; "
              f"final dictionary {rows[-1]['dictionary_size']} of {rows[-1]['transitions']}")

# %% [markdown]
# With twice the episodes KSRL (conditional score) keeps learning but stays below MPC-PSRL. The dense model returns 200 in
# 5 of its last 6 episodes and averages 191 over the last 10. KSRL averages 98 over the last 10, ranging from 24 to 189,
# with 620 of 6,200 transitions. One seed only: more episodes help KSRL here but do not close the gap.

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
