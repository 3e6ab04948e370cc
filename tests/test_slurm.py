"""The workflow on a real Slurm cluster: scripts/slurm_local.sh starts munge, MariaDB, slurmdbd,
slurmctld and one slurmd on this machine, and Snakemake runs through the slurm executor with the
shipped profiles/slurm (only partition and account filled in).

- a clean run: sacct lists every job with the resources its rule declares, and the outputs match a
  local run of the same project (features and weights byte for byte, texture within tolerance);
- a run with faults: Slurm kills the training job at its time limit, cut short once the job has
  written a partial checkpoint, and the retry resumes from that checkpoint; a transfer job
  cancelled with scancel midway is retried; the run completes.

The cluster must start: a failure to start it fails the test, it is never skipped. About ten
minutes on two shared cores: python -m pytest -q -m slow tests/test_slurm.py (-s prints timings).
"""

import os
import re
import shutil
import socket
import subprocess
import threading
import time
from collections import Counter
from pathlib import Path

import h5py
import numpy as np
import pytest
import snakemake_executor_plugin_slurm  # noqa: F401  (missing, it fails here instead of skipping in test_cluster)
import trimesh
import yaml

from conftest import REPO, differing_files, run_snakemake, tool_env
from tritex.runtime.snakemake_runner import snakemake_command
from test_cluster import SLURM_PROFILE, TRANSFER, assert_same_weights, checkpoint, tiny_project

pytestmark = pytest.mark.slow

SLURM_LOCAL = REPO / "scripts" / "slurm_local.sh"
MODEL = "results/models/fish/clownfish.pt"
# What each rule declares for the tiny project on the cpu preset: (cpus, mem_mb on attempt 1, minutes).
DECLARED = {
    "normalize": (1, 2000, 10), "simplify": (1, 2000, 10), "augment": (1, 1000, 5), "features": (1, 3000, 60),
    "features_augmented": (1, 3000, 60), "train": (2, 6000, 30), "transfer": (1, 4000, 30),
}
# The fault run must still be training when Slurm next checks time limits (every 30 s, then up to
# KillWait before the kill) after its first partial checkpoint. Its step count is sized from this
# machine's measured step rate, never fixed: a fixed 200 steps finished in 7 s on a fast idle
# machine, before Slurm looked, and the retry had nothing to resume.
FAULT_TRAIN_SECONDS = 120
CHECKPOINT_EVERY = 5


def free_port_base(count=4) -> int:
    """The first of `count` consecutive free TCP ports on 127.0.0.1, away from Slurm's defaults."""
    for base in range(21000 + os.getpid() % 5000, 65000, 7):
        try:
            socks = []
            for port in range(base, base + count):
                s = socket.socket()
                socks.append(s)
                s.bind(("127.0.0.1", port))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free ports")


def daemon_pids(state: Path) -> list[int]:
    return [int(p.read_text()) for p in (state / "run").glob("*.pid") if p.read_text().strip()]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A running single-node cluster; its environment (SLURM_CONF) for Snakemake and the Slurm commands."""
    state = tmp_path_factory.mktemp("slurm")
    env = tool_env()
    env["SLURM_LOCAL_PORT"] = str(free_port_base())
    start = subprocess.run(["bash", str(SLURM_LOCAL), "start", str(state)], env=env, capture_output=True, text=True, timeout=300)
    if start.returncode != 0:
        subprocess.run(["bash", str(SLURM_LOCAL), "stop", str(state)], env=env, timeout=120)
        pytest.fail(f"could not start the Slurm cluster: {start.stderr.strip()}")
    env["SLURM_CONF"] = re.search(r"SLURM_CONF=(\S+)", start.stdout)[1]
    env["PATH"] = f"{state / 'bin'}{os.pathsep}{env['PATH']}"
    pids = daemon_pids(state)
    assert len(pids) == 5, pids
    try:
        yield env
    finally:
        subprocess.run(["bash", str(SLURM_LOCAL), "stop", str(state)], env=env, timeout=180)
        left = [pid for pid in pids if Path(f"/proc/{pid}").exists() and "zombie" not in Path(f"/proc/{pid}/status").read_text()]
        assert not left, f"daemons still running after stop: {left}"
        assert sorted(p.name for p in state.iterdir()) == ["logs"]


def slurm_profile(root: Path) -> Path:
    """profiles/slurm with its commented partition and account lines switched on for this cluster."""
    text = (SLURM_PROFILE / "config.yaml").read_text()
    for key in ("slurm_partition", "slurm_account"):
        text, n = re.subn(rf"^(\s*)# {key}: .*$", rf'\g<1>{key}: "tritex"', text, flags=re.M)
        assert n == 1, key
    profile = root / "profile"
    profile.mkdir()
    (profile / "config.yaml").write_text(text)
    return profile


def snakemake_slurm(work: Path, profile: Path, target: str) -> list[str]:
    return snakemake_command(work, target, "--workflow-profile", profile, "--configfile", work / "config.yaml")


def run_id_of(proc: subprocess.CompletedProcess) -> str:
    """The SLURM run ID (every job's name) of a Snakemake run that must have succeeded."""
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-6000:]
    return re.search(r"SLURM run ID: (\S+)", out)[1]


