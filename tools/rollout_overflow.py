"""How often a run's sampled dynamics model overflows: the share of model rollouts, from the states of the run's last
episode under random actions in the action box, whose predicted return is NaN or infinite. It reads a run folder's
checkpoint.pt (an unfinished run's, or a copy handed off in git: `git show COMMIT:handoff/.../checkpoint.pt`).

    .venv/bin/python tools/rollout_overflow.py results/claims/pusher/public-schedule/mpc-psrl/s100
    .venv/bin/python tools/rollout_overflow.py RUN --keep DIR   # also write a small copy of RUN that this reads alike
    .venv/bin/python tools/rollout_overflow.py --slopes RUN ...  # the dynamics network's weights and slopes instead

`--keep DIR` copies config.json and metrics.csv and writes snapshot.pt: the checkpoint with the models and only the last
episode's transitions (the start states this reads), a few MB instead of the full checkpoint, for a run whose checkpoint
is deleted when it finishes. (Not named checkpoint.pt: nothing takes the copy for an unfinished run to resume.)

Fixed seed (0): 5 posterior draws x 10 start states x 100 sequences of the run's planner's horizon.
The runs' own `diverged` column (since 505cbff) counts the planner's sequences instead, which are not random.

`--slopes` prints, per run, the Frobenius norm of each weight matrix of the dynamics network and the median over 30
states of the last episode (evenly spaced, each with the action taken there) of the spectral norm of the posterior-mean
model's one-step Jacobian d s'/d s, at the state and at the state scaled by 2 (off the data): a model whose one-step
map stretches distances by a factor g compounds it over the horizon, so g >> 1 near the data is how rollouts blow up.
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

def weight_norms(agent) -> list[float]:
    "Frobenius norm of each weight matrix (input to output) of the run's dynamics network."
    return [float(p.detach().norm()) for p in agent.model.net.parameters() if p.ndim == 2]

def mean_step(agent):
    "The posterior-mean model's one-step map (s, a) -> s' for single float32 vectors, differentiable in s."
    m = agent.model
    W = (m.blr.mean * m.net.y_std.double()).float()
    Wz, b = W[:-1], W[-1] + m.net.y_mean
    return lambda s, a: s + m.net.features(torch.cat([s, a]).unsqueeze(0))[0] @ Wz + b

def step_slope(agent, scale: float = 1.0, points: int = 30) -> float:
    """Median over `points` evenly spaced (s, a) of the run's last episode of the spectral norm of d s'/d s of the
    posterior-mean model, at the state times `scale` (1: on the data)."""
    n = int(agent.rows[-1]["steps"])
    S = torch.as_tensor(agent.data["S"][-n:], dtype=torch.float32)
    A = torch.as_tensor(agent.data["A"][-n:], dtype=torch.float32)
    f = mean_step(agent)
    out = []
    for i in np.linspace(0, n - 1, min(points, n)).astype(int):
        J = torch.autograd.functional.jacobian(lambda s: f(s, A[i]), S[i] * scale)
        out.append(float(torch.linalg.matrix_norm(J, 2)))
    return float(np.median(out))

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
    if argv[0] == "--slopes":
        if len(argv) < 2: raise SystemExit("usage: rollout_overflow.py --slopes RUN ...")
        for run in argv[1:]:
            agent = load(run)
            print(f"{run}: after episode {agent.episode}, weight norms "
                  + " ".join(f"{w:.1f}" for w in weight_norms(agent))
                  + f"; one-step slope {step_slope(agent):.2f} on the data, {step_slope(agent, 2.0):.2f} at 2x the state",
                  flush=True)
        return 0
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
