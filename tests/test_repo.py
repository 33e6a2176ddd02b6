"Repository-level checks: notebook twins, README, package layout."
import re, subprocess, sys
from pathlib import Path
import jupytext, pytest

ROOT = Path(__file__).resolve().parents[1]
NBS = sorted((ROOT / "nbs").glob("*.ipynb"))

def cells(nb):
    "(cell_type, stripped source) of every non-empty cell: what a notebook *says*, whatever its outputs."
    return [(c.cell_type, c.source.strip()) for c in nb.cells if c.source.strip()]

def test_there_are_notebooks():
    assert {p.name for p in NBS} >= {"index.ipynb", "00_stein.ipynb"}

@pytest.mark.parametrize("nb_path", NBS, ids=lambda p: p.name)
def test_jupytext_twin_matches_by_content(nb_path):
    twin = nb_path.with_suffix(".py")
    assert twin.exists(), f"{nb_path.name} has no py:percent twin {twin.name}: run `jupytext --to py:percent {nb_path}`"
    a, b = cells(jupytext.read(nb_path)), cells(jupytext.read(twin, fmt="py:percent"))
    assert a == b, (f"{nb_path.name} and {twin.name} hold different cells (first difference at cell "
                    f"{next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))}); "
                    "sync them: `python3 dev.py sync` (twin -> notebook) or `jupytext --to py:percent` (notebook -> twin)")

def test_every_twin_has_a_notebook():
    orphans = [p.name for p in (ROOT / "nbs").glob("*.py") if not p.with_suffix(".ipynb").exists()]
    assert not orphans, f"py:percent files without a notebook: {orphans}"

def test_readme_says_what_index_says():
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "make_readme.py"), "--check"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr + r.stdout

def test_no_settings_ini_and_nbdev_config_in_pyproject():
    import tomllib
    assert not (ROOT / "settings.ini").exists(), "nbdev 3 refuses settings.ini; configuration lives in pyproject.toml"
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "slow" in cfg["tool"]["nbdev"]["tst_flags"].split()
    assert cfg["tool"]["nbdev"]["readme_nb"] == "index.ipynb"

def test_ci_calls_the_readme_test_command():
    ci, readme = (ROOT / ".ci" / "run").read_text(), (ROOT / "README.md").read_text()
    assert "python3 dev.py test" in ci and "python3 dev.py test" in readme

@pytest.mark.parametrize("nb_path", NBS, ids=lambda p: p.name)
def test_saved_outputs_carry_no_local_paths_or_progress_bars(nb_path):
    "What the docs show from saved outputs: no machine-specific paths (warnings' file names) and no tqdm redraws."
    import json, re
    bad = re.compile(r"/work/|/root/|/home/|site-packages|\d+(\.\d+)?(it/s|s/it)\]")
    hits = [(i, bad.search(json.dumps(o)).group(0)) for i, c in enumerate(json.loads(nb_path.read_text())["cells"])
            for o in c.get("outputs", []) if bad.search(json.dumps(o))]
    assert not hits, f"{nb_path.name}: outputs of cells {hits} (rerun with progress bars off and warnings handled)"

CHAPTERS = sorted(p for p in NBS if p.name[:2] in {f"{i:02d}" for i in range(7)})    # 00_stein … 06_agent
# what a reader of the docs does not have: tracker numbers, internal scripts' items, the project's own notes
UNREADABLE = re.compile(r"\bissues?\s*#?\d+|\bthe [\w-]+ issue\b|\b[\w-]+\.sh item|\bdesign notes\b|\bDESIGN\.md\b|"
                        r"\binternal notes\b", re.IGNORECASE)

def chapter_problems(nb_path):
    "Missing '## Summary' / '## Exercises' headings, and (cell, line) of every citation a reader cannot follow."
    nb = jupytext.read(nb_path)
    heads = {line.strip() for c in nb.cells if c.cell_type == "markdown" for line in c.source.splitlines()}
    missing = [h for h in ("## Summary", "## Exercises") if h not in heads]
    cites = [f"cell {i}: {line.strip()[:120]}" for i, c in enumerate(nb.cells) for line in c.source.splitlines()
             if UNREADABLE.search(line)]
    return missing, cites

@pytest.mark.parametrize("nb_path", CHAPTERS, ids=lambda p: p.name)
def test_chapter_has_summary_exercises_and_no_unreadable_citations(nb_path):
    missing, cites = chapter_problems(nb_path)
    assert not missing, f"{nb_path.name} has no {' or '.join(missing)} section"
    assert not cites, f"{nb_path.name} cites what a reader does not have:\n  " + "\n  ".join(cites)

