"""Render README.md's layout section from the package tree: the block `<!-- layout:start -->` ... `<!-- layout:end -->`.

    python scripts/readme_layout.py          # rewrite the block in README.md
    python scripts/readme_layout.py --check  # change nothing; exit 1 if the block is not what the tree renders

The block is a table: the top-level files and folders with a fixed description each (only those that
exist), and one row per package of `tritex/` with its modules and the first line of the package's
docstring, shortened to fit. Docstrings are read with `ast`, nothing is imported. Stdlib only.
`tests/test_readme_layout.py` checks that README.md holds what this renders.
"""

from __future__ import annotations

import argparse
import ast
import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BLOCK = re.compile(r"(<!-- layout:start -->\n)(.*?)(<!-- layout:end -->)", re.S)
WIDTH = 110  # longest docstring text in a row

# Top-level entries, in the order shown, with what they are. `tritex/` is replaced by its packages.
TOP = [
    ("Snakefile", "the workflow's entry point"),
    ("config.yaml", "the demo's configuration"),
    ("workflow/", "thin rules (`rules/*.smk`), the config's schema, report captions"),
    ("tritex/", None),
    ("benchmarks/", "benchmark scripts, their results (`results/*.json`), `render_readme.py`"),
    ("tests/", "the pytest suite (`-m slow`: the long runs)"),
    ("scripts/", "setup, a local Slurm, demo and keypoint makers, the README's picture and layout"),
    ("docs/", "the pages linked below, and their pictures"),
    ("envs/", "conda environment for `--sdm conda`"),
    ("resources/", "demo meshes and scene (`demo/`, CC0), benchmark meshes (`meshes/`)"),
    ("profiles/", "Snakemake profiles: `default/`, `slurm/`"),
    ("config/", "the paper's Objaverse evaluation set"),
    ("tools/", "npm: the glTF validator, `<model-viewer>`"),
    (".ci/", "`run`: CI, from a fresh install"),
]


def first_line(path: Path) -> str:
    """The first line of a module's docstring, shortened to WIDTH: to its first sentence, else at a word."""
    try:
        doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8")))
    except (SyntaxError, UnicodeDecodeError):
        doc = None
    if not doc:
        return "(no docstring)"
    line = " ".join(doc.strip().splitlines()[0].split())
    if len(line) > WIDTH:
        sentence = re.match(r"(.+?\.)(\s|$)", line)
        line = sentence.group(1) if sentence and len(sentence.group(1)) <= WIDTH else line
    if len(line) > WIDTH:
        line = line[: WIDTH - 1].rsplit(" ", 1)[0].rstrip(",;:") + "…"
    return line.replace("|", "\\|")


def packages(root: Path) -> list[Path]:
    """`tritex/` and every package below it (a folder with an `__init__.py`), in path order."""
    pkg = root / "tritex"
    found = [d for d in pkg.rglob("*") if d.is_dir() and (d / "__init__.py").is_file() and "__pycache__" not in d.parts]
    return [pkg, *sorted(found, key=lambda d: d.relative_to(pkg).parts)]


def render(root: Path = REPO) -> str:
    """The block's text (between the markers) for the checkout at `root`."""
    rows = ["| path | what | modules |", "|---|---|---|"]
    for name, what in TOP:
        if not (root / name.rstrip("/")).exists():
            continue
        if what is not None:
            rows.append(f"| `{name}` | {what} | |")
            continue
        for pkg in packages(root):
            modules = sorted(p.stem for p in pkg.glob("*.py") if p.name != "__init__.py")
            modules = [f"`{m}`" if m.startswith("_") else m for m in modules]  # `__main__`, not bold "main"
            rel = pkg.relative_to(root).as_posix() + "/"
            rows.append(f"| `{rel}` | {first_line(pkg / '__init__.py')} | {', '.join(modules)} |")
    return "\n".join(rows) + "\n"


def update(text: str, body: str) -> str:
    """`text` with its layout block's body replaced by `body`; ValueError if it has no block."""
    if not BLOCK.search(text):
        raise ValueError("no <!-- layout:start --> ... <!-- layout:end --> block")
    return BLOCK.sub(lambda m: m.group(1) + body + m.group(3), text, count=1)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--check", action="store_true", help="change nothing; exit 1 if the block is not what the tree renders")
    p.add_argument("--readme", default=str(REPO / "README.md"), help="the file holding the block (default: README.md)")
    p.add_argument("--root", default=str(REPO), help="the checkout whose tree is rendered (default: this one)")
    a = p.parse_args(argv)
    readme = Path(a.readme)
    text = readme.read_text(encoding="utf-8")
    try:
        new = update(text, render(Path(a.root)))
    except ValueError as exc:
        print(f"readme_layout: {readme}: {exc}", file=sys.stderr)
        return 1
    if a.check:
        if new != text:
            print(f"readme_layout: the layout block of {readme.name} differs from the package tree: "
                  "run scripts/readme_layout.py", file=sys.stderr)
            return 1
        return 0
    if new != text:
        readme.write_text(new, encoding="utf-8")
        print(f"readme_layout: {readme} updated")
    return 0


if __name__ == "__main__":
    sys.exit(main())
