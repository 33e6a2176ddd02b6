# %% [markdown]
# # Reports of runs
#
# > Tables, figures and probes that read run folders: the per-episode curves of a group of runs, the floor sweep's
# > return-against-size figure, the per-task table against the targets, where an episode's time goes, and the probes of
# > which points a dictionary keeps. Every function takes the folders it reads as arguments.

# %%
#| default_exp report

# %%
#| hide
from nbdev.showdoc import show_doc

# %%
#| export
from __future__ import annotations
import dataclasses, json, math, os, sys, time, warnings
from pathlib import Path
import numpy as np
import torch
from tqdm import tqdm
from ksrl.envs import ENVS
from ksrl.envs import reward_fn
from ksrl.models import DynamicsModel
from ksrl.planning import make_planner, rollout_return
from ksrl.checks import is_int
from ksrl.agent import (SCHEDULES, LIGHT_CEM, PSRLAgent, ThinConfig, default_config, points_and_scores,
                        schedule_epochs, size_floor, thin)
from ksrl.runs import (THRESHOLDS, _atomic_write, git_commit, read_config, read_metrics, mean_return, first_at,
                       last_return, load_agent, paired_difference)

# %%
import csv, shutil, tempfile
torch.set_num_threads(1)


# %% [markdown]
# ## Figures and summaries of runs
#
# `plot_runs` draws, for a list of run folders grouped by label, the five per-episode curves the paper shows: return,
# dictionary size, return against cumulative wall-clock, the dictionary's KSD, and the posterior variance (mean ±
# std over the seeds in each group). `summarize` gives one line per group.

# %%
#| export
def run_label(cfg: dict) -> str:
    "A short label of a run's config: algorithm, and for the sized ones the floor (c, alpha)."
    t = cfg["thin"]
    base = cfg["algo"] + ("" if cfg["oracle_reward"] else " (learned r)")
    return base if cfg["algo"] == "mpc-psrl" else f"{base} c={t['floor_c']:g} α={t['alpha']:g}"

def load_runs(dirs, envs: dict | None = None) -> dict:
    """{label: [rows of each run]} for run folders `dirs` (label from each config.json); `envs`, if given, gets
    {label: task}."""
    groups = {}
    for d in dirs:
        d = Path(d)
        if not (d / "metrics.csv").exists(): continue
        cfg, rows = read_config(d)["config"], read_metrics(d)
        if not rows: continue                               # a header-only file: no episode finished yet
        groups.setdefault(run_label(cfg), []).append(rows)
        if envs is not None: envs[run_label(cfg)] = cfg["env"]
    return groups

def _curve(runs, key, cumulative=False):
    "(episodes, values (runs × episodes)) of `key`, cut to the shortest run."
    n = min(len(r) for r in runs)
    a = np.array([[row[key] for row in r[:n]] for r in runs], dtype=float)
    if cumulative: a = np.cumsum(np.nan_to_num(a), 1)
    return np.arange(n), a

def plot_runs(dirs, path=None, title: str = ""):
    "Return, dictionary size, return vs wall-clock, KSD and posterior variance per episode (mean ± std over seeds)."
    import matplotlib
    if "ipykernel" not in sys.modules: matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    groups = load_runs(dirs)
    if not groups: raise ValueError(f"no finished episodes in {list(map(str, dirs))}: nothing to plot")
    fig, ax = plt.subplots(1, 5, figsize=(22, 4))
    for i, (label, runs) in enumerate(sorted(groups.items())):
        col = f"C{i % 10}"
        for a, key, ylabel in [(ax[0], "return", "return"), (ax[1], "dictionary_size", "dictionary size"),
                               (ax[3], "ksd_dense", "KSD of the dictionary, all-data posterior"),
                               (ax[4], "post_var", "epistemic var. of Δs / Var(Δs), random ep.")]:
            x, y = _curve(runs, key)
            with warnings.catch_warnings():   # episode 0 has no KSD: an all-NaN column is expected
                warnings.simplefilter("ignore", RuntimeWarning)
                m, s = np.nanmean(y, 0), np.nanstd(y, 0)
            a.plot(x, m, color=col, label=f"{label} ({len(runs)})")
            a.fill_between(x, m - s, m + s, color=col, alpha=0.15)
            a.set(xlabel="episode", ylabel=ylabel)
        _, w = _curve(runs, "wall_s", cumulative=True)
        _, r = _curve(runs, "return")
        ax[2].plot(w.mean(0) / 60, r.mean(0), color=col)
        ax[2].set(xlabel="wall-clock (min, mean over seeds)", ylabel="return")
    # log scale where there is something positive to show (old runs: NaN columns)
    for a in ax[1:2].tolist() + ax[3:].tolist():
        ys = np.concatenate([np.asarray(l.get_ydata(), dtype=float) for l in a.get_lines()] or [np.zeros(0)])
        if (np.isfinite(ys) & (ys > 0)).any(): a.set_yscale("log")
        else:
            a.text(0.5, 0.5, "not recorded by these runs", ha="center", va="center", transform=a.transAxes,
                   color="gray")
    ax[0].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    if path is not None: fig.savefig(path, dpi=90)
    return fig

def summarize(dirs, last: int = 3) -> list[dict]:
    "Per label: seeds, mean return of the last `last` episodes (mean and min over seeds), final size, total wall-clock."
    out = []
    envs = {}
    for label, runs in sorted(load_runs(dirs, envs).items()):
        lastret = [last_return(rows, last) for rows in runs]
        firsts = [first_at(rows, THRESHOLDS[envs[label]]) for rows in runs]
        out.append(dict(label=label, seeds=len(runs), episodes=min(len(r) for r in runs) - 1,
                        last_return=float(np.mean(lastret)), last_return_min=float(np.min(lastret)),
                        mean_return=float(np.mean([mean_return(rows) for rows in runs])),
                        first_at=float(np.nanmean(firsts)) if not all(map(math.isnan, firsts)) else math.nan,
                        final_size=float(np.mean([rows[-1]["dictionary_size"] for rows in runs])),
                        wall_min=float(np.mean([sum(r["wall_s"] for r in rows) for rows in runs]) / 60),
                        plan_s=float(np.mean([sum(r["plan_s"] for r in rows) for rows in runs])),
                        train_s=float(np.mean([sum(r["train_s"] for r in rows) for rows in runs])),
                        thin_s=float(np.mean([sum(r["thin_s"] for r in rows) for rows in runs]))))
    return out

def format_summary(rows) -> str:
    head = (f"{'run':34} {'seeds':>5} {'ep':>3} {'last-3 return':>14} {'(min)':>7} {'mean, all ep.':>13} "
            f"{'first at thr.':>13} {'final |D|':>9} {'wall min':>8} {'plan s':>7} {'train s':>7} {'thin s':>6}")
    return "\n".join([head] + [f"{r['label']:34} {r['seeds']:5d} {r['episodes']:3d} {r['last_return']:14.1f} "
                               f"{r['last_return_min']:7.1f} {r['mean_return']:13.1f} {r['first_at']:13.1f} "
                               f"{r['final_size']:9.0f} {r['wall_min']:8.2f} {r['plan_s']:7.1f} {r['train_s']:7.1f} "
                               f"{r['thin_s']:6.1f}" for r in rows])


# %% [markdown]
#

# %% [markdown]
# ## The floor sweep
#
# `floor_sweep_table` groups the runs under a root by algorithm, floor constant $c$ and $\alpha$; `plot_floor_sweep` draws
# the return (mean of the last episodes) against the final dictionary size.

# %%
#| export
def run_dirs(root) -> list[Path]:
    "Every run folder (holding metrics.csv) under `root`."
    return sorted(p.parent for p in Path(root).rglob("metrics.csv"))

def floor_sweep_table(root, last: int = 3) -> list[dict]:
    "Per config of the floor sweep: algo, c, alpha, seeds, final dictionary size and last-`last` return per seed."
    groups = {}
    for d in run_dirs(root):
        cfg, rows = json.loads((d / "config.json").read_text())["config"], read_metrics(d)
        key = (cfg["algo"], cfg["thin"]["floor_c"] if cfg["algo"] != "mpc-psrl" else None,
               cfg["thin"]["alpha"] if cfg["algo"] != "mpc-psrl" else None)
        groups.setdefault(key, []).append(dict(size=rows[-1]["dictionary_size"], ret=last_return(rows, last),
                                               episodes=len(rows) - 1, wall=sum(r["wall_s"] for r in rows),
                                               mean_ret=mean_return(rows),
                                               first=first_at(rows, THRESHOLDS[cfg["env"]])))
    return [dict(algo=a, c=c, alpha=al, seeds=len(v), size=float(np.mean([x["size"] for x in v])),
                 ret=float(np.mean([x["ret"] for x in v])),
                 mean_ret=float(np.mean([x["mean_ret"] for x in v])),
                 first_at=(float(np.nanmean([x["first"] for x in v]))
                           if any(not math.isnan(x["first"]) for x in v) else math.nan),
                 ret_min=float(min(x["ret"] for x in v)), ret_max=float(max(x["ret"] for x in v)),
                 episodes=min(x["episodes"] for x in v), wall=float(np.mean([x["wall"] for x in v])))
            for (a, c, al), v in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1] or 0, kv[0][2] or 0))]

