"""Hostile files where tritex writes: links at an output's name or in place of its folders, files put in
`tritex run`'s folder while it works, and normalize outputs that name a file it reads or one it did not write.

Each refusal is one line naming the file, and no file outside the run's folder changes (bytes and mtime).
"""

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import DEMO, REPO, run_snakemake, tool_env
from tritex.cli import main
from tritex.runtime.atomic import (atomic_path, check_real_folders, open_in_place, open_new, write_bytes_atomic,
                                   write_files_together, write_json_atomic)
from tritex.runtime.errors import ConfigError, WriteError

CLOWNFISH = DEMO / "fish" / "clownfish.glb"
SHARK = DEMO / "fish" / "shark.glb"
LINK = "it is a symbolic link, and tritex writes no file through a link; remove it"


def snapshot(*roots) -> dict:
    """Every file under `roots` (links not followed): its bytes and mtime, or where a link points."""
    out = {}
    for root in roots:
        for path in [Path(root), *Path(root).rglob("*")]:
            if path.is_symlink():
                out[path] = ("link", os.readlink(path))
            elif path.is_file():
                out[path] = (path.read_bytes(), path.stat().st_mtime_ns)
    return out


@pytest.fixture
def outside(tmp_path):
    """A folder outside every output folder, holding a file a link may point at."""
    folder = tmp_path / "outside"
    folder.mkdir()
    (folder / "secret.txt").write_bytes(b"the user's own file\n")
    return folder


# ---------------------------------------------------------------------------------------------
# the one way to write a file (tritex/runtime/atomic.py)


def test_a_link_at_an_output_is_refused_and_its_target_kept(tmp_path, outside):
    before = snapshot(outside)
    link = tmp_path / "out.json"
    link.symlink_to(outside / "secret.txt")
    with pytest.raises(WriteError) as err:
        write_json_atomic(link, {"a": 1})
    assert str(err.value) == f"{link}: cannot write: {LINK}"
    dangling = tmp_path / "new.glb"
    dangling.symlink_to(outside / "made.glb")
    for replace in (True, False):
        with pytest.raises(WriteError, match="is a symbolic link"):
            write_bytes_atomic(dangling, b"glb", replace=replace)
    assert snapshot(outside) == before and link.is_symlink() and dangling.is_symlink()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["new.glb", "out.json", "outside"]  # no temporary file left


def test_a_link_in_place_of_a_folder_below_results_is_refused(tmp_path, outside, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "logs").symlink_to(outside)
    before = snapshot(outside)
    for write in (lambda p: write_json_atomic(p, {}), lambda p: open_new(p), lambda p: write_files_together([(p, b"x")])):
        with pytest.raises(WriteError) as err:
            write(Path("results/logs/normalize/a.json"))
        assert str(err.value) == ("results/logs/normalize/a.json: cannot write: its folder results/logs is a symbolic link, "
                                  "and tritex writes only into real folders; remove the link")
    assert snapshot(outside) == before and sorted(outside.iterdir()) == [outside / "secret.txt"]


def test_results_itself_may_be_a_link_to_another_disk(tmp_path, outside, monkeypatch):
    """Kept: `results` linked to a scratch disk is the user's choice; only the folders below it are checked."""
    monkeypatch.chdir(tmp_path)
    Path("results").symlink_to(outside)
    write_json_atomic(Path("results/eval/row.json"), {"psnr": 20.5})
    assert json.loads((outside / "eval" / "row.json").read_text()) == {"psnr": 20.5}


def test_what_is_not_a_regular_file_is_not_replaced(tmp_path):
    os.mkfifo(tmp_path / "pipe.json")
    (tmp_path / "folder.glb").mkdir()
    with pytest.raises(WriteError, match=r"pipe\.json: cannot write: it is a pipe, not a file tritex may replace"):
        write_json_atomic(tmp_path / "pipe.json", {})
    with pytest.raises(WriteError, match=r"folder\.glb: cannot write: it is a folder, not a file tritex may replace"):
        write_bytes_atomic(tmp_path / "folder.glb", b"glb")
    assert (tmp_path / "folder.glb").is_dir() and not list((tmp_path / "folder.glb").iterdir())


