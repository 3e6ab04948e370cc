"""Cluster execution: jobs run as separate processes give the same files as a local run.

Two stand-ins for a cluster, both sharing only the file system with the submitting Snakemake:
- snakemake's cluster-generic executor with a submit command that starts each jobscript as its own
  detached process (setsid) and prints its id, and a status command that reads the exit code that
  process leaves; the run loads profiles/slurm (`--workflow-profile`), so its resource expressions
  are evaluated for real, and its outputs are compared with a local run;
- the real slurm executor with profiles/slurm against stand-in sbatch/sacct/srun/... commands, to
  check the sbatch options a GPU training job gets.
The two runs take one to three minutes on two cores, so those tests are marked slow.
"""

import json
import os
import re
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
import trimesh
import yaml

from conftest import DEMO, REPO, differing_files, run_snakemake, tool_env
from tritex.geometry.mesh_io import load_mesh
from tritex.runtime.snakemake_runner import snakemake_command

# Installed by scripts/setup.sh (the `cluster` extra): missing, collection fails here instead of skipping.
import snakemake_executor_plugin_cluster_generic  # noqa: E402,F401
import snakemake_executor_plugin_slurm  # noqa: E402,F401

SLURM_PROFILE = REPO / "profiles" / "slurm"
slow = pytest.mark.slow
TRANSFER = "results/transfer/fish/clownfish/shark.glb"

SUBMIT = """#!/bin/bash
# Submit: run the jobscript (last argument) as a detached process; print its id.
# Arguments before it are the job's rule, threads and resources, logged for the test.
set -eu
here="$(cd "$(dirname "$0")" && pwd)"
jobscript="${@: -1}"
mkdir -p "$here/jobs"
id="$(date +%s%N)-$RANDOM"
echo "$id ${*:1:$#-1}" >> "$here/submitted.txt"
setsid bash -c 'bash "$1" > "$2.out" 2>&1; echo $? > "$2.exit"' _ "$jobscript" "$here/jobs/$id" \\
    < /dev/null > /dev/null 2>&1 &
echo "$id"
"""

STATUS = """#!/bin/bash
# Status of a job id: running until its exit code exists, then success or failed.
here="$(cd "$(dirname "$0")" && pwd)"
exit_file="$here/jobs/$1.exit"
if [ ! -f "$exit_file" ]; then echo running
elif [ "$(cat "$exit_file")" = 0 ]; then echo success
else echo failed
fi
"""


FAKE_SLURM = r'''
"""A stand-in for the Slurm commands the snakemake slurm executor calls, for one machine.

sbatch logs its arguments, starts the --wrap command as a detached process (its own session, as a
job on a node) and prints a job id; sacct and squeue report COMPLETED/FAILED/RUNNING from the exit
code that process leaves; srun drops its options and runs the command. Everything lives beside this script.
"""
import json, os, subprocess, sys, time
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent
JOBS = HERE / "jobs"
tool = Path(sys.argv[0]).name
args = sys.argv[1:]

if tool == "sbatch":
    JOBS.mkdir(exist_ok=True)
    job_id = str(int(time.time() * 1000) % 10**9 + len(list(JOBS.glob("*.cmd"))))
    opts = dict(a.split("=", 1) if "=" in a else (a, "") for a in args if a.startswith("--"))
    wrap = opts["--wrap"]
    log = args[args.index("--output") + 1].replace("%j", job_id) if "--output" in args else os.devnull
    Path(log).parent.mkdir(parents=True, exist_ok=True)
    with open(HERE / "sbatch.jsonl", "a") as fh:
        fh.write(json.dumps({"id": job_id, "args": args}) + "\n")
    (JOBS / f"{job_id}.cmd").write_text(wrap)
    env = dict(os.environ, SLURM_JOB_ID=job_id, SLURM_JOBID=job_id)
    runner = 'bash -c "$1"; echo $? > "$2"'
    workdir = args[args.index("-D") + 1] if "-D" in args else None
    with open(log, "w") as out:
        subprocess.Popen(["bash", "-c", runner, "_", wrap, str(JOBS / f"{job_id}.exit")], cwd=workdir, env=env,
                         stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
    print(job_id)
elif tool in ("sacct", "squeue") and ("JobIdRaw,State" in " ".join(args) or "%i|%T" in " ".join(args)):
    for cmd in sorted(JOBS.glob("*.cmd")):
        exit_file = cmd.with_suffix(".exit")
        state = "RUNNING" if not exit_file.exists() else ("COMPLETED" if exit_file.read_text().strip() == "0" else "FAILED")
        print(f"{cmd.stem}|{state}")
elif tool == "sacct":
    line = " ".join(args)
    if "nodelist" in line:
        print("localhost")
    else:
        print("tritex")
elif tool == "sacctmgr":
    print("tritex")
elif tool == "sinfo":
    print("PARTITION\ncpu*\ngpu")
elif tool == "scontrol":
    print("MinJobAge               = 300 sec")
elif tool == "squeue":
    pass
elif tool == "srun":
    while args and args[0].startswith("-"):
        args.pop(0)
    os.execvp(args[0], args)
'''


