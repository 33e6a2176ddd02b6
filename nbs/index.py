# %% [markdown]
# # ksrl
#
# > Posterior sampling model-based reinforcement learning with a posterior kept on a coreset chosen by kernelized Stein discrepancy (KSRL, Chakraborty et al., AAAI 2023) — derived, checked and run, one notebook at a time.

# %% [markdown]
# ## What KSRL is
#
# *Posterior sampling for RL* (PSRL) keeps a Bayesian posterior over the environment's dynamics, samples
# one model from it at the start of every episode, and acts optimally for that sample (Thompson
# sampling). MPC-PSRL (Fan & Ming 2021) makes this practical for continuous control: a neural
# network's last hidden layer gives features $z(s,a)$, a Bayesian linear regression (BLR) on top gives a
# closed-form Gaussian posterior, and a cross-entropy-method planner acts for the sampled model.
#
# The posterior is conditioned on **every** transition seen so far, so its cost grows without bound.
# **KSRL** (Chakraborty, Bedi, Koppel, Tokekar, Sadler, Huang & Manocha, *Posterior Coreset Construction with
# Kernelized Stein Discrepancy for Model-Based Reinforcement Learning*, AAAI 2023) keeps the posterior on
# a *dictionary* $\mathcal{D}_k$ of transitions instead, and after each episode removes the transitions
# whose removal changes the dictionary's **kernelized Stein discrepancy** (KSD) to the current posterior
# the least, as long as the KSD stays within a budget $\epsilon_k$ (the paper's Algorithm 2). The paper
# proves a Bayesian regret of $O(d\,H^{1+\alpha/2}\,T^{1-\alpha/2})$ with a dictionary that grows only like
# $\tilde\Omega(T^{(1+\alpha)/2})$, one knob $\alpha\in[0,1]$ trading regret against dictionary size, and
# reports large savings in model size and wall-clock time.
#
# This package builds all of it from the ground up — the Stein kernel, the KSD, KSD thinning, the budget
# schedule, the four environments of the paper, the models, the planner and the agents (MPC-PSRL and KSRL) — and then
# **tests the paper's claims** instead of assuming them. Where the paper has errors (there are several:
# typos in the Stein kernel, a wrong row in a table, an unsupported lemma), the notebook where they occur
# shows them and the corrected version, checked.