def test_a_no_replace_write_keeps_a_file_that_turns_up_meanwhile(tmp_path):
    final = tmp_path / "t.glb"
    with pytest.raises(WriteError) as err:
        with atomic_path(final, replace=False) as tmp:
            tmp.write_bytes(b"the result")
            final.write_bytes(b"the user's file, put there while tritex worked")
    assert str(err.value) == (f"{final}: cannot write: a file is already there (put there while tritex worked?), "
                              "and tritex does not replace it")
    assert final.read_bytes() == b"the user's file, put there while tritex worked"
    assert [p.name for p in tmp_path.iterdir()] == ["t.glb"]
    write_bytes_atomic(tmp_path / "new.glb", b"fresh", replace=False)  # kept: a free name is written
    assert (tmp_path / "new.glb").read_bytes() == b"fresh"


def test_files_written_together_check_every_name_first(tmp_path, outside):
    before = snapshot(outside)
    (tmp_path / "a.json").symlink_to(outside / "secret.txt")
    with pytest.raises(WriteError, match=r"a\.json: cannot write: it is a symbolic link"):
        write_files_together([(tmp_path / "a.glb", b"glb"), (tmp_path / "a.json", b"{}")])
    assert not (tmp_path / "a.glb").exists() and snapshot(outside) == before


def test_a_file_rewritten_in_place_is_only_its_own_name(tmp_path, outside):
    before = snapshot(outside)
    (tmp_path / "linked.lock").symlink_to(outside / "secret.txt")
    os.link(outside / "secret.txt", tmp_path / "hard.lock")
    with pytest.raises(WriteError, match=re.escape(f"{tmp_path / 'linked.lock'}: cannot write: {LINK}")):
        open_in_place(tmp_path / "linked.lock")
    with pytest.raises(WriteError, match=r"hard\.lock: cannot write: it has other hard links, and tritex rewrites only a file of its own"):
        open_in_place(tmp_path / "hard.lock")
    assert snapshot(outside) == before
    os.close(open_in_place(tmp_path / "own.lock"))  # kept: made when absent, opened again when it is its own
    os.close(open_in_place(tmp_path / "own.lock"))


def test_a_new_log_replaces_a_hard_link_by_name_only(tmp_path, outside):
    before = snapshot(outside)
    log = tmp_path / "run.log"
    os.link(outside / "secret.txt", log)
    with open_new(log) as fh:
        fh.write("snakemake says\n")
    assert log.read_text() == "snakemake says\n" and snapshot(outside) == before


def test_a_link_in_place_of_a_folder_of_a_run_is_refused(tmp_path, outside):
    (tmp_path / "results" / "logs" / "normalize").mkdir(parents=True)
    check_real_folders(tmp_path / "results")
    (tmp_path / "results" / "logs" / "train").symlink_to(outside)
    with pytest.raises(WriteError) as err:
        check_real_folders(tmp_path / "results")
    assert str(err.value) == (f"{tmp_path / 'results/logs/train'}: cannot write: it is a symbolic link in place of a folder "
                              "tritex writes into; remove it")


# ---------------------------------------------------------------------------------------------
# tritex run: the lock, the progress log, the folders, the handed-out copies


def run_cmd(out: Path, *extra) -> list[str]:
    return [sys.executable, "-m", "tritex", "run", "--source", str(CLOWNFISH), "--target", str(SHARK), "--out", str(out),
            "--method", "network", *extra]


def refused_in_one_line(proc, message: str) -> None:
    assert proc.returncode == 1, proc.stderr[-2000:]
    assert proc.stderr.strip().splitlines() == [f"tritex run: error: {message}"], proc.stderr[-2000:]


@pytest.mark.parametrize("where", [".tritex-run.lock", "results/logs/tritex-run.log"])
def test_tritex_run_writes_no_lock_or_log_through_a_link(tmp_path, outside, where):
    out = tmp_path / "out"
    link = out / where
    link.parent.mkdir(parents=True)
    link.symlink_to(outside / "secret.txt")
    before = snapshot(outside)
    proc = subprocess.run(run_cmd(out), env=tool_env(), capture_output=True, text=True, timeout=120)
    refused_in_one_line(proc, f"{link}: cannot write: {LINK}")
    assert snapshot(outside) == before and link.is_symlink()
    assert not (out / ".snakemake").exists()  # refused before the workflow started


