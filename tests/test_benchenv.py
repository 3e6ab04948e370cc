"""The benchmarks' thread cap (benchmarks/benchenv.py): it must reach BLAS pools already loaded, since the
benchmarks import numpy before they parse --threads."""

import json
import subprocess
import sys

from conftest import REPO

PROBE = """
import json, sys
sys.path.insert(0, {benchmarks!r})
import numpy, threadpoolctl, benchenv
before = max(p["num_threads"] for p in threadpoolctl.threadpool_info() if p["user_api"] == "blas")
benchenv.set_threads(1)
after = max(p["num_threads"] for p in threadpoolctl.threadpool_info() if p["user_api"] == "blas")
print(json.dumps([before, after]))
"""


def test_set_threads_caps_a_blas_pool_loaded_before_it():
    env = {"PATH": "/usr/bin:/bin", "OPENBLAS_NUM_THREADS": "2", "OMP_NUM_THREADS": "2"}  # numpy's pool opens with two
    out = subprocess.run([sys.executable, "-c", PROBE.format(benchmarks=str(REPO / "benchmarks"))], env=env,
                         capture_output=True, text=True, check=True, timeout=120)
    before, after = json.loads(out.stdout.strip().splitlines()[-1])
    assert (before, after) == (2, 1)
