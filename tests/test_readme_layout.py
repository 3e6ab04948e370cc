"""README.md's layout section is what scripts/readme_layout.py renders from the package tree, and its
command-line table names every `tritex` subcommand."""

import re
import shutil
import subprocess
import sys

from conftest import REPO

sys.path.insert(0, str(REPO / "scripts"))
import readme_layout  # noqa: E402


def _block(text: str) -> str:
    m = readme_layout.BLOCK.search(text)
    assert m, "README.md has no <!-- layout:start --> ... <!-- layout:end --> block"
    return m.group(2)


def test_the_layout_block_is_what_the_tree_renders():
    assert _block((REPO / "README.md").read_text()) == readme_layout.render(REPO), (
        "README.md's layout is stale: run python scripts/readme_layout.py")
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "readme_layout.py"), "--check"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


def test_a_module_added_to_the_tree_shows_up(tmp_path):
    root = tmp_path / "checkout"
    shutil.copytree(REPO / "tritex", root / "tritex", ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    (root / "Snakefile").write_text("")
    before = readme_layout.render(root)
    assert "`tritex/transfer/`" in before and "zz_added" not in before
    (root / "tritex" / "transfer" / "zz_added.py").write_text('"""A module added by the test."""\n')
    pkg = root / "tritex" / "zz_package"
    pkg.mkdir()
    (pkg / "__init__.py").write_text('"""A package added by the test: its first line. And more."""\n')
    (pkg / "inner.py").write_text("")
    after = readme_layout.render(root)
    transfer = next(line for line in after.splitlines() if line.startswith("| `tritex/transfer/`"))
    assert "zz_added" in transfer
    assert "| `tritex/zz_package/` | A package added by the test: its first line. And more. | inner |" in after
    assert "| `Snakefile` |" in after and "| `docs/` |" not in after  # only what exists

    # --check fails on a README whose block is the tree before the change, and the rewrite fixes it.
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n<!-- layout:start -->\n{before}<!-- layout:end -->\n")
    script = [sys.executable, str(REPO / "scripts" / "readme_layout.py"), "--readme", str(readme), "--root", str(root)]
    proc = subprocess.run([*script, "--check"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1 and "layout" in proc.stderr
    assert subprocess.run(script, capture_output=True, timeout=60).returncode == 0
    assert _block(readme.read_text()) == after


def test_a_long_docstring_is_shortened(tmp_path):
    module = tmp_path / "m.py"
    module.write_text('"""' + "word " * 40 + '"""\n')
    line = readme_layout.first_line(module)
    assert len(line) <= readme_layout.WIDTH and line.endswith("…")
    module.write_text('"""Short first sentence. ' + "then a long tail " * 10 + '"""\n')
    assert readme_layout.first_line(module) == "Short first sentence."


def test_the_command_table_names_every_subcommand():
    commands = re.findall(r'^@command\("([\w-]+)"', (REPO / "tritex" / "cli.py").read_text(), re.M)
    readme = (REPO / "README.md").read_text()
    table = readme[readme.index("## Command line"):].split("\n## ", 1)[0]
    listed = re.findall(r"^\| `([\w-]+)` \|", table, re.M)
    assert commands and sorted(listed) == sorted(commands), (
        f"README's command table: missing {sorted(set(commands) - set(listed))}, extra {sorted(set(listed) - set(commands))}")


def test_the_readme_stays_short():
    assert len((REPO / "README.md").read_bytes()) <= 10240
