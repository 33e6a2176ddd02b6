"""The claims table of the README and the docs' home page, from the committed claims runs (results/claims/<task>/).

    .venv/bin/python tools/claims_table.py           # rewrite the table in nbs/index.py (then: python3 dev.py sync nbs/index.py)
    .venv/bin/python tools/claims_table.py --check   # exit 1 if nbs/index.py's table is not what the committed runs give

Only runs tracked by git count (runs finishing in the working tree do not), so the check gives the same answer here and in
a fresh clone. Per task and reward mode: KSRL and KSRL with networks on all data against MPC-PSRL (ksrl.report.claims_rows), then the
verdict on each claim (ksrl.report.verdicts, rules in ksrl.report.VERDICT_RULES) and on which points
(ksrl.report.which_points_verdict), and for each grid not complete
yet, how much of it has finished (ksrl.report.grid_note). Bootstrap intervals use a fixed seed.
"""
import shutil, subprocess, sys, tempfile
from pathlib import Path
from ksrl.report import claims_rows, format_claims_rows, grid_note, verdicts, which_points_verdict

ROOT = Path(__file__).resolve().parents[1]
INDEX = ROOT / "nbs" / "index.py"
START, END = "# <!-- claims-table:start -->", "# <!-- claims-table:end -->"
TASKS = ["cartpole", "pendulum", "reacher", "pusher"]
CLAIMS = {"a": "≈ 80% smaller model at equal return", "b": "up to 50% less wall-clock",
          "c": "posterior variance and KSD converge like the dense model's"}

def tracked_claims(dest: Path) -> Path:
    "A copy of the git-tracked files under results/claims in `dest`."
    files = subprocess.run(["git", "ls-files", "-z", "results/claims"], cwd=ROOT, capture_output=True, text=True,
                           check=True).stdout.split("\0")
    for f in filter(None, files):
        (dest / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, dest / f)
    return dest / "results" / "claims"

def table() -> str:
    with tempfile.TemporaryDirectory() as tmp:
        return _table(tracked_claims(Path(tmp)))

def _table(claims: Path) -> str:
    rows, lines, missing = [], [], []
    for t in TASKS:
        r = claims_rows(claims / t, t, reps=2000)
        if r: rows.append((t, r))
        else: missing.append(t)
    for t, r in rows:
        lines += [format_claims_rows(r), ""]
    if missing:
        lines += [f"Not measured yet (no finished headline runs committed): {', '.join(missing)} "
                  f"({', '.join(f'specs/claims-{t}.toml' for t in missing)}).", ""]
    if not rows: return "\n".join(lines).rstrip()
    lines += ["| claim | " + " | ".join(t for t, _ in rows) + " |", "|---|" + "---|" * len(rows)]
    v = {t: verdicts(r) for t, r in rows}
    for c, text in CLAIMS.items():
        lines.append(f"| ({c}) {text} | " + " | ".join(f"**{v[t][c][0]}**: {v[t][c][1]}" for t, _ in rows) + " |")
    w = {t: which_points_verdict(claims / t) for t, _ in rows}
    lines.append("| which points: does KSD's choice beat a random buffer of the same size? | "
                 + " | ".join(f"**{w[t][0]}**: {w[t][1]}" for t, _ in rows) + " |")
    notes = [n for t, _ in rows if (n := grid_note(ROOT / "specs" / f"claims-{t}.toml", claims / t, t))]
    if notes: lines += ["", "Grids not complete yet: the rows and verdicts above count only the finished runs."]
    lines += [f"- {n}" for n in notes]
    return "\n".join(lines)

def render() -> str:
    s = INDEX.read_text()
    if START not in s or END not in s: raise SystemExit(f"{INDEX}: the markers {START!r} and {END!r} are missing")
    body = "\n".join(("# " + l).rstrip() for l in table().splitlines())
    return s[:s.index(START) + len(START)] + "\n" + body + "\n" + s[s.index(END):]

if __name__ == "__main__":
    new = render()
    if "--check" in sys.argv:
        if new != INDEX.read_text():
            print("nbs/index.py's claims table is not what the committed runs give: run tools/claims_table.py"); sys.exit(1)
        print("claims table current")
    else:
        INDEX.write_text(new); print(f"wrote the claims table into {INDEX}")
