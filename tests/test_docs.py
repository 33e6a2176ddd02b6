"""The documentation site: built from the notebooks (`tools/build_docs.py`), its links checked, then opened in
headless Chromium (Debian's `chromium`, driven over the DevTools protocol) to see that every page loads without
console errors, that maths and figures render, and that search works served and from disk (file://).
Screenshots go to artifacts/docs/."""
import base64, functools, html, html.parser, http.server, json, os, re, shutil, socketserver, subprocess, sys, tempfile
import threading, time
from pathlib import Path
from urllib.parse import urlsplit, unquote
import pytest
from nbdev.config import nbpath2html

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import build_docs  # noqa: E402

ARTIFACTS = ROOT / "artifacts" / "docs"
NOTEBOOKS = build_docs.discover()

# --------------------------------------------------------------------------------------------- the build
@pytest.fixture(scope="session")
def site(tmp_path_factory):
    "A fresh build of the site into a temporary folder (never the shared docs/)."
    out = tmp_path_factory.mktemp("site")
    t0 = time.time()
    r = subprocess.run([sys.executable, str(ROOT / "tools" / "build_docs.py"), "--out", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, f"docs build failed:\n{r.stdout[-4000:]}\n{r.stderr[-4000:]}"
    print(f"docs build: {time.time() - t0:.1f} s")
    return out

@pytest.fixture(scope="session")
def manifest(site): return json.loads((site / "ksrl-docs.json").read_text())

def expected_pages():
    "(notebook, page stem) for every notebook, named as nbdev names its page."
    import nbformat
    res = []
    for p in NOTEBOOKS:
        nb = nbformat.read(p, as_version=4)
        title = next((c.source.strip().splitlines()[0] for c in nb.cells if c.cell_type == "markdown" and c.source.strip()), "")
        res.append((p, nbpath2html(p).stem, title.lstrip("# ").strip()))
    return res

def figures_in(nb_path):
    "How many image outputs the saved notebook has (cells not hidden)."
    nb = json.loads(nb_path.read_text())
    return sum(1 for c in nb["cells"] if c["cell_type"] == "code" and not re.match(r"\s*#\|\s*hide", "".join(c["source"]))
               for o in c.get("outputs", []) if any(k.startswith("image/") for k in o.get("data", {})))

def test_a_page_for_every_notebook_in_map_order(site, manifest):
    pages = manifest["pages"]
    for nb, stem, title in expected_pages():
        assert stem in pages and pages[stem]["notebook"] == nb.name, f"no page for {nb.name} (expected {stem}.html)"
        text = (site / f"{stem}.html").read_text()
        h1 = re.search(r"<h1[^>]*>(.*?)</h1>", text, re.S)
        assert h1 and title and html.unescape(re.sub(r"<[^>]+>", "", h1.group(1))).replace("¶", "").strip() == title, \
            f"{stem}.html: first heading is not the notebook's title {title!r}"
        assert re.search(r"<title>[^<]*" + re.escape(html.escape(title, quote=False)), text), f"{stem}.html: <title>"
    # navigation: every page in the sidebar of the home page, in file-name order, the cite page last
    home = (site / "index.html").read_text()
    hrefs = [h for h in re.findall(r'<a href="([^"#]+)" class="md-nav__link', home) if h.endswith(".html")]
    order = list(dict.fromkeys(h if h != "./" else "index.html" for h in hrefs))
    want = [f"{s}.html" for _, s, _ in expected_pages()] + ["cite.html"]
    assert [h for h in order if h in want] == want, f"navigation order {order} != {want}"
    assert (site / "cite.html").exists()

def test_every_doc_link_has_a_target(manifest):
    "The build reports no nbdev doc link without a target (a public name mentioned in prose but never documented)."
    assert not [w for w in manifest["warnings"] if "no target" in w], manifest["warnings"]

def test_search_index_covers_every_page(site, manifest):
    idx = json.loads((site / "search" / "search_index.json").read_text())
    locs = {d["location"].split("#")[0] for d in idx["docs"]}
    for stem in manifest["pages"]:
        assert f"{stem}.html" in locs or (stem == "index" and "" in locs), f"{stem}.html is not in the search index"

class _Refs(html.parser.HTMLParser):
    "Every href/src of a page, and every id it defines."
    def __init__(self):
        super().__init__(); self.refs, self.ids = [], set()
    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a: self.ids.add(a["id"])
        if tag == "a" and "name" in a: self.ids.add(a["name"])
        for k in ("href", "src"):
            if a.get(k) is not None: self.refs.append((tag, k, a[k]))

@functools.cache
def _parse(path: Path):
    p = _Refs(); p.feed(path.read_text(errors="replace")); return p

def broken_links(site: Path) -> list[str]:
    "Internal href/src that do not resolve to a file of the site, #anchors without their id, images that are not images."
    broken = []
    # 404.html is MkDocs' not-found page: it uses site-absolute URLs (/ksrl/...) meant for the published host.
    for page in sorted(p for p in site.rglob("*.html") if p.name != "404.html" and "assets" not in p.relative_to(site).parts):
        for tag, attr, ref in _parse(page).refs:
            u = urlsplit(ref)
            if u.scheme or ref.startswith(("//", "mailto:", "data:", "javascript:")): continue
            target = page if not u.path else (page.parent / unquote(u.path)).resolve()
            if target.is_dir(): target = target / "index.html"
            rel = page.relative_to(site)
            if not target.exists(): broken.append(f"{rel}: <{tag} {attr}={ref!r}> -> missing file"); continue
            if u.fragment and target.suffix == ".html" and unquote(u.fragment) not in _parse(target).ids:
                broken.append(f"{rel}: <{tag} {attr}={ref!r}> -> no id {u.fragment!r} in {target.name}")
            if tag == "img":
                head = target.read_bytes()[:512]
                if not (head.startswith((b"\x89PNG", b"\xff\xd8", b"GIF8")) or b"<svg" in head):
                    broken.append(f"{rel}: <img src={ref!r}> is not an image")
    return broken

def test_no_broken_links_or_missing_images(site):
    "Every internal href/src of the built site resolves (files, #anchors); every image exists and is an image."
    assert len(list(site.glob("*.html"))) >= len(NOTEBOOKS) + 1
    broken = broken_links(site)
    assert not broken, "broken links / missing images:\n  " + "\n  ".join(broken[:40])

def test_link_checker_catches_broken_links(tmp_path):
    "The checker fails on a missing page, a missing anchor, a missing image and a non-image (so a pass means something)."
    (tmp_path / "a.html").write_text('<a href="b.html#y">ok</a> <a href="b.html#x">bad anchor</a> <a href="c.html">missing</a>'
                                     '<img src="fig.png"> <img src="b.html"> <a href="https://arxiv.org/abs/2206.01162">ext</a>')
    (tmp_path / "b.html").write_text('<h2 id="y">y</h2>')
    _parse.cache_clear()
    found = broken_links(tmp_path)
    assert len(found) == 4 and all(any(k in f for f in found) for k in ("no id 'x'", "c.html", "fig.png", "not an image")), found

def test_no_asset_from_off_the_site(site):
    "No CDN: no script, style sheet, image or frame is loaded from another host (links to papers are fine)."
    assert build_docs.offsite_assets(site) == []
    bad = [f"{p.name}: {m}" for p in site.rglob("*.html") for m in
           re.findall(r"<(?:script|link|img)[^>]+(?:src|href)=[\"']https?://[^\"']+", p.read_text())
           if "canonical" not in m]
    assert not bad, bad[:10]
    assert (site / "assets" / "mathjax" / "tex-chtml.js").stat().st_size > 500_000, "MathJax is not bundled"

def test_offsite_asset_check_catches_a_cdn(tmp_path):
    (tmp_path / "a.html").write_text('<link rel="canonical" href="https://ksrl-dev.github.io/ksrl/a.html">'
                                     '<a href="https://arxiv.org/abs/2206.01162">paper</a><script src="js/local.js"></script>')
    assert build_docs.offsite_assets(tmp_path) == []
    (tmp_path / "b.html").write_text('<script src="https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js"></script>'
                                     '<link rel="stylesheet" href="//fonts.googleapis.com/css?family=Roboto">')
    assert len(build_docs.offsite_assets(tmp_path)) == 2

def _prose(text: str) -> str:
    "A page's HTML without code, preformatted text and script/style: what a reader sees as prose."
    text = re.sub(r"<(script|style|pre|code|textarea)\b.*?</\1>", " ", text, flags=re.S | re.I)
    return re.sub(r"<[^>]+>", " ", text)

def test_maths_marked_up_for_mathjax(site, manifest):
    "Pages with maths carry it in arithmatex elements; no raw `$$` is left in the prose."
    for stem in manifest["pages"]:
        text = (site / f"{stem}.html").read_text()
        assert "$$" not in _prose(text), f"{stem}.html: raw $$ in the page"
    assert (site / "stein.html").read_text().count('class="arithmatex"') > 20

def _stray_dollars(page_html: str) -> list:
    "Places where a `$` is left in the prose once code and the maths MathJax will typeset are taken out (a maths markup slip)."
    text = re.sub(r'<(span|div) class="arithmatex">.*?</\1>', " ", page_html, flags=re.S)
    text = html.unescape(_prose(text))
    return [text[max(0, m.start() - 40):m.start() + 40] for m in re.finditer(r"\$", text)]

def test_no_stray_dollar_in_rendered_prose(site, manifest):
    "Display maths inside a list item once rendered as raw `$ ... $`; every page must be free of that."
    for stem in manifest["pages"]:
        stray = _stray_dollars((site / f"{stem}.html").read_text())
        assert not stray, f"{stem}.html: stray $ in the prose: {stray[:3]}"

def test_stray_dollar_check_catches_a_slip():
    assert _stray_dollars('<p>a list item with $ <span class="arithmatex">\\(x\\)</span> $ left raw</p>')
    assert not _stray_dollars('<p>fine <span class="arithmatex">\\(x\\)</span> and <code>$HOME</code></p>')

def _page_text(site, stem):
    "A page's visible text (tags removed, entities decoded, whitespace collapsed): code, outputs and prose."
    text = (site / f"{stem}.html").read_text()
    text = re.sub(r"<(script|style)\b.*?</\1>", " ", text, flags=re.S | re.I)
    return re.sub(r"\s+", " ", html.unescape(re.sub(r"<[^>]+>", "", text)))

def _code_cells(nb_path):
    "(directives, source without them, outputs) of each code cell of a saved notebook."
    nb = json.loads(nb_path.read_text())
    for c in nb["cells"]:
        if c["cell_type"] == "code":
            opts, code = build_docs.directives("".join(c["source"]))
            yield opts, code, c.get("outputs", [])

def test_code_and_outputs_as_saved_and_hidden_cells_hidden(site):
    "Each shown code cell's source and saved text output is on its page; `#| hide` and export cells are not."
    for nb, stem, _ in expected_pages():
        page, shown, hidden = _page_text(site, stem), 0, 0
        for opts, code, outs in _code_cells(nb):
            line = next((l.strip() for l in code.splitlines() if l.strip() and not l.strip().startswith("#")), "")
            if not line or len(line) < 12: continue
            line = re.sub(r"\s+", " ", line)
            if opts.keys() & {"hide", "export", "exporti", "default_exp"} or build_docs.false(opts.get("include", True)):
                if not _appears_elsewhere(nb, line):
                    assert line not in page, f"{stem}.html shows the hidden cell {line!r}"
                    hidden += 1
                continue
            if build_docs.false(opts.get("echo", True)) or re.match(r"show_doc\(", line): continue  # nbdev shows only the entry
            assert line in page, f"{stem}.html lacks the code {line!r} of {nb.name}"
            shown += 1
            streams = {}
            for o in outs:
                if o.get("output_type") == "stream": streams[o["name"]] = streams.get(o["name"], "") + "".join(o["text"])
            for text in streams.values():   # tqdm redraws (\r) collapse to the last state, as a reader saw it
                first = next((l.strip() for l in build_docs.clean_stream(text).splitlines() if l.strip()), "")
                if first and not build_docs.false(opts.get("output", True)):
                    assert re.sub(r"\s+", " ", first) in page, f"{stem}.html lacks the output {first!r} of {nb.name}"
        assert shown or stem == "index", f"{stem}.html shows no code cell of {nb.name}"

def _appears_elsewhere(nb_path, line):
    "Whether `line` is also in a markdown cell or a cell that is shown (then its presence proves nothing)."
    nb = json.loads(nb_path.read_text())
    for c in nb["cells"]:
        src = "".join(c["source"])
        opts, _ = build_docs.directives(src) if c["cell_type"] == "code" else ({}, src)
        if line in src and not (opts.keys() & {"hide", "export", "exporti", "default_exp"}): return True
    return False

def test_markdown_conversion_units():
    "The small conversions the generator makes from Quarto-flavoured Markdown."
    md = build_docs.isolate_display_math("gives\n$$a+b$$\nwhere $x$ is")
    assert md == "gives\n\n$$a+b$$\n\nwhere $x$ is", md
    assert build_docs.isolate_display_math("```\ntext\n$$x$$\n```\n").count("\n\n") == 0
    ad = build_docs.quarto_divs('::: {.callout-warning title="Careful"}\nBody $x$\n:::')
    assert '!!! warning "Careful"' in ad and "    Body $x$" in ad
    assert build_docs.directives("#| echo: false\n#| output: asis\nshow_doc(f)") == ({"echo": "false", "output": "asis"}, "show_doc(f)")
    assert build_docs.pandoc_slug("RadialKernel.pair") == "radialkernel.pair"
    assert build_docs.pandoc_slug("The Stein kernel") == "the-stein-kernel"
    assert build_docs.pandoc_slug("stein_kernel") == "stein_kernel"
    assert build_docs.clean_stream("10%|#  \r100%|###\n\x1b[31mred\x1b[0m") == "100%|###\nred"
    s = build_docs.Site("https://ksrl-dev.github.io/ksrl/")
    s.pages = {"stein": dict(md="# The Stein kernel\n\n### IMQ\n"), "index": dict(md="# ksrl\n")}; s.by_nb = {"00_stein.ipynb": "stein"}
    out = s.rewrite_links("[`IMQ`](https://ksrl-dev.github.io/ksrl/stein.html#imq) [`x`](https://ksrl-dev.github.io/ksrl/stein.html#nope) "
                          "[nb](00_stein.ipynb#imq)", "index")
    assert out == "[`IMQ`](stein.md#imq) `x` [nb](stein.md#imq)", out
    assert len(s.warnings) == 1 and "#nope" in s.warnings[0]                 # a public name with no target is reported
    out = s.rewrite_links("[`_raster`](https://ksrl-dev.github.io/ksrl/stein.html#_raster) "
                          "[`A._b`](https://ksrl-dev.github.io/ksrl/stein.html#a._b)", "index")
    assert out == "`_raster` `A._b`" and len(s.warnings) == 1, (out, s.warnings)  # private ones: plain code, no warning
    assert s.rewrite_links("see `00_stein` and `01_core`; [`00_stein`](x.md)", "index") == \
        "see [`00_stein`](stein.md) and `01_core`; [`00_stein`](x.md)"

PNG_1x1 = ("iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mNkYPhfDwAChwGA60e6kgAAAABJRU5ErkJggg==")

def test_notebook_to_markdown_honours_cell_options(tmp_path):
    "Frontmatter -> H1 + lead; echo/output/include/code-fold; stream, error, markdown, HTML and PNG outputs."
    def code(src, *outs): return dict(cell_type="code", source=src, outputs=list(outs), metadata={})
    nb = dict(cells=[
        dict(cell_type="raw", source="---\ntitle: Demo page\ndescription: 'About $x$'\noutput-file: demo.html\n---\n", metadata={}),
        dict(cell_type="markdown", source="<!-- WARNING: THIS FILE WAS AUTOGENERATED! DO NOT EDIT! -->", metadata={}),
        dict(cell_type="markdown", source="## Part one\n\nText then\n$$a=b$$\nmore.", metadata={}),
        code("print('visible')", dict(output_type="stream", name="stdout", text="hello\n")),
        code("#| echo: false\nsecret_source = 1", dict(output_type="stream", name="stdout", text="only output\n")),
        code("#| output: false\nshown_source = 2", dict(output_type="stream", name="stdout", text="hidden output\n")),
        code("#| include: false\nnot_at_all = 3", dict(output_type="stream", name="stdout", text="nothing\n")),
        code("#| code-fold: true\nfolded = 4"),
        code("#| echo: false\n#| output: asis\nshow_doc(f)", dict(output_type="display_data", data={"text/markdown": "### f\n\n*Doc.*"}, metadata={})),
        code("plot()", dict(output_type="display_data", data={"image/png": PNG_1x1, "text/plain": "<Figure>"}, metadata={})),
        code("df", dict(output_type="execute_result", data={"text/html": "<table><tr><td>1</td></tr></table>"}, metadata={}, execution_count=1)),
        code("1/0", dict(output_type="error", ename="ZeroDivisionError", evalue="division by zero", traceback=["\x1b[31mZeroDivisionError\x1b[0m: division by zero"])),
    ], metadata={}, nbformat=4, nbformat_minor=5)
    md, fm = build_docs.notebook_md(nb, "demo", tmp_path, tmp_path)
    assert fm["title"] == "Demo page" and "# Demo page\n" in md and "About $x$\n{ .ksrl-lead }" in md
    assert "Text then\n\n$$a=b$$\n\nmore." in md
    assert "print('visible')" in md and "hello" in md
    assert "secret_source" not in md and "only output" in md
    assert "shown_source" in md and "hidden output" not in md
    assert "not_at_all" not in md and "nothing" not in md
    assert '??? abstract "Code"' in md and "    folded = 4" in md
    assert "show_doc(f)" not in md and "### f" in md
    assert "![figure from cell 9](demo_files/cell9_out0.png)" in md and (tmp_path / "demo_files" / "cell9_out0.png").read_bytes()[:4] == b"\x89PNG"
    assert "<table><tr><td>1</td></tr></table>" in md
    assert "ZeroDivisionError: division by zero" in md and "\x1b" not in md
    assert "AUTOGENERATED" not in md

# --------------------------------------------------------------------------------------------- safe tar extraction
def _tar(path, members):
    "A tar at `path` holding `members`: (name, kind, payload[, mode]) with kind file/dir/sym/hard/fifo/chr."
    import io, tarfile
    with tarfile.open(path, "w") as tf:
        for name, kind, payload, *mode in members:
            ti = tarfile.TarInfo(name); ti.mode = mode[0] if mode else 0o644
            if kind == "file":
                data = payload.encode(); ti.size = len(data); tf.addfile(ti, io.BytesIO(data)); continue
            ti.type = dict(dir=tarfile.DIRTYPE, sym=tarfile.SYMTYPE, hard=tarfile.LNKTYPE, fifo=tarfile.FIFOTYPE,
                           chr=tarfile.CHRTYPE)[kind]
            if kind in ("sym", "hard"): ti.linkname = payload
            tf.addfile(ti)
    return path

GOOD_TAR = [("pkg", "dir", None, 0o777), ("pkg/a.txt", "file", "hello", 0o4777), ("pkg/sub", "dir", None),
            ("pkg/sub/b.txt", "file", "world"), ("pkg/link", "sym", "a.txt"), ("pkg/sub/up", "sym", "../a.txt"),
            ("pkg/hard", "hard", "pkg/a.txt")]
BAD_TARS = {"absolute name": [("{abs}", "file", "x")], "dot-dot name": [("pkg/../../evil.txt", "file", "x")],
            "symlink out": [("pkg", "dir", None), ("pkg/l", "sym", "../../evil.txt")],
            "absolute symlink": [("l", "sym", "/etc/passwd")], "hard link out": [("h", "hard", "../evil.txt")],
            "through an earlier symlink": [("l", "sym", "."), ("l/../evil.txt", "file", "x")],
            "fifo": [("f", "fifo", None)], "device": [("d", "chr", None)]}

def _extract_paths():
    "(label, use the data filter?) for every extraction path this Python has: the fallback always."
    return [("fallback", False)] + ([("data filter", True)] if build_docs.HAS_DATA_FILTER else [])

@pytest.mark.parametrize("label,use_filter", _extract_paths(), ids=[l for l, _ in _extract_paths()])
def test_safe_extract(tmp_path, monkeypatch, label, use_filter):
    "Python < 3.11.4 has no tarfile filters: the fallback must extract a good archive and refuse what 'data' refuses."
    import tarfile
    monkeypatch.setattr(build_docs, "HAS_DATA_FILTER", use_filter)
    with tarfile.open(_tar(tmp_path / "good.tar", GOOD_TAR)) as tf: build_docs.safe_extract(tf, tmp_path / "out")
    out = tmp_path / "out" / "pkg"
    assert (out / "a.txt").read_text() == "hello" and (out / "sub" / "b.txt").read_text() == "world"
    assert (out / "link").is_symlink() and (out / "link").read_text() == "hello" and (out / "sub" / "up").read_text() == "hello"
    assert (out / "hard").read_text() == "hello" and not (out / "hard").is_symlink()
    assert not (out / "a.txt").stat().st_mode & 0o7022, oct((out / "a.txt").stat().st_mode)   # no set-uid, no g/o write
    for what, members in BAD_TARS.items():
        members = [(m[0].replace("{abs}", str(tmp_path / "evil.txt")),) + m[1:] for m in members]
        dest = tmp_path / what.replace(" ", "-") / "out"
        with tarfile.open(_tar(tmp_path / f"{what}.tar", members)) as tf:
            if what == "absolute name":   # the leading '/' is stripped: /.../evil.txt lands inside dest
                build_docs.safe_extract(tf, dest); assert (dest / str(tmp_path / "evil.txt").lstrip("/")).read_text() == "x"
            else:
                with pytest.raises(tarfile.TarError): build_docs.safe_extract(tf, dest)
        assert not (tmp_path / "evil.txt").exists() and not (dest.parent / "evil.txt").exists(), what

def test_safe_extract_on_debians_python(tmp_path):
    "The same on Debian's /usr/bin/python3 for real (3.11.2: no tarfile.data_filter, so the fallback runs unpatched)."
    py = Path("/usr/bin/python3")
    if not py.exists(): pytest.skip("no /usr/bin/python3")
    code = ("import sys, tarfile; sys.path.insert(0, sys.argv[1]); import build_docs; "
            "print(build_docs.HAS_DATA_FILTER); build_docs.safe_extract(tarfile.open(sys.argv[2]), sys.argv[3]); "
            "bad = tarfile.open(sys.argv[4])\n"
            "try: build_docs.safe_extract(bad, sys.argv[3]); print('extracted')\n"
            "except tarfile.TarError as e: print('refused', type(e).__name__)")
    good, bad = _tar(tmp_path / "good.tar", GOOD_TAR), _tar(tmp_path / "bad.tar", BAD_TARS["symlink out"])
    r = subprocess.run([str(py), "-c", code, str(ROOT / "tools"), str(good), str(tmp_path / "out"), str(bad)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    has_filter, verdict = r.stdout.split("\n")[:2]
    assert verdict == ("refused FilterError" if has_filter == "True" else "refused UnsafeTarMember"), r.stdout
    assert (tmp_path / "out" / "pkg" / "sub" / "up").read_text() == "hello"

def test_hostless_source_links_are_dropped():
    "Without [project.urls] nbdev's show_doc links `[source]` to a bare /blob/... path: the pages drop it, keep real ones."
    s = build_docs.Site("//")   # doc_host '' + doc_baseurl '/' + '/', as build() gets it without [project.urls]
    s.pages = {"stein": dict(md="# The Stein kernel\n\n### IMQ\n"), "index": dict(md="# ksrl\n")}; s.by_nb = {"00_stein.ipynb": "stein"}
    md = ('---\n\n[source](/blob/main/ksrl/stein.py#L63){target="_blank" style="float:right; font-size:smaller"}\n\n### IMQ\n\n'
          'see [`IMQ`](/stein.html#imq); [source](https://example.org/blob/main/x.py#L1){target="_blank"}\n')
    assert s.rewrite_links(md, "index") == ('---\n\n\n### IMQ\n\nsee [`IMQ`](stein.md#imq); '
                                            '[source](https://example.org/blob/main/x.py#L1){target="_blank"}\n')

# --------------------------------------------------------------------------------------------- the browser
def chromium_path():
    "Debian's chromium (or the browser named by $CHROMIUM, which then is the only candidate)."
    cands = [os.environ["CHROMIUM"]] if os.environ.get("CHROMIUM") else \
        ["/usr/bin/chromium", shutil.which("chromium"), shutil.which("chromium-browser")]
    return next((c for c in cands if c and Path(c).exists()), None)

class CDP:
    "A minimal Chrome DevTools Protocol client over one page target's websocket."
    def __init__(self, ws_url):
        import websocket
        self.ws = websocket.create_connection(ws_url, timeout=60, suppress_origin=True)
        self.n, self.events = 0, []
    def send(self, method, timeout=60, **params):
        self.n += 1; mid = self.n
        self.ws.send(json.dumps(dict(id=mid, method=method, params=params)))
        end = time.time() + timeout
        while time.time() < end:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == mid:
                if "error" in msg: raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})
            if "method" in msg: self.events.append(msg)
        raise TimeoutError(method)
    def wait_event(self, name, timeout=60):
        end = time.time() + timeout
        while time.time() < end:
            if any(e["method"] == name for e in self.events): return
            self.ws.settimeout(max(0.1, end - time.time()))
            msg = json.loads(self.ws.recv())
            if "method" in msg: self.events.append(msg)
        raise TimeoutError(name)
    def js(self, expr, timeout=60):
        r = self.send("Runtime.evaluate", timeout=timeout, expression=expr, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in r: raise RuntimeError(r["exceptionDetails"])
        return r["result"].get("value")
    def close(self): self.ws.close()

@pytest.fixture(scope="session")
def browser(site):
    "(base URL of the site on a local http.server, DevTools port) with Debian's chromium running headless."
    exe = chromium_path()
    if not exe:
        pytest.skip("chromium not installed: the docs browser test needs Debian's `chromium` package "
                    "(apt-get install chromium; .ci/run installs it)")
    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *a): pass
    handler = functools.partial(Quiet, directory=str(site))
    httpd = socketserver.ThreadingTCPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    profile = Path(tempfile.mkdtemp(prefix="ksrl-chromium-"))
    proc = subprocess.Popen([exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                             "--disable-background-networking", "--disable-component-update", "--disable-sync",
                             "--disable-extensions", "--disable-dev-shm-usage", "--hide-scrollbars",
                             "--remote-debugging-port=0", "--remote-allow-origins=*", f"--user-data-dir={profile}",
                             "--window-size=1280,900", "about:blank"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        port_file, end = profile / "DevToolsActivePort", time.time() + 60
        while not (port_file.exists() and port_file.read_text().strip()) and time.time() < end:
            assert proc.poll() is None, "chromium exited at start"
            time.sleep(0.1)
        port = int(port_file.read_text().split()[0])
        yield f"http://127.0.0.1:{httpd.server_address[1]}", port
    finally:
        proc.terminate()
        try: proc.wait(10)
        except subprocess.TimeoutExpired: proc.kill()
        httpd.shutdown(); httpd.server_close()
        shutil.rmtree(profile, ignore_errors=True)

def open_page(port, url):
    "A new tab showing `url`, loaded, with console/exception/log events recorded from before the navigation."
    import urllib.request
    req = urllib.request.Request(f"http://127.0.0.1:{port}/json/new?about:blank", method="PUT")
    tab = json.loads(urllib.request.urlopen(req, timeout=30).read())
    c = CDP(tab["webSocketDebuggerUrl"]); c.tab = tab["id"]
    for d in ("Runtime.enable", "Log.enable", "Page.enable"): c.send(d)
    c.send("Emulation.setDeviceMetricsOverride", width=1280, height=900, deviceScaleFactor=1, mobile=False)
    c.send("Page.navigate", url=url)
    c.wait_event("Page.loadEventFired")
    return c

def close_page(port, c):
    import urllib.request
    c.close()
    urllib.request.urlopen(f"http://127.0.0.1:{port}/json/close/{c.tab}", timeout=30).read()

def console_errors(c):
    errs = []
    for e in c.events:
        m, p = e["method"], e.get("params", {})
        if m == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
            errs.append("console.error: " + " ".join(str(a.get("value", a.get("description", ""))) for a in p.get("args", [])))
        elif m == "Runtime.exceptionThrown":
            d = p.get("exceptionDetails", {})
            errs.append("exception: " + str(d.get("exception", {}).get("description") or d.get("text")))
        elif m == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
            errs.append(f"log: {p['entry'].get('text')} {p['entry'].get('url', '')}")
    return errs

PAGE_STATE = r"""(async () => {
  const until = Date.now() + 40000;
  const hasMath = document.querySelector('.arithmatex') !== null;
  while (hasMath && document.documentElement.getAttribute('data-mathjax') !== 'done' && Date.now() < until)
    await new Promise(r => setTimeout(r, 100));
  await document.fonts.ready;
  const imgs = [...document.querySelectorAll('article img')];
  await Promise.all(imgs.map(i => i.complete ? null : new Promise(r => { i.onload = i.onerror = r; })));
  const prose = document.body.cloneNode(true);
  prose.querySelectorAll('pre, code, script, style, textarea').forEach(n => n.remove());
  const h1 = document.querySelector('article h1');
  return {
    title: document.title,
    h1: h1 ? h1.textContent.replace('¶', '').trim() : null,
    mathjax: document.documentElement.getAttribute('data-mathjax'),
    arithmatex: document.querySelectorAll('.arithmatex').length,
    mjx: document.querySelectorAll('mjx-container').length,
    mjx_errors: [...document.querySelectorAll('mjx-merror, [data-mjx-error]')].map(e => e.getAttribute('data-mjx-error') || e.textContent).slice(0, 5),
    raw_dollars: prose.textContent.includes('$$'),
    raw_tex: (prose.textContent.match(/\\\(|\\\[|\\begin\{/g) || []).length,
    figures: imgs.filter(i => i.naturalWidth > 0 && i.closest('.ksrl-figure')).length,
    broken_images: imgs.filter(i => !(i.naturalWidth > 0)).map(i => i.getAttribute('src')),
    // at 1280 px nothing may be cut off: the page does not scroll sideways, signatures and tables fit their column, and a
    // display equation wider than its column scrolls (overflow-x auto) instead of being clipped
    page_overflow: document.documentElement.scrollWidth - document.documentElement.clientWidth,
    cut_off: [...document.querySelectorAll('article .ksrl-output-md pre, article table, article mjx-container[display="true"]')]
      .filter(e => e.scrollWidth > e.clientWidth + 1 &&
                   (e.tagName !== 'MJX-CONTAINER' || !['auto', 'scroll'].includes(getComputedStyle(e).overflowX)))
      .map(e => e.tagName.toLowerCase() + ': ' + e.textContent.trim().slice(0, 60)),
    wide_maths: [...document.querySelectorAll('article mjx-container[display="true"]')]
      .filter(e => e.scrollWidth > e.clientWidth + 1).map(e => e.textContent.trim().slice(0, 60)),
    nav_links: document.querySelectorAll('.md-nav--primary a.md-nav__link').length,
    search: document.querySelector('input.md-search__input') !== null,
  };
})()"""

def shoot(c, path: Path, scroll_to: str | None = None, height=1400):
    "A PNG screenshot of the page (optionally scrolled so that the element matching `scroll_to` is in view)."
    path.parent.mkdir(parents=True, exist_ok=True)
    y = 0
    if scroll_to:
        y = c.js(f"(() => {{ const e = document.querySelector({json.dumps(scroll_to)}); "
                 f"return e ? Math.max(0, e.getBoundingClientRect().top + window.scrollY - 120) : 0; }})()") or 0
    shot = c.send("Page.captureScreenshot", format="png", captureBeyondViewport=True,
                  clip=dict(x=0, y=y, width=1280, height=height, scale=1))
    path.write_bytes(base64.b64decode(shot["data"]))
    return path

PAGES = [(nb, stem, title) for nb, stem, title in expected_pages()] + [(None, "cite", "How to cite / paper")]

@pytest.mark.parametrize("nb,stem,title", PAGES, ids=[s for _, s, _ in PAGES])
def test_page_in_chromium(browser, nb, stem, title):
    "Loads without console errors; title and first heading; maths typeset (no MathJax errors, no raw $$); figures shown."
    base, port = browser
    c = open_page(port, f"{base}/{stem}.html")
    try:
        st = c.js(PAGE_STATE, timeout=90)
        if stem == "index": shoot(c, ARTIFACTS / "index.png")
        if stem == "stein":
            shoot(c, ARTIFACTS / "stein.png")
            shoot(c, ARTIFACTS / "stein-figure.png", scroll_to=".ksrl-figure img", height=900)
        if stem == "cite": shoot(c, ARTIFACTS / "cite.png", scroll_to="#errata", height=900)
        time.sleep(0.3)  # let late console messages (e.g. the search worker) arrive
        c.js("1")
        errors = console_errors(c)
    finally:
        close_page(port, c)
    assert not errors, f"{stem}.html: console errors: {errors}"
    assert st["h1"], f"{stem}.html has no first heading"
    assert st["h1"] == title, f"{stem}.html: first heading {st['h1']!r} != {title!r}"
    assert st["title"].startswith(title), f"{stem}.html: title {st['title']!r}"
    assert "ksrl" in st["title"], f"{stem}.html: title {st['title']!r} does not name the site"
    assert st["nav_links"] >= len(NOTEBOOKS) and st["search"], f"{stem}.html: navigation or search box missing"
    assert not st["raw_dollars"], f"{stem}.html: raw $$ left in the rendered page"
    assert not st["raw_tex"], f"{stem}.html: {st['raw_tex']} pieces of untypeset TeX (\\( \\[ \\begin) left in the page"
    assert not st["broken_images"], f"{stem}.html: images that did not load: {st['broken_images']}"
    assert st["page_overflow"] <= 0 and not st["cut_off"], f"{stem}.html at 1280 px: page {st['page_overflow']} px too wide; cut off: {st['cut_off']}"
    assert not st["wide_maths"], f"{stem}.html at 1280 px: display maths wider than the column (split it into lines): {st['wide_maths']}"
    if st["arithmatex"]:
        assert st["mathjax"] == "done", f"{stem}.html: MathJax did not finish"
        assert st["mjx"] >= st["arithmatex"], f"{stem}.html: {st['arithmatex']} maths, only {st['mjx']} typeset"
        assert not st["mjx_errors"], f"{stem}.html: MathJax errors {st['mjx_errors']}"
    if nb is not None and figures_in(nb):
        assert st["figures"] >= 1, f"{stem}.html: the notebook has {figures_in(nb)} figures, none shown"
    if stem == "stein":
        assert st["mjx"] > 20 and st["figures"] >= 1

# --------------------------------------------------------------------------------------------- nbdev's Quarto config
def test_nbdev_quarto_config_is_valid():
    "Where Quarto exists `nbdev-docs` builds the same site: its config parses, is current, and its sidebar lists the notebooks."
    import contextlib, io, yaml
    from nbdev.config import get_config
    from nbdev.quarto import _nbdev_yml, nbdev_sidebar, _def_file_re
    nbs = ROOT / "nbs"
    q = yaml.safe_load((nbs / "_quarto.yml").read_text())
    assert q["project"]["type"] == "website" and "nbdev.yml" in q["metadata-files"]
    assert (nbs / q["format"]["html"]["css"]).exists()
    cwd = os.getcwd(); os.chdir(ROOT)
    try:
        cfg = get_config()
        vals = {k: cfg[k] for k in ["title", "description", "branch", "git_url", "doc_host", "doc_baseurl"]}
        want = _nbdev_yml.format(doc_path=cfg.doc_path.name, **vals)
        assert (nbs / "nbdev.yml").read_text() == want, "nbs/nbdev.yml is stale: nbdev-docs would rewrite it from pyproject.toml"
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf): nbdev_sidebar.__wrapped__(path=str(nbs), printit=True, force=True, file_re=_def_file_re)
    finally: os.chdir(cwd)
    listed = yaml.safe_load(buf.getvalue())["website"]["sidebar"]["contents"]
    assert listed == [p.name for p in NOTEBOOKS], listed

def search_results(c, query: str, wait_s: float = 20) -> list[str]:
    "Type `query` into the page's search box (key events, as a person types) and return the result links' hrefs."
    c.js("document.querySelector('input.md-search__input').focus()")
    c.send("Input.insertText", text=query)
    return c.js("""(async () => {
      const end = Date.now() + %d;""" % (1000 * wait_s) + """
      while (Date.now() < end && !document.querySelector('.md-search-result__item')) await new Promise(r => setTimeout(r, 100));
      await new Promise(r => setTimeout(r, 300));  // let late console messages arrive
      return [...document.querySelectorAll('.md-search-result__item a')].map(a => a.getAttribute('href'));
    })()""", timeout=60)

def test_site_carries_its_search_index_and_worker_shim(site):
    "Search from disk needs the index inlined as a script and iframe-worker's shim on the site, named by every page."
    index_js = (site / "search" / "search_index.js").read_text()
    assert index_js.startswith("var __index = {") and '"location":"stein.html' in index_js.replace(" ", "")
    shim = site / build_docs.SHIM
    assert "IFrameWorker" in shim.read_text() and (shim.parent / "iframe-worker-LICENSE").exists()
    for p in site.glob("*.html"):   # 404.html too, whose links are site-absolute (a server shows it)
        text = p.read_text()
        assert re.search(r'src="/?' + re.escape(build_docs.SHIM) + '"', text), f"{p.name} does not load the local iframe-worker shim"
        assert "unpkg.com" not in text and "ksrl-file-note" not in text, p.name

@pytest.mark.parametrize("page", ["index", "stein"])
def test_search_from_disk_in_chromium(browser, site, page):
    "Opened from disk (file://), typing in the search box lists the matching pages, with no console errors."
    _, port = browser
    c = open_page(port, (site / f"{page}.html").resolve().as_uri())
    try:
        hrefs = search_results(c, "Stein kernel")
        more = c.js("[...document.querySelectorAll('.md-search-result__item a')].length")
        errors = console_errors(c)
    finally:
        close_page(port, c)
    assert not errors, f"{page}.html from disk: console errors {errors}"
    paths = [Path(unquote(urlsplit(h).path)) for h in hrefs]   # file:///.../stein.html?h=stein+kernel#...
    assert site.resolve() / "stein.html" in paths, f"search for 'Stein kernel' from disk found {hrefs[:5]}"
    assert more >= 2 and all(p.is_file() and site.resolve() in p.parents for p in paths), hrefs[:5]

def test_search_from_disk_check_fails_without_the_shim(browser, site, tmp_path):
    "The disk test can fail: the same site with the iframe-worker shim emptied finds nothing from file://."
    _, port = browser
    broken = tmp_path / "site"
    shutil.copytree(site, broken)
    (broken / build_docs.SHIM).write_text("")
    c = open_page(port, (broken / "index.html").resolve().as_uri())
    try: hrefs = search_results(c, "Stein kernel", wait_s=5)
    finally: close_page(port, c)
    assert hrefs == []

def test_search_in_chromium(browser):
    "Served over http, the search (lunr in a web worker) finds the Stein-kernel page from the home page."
    base, port = browser
    c = open_page(port, f"{base}/index.html")
    try:
        hrefs = search_results(c, "Stein kernel")
        errors = console_errors(c)
    finally:
        close_page(port, c)
    assert not errors, errors
    assert any("stein.html" in h for h in hrefs), f"search for 'Stein kernel' found {hrefs[:5]}"

def test_cite_page_links_paper_and_each_erratum_to_its_notebook(site):
    "The cite page links the paper, has both BibTeX entries, and links each erratum to the page of a notebook that exists."
    text, shown = (site / "cite.html").read_text(), _page_text(site, "cite")
    assert 'href="https://arxiv.org/abs/2206.01162"' in text
    assert "@inproceedings{chakraborty2023posterior," in shown and "@software{ksrl," in shown
    assert "Tokekar, Pratap" in shown and "Sadler, Brian" in shown   # the author list of the paper's LaTeX source
    refs = re.findall(r'\{\{\s*ref\s+([\w-]+)', (ROOT / "tools" / "docs" / "cite.md").read_text())
    assert len(refs) >= 5
    for nb in refs:
        if (ROOT / "nbs" / f"{nb}.ipynb").exists():
            stem = nbpath2html(Path(nb + ".ipynb")).stem
            assert re.search(rf'href="{stem}\.html#[\w.-]+"', text), f"cite.html does not link an erratum to {stem}.html"
