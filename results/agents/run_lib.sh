# Sourced by the run scripts in this folder (fixes.sh, planning_reward.sh): the CLI, the light planner, resume-or-start.
KSRL=${KSRL:-.venv/bin/ksrl}
LIGHT="--set cem.popsize=100 --set cem.elites=10 --set cem.horizon=20 --set cem.iterations=3"   # LIGHT_CEM
run() {   # run OUT ARGS...: train into OUT, resuming an unfinished run (a finished one is skipped)
  local out=$1; shift
  if [ -f "$out/config.json" ]; then "$KSRL" train --out "$out" --resume "$@"; else "$KSRL" train --out "$out" "$@"; fi
}
