"The developer entry points: `python3 dev.py` (help, exit codes) and `.ci/run`, on Debian's python3 (3.11.2) too."
import ast, re, shutil, subprocess, sys
from pathlib import Path
import pytest

ROOT = Path(__file__).resolve().parents[1]
DEBIAN_PY = Path("/usr/bin/python3")
# the interpreter a new user runs `python3 dev.py` with: this one, and Debian's system python3 when it exists
PYTHONS = [sys.executable] + ([str(DEBIAN_PY)] if DEBIAN_PY.exists() else [])

def dev(py, *args):
    return subprocess.run([py, str(ROOT / "dev.py"), *args], cwd=ROOT, capture_output=True, text=True, timeout=60)

@pytest.mark.parametrize("py", PYTHONS)
def test_help_describes_every_command(py):
    for flag in ("--help", "-h", "help"):
        r = dev(py, flag)
        assert r.returncode == 0 and not r.stderr, (flag, r.stderr)
        for cmd in ("demo", "test", "sync", "execute", "docs"):
            assert re.search(rf"^  {cmd}\b.*\S", r.stdout, re.M), f"`dev.py {flag}` does not describe `{cmd}`"
        assert r.stdout.startswith("usage: python3 dev.py {demo|test|sync|execute|docs}")

@pytest.mark.parametrize("py", PYTHONS)
def test_missing_or_unknown_command_exits_2_with_the_help(py):
    for args, says in (((), "no command given"), (("bogus",), "unknown command 'bogus'"),
                       (("execute",), "`execute` needs at least one notebook")):
        r = dev(py, *args)
        assert r.returncode == 2 and says in r.stderr and not r.stdout, (args, r.returncode, r.stderr)
    assert "commands:" in dev(py, "bogus").stderr

def test_dev_py_and_docs_builder_parse_as_python_3_11():
    for f in ("dev.py", "tools/build_docs.py", "tools/make_readme.py"):
        ast.parse((ROOT / f).read_text(), filename=f, feature_version=(3, 11))

def test_ci_runs_the_test_command_on_debians_python3():
    "`.ci/run` prefers /usr/bin/python3 (Debian's 3.11.2 here; `python3` on PATH may be newer) and falls back to python3."
    ci = (ROOT / ".ci" / "run").read_text()
    m = re.search(r'if \[ -x /usr/bin/python3 \]; then\n\s*/usr/bin/python3 dev\.py test\nelse\n\s*python3 dev\.py test\nfi', ci)
    assert m, "`.ci/run` must run `/usr/bin/python3 dev.py test` when that exists, else `python3 dev.py test`"
    if shutil.which("bash"): subprocess.run(["bash", "-n", str(ROOT / ".ci" / "run")], check=True)
