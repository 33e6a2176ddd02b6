#!/usr/bin/env python3
"""The project's two commands, needing nothing but Python >= 3.11 and git.

    python3 dev.py demo   # set up .venv (torch CPU wheel first) and run the package's main job
    python3 dev.py test   # set up .venv with the dev extra and run every check; nonzero exit on failure

Other sub-commands used while developing: `sync` (py:percent twins -> notebooks, keep outputs),
`execute NB...` (run notebooks in place so their outputs are saved), `docs` (build the site into docs/).
`python3 dev.py --help` describes each. Written for Python 3.11.2 (Debian 12's python3) and later.
"""
import hashlib, os, shutil, subprocess, sys, tempfile, time
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PY = BIN / "python"
TORCH = "torch==2.13.0"  # the CPU wheel on these machines; a bare `torch` pulls a multi-GB CUDA build

def sh(*cmd, cwd=ROOT, env=None, check=True):
    "Run `cmd`, echoing it; raise SystemExit with its code on failure when `check`."
    print("+", " ".join(map(str, cmd)), flush=True)
    r = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env)
    if check and r.returncode: raise SystemExit(r.returncode)
    return r.returncode

def setup(dev: bool):
    "Create .venv and install torch first, then the package (with the dev extra when `dev`)."
    if sys.version_info < (3, 11): raise SystemExit(f"Python >= 3.11 needed, this is {sys.version.split()[0]}")
    if not PY.exists(): sh(sys.executable, "-m", "venv", VENV)
    stamp = VENV / f".dev-stamp-{'dev' if dev else 'run'}"
    key = hashlib.sha256((ROOT / "pyproject.toml").read_bytes() + TORCH.encode()).hexdigest()
    if stamp.exists() and stamp.read_text() == key: return
    sh(PY, "-m", "pip", "install", "-q", "--upgrade", "pip")
    sh(PY, "-m", "pip", "install", "-q", TORCH)
    sh(PY, "-m", "pip", "install", "-q", "-e", ".[dev]" if dev else ".")
    stamp.write_text(key)

def tool(name): return BIN / name

def check_export_clean():
    "nbdev-export + nbdev-clean on a copy of the tree must change nothing (no hand edits, no drift)."
    with tempfile.TemporaryDirectory() as tmp:
        dst = Path(tmp) / "repo"
        shutil.copytree(ROOT, dst, ignore=shutil.ignore_patterns(".venv", ".git", "docs", "_docs", "_proc",
                                                                  "results", "artifacts", "__pycache__"))
        def snap(): return {p.relative_to(dst): p.read_bytes() for d in ("ksrl", "nbs") for p in (dst / d).rglob("*")
                            if p.is_file() and "__pycache__" not in p.parts}
        before = snap()
        sh(tool("nbdev-export"), cwd=dst)
        sh(tool("nbdev-clean"), cwd=dst)
        after = snap()
    changed = sorted(str(k) for k in before.keys() | after.keys() if before.get(k) != after.get(k))
    if changed:
        print("FAIL: nbdev-export / nbdev-clean change these files; edit the notebook (never ksrl/*.py), "
              "then run both and commit:\n  " + "\n  ".join(changed))
        raise SystemExit(1)
    print("ok: nbdev-export and nbdev-clean leave ksrl/ and nbs/ unchanged")

def cmd_demo(args):
    setup(dev=False)
    sh(PY, "-m", "ksrl.cli", "demo", *args)

def cmd_test(args):
    t0 = time.time()
    setup(dev=True)
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    check_export_clean()
    sh(tool("nbdev-test"), "--n-workers", "2", env=env)
    sh(PY, "-m", "pytest", "tests", "-q", *args, env=env)
    print(f"all checks passed in {time.time() - t0:.0f} s")

def cmd_sync(args):
    "Update each notebook from its py:percent twin (outputs kept), nbdev-clean, rewrite the twin, export, README."
    setup(dev=True)
    files = args or sorted(str(p) for p in (ROOT / "nbs").glob("*.py"))
    for f in files: sh(tool("jupytext"), "--update", "--to", "ipynb", f)
    sh(tool("nbdev-clean"))
    for f in files: sh(tool("jupytext"), "--to", "py:percent", str(Path(f).with_suffix(".ipynb")))
    sh(tool("nbdev-export")); sh(PY, "tools/make_readme.py")

def cmd_execute(args):
    "Execute notebooks in place (outputs saved for the docs), then clean and export."
    setup(dev=True)
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    for nb in args:
        sh(tool("jupyter"), "nbconvert", "--to", "notebook", "--execute", "--inplace",
           "--ExecutePreprocessor.timeout=1800", nb, env=env)
    sh(tool("nbdev-clean")); sh(tool("nbdev-export"))

def cmd_docs(args):
    setup(dev=True)
    sh(PY, "tools/build_docs.py", *args)

COMMANDS = dict(demo=cmd_demo, test=cmd_test, sync=cmd_sync, execute=cmd_execute, docs=cmd_docs)

HELP = f"""usage: python3 dev.py {{{'|'.join(COMMANDS)}}} [ARGS...]

The project's commands. They need only Python >= 3.11 and git: each first creates .venv (the torch CPU wheel
{TORCH.split('==')[1]}, then the package) unless it is already up to date with pyproject.toml.

commands:
  demo [ARGS]       run the package's main job, `python -m ksrl.cli demo ARGS` (progress shown; see
                    `python3 dev.py demo --help` for its options, e.g. --out DIR)
  test [ARGS]       install the dev extra and run every check, stopping at the first failure: nbdev-export and
                    nbdev-clean must leave ksrl/ and nbs/ unchanged, nbdev-test runs every notebook, then
                    pytest tests/ (ARGS go to pytest, e.g. -k envs -x); nonzero exit on failure
  sync [NB.py...]   py:percent twins -> notebooks (outputs kept), nbdev-clean, twins rewritten from the
                    notebooks, nbdev-export, README.md regenerated (default: every nbs/*.py)
  execute NB...     run the notebooks in place so that their outputs are saved (MUJOCO_GL=egl unless set),
                    then nbdev-clean and nbdev-export
  docs [ARGS]       build the documentation site into docs/ offline (tools/build_docs.py; ARGS such as
                    --out DIR, see `python3 dev.py docs --help`)

options:
  -h, --help        show this help and exit

exit status: 0 on success, 2 for a missing or unknown command, otherwise the failing step's status."""

def main(argv: list[str]) -> int:
    if argv[:1] in (["-h"], ["--help"], ["help"]):
        print(HELP); return 0
    if not argv or argv[0] not in COMMANDS:
        print(f"dev.py: {'unknown command ' + repr(argv[0]) if argv else 'no command given'}\n\n{HELP}", file=sys.stderr)
        return 2
    if argv[0] == "execute" and len(argv) < 2:
        print("dev.py: `execute` needs at least one notebook, e.g. python3 dev.py execute nbs/03_envs.ipynb", file=sys.stderr)
        return 2
    COMMANDS[argv[0]](argv[1:])
    return 0

if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
