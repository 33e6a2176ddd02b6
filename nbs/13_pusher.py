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
                         public_pairs, public_text, side_by_side, verdicts, which_points_means, which_points_verdict)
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
print(grid_state(SPEC, ROOT, history=[Path("..") / "results"]))   # model-free jobs: from the other tasks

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

# %%
#| hide
# the numbers the text below quotes (it must change when the committed runs do)
assert q["oracle", "mpc-psrl"]["seeds"] == q["oracle", "ksrl"]["seeds"] == 3
assert round(q["oracle", "ksrl"]["size_share"], 3) == 0.073
assert [round(q["oracle", a]["mean_value"], 1) for a in ("mpc-psrl", "ksrl")] == [-103.9, -113.9]
assert round(q["oracle", "ksrl"]["paired"]["mean"], 1) == -10.1 and q["oracle", "ksrl"]["paired"]["hi"] < 0
_seedwise = [mean_return(read_metrics(ROOT / "headline" / "ksrl" / f"s{sd}"))
             - mean_return(read_metrics(ROOT / "headline" / "mpc-psrl" / f"s{sd}")) for sd in (100, 101, 102)]
assert [round(x, 1) for x in _seedwise] == [-8.0, -13.3, -9.0]                  # lower on every seed
_m = {(a, sd): read_metrics(ROOT / "headline" / a / f"s{sd}") for a in ("mpc-psrl", "ksrl") for sd in (100, 101, 102)}
_part = lambda a, lo, hi: [float(np.mean([r["return"] for r in _m[a, sd][lo:hi]])) for sd in (100, 101, 102)]
_early = [k - m for k, m in zip(_part("ksrl", 1, 51), _part("mpc-psrl", 1, 51))]
_late = [k - m for k, m in zip(_part("ksrl", 151, 201), _part("mpc-psrl", 151, 201))]
assert all(-31 < d < -19 for d in _early) and all(-6 < d < -4 for d in _late)    # episodes 1-50 and 151-200
# the learned reward: one seed each so far
assert q["learned", "mpc-psrl"]["seeds"] == q["learned", "ksrl"]["seeds"] == 1
assert q["learned", "ksrl"]["p_improve"] is None
_l = {a: read_metrics(ROOT / "headline-learned" / a / "s100") for a in ("mpc-psrl", "ksrl")}
assert [round(mean_return(_l[a]), 1) for a in ("mpc-psrl", "ksrl")] == [-129.7, -120.3]
_blk = {a: [float(np.mean([r["return"] for r in _l[a][i:i + 50]])) for i in (1, 51, 101, 151)] for a in _l}
assert [round(x, 1) for x in (_blk["ksrl"][0], _blk["mpc-psrl"][0], _blk["mpc-psrl"][2])] == [-154.9, -129.6, -147.0]
assert all(k > m for k, m in zip(_blk["ksrl"][1:], _blk["mpc-psrl"][1:]))        # KSRL ahead over episodes 51-200
assert [round(float(np.mean([r["return"] for r in _l[a][-10:]])), 1) for a in ("ksrl", "mpc-psrl")] == [-107.1, -112.9]

# %% [markdown]
# **What the headline runs show so far** (the claims issue's minimum: seeds 100–102 with the oracle reward, 100 with
# the learned one; iCEM at 254 sequences a step, light training schedule):
#
# * **With the oracle reward claim (a) does not hold on the pusher.** KSRL keeps 7.3% of the transitions (2,205 of
#   30,150) and its mean return over the 200 planned episodes is lower than MPC-PSRL's on every seed: −113.9 against
#   −103.9 (paired difference −10.1, 95% interval [−17.1, −3.1]; seed by seed −8.0, −13.3, −9.0).
# * Most of the gap is early. Over episodes 1–50 KSRL trails by 20 to 31 in mean return, over episodes 151–200 by 4 to
#   6 on every seed: it learns more slowly and nearly catches up, as on the reacher, but does not reach MPC-PSRL's level
#   within the 200 episodes.
# * **With the learned reward, on its one seed so far (100), KSRL does better than MPC-PSRL**: mean return −120.3
#   against −129.7. It trails over episodes 1–50 (−154.9 against −129.6) and leads over each later block of 50
#   episodes; MPC-PSRL's run has a bad stretch (episodes 101–150: −147.0) and stays well below its oracle-reward runs
#   (−129.7 against −103.9), while KSRL's ends near its own (last 10 episodes −107.1 against −112.9). One seed makes
#   no verdict: P(better) needs two of each, and the learned-reward seeds 101–104 are in the spec's last block.
# * *Caveat.* Three seeds with the oracle reward, one with the learned reward (the claims issue's minimum for the
#   pusher); the all-data variant and seeds 103–104 are in the spec's last block, not yet run (`ksrl sweep
#   specs/claims-pusher.toml`). The size is the floor's, as on every task (the KSD budget never binds; `02_budget`).