def tiny_project(root: Path) -> Path:
    """Two small demo fish and the cheapest settings that still run every stage up to a transfer."""
    (root / "meshes").mkdir(parents=True)
    shutil.copy(DEMO / "fish" / "clownfish.glb", root / "meshes" / "clownfish.glb")
    shutil.copy(DEMO / "fish" / "shark.glb", root / "meshes" / "shark.glb")
    config = {
        "preset": "cpu",
        "categories": {"fish": {"sources": {"clownfish": "meshes/clownfish.glb"}, "targets": {"shark": "meshes/shark.glb"}}},
        "scenes": {},
        "simplify": {"faces": 300},
        "augment": {"count": 1},
        "train": {"steps": 5, "view_bank": 4, "views_per_step": 2, "view_size": 32, "checkpoint_every": 5},
        "triplane": {"resolution": 16, "pe_frequencies": 2},
        "model": {"channels": 8, "unet_channels": [8, 16], "groups": 4, "mlp_hidden": 16},
        "bake": {"size": 64},
        "transfer": {"method": "network", "align": "none"},  # the trained path, the one clusters must reproduce
    }
    (root / "config.yaml").write_text(yaml.safe_dump(config))
    return root


def write_script(path: Path, text: str) -> Path:
    path.write_text(text)
    path.chmod(path.stat().st_mode | stat.S_IXUSR)
    return path


