"""Faults: kill -9 mid-training and mid-write, read-only and full disks, parallel writers.

What a crash leaves behind, by design (`tritex.runtime.atomic.atomic_path`): outputs are written to a hidden
temporary file beside the target, `.<name>.<random><suffix>`, and renamed over the target only
when complete. A SIGKILL cannot run cleanup, so such a hidden temporary file may stay behind; a
file under the final name is always either absent, the previous good one, or the new complete one.
"""

import errno
import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
import trimesh

from conftest import DEMO, REPO, run_snakemake, tool_env
from tritex.cli import main as cli_main
from tritex.runtime.atomic import atomic_path, write_bytes_atomic
from tritex.geometry.mesh_io import load_mesh
from tritex.runtime.snakemake_runner import snakemake_command

CLOWNFISH = DEMO / "fish" / "clownfish.glb"

TRAIN_STEPS = 30
CHECKPOINT_EVERY = 5
TRAIN_SETTINGS = {
    "seed": 3,
    "train": {"steps": TRAIN_STEPS, "views_per_step": 2, "view_size": 48, "view_bank": 12,
              "checkpoint_every": CHECKPOINT_EVERY, "appearance_loss": "gradient", "appearance_weight": 0.2},
    "model": {"channels": 16, "out_channels": 12, "unet_channels": [16, 32], "groups": 4, "mlp_hidden": 32},
    "triplane": {"resolution": 32, "pe_frequencies": 2},
    "features": {"dims": 8},
}


def tritex_cmd(*args) -> list[str]:
    return [sys.executable, "-m", "tritex", *map(str, args)]


def one_error_line(stderr: str) -> str:
    """The CLI's error: exactly one non-empty line, no traceback."""
    assert "Traceback" not in stderr, stderr
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1, stderr
    return lines[0]


def hidden_leftovers(folder: Path, name: str) -> list[str]:
    """Files in `folder` other than `name`; each must be a hidden temporary file of `name`."""
    others = sorted(p.name for p in folder.iterdir() if p.name != name)
    assert all(o.startswith(f".{name}.") for o in others), others
    return others


# ---------------------------------------------------------------------------------------------
# kill -9 during training


@pytest.fixture(scope="module")
def train_inputs(tmp_path_factory):
    """normalize -> simplify -> features for the source and one augmented variant, as the workflow does."""
    from tritex.features import FeatureConfig, extract_features, feature_attrs
    from tritex.features.store import write_features
    from tritex.geometry.stages import augment_file, normalize_file, simplify_file
    from tritex.features import settings_json as feature_settings_json

    tmp = tmp_path_factory.mktemp("faults_train")
    normalize_file(CLOWNFISH, tmp / "n.glb", tmp / "n.json")
    simplify_file(tmp / "n.glb", tmp / "s.glb", 2000)
    augment_file(tmp / "s.glb", tmp / "a0.glb", tmp / "a0.json", 0)
    cfg = FeatureConfig()
    for glb, h5 in ((tmp / "s.glb", tmp / "f0.h5"), (tmp / "a0.glb", tmp / "f1.h5")):
        m = load_mesh(glb)
        write_features(h5, extract_features(m, cfg), m.vertices, m.faces, feature_attrs(cfg) | {"settings": feature_settings_json(cfg)})
    return tmp


def train_cmd(inputs: Path, out: Path) -> list[str]:
    return tritex_cmd(
        "train", inputs / "n.glb", out, "--features", inputs / "f0.h5", inputs / "f1.h5", "--transforms", inputs / "a0.json",
        "--normalization", inputs / "n.json", "--settings", json.dumps(TRAIN_SETTINGS), "--threads", "1",
    )