# %% [markdown]
# **The model-free baselines** learn from the env's reward with stable-baselines3's defaults, at the same (K + 1) × H steps,
# and once at 10× the steps:

# %%
mf_mean, ref = model_free(ROOT)
print(model_free_text(ROOT, TASK))

# %%
#| hide
from ksrl.report import seed_means
_mf = {a: seed_means(ROOT, "model-free", a) for a in ("sac", "ddpg")}
assert [len(v) for v in _mf.values()] == [5, 5] and [round(mf_mean[a], 1) for a in ("sac", "ddpg")] == [-147.8, -140.3]
_mb = max(max(seed_means(ROOT, "headline", a).values()) for a in ("mpc-psrl", "ksrl"))       # the best model-based seed
_mbmin = min(min(seed_means(ROOT, "headline", a).values()) for a in ("mpc-psrl", "ksrl"))
assert max(max(v.values()) for v in _mf.values()) < _mbmin          # every model-free seed below all of them
assert round(_mbmin, 1) == -117.6 and round(_mb, 1) == -103.2
_sac = {sd: read_metrics(ROOT / "model-free" / "sac" / sd) for sd in _mf["sac"]}
_sac_blocks = [float(np.mean([np.mean([r["return"] for r in m[i:i + 50]]) for m in _sac.values()])) for i in (1, 151)]
assert [round(x) for x in _sac_blocks] == [-238, -119]
assert list(ref) == ["sac"]                                                       # the 10x reference: SAC's so far
_sac10 = [r["return"] for r in read_metrics(ROOT / "model-free-10x" / "sac" / "s100")]
assert len(_sac10) == 2010 and round(float(np.mean(_sac10[-10:])), 1) == -81.4
_last50 = [float(np.mean([r["return"] for r in _m[a, sd][151:]])) for a in ("mpc-psrl", "ksrl") for sd in (100, 101, 102)]
assert max(_last50) < np.mean(_sac10[-10:]) - 15                    # above every model-based run's last 50 episodes
assert round(max(_last50), 1) == -98.8 and round(float(np.mean(_sac10[:200])), 1) == -154.4

# %% [markdown]
# **What the model-free runs show** (5 seeds each, 30,150 environment steps, stable-baselines3's defaults, the env's
# reward): SAC returns −147.8 on average over the planned episodes and DDPG −140.3, every seed of either below every
# seed of MPC-PSRL and KSRL with the oracle reward (−117.6 to −103.2). SAC starts far lower (about −238 over episodes
# 1–50, mean over seeds) and gets to about −119 over episodes 151–200, still below the model-based agents' mean returns
# over the whole run. At 10× the steps (one run, seed 100, 2,010 episodes) SAC keeps improving. Over its last 10
# episodes it returns −81.4, above every model-based oracle-reward run's mean over its own last 50 episodes (at best
# −98.8). Its first 200 episodes return −154.4, as at the budget. On the pusher, then, the model-based agents' advantage is
# one of sample efficiency: SAC overtakes them, with ten times the data. *Caveat:* not tuned per task (the grid's rule);
# DDPG's 10× run has not run yet.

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
_wall = {a: [sum(r["wall_s"] for r in _m[a, sd]) / 60 for sd in (100, 101, 102)] for a in ("mpc-psrl", "ksrl")}
_share = lambda a, key: [sum(r[key] for r in _m[a, sd]) / sum(r["wall_s"] for r in _m[a, sd]) for sd in (100, 101, 102)]
assert [round(x, 1) for x in _wall["mpc-psrl"]] == [49.5, 50.1, 42.5]
assert [round(x, 1) for x in _wall["ksrl"]] == [26.8, 26.0, 21.5]
assert [round(k / m, 2) for k, m in zip(_wall["ksrl"], _wall["mpc-psrl"])] == [0.54, 0.52, 0.51]
assert all(0.36 < x < 0.40 for x in _share("mpc-psrl", "train_s"))        # MPC-PSRL: training 36-40% of its time
assert all(0.90 < x < 0.92 for x in _share("ksrl", "plan_s"))             # KSRL: planning 90-92% of its time
assert {_m[a, sd][-1]["dictionary_size"] for a in ("mpc-psrl", "ksrl") for sd in (100, 101, 102)} == {30150, 2205}

