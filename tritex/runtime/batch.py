"""One job for a chunk of targets: the per-target commands of a stage run in one process, each cached
and failing on its own.

A dataset of thousands of targets as one Snakemake job per target and stage builds a DAG too large
to plan (docs/cluster.md). With `batch` on, the workflow groups targets into chunks and runs each
stage of a chunk as one job: `tritex batch` runs every item's command (the very argument list the
per-target rule runs) in this process, so the per-target files are the same files, byte for byte.

- **Chunks.** A target's chunk is a hash of its name, among a power of two of chunks: adding a
  target changes one chunk, and the chunks regroup only when the count doubles.
- **Per-target cache.** Snakemake reruns a chunk's job when its item list, settings or code change,
  but an item whose stamp (a digest of its command, the stage's code version and its input files'
  bytes, and each output's sha256) matches is kept as it is: a new target in a chunk costs one
  target's work. The stamp goes before the command runs, so a job killed half way never leaves an
  old stamp beside a new output, and an output that is not the one stamped (replaced, edited) is redone.
- **Killed items.** A marker beside the stamp says which item is running. An item that kills the
  process (a crash in a native library, the out-of-memory killer) leaves it, and when the job runs
  again that item fails with a one-line error instead of killing it once more; it is retried once
  its key (command, code version, input bytes) changes, or when its marker is deleted.
- **Outputs Snakemake does not see.** Snakemake knows a chunk by its manifest alone; `outputs_check`
  gives the job a param that changes when an output the manifest says was made is gone or has
  another size or time, so the chunk is planned again and redoes that item (docs/cluster.md says why this way).
- **Failures.** An item that fails (or whose inputs an earlier stage could not make) loses its
  outputs and stamp and is listed in the chunk's manifest with its one-line error; the others go
  on. `collect_failures` names each broken target once, at the stage where it broke
  (results/eval/failures.csv).

Standard library only at import: the Snakefile reads `chunk_count` and `chunk_of` when it builds the DAG.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

from tritex.runtime.errors import MeshError
from tritex.runtime.json_file import read_json

KEPT, DONE, FAILED, SKIPPED = "kept", "done", "failed", "skipped"
KILLED = ("killed its process during an earlier run (signal or out of memory); not retried until its command, "
          "code or inputs change")


def chunk_count(targets: int, per_chunk: int) -> int:
    """The number of chunks for `targets` targets of about `per_chunk` each: the power of two at or above
    targets / per_chunk, so it changes only when the dataset doubles (and then regroups every chunk)."""
    needed = -(-int(targets) // max(1, int(per_chunk)))
    return 1 << max(0, needed - 1).bit_length()


def chunk_of(name: str, chunks: int) -> int:
    """A target's chunk: a stable hash of its name, so the other targets stay where they were."""
    return int.from_bytes(hashlib.sha256(name.encode()).digest()[:8], "big") % int(chunks)


def _digest_file(path: str, cache: dict) -> str:
    if path not in cache:
        h = hashlib.sha256()
        with open(path, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
        cache[path] = h.hexdigest()
    return cache[path]


def item_key(item: dict, version: str, digests: dict) -> str:
    """What an item's outputs depend on: its command, the stage's code version and its inputs' bytes."""
    parts = {"argv": item["argv"], "version": version, "inputs": [[p, _digest_file(p, digests)] for p in item["inputs"]]}
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()


def _stamp_path(stamps: Path, name: str, suffix: str = ".json") -> Path:
    """An item's stamp (`.json`) or running marker (`.running`) in the stage's stamp folder."""
    path = (stamps / f"{name}{suffix}").resolve()
    if not path.is_relative_to(stamps.resolve()):
        raise ValueError(f"item name {name!r} leaves the stamp folder {stamps}")
    return path


def _record(path: Path) -> dict:
    """A stamp or running marker as written; {} when there is none (or it is not one of ours)."""
    try:
        return read_json(path, dict, "chunk stamp")
    except MeshError:
        return {}


def read_manifest(path) -> dict:
    """A chunk's manifest, checked (`tritex.runtime.json_file`): a stage name and items that each name
    themselves, their target, their status and their outputs; anything else is one MeshError naming it."""
    manifest = read_json(path, dict, "chunk manifest")
    items = manifest.get("items")
    fields_ok = lambda item: (isinstance(item, dict) and all(isinstance(item.get(k), str) for k in ("name", "target", "status"))  # noqa: E731
                              and isinstance(item.get("outputs"), list) and all(isinstance(o, str) for o in item["outputs"]))
    if not isinstance(manifest.get("stage"), str) or not isinstance(items, list) or not all(map(fields_ok, items)):
        raise MeshError(path, "cannot read chunk manifest: expected a stage and a list of items, each with a name, "
                              "target, status and list of outputs")
    return manifest


def _output_digests(outputs: list[str]) -> dict[str, str] | None:
    """Each output's sha256, or None when one is missing."""
    if not all(os.path.isfile(p) for p in outputs):
        return None
    return {p: _digest_file(p, {}) for p in outputs}


def _is_current(stamp: Path, key: str, outputs: list[str]) -> bool:
    """Whether the stamp is for this key and every output is, byte for byte, the one it stamped."""
    record = _record(stamp)
    if record.get("key") != key:
        return False
    digests = _output_digests(outputs)
    return digests is not None and record.get("outputs") == digests


def _remove(paths) -> None:
    for path in paths:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)


