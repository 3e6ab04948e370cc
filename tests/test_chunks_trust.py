"""Chunks that never keep a stale or foreign result (issue 31): the stamp goes before an item runs, it
records its outputs' bytes, an item that kills the process fails on the next run and stops only
itself, and a chunked output that is gone is planned and made again (tritex.runtime.batch)."""

import hashlib
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import run_snakemake
from test_chunks import _chunked_project
from tritex.runtime.batch import KILLED, collect_failures, outputs_check, run_chunk

HERE = Path(__file__).resolve().parent
MAY_KILL = "TRITEX_TEST_MAY_KILL"


def fake_main(argv):
    """A stand-in for `tritex.cli.main`: `copy SRC OUT` writes "made from " and SRC's bytes to OUT (a
    temporary file, then a rename). A SRC starting KILL-BEFORE or KILL-AFTER kills the process before or
    after its OUT is in place, TERM sends it SIGTERM; only where MAY_KILL is set, so a test process lives."""
    _, src, out = argv[:3]
    data = Path(src).read_bytes()
    signals = {b"KILL-BEFORE": signal.SIGKILL, b"TERM": signal.SIGTERM}
    for prefix, signum in signals.items():
        if data.startswith(prefix):
            assert os.environ.get(MAY_KILL), f"{src} would send {signum.name} to the test process"
            os.kill(os.getpid(), signum)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(f"{out}.tmp").write_bytes(b"made from " + data)
    os.replace(f"{out}.tmp", out)
    if data.startswith(b"KILL-AFTER"):
        assert os.environ.get(MAY_KILL), f"{src} would kill the test process"
        os.kill(os.getpid(), signal.SIGKILL)
    return 0


def _items(tmp_path, names):
    return [{"name": n, "target": n, "argv": ["copy", str(tmp_path / "in" / n), str(tmp_path / "out" / n)],
             "inputs": [str(tmp_path / "in" / n)], "outputs": [str(tmp_path / "out" / n)]} for n in names]


def _inputs(tmp_path, **contents):
    (tmp_path / "in").mkdir(exist_ok=True)
    for name, data in contents.items():
        (tmp_path / "in" / name).write_bytes(data)


def _run(tmp_path, names, manifest="m.json", **kw):
    return run_chunk(fake_main, "copy", _items(tmp_path, names), tmp_path / manifest, tmp_path / "stamps", "v1", **kw)


def _statuses(manifest):
    return {i["name"]: i["status"] for i in manifest["items"]}


def _run_in_child(tmp_path, names):
    """The chunk in a process of its own that the fake command may kill."""
    script = (f"import sys; sys.path.insert(0, {str(HERE)!r}); from pathlib import Path; from test_chunks_trust import _run; "
              f"_run(Path({str(tmp_path)!r}), {list(names)!r})")
    return subprocess.run([sys.executable, "-c", script], env=os.environ | {MAY_KILL: "1"}, capture_output=True, text=True,
                          timeout=60)


def test_a_killed_rerun_leaves_no_old_stamp_beside_its_new_output(tmp_path):
    """Defect 2: killed after its new output is in place, before its stamp; the inputs then return to the
    old ones. The item is made again from them, not kept with the other input's output."""
    _inputs(tmp_path, a=b"old mesh")
    assert _statuses(_run(tmp_path, ["a"])) == {"a": "done"}
    _inputs(tmp_path, a=b"KILL-AFTER new mesh")
    child = _run_in_child(tmp_path, ["a"])
    assert child.returncode == -signal.SIGKILL
    assert (tmp_path / "out" / "a").read_bytes() == b"made from KILL-AFTER new mesh"
    assert not (tmp_path / "stamps" / "a.json").exists()  # gone before the command ran

    _inputs(tmp_path, a=b"old mesh")  # the setting toggled back
    assert _statuses(_run(tmp_path, ["a"])) == {"a": "done"}
    assert (tmp_path / "out" / "a").read_bytes() == b"made from old mesh"