# %% [markdown]
# *Under the light schedule* the pusher, unlike the reacher, already shows a saving. At 30,150 transitions MPC-PSRL's
# five epochs over all the data each episode are 36–40% of its run (it took 49.5, 50.1 and 42.5 min on seeds 100–102),
# while KSRL fits its networks on its 2,205 points and spends 90–92% of its run planning: 26.8, 26.0 and 21.5 min, 51–54%
# of MPC-PSRL's on the same seed. *Caveat:* these runs were not paired side by side (each ran beside whichever job the
# other worker had, and beside this session's notebook runs; `results/claims/machine_load.log`), so the ratio is only
# indicative; the claim's measure is the public-schedule pairs, which run side by side (seed 100 below).

# %% [markdown]
# ### The public-schedule pair, seed 100
#
# The pair's two runs started at one moment (07:25:19 UTC on 2026-12-25, from a worktree at 80a8bdb) on the two workers;
# `public_text` above gives each run's wall-clock and its parts. Both runs were resumed on the same machine:
# MPC-PSRL's at the session's end (episode 96) and at episode 150 (from 505cbff, whose code differs only where every rollout of a
# planner iteration overflows, which raised before); KSRL's at episode 181, after it had failed there.

# %%
_blocks = lambda rows: [float(np.mean([r["return"] for r in rows[i:i + 50]])) for i in (1, 51, 101, 151)]
def pair_reading(seed: int):
    """Print a public-schedule pair's runs beside the same seed's light-schedule runs; return their rows and each
    public run's `diverged` shares (the episodes that recorded one)."""
    pub = {a: read_metrics(ROOT / "public-schedule" / a / f"s{seed}") for a in ("mpc-psrl", "ksrl")}
    light = {a: _m[a, seed] for a in ("mpc-psrl", "ksrl")}
    for a in ("mpc-psrl", "ksrl"):
        for name, rr in (("public", pub[a]), ("light", light[a])):
            print(f"{HEADLINE[a]:9} {name:6} s{seed}: mean return {mean_return(rr):7.1f}; by blocks of 50 episodes "
                  + ", ".join(f"{x:.1f}" for x in _blocks(rr))
                  + f"; wall {sum(r['wall_s'] for r in rr) / 60:5.1f} min, "
                  + f"training {sum(r['train_s'] for r in rr) / 60:5.1f}")
    div = {a: [r["diverged"] for r in pub[a] if r.get("diverged") == r.get("diverged")] for a in pub}
    print({a: (len(v), round(float(np.mean(v)), 3)) for a, v in div.items()},
          "(episodes with the planner's overflow share recorded, its mean)")
    return pub, light, div

_pub, _light, _div = pair_reading(100)

# %% [markdown]
# The runs' models, from snapshots of their checkpoints under both schedules (`results/diagnostics/`, README there;
# `tools/rollout_overflow.py`): the share of random-action rollouts that overflow (5 posterior draws × 10 start states
# of the last episode × 100 sequences of 25 steps), the Frobenius norms of the dynamics network's five weight matrices,
# and the posterior-mean model's one-step slope (spectral norm of d s'/d s, median over 30 states of the last episode)
# on the data and at twice the state:

