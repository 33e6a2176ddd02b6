"""One episode's parts (train / thin / plan) under the light and the public training schedules, at growing data sizes
(06_agent, "The training schedule, and where the time goes"). Resumable: rows are appended to the output as they finish.

    .venv/bin/python tools/schedule_split.py                       # pusher, n = 1,500 / 7,500 / 30,000, LIGHT_CEM, 1 thread
    .venv/bin/python tools/schedule_split.py --env cartpole --sizes 600 1600 3200 --out results/bench/schedule_split_cartpole.json
"""
import argparse, torch
from ksrl.report import schedule_split, format_schedule_split

p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
p.add_argument("--env", default="pusher")
p.add_argument("--sizes", type=int, nargs="+", default=[1500, 7500, 30000])
p.add_argument("--out", default="results/bench/schedule_split.json")
a = p.parse_args()
torch.set_num_threads(1)
print(format_schedule_split(schedule_split(a.env, tuple(a.sizes), out=a.out)))