def sacct(env, run_id: str) -> list[dict]:
    """The run's Slurm jobs (allocations, not steps) as sacct reports them, in submission order."""
    fields = "JobIDRaw,Comment,ReqCPUS,ReqMem,Timelimit,State"
    out = subprocess.run(["sacct", "-X", "-P", "-n", "--name", run_id, "-S", "now-1days", "-o", fields],
                         env=env, capture_output=True, text=True, check=True, timeout=60).stdout
    rows = [dict(zip(fields.split(","), line.split("|"))) for line in out.splitlines() if line]
    for row in rows:
        row["rule"] = re.match(r"rule_([a-z_]+?)(_wildcards_|$)", row["Comment"])[1]
    return sorted(rows, key=lambda r: int(r["JobIDRaw"]))


@pytest.fixture(scope="module")
def runs(cluster, tmp_path_factory):
    """The tiny project run locally (--cores 2) and through Slurm; wall times printed for the README."""
    local = tiny_project(tmp_path_factory.mktemp("local"))
    t0 = time.monotonic()
    run_snakemake(local, TRANSFER, "--cores", "2", "--configfile", str(local / "config.yaml"), timeout=900)
    t_local = time.monotonic() - t0

    work = tiny_project(tmp_path_factory.mktemp("slurm-run"))
    t0 = time.monotonic()
    proc = subprocess.run(snakemake_slurm(work, slurm_profile(work.parent), TRANSFER),
                          env=cluster, capture_output=True, text=True, timeout=1500)
    t_slurm = time.monotonic() - t0
    run_id = run_id_of(proc)
    print(f"\nwall time, tiny project: local --cores 2 {t_local:.0f} s, slurm executor {t_slurm:.0f} s")
    return local, work, sacct(cluster, run_id)


def test_every_job_ran_in_slurm_with_its_declared_resources(runs):
    _, _, jobs = runs
    counts = {}
    for job in jobs:
        counts[job["rule"]] = counts.get(job["rule"], 0) + 1
        cpus, mem_mb, minutes = DECLARED[job["rule"]]
        assert job["State"] == "COMPLETED", job
        assert (int(job["ReqCPUS"]), job["ReqMem"], job["Timelimit"]) == (cpus, f"{mem_mb}M", f"{minutes // 60:02d}:{minutes % 60:02d}:00"), job
    assert counts == {"normalize": 2, "simplify": 2, "augment": 1, "features": 2, "features_augmented": 1, "train": 1, "transfer": 1}


