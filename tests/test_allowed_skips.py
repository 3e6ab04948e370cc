"""The CI rule on skips (tests/allowed_skips.py): with CI=true only a CUDA skip passes."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from allowed_skips import ALLOWED_SKIPS, allowed

HERE = Path(__file__).resolve().parent


def run_pytest(tmp_path: Path, body: str, ci: bool) -> subprocess.CompletedProcess:
    (tmp_path / "test_tiny.py").write_text(body)
    (tmp_path / "pytest.ini").write_text("[pytest]\n")  # rootdir here: not this repo's addopts or conftest
    env = dict(os.environ, PYTHONPATH=str(HERE) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("CI", None)
    if ci:
        env["CI"] = "true"
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "allowed_skips", "-p", "no:cacheprovider", str(tmp_path)]
    return subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)


SKIPS = """
import pytest

def test_passes():
    pass

def test_tool_missing():
    pytest.skip("validator not installed")
"""


def test_a_skip_fails_ci_and_is_named(tmp_path):
    proc = run_pytest(tmp_path, SKIPS, ci=True)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "SKIP NOT ALLOWED" in proc.stdout and "test_tiny.py::test_tool_missing" in proc.stdout, proc.stdout


def test_a_skip_is_only_reported_outside_ci(tmp_path):
    proc = run_pytest(tmp_path, SKIPS, ci=False)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "test_tiny.py::test_tool_missing" in proc.stdout


def test_a_module_level_skip_fails_ci(tmp_path):
    proc = run_pytest(tmp_path, "import pytest\npytest.importorskip('no_such_module_here')\n\ndef test_x():\n    pass\n", ci=True)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "test_tiny.py" in proc.stdout and "SKIP NOT ALLOWED" in proc.stdout


def test_a_cuda_skip_passes_ci(tmp_path):
    body = "import pytest\n\n@pytest.mark.skipif(True, reason='needs a CUDA device')\ndef test_gpu():\n    pass\n\ndef test_cpu():\n    pass\n"
    proc = run_pytest(tmp_path, body, ci=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "1 passed, 1 skipped" in proc.stdout


@pytest.mark.parametrize("reason, ok", [("needs a CUDA device", True), ("no CUDA", True), ("cudan't", False), ("gltf-validator missing", False)])
def test_allowed_reasons(reason, ok):
    assert ALLOWED_SKIPS and allowed(reason) is ok
