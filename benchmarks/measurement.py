"""Timing and peak memory: one call, the median of repeated calls, stages of an in-process benchmark, a command.

Peak memory is the process's own VmHWM from /proc/self/status. `reset_peak_rss` clears it
(`/proc/self/clear_refs`, value 5), so each stage of an in-process benchmark gets its own peak;
a command line run is measured in a fresh interpreter (`measure_command`), whose VmHWM belongs
to that process image alone. Snakemake jobs are measured by Snakemake's benchmark TSVs
(`workflow_runs.job_benchmarks`).
"""

from __future__ import annotations

import contextlib
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchenv import thread_env


def timed(fn, *args, **kwargs):
    """(result, seconds) of one call."""
    start = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - start


def median_time(fn, repeats: int, warmup: int = 1) -> tuple[float, list[float]]:
    """Median seconds of `repeats` calls after `warmup` untimed ones, and all the times."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), times


def _status_mb(field: str, pid: str = "self") -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"{field} not in /proc/{pid}/status")


def peak_rss_mb() -> float:
    """Peak resident memory of this process (VmHWM), MB."""
    return _status_mb("VmHWM")


def rss_mb() -> float:
    return _status_mb("VmRSS")


def reset_peak_rss() -> bool:
    """Reset VmHWM to the current RSS so the next peak is a stage's own; False where refused."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


class Stages:
    """Rows of (stage, seconds, peak RSS MB) for one in-process benchmark.

    `with stages("name"): ...` times the block; the peak is the process's VmHWM during it
    (reset first, so it includes what was already resident but not earlier stages' peaks).
    """

    def __init__(self):
        self.rows: list[dict] = []

    @contextlib.contextmanager
    def __call__(self, name: str, **extra):
        reset_peak_rss()
        start = time.perf_counter()
        yield
        seconds = time.perf_counter() - start
        self.rows.append({"stage": name, "seconds": seconds, "peak_rss_mb": peak_rss_mb(), **extra})
        print(f"# {name}: {seconds:.2f} s", file=sys.stderr, flush=True)

    def add(self, name: str, seconds: float, peak_mb: float | None = None, **extra) -> None:
        self.rows.append({"stage": name, "seconds": seconds, "peak_rss_mb": peak_mb, **extra})
        print(f"# {name}: {seconds:.2f} s", file=sys.stderr, flush=True)

    def seconds(self, name: str) -> float:
        return next(r["seconds"] for r in self.rows if r["stage"] == name)


# A fresh interpreter that runs a module's main(argv) and reports its own wall time and VmHWM.
_MEASURE = r"""
import json, sys, time
out, module, argv = sys.argv[1], sys.argv[2], sys.argv[3:]
start = time.perf_counter()
rc = 0
try:
    sys.argv = [module, *argv]
    mod = __import__(module, fromlist=["main"])
    rc = mod.main(argv) or 0
except SystemExit as exc:
    rc = exc.code if isinstance(exc.code, int) else 1
seconds = time.perf_counter() - start
hwm = next(int(l.split()[1]) / 1024 for l in open("/proc/self/status") if l.startswith("VmHWM:"))
json.dump({"rc": rc, "inner_seconds": seconds, "peak_rss_mb": hwm}, open(out, "w"))
sys.exit(rc)
"""


def measure_command(module: str, argv: list[str], threads: int | None = None, cwd=None, check: bool = True) -> dict:
    """Run `python -m module argv` in a fresh process: wall seconds (with interpreter start and
    imports, what a user waits for), the module's own seconds, the process's peak RSS, its stdout and
    its stderr. `check=False` measures a run that is meant to fail (a refused input) too."""
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as fh:
        report = fh.name
    try:
        start = time.perf_counter()
        proc = subprocess.run([sys.executable, "-c", _MEASURE, report, module, *map(str, argv)],
                              env=thread_env(threads), cwd=cwd, capture_output=True, text=True)
        wall = time.perf_counter() - start
        if check and proc.returncode != 0:
            raise RuntimeError(f"{module} {' '.join(map(str, argv))} failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
        result = json.loads(Path(report).read_text())
    finally:
        Path(report).unlink(missing_ok=True)
    return {"seconds": wall, "stdout": proc.stdout, "stderr": proc.stderr, **result}