def checkpoint(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=False)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The same project run locally (--cores 2) and through the emulated cluster (--jobs 2)."""
    local = tiny_project(tmp_path_factory.mktemp("local"))
    run_snakemake(local, TRANSFER, "--cores", "2", "--configfile", str(local / "config.yaml"), timeout=600)

    cluster = tiny_project(tmp_path_factory.mktemp("cluster"))
    submit = write_script(cluster / "submit.sh", SUBMIT)
    status = write_script(cluster / "status.sh", STATUS)
    run_snakemake(
        cluster,
        TRANSFER,
        "--workflow-profile", str(SLURM_PROFILE),
        "--executor", "cluster-generic",
        "--cluster-generic-submit-cmd", f"{submit} {{rule}} {{threads}} {{resources.cpus_per_task}} {{resources.mem_mb}} {{resources.runtime}}",
        "--cluster-generic-status-cmd", str(status),
        "--jobs", "2",
        "--latency-wait", "5",
        "--seconds-between-status-checks", "1",
        "--retries", "0",
        "--configfile", str(cluster / "config.yaml"),
        timeout=600,
    )
    return local, cluster


@slow
def test_every_job_was_submitted_with_its_resources(runs):
    _, cluster = runs
    rows = [line.split() for line in (cluster / "submitted.txt").read_text().splitlines()]
    by_rule = {}
    for _, rule, threads, cpus, mem_mb, runtime in rows:
        by_rule.setdefault(rule, []).append((int(threads), int(cpus), int(mem_mb), int(runtime)))
    # normalize + simplify per asset, one augmentation, features of both assets and the variant, train, transfer.
    assert {r: len(v) for r, v in by_rule.items()} == {
        "normalize": 2, "simplify": 2, "augment": 1, "features": 2, "features_augmented": 1, "train": 1, "transfer": 1,
    }
    # cpus_per_task comes from the profile's `cpus_per_task: threads`; train keeps its 2 threads remotely.
    assert by_rule["train"] == [(2, 2, 6000, 30)]
    assert by_rule["normalize"][0] == (1, 1, 2000, 10)
    assert all(int((cluster / "jobs" / f"{row[0]}.exit").read_text()) == 0 for row in rows)


@slow
def test_meshes_match_the_local_run(runs):
    local, cluster = runs
    for stage in ("normalized", "simplified"):
        for name in ("clownfish", "shark"):
            a = load_mesh(local / "results" / stage / f"{name}.glb")
            b = load_mesh(cluster / "results" / stage / f"{name}.glb")
            assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert differing_files(local, cluster, ("results/normalized/shark.json", "results/augmented/clownfish/0.json")) == []


@slow
def test_feature_files_are_bit_identical(runs):
    local, cluster = runs
    rels = ("results/features/clownfish.h5", "results/features/shark.h5", "results/features/augmented/clownfish/0.h5")
    assert differing_files(local, cluster, rels) == []
    for rel in rels:
        with h5py.File(cluster / rel) as fh:
            assert fh["features"].shape[0] == fh["vertices"].shape[0] > 0


def assert_same_weights(path_a: Path, path_b: Path):
    """Two checkpoints hold exactly the same weights and feature PCA."""
    a, b = checkpoint(path_a), checkpoint(path_b)
    assert a["model_state"].keys() == b["model_state"].keys() and len(a["model_state"]) > 4
    assert all(torch.equal(a["model_state"][k], b["model_state"][k]) for k in a["model_state"])
    assert a["pca"].keys() == b["pca"].keys()
    assert all(np.array_equal(np.asarray(a["pca"][k]), np.asarray(b["pca"][k])) for k in a["pca"])


@slow
def test_model_weights_are_identical(runs):
    local, cluster = runs
    assert_same_weights(local / "results/models/fish/clownfish.pt", cluster / "results/models/fish/clownfish.pt")


@slow
def test_transferred_mesh_matches_the_local_run(runs):
    local, cluster = runs
    a = trimesh.load(local / TRANSFER, force="mesh")
    b = trimesh.load(cluster / TRANSFER, force="mesh")
    assert len(b.vertices) > 0 and np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    ta, tb = a.visual.material.baseColorTexture, b.visual.material.baseColorTexture
    assert tb is not None and np.array_equal(np.asarray(ta), np.asarray(tb))


def test_slurm_profile_is_accepted_and_asks_for_gpus_on_the_paper_preset(tmp_path):
    """Every key of profiles/slurm is a valid option (snakemake refuses unknown ones); a dry run with
    it shows the resources sbatch would get: cpus_per_task from threads, and on the paper preset,
    with the profile's commented GPU block switched on, gpu=1 plus that partition and model."""
    work = tiny_project(tmp_path / "project")
    text = (SLURM_PROFILE / "config.yaml").read_text()
    head, gpu_block = text.split("# set-resources:")
    gpu_profile = tmp_path / "slurm-gpu"
    gpu_profile.mkdir()
    (gpu_profile / "config.yaml").write_text(head + "set-resources:" + gpu_block.replace("\n# ", "\n"))
    out = {}
    for preset, profile in (("cpu", SLURM_PROFILE), ("paper", gpu_profile)):
        proc = run_snakemake(work, "results/models/fish/clownfish.pt", "-n", "--cores", "8", "--workflow-profile", str(profile),
                             "--configfile", str(work / "config.yaml"), "--config", f"preset={preset}")
        text = proc.stdout + proc.stderr
        assert f"Using workflow specific profile {profile}" in text
        out[preset] = {m[0]: m[1] for m in re.findall(r"^rule (\w+):.*?^\s+resources: ([^\n]*)", text, re.M | re.S)}
    assert "cpus_per_task=2" in out["cpu"]["train"] and "gpu=0" in out["cpu"]["train"]
    assert "gpu_model" not in out["cpu"]["train"] and "slurm_partition" not in out["cpu"]["train"]
    paper = out["paper"]["train"]
    for expected in ("cpus_per_task=2", "gpu=1", "mem_mb=32000", "runtime=240", "slurm_partition=gpu", "gpu_model=a100"):
        assert expected in paper, (expected, paper)
    assert "cpus_per_task=1" in out["paper"]["normalize"] and "gpu" not in out["paper"]["normalize"]


