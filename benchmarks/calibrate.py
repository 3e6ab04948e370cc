"""A fixed CPU workload, timed, so a time measured on one machine can be read on another.

    .venv/bin/python benchmarks/calibrate.py [--threads 2] [--repeats 3]

The workload is two parts, each the kind of work the pipeline's jobs spend their time on:
  torch   36 rounds of a 3x3 conv2d (4 x 32 x 96 x 96, 32 -> 32 channels) and a 1024² matmul, fp32,
          on `threads` intra-op threads (the training step's kind of work);
  eigsh   the 30 eigenpairs nearest zero of the 5-point Laplacian of a 170 x 160 grid (27,200
          nodes), shift-invert at sigma -0.01 from a fixed start vector, on one thread (the
          geometric features' kind of work, and the workflow's feature jobs run on one thread; two
          BLAS threads on vectors this short took 0.8-5.7 s on a loaded 2-core machine, one 1.5-1.9 s).
Each part runs in a fresh interpreter whose thread variables are those a `tritex` job of its
threads gets (`tritex.runtime.threads.environment`: the counts and the short OpenMP spin), whatever
the calling process set, so every benchmark measures the same thing. Each part is timed `REPEATS`
times (torch after one untimed round: oneDNN picks its kernels on first use); the figure is the
sum of the two parts' medians: 1.8-4.0 s on a 2-core Intel Xeon while other tests ran on it (the
whole call, interpreter starts included, about 10 s). Every results file (benchmarks/reporting.py) records the figure of its own
run, and the README quotes times as multiples of it.

The workload and its sizes are fixed for good: changing any of them invalidates every multiple
recorded so far.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import benchenv  # noqa: F401  (puts the repository on sys.path, for tritex)

REPEATS = 3
EXPLANATION = ("Times in the README are given as multiples of this figure; multiply by your own to know what to "
               "expect on your machine.")


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo ("unknown" where there is none)."""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return "unknown"


def torch_part(threads: int, rounds: int = 36) -> float:
    """Seconds of the torch rounds (seeded inputs, the same every run)."""
    import torch

    torch.set_num_threads(threads)
    generator = torch.Generator().manual_seed(0)
    images = torch.randn(4, 32, 96, 96, generator=generator)
    kernel = torch.randn(32, 32, 3, 3, generator=generator) * 0.05
    left, right = torch.randn(1024, 1024, generator=generator), torch.randn(1024, 1024, generator=generator)
    start = time.perf_counter()
    for _ in range(rounds):
        torch.nn.functional.conv2d(images, kernel, padding=1)
        torch.mm(left, right)
    return time.perf_counter() - start


def grid_laplacian(rows: int = 170, cols: int = 160):
    """The 5-point Laplacian of a rows x cols grid with zero boundary: positive definite, and its sides
    differ so that no eigenvalue is double (ARPACK then converges in the same way every run)."""
    import numpy as np
    import scipy.sparse as sp

    def path(n):
        return sp.diags([-np.ones(n - 1), 2 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1])

    return (sp.kron(path(rows), sp.identity(cols)) + sp.kron(sp.identity(rows), path(cols))).tocsc()


def eigsh_part() -> float:
    """Seconds of the shift-invert eigen-solve, from a seeded start vector."""
    import numpy as np
    from scipy.sparse.linalg import eigsh

    laplacian = grid_laplacian()
    start_vector = np.random.default_rng(0).standard_normal(laplacian.shape[0])
    start = time.perf_counter()
    eigsh(laplacian, k=30, sigma=-0.01, v0=start_vector)
    return time.perf_counter() - start


def measure(part: str, threads: int, repeats: int = REPEATS) -> float:
    """One part's median seconds in this process (`calibrate` runs each in a clean one)."""
    if part == "torch":
        torch_part(threads, rounds=1)
        return statistics.median(torch_part(threads) for _ in range(repeats))
    return statistics.median(eigsh_part() for _ in range(repeats))


def job_environment(threads: int) -> dict:
    """This process's environment with the thread variables of a `tritex` job of `threads` threads,
    whatever the caller set: the calibration must not follow the benchmark's own thread set-up."""
    from tritex.runtime.threads import RECORDED, environment

    return environment(threads, {k: v for k, v in os.environ.items() if k not in RECORDED})


def _measure_in_child(part: str, threads: int, repeats: int) -> float:
    proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--measure", part, "--threads", str(threads),
                           "--repeats", str(repeats)], env=job_environment(threads), capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"calibration ({part}) failed:\n{proc.stderr[-3000:]}")
    return float(json.loads(proc.stdout.strip().splitlines()[-1]))


def calibrate(threads: int = 2, repeats: int = REPEATS) -> dict:
    """The calibration figure: the workload's seconds (the sum of its parts' medians over `repeats`),
    each part in a fresh interpreter with a job's thread environment (torch on `threads`, eigsh on
    one); the CPU it ran on and the torch part's thread count."""
    torch_s = _measure_in_child("torch", threads, repeats)
    eigsh_s = _measure_in_child("eigsh", 1, repeats)
    return {"seconds": round(torch_s + eigsh_s, 3), "torch_s": round(torch_s, 3), "eigsh_s": round(eigsh_s, 3),
            "cpu": cpu_model(), "threads": int(threads)}


def describe(calibration: dict) -> str:
    """One line: the figure, its parts, CPU and threads."""
    return (f"{calibration['seconds']:.2f} s (torch {calibration['torch_s']:.2f} s on {calibration['threads']} threads "
            f"+ eigsh {calibration['eigsh_s']:.2f} s on 1) on {calibration['cpu']}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--threads", type=int, default=2, help="the torch part's threads (default 2, as the README's figures)")
    p.add_argument("--repeats", type=int, default=REPEATS, help=f"timed rounds of each part, the median kept (default {REPEATS})")
    p.add_argument("--measure", choices=["torch", "eigsh"], help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.measure:
        print(json.dumps(measure(a.measure, a.threads, a.repeats)), flush=True)
        return 0
    print("calibration:", describe(calibrate(a.threads, a.repeats)))
    print(EXPLANATION)
    return 0


if __name__ == "__main__":
    sys.exit(main())
