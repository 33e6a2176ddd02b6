"""Write README.md from nbs/index.ipynb (what `nbdev-readme` does where Quarto exists).

    python tools/make_readme.py           # write README.md
    python tools/make_readme.py --check   # exit 1 if README.md differs from what index.ipynb gives
"""
import sys
from pathlib import Path
import nbformat

ROOT = Path(__file__).resolve().parents[1]
HEADER = "<!-- Generated from nbs/index.ipynb by tools/make_readme.py: edit the notebook, not this file. -->\n\n"

def render(nb_path=ROOT / "nbs" / "index.ipynb") -> str:
    "The README text: markdown cells verbatim, code cells (not hidden) as python blocks with their text outputs."
    nb = nbformat.read(nb_path, as_version=4)
    parts = []
    for cell in nb.cells:
        src = cell.source.strip()
        if not src or src.startswith("#| hide") or "#| hide\n" in src[:40]: continue
        if cell.cell_type == "markdown": parts.append(src.replace("](images/", "](nbs/images/"))  # paths from the repo root
        elif cell.cell_type == "code":
            parts.append(f"```python\n{src}\n```")
            texts = [o.get("text", "") or o.get("data", {}).get("text/plain", "") for o in cell.get("outputs", [])]
            out = "".join(t if isinstance(t, str) else "".join(t) for t in texts).strip()
            if out: parts.append(f"```\n{out}\n```")
    return HEADER + "\n\n".join(parts) + "\n"

if __name__ == "__main__":
    text, readme = render(), ROOT / "README.md"
    if "--check" in sys.argv:
        if not readme.exists() or readme.read_text() != text:
            sys.exit("README.md differs from nbs/index.ipynb: run `python tools/make_readme.py`")
        print("README.md matches nbs/index.ipynb")
    else:
        readme.write_text(text); print(f"wrote {readme}")
