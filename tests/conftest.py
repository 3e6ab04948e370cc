import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

# Skips other than the allowed ones (tests/allowed_skips.py) fail the run when CI=true.
from allowed_skips import pytest_configure, pytest_sessionfinish, pytest_terminal_summary  # noqa: F401

from tritex.runtime import snakemake_runner

REPO = Path(__file__).resolve().parents[1]
MESHES = REPO / "resources" / "meshes"
DEMO = REPO / "resources" / "demo"

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")


def pytest_assertrepr_compare(op, left, right):
    """Two long byte or text strings that differ: their lengths and the first differing index, not pytest's
    difflib diff, which is quadratic (hours for two feature files) and ran CI past its limit."""
    if op == "==" and type(left) is type(right) and isinstance(left, (bytes, str)) and max(len(left), len(right)) > 10_000:
        first = next((i for i, (a, b) in enumerate(zip(left, right)) if a != b), min(len(left), len(right)))
        return [f"{type(left).__name__} of {len(left):,} and {len(right):,} items differ, first at index {first:,}"]
    return None


def shared_mesh(rel: str) -> Path:
    """A real mesh from the collection the repo carries (resources/meshes); a missing one fails the test."""
    path = MESHES / rel
    if not path.exists():
        pytest.fail(f"test mesh missing from the checkout: {path}")
    return path


def differing_files(left: Path, right: Path, rels) -> list[str]:
    """The paths among `rels` whose bytes differ under `left` and `right` (or that one side lacks).

    Compared by sha256 so a failure names the files: pytest's own diff of two multi-megabyte byte
    strings is quadratic and runs for hours.
    """
    import hashlib

    def digest(path: Path):
        return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None

    return [str(rel) for rel in rels if digest(left / rel) is None or digest(left / rel) != digest(right / rel)]


def tool_env() -> dict:
    """Environment for subprocesses: this interpreter's bin dir first, so `tritex` and `snakemake` resolve."""
    env = snakemake_runner.tool_env()
    env.setdefault("PYOPENGL_PLATFORM", "osmesa")
    return env


def run_snakemake(workdir: Path, *args, check=True, timeout=1200) -> subprocess.CompletedProcess:
    proc = snakemake_runner.run_snakemake(workdir, *args, env=tool_env(), timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"snakemake failed ({proc.returncode}):\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}")
    return proc


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture(scope="module")
def normalized_fish(tmp_path_factory):
    """A folder holding fish3 normalized, as the workflow's first stage writes it: n.glb and n.json."""
    from tritex.geometry.stages import normalize_file

    tmp = tmp_path_factory.mktemp("fish")
    normalize_file(shared_mesh("fish/quaternius_fish3.glb"), tmp / "n.glb", tmp / "n.json")
    return tmp
