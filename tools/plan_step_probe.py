"""Planning time per step of KSRL's and MPC-PSRL's sampled models on the same states, interleaved (06_agent's wall-clock text).

    .venv/bin/python tools/plan_step_probe.py [ROOT]   # ROOT: the runs' folder (default results/agents/envs), one thread

It reads the learned-reward runs' checkpoints (seed 0). Finished runs no longer keep them in the tree: restore them from
history first, e.g. `git checkout 03e5ee6 -- results/agents/envs/cartpole-learned-reward/{mpc-psrl,ksrl}/s0/checkpoint.pt`.

Both models plan with the oracle cart-pole reward and LIGHT_CEM from the same 20 states of MPC-PSRL's last episode,
with and without torch's flush-denormal mode.
"""
import sys, time
from pathlib import Path
import torch
from ksrl.agent import LIGHT_CEM
from ksrl.runs import load_agent
from ksrl.envs import reward_fn
from ksrl.planning import CEMPlanner, CEMConfig, rollout_return

torch.set_num_threads(1)
ROOT = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).resolve().parents[1] / "results" / "agents" / "envs")
agents = {a: load_agent(ROOT / f"cartpole-learned-reward/{a}/s0") for a in ("mpc-psrl", "ksrl")}
rew = reward_fn("cartpole", planning=True)
states = agents["mpc-psrl"].data["S"][-200::10]
for flush in (False, True):
    torch.set_flush_denormal(flush)
    for name, ag in agents.items():
        step = ag.model.step_sampler(torch.Generator().manual_seed(0))
        planner = CEMPlanner(CEMConfig(**LIGHT_CEM), 1, ag.task.action_low, ag.task.action_high)
        t0 = time.perf_counter()
        for s0 in states:
            s0t = torch.as_tensor(s0, dtype=torch.float32)
            planner.reset(); planner.plan(lambda acts: rollout_return(step, rew, s0t, acts), torch.Generator().manual_seed(1))
        print(f"flush_denormal={flush} {name:9s} {(time.perf_counter() - t0) / len(states) * 1e3:.1f} ms a step")
