#!/usr/bin/env bash
# Cart-pole with the learned reward: three more seeds (3, 4, 5) of MPC-PSRL and of the one KSRL configuration that reached
# the target on seeds 0-2 (conditional_more.sh's "net-all": conditional score, both networks and the reward BLR on all data,
# the dynamics BLR on the dictionary). A check that seeds 0-2 were not lucky; reported beside them, not instead of them.
# Folders: envs/cartpole-learned-reward-extra-seeds/{mpc-psrl,ksrl-net-all}/s3-s5 (apart, so the 3-seed tables stay 3-seed).
# LIGHT_CEM. Rerun: bash results/agents/extra_seeds.sh [STREAM]  (resumes; finished runs are skipped).
set -euo pipefail
cd "$(dirname "$0")/../.."
source results/agents/run_lib.sh     # KSRL, LIGHT, run, mine
for s in 3 4 5; do for v in mpc-psrl net-all; do
  mine "${1:-}" || continue
  common="--env cartpole --seed $s --no-oracle-reward --set reward_target=env $LIGHT"
  case $v in
    mpc-psrl) run results/agents/envs/cartpole-learned-reward-extra-seeds/mpc-psrl/s$s $common --algo mpc-psrl ;;
    net-all) run results/agents/envs/cartpole-learned-reward-extra-seeds/ksrl-net-all/s$s $common --algo ksrl --set thin.score=conditional --set thin.net_data=all --set reward_data=all ;;
  esac
done; done
