#!/usr/bin/env bash
# Cart-pole with the learned reward, the reward model fitting the reward the oracle planner is given (cos(theta) - 0.01 x^2,
# observed on each transition; --set reward_target=planning): MPC-PSRL and KSRL at the defaults, 3 seeds. Returns are
# the env's 0/1 reward as everywhere. The earlier learned-reward runs (fixes.sh) fitted the env's 0/1 reward instead.
# Rerun: bash results/agents/planning_reward.sh (resumes; finished runs are skipped; one run at a time, 1 torch thread).
set -euo pipefail
cd "$(dirname "$0")/../.."
source results/agents/run_lib.sh     # KSRL, LIGHT, run
for s in 0 1 2; do for a in ksrl mpc-psrl; do
  run results/agents/envs/cartpole-learned-planning-reward/$a/s$s --env cartpole --algo $a --seed $s --no-oracle-reward --set reward_target=planning $LIGHT
done; done