def _last_error(text: str) -> str:
    """The one line a tritex command ends a failure with (`tritex STAGE: error: ...`), else the last line."""
    lines = [line for line in text.splitlines() if line.strip()]
    errors = [line for line in lines if ": error: " in line]
    return (errors or lines or ["failed without a message"])[-1]


def _run_command(main, argv: list[str]) -> tuple[bool, str]:
    """Run one `tritex` command in this process (`main`: the CLI's entry point, which returns an exit
    code); (succeeded, its stderr). Its output goes on to this job's log."""
    from tritex.runtime.errors import one_line

    err = io.StringIO()
    try:
        with contextlib.redirect_stderr(err):
            code = main(argv)
    except SystemExit as exc:  # argparse refusing an argument
        code = exc.code if isinstance(exc.code, int) else 2
    except Exception as exc:  # noqa: BLE001 - one item's bug or bad file must not end the chunk
        err.write(f"tritex {argv[0]}: error: {type(exc).__name__}: {one_line(' '.join(str(exc).split()))}\n")
        code = 1
    sys.stderr.write(err.getvalue())
    return code == 0, err.getvalue()


def earlier_failures(manifests) -> dict[str, dict]:
    """Target -> the failure an earlier stage's manifest records for it (its first)."""
    out: dict[str, dict] = {}
    for path in manifests:
        manifest = read_manifest(path)
        for item in manifest["items"]:
            if item["status"] in (FAILED, SKIPPED):
                out.setdefault(item["target"], {"stage": item.get("failed_stage", manifest["stage"]), "error": item["error"]})
    return out


class Interrupted(BaseException):
    """The job was told to stop (SIGTERM: a time limit, a cancelled job): the item running is not to blame."""