def test_tritex_run_refuses_a_link_in_place_of_a_folder_it_writes_into(tmp_path, outside):
    out = tmp_path / "out"
    (out / "results").mkdir(parents=True)
    (out / "results" / "logs").symlink_to(outside)
    before = snapshot(outside)
    proc = subprocess.run(run_cmd(out), env=tool_env(), capture_output=True, text=True, timeout=120)
    refused_in_one_line(proc, f"{out / 'results/logs'}: cannot write: it is a symbolic link in place of a folder tritex "
                              "writes into; remove it")
    assert snapshot(outside) == before and sorted(outside.iterdir()) == [outside / "secret.txt"]


@pytest.fixture
def finished_run(tmp_path, monkeypatch):
    """`tritex.oneshot.run` whose workflow is replaced by one that writes the shark's result, and then
    calls `meanwhile(out_dir)`: what a user does while the run works."""
    from tritex import oneshot

    out = tmp_path / "out"
    result = out / "results" / "transfer" / "run" / "clownfish" / "shark.glb"
    state = {"meanwhile": lambda out_dir: None}

    def workflow(cmd, lock_fd, on_line=None):
        result.parent.mkdir(parents=True, exist_ok=True)
        result.write_bytes(b"the shark's result")
        state["meanwhile"](out)
        return 0

    monkeypatch.setattr(oneshot, "run_workflow", workflow)
    monkeypatch.setattr(oneshot, "check_transfer", lambda *args: None)
    monkeypatch.setattr(oneshot, "unlock_if_stale", lambda *args: False)

    def run(meanwhile=None):
        state["meanwhile"] = meanwhile or state["meanwhile"]
        return oneshot.run(CLOWNFISH, [SHARK], out, method="network", overrides={"transfer": {"align": "none"}})

    return out, result, run


def test_a_file_put_at_a_result_while_the_run_works_is_kept(finished_run):
    from tritex.oneshot import handed_out

    out, result, run = finished_run
    mine = out / "shark.glb"
    with pytest.raises(ConfigError) as err:
        run(lambda out_dir: mine.write_bytes(b"the user's own shark"))
    assert str(err.value) == (f"{mine}: was put there while the run worked and is not the result of an earlier tritex run here, "
                              f"so it was left as it is; the result is {result}: move the file away and rerun")
    assert mine.read_bytes() == b"the user's own shark" and handed_out(out) == {}


def test_a_result_handed_out_earlier_is_replaced_and_one_edited_meanwhile_is_not(finished_run):
    from tritex.oneshot import file_digest, handed_out

    out, result, run = finished_run
    assert run() == [out / "shark.glb"]
    assert (out / "shark.glb").read_bytes() == b"the shark's result"
    assert handed_out(out) == {"shark.glb": file_digest(out / "shark.glb")}
    assert run() == [out / "shark.glb"]  # kept: an unchanged earlier copy is replaced
    with pytest.raises(ConfigError, match=re.escape(f"{out / 'shark.glb'}: was put there while the run worked")):
        run(lambda out_dir: (out_dir / "shark.glb").write_bytes(b"edited while the run worked"))
    assert (out / "shark.glb").read_bytes() == b"edited while the run worked"


def test_a_file_put_there_between_the_check_and_the_copy_is_kept(finished_run, monkeypatch):
    """The copy is placed with no-replace semantics: even a file that appears after the last check stays."""
    from tritex import oneshot

    out, result, run = finished_run
    copy = shutil.copyfile

    def copy_then_intrude(src, dst):
        copy(src, dst)
        (out / "shark.glb").write_bytes(b"just in time")

    monkeypatch.setattr(oneshot.shutil, "copyfile", copy_then_intrude)
    with pytest.raises(ConfigError, match=re.escape(f"{out / 'shark.glb'}: was put there while the run worked")):
        run()
    assert (out / "shark.glb").read_bytes() == b"just in time"
    assert not [p for p in out.iterdir() if p.name.startswith(".shark.glb")]  # no temporary copy left


