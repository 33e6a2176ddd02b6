"""Start and end time of every run under a folder, from the sweep's run.log (which stays on the machine that ran it), into
a small committed summary: run_times.json beside the runs. The wall-clock comparison uses it to show that each public-
schedule pair ran side by side, and machine_load.log (one `date loadavg` line a minute, written while the grid ran) says
under what load.

    .venv/bin/python tools/run_times.py results/claims/cartpole/public-schedule
"""
import json, re, sys
from pathlib import Path

# searched, not matched at the line's start: a run cut off mid-episode leaves its progress bar's line unterminated, and
# the resumed run's first line is appended to it
STAMP = re.compile(r"== (\d{4}-\d\d-\d\d \d\d:\d\d:\d\d) .*\[(.+)\]$")
END = re.compile(r"== (finished|partial|failed) after (\d+) s$")

def run_times(folder: Path) -> dict:
    out = {}
    for log in sorted(Path(folder).rglob("run.log")):
        starts, ends, segments = [], [], []       # segments: each start, with its end (None where the run was cut off)
        for line in log.read_text(errors="replace").splitlines():
            if (m := STAMP.search(line)):
                starts.append(m.group(1))
                segments.append(dict(start=m.group(1), status=None, seconds=None))
            elif (m := END.search(line)):
                ends.append((m.group(1), int(m.group(2))))
                if segments and segments[-1]["seconds"] is None:
                    segments[-1].update(status=m.group(1), seconds=int(m.group(2)))
        if starts: out[str(log.parent.relative_to(folder))] = dict(starts=starts, ends=ends, segments=segments)
    return out

if __name__ == "__main__":
    for f in sys.argv[1:]:
        p = Path(f) / "run_times.json"
        p.write_text(json.dumps(run_times(Path(f)), indent=1))
        print(f"wrote {p}")