@pytest.mark.slow  # 10 s on an idle Xeon
def test_kill_9_during_training_resumes_from_the_saved_step(train_inputs, tmp_path):
    from tritex.model.checkpoint import load_checkpoint

    out = tmp_path / "killed" / "model.pt"
    ref = tmp_path / "straight" / "model.pt"
    partial = out.with_suffix(".partial.pt")
    env = tool_env()
    # The uninterrupted reference runs alongside the one we kill (one thread each).
    with open(tmp_path / "straight.log", "w") as ref_log, open(tmp_path / "victim.log", "w") as victim_log:
        straight = subprocess.Popen(train_cmd(train_inputs, ref), env=env, stdout=ref_log, stderr=subprocess.STDOUT)
        victim = subprocess.Popen(train_cmd(train_inputs, out), env=env, stdout=victim_log, stderr=subprocess.STDOUT)
        try:
            deadline = time.time() + 180
            while not partial.exists():
                assert victim.poll() is None, "training finished or failed before its first checkpoint"
                assert time.time() < deadline, "no partial checkpoint after 180 s"
                time.sleep(0.02)
            victim.send_signal(signal.SIGKILL)
            victim.wait(timeout=30)
        finally:
            if victim.poll() is None:
                victim.kill()
                victim.wait()
    assert victim.returncode == -signal.SIGKILL
    assert not out.exists()
    saved = torch.load(partial, map_location="cpu", weights_only=False)["step"]
    assert 0 < saved < TRAIN_STEPS and saved % CHECKPOINT_EVERY == 0

    rerun = subprocess.run(train_cmd(train_inputs, out), env=env, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    assert f"resuming from {partial} at step {saved}" in rerun.stderr
    assert f"trained {TRAIN_STEPS - saved} steps" in rerun.stderr
    assert out.exists() and not partial.exists()
    visible = sorted(p.name for p in out.parent.iterdir() if not p.name.startswith("."))
    assert visible == ["model.pt", "model_loss.png", "model_views.png"]
    # A kill during a checkpoint write can leave only a hidden temporary of the partial checkpoint.
    assert all(p.name.startswith(".model.partial.pt.") for p in out.parent.iterdir() if p.name.startswith("."))

    assert straight.wait(timeout=300) == 0, (tmp_path / "straight.log").read_text()[-3000:]
    resumed, reference = load_checkpoint(out), load_checkpoint(ref)
    assert [h[0] for h in resumed["history"]] == list(range(1, TRAIN_STEPS + 1))
    np.testing.assert_allclose([h[2] for h in resumed["history"]], [h[2] for h in reference["history"]], rtol=1e-5, atol=1e-7)
    for key, value in reference["model_state"].items():
        assert torch.allclose(value, resumed["model_state"][key], atol=1e-6), key


# ---------------------------------------------------------------------------------------------
# kill -9 during an HDF5 or GLB write

H5_KILLED_MID_WRITE = textwrap.dedent(
    """
    import os, signal, sys
    import h5py, numpy as np
    from tritex.features.store import write_features

    create = h5py.Group.create_dataset

    def dying(self, name, *args, **kwargs):
        dataset = create(self, name, *args, **kwargs)
        if name == "vertices":  # the features are on disk, the faces and attrs are not
            self.file.flush()
            os.kill(os.getpid(), signal.SIGKILL)
        return dataset

    h5py.Group.create_dataset = dying
    write_features(sys.argv[1], np.full((50, 4), 2.0), np.zeros((50, 3)), np.zeros((10, 3), int),
                   {"backend": "geometric", "views": 0, "config_hash": "killed"})
    """
)

GLB_KILLED_MID_WRITE = textwrap.dedent(
    """
    import os, pathlib, signal, sys
    from tritex.cli import main

    def dying(self, data):
        with open(self, "wb") as fh:
            fh.write(data[: len(data) // 2])
        os.kill(os.getpid(), signal.SIGKILL)

    pathlib.Path.write_bytes = dying
    main(sys.argv[1:])
    """
)


def run_killed(script: str, *args) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, "-c", script, *map(str, args)], env=tool_env(), capture_output=True, text=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL, f"the write was not interrupted: {proc.returncode}\n{proc.stderr[-2000:]}"
    return proc


