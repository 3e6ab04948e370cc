"""Shared helpers of the benchmark scripts: paths, timing, peak memory, workflow runs, tables, plots.

Every benchmark writes `results/bench/<name>.md` (its markdown tables), `<name>.csv` and PNG plots
there, and prints the markdown; `run_all.py` collects them into `results/bench/README.md`.

Peak memory is the process's own VmHWM from /proc/self/status. `reset_peak_rss` clears it
(`/proc/self/clear_refs`, value 5), so each stage of an in-process benchmark gets its own peak;
a command line run is measured in a fresh interpreter (`measure_command`), whose VmHWM belongs
to that process image alone. Snakemake jobs are measured by Snakemake's benchmark TSVs.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import hashlib
import io
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from tritex.eval.evaluate import markdown_table  # noqa: E402
from tritex.runtime.atomic import write_bytes_atomic  # noqa: E402
from tritex.geometry.mesh_io import load_mesh, save_glb  # noqa: E402
from tritex.geometry.mesh import Mesh  # noqa: E402
from tritex.runtime.snakemake_runner import snakemake_command  # noqa: E402

MESHES = REPO / "resources" / "meshes"
DEMO = REPO / "resources" / "demo"
BENCH_DIR = REPO / "results" / "bench"
# The committed results README.md's figures are rendered from (benchmarks/render_readme.py).
RESULTS_DIR = REPO / "benchmarks" / "results"
VENV_BIN = Path(sys.executable).parent


# ---------------------------------------------------------------------------------------------
# environment and arguments


def thread_env(threads: int | None = None, base: dict | None = None) -> dict:
    """Environment for child processes: the venv's tools first on PATH, offscreen GL, thread caps."""
    from tritex.runtime.threads import environment

    env = environment(threads, base, wait={})
    env["PATH"] = str(VENV_BIN) + os.pathsep + env.get("PATH", "")
    env.setdefault("PYOPENGL_PLATFORM", "osmesa")
    return env


def set_threads(threads: int) -> None:
    """Cap this process's BLAS/OpenMP and torch threads (call before heavy imports where possible)."""
    from tritex.runtime.threads import environment

    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    os.environ.update(environment(threads, wait={}))
    import torch

    torch.set_num_threads(threads)


def parser(doc: str, name: str) -> argparse.ArgumentParser:
    """The arguments every benchmark shares: --quick, --threads, --out (default results/bench)."""
    p = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="tiny sizes and steps (under 2 minutes), for checking the script")
    p.add_argument("--threads", type=int, default=2, help="CPU threads for torch and BLAS (default 2)")
    p.add_argument("--out", default=str(BENCH_DIR), help=f"output folder for {name}.md/.csv/.png (default results/bench)")
    return p


# ---------------------------------------------------------------------------------------------
# timing and memory


def timed(fn, *args, **kwargs):
    """(result, seconds) of one call."""
    start = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - start


def median_time(fn, repeats: int, warmup: int = 1) -> tuple[float, list[float]]:
    """Median seconds of `repeats` calls after `warmup` untimed ones, and all the times."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), times


def _status_mb(field: str, pid: str = "self") -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"{field} not in /proc/{pid}/status")


def peak_rss_mb() -> float:
    """Peak resident memory of this process (VmHWM), MB."""
    return _status_mb("VmHWM")


def rss_mb() -> float:
    return _status_mb("VmRSS")


def reset_peak_rss() -> bool:
    """Reset VmHWM to the current RSS so the next peak is a stage's own; False where refused."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