# %% [markdown]
# ## Quickstart
#
# Two commands. `demo` needs only Python ≥ 3.11 and git. `test` also needs a C compiler (`goodpoints`, used in `01_core`,
# installs from source), `npm` (the docs bundle MathJax from the npm registry on their first build) and Debian's
# `chromium` for the browser checks of the docs (skipped, with a message saying so, when it is missing):
#
# ```bash
# python3 dev.py demo   # sets up .venv (CPU torch first) and runs the main job, with progress
# python3 dev.py test   # sets up .venv with the dev tools and runs every check; nonzero exit on failure
# ```
#
# The first makes a local virtual environment `.venv/`, installs `torch==2.13.0` (the CPU wheel) *before*
# the package — a bare `torch` requirement would pull a multi-GB CUDA build — and runs `ksrl demo`: MPC-PSRL and KSRL
# on cart-pole for 5 episodes each (a lighter planner than the paper's, so that it takes a few minutes on two cores),
# with a progress bar, a comparison table and a figure in `results/demo/`. The second adds the `dev` extra and runs
# all the checks (below). The installed commands live in `.venv/bin/`: call them as `.venv/bin/ksrl --help`,
# `.venv/bin/python -m ksrl.bench core`, or first `source .venv/bin/activate` and then plainly `ksrl`, `python`.
#
# Training, plotting and the sweeps are commands too (defaults: the paper's settings per environment):
#
# ```bash
# .venv/bin/ksrl train --env cartpole --algo ksrl --episodes 15 --seed 0 --out runs/ksrl0   # --resume / --force, --no-oracle-reward
# .venv/bin/ksrl plot runs/                                                                  # return, size, wall-clock, KSD, posterior variance
# .venv/bin/ksrl sweep specs/floor.toml                                                     # a spec of runs on Ray: the floor sweep
# .venv/bin/ksrl sweep specs/claims-cartpole.toml --dry-run                                  # the claims grid of a task: jobs, state, hours
# ```
#
# ![The KSD-thinning demo: dictionary size and KSD per episode, and the final dictionary](images/demo/demo.png)
#
# *The figure above is `.venv/bin/ksrl thin-demo --out nbs/images/demo` (seed 0, 30 episodes × 50 points from a two-mode
# Gaussian mixture, α = ½): KSD thinning of a synthetic stream, without the RL.* The thinned dictionary grows like its floor $\lceil f(k)\rceil$ (24 points after 1,500) while the
# dense one grows linearly — but its KSD stays about three times the dense stream's, and its points are not split evenly
# between the two modes. In `02_budget` the same holds on a wider sweep: **the size floor, not the KSD budget, sets the
# dictionary size**; without the floor (Algorithm 2 as printed) α has only a weak, noisy effect, nowhere near the
# theory's: the size slope stays between −0.2 and 0.4 instead of $(1+\alpha)/2\in[0.5,1]$, and it falls rather than rises
# with α (Gaussian, 3 seeds, K = 200: 0.27 at α = 0 to −0.02 at α = 1). These are the kind of findings this
# package reports rather than assumes.
#
# ## What the agents show so far
#
# *This section is the tuning runs (seeds 0–2, the light CEM planner, the light training schedule); the paper's claims,
# measured on evaluation seeds, are the next section.*
#
# ![Cart-pole, oracle reward: return against final dictionary size for KSRL (floor constant c, α), a random buffer of the same size, and MPC-PSRL](images/agents/floor_sweep.png)
#
# *The figure is `.venv/bin/ksrl plot-sweep results/agents/cartpole-floor --out nbs/images/agents/floor_sweep.png`, drawn
# from the committed runs of `.venv/bin/ksrl sweep specs/floor.toml` (cart-pole, oracle reward, 15 episodes, tuning
# seeds 0–2, a planner lighter than the paper's; `10_cartpole`'s appendix).* On cart-pole **KSRL matches MPC-PSRL's return
# (200 over the last 3 episodes, every seed) with 363 of the 3,200 transitions (11%)** — the paper's "≈ 80% smaller
# model" holds — but only because the size floor is set for it: every KSRL episode ended exactly on its floor, the KSD
# budget never bound, and the theory's own floor would keep 14 points. At the same sizes a random subset does almost
# as well (186 at 363 points, 183 at 605, against KSRL's 200 and 192). Under the light schedule KSRL was **not**
# faster: planning is ≈ 85–90% of the time and costs the same for any dictionary. And the score the paper writes down (the conditional's gradient in
# every coordinate) is biased as a discrepancy, yet it is the one that works: the unbiased conditional KSD keeps a
# tight cluster of states and its agent learns far worse. With a **learned reward** the picture turns: KSRL with every
# model on its dictionary does not reach MPC-PSRL's 150 on cart-pole — 16 at the defaults, 113 at best (the unbiased
# conditional score, keeping 38% of the data) — and there the conditional score is the better one. It reaches it (174 on
# seeds 0–2 with 11% of the data; 148 over six seeds, against MPC-PSRL's 151) only when its networks are trained on all
# the data and the dictionary holds just the dynamics posterior: the coreset carries the posterior, not the
# representation. `10_cartpole`'s appendix has the figures, the
# other environments and all 24 learned-reward configurations.
#
# Three corrections since then, each measured on the tuning seeds 0–2 (`specs/corrected.toml`; `06_agent`, `12_reacher`): with fewer
# points than its 201 features a BLR's posterior *is* its prior in the directions the data leave free, so KSRL's first
# small dictionaries made the 7-DOF agents act about as badly as random actions; a floor never below the feature count and
# constant outputs predicted as constants remove that (reacher, episodes 2–10: −192 / −169 / −170 against −1,421 /
# −1,457 / −1,455 before; MPC-PSRL −147). The KSD budget never binds: greedy removal lowers the KSD of what is kept all
# the way down to the floor, so `eps_scale` from $10^{-4}$ to 1 gives the same run, and the floor alone sets KSRL's size. And
# the wall-clock claim depends on where time goes: on the pusher at 30,000 transitions, KSRL's episode costs 25% of
# MPC-PSRL's under this package's light training schedule and 9% under MPC-PSRL's public one (50 epochs over the data),
# because training, not planning, then dominates (`tools/schedule_split.py`).
#
# ## Do the paper's claims hold?
#
# The claims table, drawn by `tools/claims_table.py` from the committed runs of `specs/claims-<task>.toml` (evaluation
# seeds 100–104, nobody tuned on them; the per-task notebooks `10_cartpole` … `13_pusher` have the figures). Where a task
# has not run yet, the table says so. Rows: final return and mean return over all planned episodes (IQM [95% interval]),
# final dictionary size as a share of MPC-PSRL's, wall-clock, posterior-variance ratio and the probability of
# improvement over MPC-PSRL; then a verdict per claim, and one on whether KSD's choice of points beats a random buffer
# of the same size (seeds 100–102), by the rules of `ksrl.report.VERDICT_RULES`.
#
# In short, on cart-pole and the pendulum (complete grids): KSRL keeps 11% of the transitions. With the oracle reward
# it matches MPC-PSRL's return on the pendulum and trails it on cart-pole (not significantly, on 5 seeds); with the
# learned reward it trails on both. Under MPC-PSRL's public training schedule it takes 27–48% of the wall-clock, with
# about the return of MPC-PSRL on the pendulum and less on cart-pole; under the light schedule, where planning
# dominates, it saves about a fifth (those runs did not run side by side).
# Its posterior variance and like-for-like KSD do not converge like the dense model's. Which points it keeps matters on
# the pendulum (a random dictionary of the same size loses about 60 in return) but not on cart-pole, where a random one
# does at least as well (`10_cartpole` and `11_pendulum`, "Which points").
#
# On the 7-DOF reacher (complete grid) claim (a) does not hold. KSRL keeps 10.6% of the transitions and its mean return
# is lower than MPC-PSRL's on every seed, with either reward: −14.5 [−23.2, −5.8] with the oracle reward and −280 with
# the learned one. Networks trained on all data do not close the gap (−11.2 [−15.9, −6.5] with the oracle reward). Under
# the light schedule its runs take as long as MPC-PSRL's, since planning is 90–97% of the time; under the public
# schedule they take 70–75% of MPC-PSRL's (three pairs side by side), with a lower return on every seed. Its posterior
# variance hardly falls. SAC at the same budget (−771) is far below every model-based agent and at 10× the steps still
# ends below MPC-PSRL's mean (−62 over its last 10 episodes); DDPG at its defaults does not learn the task. Which points
# KSRL keeps matters here: a random dictionary of the same size loses 14–20 in mean return on every seed, though
# k-center, a plain covering rule, beats KSD's choice (`12_reacher`).
#
# On the 7-DOF pusher (200 episodes; the grid is about 40 single-core hours and runs across sessions) the claims issue's
# minimum is in: three seeds with the oracle reward and one with the learned reward. With the oracle reward KSRL keeps
# 7.3% of the transitions and its mean return is lower than MPC-PSRL's on every seed (−10.1 [−17.1, −3.1]), most of it
# early (episodes 1–50: −20 to −31; 151–200: −4 to −6); with the learned reward, on its one seed, it does better
# (−120.3 against −129.7). Even under the light schedule its runs take 51–54% of MPC-PSRL's wall-clock, because MPC-PSRL's
# five epochs over 30,000 transitions are 36–40% of its run (these runs were not paired). Two public-schedule pairs
# (seeds 100 and 101, side by side) give KSRL 25% and 22% of MPC-PSRL's wall-clock (44.8 against 177.6 min, 43.3 against
# 195.1), at a lower return on seed 100 (−132.4 against −120.5) and a higher one on seed 101 (−125.2 against −128.7).
# Under that schedule both agents' models come to overflow on most rollouts late in the run (their networks' weights grow
# until the models are steep just off the data), and both return less than under the light schedule. SAC and DDPG (5
# seeds each, the same steps) return −147.8 and −140.3, below every model-based seed; SAC at 10× the steps (one run) ends
# above them all (−81.4 over its last 10 episodes, against at best −98.8 over the model-based runs' last 50). KSRL's
# posterior variance falls, but ends about 56 times MPC-PSRL's (`13_pusher`).
#
# Every algorithm on a task plans with the same planner: the cheapest that kept MPC-PSRL's return against the paper's
# CEM in the planner comparison (`05_planning`, tuning seeds 0–2): iCEM at 126 sequences a step on cart-pole and the
# pendulum (5% and 26% of the paper CEM's evaluations), iCEM at 507 on the reacher (25%; at 254 it fell short there)
# and iCEM at 254 on the pusher (10%; over 50 episodes, −113.3 ± 3.3 against the paper CEM's −108.9 ± 9.7 on 2 seeds).
#
# <!-- claims-table:start -->
# | task | reward | algorithm | seeds | final return, IQM [95%] | mean return, IQM [95%] | size / MPC-PSRL's | wall-clock, min: light / public | post_var / MPC-PSRL's | P(better than MPC-PSRL) |
# |---|---|---|---|---|---|---|---|---|---|
# | cartpole | oracle | MPC-PSRL | 5 | 200.0 [193.3, 200.0] | 174.7 [157.3, 183.4] | 100% | 2.6 / 4.5 | 1.00 | — |
# | cartpole | oracle | KSRL | 5 | 200.0 [166.7, 200.0] | 156.9 [105.7, 177.2] | 11% | 2.0 / 1.4 | 23.44 | 0.28 [0.00, 0.64] |
# | cartpole | oracle | KSRL, networks on all data | 5 | 200.0 [172.7, 200.0] | 156.5 [104.3, 171.2] | 11% | 1.1 / — | 32.17 | 0.20 [0.00, 0.56] |
# | cartpole | learned | MPC-PSRL | 5 | 53.0 [38.0, 97.0] | 48.2 [37.9, 59.9] | 100% | 2.6 / — | 1.00 | — |
# | cartpole | learned | KSRL | 5 | 33.0 [11.3, 55.3] | 19.6 [12.5, 23.2] | 11% | 1.9 / — | 10.32 | 0.00 [0.00, 0.00] |
# | cartpole | learned | KSRL, networks on all data | 5 | 26.3 [10.0, 100.7] | 32.3 [20.9, 64.0] | 11% | 1.5 / — | 9.95 | 0.24 [0.00, 0.64] |
#
# | task | reward | algorithm | seeds | final return, IQM [95%] | mean return, IQM [95%] | size / MPC-PSRL's | wall-clock, min: light / public | post_var / MPC-PSRL's | P(better than MPC-PSRL) |
# |---|---|---|---|---|---|---|---|---|---|
# | pendulum | oracle | MPC-PSRL | 5 | -358.9 [-372.2, -354.9] | -464.0 [-478.5, -435.3] | 100% | 1.0 / 2.7 | 1.00 | — |
# | pendulum | oracle | KSRL | 5 | -362.8 [-371.4, -352.3] | -458.4 [-481.1, -426.7] | 11% | 0.8 / 1.1 | 8.72 | 0.52 [0.16, 0.92] |
# | pendulum | oracle | KSRL, networks on all data | 5 | -365.1 [-376.0, -356.3] | -442.4 [-506.8, -422.8] | 11% | 1.1 / — | 12.71 | 0.64 [0.24, 1.00] |
# | pendulum | learned | MPC-PSRL | 5 | -362.3 [-366.5, -353.8] | -528.0 [-577.1, -468.8] | 100% | 1.7 / — | 1.00 | — |
# | pendulum | learned | KSRL | 5 | -372.0 [-382.6, -363.5] | -665.2 [-722.4, -622.8] | 11% | 1.1 / — | 10.54 | 0.00 [0.00, 0.00] |
# | pendulum | learned | KSRL, networks on all data | 5 | -415.0 [-503.7, -364.9] | -574.7 [-739.3, -438.2] | 11% | 1.4 / — | 18.45 | 0.40 [0.00, 0.80] |
#
# | task | reward | algorithm | seeds | final return, IQM [95%] | mean return, IQM [95%] | size / MPC-PSRL's | wall-clock, min: light / public | post_var / MPC-PSRL's | P(better than MPC-PSRL) |
# |---|---|---|---|---|---|---|---|---|---|
# | reacher | oracle | MPC-PSRL | 5 | -35.8 [-50.6, -18.1] | -41.1 [-43.8, -39.8] | 100% | 5.5 / 10.0 | 1.00 | — |
# | reacher | oracle | KSRL | 5 | -40.2 [-46.3, -26.1] | -53.8 [-65.9, -49.6] | 11% | 5.6 / 7.3 | 16.17 | 0.00 [0.00, 0.00] |
# | reacher | oracle | KSRL, networks on all data | 5 | -37.7 [-71.3, -25.3] | -53.3 [-56.6, -47.9] | 11% | 6.9 / — | 25.41 | 0.00 [0.00, 0.00] |
# | reacher | learned | MPC-PSRL | 5 | -66.1 [-91.8, -38.4] | -159.1 [-221.0, -125.5] | 100% | 10.0 / — | 1.00 | — |
# | reacher | learned | KSRL | 5 | -68.4 [-104.1, -57.7] | -428.3 [-519.3, -397.6] | 11% | 9.7 / — | 11.43 | 0.00 [0.00, 0.00] |
# | reacher | learned | KSRL, networks on all data | 5 | -43.3 [-103.8, -23.9] | -519.1 [-592.2, -415.4] | 11% | 9.9 / — | 61.45 | 0.00 [0.00, 0.00] |
#
# | task | reward | algorithm | seeds | final return, IQM [95%] | mean return, IQM [95%] | size / MPC-PSRL's | wall-clock, min: light / public | post_var / MPC-PSRL's | P(better than MPC-PSRL) |
# |---|---|---|---|---|---|---|---|---|---|
# | pusher | oracle | MPC-PSRL | 3 | -99.3 [-104.0, -92.8] | -103.9 [-104.4, -103.2] | 100% | 47.4 / 186.4 | 1.00 | — |
# | pusher | oracle | KSRL | 3 | -104.0 [-111.1, -100.1] | -113.9 [-117.6, -111.1] | 7% | 24.8 / 44.0 | 55.61 | 0.00 [0.00, 0.00] |
# | pusher | learned | MPC-PSRL | 1 | -124.9 (1 run) | -129.7 (1 run) | 100% | 67.7 / — | 1.00 | — |
# | pusher | learned | KSRL | 1 | -104.6 (1 run) | -120.3 (1 run) | 7% | 48.2 / — | 11.85 | — |
#
# | claim | cartpole | pendulum | reacher | pusher |
# |---|---|---|---|---|
# | (a) ≈ 80% smaller model at equal return | **partly**: oracle: size 11%, P(better) 0.28 [0.00, 0.64], mean return -23.9 [-57.7, +9.9] against MPC-PSRL (paired); learned: size 11%, P(better) 0.00 [0.00, 0.00], mean return -29.8 [-47.3, -12.4] against MPC-PSRL (paired) | **partly**: oracle: size 11%, P(better) 0.52 [0.16, 0.92], mean return +2.4 [-42.8, +47.5] against MPC-PSRL (paired); learned: size 11%, P(better) 0.00 [0.00, 0.00], mean return -140.0 [-186.4, -93.6] against MPC-PSRL (paired) | **does not hold**: oracle: size 11%, P(better) 0.00 [0.00, 0.00], mean return -14.5 [-23.2, -5.8] against MPC-PSRL (paired); learned: size 11%, P(better) 0.00 [0.00, 0.00], mean return -280.4 [-320.8, -240.1] against MPC-PSRL (paired) | **does not hold**: oracle: size 7%, P(better) 0.00 [0.00, 0.00], mean return -10.1 [-17.1, -3.1] against MPC-PSRL (paired); learned: size 7%, P(better) not computed (1 seed; it needs 2 of each) |
# | (b) up to 50% less wall-clock | **holds**: public schedule (3 pairs): KSRL's wall-clock 32% of MPC-PSRL's, mean return 153.6 against 173.9 (KSRL's lower) | **holds**: public schedule (3 pairs): KSRL's wall-clock 42% of MPC-PSRL's, mean return -470.9 against -514.4 (KSRL's not lower) | **partly**: public schedule (3 pairs): KSRL's wall-clock 72% of MPC-PSRL's, mean return -53.5 against -40.7 (KSRL's lower) | **holds**: public schedule (2 pairs): KSRL's wall-clock 24% of MPC-PSRL's, mean return -128.8 against -124.6 (KSRL's lower) |
# | (c) posterior variance and KSD converge like the dense model's | **partly**: oracle: final post_var x23.44 MPC-PSRL's (KSRL's own last/first 0.56), ksd_dense x1.42 (last/first 1.32); learned: final post_var x10.32 MPC-PSRL's (KSRL's own last/first 2.02), ksd_dense x1.02 (last/first 0.97) | **does not hold**: oracle: final post_var x8.72 MPC-PSRL's (KSRL's own last/first 0.44), ksd_dense x1.28 (last/first 1.78); learned: final post_var x10.54 MPC-PSRL's (KSRL's own last/first 0.74), ksd_dense x1.24 (last/first 1.61) | **partly**: oracle: final post_var x16.17 MPC-PSRL's (KSRL's own last/first 1.88), ksd_dense x0.83 (last/first 0.91); learned: final post_var x11.43 MPC-PSRL's (KSRL's own last/first 0.04), ksd_dense x1.35 (last/first 1.29) | **does not hold**: oracle: final post_var x55.61 MPC-PSRL's (KSRL's own last/first 0.02), ksd_dense x1.43 (last/first 1.30); learned: final post_var x11.85 MPC-PSRL's (KSRL's own last/first 0.04), ksd_dense x1.65 (last/first 1.44) |
# | which points: does KSD's choice beat a random buffer of the same size? | **does not hold**: mean return KSRL 138.1 against random 155.0 (3 seeds; per seed +11.3, -49.7, -12.4); best rule at this size: kernel-thinning 158.6 | **holds**: mean return KSRL -460.8 against random -522.2 (3 seeds; per seed +70.8, +73.5, +39.9); best rule at this size: ksrl -460.8 | **holds**: mean return KSRL -52.4 against random -69.3 (3 seeds; per seed +16.3, +14.1, +20.4); best rule at this size: kcenter -48.4 | **not measured**: no finished random-buffer run beside KSRL's |
#
# Grids not complete yet: the rows and verdicts above count only the finished runs.
# - pusher: 23 of 69 jobs of specs/claims-pusher.toml finished; incomplete blocks (finished of jobs): headline 6 of 15, headline-learned 2 of 15, public-schedule 4 of 6, model-free-10x 1 of 2, which-points 0 of 21.
# <!-- claims-table:end -->
#
# **Results on disk.** `results/` holds about 20.4 MB of committed runs: each run folder keeps `metrics.csv`,
# `config.json` and the small summaries the figures need; a run's `checkpoint.pt` exists only while it is unfinished and
# is never committed under `results/`. To carry unfinished runs to another machine, `python3 tools/handoff.py save` copies
# them (checkpoint included) into `handoff/`, which is committed, and `python3 tools/handoff.py restore` puts them back
# there; the sweep then resumes them (a checkpoint over 50 MB, such as a 10x model-free run's replay buffer, is left out
# and says so: that run starts again on a fresh machine). `results/diagnostics/` keeps small model snapshots taken from unfinished runs (15 MB;
# its README says what each is). Sweeps are TOML specs under `specs/` (`ksrl sweep SPEC`, on Ray).
#
# From Python, once installed:
#
# ```python
# import numpy as np
# from ksrl.core import IMQ, ksd, ksd_thin
#
# r = np.random.default_rng(0)
# Sig = np.array([[1.0, 0.8], [0.8, 1.0]])
# x = r.multivariate_normal(np.zeros(2), Sig, size=5000)     # a sample of the target N(0, Sig) ...
# x[:250] = r.normal(size=(250, 2)) * 0.4 + [3.0, -2.5]      # ... with 5% outliers
# score = -x @ np.linalg.inv(Sig)                              # the target's score at every point
# rho2 = ksd(x, score) ** 2                                    # the reference: KSD² of all the points
# keep = ksd_thin(x, score, eps=0.05 * rho2, min_size=100)     # eps is an absolute amount of KSD²: a fraction of rho2
# print(len(keep), ksd(x, score), ksd(x[keep], score[keep]), (keep < 250).sum())   # 100 0.871 0.069 0
# ```
#
# `eps` is how much KSD² the kept points may exceed $\rho^2$, the KSD² of *all* the points, by — an absolute amount, so
# a fixed number such as `1e-3` means nothing without knowing $\rho^2$ (on this sample it would keep 4 points). Take a
# fraction of $\rho^2$ and a `min_size`, as above; without a floor a contaminated sample, whose $\rho^2$ is large, is thinned
# to a handful of points (see `01_core`).

