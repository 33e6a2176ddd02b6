"""Planning time per step of KSRL's and MPC-PSRL's sampled models on the same states, interleaved (06_agent's wall-clock text).

    .venv/bin/python tools/plan_step_probe.py      # reads the committed learned-reward checkpoints (seed 0), one thread

Both models plan with the oracle cart-pole reward and LIGHT_CEM from the same 20 states of MPC-PSRL's last episode,
with and without torch's flush-denormal mode.
"""
import time
import torch
from ksrl.agent import load_agent, RESULTS, LIGHT_CEM
from ksrl.envs import reward_fn
from ksrl.planning import CEMPlanner, CEMConfig, rollout_return

torch.set_num_threads(1)
agents = {a: load_agent(RESULTS / f"envs/cartpole-learned-reward/{a}/s0") for a in ("mpc-psrl", "ksrl")}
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
