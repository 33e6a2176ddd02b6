"""Carry unfinished runs to another machine through git. A run's `checkpoint.pt` exists only while the run is unfinished
and is never committed under `results/` (ignored there); a machine that stops mid-sweep keeps it, a fresh one does not.
`save` copies each unfinished run's folder (checkpoint.pt, metrics.csv, config.json, run.log) from `results/` into the
same path under `handoff/`, which is committed; it also empties `handoff/` of runs that have finished since. A run whose
checkpoint is larger than `--max-mb` (50 MB by default; a SAC or DDPG run's holds its replay buffer, hundreds of MB at
10x the steps) is not copied, and says so: git is no place for it, so on a fresh machine that run starts again.
`restore`, on the next machine, copies them back unless the run there is as far along, and the sweep then resumes them
(`ksrl sweep SPEC`, from a worktree at the commit in the run's config.json).

    python3 tools/handoff.py save      # then: git add -A handoff && git commit -m "hand-off: ..."
    python3 tools/handoff.py restore   # then: ksrl sweep SPEC
    python3 tools/handoff.py list      # what handoff/ and results/ hold

Stdlib only (no torch), so it runs before the package is installed.
"""
import argparse, csv, json, shutil, sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FILES = ("checkpoint.pt", "metrics.csv", "config.json", "run.log")
MAX_MB = 50.0

def episodes_done(run: Path) -> int:
    "Rows of the run's metrics.csv (0 when there is none)."
    f = run / "metrics.csv"
    if not f.exists(): return 0
    with f.open(newline="") as fh: return sum(1 for _ in csv.DictReader(fh))

def episodes_planned(run: Path) -> int:
    "Rows a finished run has: the random episode and the planned ones."
    return json.loads((run / "config.json").read_text())["config"]["episodes"] + 1

def unfinished(results: Path) -> list[Path]:
    "Run folders under `results` with a checkpoint and fewer rows than planned."
    return sorted(c.parent for c in results.rglob("checkpoint.pt")
                  if (c.parent / "config.json").exists() and episodes_done(c.parent) < episodes_planned(c.parent))

def save(results: Path, handoff: Path, max_mb: float = MAX_MB) -> list[str]:
    """Copy every unfinished run of `results` whose checkpoint is at most `max_mb` MB into `handoff`; drop hand-offs
    finished in `results`. What was done."""
    done = []
    keep = set()
    for run in unfinished(results):
        rel = run.relative_to(results)
        mb = (run / "checkpoint.pt").stat().st_size / 2**20
        if mb > max_mb:
            done.append(f"not saved {rel} ({episodes_done(run)}/{episodes_planned(run)} episodes): its checkpoint is "
                        f"{mb:.0f} MB, over --max-mb {max_mb:g}; a fresh machine runs it again from the start")
            continue
        dst = handoff / rel
        dst.mkdir(parents=True, exist_ok=True)
        for f in FILES:
            if (run / f).exists(): shutil.copy2(run / f, dst / f)
        keep.add(rel)
        done.append(f"saved {rel} ({episodes_done(run)}/{episodes_planned(run)} episodes)")
    for c in sorted(handoff.rglob("checkpoint.pt")) if handoff.exists() else []:
        rel = c.parent.relative_to(handoff)
        if rel in keep: continue
        run = results / rel
        if (run / "config.json").exists() and episodes_done(run) >= episodes_planned(run):
            shutil.rmtree(c.parent)
            done.append(f"dropped {rel}: finished in {results.name}/")
        else:   # a fresh machine that has not run `restore`: the hand-off is the only copy
            done.append(f"kept {rel}: not unfinished in {results.name}/ (run `restore` first?)")
    return done

def restore(results: Path, handoff: Path) -> list[str]:
    "Copy each hand-off into `results` unless the run there has as many episodes already. What was done."
    done = []
    for c in sorted(handoff.rglob("checkpoint.pt")) if handoff.exists() else []:
        src = c.parent
        rel = src.relative_to(handoff)
        dst = results / rel
        have, carried = episodes_done(dst), episodes_done(src)
        if (dst / "checkpoint.pt").exists() and have >= carried or dst.exists() and have >= episodes_planned(src):
            done.append(f"kept {rel}: {results.name}/ has {have} episodes, the hand-off {carried}")
            continue
        dst.mkdir(parents=True, exist_ok=True)
        for f in FILES:
            if (src / f).exists(): shutil.copy2(src / f, dst / f)
        done.append(f"restored {rel} ({carried}/{episodes_planned(src)} episodes)")
    return done

def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("action", choices=["save", "restore", "list"])
    p.add_argument("--results", type=Path, default=ROOT / "results", help="the run folders (default: results/)")
    p.add_argument("--handoff", type=Path, default=ROOT / "handoff", help="the committed copies (default: handoff/)")
    p.add_argument("--max-mb", type=float, default=MAX_MB,
                   help=f"save: leave out runs whose checkpoint is larger (default: {MAX_MB:g})")
    a = p.parse_args(argv)
    if not a.max_mb > 0:
        print(f"handoff: --max-mb must be a positive number of megabytes, got {a.max_mb!r}", file=sys.stderr)
        return 2
    if not a.results.is_dir():
        print(f"handoff: --results {str(a.results)!r} is not a folder", file=sys.stderr)
        return 2
    if a.action == "list":
        for run in unfinished(a.results):
            print(f"unfinished {run.relative_to(a.results)}: {episodes_done(run)}/{episodes_planned(run)}")
        for c in sorted(a.handoff.rglob("checkpoint.pt")) if a.handoff.exists() else []:
            print(f"handed off {c.parent.relative_to(a.handoff)}: {episodes_done(c.parent)}/{episodes_planned(c.parent)}")
        return 0
    lines = save(a.results, a.handoff, a.max_mb) if a.action == "save" else restore(a.results, a.handoff)
    for line in lines: print(line)
    return 0

if __name__ == "__main__":
    raise SystemExit(main())
