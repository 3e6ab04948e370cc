"""A hash of the code behind each `tritex` subcommand: the `version` param of the workflow's rules.

Each rule runs one subcommand. Its version hashes the package version, the source of that
subcommand's function in `tritex/cli.py`, and the source of every `tritex` module the function
imports, followed transitively through the modules' own imports (top level and inside functions,
parent packages included) and the package files they name (`gallery.js`). So editing `tritex/transfer/bake.py`
changes the version of the rules whose command reaches `bake` and no other, and Snakemake's
params-change trigger reruns exactly their jobs.

Stdlib only and cheap (regular expressions over the package's sources, nothing imported or parsed):
the Snakefile computes it at DAG build time, and in every job, in whatever Python runs Snakemake.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1]
NAME = "tritex"


_FROM = re.compile(r"^[ \t]*from[ \t]+(\.*)([\w.]*)[ \t]+import[ \t]+(\([^)]*\)|[^\n#]*)", re.M)
_IMPORT = re.compile(r"^[ \t]*import[ \t]+([^\n#]*)", re.M)
_COMMAND = re.compile(r"^@command\(\s*[\"']([\w-]+)[\"']", re.M)


def _module_file(root: Path, dotted: str) -> Path | None:
    """`tritex.features.store` -> root/features/store.py (or .../__init__.py for a package)."""
    base = root.joinpath(*dotted.split(".")[1:])
    if base.with_suffix(".py").is_file():
        return base.with_suffix(".py")
    if (base / "__init__.py").is_file():
        return base / "__init__.py"
    return None


def _imports(text: str, module: str, is_package: bool) -> set[str]:
    """Dotted names of the package's modules (or names that may be modules) a source text imports,
    at any depth (imports inside functions count)."""
    package = module if is_package else module.rpartition(".")[0]
    out = set()
    for dots, name, names in _FROM.findall(text):
        if dots:
            parts = package.split(".")
            parts = parts[: len(parts) - (len(dots) - 1)]
            target = ".".join(parts + ([name] if name else []))
        else:
            target = name
        if target.split(".")[0] == NAME:
            out.add(target)
            for alias in names.strip("() \t").split(","):  # `from . import io` names a module
                alias = alias.split("#")[0].split()[0] if alias.split("#")[0].split() else ""
                if alias.isidentifier():
                    out.add(f"{target}.{alias}")
    for names in _IMPORT.findall(text):
        for alias in names.split(","):
            words = alias.split()
            if words and words[0].split(".")[0] == NAME:
                out.add(words[0])
    return out


def _parents(dotted: str) -> list[str]:
    parts = dotted.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


class _Package:
    def __init__(self, root: Path):
        self.root = root
        self.data_files = sorted(p for p in root.rglob("*") if p.is_file() and p.suffix not in (".py", ".pyc"))
        self._texts: dict[Path, str] = {}
        self._digests: dict[Path, bytes] = {}
        self._deps: dict[Path, tuple[set[str], list[Path]]] = {}

    def text(self, path: Path) -> str:
        if path not in self._texts:
            self._texts[path] = path.read_text(encoding="utf-8")
        return self._texts[path]

    def digest(self, path: Path) -> bytes:
        if path not in self._digests:
            self._digests[path] = hashlib.sha256(path.read_bytes()).digest()
        return self._digests[path]

    def deps(self, path: Path, name: str) -> tuple[set[str], list[Path]]:
        """The modules a file imports and the data files it names, once per file."""
        if path not in self._deps:
            text = self.text(path)
            self._deps[path] = (_imports(text, name, path.name == "__init__.py"), [p for p in self.data_files if p.name in text])
        return self._deps[path]

    def closure(self, modules: set[str]) -> set[Path]:
        """Every package file the given modules reach through imports, and the data files they name."""
        seen: set[str] = set()
        files: set[Path] = set()
        todo = [m for name in modules for m in (*_parents(name), name)]
        while todo:
            name = todo.pop()
            if name in seen:
                continue
            seen.add(name)
            path = _module_file(self.root, name)
            if path is None:
                continue  # a class or function imported by name, not a module
            files.add(path)
            imports, data = self.deps(path, name)
            files.update(data)
            todo.extend(m for dep in imports for m in (*_parents(dep), dep) if m not in seen)
        return files


def _commands(cli_text: str) -> dict[str, str]:
    """Subcommand name -> the source of the function `@command(name, ...)` registers in cli.py: from
    its decorator to the next statement at the left margin after its `def`."""
    out = {}
    for match in _COMMAND.finditer(cli_text):
        start = match.start()
        body = cli_text.index("\ndef ", start) + 1
        end = re.compile(r"^[^\s#)]", re.M).search(cli_text, cli_text.index("\n", body) + 1)
        out[match.group(1)] = cli_text[start: end.start() if end else len(cli_text)]
    return out


def _hash_closure(pkg: _Package, modules: set[str], h) -> None:
    for path in sorted(pkg.closure(modules | {NAME})):
        h.update(str(path.relative_to(pkg.root)).encode() + b"\0" + pkg.digest(path))


def code_versions(root: Path | str | None = None) -> dict[str, str]:
    """Subcommand name -> a 16-hex-digit hash of the code its output depends on (see the module doc)."""
    pkg = _Package(Path(root) if root else PACKAGE)
    out = {}
    for name, source in _commands(pkg.text(pkg.root / "cli.py")).items():
        h = hashlib.sha256(source.encode())  # cli.py itself enters only as this function's source
        _hash_closure(pkg, _imports(source, f"{NAME}.cli", False), h)
        out[name] = h.hexdigest()[:16]
    return out


def modules_digest(modules, root: Path | str | None = None) -> str:
    """Hash of the given `tritex.*` modules and everything they import, as for a subcommand."""
    h = hashlib.sha256()
    _hash_closure(_Package(Path(root) if root else PACKAGE), set(modules), h)
    return h.hexdigest()