def plot_floor_sweep(root, path=None, last: int = 3):
    """Return (mean of the last episodes) against final dictionary size: KSRL per (c, alpha), the random buffer,
    MPC-PSRL."""
    import matplotlib
    if "ipykernel" not in sys.modules: matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    tab = floor_sweep_table(root, last)
    fig, ax = plt.subplots(figsize=(8, 5))
    marks = {0.0: "o", 0.5: "s", 1.0: "^"}
    for r in tab:
        err = [[r["ret"] - r["ret_min"]], [r["ret_max"] - r["ret"]]]
        if r["algo"] == "ksrl":
            col = {0.0: "C0", 0.5: "C2", 1.0: "C3"}.get(r["alpha"], "C4")
            ax.errorbar(r["size"], r["ret"], yerr=err, fmt=marks.get(r["alpha"], "o"), color=col, capsize=3, ms=7,
                        label=f"KSRL α={r['alpha']:g}")
            ax.annotate(f"c={r['c']:g}", (r["size"], r["ret"]), textcoords="offset points", xytext=(6, -10),
                        fontsize=7, color=col)
        elif r["algo"] == "random":
            ax.errorbar(r["size"] * 1.04, r["ret"], yerr=err, fmt="x", color="C1", capsize=3, ms=8,
                        label="random buffer, same size (α=½)")
        elif r["algo"] == "mpc-psrl":
            ax.errorbar(r["size"], r["ret"], yerr=err, fmt="*", color="k", capsize=3, ms=14,
                        label="MPC-PSRL (all data)")
    h, l = ax.get_legend_handles_labels()
    uniq = dict(zip(l, h))
    ax.legend(uniq.values(), uniq.keys(), fontsize=8, loc="lower right")
    ax.set(xscale="log", xlabel="final dictionary size (transitions kept)",
           ylabel=f"return, mean of the last {last} episodes",
           title="cart-pole, oracle reward: return against dictionary size\n"
                 "(marker: mean over seeds; bar: min-max over seeds)")
    ax.axhline(150, color="gray", ls=":", lw=1)
    fig.tight_layout()
    if path is not None: fig.savefig(path, dpi=100)
    return fig, tab


# %%

# %% [markdown]
# ## Every task against its target

# %%
#| export
TARGETS = {"cartpole": (3, 150.0), "cartpole-learned-reward": (3, 150.0), "cartpole-learned-reward-r-in-h": (3, 150.0),
           "cartpole-learned-reward-net-on-all-data": (3, 150.0), "cartpole-learned-reward-conditional": (3, 150.0),
           "cartpole-learned-planning-reward": (3, 150.0),
           "pendulum": (3, -400.0), "pendulum-horizon-30": (3, -400.0), "reacher": (5, -60.0), "pusher": (5, None)}

def env_table(roots) -> list[dict]:
    "One row per (task, algo) over the run folders under `roots`: last-episodes return vs target, size, time split."
    out = []
    for task, (last, target) in TARGETS.items():
        for algo in ("mpc-psrl", "ksrl"):
            dirs = [d for root in roots for d in run_dirs(Path(root) / task / algo)]
            if task == "cartpole":
                dirs = [d for root in roots for d in run_dirs(Path(root) / "cartpole-floor" / algo)
                        if algo == "mpc-psrl"
                        or d.parent.name == f"c{ThinConfig().floor_c:g}_a{ThinConfig().alpha:g}"]  # the defaults
            if not dirs: continue
            runs = [read_metrics(d) for d in dirs]
            lastret = [last_return(rows, last) for rows in runs]
            tot = lambda key: float(np.mean([sum(r[key] for r in rows) for rows in runs]))
            env_ = task.split("-")[0]
            out.append(dict(task=task, algo=algo, seeds=len(runs), episodes=min(len(r) for r in runs) - 1, last=last,
                            ret=float(np.mean(lastret)), ret_min=min(lastret), target=target,
                            mean_ret=float(np.mean([mean_return(r) for r in runs])),
                            first_at=float(np.nanmean([first_at(r, THRESHOLDS[env_]) for r in runs]))
                            if any(not math.isnan(first_at(r, THRESHOLDS[env_])) for r in runs) else math.nan,
                            met=None if target is None else bool(np.mean(lastret) >= target),
                            size=float(np.mean([rows[-1]["dictionary_size"] for rows in runs])),
                            plan_s=tot("plan_s"), train_s=tot("train_s"), thin_s=tot("thin_s"), wall_s=tot("wall_s")))
    return out

def format_env_table(rows) -> str:
    head = (f"{'task':40} {'algo':9} {'seeds':>5} {'ep':>3} {'return (last n)':>16} {'min':>7} {'target':>7} "
            f"{'met':>4} {'mean, all':>9} {'first at':>8} {'final |D|':>9} {'plan s':>7} {'train s':>7} "
            f"{'thin s':>6} {'wall min':>8}")
    lines = [head]
    for r in rows:
        tgt = "" if r["target"] is None else f"{r['target']:g}"
        met = "" if r["met"] is None else ("yes" if r["met"] else "NO")
        lines.append(f"{r['task']:40} {r['algo']:9} {r['seeds']:5d} {r['episodes']:3d} {r['ret']:9.1f} "
                     f"(n={r['last']}) {r['ret_min']:7.1f} {tgt:>7} {met:>4} {r['mean_ret']:9.1f} "
                     f"{r['first_at']:8.1f} {r['size']:9.0f} {r['plan_s']:7.0f} {r['train_s']:7.1f} "
                     f"{r['thin_s']:6.1f} {r['wall_s'] / 60:8.2f}")
    return "\n".join(lines)


# %%

# %% [markdown]
# ## Where an episode's time goes, under each training schedule

