"""Build the documentation site into docs/ from the notebooks, offline, without Quarto.

    python3 dev.py docs                      # = .venv/bin/python tools/build_docs.py
    .venv/bin/python tools/build_docs.py --out /tmp/site --keep-src /tmp/site-src

Pipeline (Quarto, which `nbdev-docs` uses, cannot be installed on the development machine):
1. **nbdev's processors.** Every notebook `nbs/*.ipynb` (discovered, ordered by file name, `index` first) goes
   through `nbdev.processors.FilterDefaults` exactly as `nbdev-proc-nbs` runs it (`nbdev.serve_drv.main`):
   frontmatter from the H1 + `>` summary, `#| hide` / export cells removed, `show_doc` entries added and
   rendered, nbdev's doc links. We call the processors directly instead of the `nbdev-proc-nbs` command
   because that command first tries to install Quarto with `sudo curl ...` and writes into the shared
   `_proc/` and `nbs/sidebar.yml`; here each build writes only into its own temporary folder.
2. **Markdown.** Each processed notebook becomes one Markdown page named as nbdev names it (`output-file`,
   e.g. `00_stein.ipynb` -> `stein.html`): markdown cells as written (Quarto `:::` callouts become
   admonitions), code cells as fenced code honouring `echo`/`output`/`include`/`code-fold`, outputs as saved
   (text, markdown such as `show_doc`, HTML, PNG/JPEG/SVG figures written next to the page). Links that
   nbdev points at the published site become relative links; `*.ipynb` links become the page they render to.
3. **MkDocs + Material** (`tools/docs/mkdocs.yml`) renders the pages with navigation (notebook order), search
   and `pymdownx.arithmatex`; maths is typeset in the browser by **MathJax 3**, bundled from the npm registry
   (`npm pack mathjax@3.2.2`, cached in `.venv/share/ksrl-docs/` or `$KSRL_DOCS_CACHE`), never from a CDN.
   Search works opened from disk (`file://`): Material's `offline` plugin inlines the search index as a script, and
   the search worker, which a browser will not start from a `file://` URL, runs through the `iframe-worker` shim,
   bundled from the npm registry the same way (`npm pack iframe-worker@1.0.4`, file `shim/index.js`) and named in
   `extra.polyfills` so that the plugin does not add its CDN copy.
4. Extra pages from `tools/docs/` (the "How to cite / paper" page with the paper's errata, each linking to
   the page and section that shows it), then a check that no built page loads a script, style or image from
   off the site.

nbdev's own Quarto configuration (`nbs/_quarto.yml`, `nbs/nbdev.yml`, `nbs/styles.css`) is kept valid so that
`nbdev-docs` builds the same site where Quarto exists.
"""
from __future__ import annotations
import argparse, base64, copy, html, json, os, re, shutil, subprocess, sys, tarfile, tempfile, time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NBS = ROOT / "nbs"
HERE = ROOT / "tools" / "docs"
MATHJAX_VERSION = "3.2.2"
IFRAME_WORKER_VERSION = "1.0.4"
MATHJAX_CACHE = Path(os.environ.get("KSRL_DOCS_CACHE", ROOT / ".venv" / "share" / "ksrl-docs"))
SHIM = "assets/javascripts/iframe-worker-shim.js"   # where the site carries iframe-worker's shim/index.js

# ---------------------------------------------------------------------------------------------- notebooks
def discover(nbs: Path = NBS) -> list[Path]:
    "The notebooks that make pages: `nbs/*.ipynb` not starting with `_` or `.`, `index` first, then by file name."
    nbs_ = [p for p in nbs.glob("*.ipynb") if not p.name.startswith(("_", "."))]
    return sorted(nbs_, key=lambda p: (p.stem != "index", p.name))

_PROC = """
import os, sys
from pathlib import Path
# nbdev's exec_show_docs runs export cells as Jupyter would; some guard their CLI with
# `if __name__ == "__main__" and "ipykernel" not in sys.modules: main()`, which must not fire here.
import ipykernel
import nbdev.serve_drv
from nbdev.processors import FilterDefaults
args = sys.argv[1:]
for src, dst in zip(args[::2], args[1::2]):
    src, dst = Path(src), Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    print("processing", src.name, flush=True)
    nbdev.serve_drv.main((src, dst, FilterDefaults))
"""

