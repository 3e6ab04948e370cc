"""Every module of the package imports on its own, and the package's import graph has no cycle.

The first test runs each import in a fresh interpreter, so an import that only works after some
other module was loaded first fails here. The second reads every `import` and `from ... import`
statement of the package (inside functions too) with `ast`: a cycle held together by imports
inside functions loads fine, so only the graph shows it.
"""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "tritex"

# Modules the Snakefile imports in any Python that runs Snakemake: standard library, PyYAML and
# jsonschema only, never numpy, torch or trimesh at import time.
LIGHT = ("tritex.config.loading", "tritex.config.settings", "tritex.runtime.errors", "tritex.runtime.atomic", "tritex.config.objaverse",
         "tritex.geometry.gltf_header", "tritex.runtime.snakemake_runner", "tritex.transfer.methods", "tritex.model.heads", "tritex.scene.assignment",
         "tritex.runtime.codeversion", "tritex.runtime.batch", "tritex.runtime.scheduler_timers")
HEAVY = ("numpy", "torch", "trimesh", "scipy", "PIL")


def module_names() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = module_names()


def imported_modules(name: str, path: Path) -> set[str]:
    """The package's modules that `name` imports anywhere in its source (top level or in functions)."""
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            candidates = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = ".".join(package[: len(package) - node.level + 1]) if node.level else ""
            module = ".".join(p for p in (base, node.module or "") if p)
            candidates = [module] + [f"{module}.{alias.name}" for alias in node.names]
        else:
            continue
        found.update(c for c in candidates if c in MODULES and c != name)
    return found


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the graph as a path [a, b, ..., a], or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    stack: list[str] = []

    def visit(node):
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_the_package_has_modules():
    assert "tritex.config.loading" in MODULES and "tritex.cli" in MODULES and len(MODULES) > 30


@pytest.mark.slow  # a fresh interpreter per module: 23 s on an idle Xeon
def test_every_module_imports_in_a_fresh_interpreter():
    """One interpreter per module, all started from one script, so each import starts from nothing."""
    script = (
        "import subprocess, sys\n"
        "failed = []\n"
        "for name in sys.argv[1:]:\n"
        "    proc = subprocess.run([sys.executable, '-c', f'import {name}'], capture_output=True, text=True)\n"
        "    if proc.returncode:\n"
        "        failed.append(name + ': ' + (proc.stderr.strip().splitlines() or ['exit %d' % proc.returncode])[-1])\n"
        "print('\\n'.join(failed))\n"
        "sys.exit(1 if failed else 0)\n"
    )
    names = [m for m in MODULES if m != "tritex.__main__"]  # that one runs the CLI
    proc = subprocess.run([sys.executable, "-c", script, *names], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, f"modules that fail to import on their own:\n{proc.stdout}{proc.stderr[-2000:]}"


def test_the_import_graph_is_acyclic():
    graph = {name: imported_modules(name, path) for name, path in MODULES.items()}
    cycle = find_cycle(graph)
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def package_of(module: str) -> str:
    """`tritex.transfer.fmap_field` -> `tritex.transfer`; the top-level modules (cli, oneshot) stand alone."""
    parts = module.split(".")
    return ".".join(parts[:2]) if MODULES[module].name == "__init__.py" or len(parts) > 2 else module


def test_the_packages_import_one_way():
    """Packages by role, in the pipeline's order: no package imports one that imports it back."""
    graph: dict[str, set[str]] = {}
    for name, path in MODULES.items():
        graph.setdefault(package_of(name), set()).update(
            package_of(m) for m in imported_modules(name, path) if package_of(m) != package_of(name))
    cycle = find_cycle(graph)
    assert cycle is None, "packages that import each other: " + " -> ".join(cycle)
    assert "tritex.transfer" in graph["tritex.report"] and "tritex.report" not in graph["tritex.transfer"]


def test_the_cycle_finder_finds_a_cycle():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


@pytest.mark.parametrize("name", [m for m in LIGHT if m in MODULES])
def test_snakefile_facing_modules_import_no_heavy_library(name):
    code = f"import sys, {name}; print(' '.join(m for m in {HEAVY!r} if m in sys.modules))"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "", f"{name} imports {proc.stdout.strip()} at import time"