# %%
#| export
def schedule_split(env: str = "pusher", sizes=(1500, 7500, 30000), schedules=SCHEDULES, plan_steps: int = 10,
                   cem: dict | None = None, seed: int = 0, out=None, progress: bool = True) -> list[dict]:
    """Per data size n and schedule: one episode's train (MPC-PSRL on n transitions, KSRL on its floor), thin (KSRL)
    and plan (H steps, from `plan_steps` timed steps with planner settings `cem`, default LIGHT_CEM) seconds, measured
    on random transitions. Rows are appended to the JSON file `out` as they finish (resumable)."""
    from ksrl.envs import random_transitions
    if env not in ENVS: raise ValueError(f"`env` must be one of {sorted(ENVS)}, got {env!r}")
    if not (sizes and all(is_int(n) and n >= 2 for n in sizes)):
        raise ValueError(f"`sizes` must be integers >= 2, got {sizes!r}")
    for sch in schedules: schedule_epochs(sch, env)
    out = Path(out) if out is not None else None
    rows = json.loads(out.read_text()) if out is not None and out.exists() else []
    done = {(r["n"], r["schedule"], r["algo"]) for r in rows}
    t, H = ENVS[env], ENVS[env].horizon
    S, A, S2, _ = random_transitions(env, max(sizes), seed)
    cfg0 = default_config(env, "ksrl", cem={**LIGHT_CEM, **(cem or {})})
    features = cfg0.model.hidden + 1
    jobs = [(n, sch, algo) for n in sizes for sch in schedules for algo in ("mpc-psrl", "ksrl")
            if (n, sch, algo) not in done]
    plan_s = None
    if jobs:   # compile and warm up the thinning path once, so that no timed call pays for it
        thin(DynamicsModel(t.obs_dim, t.act_dim, cfg0.model, seed=seed).fit_transitions(S[:60], A[:60], S2[:60]),
             S[:60], A[:60], S2[:60], cfg0.thin, 2, 30)
    for n, sch, algo in tqdm(jobs, desc=f"schedule split, {env}", disable=not progress):
        cfg = default_config(env, algo, schedule=sch, cem=dataclasses.asdict(cfg0.cem))
        size = n if algo == "mpc-psrl" else min(n, size_floor(cfg.thin, n // H, n, features))
        m = DynamicsModel(t.obs_dim, t.act_dim, cfg.model, seed=seed)
        g = torch.Generator().manual_seed(seed)
        t0 = time.perf_counter()
        m.fit_transitions(S[:size], A[:size], S2[:size], g)
        train_s = time.perf_counter() - t0
        thin_s = 0.0
        if algo == "ksrl":
            c = min(n, size + H)
            t0 = time.perf_counter()
            thin(m, S[:c], A[:c], S2[:c], cfg.thin, max(2, n // H), size)
            thin_s = time.perf_counter() - t0
            m.fit_posterior_transitions(S[:size], A[:size], S2[:size])
        if plan_s is None:                       # the planning of one episode does not depend on the data: timed once
            planner = make_planner(cfg.planner, getattr(cfg, cfg.planner), t.act_dim, t.action_low, t.action_high)
            step, rew = m.step_sampler(g), reward_fn(env, planning=True)
            t0 = time.perf_counter()
            for s0 in S[:plan_steps]:
                s0t = torch.as_tensor(s0, dtype=torch.float32)
                planner.plan(lambda acts: rollout_return(step, rew, s0t, acts), g)
            plan_s = (time.perf_counter() - t0) / plan_steps * H
        rows.append(dict(env=env, n=n, schedule=sch, algo=algo, dictionary=size, epochs=cfg.model.epochs,
                         train_s=train_s, thin_s=thin_s, plan_s=plan_s, threads=torch.get_num_threads(),
                         planner=dataclasses.asdict(cfg0.cem), load=os.getloadavg()[0], commit=git_commit()))
        if out is not None: _atomic_write(out, lambda p: p.write_text(json.dumps(rows, indent=1)))
    return rows

def format_schedule_split(rows) -> str:
    "One line per (n, schedule): MPC-PSRL's and KSRL's per-episode seconds and KSRL's share of MPC-PSRL's episode."
    by = {(r["n"], r["schedule"], r["algo"]): r for r in rows}
    lines = [f"{'n seen':>7} {'schedule':>8} | {'MPC-PSRL: train':>15} {'plan':>6} {'total':>6} | "
             f"{'KSRL |D|':>8} {'train':>6} {'thin':>5} {'plan':>6} {'total':>6} | {'KSRL / MPC-PSRL':>15}"]
    for (n, sch) in sorted({(r["n"], r["schedule"]) for r in rows}):
        a, b = by.get((n, sch, "mpc-psrl")), by.get((n, sch, "ksrl"))
        if a is None or b is None: continue
        ta, tb = a["train_s"] + a["plan_s"], b["train_s"] + b["thin_s"] + b["plan_s"]
        lines.append(f"{n:7d} {sch:>8} | {a['train_s']:15.1f} {a['plan_s']:6.1f} {ta:6.1f} | "
                     f"{b['dictionary']:8d} {b['train_s']:6.1f} {b['thin_s']:5.1f} {b['plan_s']:6.1f} {tb:6.1f} | "
                     f"{tb / ta:15.2f}")
    return "\n".join(lines)


# %%

# %% [markdown]
# ## Which points a dictionary keeps

# %%
#| export
def which_points(run_dir, size: int, seed: int = 0, tc: ThinConfig | None = None) -> dict:
    "KSD thinning vs a random subset of `size` points of a run's data: residuals, states, and refitted models' errors."
    ag = load_agent(run_dir)
    D = ag.data
    n = len(D["S"])
    tc = tc or ag.cfg.thin
    m = ag.model
    m.fit_posterior_transitions(D["S"], D["A"], D["S2"])
    H, _ = points_and_scores(m, D["S"], D["A"], D["S2"], "conditional")
    absE = np.abs(H[:, -ag.task.obs_dim:]).mean(1)
    keep_ksd, *_ = thin(m, D["S"], D["A"], D["S2"], tc, k=len(ag.rows), floor=size)
    keep_rand = np.sort(np.random.default_rng(seed).choice(n, len(keep_ksd), replace=False))
    out = dict(n=n, size=len(keep_ksd), absE_all=float(absE.mean()))
    for name, idx in [("ksd", keep_ksd), ("random", keep_rand)]:
        fresh = DynamicsModel(ag.task.obs_dim, ag.task.act_dim, ag.cfg.model, seed=seed)
        fresh.fit_transitions(D["S"][idx], D["A"][idx], D["S2"][idx], torch.Generator().manual_seed(seed))
        mu, _ = fresh.predict_next(D["S"], D["A"])
        out[f"absE_{name}"] = float(absE[idx].mean())
        out[f"state_spread_{name}"] = (np.abs(D["S"][idx] - D["S"].mean(0)) / D["S"].std(0)).mean(0).round(3).tolist()
        out[f"refit_error_{name}"] = float(np.sqrt((((mu.numpy() - D["S2"]) / ag.scale) ** 2).mean()))
    out["state_spread_all"] = (np.abs(D["S"] - D["S"].mean(0)) / D["S"].std(0)).mean(0).round(3).tolist()
    return out


# %%

# %% [markdown]
# ## Which dictionary breaks planning with the learned reward

# %%
#| export
def learned_reward_probe(run_dir, size: int, out=None, seeds=(0, 1, 2), steps: int = 4000) -> list:
    """Plan one episode with models refitted on parts of a learned-reward run's data: dynamics and reward on all data,
    on a KSD-thinned subset of `size`, or on a random subset. Every fresh network gets the same `steps` Adam steps
    (about what the run's warm-started network had in total). Rows are appended to the JSON file `out` as they finish
    (resumable)."""
    out = Path(out) if out is not None else None
    rows = json.loads(out.read_text()) if out is not None and out.exists() else []
    names = ["dynamics all, reward all", "dynamics KSD, reward all", "dynamics all, reward KSD",
             "dynamics random, reward all", "dynamics KSD, reward KSD"]
    done = {(r["condition"], r["seed"]) for r in rows}
    if all((c, sd) in done for c in names for sd in seeds): return rows      # nothing left to compute
    ag0 = load_agent(run_dir)
    D = ag0.data
    n = len(D["S"])
    if ag0.cfg.oracle_reward:
        raise ValueError(f"`run_dir` must hold a run with the learned reward, got oracle_reward=True in {run_dir}")
    ag0.model.fit_posterior_transitions(D["S"], D["A"], D["S2"])
    keep_ksd, *_ = thin(ag0.model, D["S"], D["A"], D["S2"], ag0.cfg.thin, k=len(ag0.rows), floor=size)
    keep_rand = np.sort(np.random.default_rng(0).choice(n, len(keep_ksd), replace=False))
    every = np.arange(n)
    conditions = dict(zip(names, [(every, every), (keep_ksd, every), (every, keep_ksd), (keep_rand, every),
                                  (keep_ksd, keep_ksd)]))
    for name, (i_dyn, i_rew) in tqdm(list(conditions.items()), desc="probe conditions", leave=False):
        for seed in seeds:
            if (name, seed) in done: continue
            # the same number of steps on any subset
            fixed = lambda m: dataclasses.replace(m, epochs=1, min_steps=steps)
            ag = PSRLAgent(dataclasses.replace(ag0.cfg, seed=seed, model=fixed(ag0.cfg.model),
                                               reward_model=fixed(ag0.cfg.reward_model)))
            g = torch.Generator().manual_seed(seed)
            ag.model.fit_transitions(D["S"][i_dyn], D["A"][i_dyn], D["S2"][i_dyn], g)
            ag.reward_model.fit_rewards(D["S"][i_rew], D["A"][i_rew], D["S2"][i_rew], ag0.reward_signal(i_rew), g)
            ep, _ = ag.rollout(k=len(ag0.rows))
            rows.append(dict(condition=name, seed=seed, **{"return": float(ep["R"].sum())}, dynamics_points=len(i_dyn),
                             reward_points=len(i_rew), reward_ones_share=float((D["R"][i_rew] > 0).mean())))
            if out is not None: _atomic_write(out, lambda p: p.write_text(json.dumps(rows, indent=1)))
    return rows


# %%

# %% [markdown]
# ## The claims: per-task figures and the claims table
#
# A claims root (`specs/claims-<task>.toml`) holds four blocks of run folders: `headline[-learned]/<algo>/s<seed>`
# (MPC-PSRL, KSRL and KSRL with networks on all data, each reward mode), `public-schedule/<algo>/s<seed>` (the wall-clock
# pairs), `model-free[-10x]/<algo>/s<seed>` (SAC, DDPG) and `which-points/<rule>/s<seed>`. Only finished runs (every
# planned episode in `metrics.csv`) are read. Curves are the interquartile mean over seeds with its stratified-bootstrap
# 95% interval (rliable, `08_experiments`); with fewer than 2 runs a group is drawn as its one run, without a band.

# %%
#| export
HEADLINE = {"mpc-psrl": "MPC-PSRL", "ksrl": "KSRL", "ksrl-all-data": "KSRL, networks on all data"}
MODEL_FREE = {"sac": "SAC", "ddpg": "DDPG"}
WHICH_POINTS = {"random": "random", "fifo": "FIFO (newest)", "kcenter": "k-center on (s, a)",
                "stein-thin": "greedy Stein thinning", "kernel-thinning": "kernel thinning",
                "compress++": "Compress++", "zero-sa": "zero (s, a) score"}
TIME_PARTS = ("plan_s", "train_s", "thin_s", "metric_s")

def finished_runs(folder) -> list[Path]:
    "Run folders `s*` under `folder` whose metrics.csv holds every planned episode of their config.json."
    out = []
    for d in sorted(Path(folder).glob("s*")):
        if not (d / "metrics.csv").exists() or not (d / "config.json").exists(): continue
        planned = json.loads((d / "config.json").read_text())["config"]["episodes"]
        if len(read_metrics(d)) >= planned + 1: out.append(d)
    return out

def claim_groups(root, block: str = "headline", reward: str = "oracle", names=None) -> dict:
    "{name: finished run folders} of one block of a claims root (`reward`: 'oracle' or 'learned', headline only)."
    if reward not in ("oracle", "learned"): raise ValueError(f"`reward` must be 'oracle' or 'learned', got {reward!r}")
    base = Path(root) / (block + ("-learned" if reward == "learned" else ""))
    names = names or (HEADLINE if block.startswith("headline")
                      else sorted(p.name for p in base.glob("*") if p.is_dir()))
    return {n: runs for n in names if (runs := finished_runs(base / n))}

def metric_matrix(dirs, key: str) -> np.ndarray:
    "(runs, episodes) of one metrics column, cut to the shortest run."
    rows = [read_metrics(d) for d in dirs]
    n = min(len(r) for r in rows)
    return np.array([[r[i].get(key, math.nan) for i in range(n)] for r in rows], dtype=float)

def band(M: np.ndarray, reps: int = 500, seed: int = 0) -> tuple:
    "Per column of M (runs, points): IQM and its 95% interval; one run: itself, no band. NaN columns stay NaN."
    from ksrl.experiments import interval_estimates
    iqm, lo, hi = (np.full(M.shape[1], math.nan) for _ in range(3))
    for j in range(M.shape[1]):
        x = M[:, j][np.isfinite(M[:, j])]
        if len(x) == 1: iqm[j] = lo[j] = hi[j] = x[0]
        elif len(x) >= 2:
            e = interval_estimates({"x": x}, reps, seed)["x"]
            iqm[j], lo[j], hi[j] = e["iqm"], e["iqm_lo"], e["iqm_hi"]
    return iqm, lo, hi

def _draw(ax, x, M, label, color, reps, logy=False):
    iqm, lo, hi = band(M, reps)
    ax.plot(x, iqm, color=color, label=label)
    if len(M) >= 2: ax.fill_between(x, lo, hi, color=color, alpha=0.2, lw=0)
    if logy: ax.set_yscale("log")

def plot_task(root, task: str, reward: str = "oracle", path=None, reps: int = 500):
    """The claims figure of one task and reward mode: return, dictionary size, return against wall-clock, `ksd_dense`
    and `post_var` against episode (IQM, 95% band), and the mean time per episode split by part. Model-free runs join
    the return panels of both modes: they learn from the env's reward, which the learned-reward agents fit too."""
    import matplotlib
    if "ipykernel" not in sys.modules: matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    groups = claim_groups(root, "headline", reward)
    mf = claim_groups(root, "model-free", names=list(MODEL_FREE))   # they learn from the env's reward, in either mode
    fig, ax = plt.subplots(2, 3, figsize=(16, 8.5))
    ax = ax.ravel()
    what = "oracle reward" if reward == "oracle" else "learned reward"
    colors = dict(zip(list(HEADLINE) + list(MODEL_FREE), ["k", "C0", "C2", "C1", "C3"]))
    for name, dirs in {**groups, **mf}.items():
        label = f"{HEADLINE.get(name) or MODEL_FREE[name] + ', env reward'} ({len(dirs)} seeds)"
        R = metric_matrix(dirs, "return")
        ep = np.arange(R.shape[1])
        _draw(ax[0], ep, R, label, colors[name], reps)
        wall = np.median(np.cumsum(metric_matrix(dirs, "wall_s"), 1), 0) / 60
        _draw(ax[2], wall, R, label, colors[name], reps)
        if name in groups:
            for i, key in [(1, "dictionary_size"), (3, "ksd_dense"), (4, "post_var")]:
                _draw(ax[i], ep, metric_matrix(dirs, key), label, colors[name], reps, logy=True)
    ax[0].set(xlabel="episode (0: random actions)", ylabel="return (IQM, 95% interval)", title="Return per episode")
    ax[1].set(xlabel="episode", ylabel="transitions kept", title="Dictionary size (model complexity)")
    ax[2].set(xlabel="wall-clock, minutes (median over seeds)", ylabel="return (IQM)",
              title="Return against wall-clock")
    ax[3].set(xlabel="episode", ylabel="KSD of the dictionary, all-data posterior",
              title="Like-for-like KSD (`ksd_dense`)")
    ax[4].set(xlabel="episode", ylabel="epistemic variance / Var(Δs), episode 0",
              title="Posterior variance (`post_var`)")
    names = list(groups)
    parts = (np.array([[np.mean(metric_matrix(groups[n], p)[:, 1:]) for p in TIME_PARTS] for n in names]) if names
             else np.zeros((0, 4)))
    left = np.zeros(len(names))
    for j, p in enumerate(TIME_PARTS):
        ax[5].barh(range(len(names)), parts[:, j], left=left, label=p.replace("_s", ""))
        left += parts[:, j]
    ax[5].set(yticks=range(len(names)), yticklabels=[HEADLINE[n] for n in names],
              xlabel="seconds per planned episode (mean)", title="Where an episode's time goes")
    ax[5].legend(fontsize=8)
    for a in ax[:5]:
        if a.get_legend_handles_labels()[0]: a.legend(fontsize=7)
    fig.suptitle(f"{task}, {what}: KSRL against MPC-PSRL (evaluation seeds)")
    fig.tight_layout()
    if path is not None: fig.savefig(path, dpi=90)
    return fig

def plot_which_points(root, task: str, path=None):
    """Mean return over the planned episodes against the final dictionary size: every which-points rule, KSRL and
    MPC-PSRL."""
    import matplotlib
    if "ipykernel" not in sys.modules: matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rules = claim_groups(root, "which-points", names=list(WHICH_POINTS))
    head = claim_groups(root, "headline", "oracle", names=["mpc-psrl", "ksrl"])
    fig, ax = plt.subplots(figsize=(8, 5))
    for i, (name, dirs) in enumerate({**head, **rules}.items()):
        rows = [read_metrics(d) for d in dirs]
        size = np.array([r[-1]["dictionary_size"] for r in rows], dtype=float)
        ret = np.array([mean_return(r) for r in rows])
        label = HEADLINE.get(name) or WHICH_POINTS[name]
        ax.scatter(size, ret, s=14, alpha=0.5, color=f"C{i}")
        ax.errorbar(size.mean(), ret.mean(), yerr=ret.std(ddof=1) if len(ret) > 1 else 0, fmt="o*"[name == "mpc-psrl"],
                    color=f"C{i}", ms=9, capsize=3, label=f"{label} ({len(dirs)})")
    ax.set(xscale="log", xlabel="final dictionary size (transitions)", ylabel="mean return over the planned episodes",
           title=f"{task}, oracle reward: which points, at KSRL's size (dots: seeds; marker: mean ± sd)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    if path is not None: fig.savefig(path, dpi=90)
    return fig

def _iqm_text(x, reps):
    from ksrl.experiments import interval_estimates
    if len(x) < 2: return f"{x[0]:.1f} (1 run)" if len(x) else "—"
    e = interval_estimates({"x": np.asarray(x, float)}, reps)["x"]
    return f"{e['iqm']:.1f} [{e['iqm_lo']:.1f}, {e['iqm_hi']:.1f}]"

def _trend(runs, key: str) -> float:
    "Median over runs of the last episode's `key` over the first planned episode's (episode 1): below 1, it fell."
    v = [r[-1][key] / r[1][key] for r in runs
         if len(r) > 1 and r[1][key] and np.isfinite([r[1][key], r[-1][key]]).all()]
    return float(np.median(v)) if v else math.nan

def claims_rows(root, task: str, reps: int = 2000) -> list[dict]:
    """Per reward mode and algorithm (KSRL and its all-data variant against MPC-PSRL): final and mean return
    (IQM [95%]), final dictionary size as a share of MPC-PSRL's, total wall-clock (light schedule; the public
    schedule's pairs, oracle), final `post_var` and `ksd_dense` over MPC-PSRL's (median over paired seeds),
    P(improvement) over MPC-PSRL."""
    from ksrl.experiments import improvement_probability
    out = []
    public = claim_groups(root, "public-schedule", names=["mpc-psrl", "ksrl"])
    # only the pairs count: seeds where both runs finished (a run whose partner is unfinished is not compared)
    pairs = sorted(set.intersection(*({d.name for d in ds} for ds in public.values()))) if len(public) == 2 else []
    public = {n: [d for d in ds if d.name in pairs] for n, ds in public.items()} if pairs else {}
    pub_wall = {n: float(np.mean([sum(r["wall_s"] for r in read_metrics(d)) for d in dirs]))
                for n, dirs in public.items()}
    pub_ret = {n: float(np.mean([mean_return(read_metrics(d)) for d in dirs])) for n, dirs in public.items()}
    for reward in ("oracle", "learned"):
        g = claim_groups(root, "headline", reward)
        if "mpc-psrl" not in g: continue
        ref = {d.name: read_metrics(d) for d in g["mpc-psrl"]}
        for name, dirs in g.items():
            runs = {d.name: read_metrics(d) for d in dirs}
            fin, mean = [r[-1]["return"] for r in runs.values()], [mean_return(r) for r in runs.values()]
            paired = [s for s in runs if s in ref]
            ratio = lambda key: (float(np.median([runs[s][-1][key] / ref[s][-1][key] for s in paired])) if paired
                                 else math.nan)
            row = dict(task=task, reward=reward, algo=name, seeds=len(dirs), final=_iqm_text(fin, reps),
                       mean=_iqm_text(mean, reps),
                       mean_value=float(np.mean(mean)), size_share=ratio("dictionary_size"),
                       wall_min=float(np.mean([sum(r["wall_s"] for r in x) for x in runs.values()])) / 60,
                       public_wall_min=pub_wall[name] / 60 if reward == "oracle" and name in pub_wall else math.nan,
                       public_wall_share=((pub_wall["ksrl"] / pub_wall["mpc-psrl"])
                                          if name == "ksrl" and reward == "oracle" and len(pub_wall) == 2
                                          else math.nan),
                       public_return=((pub_ret.get("ksrl"), pub_ret.get("mpc-psrl"))
                                      if name == "ksrl" and reward == "oracle" else None),
                       public_pairs=len(pairs) if reward == "oracle" else 0,
                       post_var_ratio=ratio("post_var"), ksd_dense_ratio=ratio("ksd_dense"),
                       post_var_trend=_trend(runs.values(), "post_var"),
                       ksd_dense_trend=_trend(runs.values(), "ksd_dense"),
                       p_improve=None, paired=None)
            if name != "mpc-psrl" and len(mean) >= 2 and len(ref) >= 2:
                row["p_improve"] = improvement_probability(np.array(mean),
                                                           np.array([mean_return(r) for r in ref.values()]), reps)
            if name != "mpc-psrl" and len(paired) >= 2:   # mean return, this algorithm minus MPC-PSRL, seed by seed
                row["paired"] = paired_difference([mean_return(runs[s]) for s in paired],
                                                  [mean_return(ref[s]) for s in paired])
            out.append(row)
    return out

def format_claims_rows(rows) -> str:
    "The claims table as markdown."
    head = ("| task | reward | algorithm | seeds | final return, IQM [95%] | mean return, IQM [95%] | "
            "size / MPC-PSRL's | wall-clock, min: light / public | post_var / MPC-PSRL's | P(better than MPC-PSRL) |")
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    f = lambda v, fmt: "—" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)
    for r in rows:
        p = r["p_improve"]
        ptxt = "—" if p is None else f"{p['p']:.2f} [{p['lo']:.2f}, {p['hi']:.2f}]"
        lines.append(f"| {r['task']} | {r['reward']} | {HEADLINE[r['algo']]} | {r['seeds']} | {r['final']} | "
                     f"{r['mean']} | "
                     f"{f(r['size_share'], '.0%')} | {f(r['wall_min'], '.1f')} / {f(r['public_wall_min'], '.1f')} | "
                     f"{f(r['post_var_ratio'], '.2f')} | {ptxt} |")
    return "\n".join(lines)

VERDICT_RULES = """(a) holds where KSRL keeps <= 30% of MPC-PSRL's transitions and P(KSRL better) has a 95% interval \
that includes 0.5
or lies above it; partly where that holds in one reward mode only; else does not hold. (b) holds where KSRL's total
wall-clock under the public schedule is <= 50% of MPC-PSRL's (the pairs side by side), partly where it is below 100%.
(c) holds where, for both post_var and ksd_dense, KSRL's final value is within 2x of MPC-PSRL's (median over paired
seeds) and falls from the first planned episode to the last (median over seeds), as a converging posterior's does;
partly where one of the two does; else does not hold. (which points) holds where KSRL's mean return beats a random
buffer's of the same size on every seed both ran (the which-points seeds, oracle reward), partly where it does on the
mean over those seeds only; else does not hold."""

def verdicts(rows) -> dict:
    "Per claim (a)-(c): (verdict, reason) from the KSRL rows of `claims_rows` (the rules in `VERDICT_RULES`)."
    k = [r for r in rows if r["algo"] == "ksrl"]
    if not k: return {c: ("not measured", "no finished KSRL and MPC-PSRL runs") for c in "abc"}
    ok_a = []
    for r in k:
        p = r["p_improve"]
        ok_a.append(r["size_share"] <= 0.3 and p is not None and p["hi"] >= 0.5)
    a = "holds" if all(ok_a) else "partly" if any(ok_a) else "does not hold"
    def why(r):
        p, d = r["p_improve"], r["paired"]
        return (f"{r['reward']}: size {r['size_share']:.0%}, P(better) "
                + (f"{p['p']:.2f} [{p['lo']:.2f}, {p['hi']:.2f}]" if p else
                   f"not computed ({r['seeds']} seed{'s' * (r['seeds'] != 1)}; it needs 2 of each)")
                + (f", mean return {d['mean']:+.1f} [{d['lo']:+.1f}, {d['hi']:+.1f}] against MPC-PSRL (paired)"
                   if d else ""))
    why_a = "; ".join(why(r) for r in k)
    pub = [r["public_wall_share"] for r in k if not math.isnan(r["public_wall_share"])]
    if not pub: b, why_b = "not measured", "no finished public-schedule pair"
    else:
        b = "holds" if pub[0] <= 0.5 else "partly" if pub[0] < 1 else "does not hold"
        r0 = next(r for r in k if r["public_return"])
        ret, n = r0["public_return"], r0["public_pairs"]
        lower = "lower" if ret[0] < ret[1] else "not lower"
        why_b = (f"public schedule ({n} pair{'s' * (n != 1)}): KSRL's wall-clock {pub[0]:.0%} of MPC-PSRL's, "
                 f"mean return {ret[0]:.1f} against {ret[1]:.1f} (KSRL's {lower})")
    ok = lambda r, key: (not math.isnan(r[f"{key}_ratio"]) and 0.5 <= r[f"{key}_ratio"] <= 2
                         and r[f"{key}_trend"] < 1)
    both = [(ok(r, "post_var"), ok(r, "ksd_dense")) for r in k]
    c = "holds" if all(x and y for x, y in both) else "partly" if any(x or y for x, y in both) else "does not hold"
    why_c = "; ".join(f"{r['reward']}: final post_var x{r['post_var_ratio']:.2f} MPC-PSRL's (KSRL's own last/first "
                      f"{r['post_var_trend']:.2f}), ksd_dense x{r['ksd_dense_ratio']:.2f} "
                      f"(last/first {r['ksd_dense_trend']:.2f})"
                      for r in k)
    return {"a": (a, why_a), "b": (b, why_b), "c": (c, why_c)}

def tiny_claims_sweep(spec, root, seeds: int = 2, episodes: int = 2, steps: int = 12, progress: bool = False) -> list:
    """The claims spec's jobs at tiny budgets, run here without Ray (`experiments.run_job`): the first `seeds` seeds
    of every block, `episodes` planned episodes of `steps` steps, tiny networks and planners. For testing the figures'
    code path."""
    from ksrl.experiments import load_spec, run_job, is_baseline
    _, jobs = load_spec(spec, root=root)
    first = {}
    for j in jobs: first.setdefault((str(Path(j.folder).parent)), []).append(j)
    tiny_agent = {"max_steps": steps, "cem.popsize": 12, "cem.elites": 3, "cem.horizon": 4, "cem.iterations": 1,
                  "icem.popsize": 12, "icem.elites": 3, "icem.horizon": 4, "icem.iterations": 1, "model.hidden": 16,
                  "model.epochs": 1, "model.min_steps": 5, "reward_model.hidden": 16, "reward_model.epochs": 1,
                  "reward_model.min_steps": 5, "thin.floor_c": 0.05}
    tiny_base = {"max_steps": steps, "learning_starts": 5}
    done = []
    for folder, js in tqdm(first.items(), desc="tiny claims sweep", disable=not progress):
        for j in js[:seeds]:
            extra = tiny_base if is_baseline(j.algo) else tiny_agent
            if j.settings.get("schedule") == "public":   # the public schedule sets the epochs itself
                extra = {k: v for k, v in extra.items() if not k.endswith(("epochs", "min_steps"))}
            settings = {**j.settings, **extra}
            done.append(run_job(dataclasses.replace(j, settings=settings, episodes=episodes)))
    return done


# %% [markdown]
# ### The per-task notebooks' readings
#
# The per-task notebooks (`10_cartpole` … `13_pusher`) read every task's grid the same way; these functions hold that
# reading once: where the grid stands, the paired differences, the model-free runs, the public-schedule pairs, the
# which-points means, and the check on a tiny fresh sweep.

# %%
#| export
def _plan_blocks(spec, root, history=()) -> dict:
    "{top-level block folder: its rows of `plan_sweep`} of `spec`'s jobs under `root`, in the spec's order."
    from ksrl.experiments import load_spec, plan_sweep
    root = Path(root).resolve()
    _, jobs = load_spec(spec, root=root)
    blocks = {}
    for r in plan_sweep(jobs, history=[root, *map(Path, history)]):
        blocks.setdefault(Path(r["job"].folder).resolve().relative_to(root).parts[0], []).append(r)
    return blocks

def grid_counts(spec, root) -> dict:
    "{top-level block folder: (jobs finished, jobs)} of `spec`'s runs under `root`, in the spec's order."
    return {b: (sum(r["state"] == "finished" for r in rs), len(rs)) for b, rs in _plan_blocks(spec, root).items()}

def grid_note(spec, root, task: str) -> str:
    """One line for the claims table on how much of `task`'s grid (`spec`) has finished runs under `root`: '' when
    every job has, else the finished share of each incomplete block."""
    n = grid_counts(spec, root)
    todo = [f"{b} {f} of {t}" for b, (f, t) in n.items() if f < t]
    if not todo: return ""
    done = sum(f for f, _ in n.values())
    name = f"{Path(spec).parent.name}/{Path(spec).name}"          # e.g. specs/claims-pusher.toml, wherever it is run
    return (f"{task}: {done} of {sum(t for _, t in n.values())} jobs of {name} finished; "
            f"incomplete blocks (finished of jobs): {', '.join(todo)}.")

def grid_state(spec, root, history=()) -> str:
    "Per top-level block of `spec`'s runs under `root`: jobs finished / partial / new and the estimated hours left."
    blocks = _plan_blocks(spec, root, history)
    lines = [f"{'block':18} {'jobs':>4} {'finished':>8} {'partial':>7} {'new':>4}  {'estimated hours left':>20}"]
    for b, rs in blocks.items():
        n = {s: sum(r["state"] == s for r in rs) for s in ("finished", "partial", "new")}
        left = [r for r in rs if r["state"] != "finished"]
        known = [r["est_s"] for r in left if r["est_s"] is not None and not math.isnan(r["est_s"])]
        line = f"{b:18} {len(rs):4d} {n['finished']:8d} {n['partial']:7d} {n['new']:4d}  {sum(known) / 3600:20.1f}"
        if len(left) > len(known):
            line += f"  (+ {len(left) - len(known)} jobs with no estimate)"
        lines.append(line)
    return "\n".join(lines)


# %%
#| export
def paired_text(rows) -> str:
    """One line per (reward, KSRL variant) of `claims_rows`: its mean return minus MPC-PSRL's, paired by seed, with the
    95% interval."""
    lines = []
    for r in rows:
        d = r["paired"]
        if r["algo"] == "mpc-psrl" or not d:
            continue
        lines.append(f"{r['reward']:7} {HEADLINE[r['algo']]:27} mean return minus MPC-PSRL's, seed by seed: "
                     f"{d['mean']:+7.1f} [{d['lo']:+7.1f}, {d['hi']:+7.1f}] (95%, {d['n']} seeds)")
    return "\n".join(lines)


# %%
#| export
def model_free(root) -> tuple[dict, dict]:
    """The model-free runs of a claims root: ({algo: mean over seeds of the mean return at the budget},
    {algo: per-episode returns of the 10x reference run, seed 100})."""
    root = Path(root)
    groups = claim_groups(root, "model-free", names=list(MODEL_FREE))
    means = {n: float(np.mean([mean_return(read_metrics(d)) for d in ds])) for n, ds in groups.items()}
    ref = {}
    for n in MODEL_FREE:
        d = root / "model-free-10x" / n / "s100"
        if d.is_dir() and d in finished_runs(d.parent):
            ref[n] = np.array([x["return"] for x in read_metrics(d)])
    return means, ref

def model_free_text(root, task: str) -> str:
    """The model-free runs of a claims root as lines: the mean return at the budget (mean over seeds), then each 10x
    reference run's last 10 episodes and its first episode at the task's return threshold (`runs.THRESHOLDS`)."""
    means, ref = model_free(root)
    if not means and not ref:
        return "no finished model-free runs committed yet"
    groups = claim_groups(root, "model-free", names=list(MODEL_FREE))
    lines = [f"{MODEL_FREE[n]:4} at the budget: mean return over the planned episodes {v:7.1f} "
             f"(mean of {len(groups[n])} seeds)" for n, v in means.items()]
    for n, R in ref.items():
        hit = np.flatnonzero(R >= THRESHOLDS[task])
        first = f"episode {hit[0]}" if len(hit) else "never"
        lines.append(f"{MODEL_FREE[n]:4} at 10x ({len(R)} episodes, seed 100): last 10 episodes {R[-10:].mean():7.1f}; "
                     f"first at >= {THRESHOLDS[task]:g}: {first}")
    return "\n".join(lines)


# %%
#| export
def public_pairs(root) -> list[dict]:
    """The public-schedule runs of a claims root, one dict per finished run: algo, seed folder, minutes of wall-clock
    and of each part of it, and the mean return."""
    out = []
    for name, dirs in claim_groups(root, "public-schedule", names=["mpc-psrl", "ksrl"]).items():
        for d in dirs:
            r = read_metrics(d)
            row = {"algo": name, "seed": d.name, "mean_return": mean_return(r)}
            row.update({k: sum(x[k] for x in r) / 60 for k in ("wall_s", "plan_s", "train_s", "thin_s", "metric_s")})
            out.append(row)
    return out

def run_segments(entry: dict) -> list:
    """The (start, seconds or None) of each stretch a run ran, from its `run_times.json` entry: `segments` where
    tools/run_times.py wrote them (None: cut off, no end in the log), else its starts and ends paired from the last."""
    from datetime import datetime
    if "segments" in entry:
        return [(datetime.fromisoformat(g["start"]), g["seconds"]) for g in entry["segments"]]
    starts, ends = entry["starts"], entry["ends"]
    cut = len(starts) - len(ends)            # older summaries: the unmatched starts are the earliest, cut off
    return ([(datetime.fromisoformat(x), None) for x in starts[:cut]] +
            [(datetime.fromisoformat(x), e[1]) for x, e in zip(starts[cut:], ends)])

def stretch_floors(run_dir, segments: list) -> list:
    """A lower bound in seconds on each stretch of `segments` (`run_segments` of the run in `run_dir`): its logged
    seconds where it has them; for a stretch cut off by an interruption, the summed `wall_s` of the episodes it
    finished (config.json says where each stretch began: `written`, then each `resumed` entry's `from_episode`; a
    stretch's episodes end where the next begins). None for a cut-off stretch that cannot be matched to its config
    entry (no folder, or no entry written within 10 minutes after its start)."""
    from datetime import datetime
    d = Path(run_dir)
    if not (d / "config.json").exists() or not (d / "metrics.csv").exists():
        return [n for _, n in segments]
    meta = read_config(d)
    entries = [(meta.get("written"), 0)] + [(r.get("written"), r.get("from_episode")) for r in meta.get("resumed", [])]
    rows = read_metrics(d)
    if len(entries) != len(segments):
        return [n for _, n in segments]
    bounds = [e for _, e in entries] + [len(rows)]
    out = []
    for (t0, n), (w, lo), hi in zip(segments, entries, bounds[1:]):
        lag = (datetime.fromisoformat(w) - t0).total_seconds() if isinstance(w, str) else None
        matched = lag is not None and 0 <= lag <= 600 and isinstance(lo, int) and lo <= hi
        out.append(n if n is not None else float(sum(r["wall_s"] for r in rows[lo:hi])) if matched else None)
    return out

def side_by_side(root) -> dict:
    """{seed folder: (seconds both ran at once, KSRL's seconds, MPC-PSRL's seconds, stretches cut off)} of each finished
    public-schedule pair, over the stretches of each run in `public-schedule/run_times.json` (tools/run_times.py). A
    stretch cut off by an interruption has no end in the log: it counts up to the end of the last episode it finished
    (`stretch_floors`), so with cut-off stretches the first three numbers are lower bounds (a cut-off stretch that
    cannot be bounded counts 0). {} without the file."""
    from datetime import timedelta
    path = Path(root) / "public-schedule" / "run_times.json"
    if not path.exists():
        return {}
    t = json.loads(path.read_text())
    out = {}
    for s in sorted({k.split("/")[1] for k in t}):
        a, b = f"mpc-psrl/{s}", f"ksrl/{s}"
        if all(k in t and t[k]["ends"] and t[k]["ends"][-1][0] == "finished" for k in (a, b)):
            segs = {k: run_segments(t[k]) for k in (a, b)}
            spans = {k: [(x, x + timedelta(seconds=n)) for (x, _), n in
                         zip(segs[k], stretch_floors(Path(root) / "public-schedule" / k, segs[k])) if n is not None]
                     for k in (a, b)}
            both = sum(max(0.0, (min(a1, b1) - max(a0, b0)).total_seconds())
                       for a0, a1 in spans[a] for b0, b1 in spans[b])
            cut = sum(n is None for k in (a, b) for _, n in segs[k])
            out[s] = (both, sum((y - x).total_seconds() for x, y in spans[b]),
                      sum((y - x).total_seconds() for x, y in spans[a]), cut)
    return out

def public_text(root) -> str:
    """The public-schedule pairs of a claims root as lines: each run's wall-clock split and return, then how long each
    pair ran side by side."""
    rows = public_pairs(root)
    if {r["algo"] for r in rows} != {"mpc-psrl", "ksrl"}:
        return "no finished public-schedule pair committed yet"
    paired = {r["seed"] for r in rows if r["algo"] == "mpc-psrl"} & {r["seed"] for r in rows if r["algo"] == "ksrl"}
    lines = [f"{HEADLINE[r['algo']]:9} {r['seed']}: wall {r['wall_s']:6.1f} min (plan {r['plan_s']:5.1f}, train "
             f"{r['train_s']:5.1f}, thin {r['thin_s']:4.1f}, metrics {r['metric_s']:4.1f}), "
             f"mean return {r['mean_return']:7.1f}" + ("" if r["seed"] in paired else " (its partner not finished)")
             for r in rows]
    lines += [f"pair {s}: ran side by side for {'at least ' if cut else ''}{both:.0f} s of KSRL's {k:.0f} s and "
              f"MPC-PSRL's {m:.0f} s" + (f" ({cut} stretches cut off by an interruption, each counted to the end of "
                                         "the last episode it finished)" if cut else "")
              for s, (both, k, m, cut) in side_by_side(root).items()]
    return "\n".join(lines)


# %%
#| export
def which_points_means(root, seeds=("s100", "s101", "s102")) -> dict:
    """{rule: mean over `seeds` of the mean return}, best first: the which-points rules, with KSRL and MPC-PSRL (oracle
    reward) on the same seeds."""
    groups = {**claim_groups(root, "headline", "oracle", names=["mpc-psrl", "ksrl"]),
              **claim_groups(root, "which-points")}
    out = {}
    for n, ds in groups.items():
        vals = [mean_return(read_metrics(d)) for d in ds if d.name in seeds]
        if vals:
            out[n] = float(np.mean(vals))
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))

def seed_means(root, block: str, name: str, reward: str = "oracle", seeds=None) -> dict:
    """{seed folder: mean return over the planned episodes} of the finished runs of one algorithm or rule `name` in
    `block` of a claims root (`seeds`: the folder names to keep, e.g. ("s100", "s101"); None keeps all)."""
    runs = claim_groups(root, block, reward, names=[name]).get(name, [])
    return {d.name: mean_return(read_metrics(d)) for d in runs if seeds is None or d.name in seeds}

def which_points_verdict(root, seeds=("s100", "s101", "s102")) -> tuple:
    """(verdict, reason) for "does KSD's choice beat a random buffer of the same size?": KSRL's headline runs (oracle
    reward) against the which-points rule `random`, seed by seed (the rule in `VERDICT_RULES`)."""
    k, r = seed_means(root, "headline", "ksrl", seeds=seeds), seed_means(root, "which-points", "random", seeds=seeds)
    both = sorted(set(k) & set(r))
    if not both: return "not measured", "no finished random-buffer run beside KSRL's"
    diffs = [k[sd] - r[sd] for sd in both]
    verdict = "holds" if all(d > 0 for d in diffs) else "partly" if np.mean(diffs) > 0 else "does not hold"
    wp = which_points_means(root, seeds)
    best = next(n for n in wp if n != "mpc-psrl")
    return verdict, (f"mean return KSRL {np.mean([k[sd] for sd in both]):.1f} against random "
                     f"{np.mean([r[sd] for sd in both]):.1f} ({len(both)} seeds; per seed "
                     f"{', '.join(f'{d:+.1f}' for d in diffs)}); best rule at this size: {best} {wp[best]:.1f}")


# %%
#| export
def check_tiny_claims(spec, task: str, root) -> int:
    """Run `tiny_claims_sweep` of `spec` under `root` and check that every table, verdict and figure of the per-task
    notebooks comes out of it; returns the number of runs. Raises AssertionError naming what failed."""
    res = tiny_claims_sweep(spec, root)
    failed = [(r["folder"], r["error"]) for r in res if r["status"] != "finished"]
    assert not failed, f"runs of the tiny sweep failed: {failed}"
    rows = claims_rows(root, task, reps=200)
    want = {(w, a) for w in ("oracle", "learned") for a in HEADLINE}
    got = {(r["reward"], r["algo"]) for r in rows}
    assert got == want, f"claims rows {sorted(got)}, expected {sorted(want)}"
    assert all(r["size_share"] == 1 and r["post_var_ratio"] == 1 for r in rows if r["algo"] == "mpc-psrl"), \
        "MPC-PSRL against itself must give share and ratio 1"
    assert all(0 < r["size_share"] <= 1 for r in rows), "a dictionary larger than the data"
    v = verdicts(rows)
    assert set(v) == set("abc"), f"verdicts for {sorted(v)}"
    assert all(x[0] in ("holds", "partly", "does not hold", "not measured") for x in v.values()), v
    assert len(paired_text(rows).splitlines()) == 4, "one paired line per reward and KSRL variant"   # 2 x 2
    means, ref = model_free(root)
    assert set(means) == set(MODEL_FREE) and all(math.isfinite(x) for x in means.values()), means
    assert len(model_free_text(root, task).splitlines()) == 4, "2 algorithms at the budget and at 10x"
    assert {r["algo"] for r in public_pairs(root)} == {"mpc-psrl", "ksrl"}, "public-schedule runs missing"
    assert len(which_points_means(root)) == 9, "7 rules, KSRL and MPC-PSRL"
    assert which_points_verdict(root)[0] in ("holds", "partly", "does not hold"), "which_points_verdict: not measured"
    import matplotlib.pyplot as plt
    fig = plot_task(root, task, reps=100)
    assert len(fig.axes) >= 6 and all(ax.get_title() for ax in fig.axes[:6]), "plot_task: 6 titled panels"
    plt.close(fig)
    fig = plot_which_points(root, task)
    assert len(fig.axes[0].get_legend().get_texts()) == 9, "plot_which_points: 7 rules, KSRL, MPC-PSRL"
    plt.close(fig)
    return len(res)


# %% [markdown]
# On the committed cart-pole grid (`specs/claims-cartpole.toml`, finished): the grid's state, the paired differences,
# the public-schedule pairs and the which-points means, as `10_cartpole` prints them. A root without runs says so.

# %%
CARTPOLE = (Path("..") / "results" / "claims" / "cartpole").resolve()
print(grid_state(Path("..") / "specs" / "claims-cartpole.toml", CARTPOLE))
print(grid_counts(Path("..") / "specs" / "claims-cartpole.toml", CARTPOLE))
print(paired_text(claims_rows(CARTPOLE, "cartpole", reps=500)))
print(public_text(CARTPOLE))
print(model_free_text(CARTPOLE, "cartpole"))
wp = which_points_means(CARTPOLE)
print({n: round(v, 1) for n, v in wp.items()})
print(which_points_verdict(CARTPOLE))

# %%
# which_points_means against the plain mean of each seed folder's returns, read straight from metrics.csv
for n, v in wp.items():
    block = "headline" if n in HEADLINE else "which-points"
    per_seed = []
    for s in ("s100", "s101", "s102"):
        rows_ = list(csv.DictReader(open(CARTPOLE / block / n / s / "metrics.csv")))
        per_seed.append(np.mean([float(r["return"]) for r in rows_[1:]]))          # episode 0 is the random one
    np.testing.assert_allclose(v, np.mean(per_seed), rtol=1e-12)
assert list(wp.values()) == sorted(wp.values(), reverse=True)
# which_points_verdict against the seed-by-seed differences, read straight from metrics.csv as above
_mr = lambda block, n, sd: np.mean([float(r["return"]) for r in list(csv.DictReader(open(CARTPOLE / block / n / sd / "metrics.csv")))[1:]])
_d = [_mr("headline", "ksrl", sd) - _mr("which-points", "random", sd) for sd in ("s100", "s101", "s102")]
for block, n in [("headline", "ksrl"), ("which-points", "random"), ("headline-learned", "mpc-psrl")]:
    _sm = seed_means(CARTPOLE, block.replace("-learned", ""), n, "learned" if "learned" in block else "oracle")
    assert sorted(_sm) == sorted(d.name for d in (CARTPOLE / block / n).glob("s*") if (d / "metrics.csv").exists())
    np.testing.assert_allclose([_sm[sd] for sd in sorted(_sm)], [_mr(block, n, sd) for sd in sorted(_sm)], rtol=1e-12)
assert list(seed_means(CARTPOLE, "headline", "ksrl", seeds=("s101",))) == ["s101"]
assert seed_means(CARTPOLE, "headline", "no-such-algo") == {}
# a reward mode with a single KSRL seed has no P(better): it does not count for (a), and the reason says why
_rows = claims_rows(CARTPOLE, "cartpole", reps=200)
_one = [dict(r, seeds=1, p_improve=None) if (r["algo"], r["reward"]) == ("ksrl", "learned") else r for r in _rows]
assert "learned: size 11%, P(better) not computed (1 seed; it needs 2 of each)" in verdicts(_one)["a"][1]
assert verdicts(_one)["a"][0] == verdicts(_rows)["a"][0] == "partly"     # cart-pole: the oracle mode meets the rule
# the public schedule compares pairs only: a KSRL run without its MPC-PSRL partner changes nothing, and the share is
# the pairs' mean wall-clock over each other, read straight from metrics.csv (no import in this cell: nbdev's docs
# processors run every cell that imports, and this one needs the cells above)
_wall = lambda d: sum(float(r["wall_s"]) for r in csv.DictReader(open(d / "metrics.csv")))
_pub = CARTPOLE / "public-schedule"
_seeds = sorted(d.name for d in (_pub / "ksrl").glob("s*") if (_pub / "mpc-psrl" / d.name / "metrics.csv").exists())
_k0 = next(r for r in _rows if (r["algo"], r["reward"]) == ("ksrl", "oracle"))
np.testing.assert_allclose(_k0["public_wall_share"], np.mean([_wall(_pub / "ksrl" / s) for s in _seeds])
                           / np.mean([_wall(_pub / "mpc-psrl" / s) for s in _seeds]), rtol=1e-12)
assert _k0["public_pairs"] == len(_seeds) > 0
assert f"({len(_seeds)} pairs)" in verdicts(_rows)["b"][1]
with tempfile.TemporaryDirectory() as _t:
    for b in ("headline", "headline-learned", "public-schedule"):
        shutil.copytree(CARTPOLE / b, Path(_t) / b)
    shutil.copytree(_pub / "ksrl" / _seeds[0], Path(_t) / "public-schedule" / "ksrl" / "s199")   # no partner
    _k1 = next(r for r in claims_rows(_t, "cartpole", reps=50) if (r["algo"], r["reward"]) == ("ksrl", "oracle"))
    assert (_k1["public_wall_share"], _k1["public_pairs"]) == (_k0["public_wall_share"], _k0["public_pairs"])
    shutil.rmtree(Path(_t) / "public-schedule" / "mpc-psrl")                  # no pair at all: not measured
    _r2 = claims_rows(_t, "cartpole", reps=50)
    assert verdicts(_r2)["b"] == ("not measured", "no finished public-schedule pair")
# grid_counts against the finished run folders counted by hand (a run is finished when metrics.csv has its planned rows)
_spec = Path("..") / "specs" / "claims-cartpole.toml"
_n = grid_counts(_spec, CARTPOLE)
for b, (f, t) in _n.items():
    _dirs = [m.parent for m in (CARTPOLE / b).rglob("metrics.csv")]
    _planned = lambda d: json.load(open(d / "config.json"))["config"]["episodes"] + 1
    _fin = sum(len(list(csv.DictReader(open(d / "metrics.csv")))) == _planned(d) for d in _dirs)
    assert f == _fin == t, (b, f, _fin, t)              # the cart-pole grid is complete: every job, every folder finished
assert grid_note(_spec, CARTPOLE, "cartpole") == ""
_v, _why = which_points_verdict(CARTPOLE)
assert _v == ("holds" if min(_d) > 0 else "partly" if np.mean(_d) > 0 else "does not hold")
assert ", ".join(f"{d:+.1f}" for d in _d) in _why and "3 seeds" in _why
with tempfile.TemporaryDirectory() as tmp:
    assert public_text(tmp) == "no finished public-schedule pair committed yet" and side_by_side(tmp) == {}
    assert which_points_verdict(tmp) == ("not measured", "no finished random-buffer run beside KSRL's")
    assert {f for f, _ in grid_counts(_spec, tmp).values()} == {0} and grid_counts(_spec, tmp).keys() == _n.keys()
    assert grid_note(_spec, tmp, "cartpole").startswith(f"cartpole: 0 of {sum(t for _, t in _n.values())} jobs of "
                                                         "specs/claims-cartpole.toml finished; incomplete blocks")
    # a pair resumed after an interruption: the first stretch of each run has no end (cut off), the second is timed
    _pub = Path(tmp) / "public-schedule"
    _pub.mkdir()
    _seg = lambda *g: dict(segments=[dict(start=x, status=st, seconds=n) for x, st, n in g],
                           starts=[x for x, _, _ in g], ends=[[st, n] for _, st, n in g if n is not None])
    _times = {"mpc-psrl/s7": _seg(("2026-01-01 10:00:00", None, None), ("2026-01-01 10:20:00", "finished", 300)),
              "ksrl/s7": _seg(("2026-01-01 10:00:05", None, None), ("2026-01-01 10:20:01", "finished", 100)),
              "ksrl/s8": _seg(("2026-01-01 11:00:00", "finished", 50))}              # no partner: not a pair
    (_pub / "run_times.json").write_text(json.dumps(_times))
    assert side_by_side(tmp) == {"s7": (100.0, 100.0, 300.0, 2)}
    # the older summary (starts and ends only) reads the same: the unmatched starts are the cut-off stretches
    (_pub / "run_times.json").write_text(json.dumps({k: {"starts": v["starts"], "ends": v["ends"]} for k, v in _times.items()}))
    assert side_by_side(tmp) == {"s7": (100.0, 100.0, 300.0, 2)}
    # with the run folders, each cut-off stretch counts to the end of the last episode it finished: MPC-PSRL's first
    # stretch ran episodes 0-2 (its config says the second began at episode 3), 30+40+50 s from 10:00:00; KSRL's ran
    # episode 0-1, 20+25 s from 10:00:05: so both ran at once 10:00:05-10:00:50, then 10:20:01-10:21:41 as before
    def _run(k, written, resumed, walls):
        d = _pub / k
        d.mkdir(parents=True)
        (d / "config.json").write_text(json.dumps(dict(config={}, written=written, resumed=resumed)))
        (d / "metrics.csv").write_text("episode,return,wall_s\n" + "".join(f"{i},0,{w}\n" for i, w in enumerate(walls)))
    _run("mpc-psrl/s7", "2026-01-01 10:00:00", [dict(from_episode=3, written="2026-01-01 10:20:02")], [30, 40, 50, 60])
    _run("ksrl/s7", "2026-01-01 10:00:06", [dict(from_episode=2, written="2026-01-01 10:20:01")], [20, 25, 9])
    assert stretch_floors(_pub / "mpc-psrl/s7", run_segments(_times["mpc-psrl/s7"])) == [120.0, 300]
    assert side_by_side(tmp) == {"s7": (45.0 + 100.0, 45.0 + 100.0, 120.0 + 300.0, 2)}
    # a config entry written long after the stretch began is not its own: that stretch is not bounded (counts 0)
    _cfg = json.loads((_pub / "ksrl/s7" / "config.json").read_text())
    (_pub / "ksrl/s7" / "config.json").write_text(json.dumps(dict(_cfg, written="2026-01-01 10:30:00")))
    assert stretch_floors(_pub / "ksrl/s7", run_segments(_times["ksrl/s7"])) == [None, 100]
    assert side_by_side(tmp) == {"s7": (100.0, 100.0, 420.0, 2)}
    assert model_free(tmp) == ({}, {}) and which_points_means(tmp) == {} and paired_text([]) == ""
    assert model_free_text(tmp, "cartpole") == "no finished model-free runs committed yet"