def test_kill_during_hdf5_write_leaves_no_truncated_file(tmp_path):
    from tritex.features.store import read_features, write_features

    path = tmp_path / "features.h5"
    run_killed(H5_KILLED_MID_WRITE, path)
    assert not path.exists()
    hidden_leftovers(tmp_path, path.name)

    # The rerun rebuilds it.
    feats = np.arange(200, dtype=np.float32).reshape(50, 4) / 200
    write_features(path, feats, np.zeros((50, 3)), np.zeros((10, 3), int), {"backend": "geometric", "views": 0, "config_hash": "good"})
    good = path.read_bytes()
    assert np.allclose(read_features(path).features, feats, atol=1e-3)

    # A kill while replacing it leaves the previous good file.
    run_killed(H5_KILLED_MID_WRITE, path)
    assert path.read_bytes() == good
    with h5py.File(path, "r") as f:
        assert f.attrs["config_hash"] == "good" and f["faces"].shape == (10, 3)
    hidden_leftovers(tmp_path, path.name)


def test_kill_during_glb_write_leaves_no_truncated_file(tmp_path):
    out, frame = tmp_path / "out" / "fish.glb", tmp_path / "out" / "fish.json"
    args = ["normalize", CLOWNFISH, out, "--transform", frame]
    run_killed(GLB_KILLED_MID_WRITE, *args)
    assert not out.exists() and not frame.exists()
    hidden_leftovers(out.parent, out.name)

    assert cli_main([str(a) for a in args]) == 0
    good = out.read_bytes()
    assert len(trimesh.load(out, force="mesh").faces) > 0
    assert len(load_mesh(out).faces) > 0 and json.loads(frame.read_text())["to_original"]

    run_killed(GLB_KILLED_MID_WRITE, *args, "--rotate", "0", "90", "0")
    assert out.read_bytes() == good
    assert len(load_mesh(out).faces) > 0


SITECUSTOMIZE_HANG_BEFORE_JSON = textwrap.dedent(
    """
    # Test hook: inside a `tritex` process, stop forever just before the first .json write
    # (normalize's GLB is then written to its temporary file, not yet renamed into place).
    import os, sys
    _marker = os.environ.get("TRITEX_FAULT_MARKER")
    if _marker and os.path.basename(sys.argv[0]) == "tritex":
        import pathlib
        import time

        _write = pathlib.Path.write_bytes

        def _hang(self, data):
            if self.name.endswith(".json"):
                pathlib.Path(_marker).write_text(str(os.getpid()))
                while True:
                    time.sleep(1)
            return _write(self, data)

        pathlib.Path.write_bytes = _hang
    """
)


