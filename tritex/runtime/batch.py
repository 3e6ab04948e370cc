"""One job for a chunk of targets: the per-target commands of a stage run in one process, each cached
and failing on its own.

A dataset of thousands of targets as one Snakemake job per target and stage builds a DAG too large
to plan (docs/cluster.md). With `batch` on, the workflow groups targets into chunks and runs each
stage of a chunk as one job: `tritex batch` runs every item's command (the very argument list the
per-target rule runs) in this process, so the per-target files are the same files, byte for byte.

- **Chunks.** A target's chunk is a hash of its name, among a power of two of chunks: adding a
  target changes one chunk, and the chunks regroup only when the count doubles.
- **Per-target cache.** Snakemake reruns a chunk's job when its item list, settings or code change,
  but an item whose outputs exist and whose stamp (a digest of its command, the stage's code
  version and its input files' bytes) matches is kept as it is: a new target in a chunk costs one
  target's work.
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
import sys
import time
from pathlib import Path

KEPT, DONE, FAILED, SKIPPED = "kept", "done", "failed", "skipped"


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


def _stamp_path(stamps: Path, name: str) -> Path:
    path = (stamps / f"{name}.json").resolve()
    if not path.is_relative_to(stamps.resolve()):
        raise ValueError(f"item name {name!r} leaves the stamp folder {stamps}")
    return path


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
        manifest = json.loads(Path(path).read_text())
        for item in manifest["items"]:
            if item["status"] in (FAILED, SKIPPED):
                out.setdefault(item["target"], {"stage": item.get("failed_stage", manifest["stage"]), "error": item["error"]})
    return out


def run_chunk(main, stage: str, items: list[dict], manifest_path, stamps, version: str, runtime_args=(), after=()) -> dict:
    """Run or keep every item of a chunk with `main` (`tritex.cli.main`) and write its manifest; returns the manifest.

    An item is {name, target, argv, inputs, outputs}: `argv` is the `tritex` command without the
    runtime-only arguments (`runtime_args`, e.g. --threads), which reach every command but not the stamp.
    `after` are the manifests of the stages this one reads, to say why a missing input is missing.
    """
    from tritex.runtime.atomic import write_json_atomic

    stamps = Path(stamps)
    upstream = earlier_failures(after)
    digests: dict[str, str] = {}
    records = []
    start = time.monotonic()
    for index, item in enumerate(items, 1):
        record = {"name": item["name"], "target": item["target"], "outputs": item["outputs"]}
        stamp = _stamp_path(stamps, item["name"])
        missing = [p for p in item["inputs"] if not os.path.isfile(p)]
        began = time.monotonic()
        if missing:
            _remove(item["outputs"] + [stamp])
            cause = upstream.get(item["target"])
            record |= {"status": SKIPPED, "error": cause["error"] if cause else f"missing input {missing[0]}"}
            record["failed_stage"] = cause["stage"] if cause else stage
        else:
            key = item_key(item, version, digests)
            current = stamp.is_file() and json.loads(stamp.read_text()).get("key") == key
            if current and all(os.path.isfile(p) for p in item["outputs"]):
                record["status"] = KEPT
            else:
                ok, err = _run_command(main, list(item["argv"]) + list(runtime_args))
                if ok and all(os.path.isfile(p) for p in item["outputs"]):
                    write_json_atomic(stamp, {"key": key})
                    record["status"] = DONE
                else:
                    _remove(item["outputs"] + [stamp])
                    record |= {"status": FAILED, "error": _last_error(err) if not ok else "no output written"}
        records.append(record)
        elapsed = time.monotonic() - start
        left = elapsed / index * (len(items) - index)
        print(f"[{stage} {index}/{len(items)}] {item['name']}: {record['status']} in {time.monotonic() - began:.1f} s "
              f"(about {left:.0f} s left)", file=sys.stderr, flush=True)
    counts = {s: sum(r["status"] == s for r in records) for s in (DONE, KEPT, FAILED, SKIPPED)}
    manifest = {"stage": stage, "counts": counts, "items": records}
    write_json_atomic(manifest_path, manifest)
    print(f"[{stage}] {len(records)} items: " + ", ".join(f"{n} {s}" for s, n in counts.items()), file=sys.stderr)
    return manifest


def produced(manifests) -> list[str]:
    """The outputs of every item the chunks made or kept, in manifest order."""
    out = []
    for path in manifests:
        out += [p for item in json.loads(Path(path).read_text())["items"] if item["status"] in (DONE, KEPT) for p in item["outputs"]]
    return out


FAILURE_COLUMNS = ("target", "stage", "item", "error")


def collect_failures(manifests, out_csv) -> list[dict]:
    """Each target that failed, once: the stage and item where it first broke, and its error (later
    stages only skipped it)."""
    from tritex.runtime.atomic import write_bytes_atomic

    rows: dict[str, dict] = {}
    for path in manifests:
        manifest = json.loads(Path(path).read_text())
        for item in manifest["items"]:
            if item["status"] == FAILED:
                rows.setdefault(item["target"], {"target": item["target"], "stage": manifest["stage"], "item": item["name"], "error": item["error"]})
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=FAILURE_COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(sorted(rows.values(), key=lambda r: r["target"]))
    write_bytes_atomic(out_csv, buf.getvalue().encode())
    return list(rows.values())
