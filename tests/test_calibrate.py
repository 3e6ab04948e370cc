"""The calibration figure (benchmarks/calibrate.py): measured, recorded in every results file of the same
run, and quoted by the README's blocks as multiples; and the demo benchmark's rerun of a job alone."""

import json
import sys

import pytest

from conftest import REPO

sys.path.insert(0, str(REPO / "benchmarks"))
import calibrate  # noqa: E402
import render_readme  # noqa: E402
import reporting  # noqa: E402
import workflow_runs  # noqa: E402


def test_calibrate_returns_positive_parts_that_add_up():
    measured = calibrate.calibrate(2, repeats=1)  # the workload once (a few seconds), in its own interpreter
    assert set(measured) == {"seconds", "torch_s", "eigsh_s", "cpu", "threads"}
    assert measured["torch_s"] > 0 and measured["eigsh_s"] > 0
    assert measured["seconds"] == pytest.approx(measured["torch_s"] + measured["eigsh_s"], abs=2e-3)
    assert measured["threads"] == 2 and measured["cpu"] == calibrate.cpu_model()


def test_a_results_file_records_the_runs_calibration_measured_once(tmp_path, monkeypatch):
    runs = []
    figure = {"seconds": 2.0, "torch_s": 0.8, "eigsh_s": 1.2, "cpu": calibrate.cpu_model(), "threads": 2}
    monkeypatch.setattr(reporting, "calibrate", lambda threads: runs.append(threads) or dict(figure))
    monkeypatch.setattr(reporting, "_CALIBRATION", {})
    monkeypatch.delenv("TRITEX_BENCH_RESULTS", raising=False)
    table = reporting.Table("times", [{"what": "x", "s": 302.0, "× calibration": reporting.times_calibration(302.0)}],
                            digits={"s": 0, "× calibration": 0})
    path = reporting.write_results("calibrate_test", [table], quick=True, out_dir=tmp_path)
    assert path.parent == tmp_path / "results"
    doc = json.loads(path.read_text())
    assert doc["meta"]["calibration"] == figure
    assert doc["tables"]["times"]["rows"] == [["x", "302", "151"]]
    machine = reporting.machine_markdown()
    assert "| calibration (benchmarks/calibrate.py) | 2.00 s (torch 0.80 s on 2 threads + eigsh 1.20 s on 1)" in machine
    assert runs == [2]  # one measurement for the whole run


def test_the_workload_runs_with_a_jobs_threads_whatever_the_caller_set(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "7")
    monkeypatch.setenv("OMP_WAIT_POLICY", "PASSIVE")
    env = calibrate.job_environment(2)
    assert env["OMP_NUM_THREADS"] == env["MKL_NUM_THREADS"] == "2"
    assert "OMP_WAIT_POLICY" not in env and env["GOMP_SPINCOUNT"] == "10000"


def _doc(calibration=None):
    """A demo results file as bench_demo writes it now (with `calibration`), or as it did before."""
    meta = {"date": "2026-12-16", "machine": "m", "cpu": "Intel(R) Xeon(R) Processor", "load_average": "0.1 0.1 0.1",
            "command": "benchmarks/bench_demo.py"}
    values = {"jobs": 3, "wall_s": 654.0, "train_s": {"blub": 302.0}}
    if calibration:
        meta["calibration"] = calibration
        values["alone_ratio"] = {"blub": 1.08}
    return {"demo": {"source": "measured by x", "meta": meta, "tables": {}, "values": values}}


def test_readme_blocks_quote_multiples_only_where_the_run_recorded_a_calibration():
    plain = render_readme.render_block("demo", _doc())
    assert "calibration" not in plain and "in 10 min 54 s (2026-12-16" in plain and "blub 302 s)" in plain
    with pytest.raises(render_readme.Missing):
        render_readme.render_block("demo.calibration", _doc())
    figure = {"seconds": 2.0, "torch_s": 0.8, "eigsh_s": 1.2, "cpu": "Intel(R) Xeon(R) Processor", "threads": 2}
    scaled = render_readme.render_block("demo", _doc(figure))
    assert "10 min 54 s (327× calibration)" in scaled and "blub 302 s (151×)" in scaled and "1.08x" in scaled
    assert "calibration 2.00 s" in render_readme.render_block("demo.meta", _doc(figure))
    assert "2.00 s" in render_readme.render_block("demo.calibration", _doc(figure))


def test_a_job_rerun_alone_writes_only_under_the_scratch_folder(tmp_path):
    work, scratch = tmp_path / "work", tmp_path / "scratch"
    (work / "results" / "models").mkdir(parents=True)
    job = {"job": "train/fish/blub", "outputs": ["results/models/blub.pt"], "logs": ["results/logs/train/fish/blub.log"],
           "command": "echo $OMP_NUM_THREADS > results/models/blub.pt; echo done --threads 3 > results/logs/train/fish/blub.log 2>&1"}
    assert workflow_runs.run_alone(work, job, scratch) > 0
    assert (scratch / "results/models/blub.pt").read_text() == "3\n"
    assert (scratch / "results/logs/train/fish/blub.log").exists()
    assert not list((work / "results").rglob("*.*"))
    with pytest.raises(RuntimeError):
        workflow_runs.run_alone(work, dict(job, command="echo hi > elsewhere.pt"), scratch)