@contextlib.contextmanager
def _sigterm_interrupts():
    """While a chunk runs, SIGTERM raises Interrupted (as Ctrl-C raises KeyboardInterrupt), so the item it
    stops takes its running marker away and is tried again next time."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum, frame):
        raise Interrupted(signal.Signals(signum).name)

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _run_item(main, item: dict, key: str, stamp: Path, marker: Path, runtime_args) -> dict:
    """Run one item's command, its stamp gone and its running marker in place until it returns; its
    status (and error). Only what ends the process (a signal, the out-of-memory killer) leaves the
    marker: an exception, Interrupted and KeyboardInterrupt included, takes it away."""
    from tritex.runtime.atomic import write_json_atomic

    _remove([stamp])
    write_json_atomic(marker, {"key": key})
    try:
        ok, err = _run_command(main, list(item["argv"]) + list(runtime_args))
        digests = _output_digests(item["outputs"]) if ok else None
        if digests is not None:
            write_json_atomic(stamp, {"key": key, "outputs": digests})
            return {"status": DONE}
        _remove(item["outputs"])
        return {"status": FAILED, "error": _last_error(err) if not ok else "no output written"}
    finally:
        _remove([marker])


def _item_status(main, item: dict, stamps: Path, version: str, digests: dict, upstream: dict, stage: str, runtime_args) -> dict:
    """Skip an item whose inputs are missing, keep a current one, fail one that killed an earlier run, run the rest."""
    stamp, marker = _stamp_path(stamps, item["name"]), _stamp_path(stamps, item["name"], ".running")
    missing = [p for p in item["inputs"] if not os.path.isfile(p)]
    if missing:
        _remove(item["outputs"] + [stamp])
        cause = upstream.get(item["target"])
        return {"status": SKIPPED, "error": cause["error"] if cause else f"missing input {missing[0]}",
                "failed_stage": cause["stage"] if cause else stage}
    key = item_key(item, version, digests)
    if _is_current(stamp, key, item["outputs"]):
        _remove([marker])
        return {"status": KEPT}
    if _record(marker).get("key") == key:
        _remove(item["outputs"] + [stamp])
        return {"status": FAILED, "error": KILLED}
    return _run_item(main, item, key, stamp, marker, runtime_args)


def run_chunk(main, stage: str, items: list[dict], manifest_path, stamps, version: str, runtime_args=(), after=(),
              outputs_check: str = "") -> dict:
    """Run or keep every item of a chunk with `main` (`tritex.cli.main`) and write its manifest; returns the manifest.

    An item is {name, target, argv, inputs, outputs}: `argv` is the `tritex` command without the
    runtime-only arguments (`runtime_args`, e.g. --threads), which reach every command but not the stamp.
    `after` are the manifests of the stages this one reads, to say why a missing input is missing.
    `outputs_check` is the job's `outputs_check` param, kept in the manifest for the next plan.
    """
    from tritex.runtime.atomic import write_json_atomic

    stamps = Path(stamps)
    for item in items:
        _stamp_path(stamps, item["name"])
    upstream = earlier_failures(after)
    digests: dict[str, str] = {}
    records = []
    start = time.monotonic()
    with _sigterm_interrupts():
        for index, item in enumerate(items, 1):
            began = time.monotonic()
            try:
                status = _item_status(main, item, stamps, version, digests, upstream, stage, runtime_args)
            except Interrupted as exc:
                raise SystemExit(f"tritex batch {stage}: stopped by {exc} during {item['name']}, which is tried again next time")
            record = {"name": item["name"], "target": item["target"], "outputs": item["outputs"]} | status
            if status["status"] in (DONE, KEPT):
                record["stats"] = {p: _stat(p) for p in item["outputs"]}
            records.append(record)
            elapsed = time.monotonic() - start
            left = elapsed / index * (len(items) - index)
            print(f"[{stage} {index}/{len(items)}] {item['name']}: {status['status']} in {time.monotonic() - began:.1f} s "
                  f"(about {left:.0f} s left)", file=sys.stderr, flush=True)
    counts = {s: sum(r["status"] == s for r in records) for s in (DONE, KEPT, FAILED, SKIPPED)}
    manifest = {"stage": stage, "counts": counts, "items": records, "outputs_check": outputs_check}
    write_json_atomic(manifest_path, manifest)
    print(f"[{stage}] {len(records)} items: " + ", ".join(f"{n} {s}" for s, n in counts.items()), file=sys.stderr)
    return manifest


def _stat(path: str) -> list[int]:
    """What a plan can afford to compare of a file: its size and modification time."""
    st = os.stat(path)
    return [st.st_size, st.st_mtime_ns]


def _changed(item: dict) -> list[str]:
    """The outputs of a made or kept item that are gone, or not the size and time the manifest saw."""
    seen = item.get("stats", {})
    return [p for p in item["outputs"] if not os.path.isfile(p) or (p in seen and _stat(p) != seen[p])]


def outputs_check(manifest_path) -> str:
    """The chunk job's `outputs_check` param, read when Snakemake plans: the value the manifest kept while
    every output it says its items made is there as it saw it (size and time), else a new value, so
    that Snakemake's params trigger plans the job again (and the job redoes the items whose outputs
    are gone or are not the bytes stamped). A stat per output, no hashing: the job compares the bytes."""
    path = Path(manifest_path)
    try:
        if not os.path.lexists(path):
            return ""
        manifest = read_manifest(path)
        kept = str(manifest.get("outputs_check", ""))
        changed = [p for item in manifest["items"] if item["status"] in (DONE, KEPT) for p in _changed(item)]
    except (MeshError, OSError, ValueError, AttributeError, KeyError, TypeError):  # not a manifest of ours: plan the job again
        return f"unreadable manifest ({path.lstat().st_mtime_ns})"
    if not changed:
        return kept
    digest = hashlib.sha256(repr((kept, changed)).encode()).hexdigest()[:12]
    return f"{len(changed)} made output(s) gone or changed, first {changed[0]} ({digest})"


def produced(manifests) -> list[str]:
    """The outputs of every item the chunks made or kept, in manifest order."""
    out = []
    for path in manifests:
        out += [p for item in read_manifest(path)["items"] if item["status"] in (DONE, KEPT) for p in item["outputs"]]
    return out


FAILURE_COLUMNS = ("target", "stage", "item", "error")


def collect_failures(manifests, out_csv) -> list[dict]:
    """Each target that failed, once: the stage and item where it first broke, and its error (later
    stages only skipped it)."""
    from tritex.runtime.atomic import write_bytes_atomic

    rows: dict[str, dict] = {}
    for path in manifests:
        manifest = read_manifest(path)
        for item in manifest["items"]:
            if item["status"] == FAILED:
                rows.setdefault(item["target"], {"target": item["target"], "stage": manifest["stage"], "item": item["name"], "error": item["error"]})
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=FAILURE_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(sorted(rows.values(), key=lambda r: r["target"]))
    write_bytes_atomic(out_csv, buf.getvalue().encode())
    return list(rows.values())