def test_outputs_match_the_local_run(runs):
    local, work, _ = runs
    assert differing_files(local, work, ("results/features/clownfish.h5", "results/features/shark.h5",
                                         "results/features/augmented/clownfish/0.h5", "results/normalized/shark.json",
                                         "results/augmented/clownfish/0.json")) == []
    with h5py.File(work / "results/features/shark.h5") as fh:
        assert fh["features"].shape[0] == fh["vertices"].shape[0] > 0
    assert_same_weights(local / MODEL, work / MODEL)
    a = trimesh.load(local / TRANSFER, force="mesh")
    b = trimesh.load(work / TRANSFER, force="mesh")
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    ta = np.asarray(a.visual.material.baseColorTexture, dtype=float)
    tb = np.asarray(b.visual.material.baseColorTexture, dtype=float)
    assert ta.shape == tb.shape and ta.shape[0] > 0 and np.abs(ta - tb).mean() < 1.0


def squeue(env) -> list[tuple[str, str, str]]:
    """(job id, comment, state) of every queued or running job."""
    out = subprocess.run(["squeue", "-h", "-o", "%i|%k|%T"], env=env, capture_output=True, text=True, timeout=60).stdout
    return [tuple(line.split("|")) for line in out.splitlines() if line]


def inject_faults(env, partial: Path, done: threading.Event, log: list):
    """Once the first training job has written its partial checkpoint, cut its time limit to zero
    (Slurm kills it at its next check); scancel the first transfer job once it has run for two
    seconds. What was done goes to `log`."""
    limited = cancelled = None
    running_since = {}
    while not done.is_set() and not (limited and cancelled):
        for job_id, comment, state in squeue(env):
            if state != "RUNNING":
                continue
            if comment.startswith("rule_train") and limited is None and partial.exists():
                subprocess.run(["scontrol", "update", f"JobId={job_id}", "TimeLimit=0"], env=env, check=True, timeout=60)
                limited = job_id
                log.append(("time limit", job_id))
            if comment.startswith("rule_transfer") and cancelled is None:
                if time.monotonic() - running_since.setdefault(job_id, time.monotonic()) >= 2:
                    subprocess.run(["scancel", job_id], env=env, check=True, timeout=60)
                    cancelled = job_id
                    log.append(("scancel", job_id))
        time.sleep(0.5)