# %% [markdown]
# ## The library at a glance
#
# ```python
# from ksrl.core import IMQ, RBF, stein_kernel_matrix, ksd, ksd_u, ksd_thin, stein_thin
# from ksrl.budget import thinning_budget, coreset_floor, regret_exponents, budget_scale
# import gymnasium, ksrl.envs                        # registers the four tasks of the paper
#
# env = gymnasium.make("ksrl/Pusher7DOF-v0")         # also ksrl/CartPole-v0, ksrl/PendulumSwingUp-v0, ksrl/Reacher7DOF-v0
# r = ksrl.envs.reward_fn("pusher")                  # batched torch r(s, a, s') for the planner
#
# from ksrl.runs import train                        # MPC-PSRL and KSRL (Algorithm 1, ksrl.agent), resumable runs
# rows = train(env="cartpole", algo="ksrl", episodes=15, seed=0, oracle_reward=True, out="runs/ksrl0")
# ```
#
# | id | short name | $d_s$ | $d_a$ | $H$ |
# |---|---|---|---|---|
# | `ksrl/CartPole-v0` | `cartpole` | 4 | 1 | 200 |
# | `ksrl/PendulumSwingUp-v0` | `pendulum` | 3 | 1 | 200 |
# | `ksrl/Reacher7DOF-v0` | `reacher` | 17 | 7 | 150 |
# | `ksrl/Pusher7DOF-v0` | `pusher` | 20 | 7 | 150 |
#
# Benchmarks: `.venv/bin/python -m ksrl.bench core` and `.venv/bin/python -m ksrl.bench envs` print the speed and memory
# targets as ratios measured in one run (saved results in `results/bench/`).

