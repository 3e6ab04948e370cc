"""`tritex run` as a supervisor: its own config only, signals reach the whole run, a killed run recovers, failures are named."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import trimesh
import yaml

from conftest import DEMO, tool_env

CLOWNFISH = DEMO / "fish" / "clownfish.glb"
SHARK = DEMO / "fish" / "shark.glb"
TINY = {"simplify": {"faces": 400}, "augment": {"count": 1}, "features": {"dims": 8}, "triplane": {"resolution": 32},
        "train": {"steps": 20, "view_bank": 6, "views_per_step": 2, "view_size": 48, "checkpoint_every": 10},
        "model": {"channels": 16, "unet_channels": [16, 32], "groups": 4, "mlp_hidden": 32}, "bake": {"size": 64}}
ENDLESS = TINY | {"train": TINY["train"] | {"steps": 1_000_000, "checkpoint_every": 1_000_000}}


def run_cmd(out: Path, settings: dict, *targets) -> list[str]:
    return [sys.executable, "-m", "tritex", "run", "--source", str(CLOWNFISH), "--out", str(out), "--method", "network",
            "--settings", json.dumps(settings), "--target", *map(str, targets or [SHARK])]


def processes() -> dict[int, tuple[int, int, str]]:
    """pid -> (parent pid, session id, command line) of every live process."""
    out = {}
    for entry in Path("/proc").glob("[0-9]*"):
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if fields[0] != "Z":
            out[int(entry.name)] = (int(fields[1]), int(fields[3]), cmdline)
    return out


def wait_for(predicate, timeout: float, what: str):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def start_until_training(out: Path):
    """A `tritex run` that trains for ever; returns it once its train job runs, with Snakemake's session id."""
    proc = subprocess.Popen(run_cmd(out, ENDLESS), env=tool_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def snakemake_session():
        procs = processes()
        child = [pid for pid, (ppid, _, cmd) in procs.items() if ppid == proc.pid and "snakemake" in cmd]
        if child and any(sid == child[0] and "tritex train" in cmd for _, sid, cmd in procs.values()):
            return child[0]
        assert proc.poll() is None, proc.communicate()
        return None

    return proc, wait_for(snakemake_session, 300, "the train job to start")


def session_alive(sid: int) -> list[str]:
    return [cmd for _, s, cmd in processes().values() if s == sid]


@pytest.mark.slow  # a whole one-shot run, killed: 18-47 s each on an idle Xeon
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_the_whole_run(tmp_path, signum):
    proc, sid = start_until_training(tmp_path / "out")
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=90)
    assert proc.returncode == 128 + signum, err[-2000:]
    assert f"stopped by {signal.Signals(signum).name}" in err
    wait_for(lambda: not session_alive(sid), 30, "the run's processes to end")
    assert not (tmp_path / "out" / "results" / "models" / "run" / "clownfish.pt").exists()


@pytest.mark.slow  # a whole one-shot run, killed: 18-47 s each on an idle Xeon
def test_kill_9_of_tritex_run_stops_its_snakemake_and_jobs(tmp_path):
    proc, sid = start_until_training(tmp_path / "out")
    proc.kill()
    proc.wait(timeout=30)
    wait_for(lambda: not session_alive(sid), 60, "Snakemake and its train job to end after their parent was killed")


@pytest.mark.slow  # a whole one-shot run, killed: 18-47 s each on an idle Xeon
def test_after_everything_was_killed_the_next_run_unlocks_and_finishes(tmp_path):
    """kill -9 of the run, Snakemake and the job leaves Snakemake's lock; the next run removes it.

    The same run also shows that only its own config counts (a config.yaml in --out asking for
    vertex colours is ignored) and that a link is used by its own name: `fish.glb` links to a
    copy of the shark without an extension.
    """
    out = tmp_path / "out"
    proc, sid = start_until_training(out)
    os.killpg(sid, signal.SIGKILL)
    proc.kill()
    proc.wait(timeout=30)
    wait_for(lambda: not session_alive(sid), 30, "the killed run to be gone")
    assert list((out / ".snakemake" / "locks").iterdir()), "the killed run should have left Snakemake's lock"

    (out / "config.yaml").write_text(yaml.safe_dump({"bake": {"mode": "vertex"}, "categories": "not even valid"}))
    blob = tmp_path / "blobs" / "d41d8cd98f00b204"
    blob.parent.mkdir()
    shutil.copyfile(SHARK, blob)
    (tmp_path / "fish.glb").symlink_to(blob)
    rerun = subprocess.run(run_cmd(out, TINY, tmp_path / "fish.glb"), env=tool_env(), capture_output=True, text=True, timeout=900)
    assert rerun.returncode == 0, rerun.stderr[-3000:]
    assert "was locked by a run that was killed; unlocked it" in rerun.stderr
    assert rerun.stdout.strip().splitlines() == [str(out / "fish.glb")]
    assert trimesh.load(out / "fish.glb", force="mesh").visual.kind == "texture"


