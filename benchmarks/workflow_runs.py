"""The repository's Snakemake workflow as a benchmark drives it: its config, a run, the train rule's
settings, and the jobs' own figures (Snakemake's benchmark TSVs), per job and per rule."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from benchenv import thread_env
from tritex.runtime.atomic import write_bytes_atomic
from tritex.runtime.snakemake_runner import snakemake_command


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