# %%
#| hide
# the table above, checked against the registered environments
import gymnasium, ksrl.envs
for name, (env_id, d_s, d_a, H) in dict(cartpole=("ksrl/CartPole-v0", 4, 1, 200), pendulum=("ksrl/PendulumSwingUp-v0", 3, 1, 200),
                                       reacher=("ksrl/Reacher7DOF-v0", 17, 7, 150), pusher=("ksrl/Pusher7DOF-v0", 20, 7, 150)).items():
    env = gymnasium.make(env_id)
    assert ksrl.envs.ENVS[name].id == env_id and env.spec.max_episode_steps == H
    assert env.observation_space.shape == (d_s,) and env.action_space.shape == (d_a,)

# %% [markdown]
# ## The notebooks
#
# | notebook | module | what it does |
# |---|---|---|
# | `00_stein` | `ksrl.stein` | base kernels, Stein's identity, the Stein kernel $k_0$: derived, checked against autograd, vectorised |
# | `01_core` | `ksrl.core` | KSD (V- and U-statistic), KSD thinning (Algorithm 2) plain and fast, greedy Stein thinning |
# | `02_budget` | `ksrl.budget` | the schedule $\epsilon_k$, $f(k)$, the regret / coreset-size trade-off and the paper's errata |
# | `03_envs` | `ksrl.envs` | cart-pole, pendulum swing-up, 7-DOF reacher and pusher, with batched reward functions |
# | `04_models` | `ksrl.models` | the feature network, the conjugate Bayesian linear regression (checked against its closed form), dynamics and reward models |
# | `05_planning` | `ksrl.planning` | CEM model-predictive control, batched, checked against LQR |
# | `06_agent` | `ksrl.agent` | Algorithm 1: MPC-PSRL and KSRL, their configuration, the thinning step, which score to thin with, one cart-pole result |
# | `06a_runs` | `ksrl.runs` | run folders: `train`, resume, provenance, `metrics.csv` and the scores read from it |
# | `07_baselines` | `ksrl.baselines` | SAC and DDPG (stable-baselines3) on the four tasks, in the agents' metrics columns |
# | `08_experiments` | `ksrl.experiments` | experiments as TOML specs, `ksrl sweep` on Ray, rliable aggregation, dictionary rules |
# | `09_report` | `ksrl.report` | tables, figures and probes of run folders; the per-task claims figures and the claims table |
# | `10_cartpole` … `13_pusher` | — | the paper's claims measured per task (claim → figure → table → caveat); tuning runs in appendices |
# | `90_cli` | `ksrl.cli` | the `ksrl` command line: `demo`, `train`, `plot`, `sweep`, `thin-demo` |
# | `91_bench` | `ksrl.bench` | `python -m ksrl.bench core` / `envs`: speed and memory targets as measured ratios |
# | `92_checks` | `ksrl.checks` | the integer and real-number tests every module's argument checks share |
#
# Notebooks are the source: `ksrl/*.py` is generated from them by `nbdev-export` and is never edited by hand.

