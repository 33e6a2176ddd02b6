#!/usr/bin/env bash
# Cart-pole with the learned reward (the env's 0/1 reward, reward_target=env) and the paper's planner (CEM 500/50/30/5, the
# default: no cem override). Every earlier learned-reward run used LIGHT_CEM (100/10/20/3); a 0/1 reward only signals a fall
# inside the look-ahead, so the horizon (30 steps = 0.6 s against 20 = 0.4 s) may matter more than with the shaped oracle reward.
# MPC-PSRL, KSRL (joint score, the default) and KSRL (conditional score), 3 seeds.
# Run so far: seed 0 of MPC-PSRL and KSRL (conditional) only, then stopped: the paper's planner was worse than LIGHT_CEM for both
# (last 3 episodes: MPC-PSRL 76 against 193, KSRL 17 against 42) at 7.6x and 17.6x the planning time (06_agent prints both).
# Rerun: bash results/agents/paper_cem_learned.sh [STREAM]  (resumes; finished runs are skipped; 1 torch thread per run).
# STREAM 0 or 1 runs half the jobs, so two streams can run side by side on two cores; no argument runs all of them.
set -euo pipefail
cd "$(dirname "$0")/../.."
source results/agents/run_lib.sh     # KSRL, run, mine
root=results/agents/envs-paper-cem/cartpole-learned-reward
for s in 0 1 2; do for v in mpc-psrl ksrl-conditional ksrl; do
  mine "${1:-}" || continue
  case $v in
    mpc-psrl) run $root/$v/s$s --env cartpole --algo mpc-psrl --seed $s --no-oracle-reward --set reward_target=env ;;
    ksrl) run $root/$v/s$s --env cartpole --algo ksrl --seed $s --no-oracle-reward --set reward_target=env ;;
    ksrl-conditional) run $root/$v/s$s --env cartpole --algo ksrl --seed $s --no-oracle-reward --set reward_target=env --set thin.score=conditional ;;
  esac
done; done
