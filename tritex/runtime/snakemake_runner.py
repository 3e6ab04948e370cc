"""Running this repository's Snakemake workflow in a subprocess: one command line, one environment.

`tritex run` (`tritex.oneshot`, `tritex.runtime.supervise`), the tests and the benchmarks all start
Snakemake through `snakemake_command`: this interpreter's `-m snakemake`, the repository's
Snakefile and the working directory given the same way everywhere. Standard library only.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

SNAKEFILE = Path(__file__).resolve().parents[2] / "Snakefile"


def snakemake_command(workdir, *args, snakefile=SNAKEFILE) -> list[str]:
    """`python -m snakemake --snakefile SNAKEFILE --directory WORKDIR ARGS...` for this interpreter."""
    return [sys.executable, "-m", "snakemake", "--snakefile", str(snakefile), "--directory", str(workdir), *map(str, args)]


def tool_env(base: dict | None = None, **extra: str) -> dict:
    """Environment for the workflow's processes: this interpreter's bin dir first on PATH, so the
    `tritex` and `snakemake` its jobs call are this installation's; `extra` variables set on top."""
    env = dict(os.environ if base is None else base)
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    env.update(extra)
    return env


def run_snakemake(workdir, *args, env: dict | None = None, snakefile=SNAKEFILE, **kwargs) -> subprocess.CompletedProcess:
    """Run the workflow in `workdir` with `args` and wait; stdout and stderr captured as text.

    `env` defaults to `tool_env()`; other keyword arguments go to `subprocess.run` (timeout, check...).
    """
    kwargs.setdefault("capture_output", True)
    kwargs.setdefault("text", True)
    return subprocess.run(snakemake_command(workdir, *args, snakefile=snakefile), env=tool_env() if env is None else env, **kwargs)