def test_an_item_that_kills_the_process_fails_next_time_and_stops_only_itself(tmp_path):
    """Defect 3: the killed run wrote no manifest; the next names the item in the manifest and
    failures.csv and runs the rest, without trying it again until its inputs change."""
    _inputs(tmp_path, a=b"mesh a", bad=b"KILL-BEFORE mesh", c=b"mesh c")
    child = _run_in_child(tmp_path, ["a", "bad", "c"])
    assert child.returncode == -signal.SIGKILL and not (tmp_path / "m.json").exists()
    assert (tmp_path / "stamps" / "bad.running").exists()

    second = _run(tmp_path, ["a", "bad", "c"])  # in this process: fake_main refuses to kill it
    assert _statuses(second) == {"a": "kept", "bad": "failed", "c": "done"}
    assert second["items"][1]["error"] == KILLED
    assert KILLED.startswith("killed its process during an earlier run (signal or out of memory)")
    rows = collect_failures([tmp_path / "m.json"], tmp_path / "failures.csv")
    assert [(r["target"], r["item"], r["error"]) for r in rows] == [("bad", "bad", KILLED)]
    assert _statuses(_run(tmp_path, ["a", "bad", "c"]))["bad"] == "failed"  # same key: not retried

    _inputs(tmp_path, bad=b"mesh bad, mended")  # its key changes: tried again
    assert _statuses(_run(tmp_path, ["a", "bad", "c"])) == {"a": "kept", "bad": "done", "c": "kept"}
    assert not (tmp_path / "stamps" / "bad.running").exists()
    assert (tmp_path / "out" / "bad").read_bytes() == b"made from mesh bad, mended"


def test_a_job_stopped_by_sigterm_blames_no_item(tmp_path):
    """A time limit or a cancelled job (SIGTERM) is not the item's doing: its marker goes, one line says so."""
    _inputs(tmp_path, a=b"mesh a", slow=b"TERM mesh")
    child = _run_in_child(tmp_path, ["a", "slow"])
    assert child.returncode == 1
    assert "tritex batch copy: stopped by SIGTERM during slow, which is tried again next time" in child.stderr
    assert not (tmp_path / "stamps" / "slow.running").exists() and (tmp_path / "stamps" / "a.json").exists()


def test_a_stamp_that_cannot_be_written_blames_no_item(tmp_path, monkeypatch):
    """An error that ends the job from Python (a full disk as the stamp is written) is no kill: the
    marker goes with it, and the next run tries the item again."""
    import tritex.runtime.atomic as atomic

    write = atomic.write_json_atomic

    def full_disk(path, record):
        if str(path).endswith("a.json"):
            raise atomic.WriteError(path, "no space left on device")
        return write(path, record)

    _inputs(tmp_path, a=b"mesh a")
    monkeypatch.setattr(atomic, "write_json_atomic", full_disk)
    with pytest.raises(OSError, match="a.json: cannot write: no space left on device"):
        _run(tmp_path, ["a"])
    assert not (tmp_path / "stamps" / "a.running").exists()
    monkeypatch.setattr(atomic, "write_json_atomic", write)
    assert _statuses(_run(tmp_path, ["a"])) == {"a": "done"}


def test_an_output_that_is_not_the_stamped_one_is_redone(tmp_path):
    """Defect 5: the stamp records each output's sha256, so a file put in place of a result is replaced."""
    _inputs(tmp_path, a=b"mesh a", b=b"mesh b")
    _run(tmp_path, ["a", "b"])
    stamp = json.loads((tmp_path / "stamps" / "a.json").read_text())
    assert stamp["outputs"] == {str(tmp_path / "out" / "a"): hashlib.sha256(b"made from mesh a").hexdigest()}

    (tmp_path / "out" / "a").write_bytes(b"a 12-face box with a forged tritex record")
    assert _statuses(_run(tmp_path, ["a", "b"])) == {"a": "done", "b": "kept"}
    assert (tmp_path / "out" / "a").read_bytes() == b"made from mesh a"


def test_a_stamp_without_output_digests_is_not_trusted(tmp_path):
    """A stamp of the older kind (command, code and inputs alone) vouches for no output: its item is redone once."""
    _inputs(tmp_path, a=b"mesh a")
    _run(tmp_path, ["a"])
    stamp = tmp_path / "stamps" / "a.json"
    stamp.write_text(json.dumps({"key": json.loads(stamp.read_text())["key"]}))
    assert _statuses(_run(tmp_path, ["a"])) == {"a": "done"}
    assert _statuses(_run(tmp_path, ["a"])) == {"a": "kept"}


