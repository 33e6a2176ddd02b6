#!/usr/bin/env bash
# Cart-pole with the learned reward (the env's 0/1 reward), KSRL with the conditional score, two more configurations:
#   c0.6:      the floor c = 0.6 (final 726 of 3,200 transitions: under the 25% the target allows);
#   net-all:   the network of each model trained on all data, the BLRs (the posterior) on the dictionary, the reward model
#              on all data (thin.net_data=all, reward_data=all): does KSRL need the features that all the data give?
# LIGHT_CEM, 3 seeds. Rerun: bash results/agents/conditional_more.sh [STREAM]  (resumes; finished runs are skipped).
# STREAM 0 or 1 runs half the jobs, so two streams can run side by side on two cores; no argument runs all of them.
set -euo pipefail
cd "$(dirname "$0")/../.."
source results/agents/run_lib.sh     # KSRL, LIGHT, run, mine
root=results/agents/envs/cartpole-learned-reward-conditional-more
for s in 0 1 2; do for v in c0.6 net-all; do
  mine "${1:-}" || continue
  common="--env cartpole --algo ksrl --seed $s --no-oracle-reward --set reward_target=env $LIGHT --set thin.score=conditional"
  case $v in
    c0.6) run $root/$v/s$s $common --set thin.floor_c=0.6 ;;
    net-all) run $root/$v/s$s $common --set thin.net_data=all --set reward_data=all ;;
  esac
done; done