def proc_nbs(nbs: list[Path], dest: Path, workers: int = 2) -> list[Path]:
    "Processed copies of `nbs` in `dest` (what `nbdev-proc-nbs` does per file), in `workers` processes."
    groups = [nbs[i::max(1, workers)] for i in range(max(1, workers))]
    env = {**os.environ, "MPLBACKEND": "Agg"}
    procs = []
    for g in filter(None, groups):  # nbdev reads pyproject.toml from the working directory and runs show_doc cells
        argv = [str(x) for p in g for x in (p, dest / p.name)]
        procs.append((g, subprocess.Popen([sys.executable, "-c", _PROC, *argv], cwd=ROOT, env=env,
                                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)))
    for g, pr in procs:
        log = pr.communicate()[0]
        if pr.returncode:
            last = re.findall(r"processing (\S+)", log)
            raise SystemExit(f"nbdev's processors failed on {last[-1] if last else g[0].name}:\n{log[-6000:]}")
    return [dest / p.name for p in nbs]

# ---------------------------------------------------------------------------------------------- helpers
def src_of(cell) -> str:
    s = cell.get("source", "")
    return "".join(s) if isinstance(s, list) else s

def text_of(x) -> str: return "".join(x) if isinstance(x, list) else (x or "")

def frontmatter(nb) -> dict:
    "The YAML frontmatter nbdev's FrontmatterProc puts in the first raw cell (title, description, output-file)."
    import yaml
    for c in nb["cells"]:
        s = src_of(c).strip()
        if c["cell_type"] == "raw" and s.startswith("---"):
            body = s.strip("-\n ")
            try: return yaml.safe_load(body) or {}
            except yaml.YAMLError: return {}
    return {}

def page_name(nb_path: Path, fm: dict) -> str:
    "The page's file stem, as nbdev/Quarto name it: `output-file` (e.g. `stein.html`) or the notebook stem."
    from nbdev.config import nbpath2html
    return Path(fm.get("output-file") or nbpath2html(nb_path).name).stem

def pandoc_slug(value: str, separator: str = "-") -> str:
    "Heading ids as Pandoc (and so Quarto/nbdev doc links) make them: lower case, keep `_-.`, spaces -> `-`."
    value = re.sub(r"<[^>]+>", "", html.unescape(value)).strip().lower()
    value = "".join(ch for ch in value if ch.isalnum() or ch in "_-. \t")
    value = re.sub(r"\s+", separator, value)
    value = re.sub(r"^[^a-z]+", "", value)  # Pandoc drops everything before the first letter
    return value or "section"

_FENCE = re.compile(r"^(\s*)(`{3,}|~{3,})")

def outside_fences(md: str):
    "Yield (is_code, chunk) pieces of `md`, separating fenced code blocks from prose."
    buf, code, fence = [], False, None
    for line in md.splitlines(keepends=True):
        m = _FENCE.match(line)
        if not code and m:
            if buf: yield False, "".join(buf)
            buf, code, fence = [line], True, m.group(2)
        elif code and m and m.group(2)[0] == fence[0] and len(m.group(2)) >= len(fence) and not line.strip()[len(m.group(2)):].strip():
            buf.append(line); yield True, "".join(buf); buf, code, fence = [], False, None
        else: buf.append(line)
    if buf: yield code, "".join(buf)

def map_prose(md: str, fn) -> str: return "".join(chunk if code else fn(chunk) for code, chunk in outside_fences(md))

def headings(md: str) -> list[tuple[int, str, str]]:
    "(position, text, id) of every ATX heading in `md` outside code (ids as `pandoc_slug`, or an explicit `{#id}`)."
    res, pos = [], 0
    for code, chunk in outside_fences(md):
        if not code:
            for m in re.finditer(r"^(#{1,6})[ \t]+(.+?)[ \t#]*$", chunk, re.MULTILINE):
                text = m.group(2)
                explicit = re.search(r"\{[^}]*#([\w.:-]+)[^}]*\}\s*$", text)
                hid = explicit.group(1) if explicit else pandoc_slug(re.sub(r"\{[^}]*\}\s*$", "", text).replace("`", ""))
                res.append((pos + m.start(), text, hid))
        pos += len(chunk)
    return res