# %%
import importlib.util
_spec = importlib.util.spec_from_file_location("rollout_overflow", Path("..") / "tools" / "rollout_overflow.py")
ro = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(ro)
DIAG = Path("..") / "results" / "diagnostics" / TASK
_over, _wn, _slope = {}, {}, {}
for d in sorted(DIAG.glob("*/*/*"), key=lambda d: (d.parts[-3] != "headline", d.parts[-2], d.name)):
    k = (d.parts[-3], d.parts[-2], d.name)            # (schedule block, algorithm, seed and episode)
    ag = ro.load(d)
    _over[k], _wn[k], _slope[k] = ro.overflow_share(ag), ro.weight_norms(ag), (ro.step_slope(ag), ro.step_slope(ag, 2.0))
    print(f"{'light' if k[0] == 'headline' else 'public':6} {HEADLINE[k[1]]:9} {k[2]:10} overflow {_over[k]:6.1%}; "
          f"weights {' '.join(f'{w:5.1f}' for w in _wn[k])}; slope {_slope[k][0]:5.2f} on the data, "
          f"{_slope[k][1]:8.1f} at 2x")

# %%
#| hide
import json
from datetime import datetime, timedelta
_pw = {a: sum(r["wall_s"] for r in _pub[a]) / 60 for a in _pub}
assert [round(_pw[a], 1) for a in ("mpc-psrl", "ksrl")] == [177.6, 44.8]
assert round(_pw["ksrl"] / _pw["mpc-psrl"], 2) == 0.25
_ptrain = {a: sum(r["train_s"] for r in _pub[a]) / 60 for a in _pub}
assert [round(_ptrain[a], 1) for a in ("mpc-psrl", "ksrl")] == [152.4, 14.5]
assert [round(mean_return(_pub[a]), 1) for a in ("mpc-psrl", "ksrl")] == [-120.5, -132.4]
assert all(mean_return(_pub[a]) < mean_return(_light[a]) - 15 for a in _pub)     # both below their light-schedule run
assert all(_blocks(_pub[a])[2] < _blocks(_light[a])[2] - 20 for a in _pub)        # episodes 101-150
assert [len(_div[a]) for a in ("mpc-psrl", "ksrl")] == [51, 20]                   # recorded from 505cbff on
assert 0.5 < np.mean(_div["mpc-psrl"]) < 0.65 and 0.35 < np.mean(_div["ksrl"]) < 0.5
_late = [("public-schedule", "ksrl", "s100-ep180"), ("public-schedule", "mpc-psrl", "s100-ep146"),
         ("public-schedule", "mpc-psrl", "s101-ep149")]
assert [round(_over[k], 3) for k in _late] == [0.884, 0.67, 0.957]                # random-action rollouts (snapshots)
assert all(_over[k] == 0.0 for k in _over if k not in _late)                      # light schedule, and public early
assert all(1.2 < _slope[k][0] < 1.7 and _slope[k][1] > 1000 for k in _late)       # tame on the data, steep off it
assert all(_slope[k][1] < 25 for k in _slope if k not in _late)
assert all(max(_wn[k][1:4]) > 1.9 * max(_wn[j][1:4]) for k in _late for j in _wn if j not in _late)
# side by side: each of KSRL's two stretches lies inside one of MPC-PSRL's, whose cut-off ends are bounded below by the
# episodes finished in them (config.json's resumes say where each stretch began)
_rt = json.loads((ROOT / "public-schedule" / "run_times.json").read_text())
_seg = {a: [(datetime.fromisoformat(g["start"]), g["seconds"]) for g in _rt[f"{a}/s100"]["segments"]] for a in _pub}
_from = {a: [0] + [x["from_episode"] for x in json.loads((ROOT / "public-schedule" / a / "s100" / "config.json")
                                                          .read_text()).get("resumed", [])] for a in _pub}
assert [len(_seg[a]) for a in ("mpc-psrl", "ksrl")] == [len(_from[a]) for a in ("mpc-psrl", "ksrl")] == [3, 2]
def _ends(a):
    bounds = _from[a] + [len(_pub[a])]
    return [t + timedelta(seconds=sec if sec is not None else sum(r["wall_s"] for r in _pub[a][lo:hi]))
            for (t, sec), lo, hi in zip(_seg[a], bounds, bounds[1:])]