def test_the_outputs_check_changes_when_a_made_output_is_gone_and_holds_after_the_rerun(tmp_path):
    """Defect 4, the param behind it: the value the manifest kept while its outputs are there, a new
    one when one is gone (each time) or replaced, and the rerun with that value redoes only that item."""
    _inputs(tmp_path, a=b"mesh a", b=b"mesh b")
    manifest = tmp_path / "m.json"
    assert outputs_check(manifest) == ""  # no manifest yet: the job is planned for that anyway
    _run(tmp_path, ["a", "b"])
    assert outputs_check(manifest) == ""

    os.unlink(tmp_path / "out" / "b")
    gone = outputs_check(manifest)
    assert gone.startswith(f"1 made output(s) gone or changed, first {tmp_path / 'out' / 'b'} (")
    rerun = _run(tmp_path, ["a", "b"], outputs_check=gone)
    assert _statuses(rerun) == {"a": "kept", "b": "done"}
    assert outputs_check(manifest) == gone  # as the job recorded it: nothing more to do

    os.unlink(tmp_path / "out" / "b")  # gone once more: a value unlike the recorded one
    assert outputs_check(manifest) not in ("", gone)
    _run(tmp_path, ["a", "b"], outputs_check="mended")
    (tmp_path / "out" / "a").write_bytes(b"a 12-face box with a forged tritex record")  # another size and time
    forged = outputs_check(manifest)
    assert forged.startswith(f"1 made output(s) gone or changed, first {tmp_path / 'out' / 'a'} (")
    assert _statuses(_run(tmp_path, ["a", "b"], outputs_check=forged)) == {"a": "done", "b": "kept"}
    assert outputs_check(manifest) == forged
    manifest.write_text("[1, 2")
    assert outputs_check(manifest).startswith("unreadable manifest")


def _files_outside_results(work):
    return {p.relative_to(work): p.read_bytes() for p in work.rglob("*")
            if p.is_file() and p.relative_to(work).parts[0] not in ("results", ".snakemake")}


@pytest.mark.slow  # eight Snakemake runs: about 40 s on 2 busy cores
def test_snakemake_plans_a_chunk_again_when_its_output_is_gone(tmp_path):
    """Defects 4 and 5 end to end: a chunked target's normalized mesh deleted, the dry run plans its
    chunk, the run redoes that item alone, and then there is nothing to do; the same for another
    target's mesh put in place of one; no file outside results/ changes."""
    _chunked_project(tmp_path, ("shark", "pig"), targets=10)
    before = _files_outside_results(tmp_path)
    manifest = "results/chunks/normalize/0.json"
    run_snakemake(tmp_path, "--cores", "1", manifest)
    assert "Nothing to be done" in run_snakemake(tmp_path, "-n", "--cores", "1", manifest).stdout

    (tmp_path / "results/normalized/pig.glb").unlink()
    dry = run_snakemake(tmp_path, "-n", "--cores", "1", manifest)
    assert "rule chunk:" in dry.stdout and "results/normalized/pig.glb" in dry.stdout  # the param names what is gone
    run_snakemake(tmp_path, "--cores", "1", manifest)
    items = json.loads((tmp_path / manifest).read_text())["items"]
    assert {i["name"]: i["status"] for i in items} == {"pig": "done", "shark": "kept"}
    assert (tmp_path / "results/normalized/pig.glb").stat().st_size > 1000
    assert "Nothing to be done" in run_snakemake(tmp_path, "-n", "--cores", "1", manifest).stdout

    shark = tmp_path / "results/normalized/shark.glb"
    made = shark.read_bytes()
    shark.write_bytes((tmp_path / "results/normalized/pig.glb").read_bytes())  # another mesh's result in its place
    assert "results/normalized/shark.glb" in run_snakemake(tmp_path, "-n", "--cores", "1", manifest).stdout
    run_snakemake(tmp_path, "--cores", "1", manifest)
    items = json.loads((tmp_path / manifest).read_text())["items"]
    assert {i["name"]: i["status"] for i in items} == {"pig": "kept", "shark": "done"}
    assert shark.read_bytes() == made
    assert _files_outside_results(tmp_path) == before


def test_a_manifest_of_the_wrong_shape_is_one_line_naming_it(tmp_path):
    """Chunk manifests are read by the checked JSON reader: a list, or items without their fields, is refused."""
    from tritex.runtime.batch import produced, read_manifest
    from tritex.runtime.errors import MeshError

    listed, bare = tmp_path / "listed.json", tmp_path / "bare.json"
    listed.write_text("[1, 2]")
    bare.write_text(json.dumps({"stage": "transfer-fmap", "items": [{"target": "t", "status": "done"}]}))
    with pytest.raises(MeshError) as err:
        produced([listed])
    assert str(err.value) == f"{listed}: cannot read chunk manifest: expected a JSON object at the top level, found a list"
    with pytest.raises(MeshError) as err:
        read_manifest(bare)
    assert str(err.value) == (f"{bare}: cannot read chunk manifest: expected a stage and a list of items, each with a name, "
                              "target, status and list of outputs")
