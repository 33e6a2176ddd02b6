#!/usr/bin/env bash
# The corrected agents (constant outputs pinned, the feature floor, the new metrics): the re-runs and sweeps that show the
# corrections. Rerun: bash results/agents/corrected.sh [STREAM]  (STREAM 0 or 1 splits the jobs between two processes;
# none: all). Each run resumes where it stopped; finished runs are skipped. 1 torch thread each. Seeds 0-2 are the tuning
# seeds (every choice here is made on them).
set -euo pipefail
cd "$(dirname "$0")/../.."
source results/agents/run_lib.sh     # KSRL, LIGHT, run, mine
R=results/agents/corrected
# 1. reacher (30 episodes) and pusher (20), oracle reward, MPC-PSRL and KSRL (defaults), 3 seeds: no collapse in episodes 2-10
for env in reacher pusher; do for s in 0 1 2; do for a in mpc-psrl ksrl; do
  ep=30; [ $env = pusher ] && ep=20
  mine ${1:-} && run $R/$env/$a/s$s --env $env --algo $a --seed $s --episodes $ep $LIGHT
done; done; done
# 3. cart-pole, oracle reward: which points at KSRL's size (the floor, c = 0.3): the joint score (KSRL's default), an
#    exactly-zero (s, a) score, farthest-point (k-center) on (s, a), the conditional score and a random subset, 3 seeds
for s in 0 1 2; do
  mine ${1:-} && run $R/cartpole-rules/zero-sa/s$s --env cartpole --algo ksrl --seed $s $LIGHT --set thin.score=zero_sa
  mine ${1:-} && run $R/cartpole-rules/kcenter/s$s --env cartpole --algo kcenter --seed $s $LIGHT
  mine ${1:-} && run $R/cartpole-rules/conditional/s$s --env cartpole --algo ksrl --seed $s $LIGHT --set thin.score=conditional
  mine ${1:-} && run $R/cartpole-rules/random/s$s --env cartpole --algo random --seed $s $LIGHT
done
# 4. the public training schedule (100 epochs over the training set after every episode on cart-pole), seed 0, both
#    algorithms: the per-episode split of plan / train / thin / metrics against the light schedule's (item 2's c = 0.3 runs)
for a in mpc-psrl ksrl; do
  mine ${1:-} && run $R/cartpole-public-schedule/$a/s0 --env cartpole --algo $a --seed 0 $LIGHT --set schedule=public
done
# 2. cart-pole, oracle reward: the KSD budget eps_k = eps_scale * mean diag * k^-(1+alpha) over five decades, at the lowest
#    floor (c = 0.05, so the feature floor of 201 points binds first), 3 seeds; beside it the floor-set default (c = 0.3)
for s in 0 1 2; do
  for e in 0.0001 0.001 0.01 0.1 1; do
    mine ${1:-} && run $R/cartpole-eps/ksrl-eps$e/s$s --env cartpole --algo ksrl --seed $s $LIGHT --set thin.floor_c=0.05 --set thin.eps_scale=$e
  done
  mine ${1:-} && run $R/cartpole-eps/ksrl-c0.3/s$s --env cartpole --algo ksrl --seed $s $LIGHT
  mine ${1:-} && run $R/cartpole-eps/mpc-psrl/s$s --env cartpole --algo mpc-psrl --seed $s $LIGHT
done
