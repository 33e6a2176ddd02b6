#!/usr/bin/env bash
# Cart-pole with the learned reward (the env's 0/1 reward): the reward model's BLR prior variance 0.01 instead of 1
# (--set reward_model.prior_var=0.01) and each sampled reward clipped to the range seen (--set reward_clip=true).
# Why: with prior variance 1 on ~200 features the prior predictive sd of a reward is ~10 (standardised units); on KSRL's
# 363-point dictionary the posterior draws then reach 2-3 on states outside the bounds (99th percentile; 0.74 where r = 1),
# and the planner chases them. Refitting the BLR of the conditional run's final dictionary (seed 0) with prior variance
# 0.01: 99th percentile outside 0.71, 0.68 on r = 1; on MPC-PSRL's 3,200 points the draws barely change.
# KSRL (conditional score) at the default floor (c = 0.3) and at c = 0.6 (final 726 of 3,200, under the 25% the target
# allows), then MPC-PSRL with the same reward model; LIGHT_CEM, 3 seeds.
# Rerun: bash results/agents/reward_prior.sh [STREAM]  (resumes; finished runs are skipped; 1 torch thread per run).
# STREAM 0 or 1 runs half the jobs, so two streams can run side by side on two cores; no argument runs all of them.
set -euo pipefail
cd "$(dirname "$0")/../.."
source results/agents/run_lib.sh     # KSRL, LIGHT, run, mine
root=results/agents/envs/cartpole-learned-reward-prior
for v in ksrl-conditional ksrl-conditional-c0.6 mpc-psrl; do for s in 0 1 2; do
  mine "${1:-}" || continue
  common="--seed $s --no-oracle-reward --set reward_target=env --set reward_clip=true --set reward_model.prior_var=0.01 $LIGHT"
  case $v in
    mpc-psrl) run $root/$v/s$s --env cartpole --algo mpc-psrl $common ;;
    ksrl-conditional) run $root/$v/s$s --env cartpole --algo ksrl $common --set thin.score=conditional ;;
    ksrl-conditional-c0.6) run $root/$v/s$s --env cartpole --algo ksrl $common --set thin.score=conditional --set thin.floor_c=0.6 ;;
  esac
done; done
