"""`tritex run`: the whole chain for one source and a few targets, without writing a config by hand.

It writes a config into the output directory and runs the same Snakemake workflow there, so
results are cached in DIR/results and a rerun with one more target computes only that target.
Only that config counts: a config.yaml or Snakemake profile lying around is not read.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import shutil
from pathlib import Path

from tritex.runtime.atomic import atomic_path, check_real_folders
from tritex.runtime.errors import ConfigError, MeshError, WriteError, display_path
from tritex.runtime.json_file import read_json
from tritex.runtime.progress import Follower
from tritex.geometry.provenance import check_transfer
from tritex.config.settings import DEFAULT_PRESET
from tritex.runtime.snakemake_runner import SNAKEFILE, snakemake_command
from tritex.runtime.supervise import exclusive_use, failure_message, run_workflow, unlock_if_stale

CATEGORY = "run"


def asset_name(path: Path) -> str:
    """A config-safe asset name from a file name."""
    name = re.sub(r"[^A-Za-z0-9_.-]", "_", path.stem)[:120]
    return name if re.match(r"^[A-Za-z0-9]", name) else f"a{name}"


def oneshot_config(source: Path, targets: list[Path], method: str, preset: str, kind: str | None = None) -> dict:
    """The run's config: one category of the source and its targets, of `kind` when given (it picks the
    learned checkpoint, `correspond.learned`; else the kind is the category's name, unknown to the table)."""
    src_name = asset_name(source)
    names: dict[str, Path] = {}
    for t in targets:
        name = asset_name(t)
        if name == src_name:
            name = f"{name}_target"
        if name in names and names[name] != t:
            raise ConfigError(f"targets {names[name]} and {t} map to the same output name {name}.glb; rename one")
        names[name] = t
    return {
        "preset": preset,
        "categories": {CATEGORY: {"sources": {src_name: str(source)}, "targets": {n: str(p) for n, p in names.items()},
                                  **({"kind": kind} if kind else {})}},
        **({"transfer": {"method": method}} if method else {}),
    }


def check_inputs_are_not_outputs(inputs: list[tuple[str, Path]], outputs: dict[Path, Path], out_dir: Path) -> None:
    """Refuse a run whose result would replace one of its own inputs (`inputs`: (option, file) pairs;
    `outputs`: DIR/<stem>.glb -> the target it is for), or whose input lies where the workflow writes."""
    work = [os.path.realpath(out_dir / "results"), os.path.realpath(out_dir / ".snakemake")]
    for option, path in inputs:
        real = os.path.realpath(path)
        if any(os.path.commonpath([real, w]) == w for w in work):
            raise ConfigError(f"{display_path(path)}: an input of this run ({option}) lies in {display_path(out_dir)}'s "
                              "results, which the run writes; copy it elsewhere or choose another --out")
        for final, target in outputs.items():
            if final.exists() and os.path.samefile(final, path):
                raise ConfigError(f"{display_path(final)}: is an input of this run ({option}), and the result for --target "
                                  f"{display_path(target)} would replace it; choose another --out or rename the file")


HANDED_OUT = Path("results") / "handed_out.json"