class Stages:
    """Rows of (stage, seconds, peak RSS MB) for one in-process benchmark.

    `with stages("name"): ...` times the block; the peak is the process's VmHWM during it
    (reset first, so it includes what was already resident but not earlier stages' peaks).
    """

    def __init__(self):
        self.rows: list[dict] = []

    @contextlib.contextmanager
    def __call__(self, name: str, **extra):
        reset_peak_rss()
        start = time.perf_counter()
        yield
        seconds = time.perf_counter() - start
        self.rows.append({"stage": name, "seconds": seconds, "peak_rss_mb": peak_rss_mb(), **extra})
        print(f"# {name}: {seconds:.2f} s", file=sys.stderr, flush=True)

    def add(self, name: str, seconds: float, peak_mb: float | None = None, **extra) -> None:
        self.rows.append({"stage": name, "seconds": seconds, "peak_rss_mb": peak_mb, **extra})
        print(f"# {name}: {seconds:.2f} s", file=sys.stderr, flush=True)

    def seconds(self, name: str) -> float:
        return next(r["seconds"] for r in self.rows if r["stage"] == name)


# A fresh interpreter that runs a module's main(argv) and reports its own wall time and VmHWM.
_MEASURE = r"""
import json, sys, time
out, module, argv = sys.argv[1], sys.argv[2], sys.argv[3:]
start = time.perf_counter()
rc = 0
try:
    sys.argv = [module, *argv]
    mod = __import__(module, fromlist=["main"])
    rc = mod.main(argv) or 0
except SystemExit as exc:
    rc = exc.code if isinstance(exc.code, int) else 1
seconds = time.perf_counter() - start
hwm = next(int(l.split()[1]) / 1024 for l in open("/proc/self/status") if l.startswith("VmHWM:"))
json.dump({"rc": rc, "inner_seconds": seconds, "peak_rss_mb": hwm}, open(out, "w"))
sys.exit(rc)
"""