def fake_slurm(root: Path) -> Path:
    """A bin directory whose sbatch, sacct, srun, ... are the stand-in above."""
    bin_dir = root / "fake-slurm" / "bin"
    bin_dir.mkdir(parents=True)
    script = write_script(bin_dir / "fakeslurm.py", f"#!{sys.executable}\n" + FAKE_SLURM)
    for tool in ("sbatch", "sacct", "sacctmgr", "sinfo", "scontrol", "squeue", "srun"):
        (bin_dir / tool).symlink_to(script.name)
    return bin_dir


@slow
def test_slurm_profile_submits_training_to_a_gpu(runs, tmp_path):
    """The real slurm executor with profiles/slurm, against stand-in Slurm commands: on the paper
    preset the training job asks sbatch for a GPU, its memory, wall time and CPUs, and runs."""
    local, _ = runs
    work = tmp_path / "paper"
    shutil.copytree(local, work, ignore=shutil.ignore_patterns(".snakemake", "models"))
    config = yaml.safe_load((work / "config.yaml").read_text())
    # The cpu run's feature settings, so its files stay valid; a tiny model; no DINO weights.
    config.update(preset="paper", features={"backend": ["geometric"], "dims": 16, "views": 16, "view_size": 224})
    config["train"]["appearance_loss"] = "gradient"
    (work / "config.yaml").write_text(yaml.safe_dump(config))
    bin_dir = fake_slurm(work)
    env = tool_env()
    env["PATH"] = f"{bin_dir}{os.pathsep}{env['PATH']}"
    model = "results/models/fish/clownfish.pt"
    cmd = snakemake_command(
        work, model,
        "--workflow-profile", str(SLURM_PROFILE),
        "--set-resources", "train:slurm_partition=gpu", "train:gpu_model=h100",
        "--slurm-init-seconds-before-status-checks", "1",
        "--latency-wait", "5", "--retries", "0",
        "--configfile", str(work / "config.yaml"),
    )
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    calls = [json.loads(line) for line in (work / "fake-slurm" / "sbatch.jsonl").read_text().splitlines()]
    assert len(calls) == 1, "only training should run: everything upstream was copied from the local run"
    args = calls[0]["args"]
    flags = " ".join(args[: args.index(next(a for a in args if a.startswith("--wrap")))])
    for expected in ("--gpus=h100:1", "--mem 32000", "-t 240", "--cpus-per-task=2", "-p gpu", "-A tritex"):
        assert expected in flags, f"{expected!r} missing from sbatch {flags}"
    assert (work / "fake-slurm" / "jobs" / f"{calls[0]['id']}.exit").read_text().strip() == "0"
    ckpt = checkpoint(work / model)
    assert ckpt["preset"] == "paper" and len(ckpt["model_state"]) > 4