def fault_training(project: Path, scratch: Path) -> dict:
    """The fault run's train section: as many steps as this machine runs in FAULT_TRAIN_SECONDS,
    measured by training a copy of `project` locally for 60 steps."""
    probe = scratch / "project"
    shutil.copytree(project, probe, ignore=shutil.ignore_patterns(".snakemake", "models", "transfer"))
    config = yaml.safe_load((probe / "config.yaml").read_text())
    config["train"].update(steps=60, checkpoint_every=CHECKPOINT_EVERY)
    (probe / "config.yaml").write_text(yaml.safe_dump(config))
    run_snakemake(probe, MODEL, "--cores", "2", "--configfile", str(probe / "config.yaml"), timeout=600)
    log = (probe / "results/logs/train/fish/clownfish.log").read_text()
    steps, seconds = re.search(r"trained (\d+) steps in ([\d.]+) s", log).groups()
    rate = int(steps) / max(float(seconds), 1e-3)
    total = max(200, int(rate * FAULT_TRAIN_SECONDS) // CHECKPOINT_EVERY * CHECKPOINT_EVERY)
    print(f"\nfault run: {rate:.1f} steps/s measured, training {total} steps")
    return {"steps": total, "checkpoint_every": CHECKPOINT_EVERY}


@pytest.fixture(scope="module")
def fault_run(runs, cluster, tmp_path_factory):
    """The clean Slurm run's project without its model and transfer, trained longer, run again with faults."""
    _, clean, _ = runs
    work = tmp_path_factory.mktemp("faults") / "project"
    shutil.copytree(clean, work, ignore=shutil.ignore_patterns(".snakemake", "models", "transfer"))
    config = yaml.safe_load((work / "config.yaml").read_text())
    config["train"].update(fault_training(work, tmp_path_factory.mktemp("rate")))
    (work / "config.yaml").write_text(yaml.safe_dump(config))
    done, injected = threading.Event(), []
    partial = work / "results/models/fish/clownfish.partial.pt"
    injector = threading.Thread(target=inject_faults, args=(cluster, partial, done, injected), daemon=True)
    injector.start()
    try:
        proc = subprocess.run(snakemake_slurm(work, slurm_profile(work.parent), TRANSFER),
                              env=cluster, capture_output=True, text=True, timeout=1500)
    finally:
        done.set()
        injector.join(timeout=60)
    run_id = run_id_of(proc)
    return work, sacct(cluster, run_id), dict(injected)


def test_training_killed_at_its_time_limit_resumes_from_its_checkpoint(fault_run):
    work, jobs, injected = fault_run
    train = [j for j in jobs if j["rule"] == "train"]
    assert [j["JobIDRaw"] for j in train][0] == injected["time limit"]
    assert [(j["State"], j["ReqMem"]) for j in train] == [("TIMEOUT", "6000M"), ("COMPLETED", "12000M")]
    log = (work / "results/logs/train/fish/clownfish.log").read_text()
    steps = yaml.safe_load((work / "config.yaml").read_text())["train"]["steps"]
    resumed = int(re.search(r"resuming from \S+clownfish\.partial\.pt at step (\d+)", log)[1])
    assert 0 < resumed < steps and resumed % CHECKPOINT_EVERY == 0
    assert f"trained {steps - resumed} steps" in log
    ckpt = checkpoint(work / MODEL)
    assert [h[0] for h in ckpt["history"]] == list(range(1, steps + 1))
    assert not (work / "results/models/fish/clownfish.partial.pt").exists()


def test_cancelled_job_is_retried_and_the_run_completes(fault_run):
    work, jobs, injected = fault_run
    transfer = [j for j in jobs if j["rule"] == "transfer"]
    assert transfer[0]["JobIDRaw"] == injected["scancel"]
    assert [(j["State"].split()[0], j["ReqMem"]) for j in transfer] == [("CANCELLED", "4000M"), ("COMPLETED", "8000M")]
    mesh = trimesh.load(work / TRANSFER, force="mesh")
    assert len(mesh.faces) > 0 and mesh.visual.material.baseColorTexture is not None


def test_a_chunked_run_is_one_slurm_job_per_chunk_and_stage(cluster, tmp_path_factory):
    """Three targets in chunks of about two, the network's transfer: every chunk job of the DAG is one
    Slurm job that completed, no per-target job of a chunked target was submitted, and the targets'
    files are the chunk manifests' outputs."""
    work = tiny_project(tmp_path_factory.mktemp("slurm-chunks"))
    config = yaml.safe_load((work / "config.yaml").read_text())
    for name in ("pig", "cow"):
        shutil.copy(REPO / "resources" / "demo" / "quadrupeds" / f"{name}.glb", work / "meshes" / f"{name}.glb")
        config["categories"]["fish"]["targets"][name] = f"meshes/{name}.glb"
    config["batch"] = {"min_targets": 0, "targets": 2}
    (work / "config.yaml").write_text(yaml.safe_dump(config))
    target = "results/eval/metrics.csv"
    profile = slurm_profile(tmp_path_factory.mktemp("slurm-chunks-profile"))  # the other runs' profile folder is taken
    proc = subprocess.run(snakemake_slurm(work, profile, target), env=cluster, capture_output=True, text=True, timeout=1500)
    jobs = sacct(cluster, run_id_of(proc))
    assert all(j["State"] == "COMPLETED" for j in jobs), jobs
    rules = Counter(j["rule"] for j in jobs)
    manifests = sorted((work / "results/chunks").glob("*/*.json"))
    stages = {p.parent.name for p in manifests}
    # what metrics.csv needs of 2 chunks: 5 stages each (the network's transfer needs no correspondence)
    assert stages == {"normalize", "simplify", "features", "transfer-network", "evaluate-network"}
    assert rules["chunk"] == len(manifests) == 2 * len(stages)
    assert rules["normalize"] == rules["simplify"] == rules["features"] == 1  # the source's; the targets ran in chunks
    for t in ("shark", "pig", "cow"):
        assert (work / f"results/transfer/fish/clownfish/{t}.glb").stat().st_size > 1000
    rows = (work / "results/eval/metrics.csv").read_text().splitlines()
    assert len(rows) == 4, rows