_inside = [any(tm <= tk and ek <= em for tm, em in zip([t for t, _ in _seg["mpc-psrl"]], _ends("mpc-psrl")))
           for tk, ek in zip([t for t, _ in _seg["ksrl"]], _ends("ksrl"))]
assert _inside == [True, True]
assert side_by_side(ROOT)["s100"][:2] == (2820.0, 2820.0)      # the same, by ksrl.report: every KSRL second beside MPC-PSRL
assert sum(sec for _, sec in _seg["ksrl"]) == 2820
_loss = [round(r[-1]["train_loss"], 4) for r in (_pub["ksrl"], _light["ksrl"], _pub["mpc-psrl"], _light["mpc-psrl"])]
assert _loss == [0.0021, 0.0068, 0.0855, 0.0138]

# %% [markdown]
# **What the pair shows.** Under the public schedule (50 epochs over the training set after every episode) MPC-PSRL
# took 177.6 min, 152.4 of them training its networks on up to 30,150 transitions; KSRL took 44.8 min, 14.5 of them
# training on its ~2,000 points: **25% of MPC-PSRL's wall-clock**, so by its rule claim (b) holds on this one pair.
# KSRL was never alone: each of its two stretches (07:25:19 to its failure 2,469 s later, and the 351 s after the fix)
# lies inside one of MPC-PSRL's (whose ends, cut off by the session's end and a restart, are bounded below by the
# episodes they finished); MPC-PSRL's last 63 minutes had the model-free jobs beside it.
#
# *But the public schedule lowers both agents' return on the pusher, and breaks their models.* Mean return −120.5
# (MPC-PSRL) and −132.4 (KSRL), against −103.2 and −111.1 for the same seed under the light schedule; the loss is in the
# second half (episodes 101–150: −127.9 and −131.8 against −101.1 and −105.6), while the light-schedule runs keep
# improving. The reason is in the models: random-action rollouts of 25 steps from the last episode's states overflow
# (NaN or infinite return) for 88% of sequences in KSRL's model after episode 180 and 67% in MPC-PSRL's after episode
# 146, and 96% in MPC-PSRL's on seed 101 after episode 149; for none in the public runs' models at episodes 49 and 101
# (seed 101) nor in the light schedule's runs at episodes 82–103 (the table above; the seed-100 public runs' hand-off
# checkpoints at episodes 39–84, commits 463799d and 6b35ae7, not kept as snapshots, read 0.0% too). The planner's own sequences overflow too: 58% of them on average over MPC-PSRL's episodes
# 150–200 and 41% over KSRL's 181–200 (the `diverged` column, recorded since 505cbff). The planner ranks overflowing
# sequences last; before 505cbff it stopped the run where none was finite, which is how KSRL's run failed at episode 181;
# the fix keeps the warm-start plan there and counts it.
#
# *Why the models explode: their weights grow.* The networks are carried over between episodes and trained 50 epochs
# after each, with no weight decay. In the late snapshots the largest hidden weight matrix has a Frobenius norm of 119
# (KSRL s100 after episode 180) and 317–341 (MPC-PSRL s100 after 146, s101 after 149), against 32–61 in the light
# schedule's runs and in the public runs early on (the table above). On the data the late models stay tame: the
# posterior-mean model's one-step slope at the last episode's states is 1.3–1.6. At twice those states it is 2,300–6,700,
# against 3–14 for every other snapshot. A rollout that leaves the data is then stretched by a large factor at every
# step, and within the planner's 25-step horizon that overflows float32. The training loss does not show it: KSRL's final loss is
# lower than under the light schedule (0.0021 against 0.0068, a tight fit to its dictionary), MPC-PSRL's higher (0.0855
# against 0.0138). This explanation rests on seven snapshots; it has not been tested by a controlled run. No run here
# trains the public schedule with weight decay, re-initialised networks or a bound on predicted states.
#
# ### The second pair, seed 101
#
# Both runs from 505cbff, started at one moment (10:39:58 UTC); MPC-PSRL's was resumed once, at episode 91, after the
# session's end, and finished alone beside the model-free jobs.

# %%
_pub1, _light1, _div1 = pair_reading(101)