def test_snakemake_killed_mid_job_marks_output_incomplete_and_rerun_rebuilds(tmp_path):
    """normalize writes its GLB, then its JSON, then renames both; Snakemake and the job die between the writes."""
    work = tmp_path / "work"
    (work / "meshes").mkdir(parents=True)
    (work / "meshes" / "clownfish.glb").write_bytes(CLOWNFISH.read_bytes())
    cfg = work / "cfg.yaml"
    cfg.write_text(json.dumps({"categories": {"fish": {"sources": {"clownfish": "meshes/clownfish.glb"}}}}))
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(SITECUSTOMIZE_HANG_BEFORE_JSON)
    marker = tmp_path / "job.pid"
    env = tool_env() | {"TRITEX_FAULT_MARKER": str(marker),
                        "PYTHONPATH": os.pathsep.join(filter(None, [str(hook), os.environ.get("PYTHONPATH")]))}
    target = "results/normalized/clownfish.json"
    cmd = snakemake_command(work, "--cores", "1", target, "--configfile", cfg)
    with open(tmp_path / "snakemake.log", "w") as log:
        snake = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
        job_pid = None
        try:
            deadline = time.time() + 120
            while not (marker.exists() and marker.read_text()):
                assert snake.poll() is None, (tmp_path / "snakemake.log").read_text()[-3000:]
                assert time.time() < deadline, "the job never reached its JSON write"
                time.sleep(0.05)
            job_pid = int(marker.read_text())
            snake.send_signal(signal.SIGKILL)
            snake.wait(timeout=30)
        finally:
            if snake.poll() is None:
                snake.kill()
                snake.wait()
            if job_pid is not None:
                os.kill(job_pid, signal.SIGKILL)
    glb = work / "results" / "normalized" / "clownfish.glb"
    # The pair is written together: neither half is in place, only their hidden temporary files.
    assert not glb.exists() and not (work / target).exists()
    leftovers = [p.name for p in glb.parent.iterdir()]
    assert leftovers and all(n.startswith((".clownfish.glb.", ".clownfish.json.")) for n in leftovers), leftovers
    assert any((work / ".snakemake" / "incomplete").iterdir())

    # With no half-written output, even without --rerun-incomplete Snakemake plans the job again ...
    proc = run_snakemake(work, "-n", "--workflow-profile", "none", "--cores", "1", target, "--configfile", str(cfg), check=False)
    out = proc.stdout + proc.stderr
    assert "IncompleteFilesException" not in out and re.search(r"^normalize\s+1$", out, re.M), out[-3000:]
    # ... and after --unlock (the killed Snakemake left its lock) it rebuilds it.
    run_snakemake(work, "--unlock", "--configfile", str(cfg))
    run_snakemake(work, "--cores", "1", target, "--configfile", str(cfg))
    assert json.loads((work / target).read_text())["to_normalized"]
    assert len(load_mesh(glb).faces) > 0
    assert not any((work / ".snakemake" / "incomplete").iterdir())


# ---------------------------------------------------------------------------------------------
# read-only results directory, full disk


@pytest.fixture
def tmpfs(tmp_path):
    """Mount small tmpfs file systems (needs root, as .ci/run has; else the test fails); unmounted afterwards.

    Yields `mount(size, read_only=False, prepare=())`: `prepare` folders are made before a read-only remount.
    """
    mounted = []

    def mount(size: str, read_only: bool = False, prepare=()) -> Path:
        point = tmp_path / f"mnt{len(mounted)}"
        point.mkdir()
        proc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(point)], capture_output=True, text=True)
        if proc.returncode != 0:
            pytest.fail(f"cannot mount a tmpfs here ({proc.stderr.strip()}): these tests need root (as .ci/run runs)")
        mounted.append(point)
        for rel in prepare:
            (point / rel).mkdir(parents=True)
        if read_only:
            subprocess.run(["mount", "-o", "remount,ro", str(point)], check=True, capture_output=True)
        return point

    yield mount
    for point in reversed(mounted):
        if subprocess.run(["umount", str(point)], capture_output=True).returncode != 0:
            subprocess.run(["umount", "-l", str(point)], check=True, capture_output=True)  # a file still open