# ---------------------------------------------------------------------------------------------
# job logs: the rules' `> {log:q} 2>&1`


def test_the_workflow_shell_refuses_a_link_at_a_log(tmp_path, outside):
    """The prefix common.smk gives every rule's shell: a redirect to a link placed at a log's name fails."""
    prefix = re.search(r'^shell\.prefix\("([^"]+)"\)$', (REPO / "workflow/rules/common.smk").read_text(), re.M).group(1)
    before = snapshot(outside)
    (tmp_path / "a.log").symlink_to(outside / "secret.txt")
    (tmp_path / "b.log").symlink_to(outside / "absent.txt")
    for log in ("a.log", "b.log"):
        proc = subprocess.run(["bash", "-c", f"{prefix}echo job output > {log} 2>&1"], cwd=tmp_path, capture_output=True, text=True)
        assert proc.returncode == 1 and f"{log}: cannot overwrite existing file" in proc.stderr, proc.stderr
    assert snapshot(outside) == before and sorted(outside.iterdir()) == [outside / "secret.txt"]


def test_a_job_log_that_is_a_link_is_not_written_through(tmp_path, outside):
    """Snakemake removes a job's old log (the link itself) before the job; the job writes a new file."""
    shutil.copy(CLOWNFISH, tmp_path / "clownfish.glb")
    shutil.copy(SHARK, tmp_path / "shark.glb")
    config = {"preset": "cpu", "categories": {"fish": {"sources": {"clownfish": "clownfish.glb"}, "targets": {"shark": "shark.glb"}}}}
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(config))
    log = tmp_path / "results" / "logs" / "normalize" / "shark.log"
    log.parent.mkdir(parents=True)
    log.symlink_to(outside / "secret.txt")
    before = snapshot(outside)
    run_snakemake(tmp_path, "--cores", "1", "results/normalized/shark.glb", timeout=300)
    assert snapshot(outside) == before
    assert not log.is_symlink() and "normalized" in log.read_text()


def test_a_plain_snakemake_run_refuses_a_link_in_place_of_a_folder_below_results(tmp_path, outside):
    """The jobs write their logs into results/logs/<rule>/ by name: a linked folder there is refused before any job."""
    shutil.copy(CLOWNFISH, tmp_path / "clownfish.glb")
    shutil.copy(SHARK, tmp_path / "shark.glb")
    config = {"preset": "cpu", "categories": {"fish": {"sources": {"clownfish": "clownfish.glb"}, "targets": {"shark": "shark.glb"}}}}
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(config))
    (tmp_path / "results" / "logs").mkdir(parents=True)
    (tmp_path / "results" / "logs" / "normalize").symlink_to(outside)
    before = snapshot(outside)
    proc = run_snakemake(tmp_path, "--cores", "1", "results/normalized/shark.glb", check=False, timeout=300)
    assert proc.returncode != 0
    assert (f"{Path('results/logs/normalize')}: cannot write: it is a symbolic link in place of a folder tritex writes into; "
            "remove it") in proc.stderr + proc.stdout
    assert snapshot(outside) == before and sorted(outside.iterdir()) == [outside / "secret.txt"]
    assert not (tmp_path / "results" / "normalized").exists()


# ---------------------------------------------------------------------------------------------
# normalize never replaces a file it reads, nor a JSON it did not write


def normalize(capsys, *argv) -> tuple[int, str]:
    code = main(["normalize", *map(str, argv)])
    return code, capsys.readouterr().err.strip()


