#!/usr/bin/env bash
# Cart-pole with the learned reward (the env's 0/1 reward): which model needs all the data? conditional_more.sh's "net-all"
# (KSRL, conditional score, both networks and the reward BLR on all data, the dynamics BLR on the dictionary) was the first
# configuration to reach MPC-PSRL's return. Here the two halves apart, and the joint score (the default) with both:
#   cond-net-all:  conditional score, the dynamics network on all data (thin.net_data=all), the reward model on the dictionary;
#   joint-all:     joint score, the dynamics network and the reward model on all data (thin.net_data=all, reward_data=all);
#   cond-steps:    control: everything on the dictionary (the default), conditional score, but both networks get at least 500
#                  Adam steps an episode instead of 200 (5 epochs over 3,200 points = 500: what the all-data networks get at the
#                  end): is it the data or the number of steps?
# LIGHT_CEM, 3 seeds. Rerun: bash results/agents/all_data_networks.sh [STREAM]  (resumes; finished runs are skipped).
# STREAM 0 or 1 runs half the jobs, so two streams can run side by side on two cores; no argument runs all of them.
set -euo pipefail
cd "$(dirname "$0")/../.."
source results/agents/run_lib.sh     # KSRL, LIGHT, run, mine
root=results/agents/envs/cartpole-learned-reward-all-data-networks
for s in 0 1 2; do for v in cond-net-all joint-all cond-steps; do
  mine "${1:-}" || continue
  common="--env cartpole --algo ksrl --seed $s --no-oracle-reward --set reward_target=env $LIGHT"
  case $v in
    cond-net-all) run $root/$v/s$s $common --set thin.net_data=all --set thin.score=conditional ;;
    joint-all) run $root/$v/s$s $common --set thin.net_data=all --set reward_data=all ;;
    cond-steps) run $root/$v/s$s $common --set thin.score=conditional --set model.min_steps=500 --set reward_model.min_steps=500 ;;
  esac
done; done