def file_digest(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def handed_out(out_dir: Path) -> dict[str, str]:
    """{file name: sha256} of the results earlier runs copied into `out_dir`; {} when none or unreadable."""
    try:
        record = read_json(out_dir / HANDED_OUT, dict, "record of the results handed out")
    except MeshError:
        return {}
    return record if all(isinstance(v, str) for v in record.values()) else {}


def record_handed_out(out_dir: Path, finals: list[Path], digests: list[str] | None = None) -> None:
    """Add the results just copied into `out_dir` to its record, so a later run knows them as its own even
    after the cached transfer behind them changed (another method, a run that failed half way).
    `digests`: the sha256 of what was copied (else read from the files, which someone may have replaced since)."""
    digests = digests or [file_digest(final) for final in finals]
    record = handed_out(out_dir) | {final.name: digest for final, digest in zip(finals, digests)}
    with atomic_path(out_dir / HANDED_OUT, root=out_dir) as tmp:
        tmp.write_text(json.dumps(record, indent=1, sort_keys=True))


def check_no_foreign_files(out_dir: Path, finals: list[Path]) -> None:
    """Refuse to replace a DIR/<stem>.glb that is not this folder's earlier result: a file an earlier tritex
    run copied there (`handed_out`), byte for byte as it left it."""
    record = handed_out(out_dir)
    for final in finals:
        if not os.path.lexists(final):
            continue
        if final.is_symlink() or not final.is_file() or record.get(final.name) != file_digest(final):
            raise ConfigError(f"{display_path(final)}: already exists and is not the result of an earlier tritex run here; "
                              "a result would replace it, so move it away or choose another --out")


def hand_out(out_dir: Path, result: Path, final: Path) -> str:
    """Copy `result` to `final` (DIR/<stem>.glb) under the lock, and return the copy's sha256.

    Checked again here, not only before the run: `final` must be absent or the copy an earlier run handed
    out, unchanged; and the copy is placed without replacing anything, so a file put there while the
    run worked (even between this check and the copy) is left as it is.
    """
    moved = (f"{display_path(final)}: was put there while the run worked and is not the result of an earlier tritex run "
             f"here, so it was left as it is; the result is {display_path(result)}: move the file away and rerun")
    try:
        if os.path.lexists(final):
            check_no_foreign_files(out_dir, [final])
            os.unlink(final)
        with atomic_path(final, replace=False, root=out_dir) as tmp:
            shutil.copyfile(result, tmp)
            digest = file_digest(tmp)
        return digest
    except ConfigError:
        raise ConfigError(moved) from None
    except WriteError as exc:
        if exc.errno != errno.EEXIST:
            raise
        raise ConfigError(moved) from None


def check_targets_mappable(targets: list[Path], resolved: dict) -> None:
    """When the run fits correspondences (fmap, or aligning network and nn), refuse a target no map can be
    fitted on now, not after minutes of preparing it (`tritex.transfer.correspond.check_mappable_file`)."""
    section = resolved["transfer"]
    methods = {section["method"], *section["compare"]}
    if "fmap" in methods or (section["align"] == "auto" and methods & {"network", "nn"}):
        from tritex.transfer.correspond import check_mappable_file
        from tritex.config.settings import Limits

        for target in targets:
            check_mappable_file(target, Limits(**resolved["limits"]))


def run(source, targets, out_dir, method: str | None = None, preset: str = DEFAULT_PRESET, cores: int = 2, extra_args=(),
        overrides: dict | None = None, kind: str | None = None) -> list[Path]:
    """Check everything, take DIR's lock, then write DIR/tritex-run.yaml and run the workflow in DIR on that config alone.

    Nothing is created before the config is valid and no result can replace an input
    (`check_inputs_are_not_outputs`), nothing is written in DIR before its lock is held, and no file
    there is replaced that is not an earlier result of this folder's (`check_no_foreign_files`).
    Paths are made absolute but links are kept, so a link's name (and extension) is what counts.
    """
    from tritex.config.loading import asset_table, check_no_braces, deep_merge, resolve, validate

    source = Path(os.path.abspath(source))
    targets = [Path(os.path.abspath(t)) for t in targets]
    for option, p in [("--source", source)] + [("--target", t) for t in targets]:
        check_no_braces(p, option)
    for p in [source, *targets]:
        if not p.is_file():
            raise MeshError(p, "file not found")
    out_dir = Path(os.path.abspath(out_dir))
    check_no_braces(out_dir, "--out")  # Snakemake's --directory: 'o{1}' fails in a regular expression
    if not SNAKEFILE.is_file():
        raise ConfigError(f"{SNAKEFILE}: the workflow is not next to the package; run tritex from its repository checkout")
    config = oneshot_config(source, targets, method, preset, kind)
    for key in overrides or {}:
        if key in ("categories", "preset"):
            raise ConfigError(f"--settings may not set {key!r}; use --source/--target/--preset")
    config = deep_merge(config, overrides or {})  # key by key: a `transfer` section keeps --method
    config_path = out_dir / "tritex-run.yaml"
    validate(config, config_name=f"{config_path.name} (from --source, --target and --settings)")
    resolved = resolve(config)
    asset_table(resolved)
    src_name = next(iter(config["categories"][CATEGORY]["sources"]))
    chosen = config["categories"][CATEGORY]["targets"]
    wanted = {n: out_dir / "results" / "transfer" / CATEGORY / src_name / f"{n}.glb" for n in chosen}
    finals = {n: out_dir / f"{Path(chosen[n]).stem}.glb" for n in chosen}
    check_inputs_are_not_outputs([("--source", source)] + [("--target", t) for t in targets],
                                 {finals[n]: Path(chosen[n]) for n in chosen}, out_dir)
    check_targets_mappable(targets, resolved)
    check_no_foreign_files(out_dir, list(finals.values()))  # before anything is created, and again once the folder is ours
    out_dir.mkdir(parents=True, exist_ok=True)
    base = snakemake_command(out_dir, "--configfile", config_path, "--profile", "none", "--workflow-profile", "none")
    with exclusive_use(out_dir) as lock:
        check_no_foreign_files(out_dir, list(finals.values()))
        check_real_folders(out_dir / "results")  # the jobs and Snakemake write there by name
        check_real_folders(out_dir / ".snakemake", levels=1)
        write_config(config_path, config)
        # only once the folder is ours
        follower = Follower(out_dir / "results" / "logs" / "tritex-run.log", workdir=out_dir, targets=len(chosen))
        unlock_if_stale(out_dir, base)
        code = run_workflow([*base, "--cores", str(cores), "--rerun-incomplete", "--printshellcmds", *extra_args, "transfers"],
                            lock, follower.feed)
        follower.finish(code)
        if code != 0:
            raise RuntimeError(failure_message(out_dir, code))
        method = resolved["transfer"]["method"]
        made = [name for name in wanted if wanted[name].is_file()]
        recorded = chunk_failures(out_dir)
        failed = {n: recorded.get(n, {"error": "no result was written"}) for n in wanted if n not in made}
        copied: dict[Path, str] = {}
        try:
            for name in made:
                check_transfer(wanted[name], method, src_name)
                copied[finals[name]] = hand_out(out_dir, wanted[name], finals[name])
        finally:
            record_handed_out(out_dir, list(copied), list(copied.values()))
        if failed:
            listed = "; ".join(f"{chosen[n]}: {failed[n]['error']}" for n in sorted(failed)[:5])
            raise RuntimeError(f"{len(failed)} of {len(chosen)} targets failed ({len(made)} written to {display_path(out_dir)}): "
                               f"{listed}{' ...' if len(failed) > 5 else ''}")
    return list(finals.values())


def chunk_failures(out_dir: Path) -> dict[str, dict]:
    """Target -> its failure, as the folder's chunk manifests record it (a chunked run goes on past a
    broken target; per-target jobs stop the run instead)."""
    from tritex.runtime.batch import earlier_failures

    return earlier_failures(sorted((out_dir / "results" / "chunks").glob("transfer-*/*.json")))


def write_config(path: Path, config: dict) -> None:
    import yaml

    with atomic_path(path) as tmp:
        tmp.write_text(yaml.safe_dump(config, sort_keys=False))