def fence(text: str, lang: str = "") -> str:
    "`text` as a fenced code block whose fence is longer than any backtick run inside it."
    n = max([3] + [len(r) + 1 for r in re.findall(r"`{3,}", text)])
    return f"{'`' * n}{lang}\n{text.rstrip()}\n{'`' * n}"

def clean_stream(text: str) -> str:
    "Terminal text as a reader saw it: ANSI codes removed, carriage-return redraws (tqdm) collapsed."
    text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", text)
    return "\n".join(line.rsplit("\r", 1)[-1] if "\r" in line.rstrip("\r") else line.rstrip("\r")
                     for line in text.split("\n"))

_DIRECTIVE = re.compile(r"^\s*#\|\s*([\w-]+)\s*:?\s*(.*?)\s*$")

def directives(source: str) -> tuple[dict, str]:
    "Quarto cell options (`#| key: value` lines at the top) and the source without them."
    lines, opts = source.splitlines(), {}
    while lines and (m := _DIRECTIVE.match(lines[0])):
        opts[m.group(1).lower()] = m.group(2).strip().strip("'\"")
        lines.pop(0)
    return opts, "\n".join(lines).strip("\n")

def false(v) -> bool: return str(v).lower() in ("false", "0", "no")

# ---------------------------------------------------------------------------------------------- markdown
_CALLOUTS = {"note": "note", "tip": "tip", "warning": "warning", "caution": "danger", "important": "important"}

def quarto_divs(md: str) -> str:
    "Quarto fenced divs: `::: {.callout-X}` -> Material admonition; other `::: {.cls}` -> `<div class=...>`."
    out, stack, lines = [], [], md.split("\n")
    for line in lines:
        m = re.match(r"^(\s*):{3,}\s*(\{[^}]*\}|[\w-]+)?\s*$", line)
        if m and m.group(2):
            attrs = m.group(2).strip("{} ")
            classes = re.findall(r"\.([\w-]+)", attrs) or ([attrs] if re.fullmatch(r"[\w-]+", attrs) else [])
            title = re.search(r'title\s*=\s*"([^"]*)"', attrs)
            kind = next((c[len("callout-"):] for c in classes if c.startswith("callout-")), None)
            if kind is not None:
                t = f' "{title.group(1)}"' if title else ""
                out.append(f'\n!!! {_CALLOUTS.get(kind, "note")}{t}\n'); stack.append("callout")
            else:
                out.append(f'\n<div class="{" ".join(classes)}" markdown>\n'); stack.append("div")
        elif m and stack:
            kind = stack.pop()
            out.append("\n</div>\n" if kind == "div" else "")
        elif "callout" in stack:
            depth = stack.count("callout")
            out.append(("    " * depth + line) if line.strip() else "")
        else: out.append(line)
    return "\n".join(out)

def isolate_display_math(md: str) -> str:
    "Put a blank line around `$$...$$` that starts or ends a line inside a paragraph (Pandoc allows it; Markdown needs it)."
    def by_block(chunk):
        # only touch $$ that close display blocks: count $$ per chunk, pair them up
        parts, res, inside = re.split(r"(\$\$)", chunk), [], False
        for p in parts:
            if p == "$$":
                inside = not inside
                if inside and res and res[-1] and not res[-1].endswith("\n\n") and re.search(r"\n[ \t]*$", res[-1]) and res[-1].strip():
                    res[-1] = re.sub(r"\n([ \t]*)$", r"\n\n\1", res[-1])
                res.append(p)
            else:
                if not inside and res and res[-1] == "$$" and re.match(r"[ \t]*\n[ \t]*\S", p):
                    p = re.sub(r"^([ \t]*)\n", r"\1\n\n", p, count=1)
                res.append(p)
        return "".join(res)
    return map_prose(md, by_block)

# show_doc links `[source]` to `{git_url}/blob/{branch}/ksrl/....py#L..`; with no git_url (pyproject.toml has no
# [project.urls] while the project has no public repository) that is a bare `/blob/...` path leading nowhere: dropped.
HOSTLESS_SOURCE = re.compile(r"\[source\]\((?![A-Za-z][\w+.-]*:)[^)\s]*\)(?:\{[^}\n]*\})?[ \t]*\n?")

