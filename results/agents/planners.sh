#!/usr/bin/env bash
# The planner comparison: MPC-PSRL with the oracle reward, tuning seeds 0-2, the paper's episode budgets (cart-pole and
# pendulum 15, reacher 30; the pusher's 200, or at least 50, do not fit a session: its row is left to the experiments' spec),
# planners: CEM at the paper's settings (CEM_DEFAULTS: no override), CEM at the light settings (100/10/20/3), iCEM at two
# budgets with the paper's horizon (100/10 and 50/5, 3 iterations: 254 and 126 sequences a step; beta = 2).
# The paper's CEM on the reacher costs 30-40 minutes a run here: 2 seeds of it. Rerun: bash results/agents/planners.sh [STREAM]
set -euo pipefail
cd "$(dirname "$0")/../.."
source results/agents/run_lib.sh     # KSRL, LIGHT, run, mine
R=results/agents/planners
declare -A HOR=([cartpole]=30 [pendulum]=20 [reacher]=25)
for env in cartpole pendulum reacher; do
  for s in 0 1 2; do
    h=${HOR[$env]}
    mine ${1:-} && run $R/$env/cem-light/s$s --env $env --algo mpc-psrl --seed $s $LIGHT
    mine ${1:-} && run $R/$env/icem-100/s$s --env $env --algo mpc-psrl --seed $s --set planner=icem --set icem.horizon=$h
    mine ${1:-} && run $R/$env/icem-50/s$s --env $env --algo mpc-psrl --seed $s --set planner=icem --set icem.popsize=50 --set icem.elites=5 --set icem.horizon=$h
    if [ $env != reacher ] || [ $s -lt 2 ]; then
      mine ${1:-} && run $R/$env/cem-paper/s$s --env $env --algo mpc-psrl --seed $s
    fi
  done
done
