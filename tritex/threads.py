"""CPU thread settings of a job: thread counts and the OpenMP wait policy, set before torch starts.

A job is given `threads` cores (the Snakemake rule's `threads`, which reaches the command line as
`--threads`). Torch's CPU kernels run on an OpenMP pool (libgomp in the pip wheels) whose threads,
by default, spin for a while at every barrier waiting for the next kernel. On idle cores that saves
a wake-up; when another process holds one of the cores, a spinning thread takes the core from the
thread that has work, and a training step of many small kernels ran 5-50x slower. Passive waiting
(`OMP_WAIT_POLICY=PASSIVE`, `GOMP_SPINCOUNT=0` for libgomp, `KMP_BLOCKTIME=0` for Intel's runtime)
makes an idle pool thread sleep at once. OpenMP reads these when the runtime loads, i.e. when torch
is imported, so `configure` must run before `import torch`; the CLI calls it first thing.

A value the user set in the environment is kept (`setdefault`), except the thread counts, which
follow `--threads` when it is given.
"""

from __future__ import annotations

import os
import sys

THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
PASSIVE_WAIT = {"OMP_WAIT_POLICY": "PASSIVE", "GOMP_SPINCOUNT": "0", "KMP_BLOCKTIME": "0"}
RECORDED = THREAD_VARS + tuple(PASSIVE_WAIT)


def environment(threads: int | None = None, base: dict | None = None, passive: bool = True) -> dict:
    """`base` (default os.environ) with the thread counts set to `threads` and the passive wait policy."""
    env = dict(os.environ if base is None else base)
    if threads:
        for var in THREAD_VARS:
            env[var] = str(int(threads))
    if passive:
        for key, value in PASSIVE_WAIT.items():
            env.setdefault(key, value)
    return env


def configure(threads: int | None = None, passive: bool = True) -> None:
    """Set this process's thread environment; call before torch (or numpy's BLAS) is imported.

    If torch is already loaded its OpenMP runtime has read the old environment: the counts are
    still applied through torch (`apply_torch`), the wait policy is not.
    """
    os.environ.update(environment(threads, passive=passive))
    if "torch" in sys.modules:
        apply_torch(threads)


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
