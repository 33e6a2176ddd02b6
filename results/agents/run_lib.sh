# Sourced by the run scripts in this folder: the CLI, the light planner, resume-or-start, and the split of a script's jobs
# between two streams.
KSRL=${KSRL:-.venv/bin/ksrl}
LIGHT="--set cem.popsize=100 --set cem.elites=10 --set cem.horizon=20 --set cem.iterations=3"   # LIGHT_CEM
run() {   # run OUT ARGS...: train into OUT, resuming an unfinished run (a finished one is skipped)
  local out=$1; shift
  if [ -f "$out/config.json" ]; then "$KSRL" train --out "$out" --resume "$@"; else "$KSRL" train --out "$out" "$@"; fi
}
_job=0
mine() {  # mine [STREAM]: whether the script's next job is this stream's (jobs dealt in turn to streams 0 and 1; no STREAM: all)
  local i=$_job; _job=$((_job + 1))
  [ -z "${1:-}" ] || [ $((i % 2)) -eq "$1" ]
}