def test_a_run_refuses_a_folder_another_run_holds(tmp_path):
    import fcntl

    out = tmp_path / "out"
    out.mkdir()
    live_config = "# the live run's config\n"
    (out / "tritex-run.yaml").write_text(live_config)
    with open(out / ".tritex-run.lock", "w") as held:
        fcntl.flock(held, fcntl.LOCK_EX)
        held.write("4242\n")
        held.flush()
        proc = subprocess.run(run_cmd(out, TINY), env=tool_env(), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [f"tritex run: error: {out}: another tritex run (pid 4242) is using this folder; wait for it or stop it"]
    assert not (out / "results").exists()
    assert (out / "tritex-run.yaml").read_text() == live_config  # the lock is taken before anything is written


def test_a_lock_with_a_live_worker_in_the_folder_is_not_removed(tmp_path):
    out = tmp_path / "out"
    (out / ".snakemake" / "locks").mkdir(parents=True)
    (out / ".snakemake" / "locks" / "0.input.lock").write_text("x")
    worker = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)", "snakemake"], cwd=out)
    try:
        proc = subprocess.run(run_cmd(out, TINY), env=tool_env(), capture_output=True, text=True, timeout=120)
    finally:
        worker.kill()
        worker.wait()
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert f"locked by Snakemake, and process {worker.pid}" in proc.stderr and "still works there" in proc.stderr
    assert (out / ".snakemake" / "locks" / "0.input.lock").exists()


