"""How often a run's sampled dynamics model overflows: the share of model rollouts, from the states of the run's last
episode under random actions in the action box, whose predicted return is NaN or infinite. It reads a run folder's
checkpoint.pt (an unfinished run's, or a copy handed off in git: `git show COMMIT:handoff/.../checkpoint.pt`).

    .venv/bin/python tools/rollout_overflow.py results/claims/pusher/public-schedule/mpc-psrl/s100
    .venv/bin/python tools/rollout_overflow.py RUN --keep DIR   # also write a small copy of RUN that this reads alike

`--keep DIR` copies config.json and metrics.csv and writes snapshot.pt: the checkpoint with the models and only the last
episode's transitions (the start states this reads), a few MB instead of the full checkpoint, for a run whose checkpoint
is deleted when it finishes. (Not named checkpoint.pt: nothing takes the copy for an unfinished run to resume.)

Fixed seed (0): 5 posterior draws x 10 start states x 100 sequences of the run's planner's horizon.
The runs' own `diverged` column (since 505cbff) counts the planner's sequences instead, which are not random.
"""
import sys
import numpy as np, torch

def overflow_share(agent, draws: int = 5, starts: int = 10, sequences: int = 100, horizon: int | None = None,
                   seed: int = 0) -> float:
    """Share of `draws` x `starts` x `sequences` random-action rollouts of `horizon` steps (default: the run's
    planner's) whose return is not finite."""
    horizon = horizon or getattr(agent.cfg, agent.cfg.planner).horizon
    from ksrl.envs import reward_fn
    from ksrl.planning import rollout_return
    if len(agent.data["S"]) == 0: raise ValueError("the run holds no transitions yet")
    g = torch.Generator().manual_seed(seed)
    S = torch.as_tensor(agent.data["S"][-agent.H:], dtype=torch.float32)
    low = torch.as_tensor(agent.task.action_low, dtype=torch.float32)
    high = torch.as_tensor(agent.task.action_high, dtype=torch.float32)
    rew = reward_fn(agent.cfg.env, planning=agent.plans_shaped())
    bad = []
    with torch.inference_mode():
        for _ in range(draws):
            step = agent.model.step_sampler(g)
            for i in np.linspace(0, len(S) - 1, starts).astype(int):
                u = torch.rand(sequences, horizon, agent.task.act_dim, generator=g)
                r = rollout_return(step, rew, S[i], low + (high - low) * u)
                bad.append((~torch.isfinite(r)).double().mean().item())
    return float(np.mean(bad))

def keep(run, out):
    "Write the small copy of run folder `run` into `out` (see the module's doc)."
    import shutil
    from pathlib import Path
    run, out = Path(run), Path(out)
    out.mkdir(parents=True, exist_ok=False)
    for f in ("config.json", "metrics.csv"): shutil.copy2(run / f, out / f)
    d = torch.load(run / "checkpoint.pt", weights_only=False)
    n = int(d["rows"][-1]["steps"])
    d["data"] = {k: v[-n:] for k, v in d["data"].items()}
    d["dictionary"] = d["dictionary"][:0]
    torch.save(d, out / "snapshot.pt")

def load(run):
    "The agent of a run folder: its checkpoint.pt, else the snapshot.pt that `keep` wrote."
    from pathlib import Path
    from ksrl.agent import PSRLAgent, default_config
    from ksrl.runs import load_agent, read_config
    run = Path(run)
    if (run / "checkpoint.pt").exists() or not (run / "snapshot.pt").exists(): return load_agent(run)
    meta = read_config(run)["config"]
    cfg = default_config(meta["env"], meta["algo"], **{k: v for k, v in meta.items() if k not in ("env", "algo")})
    return PSRLAgent(cfg).load_state_dict(torch.load(run / "snapshot.pt", weights_only=False))

def main(argv):
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv else 2
    torch.set_num_threads(1)
    if "--keep" in argv:
        i = argv.index("--keep")
        if len(argv) != 3 or i != 1: raise SystemExit("usage: rollout_overflow.py RUN --keep DIR")
        keep(argv[0], argv[2])
        argv = argv[:1]
    for run in argv:
        agent = load(run)
        last = agent.rows[-1]
        print(f"{run}: after episode {agent.episode}, dictionary {int(last['dictionary_size'])} of "
              f"{int(last['transitions'])}: {overflow_share(agent):.1%} of random-action rollouts overflow", flush=True)
    return 0

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