class Site:
    "Everything about the pages being built: names, headings, link rewriting."
    def __init__(self, site_url: str):
        self.site_url = site_url.rstrip("/") + "/"
        self.pages: dict[str, dict] = {}      # page stem -> {nb, title, md, ...}
        self.by_nb: dict[str, str] = {}       # notebook file name -> page stem
        self.warnings: list[str] = []

    def anchors(self, stem): return {h for _, _, h in headings(self.pages[stem]["md"])} if stem in self.pages else set()

    def rewrite_links(self, md: str, here: str) -> str:
        "Links to the published site -> relative (plain text when the target is missing); `.ipynb` and `NN_name` -> page."
        site = re.escape(self.site_url)
        def autolink(m):
            text, page, anchor = m.group(1), m.group(2), m.group(3) or ""
            stem = Path(page).stem if page else "index"
            if stem in self.pages and (not anchor or anchor[1:] in self.anchors(stem)):
                return f"[{text}]({stem}.md{anchor})"
            if not anchor.lstrip("#").split(".")[-1].startswith("_"):   # private names are never documented: code, no link
                self.warnings.append(f"{here}: nbdev doc link to {page}{anchor} has no target here; shown as plain text")
            return text
        def ipynb(m):
            text, nb, anchor = m.group(1), m.group(2), m.group(3) or ""
            stem = self.by_nb.get(Path(nb).name)
            return f"[{text}]({stem}.md{anchor})" if stem else m.group(0)
        def nbname(m):  # `01_core` in prose -> a link to that notebook's page
            stem = self.by_nb.get(m.group(1) + ".ipynb")
            return f"[`{m.group(1)}`]({stem}.md)" if stem else m.group(0)
        def fn(chunk):
            chunk = HOSTLESS_SOURCE.sub("", chunk)
            chunk = re.sub(r"(?<![\[`])`(\d+[a-zA-Z0-9]*_\w+|index)`(?![`\]])", nbname, chunk)
            chunk = re.sub(r"\[([^\]]*)\]\(" + site + r"([\w./-]*\.html)?(#[^)\s]*)?\)", autolink, chunk)
            chunk = re.sub(r"\[([^\]]*)\]\((?!\w+://)([\w./-]+\.ipynb)(#[^)\s]*)?\)", ipynb, chunk)
            return chunk
        return map_prose(md, fn)

def attachments(cell, files: Path, stem: str, idx: int, md: str) -> str:
    "Write a markdown cell's attachments next to the page and point `attachment:NAME` at them."
    for name, data in (cell.get("attachments") or {}).items():
        mime, b64 = next(iter(data.items()))
        safe = re.sub(r"[^\w.-]", "_", name)
        fn = f"{stem}_files/att{idx}_{safe}"
        (files / fn).parent.mkdir(parents=True, exist_ok=True)
        (files / fn).write_bytes(base64.b64decode(b64))
        md = md.replace(f"attachment:{name}", fn)
    return md

def local_assets(md: str, src_dir: Path, dst_dir: Path):
    "Copy images and files a markdown cell references relatively (`![](img/x.png)`, `<img src=...>`) next to the page."
    for ref in re.findall(r"!\[[^\]]*\]\(([^)\s]+)", md) + re.findall(r"<img[^>]+src=[\"']([^\"']+)", md):
        if re.match(r"\w+:", ref) or ref.startswith(("/", "#")): continue
        p = (src_dir / ref.split("#")[0]).resolve()
        if p.is_file() and src_dir.resolve() in p.parents:
            dst = dst_dir / ref.split("#")[0]; dst.parent.mkdir(parents=True, exist_ok=True); shutil.copy2(p, dst)