# %% [markdown]
# ## For developers
#
# **Configuration.** The project uses nbdev 3, which reads its settings from `[tool.nbdev]` in
# `pyproject.toml` and refuses the `settings.ini` of nbdev 2 — there is no `settings.ini` here.
# Package metadata and dependencies live in the same file (`[project]`, with a `dev` extra).
#
# **What `python3 dev.py test` checks**, in order, stopping at the first failure:
# 1. `nbdev-export` and `nbdev-clean`, run on a copy of the tree, change nothing — so `ksrl/*.py` is exactly
#    what the notebooks export (a hand edit fails) and the notebooks are clean;
# 2. `nbdev-test` runs every notebook (cells flagged `#| slow` are skipped);
# 3. `pytest tests/`: the jupytext pair check (each notebook and its py:percent twin hold the same cells,
#    compared by content, never by timestamp), README = `index.ipynb`, and the package's own tests.
#
# **Adding a notebook.** Write `nbs/NN_name.py` in py:percent format (or create `nbs/NN_name.ipynb` in
# JupyterLab — `nbs/jupytext.toml` pairs every notebook with its twin), start it with an H1 title, a `>`
# summary and `#| default_exp name`, mark exported cells `#| export`, then
#
# ```bash
# python3 dev.py sync nbs/NN_name.py        # twin -> notebook (outputs kept), nbdev-clean, twin, nbdev-export, README
# python3 dev.py execute nbs/NN_name.ipynb  # run it in place so the docs show its outputs
# ```
#
# and add it to the table above (then `python3 dev.py sync nbs/index.py`). Commit the notebook (with its outputs),
# its twin and the regenerated `ksrl/` files together.
#
# **One notebook's tests:** `.venv/bin/nbdev-test nbs/01_core.ipynb`.
# **The slow cells** (full sweeps, long training): `.venv/bin/nbdev-test --flags slow` (or `.venv/bin/nbdev-test --flags slow nbs/02_budget.ipynb` for one notebook).
# **JupyterLab:** `.venv/bin/jupyter lab nbs/` (add `--allow-root` when running as root, e.g. in a container) — edits to
# either twin are synced by jupytext on save.
#
# **Docs.** `python3 dev.py docs` builds the site into `docs/` offline: nbdev's processors, then MkDocs Material with a
# bundled MathJax (Quarto, which `nbdev-docs` uses, cannot be installed here; `nbs/_quarto.yml` stays valid for machines
# that have it). `tests/test_docs.py` builds it and checks every page in headless Chromium. Open `docs/index.html`
# directly — search works from disk too (Material's offline plugin and a bundled copy of its `iframe-worker` shim; the
# browser test types a word into the search box over `file://`) — or serve it: `python3 -m http.server -d docs 8000`,
# then http://localhost:8000/index.html. The notebook → Markdown step is this
# repo's own (`tools/build_docs.py`): nbconvert's Markdown exporter was tried on nbdev's processed notebooks and leaves what
# Quarto would handle undone — 34 `#|` option lines in `00_stein`'s code and 74 in `06_agent`'s, the frontmatter as text,
# outputs as unlabelled indented blocks, and it rejects nbdev's execution metadata — so the glue it would need is the
# converter itself; the converter's maths, link and layout handling are tested on the built pages instead.
#
# **README.** `README.md` is generated from this notebook (`nbs/index.ipynb`) with
# `.venv/bin/python tools/make_readme.py`; a test fails when they drift. (`nbdev-readme` needs Quarto,
# which cannot be installed on these machines.)
