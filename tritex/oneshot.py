"""`tritex run`: the whole chain for one source and a few targets, without writing a config by hand.

It writes a config into the output directory and runs the same Snakemake workflow there, so
results are cached in DIR/results and a rerun with one more target computes only that target.
Only that config counts: a config.yaml or Snakemake profile lying around is not read.
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

from .atomic import atomic_path
from .errors import ConfigError, MeshError
from .progress import Follower
from .settings import DEFAULT_PRESET
from .snakemake_runner import SNAKEFILE, snakemake_command
from .supervise import exclusive_use, failure_message, run_workflow, unlock_if_stale

CATEGORY = "run"


def asset_name(path: Path) -> str:
    """A config-safe asset name from a file name."""
    name = re.sub(r"[^A-Za-z0-9_.-]", "_", path.stem)[:120]
    return name if re.match(r"^[A-Za-z0-9]", name) else f"a{name}"


def oneshot_config(source: Path, targets: list[Path], method: str, preset: str) -> dict:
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
        "categories": {CATEGORY: {"sources": {src_name: str(source)}, "targets": {n: str(p) for n, p in names.items()}}},
        **({"transfer": {"method": method}} if method else {}),
    }


def run(source, targets, out_dir, method: str | None = None, preset: str = DEFAULT_PRESET, cores: int = 2, extra_args=(),
        overrides: dict | None = None) -> list[Path]:
    """Write DIR/tritex-run.yaml, validate it, and run the workflow in DIR on that config alone.

    Paths are made absolute but links are kept, so a link's name (and extension) is what counts.
    """
    import yaml

    from .config import asset_table, resolve, validate

    source = Path(os.path.abspath(source))
    targets = [Path(os.path.abspath(t)) for t in targets]
    for p in [source, *targets]:
        if not p.is_file():
            raise MeshError(p, "file not found")
    out_dir = Path(os.path.abspath(out_dir))
    out_dir.mkdir(parents=True, exist_ok=True)
    if not SNAKEFILE.is_file():
        raise ConfigError(f"{SNAKEFILE}: the workflow is not next to the package; run tritex from its repository checkout")
    config = oneshot_config(source, targets, method, preset)
    for key, value in (overrides or {}).items():
        if key in ("categories", "preset"):
            raise ConfigError(f"--settings may not set {key!r}; use --source/--target/--preset")
        config[key] = value
    config_path = out_dir / "tritex-run.yaml"
    validate(config, config_name=f"{config_path.name} (from --source, --target and --settings)")
    asset_table(resolve(config))
    with atomic_path(config_path) as tmp:
        tmp.write_text(yaml.safe_dump(config, sort_keys=False))
    src_name = next(iter(config["categories"][CATEGORY]["sources"]))
    wanted = {n: out_dir / "results" / "transfer" / CATEGORY / src_name / f"{n}.glb" for n in config["categories"][CATEGORY]["targets"]}
    base = snakemake_command(out_dir, "--configfile", config_path, "--profile", "none", "--workflow-profile", "none")
    targets = [str(p.relative_to(out_dir)) for p in wanted.values()]
    with exclusive_use(out_dir) as lock:
        follower = Follower(out_dir / "results" / "logs" / "tritex-run.log")  # only once the folder is ours
        unlock_if_stale(out_dir, base)
        code = run_workflow([*base, "--cores", str(cores), "--rerun-incomplete", "--printshellcmds", *extra_args, *targets], lock,
                            follower.feed)
    follower.finish(code)
    if code != 0:
        raise RuntimeError(failure_message(out_dir, code))
    written = []
    for name, result in wanted.items():
        final = out_dir / f"{Path(config['categories'][CATEGORY]['targets'][name]).stem}.glb"
        with atomic_path(final) as tmp:
            shutil.copyfile(result, tmp)
        written.append(final)
    return written