# %%
#| hide
_pw1 = {a: sum(r["wall_s"] for r in _pub1[a]) / 60 for a in _pub1}
assert [round(_pw1[a], 1) for a in ("mpc-psrl", "ksrl")] == [195.1, 43.3] and round(_pw1["ksrl"] / _pw1["mpc-psrl"], 2) == 0.22
assert [round(mean_return(_pub1[a]), 1) for a in ("mpc-psrl", "ksrl")] == [-128.7, -125.2]
assert all(mean_return(_pub1[a]) < mean_return(_light1[a]) - 7 for a in _pub1)          # both below the light schedule
assert [next(i for i, r in enumerate(_pub1[a]) if r["diverged"] > 0) for a in ("mpc-psrl", "ksrl")] == [85, 140]
assert side_by_side(ROOT)["s101"][:2] == (2743.0, 2743.0)                          # every KSRL second beside MPC-PSRL

# %% [markdown]
# **What the second pair shows.** MPC-PSRL took 195.1 min (171.0 of them training), KSRL 43.3 min: **22% of
# MPC-PSRL's wall-clock**, every second of KSRL's run beside MPC-PSRL's. This time KSRL's mean return is the higher one
# (−125.2 against −128.7). Both are again below their light-schedule runs on the same seed (−117.6 and −104.4). The
# same failure appears: the planner's sequences first overflow at episode 85 (MPC-PSRL) and 140 (KSRL), and both runs'
# returns fall after that (episodes 151–200: −144.8 and −138.9).
#
# *Caveat.* Two pairs of three. The wall-clock shares (25% and 22%) are savings at a return that is lower on one seed
# and higher on the other. The public schedule is the public MPC-PSRL code's; that it breaks the pusher's models here
# says that schedule (with these networks, carried over, and no bound on predicted states) is a poor fit for the pusher,
# for both agents.

# %% [markdown]
# ## Claim (c): posterior variance and KSD
#
# The fourth and fifth panels of the figures above: `post_var` (epistemic variance of Δs at the episode's state-actions
# over the random episode's Var(Δs)) and `ksd_dense` (every dictionary under the same all-data posterior and kernel). The
# table's `post_var` column is KSRL's final value over MPC-PSRL's, seed by seed.

# %%
#| hide
_pv = [_m["ksrl", sd][-1]["post_var"] / _m["mpc-psrl", sd][-1]["post_var"] for sd in (100, 101, 102)]
assert [round(x) for x in _pv] == [56, 25, 118] and round(q["oracle", "ksrl"]["post_var_ratio"], 1) == 55.6
assert [round(q["oracle", a]["post_var_trend"], 3) for a in ("mpc-psrl", "ksrl")] == [0.001, 0.015]
assert [round(q["oracle", a]["ksd_dense_trend"], 2) for a in ("mpc-psrl", "ksrl")] == [0.91, 1.30]
_first = {(_m["ksrl", sd][1]["dictionary_size"], _m["mpc-psrl", sd][1]["dictionary_size"]) for sd in (100, 101, 102)}
assert _first == {(201, 300)}
_lk = q["learned", "ksrl"]
assert [round(_lk[k], 2) for k in ("post_var_ratio", "post_var_trend", "ksd_dense_trend")] == [11.85, 0.04, 1.44]

# %% [markdown]
# **What the curves show** (oracle reward, seeds 100–102). Both posteriors' variance falls: MPC-PSRL's by a factor of
# about 1,000 over the planned episodes (last over first, median over seeds: 0.001), KSRL's by a factor of about 65
# (0.015), since its dictionary grows from 201 to 2,205 points (MPC-PSRL's data from 300 to 30,150). KSRL ends 25 to
# 118 times MPC-PSRL's variance (median 55.6), above the $N/n = 13.7$ that an unweighted coreset's $1/n$ scaling
# predicts. The like-for-like KSD moves the other way: MPC-PSRL's falls a little (last over first 0.91), KSRL's rises
# (1.30). So on the pusher KSRL's posterior variance does decay, but about 15 times more slowly than the dense one's and
# to a level far above it, and its KSD does not converge: claim (c) does not hold by the rule stated at the top. With
# the learned reward (one seed) it is the same: KSRL ends 11.9 times MPC-PSRL's variance (its own last over first
# 0.04) and its KSD rises (1.44).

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
