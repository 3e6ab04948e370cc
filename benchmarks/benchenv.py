"""Where the benchmarks run: the repository's paths, child processes' environment, thread caps and the
arguments every benchmark shares.

Importing it puts the repository on sys.path, so a script beside it (run as
`python benchmarks/bench_x.py`, which puts benchmarks/ on sys.path) can then import `tritex`.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

MESHES = REPO / "resources" / "meshes"
DEMO = REPO / "resources" / "demo"
BENCH_DIR = REPO / "results" / "bench"
# The committed results README.md's figures are rendered from (benchmarks/render_readme.py).
RESULTS_DIR = REPO / "benchmarks" / "results"
VENV_BIN = Path(sys.executable).parent


def thread_env(threads: int | None = None, base: dict | None = None) -> dict:
    """Environment for child processes: the venv's tools first on PATH, offscreen GL, thread caps."""
    from tritex.runtime.threads import environment

    env = environment(threads, base, wait={})
    env["PATH"] = str(VENV_BIN) + os.pathsep + env.get("PATH", "")
    env.setdefault("PYOPENGL_PLATFORM", "osmesa")
    return env


def set_threads(threads: int) -> None:
    """Cap this process's BLAS/OpenMP and torch threads (call before heavy imports where possible; numpy's OpenBLAS,
    loaded by the benchmarks' imports, is capped in place by `cap_loaded_pools`)."""
    from tritex.runtime.threads import cap_loaded_pools, environment

    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    os.environ.update(environment(threads, wait={}))
    cap_loaded_pools(threads)
    import torch

    torch.set_num_threads(threads)


def parser(doc: str, name: str) -> argparse.ArgumentParser:
    """The arguments every benchmark shares: --quick, --threads, --out (default results/bench)."""
    p = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="tiny sizes and steps (under 2 minutes), for checking the script")
    p.add_argument("--threads", type=int, default=2, help="CPU threads for torch and BLAS (default 2)")
    p.add_argument("--out", default=str(BENCH_DIR), help=f"output folder for {name}.md/.csv/.png (default results/bench)")
    return p