def output_md(o, files: Path, stem: str, idx: int, j: int, opts: dict) -> str:
    "One saved output as Markdown: text as a code block, markdown/HTML as is, images as files next to the page."
    t = o.get("output_type")
    if t == "stream":
        text = clean_stream(text_of(o.get("text"))).strip("\n")
        return fence(text, "text") if text.strip() else ""
    if t == "error":
        return fence(clean_stream("\n".join(o.get("traceback") or [f"{o.get('ename')}: {o.get('evalue')}"])), "text")
    data = o.get("data", {})
    for mime, ext in (("image/png", "png"), ("image/jpeg", "jpg"), ("image/gif", "gif")):
        if mime in data:
            fn = f"{stem}_files/cell{idx}_out{j}.{ext}"
            (files / fn).parent.mkdir(parents=True, exist_ok=True)
            (files / fn).write_bytes(base64.b64decode(text_of(data[mime])))
            alt = opts.get("fig-alt") or opts.get("fig-cap") or f"figure from cell {idx}"
            cap = f'\n<figcaption markdown>{opts["fig-cap"]}</figcaption>' if opts.get("fig-cap") else ""
            return f'<figure class="ksrl-figure" markdown>\n![{alt}]({fn})' + cap + "\n</figure>"
    if "image/svg+xml" in data:
        fn = f"{stem}_files/cell{idx}_out{j}.svg"
        (files / fn).parent.mkdir(parents=True, exist_ok=True)
        (files / fn).write_text(text_of(data["image/svg+xml"]))
        return f'<figure class="ksrl-figure" markdown>\n![figure from cell {idx}]({fn})\n</figure>'
    if "text/markdown" in data:
        return f'<div class="ksrl-output-md" markdown>\n\n{text_of(data["text/markdown"]).strip()}\n\n</div>'
    if "text/html" in data:
        return f'<div class="ksrl-output-html">\n{text_of(data["text/html"]).strip()}\n</div>'
    if "text/latex" in data:
        return text_of(data["text/latex"]).strip()
    if "text/plain" in data:
        return fence(clean_stream(text_of(data["text/plain"])), "text")
    return ""

def notebook_md(nb, stem: str, files: Path, nb_dir: Path) -> tuple[str, dict]:
    "The Markdown page for one processed notebook, and its frontmatter."
    fm = frontmatter(nb)
    title = fm.get("title") or stem
    parts = [f"---\ntitle: {json.dumps(str(title))}\n---\n", f"# {title}\n"]
    if fm.get("description"): parts.append(f"{fm['description']}\n{{ .ksrl-lead }}\n")
    for idx, cell in enumerate(nb["cells"]):
        source, ctype = src_of(cell), cell["cell_type"]
        if ctype == "raw":
            fmt = (cell.get("metadata") or {}).get("format", "")
            if source.strip().startswith("---") or fmt not in ("text/markdown", "text/html", "markdown", "html"): continue
            parts.append(source); continue
        if ctype == "markdown":
            if source.strip().startswith("<!-- WARNING: THIS FILE WAS AUTOGENERATED"): continue
            md = attachments(cell, files, stem, idx, source)
            local_assets(md, nb_dir, files)
            parts.append(isolate_display_math(quarto_divs(md))); continue
        if ctype != "code": continue
        opts, code = directives(source)
        if false(opts.get("include", True)): continue
        block = []
        if code.strip() and not false(opts.get("echo", True)):
            block.append(fence(code, "python"))
        if not false(opts.get("output", True)):
            outs = cell.get("outputs", [])
            merged = []  # consecutive stream outputs of one name are one block
            for o in outs:
                if merged and o.get("output_type") == "stream" and merged[-1].get("output_type") == "stream" \
                        and merged[-1].get("name") == o.get("name"):
                    merged[-1] = {**merged[-1], "text": text_of(merged[-1]["text"]) + text_of(o.get("text"))}
                else: merged.append(o)
            for j, o in enumerate(merged):
                if (m := output_md(o, files, stem, idx, j, opts)): block.append(m)
        if not block: continue
        fold = opts.get("code-fold", "").lower()
        if fold in ("true", "show") and code.strip() and not false(opts.get("echo", True)):
            body = "\n\n".join(block[:1]).replace("\n", "\n    ")
            block[0] = f'???{"+" if fold == "show" else ""} abstract "Code"\n\n    {body}\n'
        parts.append("\n\n".join(block))
    return "\n\n".join(parts).rstrip() + "\n", fm

