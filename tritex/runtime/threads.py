"""CPU thread settings of a job: thread counts and the OpenMP wait policy, set before torch starts.

A job is given `threads` cores (the Snakemake rule's `threads`, which reaches the command line as
`--threads`). Torch's CPU kernels run on an OpenMP pool (libgomp in the pip wheels) whose threads,
by default, spin for a while (300,000 spins) at every barrier waiting for the next kernel. On idle
cores that saves a wake-up; when another process holds one of the cores, a spinning thread takes
the core from the thread that has work, and a training step of many small kernels ran 3-50x
slower. Passive waiting (`OMP_WAIT_POLICY=PASSIVE`) keeps 2 threads steady under load but costs
1.5-2x on idle cores; one thread is steady and, on a loaded machine, as fast as two. So the CLI sets
a short spin (`SHORT_SPIN`: GOMP_SPINCOUNT=10,000, KMP_BLOCKTIME=1 ms for Intel's runtime), and
training runs a `ThreadTuner` that keeps whichever of N and 1 threads is faster at the moment
(bench_train_load.py compares the settings). OpenMP reads these variables when its runtime loads,
i.e. when torch is imported, so `configure` must run before `import torch`; the CLI calls it first
thing.

A value the user set in the environment is kept (`setdefault`), except the thread counts, which
follow `--threads` when it is given.
"""

from __future__ import annotations

import os
import sys

THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
PASSIVE_WAIT = {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "0", "KMP_BLOCKTIME": "0"}
# What the CLI sets: a short spin (libgomp's default is 300,000 spins; 10,000 keeps most of the speed
# of spinning on idle cores, and a waiting thread then sleeps); `ThreadTuner` handles a loaded machine.
SHORT_SPIN = {"GOMP_SPINCOUNT": "10000", "KMP_BLOCKTIME": "1"}
WAIT_VARS = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "KMP_BLOCKTIME")
RECORDED = THREAD_VARS + WAIT_VARS


def environment(threads: int | None = None, base: dict | None = None, wait: dict | None = None) -> dict:
    """`base` (default os.environ) with the thread counts set to `threads` and the wait policy `wait`
    (default SHORT_SPIN; {} leaves OpenMP's own) where `base` sets none."""
    env = dict(os.environ if base is None else base)
    if threads:
        for var in THREAD_VARS:
            env[var] = str(int(threads))
    if not any(var in env for var in WAIT_VARS):
        env.update(SHORT_SPIN if wait is None else wait)
    return env


def configure(threads: int | None = None, wait: dict | None = None) -> None:
    """Set this process's thread environment; call before torch (or numpy's BLAS) is imported.

    If torch is already loaded its OpenMP runtime has read the old environment: the counts are
    still applied through torch (`apply_torch`), and to pools already loaded (`cap_loaded_pools`);
    the wait policy is not.
    """
    os.environ.update(environment(threads, wait=wait))
    cap_loaded_pools(threads)
    if "torch" in sys.modules:
        apply_torch(threads)


def cap_loaded_pools(threads: int | None) -> None:
    """BLAS and OpenMP pools already loaded (numpy's OpenBLAS, once numpy is imported) sized to `threads`, through
    threadpoolctl: the environment reaches only libraries loaded after it. Two benchmark processes of one thread each,
    side by side, each kept a second BLAS thread spinning without this, and ran several times slower."""
    if threads and "numpy" in sys.modules:
        from threadpoolctl import threadpool_limits

        threadpool_limits(int(threads))


def apply_torch(threads: int | None) -> None:
    """Torch's intra-op and inter-op pools sized to the job's threads (the latter only before first use)."""
    if not threads:
        return
    import torch

    torch.set_num_threads(int(threads))
    if torch.get_num_interop_threads() != int(threads):
        try:
            torch.set_num_interop_threads(int(threads))
        except RuntimeError:  # already started in this process: it can be set only once
            pass


def settings() -> dict:
    """What this process runs with, as plain values: torch's pool sizes and the recorded variables."""
    import torch

    return {"torch_threads": int(torch.get_num_threads()), "interop_threads": int(torch.get_num_interop_threads()),
            **{var: os.environ.get(var, "") for var in RECORDED}}


class ThreadTuner:
    """Picks the faster of `threads` and 1 intra-op threads while training, again and again.

    With a spinning OpenMP wait, 2 threads on 2 idle cores are the fastest; when another process
    takes a core they thrash (3-4x slower, and worse with spin-forever policies), while one thread
    runs at its own speed. Passive waiting keeps 2 threads steady but costs 1.5-2x on idle cores.
    So every `every` steps the trainer runs `probe` steps at each count, and keeps the faster one
    until the next probe: idle machines get both cores, loaded ones one. The probe steps are
    ordinary training steps (only the thread count differs), so nothing is wasted but the slower
    probe. Steps vary in cost (random views), so one thread must be `margin` faster to be chosen:
    on idle cores N threads win by less than a loaded machine favours one thread, and a 4-step
    probe without the margin kept picking one thread on idle cores (bench_train_load.py gives both
    ratios). `choices` records (step, threads) each time the count changes.
    """

    def __init__(self, threads: int, every: int = 100, probe: int = 6, margin: float = 0.85):
        self.options = [int(threads), 1] if threads and int(threads) > 1 else []
        self.every, self.probe, self.margin = int(every), int(probe), float(margin)
        self.times: dict[int, list[float]] = {}
        self.choices: list[tuple[int, int]] = []

    def _set(self, threads: int, step: int) -> None:
        import torch

        if threads != torch.get_num_threads():
            torch.set_num_threads(threads)
            self.choices.append((int(step), int(threads)))

    def before(self, ran: int, step: int) -> None:
        """Call before a training step; `ran` counts the steps of this run, `step` is the global one."""
        if not self.options:
            return
        phase = ran % self.every
        if phase < self.probe * len(self.options):
            self._set(self.options[phase // self.probe], step)
        elif phase == self.probe * len(self.options) and self.times:
            # the first step after a switch wakes the pool: judge each count by its later steps
            def typical(times):
                later = sorted(times[1:] or times)
                return later[len(later) // 2]

            many, one = (typical(self.times[t]) if t in self.times else float("inf") for t in self.options)
            self.times = {}
            self._set(self.options[1] if one < self.margin * many else self.options[0], step)

    def after(self, ran: int, seconds: float) -> None:
        """Call after the step with its wall time."""
        if self.options and ran % self.every < self.probe * len(self.options):
            import torch

            self.times.setdefault(torch.get_num_threads(), []).append(seconds)