@pytest.mark.parametrize("folder", ["results/normalized", "results/new"])
def test_read_only_results_dir_gives_one_line_error(tmpfs, folder):
    root = tmpfs("1m", read_only=True, prepare=["results/normalized"])
    out = root / folder / "fish.glb"
    proc = subprocess.run(tritex_cmd("normalize", CLOWNFISH, out, "--transform", out.with_suffix(".json")),
                          env=tool_env(), capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    line = one_error_line(proc.stderr)
    assert line.startswith("tritex normalize: error: ")
    assert str(out) in line and "read-only file system" in line.lower()


def test_full_disk_gives_one_line_error(tmpfs):
    root = tmpfs("16k")
    out = root / "fish.glb"
    proc = subprocess.run(tritex_cmd("normalize", CLOWNFISH, out, "--transform", root / "fish.json"),
                          env=tool_env(), capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    line = one_error_line(proc.stderr)
    assert line.startswith("tritex normalize: error: ")
    assert str(out) in line and "no space left on device" in line.lower()
    assert not list(root.iterdir())  # the failed temporary file is removed


def _write_hdf5(path):
    from tritex.features.store import write_features

    write_features(path, np.ones((20_000, 8)), np.zeros((20_000, 3)), np.zeros((10, 3), int),
                   {"backend": "geometric", "views": 0, "config_hash": "x"})


def _write_checkpoint(path):
    from tritex.model.checkpoint import save_checkpoint

    save_checkpoint(path, {"weights": torch.zeros(100_000)})


@pytest.mark.parametrize("write", [_write_hdf5, _write_checkpoint], ids=["hdf5", "checkpoint"])
def test_full_disk_error_is_one_line_naming_the_file(tmpfs, write):
    """h5py's own message spans two lines and names the temporary file; torch.save's names nothing."""
    out = tmpfs("64k") / "output.bin"
    with pytest.raises(OSError) as info:
        write(out)
    message = str(info.value)
    assert len(message.splitlines()) == 1, message
    assert str(out) in message and "no space left on device" in message.lower()
    assert not out.exists() and not list(out.parent.iterdir())


def _fail_at_mkstemp(monkeypatch):
    import tempfile

    def refuse(*args, dir=None, prefix="", suffix="", **kwargs):
        raise PermissionError(errno.EACCES, "Permission denied", os.path.join(dir, f"{prefix}abc123{suffix}"))

    monkeypatch.setattr(tempfile, "mkstemp", refuse)


def _fail_at_write(monkeypatch):
    def full(self, data):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(Path, "write_bytes", full)


def _fail_at_rename(monkeypatch):
    def read_only(src, dst, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system", str(src), None, str(dst))

    monkeypatch.setattr(os, "replace", read_only)


@pytest.mark.parametrize(
    "fail,problem",
    [(_fail_at_mkstemp, "permission denied"), (_fail_at_write, "no space left on device"), (_fail_at_rename, "read-only file system")],
    ids=["EACCES-at-create", "ENOSPC-at-write", "EROFS-at-rename"],
)
def test_write_errors_are_one_line_naming_the_output(tmp_path, capsys, monkeypatch, fail, problem):
    """The same errors as above, simulated where no tmpfs can be mounted (root ignores chmod)."""
    out = tmp_path / "results" / "fish.glb"
    fail(monkeypatch)
    code = cli_main(["normalize", str(CLOWNFISH), str(out), "--transform", str(tmp_path / "results" / "fish.json")])
    monkeypatch.undo()
    assert code != 0
    line = one_error_line(capsys.readouterr().err)
    assert line.startswith("tritex normalize: error: ")
    assert str(out) in line and problem in line.lower()
    assert not out.exists() and not list(out.parent.iterdir())


# ---------------------------------------------------------------------------------------------
# parallel jobs never write the same file


def dry_run_jobs(text: str) -> list[dict]:
    """Rule name and the files each job writes (output, log, benchmark) from `snakemake -n` output."""
    jobs = []
    for line in text.splitlines():
        head = line.strip()
        if line and not line[0].isspace() and head.endswith(":") and head.split()[0] in ("rule", "localrule", "checkpoint", "localcheckpoint"):
            jobs.append({"rule": head.split()[1].rstrip(":"), "writes": []})
        elif jobs and line.startswith("    ") and head.split(":", 1)[0] in ("output", "log", "benchmark"):
            jobs[-1]["writes"] += [p.strip() for p in head.split(":", 1)[1].split(", ") if p.strip()]
    return jobs


def test_no_two_jobs_write_the_same_file(tmp_path):
    """The demo config's full DAG, scene parts included (after running the scene-plan checkpoint)."""
    (tmp_path / "resources").symlink_to(REPO / "resources")
    (tmp_path / "config.yaml").write_text((REPO / "config.yaml").read_text())
    run_snakemake(tmp_path, "--cores", "1", "results/scenes/farm/plan.json")
    proc = run_snakemake(tmp_path, "-n", "--cores", "2")
    jobs = dry_run_jobs(proc.stdout + proc.stderr)
    rules = [j["rule"] for j in jobs]
    for rule in ("normalize", "features", "features_augmented", "train", "transfer", "scene_normalize", "scene_features",
                 "scene_transfer", "scene_assemble", "gallery"):
        assert rule in rules, rule
    assert rules.count("scene_transfer") >= 2
    writes = [w for j in jobs for w in j["writes"]]
    assert len(writes) > 3 * len(jobs) - 10
    duplicates = sorted({w for w in writes if writes.count(w) > 1})
    assert not duplicates, duplicates
    # Files a job writes beside its declared outputs: the gallery's image copies and training's
    # partial checkpoint. No other job's file lies in the gallery's folder, and partials are per model.
    assert not [w for w in writes if w.startswith("results/report/img/")]
    models = [w for j in jobs if j["rule"] == "train" for w in j["writes"] if w.endswith(".pt")]
    partials = {str(Path(m).with_suffix(".partial.pt")) for m in models}
    assert len(partials) == len(models) and not partials & set(writes)


CONCURRENT_WRITER = textwrap.dedent(
    """
    import os, sys, time
    from pathlib import Path
    from tritex.runtime.atomic import write_bytes_atomic

    path, byte, size, go = sys.argv[1], sys.argv[2].encode(), int(sys.argv[3]), Path(sys.argv[4])
    data = byte * size
    Path(f"{go}.{sys.argv[2]}").touch()  # imported and ready
    while not go.exists():
        time.sleep(0.005)
    end, count = time.time() + 1.5, 0
    while time.time() < end:
        write_bytes_atomic(path, data)
        count += 1
    print(count)
    """
)


def test_concurrent_atomic_writers_never_leave_a_corrupt_file(tmp_path):
    path, go = tmp_path / "shared.bin", tmp_path / "go"
    contents = {b"A": 300_000, b"B": 200_000}
    writers = [
        subprocess.Popen([sys.executable, "-c", CONCURRENT_WRITER, str(path), byte.decode(), str(size), str(go)],
                         env=tool_env(), stdout=subprocess.PIPE, text=True)
        for byte, size in contents.items()
    ]
    expected = {byte * size for byte, size in contents.items()}
    seen = set()
    try:
        deadline = time.time() + 60
        while not all(Path(f"{go}.{byte.decode()}").exists() for byte in contents):
            assert time.time() < deadline and all(w.poll() is None for w in writers), "writers did not start"
            time.sleep(0.01)
        go.touch()
        while any(w.poll() is None for w in writers):
            try:
                data = path.read_bytes()
            except FileNotFoundError:
                continue  # before the first write only
            assert data in expected, f"torn read: {len(data)} bytes"
            seen.add(data[:1])
    finally:
        counts = [int(w.communicate(timeout=60)[0] or 0) for w in writers]
    assert all(w.returncode == 0 for w in writers)
    assert min(counts) > 10
    assert path.read_bytes() in expected
    assert seen == {b"A", b"B"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["go", "go.A", "go.B", "shared.bin"]


def test_temporary_files_are_hidden_per_writer_and_beside_the_target(tmp_path):
    target = tmp_path / "deep" / "model.pt"
    with atomic_path(target) as first, atomic_path(target) as second:
        assert first != second
        assert first.parent == second.parent == target.parent
        assert first.name.startswith(".model.pt.") and first.suffix == ".pt"
        first.write_bytes(b"first")
        second.write_bytes(b"second")
    assert target.read_bytes() == b"first"  # the outer block renamed last
    write_bytes_atomic(target, b"third")
    assert target.read_bytes() == b"third" and [p.name for p in target.parent.iterdir()] == ["model.pt"]