# ---------------------------------------------------------------------------------------------- extra pages
def resolve_refs(md: str, site: Site, here: str) -> str:
    "`{{ref NB \"words\"}}` -> a link to the section of notebook NB's page titled with (else containing) `words`."
    def fn(m):
        nb, words = m.group(1), m.group(2)
        stem = site.by_nb.get(nb + ".ipynb")
        if not stem:
            site.warnings.append(f"{here}: notebook {nb} does not exist yet; reference shown without a link")
            return f"`{nb}` (notebook not written yet)"
        page = site.pages[stem]["md"]
        hs_all = headings(page)[1:]                                 # [0] is the page's H1
        named = [h for h in hs_all if words and words.lower() in h[1].lower()]
        pos = named[0][0] if named else (page.lower().find(words.lower()) if words else -1)
        if words and pos < 0: site.warnings.append(f"{here}: {words!r} not found in {nb}; linking the page top")
        hs = [h for h in hs_all if h[0] <= pos] if pos >= 0 else []
        anchor = f"#{hs[-1][2]}" if hs else ""
        section = re.sub(r"[`*]", "", hs[-1][1]) if hs else ""
        label = site.pages[stem]["title"] + (f", section “{section}”" if section and section != site.pages[stem]["title"] else "")
        return f"[{label}]({stem}.md{anchor})"
    return re.sub(r'\{\{\s*ref\s+([\w-]+)(?:\s+"([^"]*)")?\s*\}\}', fn, md)

def version() -> str:
    m = re.search(r"__version__\s*=\s*['\"]([^'\"]+)", (ROOT / "ksrl" / "__init__.py").read_text())
    return m.group(1) if m else "0.0.0"

def build_year() -> str:
    r = subprocess.run(["git", "log", "-1", "--format=%cd", "--date=format:%Y"], cwd=ROOT, capture_output=True, text=True)
    return r.stdout.strip() or time.strftime("%Y")

# ---------------------------------------------------------------------------------------------- MathJax
def npm_package(name: str, version: str, needed: str) -> Path:
    "The `package/` folder of `name@version` from the npm registry (`npm pack`), cached outside git; `needed` must be in it."
    dest = MATHJAX_CACHE / f"{name}-{version}"
    pkg = dest / "package"
    if (pkg / needed).exists(): return pkg
    npm = shutil.which("npm")
    if not npm: raise SystemExit(f"npm not found: the docs bundle {name} from the npm registry (install Node.js/npm, "
                                 "e.g. Debian's `npm` package)")
    dest.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        print(f"fetching {name}@{version} from the npm registry", flush=True)
        subprocess.run([npm, "pack", f"{name}@{version}", "--silent", "--pack-destination", tmp], check=True,
                       stdout=subprocess.DEVNULL)
        tgz = next(Path(tmp).glob(f"{name}-*.tgz"))
        with tarfile.open(tgz) as tf: safe_extract(tf, dest)
    if not (pkg / needed).exists(): raise SystemExit(f"{name}@{version} from npm has no {needed}")
    return pkg

def mathjax_dir() -> Path:
    "MathJax's `es5/` folder from the npm registry (`npm pack mathjax@VERSION`), cached outside git."
    return npm_package("mathjax", MATHJAX_VERSION, "es5/tex-chtml.js") / "es5"

def copy_iframe_worker(dest: Path):
    "iframe-worker's shim (runs the search worker in an iframe, so search works from file://) and its licence."
    pkg = npm_package("iframe-worker", IFRAME_WORKER_VERSION, "shim/index.js")
    dest.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(pkg / "shim" / "index.js", dest)
    shutil.copy2(pkg / "LICENSE", dest.with_name("iframe-worker-LICENSE"))

HAS_DATA_FILTER = hasattr(tarfile, "data_filter")  # Python >= 3.11.4 (and 3.12+); Debian 12's python3 is 3.11.2

class UnsafeTarMember(tarfile.TarError):
    "A tar member that would be written, or would link, outside the destination folder, or is a device or FIFO."

def _inside(path: str, root: str) -> bool:
    return os.path.commonpath([path, root]) == root

def check_member(m: tarfile.TarInfo, dest: Path) -> tarfile.TarInfo:
    "A copy of `m` that tarfile's 'data' filter would pass: leading '/' stripped; UnsafeTarMember for `..` names, links to absolute paths or outside `dest`, devices and FIFOs; no set-uid/gid/sticky or group/other write bits, not the archive's owners."
    root = os.path.realpath(dest)
    m = copy.copy(m)
    name = m.name = m.name.lstrip("/" + os.sep)   # as the 'data' filter does: /a/b lands in dest/a/b
    if re.match(r"[A-Za-z]:", name) or ".." in re.split(r"[/\\]", name):
        raise UnsafeTarMember(f"tar member {name!r}: a drive letter or a '..' component")
    target = os.path.realpath(os.path.join(root, name))   # follows links extracted before this member
    if not _inside(target, root): raise UnsafeTarMember(f"tar member {name!r} would be written outside {dest}")
    if m.issym() or m.islnk():
        if m.linkname.startswith(("/", "\\")) or re.match(r"[A-Za-z]:", m.linkname):
            raise UnsafeTarMember(f"tar member {name!r} links to the absolute path {m.linkname!r}")
        base = os.path.dirname(os.path.join(root, name)) if m.issym() else root   # hard links name a member
        if not _inside(os.path.realpath(os.path.join(base, m.linkname)), root):
            raise UnsafeTarMember(f"tar member {name!r} links outside {dest}: {m.linkname!r}")
    elif not (m.isfile() or m.isdir()):
        raise UnsafeTarMember(f"tar member {name!r} is a device or FIFO")
    if m.mode is not None: m.mode = (m.mode & 0o755) | (0o700 if m.isdir() else 0o600)
    if hasattr(os, "getuid"): m.uid, m.gid = os.getuid(), os.getgid()   # never chown to the archive's owners
    m.uname = m.gname = ""
    return m