def test_a_failed_job_is_named_with_its_log(tmp_path):
    bad = tmp_path / "bad.off"
    bad.write_text("OFF\n4 2 0\n0 0 0\n1 0 0\nnan 1 0\n0 0 1\n3 0 1 2\n3 0 1 3\n")
    out = tmp_path / "out"
    unaligned = TINY | {"transfer": {"align": "none"}}  # aligning loads the targets up front, and refuses it there
    proc = subprocess.run(run_cmd(out, unaligned, bad), env=tool_env(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1
    last = proc.stderr.strip().splitlines()[-1]
    log = out / "results" / "logs" / "normalize" / "bad.log"
    assert last.startswith("tritex run: error: RuntimeError: the workflow failed (exit 1): job normalize failed, see "), last
    assert str(log) in last and "NaN or infinite coordinates" in last and log.is_file()


def test_a_broken_target_is_refused_before_the_run_when_maps_are_fitted(tmp_path):
    bad = tmp_path / "bad.off"
    bad.write_text("OFF\n4 2 0\n0 0 0\n1 0 0\nnan 1 0\n0 0 1\n3 0 1 2\n3 0 1 3\n")
    proc = subprocess.run(run_cmd(tmp_path / "out", TINY, bad), env=tool_env(), capture_output=True, text=True, timeout=300)
    one_line_refusal(proc, f"{bad}: 1 vertices have NaN or infinite coordinates")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("settings, problem", [
    ("[1]", "expected a JSON object of config sections"),
    ("null", "expected a JSON object of config sections"),
    ("{", "not valid JSON"),
    ('{"bake": {"mode": "bad"}}', "tritex-run.yaml (from --source, --target and --settings): key 'bake.mode'"),
])
def test_bad_settings_are_one_line_before_anything_runs(tmp_path, settings, problem):
    out = tmp_path / "out"
    cmd = run_cmd(out, {})
    cmd[cmd.index("--settings") + 1] = settings
    proc = subprocess.run(cmd, env=tool_env(), capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and problem in lines[0] and "Traceback" not in proc.stderr, proc.stderr
    assert not out.exists()  # not even an empty folder


def one_line_refusal(proc, *needles) -> str:
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize("case", ["target in out", "source in out", "hard link in out", "input in results"])
def test_a_result_never_replaces_an_input(tmp_path, case):
    out = tmp_path / "out"
    out.mkdir()
    source, target = CLOWNFISH, out / "shark.glb"
    if case == "target in out":
        shutil.copyfile(SHARK, target)
    elif case == "source in out":
        source, target = out / "shark.glb", SHARK  # the target's result is named after its stem: shark.glb
        shutil.copyfile(CLOWNFISH, source)
    elif case == "hard link in out":
        outside = tmp_path / "elsewhere" / "shark.glb"
        outside.parent.mkdir()
        shutil.copyfile(SHARK, outside)
        os.link(outside, target)
        target = outside
    else:
        target = out / "results" / "normalized" / "shark.glb"
        target.parent.mkdir(parents=True)
        shutil.copyfile(SHARK, target)
    inputs = {p: p.read_bytes() for p in (Path(source), Path(target))}
    listing = sorted(str(p) for p in out.rglob("*"))
    cmd = run_cmd(out, TINY, target)
    cmd[cmd.index("--source") + 1] = str(source)
    proc = subprocess.run(cmd, env=tool_env(), capture_output=True, text=True, timeout=120)
    needle = "lies in" if case == "input in results" else "is an input of this run"
    one_line_refusal(proc, needle, "shark.glb")
    assert sorted(str(p) for p in out.rglob("*")) == listing  # nothing written, not even the lock
    assert all(p.read_bytes() == data for p, data in inputs.items())


def test_a_file_in_out_that_is_not_an_earlier_result_is_not_replaced(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    mine = out / "shark.glb"  # the user's own file, named as the shark's result would be
    shutil.copyfile(CLOWNFISH, mine)
    before = mine.read_bytes()
    proc = subprocess.run(run_cmd(out, TINY), env=tool_env(), capture_output=True, text=True, timeout=120)
    one_line_refusal(proc, f"{mine}: already exists and is not the result of an earlier tritex run here")
    assert sorted(p.name for p in out.iterdir()) == ["shark.glb"] and mine.read_bytes() == before


def test_a_result_stays_known_as_ours_until_someone_edits_it(tmp_path):
    """What a run handed out is recognised by its record, not by the cached transfer behind it, which a
    later run with another method rewrites even when that run then fails."""
    from tritex.runtime.errors import ConfigError
    from tritex.oneshot import HANDED_OUT, check_no_foreign_files, record_handed_out

    result, other = tmp_path / "shark.glb", tmp_path / "clownfish.glb"
    result.write_bytes(b"the fmap result")
    record_handed_out(tmp_path, [result])
    check_no_foreign_files(tmp_path, [result, other])  # ours, and a name nobody holds
    result.write_bytes(b"the user's own edit")
    with pytest.raises(ConfigError, match=r"shark\.glb: already exists and is not the result of an earlier tritex run"):
        check_no_foreign_files(tmp_path, [result])
    record_handed_out(tmp_path, [result])
    (tmp_path / HANDED_OUT).write_text('["shark.glb"]')  # a record that is not ours reads as no record
    with pytest.raises(ConfigError, match="shark.glb"):
        check_no_foreign_files(tmp_path, [result])


def test_a_target_no_map_fits_is_refused_before_the_run(tmp_path):
    """A soup of loose triangles under fmap: named at once, not after minutes of preparing it."""
    import numpy as np

    rng = np.random.default_rng(0)
    corners = rng.uniform(-1, 1, (300, 1, 3)) + rng.normal(0, 0.02, (300, 3, 3))
    soup = tmp_path / "soup.glb"
    trimesh.Trimesh(corners.reshape(-1, 3), np.arange(900).reshape(-1, 3), process=False).export(soup)
    cmd = run_cmd(tmp_path / "out", TINY, soup)
    cmd[cmd.index("--method") + 1] = "fmap"
    proc = subprocess.run(cmd, env=tool_env(), capture_output=True, text=True, timeout=120)
    one_line_refusal(proc, f"{soup}: its largest connected piece covers", "(300 separate pieces)", "use method nn or network")
    assert not (tmp_path / "out").exists()


def test_failure_message_reads_only_the_error_block(tmp_path):
    """What follows an error block in Snakemake's log (the next job's wildcards and log) is not the failed job's."""
    from tritex.runtime.supervise import failure_message

    (tmp_path / ".snakemake" / "log").mkdir(parents=True)
    (tmp_path / "results" / "logs").mkdir(parents=True)
    (tmp_path / "results" / "logs" / "bad.log").write_text("loading\ntritex normalize: error: bad.off: 1 vertices have NaN\n")
    (tmp_path / ".snakemake" / "log" / "run.snakemake.log").write_text(
        "rule normalize:\n    log: results/logs/good.log\n    wildcards: asset=good\n"
        "Error in rule normalize:\n    jobid: 5\n    log: results/logs/bad.log (check log file(s) for error details)\n"
        "[Wed Dec 16 15:57:20 2026]\nrule simplify:\n    log: results/logs/other.log\n    wildcards: asset=other\n")
    assert failure_message(tmp_path, 1) == (
        f"the workflow failed (exit 1): job normalize failed, see {tmp_path / 'results/logs/bad.log'} "
        "(tritex normalize: error: bad.off: 1 vertices have NaN)")


@pytest.mark.slow  # a whole one-shot run: about 40 s on an idle Xeon
def test_a_chunked_run_writes_the_good_targets_and_names_the_broken_one(tmp_path):
    bad = tmp_path / "bad.off"
    bad.write_text("OFF\n4 2 0\n0 0 0\n1 0 0\nnan 1 0\n0 0 1\n3 0 1 2\n3 0 1 3\n")
    out = tmp_path / "out"
    chunked = TINY | {"transfer": {"align": "none"}, "batch": {"min_targets": 0}}  # both targets in one chunk
    proc = subprocess.run(run_cmd(out, chunked, SHARK, bad), env=tool_env(), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 1, proc.stderr[-3000:]
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith(f"tritex run: error: RuntimeError: 1 of 2 targets failed (1 written to {out}): {bad}: "), last
    assert "NaN or infinite coordinates" in last
    assert "2/2 targets (1 failed)" in proc.stderr  # the progress line, once the transfer chunk finished
    assert trimesh.load(out / "shark.glb", force="mesh").faces.shape[0] > 0 and not (out / "bad.glb").exists()
