#!/usr/bin/env bash
# Cart-pole with the learned reward (the env's 0/1 reward), each sampled reward function clipped to the range of the rewards
# seen (--set reward_clip=true). Why: on KSRL's dictionary the reward model's posterior draws reach 3-4 on states outside the
# bounds (true reward 0; 0.75 where it is 1), and the planner drives the pole there (returns below a random policy's).
# KSRL (conditional score) and MPC-PSRL, LIGHT_CEM, 3 seeds. (The joint score was dropped: its dictionaries hold 0-2% reward-1
# transitions, so its reward model learns next to nothing, clipped or not.)
# Rerun: bash results/agents/reward_clip.sh [STREAM]  (resumes; finished runs are skipped; 1 torch thread per run).
# STREAM 0 or 1 runs half the jobs, so two streams can run side by side on two cores; no argument runs all of them.
set -euo pipefail
cd "$(dirname "$0")/../.."
source results/agents/run_lib.sh     # KSRL, LIGHT, run, mine
root=results/agents/envs/cartpole-learned-reward-clip
for s in 0 1 2; do for v in ksrl-conditional mpc-psrl; do
  mine "${1:-}" || continue
  common="--seed $s --no-oracle-reward --set reward_target=env --set reward_clip=true $LIGHT"
  case $v in
    mpc-psrl) run $root/$v/s$s --env cartpole --algo mpc-psrl $common ;;
    ksrl-conditional) run $root/$v/s$s --env cartpole --algo ksrl $common --set thin.score=conditional ;;
  esac
done; done