def safe_extract(tf: tarfile.TarFile, dest: Path):
    "Extract `tf` into `dest` with tarfile's 'data' filter where it exists, otherwise member by member through `check_member`."
    if HAS_DATA_FILTER:
        tf.extractall(dest, filter="data"); return
    dest = Path(dest); dest.mkdir(parents=True, exist_ok=True)
    trusted = {"filter": "fully_trusted"} if hasattr(tarfile, "fully_trusted_filter") else {}  # members checked already
    for m in tf.getmembers():
        tf.extract(check_member(m, dest), dest, **trusted)

MATHJAX_KEEP = ("tex-chtml.js", "a11y", "adaptors", "input", "output", "sre", "ui")

def copy_mathjax(es5: Path, dest: Path):
    "The parts of MathJax the pages use: the TeX-to-CHTML component, what it loads on demand, fonts, and its licence."
    dest.mkdir(parents=True)
    for name in MATHJAX_KEEP:
        p = es5 / name
        if p.is_dir(): shutil.copytree(p, dest / name, ignore=shutil.ignore_patterns("svg", "svg.js"))
        else: shutil.copy2(p, dest / name)
    shutil.copy2(es5.parent / "LICENSE", dest / "LICENSE")

# ---------------------------------------------------------------------------------------------- site
OFFSITE = re.compile(r"<(?:script|link|img|iframe|source)\b[^>]*\b(?:src|href)=[\"'](?:https?:)?//", re.I)

def offsite_assets(site_dir: Path) -> list[str]:
    "Built pages that load a script, style sheet, image or frame from another host (links `<a href>` are fine)."
    bad = []
    for p in site_dir.rglob("*.html"):
        for m in OFFSITE.finditer(p.read_text(errors="replace")):
            tag = p.read_text(errors="replace")[m.start():m.start() + 200].split(">")[0]
            if "<link" in tag.lower() and re.search(r"rel=[\"'](?:canonical|alternate)", tag, re.I): continue
            bad.append(f"{p.relative_to(site_dir)}: {tag}>")
    return bad