def tetra_gltf(folder: Path, buffer: str, image: str | None = None) -> Path:
    """A textured tetrahedron in `folder`/model.gltf whose buffer is the file `buffer` (and texture `image`)."""
    import PIL.Image

    positions = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32)
    indices = np.array([0, 2, 1, 0, 1, 3, 0, 3, 2, 1, 2, 3], np.uint32)
    uv = np.array([[0, 0], [1, 0], [0, 1], [1, 1]], np.float32)
    blob = positions.tobytes() + indices.tobytes() + uv.tobytes()
    views = [(0, 48), (48, 48), (96, 32)]
    header = {
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
        "buffers": [{"byteLength": len(blob), "uri": buffer}],
        "bufferViews": [{"buffer": 0, "byteOffset": o, "byteLength": n} for o, n in views],
        "accessors": [{"bufferView": 0, "componentType": 5126, "type": "VEC3", "count": 4, "min": [0, 0, 0], "max": [1, 1, 1]},
                      {"bufferView": 1, "componentType": 5125, "type": "SCALAR", "count": 12},
                      {"bufferView": 2, "componentType": 5126, "type": "VEC2", "count": 4}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 2}, "indices": 1,
                                    **({"material": 0} if image else {})}]}],
    }
    if image:
        PIL.Image.new("RGB", (4, 4), (200, 30, 30)).save(folder / image, "PNG")
        header.update(images=[{"uri": image}], textures=[{"source": 0}],
                      materials=[{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}])
    (folder / buffer).write_bytes(blob)
    (folder / "model.gltf").write_text(json.dumps(header))
    return folder / "model.gltf"


def test_normalize_refuses_to_replace_its_input(tmp_path, capsys):
    mesh = tmp_path / "in.glb"
    shutil.copy(CLOWNFISH, mesh)
    os.link(mesh, tmp_path / "same.glb")
    (tmp_path / "alias.glb").symlink_to(mesh)
    before = snapshot(tmp_path)
    refusal = f"it is the input mesh {mesh}, and normalize never replaces a file it reads; choose another output"
    for out, transform in [(mesh, tmp_path / "x.json"), (tmp_path / "same.glb", tmp_path / "x.json"), (tmp_path / "o.glb", mesh)]:
        code, err = normalize(capsys, mesh, out, "--transform", transform)
        named = out if out != tmp_path / "o.glb" else transform
        assert code == 1 and err == f"tritex normalize: error: {named}: cannot write: {refusal}"
    code, err = normalize(capsys, mesh, tmp_path / "alias.glb", "--transform", tmp_path / "x.json")
    assert code == 1 and err == f"tritex normalize: error: {tmp_path / 'alias.glb'}: cannot write: {LINK}"
    assert snapshot(tmp_path) == before


def test_normalize_keeps_a_json_it_did_not_write(tmp_path, capsys):
    mesh = tmp_path / "in.glb"
    shutil.copy(CLOWNFISH, mesh)
    (tmp_path / "notes.json").write_text('{"my": "notes"}\n')
    (tmp_path / "list.json").write_text('[1, 2]\n')
    before = snapshot(tmp_path)
    for out, extra in [(tmp_path / "notes.glb", ()), (tmp_path / "o.glb", ("--transform", tmp_path / "list.json"))]:
        code, err = normalize(capsys, mesh, out, *extra)
        named = tmp_path / ("notes.json" if not extra else "list.json")
        assert code == 1 and err == (f"tritex normalize: error: {named}: cannot write: it exists and is not a normalization "
                                     "transform tritex wrote (a JSON object with to_normalized and to_original), so normalize "
                                     "keeps it; move it away or give --transform")
    assert snapshot(tmp_path) == before
    assert normalize(capsys, mesh, tmp_path / "o.glb")[0] == 0  # kept: its own JSON is replaced on a rerun
    first = (tmp_path / "o.json").read_bytes()
    assert normalize(capsys, mesh, tmp_path / "o.glb", "--rotate", "90", "0", "0")[0] == 0
    assert (tmp_path / "o.json").read_bytes() != first and "to_original" in json.loads((tmp_path / "o.json").read_text())


@pytest.mark.parametrize("out, transform, named", [
    ("buf.glb", None, "buf.json"),  # the implicit JSON of buf.glb is the buffer
    ("o.glb", "tex.png", "tex.png"),
])
def test_normalize_refuses_to_replace_a_file_its_gltf_reads(tmp_path, capsys, out, transform, named):
    src = tetra_gltf(tmp_path, "buf.json", image="tex.png")
    before = snapshot(tmp_path)
    code, err = normalize(capsys, src, tmp_path / out, *(("--transform", tmp_path / transform) if transform else ()))
    assert code == 1 and err == (f"tritex normalize: error: {tmp_path / named}: cannot write: it is a file the input {src} reads, "
                                 "and normalize never replaces a file it reads; choose another output")
    assert snapshot(tmp_path) == before