def measure_command(module: str, argv: list[str], threads: int | None = None, cwd=None, check: bool = True) -> dict:
    """Run `python -m module argv` in a fresh process: wall seconds (with interpreter start and
    imports, what a user waits for), the module's own seconds, the process's peak RSS, its stdout and
    its stderr. `check=False` measures a run that is meant to fail (a refused input) too."""
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as fh:
        report = fh.name
    try:
        start = time.perf_counter()
        proc = subprocess.run([sys.executable, "-c", _MEASURE, report, module, *map(str, argv)],
                              env=thread_env(threads), cwd=cwd, capture_output=True, text=True)
        wall = time.perf_counter() - start
        if check and proc.returncode != 0:
            raise RuntimeError(f"{module} {' '.join(map(str, argv))} failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
        result = json.loads(Path(report).read_text())
    finally:
        Path(report).unlink(missing_ok=True)
    return {"seconds": wall, "stdout": proc.stdout, "stderr": proc.stderr, **result}


# ---------------------------------------------------------------------------------------------
# the workflow


def write_config(work: Path, config: dict) -> Path:
    import yaml

    path = Path(work) / "config.yaml"
    write_bytes_atomic(path, yaml.safe_dump(config, sort_keys=False).encode())
    return path


def run_snakemake(work: Path, targets: list[str], cores: int = 2, dry_run: bool = False, extra=()) -> float:
    """Run the repository's workflow in `work` (config.yaml there) for `targets`; wall seconds.

    Exits with the tail of Snakemake's output when it fails."""
    work = Path(work)
    cmd = snakemake_command(work, "--cores", cores, "--configfile", work / "config.yaml", "--rerun-incomplete", *extra)
    if dry_run:
        cmd += ["-n", "--quiet", "rules"]
    cmd += ["--", *targets]
    start = time.perf_counter()
    proc = subprocess.run(cmd, env=thread_env(), capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if proc.returncode != 0:
        sys.exit(f"workflow failed in {work}:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return seconds


def train_settings(config: dict) -> str:
    """The `--settings` JSON the workflow's train rule passes for `config` (see common.smk)."""
    from tritex.config.loading import resolve

    cfg = resolve(config)
    return json.dumps({k: cfg[k] for k in ("train", "model", "triplane", "seed")} | {"features": {"dims": cfg["features"]["dims"]}},
                      sort_keys=True)


def job_benchmarks(work: Path, rules=None, match=None) -> list[dict]:
    """Snakemake benchmark TSVs under work/results/benchmarks: one row per job.

    rule is the first path component; `rules` keeps only those, `match(path)` filters the rest."""
    root = Path(work) / "results" / "benchmarks"
    rows = []
    for tsv in sorted(root.rglob("*.tsv")):
        rel = tsv.relative_to(root)
        rule = rel.parts[0] if len(rel.parts) > 1 else rel.stem
        if rules is not None and rule not in rules:
            continue
        if match is not None and not match(rel):
            continue
        with open(tsv) as fh:
            rec = next(csv.DictReader(fh, delimiter="\t"))
        rss = rec.get("max_rss", "NA")
        rows.append({"rule": rule, "job": str(rel.with_suffix("")), "s": float(rec["s"]),
                     "max_rss_mb": float(rss) if rss not in ("NA", "", "-") else float("nan")})
    return rows


def rule_summary(jobs: list[dict]) -> list[dict]:
    """Per rule: jobs, summed and mean seconds, largest max RSS."""
    out = []
    for rule in sorted({j["rule"] for j in jobs}, key=lambda r: [j["rule"] for j in jobs].index(r)):
        sel = [j for j in jobs if j["rule"] == rule]
        secs = [j["s"] for j in sel]
        rss = [j["max_rss_mb"] for j in sel if not np.isnan(j["max_rss_mb"])]
        out.append({"rule": rule, "jobs": len(sel), "sum_s": float(sum(secs)), "mean_s": float(np.mean(secs)),
                    "max_s": float(max(secs)), "max_rss_mb": float(max(rss)) if rss else float("nan")})
    if out:
        total = [j["s"] for j in jobs]
        out.append({"rule": "ALL", "jobs": len(jobs), "sum_s": float(sum(total)), "mean_s": float(np.mean(total)),
                    "max_s": float(max(total)), "max_rss_mb": float(np.nanmax([r["max_rss_mb"] for r in out]))})
    return out


# ---------------------------------------------------------------------------------------------
# meshes


def mesh_file(rel: str) -> Path:
    """A mesh of the shared collection (category/file.glb) or, as 'demo:...', of resources/demo."""
    return DEMO / rel[5:] if rel.startswith("demo:") else MESHES / rel


def at_face_count(mesh: Mesh, faces: int) -> Mesh:
    """Bare geometry of `mesh` at about `faces` faces: subdivided (4x per pass) until it has at
    least that many, then decimated down to the budget with fast-simplification."""
    from tritex.eval.deform import subdivide_sliding
    from tritex.geometry.stages import simplify

    geom = mesh.bare()
    while len(geom.faces) < faces:
        geom = subdivide_sliding(geom)
    return simplify(geom, faces) if len(geom.faces) > faces else geom


def distinct_variants(bases: dict[str, Mesh], count: int, seed: int = 0) -> list[tuple[str, Mesh]]:
    """`count` different shapes from a few meshes: anisotropic scale, warp, bend and rotation
    with parameters drawn per variant (`tritex.eval.deform`), so no two share a geometry.

    Returns (name, bare mesh) pairs named `<base>_<index>`, cycling over the bases."""
    from tritex.eval.deform import anisotropic_scale, bend, small_rotation, smooth_warp

    rng = np.random.default_rng(seed)
    names = list(bases)
    out = []
    for i in range(count):
        base = names[i % len(names)]
        m = bases[base].bare()
        m = anisotropic_scale(m, rng.uniform(0.8, 1.25, size=3))
        m = smooth_warp(m, amplitude=float(rng.uniform(0.01, 0.04)), frequency=float(rng.uniform(1.0, 2.5)), seed=int(rng.integers(1 << 30)))
        angle = float(rng.uniform(-25, 25))
        try:
            m = bend(m, angle_deg=angle)
        except ValueError:  # too thick to bend that far: the other changes keep it distinct
            pass
        m = small_rotation(m, max_deg=8.0, seed=int(rng.integers(1 << 30)))
        out.append((f"{base}_{i:03d}", m))
    return out


def save_meshes(items: list[tuple[str, Mesh]], folder: Path) -> dict[str, str]:
    folder = Path(folder)
    paths = {}
    for name, mesh in items:
        path = folder / f"{name}.glb"
        if not path.exists():
            save_glb(mesh, path)
        paths[name] = str(path)
    return paths


# ---------------------------------------------------------------------------------------------
# cache keys: every cache under results/bench/work lives under the key of the code and settings that made it

# What trains a model from prepared files, and what prepares them (normalize, simplify, features).
TRAIN_MODULES = ["tritex.model.train", "tritex.config.loading"]
PREPARE_MODULES = ["tritex.geometry.stages", "tritex.features"]


def cache_key(settings: dict, modules: list[str]) -> str:
    """16 hex digits: the settings as canonical JSON, and the source of `modules`: `tritex.*` modules with
    everything they import (tritex/runtime/codeversion.py, as the workflow's rule versions), or repo-relative files
    (`benchmarks/common.py`). A cache stored under its key is reused only by the same code and settings."""
    from tritex.runtime.codeversion import modules_digest

    h = hashlib.sha256(json.dumps(settings, sort_keys=True, separators=(",", ":"), default=str).encode())
    h.update(modules_digest([m for m in modules if m.startswith("tritex")], REPO / "tritex").encode())
    for rel in sorted(m for m in modules if not m.startswith("tritex")):
        h.update(rel.encode() + b"\0" + (REPO / rel).read_bytes())
    return h.hexdigest()[:16]


def repo_rel(path) -> str:
    """A path as a cache setting: relative to the repository where it lies inside it."""
    path = Path(path).resolve()
    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)


# ---------------------------------------------------------------------------------------------
# a tiny trained model, for timing inference (its quality is irrelevant)


def tiny_model(work: Path, source_path, steps: int, view_bank: int = 12, threads: int = 2) -> Path:
    """Train a cpu-preset model on one source for a few steps (cached in work/<cache key>/model.pt).

    Uses the package's own path: normalize, simplify, geometric features, `tritex.model.train.train`
    without augmented variants, so the checkpoint is the same kind the workflow writes."""
    from tritex.config.loading import resolve
    from tritex.features import FeatureConfig, extract_to_file
    from tritex.geometry.stages import normalize_file, simplify_file
    from tritex.model.train import TrainConfig, train

    settings = {"source": repo_rel(source_path), "steps": steps, "view_bank": view_bank, "preset": "cpu"}
    work = Path(work) / cache_key(settings, TRAIN_MODULES + PREPARE_MODULES)
    model = work / "model.pt"
    if model.exists():
        return model
    work.mkdir(parents=True, exist_ok=True)
    resolved = resolve({"preset": "cpu"})
    normalize_file(source_path, work / "source.glb", work / "source.json", require_appearance=True)
    simplified = simplify_file(work / "source.glb", work / "source_simplified.glb", resolved["simplify"]["faces"])
    fcfg = FeatureConfig(backends=resolved["features"]["backend"])
    extract_to_file(simplified, fcfg, work / "source.h5", str(source_path))
    cfg = TrainConfig.from_sections(resolved)
    cfg.steps, cfg.view_bank, cfg.checkpoint_every = steps, view_bank, max(steps, 1)
    train(work / "source.glb", [work / "source.h5"], [], model, cfg, resolved["model"], work / "source.json", "cpu",
          log=io.StringIO())
    return model


def shared_tiny_model(out_dir, quick: bool) -> Path:
    """The tiny Spot model that bench_stages and bench_scaling share (results/bench/work/tiny_model)."""
    return tiny_model(Path(out_dir) / "work" / "tiny_model", mesh_file("quadrupeds/spot_cow.glb"), steps=2 if quick else 10)


# ---------------------------------------------------------------------------------------------
# ground-truth benchmark (deformed copies of real textured meshes), shared by baselines and ablation

# benchmark category -> {mesh name: file}; quick mode keeps the first mesh of each category.
GT_CATEGORIES = {
    "fish": {"fish3": "fish/quaternius_fish3.glb", "blub": "fish/blub.glb"},
    "quadrupeds": {"cow": "quadrupeds/quaternius_cow.glb", "spot": "quadrupeds/spot_cow.glb"},
}
GT_DEFORMATIONS = ["aniso", "warp", "bend"]
GT_SOURCES = [name for meshes in GT_CATEGORIES.values() for name in meshes]


def gt_benchmark(work: Path, quick: bool, deformations=None, sources=None) -> tuple[dict, list[dict]]:
    """Make the ground-truth targets and the workflow config that prepares them.

    Each source mesh is its own workflow category (its targets are its own deformed copies, the
    only ones with a ground truth). Returns (config, pairs); a pair is {category (benchmark),
    wf_category, source, target, gt, bare}. `sources` keeps only those source meshes."""
    from tritex.eval.deform import make_benchmark

    work = Path(work)
    deformations = list(deformations or (GT_DEFORMATIONS[:1] if quick else GT_DEFORMATIONS))
    pairs, categories, gt = [], {}, {}
    for category, meshes in GT_CATEGORIES.items():
        for name, rel in list(meshes.items())[: 1 if quick else None]:
            if sources and name not in sources:
                continue
            src = str(mesh_file(rel))
            spec = {"meshes": {name: src}, "deformations": deformations, "seed": 0}
            folder = work / "gt" / name / cache_key(spec | {"meshes": {name: repo_rel(src)}}, ["tritex.eval.deform"])
            manifest = folder / "manifest.json"
            if manifest.exists():
                rows = json.loads(manifest.read_text())
            else:
                rows = make_benchmark(spec, folder)
            targets = {}
            for r in rows:
                target = f"{name}_{r['deformation']}"
                targets[target] = str(folder / r["bare"])
                gt[target] = str(folder / r["gt"])
                pairs.append({"category": category, "wf_category": name, "source": name, "target": target,
                              "gt": gt[target], "bare": targets[target]})
            categories[name] = {"sources": {name: src}, "targets": targets}
    config = {"preset": "cpu", "categories": categories, "evaluation": {"ground_truth": gt}}
    return config, pairs


def quick_overrides(config: dict, steps: int | None, quick: bool) -> dict:
    """Shrink a cpu-preset config for --quick (1 augmentation, small bake) and set the steps."""
    config = dict(config)
    if quick:
        config["augment"] = {"count": 1}
        config["bake"] = {"size": 256}
        config["train"] = {"view_bank": 12}
    if steps:
        config["train"] = dict(config.get("train") or {}, steps=int(steps))
    return config


def gt_prepared(pair: dict, work: Path) -> dict:
    """The workflow's files for one ground-truth pair (paths inside work/results)."""
    r = Path(work) / "results"
    return {"source": r / "normalized" / f"{pair['source']}.glb", "mesh": r / "normalized" / f"{pair['target']}.glb",
            "frame": r / "normalized" / f"{pair['target']}.json", "features": r / "features" / f"{pair['target']}.h5",
            "network": r / "transfer" / pair["wf_category"] / pair["source"] / f"{pair['target']}.glb"}


def gt_inputs(pairs: list[dict], config: dict) -> list[str]:
    """Workflow outputs that prepare every asset of the benchmark and the sources' variants."""
    from tritex.config.loading import resolve

    count = resolve(config)["augment"]["count"]
    out = []
    for a in sorted({p["source"] for p in pairs} | {p["target"] for p in pairs}):
        out += [f"results/normalized/{a}.glb", f"results/features/{a}.h5"]
    for s in sorted({p["source"] for p in pairs}):
        out += [f"results/features/augmented/{s}/{k}.h5" for k in range(count)]
        out += [f"results/augmented/{s}/{k}.json" for k in range(count)]
    return out


def score_result(pair: dict, work: Path, result_glb, size: int, inception: str = "", clip: str = "") -> dict:
    """`tritex.eval.evaluate.evaluate_pair` of one result against the pair's ground truth (10 views)."""
    from tritex.eval.evaluate import evaluate_pair

    files = gt_prepared(pair, work)
    return evaluate_pair(files["source"], result_glb, files["frame"], pair["gt"], size, inception, clip)


METRICS = ("psnr", "ssim", "delta_e", "sharpness", "hist_to_source", "sifid", "clip")


def category_summary(rows: list[dict], group_key: str) -> list[dict]:
    """Per value of `group_key` (method or variant): means per category, then across categories
    (`tritex.eval.metrics.average_by_category`), one row per (group, category) plus its ALL row."""
    from tritex.eval.metrics.protocol import average_by_category

    out = []
    for group in dict.fromkeys(r[group_key] for r in rows):
        sel = [r for r in rows if r[group_key] == group]
        keys = [k for k in METRICS if all(k in r for r in sel)]
        avg = average_by_category(sel, keys)
        for cat, values in avg["per_category"].items():
            out.append({group_key: group, "category": cat, "pairs": values["n"]} | {k: values[k] for k in keys})
        out.append({group_key: group, "category": "ALL", "pairs": len(sel)} | avg["overall"])
    return out


# ---------------------------------------------------------------------------------------------
# output: tables, CSV, plots, the machine


def fmt_rows(rows: list[dict], digits: dict | None = None) -> list[dict]:
    """Round floats for display (default 3 significant-ish decimals)."""
    digits = digits or {}
    out = []
    for r in rows:
        o = {}
        for k, v in r.items():
            if isinstance(v, float):
                d = digits.get(k)
                o[k] = "nan" if np.isnan(v) else (f"{v:.{d}f}" if d is not None else f"{v:.4g}")
            else:
                o[k] = v
        out.append(o)
    return out


def table(rows: list[dict], columns=None, digits: dict | None = None) -> str:
    if not rows:
        return "(no rows)\n"
    columns = list(columns or rows[0])
    return markdown_table(fmt_rows(rows, digits), columns)


def write_csv(path, rows: list[dict], columns=None) -> None:
    columns = list(columns or (rows[0] if rows else []))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    write_bytes_atomic(path, buf.getvalue().encode())


def write_report(out_dir, name: str, markdown: str, csv_rows: dict[str, list[dict]] | None = None,
                 values: dict | None = None, quick: bool = False) -> Path:
    """results/bench/<name>.md (printed too), one CSV per entry (<name>.csv or <name>_<key>.csv) and the
    results file README.md renders (`write_results`: the markdown's tables and `values`)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{name}.md"
    write_bytes_atomic(path, markdown.encode())
    for key, rows in (csv_rows or {}).items():
        if rows:
            write_csv(out_dir / (f"{name}.csv" if key == "" else f"{name}_{key}.csv"), rows)
    write_results(name, markdown, values, quick=quick, out_dir=out_dir)
    print(markdown, flush=True)
    return path


# Names of each benchmark's markdown tables, in the order it prints them: README.md's blocks name them
# (`<!-- bench:NAME.TABLE:start -->`); a table past the list is `table<i>`.
RESULT_TABLES = {
    "feature_choice": ["pairs", "summary"],
    "correspondence": ["categories", "targets", "goals", "timings"],
    "cross_instance": ["timings"],
    "fmap_speed": ["stages"],
    "quality": ["pairs"],
    "quality_source_point": ["pairs"],
    "stages": ["stages"],
    "train_step": ["step"],
    "scene": ["scene"],
    "projection": ["projection", "model_step"],
    "features": ["features"],
    "bake": ["bake"],
    "baselines": ["summary", "categories"],
    "scaling": ["sizes", "assets"],
    "ablation": ["summary", "categories", "paper", "train"],
    "ablation_heads": ["summary", "categories", "paper", "train"],
    "appearance_loss": ["losses"],
    "dag": ["dag"],
    "hostile": ["files"],
    "demo": ["demo", "train"],
    "train_profile": ["stages", "command"],
    "train_load": ["load", "threads"],
}


def parse_markdown_tables(markdown: str) -> list[dict]:
    """Every pipe table of a markdown text: [{columns, rows}], cells as the text shows them."""
    tables, lines = [], markdown.splitlines()
    i = 0
    while i < len(lines):
        if lines[i].startswith("|") and i + 1 < len(lines) and set(lines[i + 1].replace("|", "").strip()) <= set("-: ") \
                and lines[i + 1].startswith("|"):
            cells = lambda line: [c.strip() for c in line.strip().strip("|").split("|")]  # noqa: E731
            table = {"columns": cells(lines[i]), "rows": []}
            i += 2
            while i < len(lines) and lines[i].startswith("|"):
                table["rows"].append(cells(lines[i]))
                i += 1
            tables.append(table)
        else:
            i += 1
    return tables


def write_results(name: str, markdown: str = "", values: dict | None = None, quick: bool = False, out_dir=None,
                  extra_tables: dict[str, list[dict]] | None = None, command: str | None = None) -> Path:
    """benchmarks/results/<name>.json: the tables of `markdown` (named by RESULT_TABLES), `values` (figures
    README.md's sentences quote) and where they come from (machine, date, load, command line, git commit).
    A --quick run writes to <out_dir>/results/ instead: tiny runs never replace the committed figures."""
    names = RESULT_TABLES.get(name, [])
    found = [t for t in parse_markdown_tables(markdown) if t["columns"] != ["item", "value"]]  # not the machine table
    tables = {(names[i] if i < len(names) else f"table{i}"): t for i, t in enumerate(found)}
    for key, rows in (extra_tables or {}).items():
        rows = fmt_rows(rows)
        tables[key] = {"columns": list(rows[0]) if rows else [], "rows": [[str(r.get(c, "")) for c in rows[0]] for r in rows]}
    machine = machine_description()
    command = command or " ".join(["benchmarks/" + Path(sys.argv[0]).name, *sys.argv[1:]])
    command = command.replace(str(REPO) + "/", "")  # the checkout's own paths, relative
    doc = {
        "benchmark": name,
        "source": f"measured by {command}",
        "meta": {
            "date": time.strftime("%Y-%m-%d"),
            "cpu": machine["cpu"],
            "machine": f"{machine['cpu']}, {machine['cores (visible / usable)']} cores, {machine['ram_gb']} GB RAM, torch {machine['torch']}",
            "load_average": machine["load average (1, 5, 15 min)"],
            "command": command,
            "git_commit": machine["tritex"],
        },
        "tables": tables,
        "values": values or {},
    }
    folder = Path(out_dir or BENCH_DIR) / "results" if quick else RESULTS_DIR
    if os.environ.get("TRITEX_BENCH_RESULTS"):  # run_all.py --quick: scripts without --quick of their own
        folder = Path(os.environ["TRITEX_BENCH_RESULTS"])
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.json"
    write_bytes_atomic(path, (json.dumps(doc, indent=1, sort_keys=True, default=float) + "\n").encode())
    return path


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path) -> None:
    plt = _pyplot()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    write_bytes_atomic(path, buf.getvalue())


def plot_lines(path, x, series: dict[str, list[float]], xlabel: str, ylabel: str, title: str,
               logx: bool = False, logy: bool = False) -> None:
    """One line per series over the same x values (NaN points are skipped)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, ys in series.items():
        ys = np.asarray(ys, np.float64)
        keep = ~np.isnan(ys)
        ax.plot(np.asarray(x)[keep], ys[keep], marker="o", label=label)
    from matplotlib.ticker import ScalarFormatter

    if logx:
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(ScalarFormatter())
    if logy:
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(ScalarFormatter())
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save(fig, path)


def plot_bars(path, groups: list[str], series: dict[str, list[float]], ylabel: str, title: str, horizontal: bool = False) -> None:
    """Grouped bars: one group per entry of `groups`, one bar per series."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(max(5, 1.2 * len(groups) * max(1, len(series)) / 2), 4))
    width = 0.8 / max(1, len(series))
    pos = np.arange(len(groups))
    for i, (label, ys) in enumerate(series.items()):
        if horizontal:
            ax.barh(pos + i * width, ys, height=width, label=label)
        else:
            ax.bar(pos + i * width, ys, width=width, label=label)
    ticks = pos + width * (len(series) - 1) / 2
    if horizontal:
        ax.set_yticks(ticks, groups)
        ax.set_xlabel(ylabel)
    else:
        ax.set_xticks(ticks, groups, rotation=20, ha="right")
        ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3, axis="x" if horizontal else "y")
    if len(series) > 1:
        ax.legend(fontsize=8)
    _save(fig, path)


def machine_description() -> dict:
    """CPU model, cores, RAM, library versions, date and load: the context of every figure."""
    import torch

    cpu = "unknown"
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    mem_gb = float("nan")
    with contextlib.suppress(OSError, StopIteration):
        kb = next(int(l.split()[1]) for l in Path("/proc/meminfo").read_text().splitlines() if l.startswith("MemTotal:"))
        mem_gb = kb / 1024**2
    commit = ""
    with contextlib.suppress(OSError, subprocess.SubprocessError):
        commit = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    import tritex

    return {
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "cpu": cpu,
        "cores (visible / usable)": f"{os.cpu_count()} / {len(os.sched_getaffinity(0))}",
        "ram_gb": f"{mem_gb:.1f}",
        "load average (1, 5, 15 min)": " ".join(f"{x:.2f}" for x in os.getloadavg()),
        "python": platform.python_version(),
        "torch": f"{torch.__version__} ({torch.get_num_threads()} threads default, cuda {torch.cuda.is_available()})",
        "numpy": np.__version__,
        "tritex": f"{tritex.__version__} (git {commit or 'unknown'})",
        "os": platform.platform(),
    }


def machine_markdown() -> str:
    return table([{"item": k, "value": v} for k, v in machine_description().items()])


def add_evaluation_arguments(p) -> None:
    """The evaluation options the ground-truth benchmarks share."""
    p.add_argument("--eval-size", type=int, help="evaluation view size (default 256; quick 128)")
    p.add_argument("--inception", default="", help="InceptionV3 weights file: adds SIFID")
    p.add_argument("--clip", default="", help="local CLIP model directory: adds CLIP similarity")
    p.add_argument("--sources", nargs="+", choices=GT_SOURCES, help="only these source meshes (default: all four)")


def gt_work(out: Path, steps: int | None, quick: bool, sources=None):
    """The ground-truth benchmark's folder, config and pairs, shared by baselines and ablation.

    Both write the same config.yaml for the same steps and sources, so neither makes the other
    retrain: the workflow's model of a source is the network of the baselines and the "full"
    row of the ablation.
    """
    work = Path(out) / "work" / "gt"
    work.mkdir(parents=True, exist_ok=True)
    config, pairs = gt_benchmark(work, quick, sources=sources)
    if not pairs:
        raise SystemExit(f"no ground-truth source among {sources}; known: {', '.join(GT_SOURCES)}")
    config = quick_overrides(config, steps or (20 if quick else None), quick)
    write_config(work, config)
    return work, config, pairs