def build(out: Path, keep_src: Path | None = None, workers: int = 2, strict: bool = True) -> Path:
    t0 = time.time()
    import tomllib
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    nbdev_cfg, project = cfg["tool"]["nbdev"], cfg["project"]
    mod = {}
    exec(compile((ROOT / "ksrl" / "_modidx.py").read_text(), "_modidx", "exec"), mod)
    settings = mod["d"]["settings"]
    host = settings.get("doc_host", "")   # '' without [project.urls]: nbdev's doc links are then site-absolute paths
    site_url = (host + settings.get("doc_baseurl", "")).rstrip("/") + "/"
    nbs = discover()
    if not nbs: raise SystemExit("no notebooks in nbs/")
    work = Path(tempfile.mkdtemp(prefix="ksrl-docs-"))
    try:
        proc = proc_nbs(nbs, work / "_proc", workers)
        print(f"nbdev processors ran on {len(nbs)} notebooks in {time.time() - t0:.1f} s", flush=True)
        src = keep_src or work / "md"
        if src.exists(): shutil.rmtree(src)
        src.mkdir(parents=True)
        site = Site(site_url)
        for nb_path, p in zip(nbs, proc):
            nb = json.loads(p.read_text())
            fm = frontmatter(nb)
            stem = page_name(nb_path, fm)
            md, fm = notebook_md(nb, stem, src, NBS)
            site.pages[stem] = dict(nb=nb_path.name, title=str(fm.get("title") or stem), md=md)
            site.by_nb[nb_path.name] = stem
        # extra pages: the cite / paper page
        cite = (HERE / "cite.md").read_text().replace("{{version}}", version()).replace("{{year}}", build_year())
        site.pages["cite"] = dict(nb=None, title="How to cite / paper", md=cite)
        for stem, pg in site.pages.items():
            md = resolve_refs(pg["md"], site, stem) if pg["nb"] is None else pg["md"]
            (src / f"{stem}.md").write_text(site.rewrite_links(md, stem))
        (src / "css").mkdir(exist_ok=True); shutil.copy2(HERE / "ksrl.css", src / "css" / "ksrl.css")
        (src / "js").mkdir(exist_ok=True); shutil.copy2(HERE / "mathjax-config.js", src / "js" / "mathjax-config.js")
        copy_mathjax(mathjax_dir(), src / "assets" / "mathjax")
        copy_iframe_worker(src / SHIM)
        # mkdocs configuration: the template, plus the navigation in notebook order
        import yaml
        mk = yaml.safe_load((HERE / "mkdocs.yml").read_text())
        nav = [{("Home" if s == "index" else pg["title"]): f"{s}.md"} for s, pg in site.pages.items() if s != "cite"]
        mk.update(site_name=nbdev_cfg.get("title", project["name"]), site_description=project.get("description", ""),
                  site_url=site_url if host else None, docs_dir=str(src), site_dir=str(work / "site"),
                  nav=nav + [{"How to cite / paper": "cite.md"}])
        mk.setdefault("extra", {})["version"] = version()
        mk["extra"]["polyfills"] = [SHIM]   # the offline plugin adds its CDN copy unless a polyfill names iframe-worker
        (work / "mkdocs.yml").write_text(yaml.safe_dump(mk, sort_keys=False, allow_unicode=True))
        import logging
        log = logging.getLogger("mkdocs")
        if not log.handlers:
            h = logging.StreamHandler(); h.setFormatter(logging.Formatter("mkdocs %(levelname)s: %(message)s"))
            log.addHandler(h); log.setLevel(logging.INFO); log.propagate = False
        from mkdocs.config import load_config
        from mkdocs.commands.build import build as mk_build
        config = load_config(config_file=str(work / "mkdocs.yml"), strict=strict)
        config["mdx_configs"].setdefault("toc", {})["slugify"] = pandoc_slug
        mk_build(config)
        site_dir = work / "site"
        (site_dir / ".nojekyll").write_text("")
        bad = offsite_assets(site_dir)
        if bad: raise SystemExit("built pages load assets from off the site (no CDN allowed):\n  " + "\n  ".join(bad[:20]))
        # publish: replace everything in `out` except its README.md
        out.mkdir(parents=True, exist_ok=True)
        for p in out.iterdir():
            if p.name == "README.md": continue
            shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
        for p in site_dir.iterdir():
            (shutil.copytree if p.is_dir() else shutil.copy2)(p, out / p.name)
        manifest = dict(pages={s: dict(notebook=pg["nb"], title=pg["title"], html=f"{s}.html") for s, pg in site.pages.items()},
                        warnings=site.warnings, mathjax=MATHJAX_VERSION, iframe_worker=IFRAME_WORKER_VERSION)
        (out / "ksrl-docs.json").write_text(json.dumps(manifest, indent=1))
        for w in site.warnings: print("warning:", w)
        print(f"built {len(site.pages)} pages ({', '.join(f'{s}.html' for s in site.pages)}) into {out} "
              f"in {time.time() - t0:.1f} s", flush=True)
        return out
    finally:
        shutil.rmtree(work, ignore_errors=True)

def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs", help="where the site goes (default docs/)")
    ap.add_argument("--keep-src", type=Path, default=None, help="also keep the generated Markdown sources here")
    ap.add_argument("--workers", type=int, default=2, help="processes running nbdev's processors")
    ap.add_argument("--no-strict", action="store_true", help="let MkDocs warnings pass")
    a = ap.parse_args(argv)
    build(a.out.resolve(), a.keep_src.resolve() if a.keep_src else None, a.workers, strict=not a.no_strict)

if __name__ == "__main__":
    main()