def test_the_chapter_check_catches_what_it_should(tmp_path):
    "The check itself can fail: a chapter without exercises and with an issue number is caught."
    bad = tmp_path / "00_bad.py"
    bad.write_text("# %% [markdown]\n# # Title\n#\n# ## Summary\n#\n# As fixed in issue 11 (see the design notes).\n")
    missing, cites = chapter_problems(bad)
    assert missing == ["## Exercises"] and len(cites) == 1
    assert not UNREADABLE.search("the issue is that the proof fails") and not UNREADABLE.search("by design")


def headings_in_code(nb):
    "(cell index, line) of every markdown heading (`# ## ...` in a py:percent twin) that sits inside a code cell."
    return [(i, line) for i, c in enumerate(nb.cells) if c.cell_type == "code" for line in c.source.splitlines()
            if re.match(r"# {0,1}#{1,4} \S", line)]

@pytest.mark.parametrize("nb_path", NBS, ids=lambda p: p.name)
def test_no_section_heading_hides_in_a_code_cell(nb_path):
    "A heading left in a code cell renders as a code comment: the docs lose the section and its contents entry."
    bad = headings_in_code(jupytext.read(nb_path))
    assert not bad, (f"{nb_path.name}: headings inside code cells (start a `# %% [markdown]` cell before them): "
                     + "; ".join(f"cell {i}: {line[:60]}" for i, line in bad))

def test_the_heading_check_catches_what_it_should(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("# %%\nimport os\n\n# ## A section\n#\n# text\n\n# %% [markdown]\n# ## Fine\n\n"
                   "# %%\nx = 1  # ## not a heading\n")
    assert [line for _, line in headings_in_code(jupytext.read(bad, fmt="py:percent"))] == ["# ## A section"]


def test_runs_with_a_dirty_commit_were_made_by_that_commits_ksrl():
    "A run recording '<commit>+dirty' with code_differs_from_head false ran the commit's own ksrl/*.py: its code_hash says so."
    import hashlib, json, subprocess, tarfile, io
    root = Path(__file__).resolve().parents[1]
    files = subprocess.run(["git", "ls-files", "results/**/config.json"], cwd=root, capture_output=True, text=True).stdout.split()
    seen = {}
    checked = 0
    for f in files:
        m = json.loads((root / f).read_text())
        if not (m.get("commit", "").endswith("+dirty") and "code_hash" in m): continue
        assert m["code_differs_from_head"] is False, f
        c = m["commit"].split("+")[0]
        if c not in seen:
            r = subprocess.run(["git", "archive", c, "ksrl"], cwd=root, capture_output=True)
            if r.returncode: pytest.skip(f"commit {c} is not in this clone's history")
            tar = tarfile.open(fileobj=io.BytesIO(r.stdout))
            mods = sorted((m_ for m_ in tar.getmembers() if m_.name.count("/") == 1 and m_.name.endswith(".py")), key=lambda x: x.name.split("/")[1])
            h = hashlib.sha256()
            for mod in mods: h.update(mod.name.split("/")[1].encode() + b"\0" + tar.extractfile(mod).read() + b"\0")
            seen[c] = h.hexdigest()[:16]
        assert seen[c] == m["code_hash"], f"{f}: ran code that is not {c}'s ksrl/"
        checked += 1
    assert checked >= 19


def test_the_readme_claims_table_is_what_the_committed_runs_give():
    "nbs/index.py (the README's source) carries the claims table tools/claims_table.py draws from results/claims/."
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "claims_table.py"), "--check"], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_the_readme_says_how_large_results_is_and_it_stays_small():
    "The README's 'results/ holds about X MB' is within 25% of the tracked files' size, and results/ stays under 50 MB."
    files = subprocess.run(["git", "ls-files", "-z", "results"], cwd=ROOT, capture_output=True, text=True).stdout.split("\0")
    size = sum((ROOT / f).stat().st_size for f in files if f and (ROOT / f).exists()) / 1e6
    m = re.search(r"`results/` holds about ([\d.]+) MB", (ROOT / "nbs" / "index.py").read_text())
    assert m, "nbs/index.py no longer says how large results/ is"
    assert abs(float(m.group(1)) - size) <= 0.25 * size, f"the README says {m.group(1)} MB, results/ is {size:.1f} MB"
    assert size < 50, f"results/ is {size:.1f} MB"
