"""The repository's Snakemake workflow as a benchmark drives it: its config, a run, the train rule's
settings, the jobs' own figures (Snakemake's benchmark TSVs), per job and per rule, and a finished
job's recorded command run again alone."""

from __future__ import annotations

import csv
import json
import re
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


def stage_shares(jobs: list[dict]) -> list[dict]:
    """`rule_summary` with each stage's share of the summed job time, largest first (ALL last)."""
    summary = rule_summary(jobs)
    if not summary:
        return []
    total = summary[-1]["sum_s"]
    stages = sorted(summary[:-1], key=lambda r: -r["sum_s"])
    return [{"stage": r["rule"], "jobs": r["jobs"], "job_s": r["sum_s"],
             "share_pct": 100 * r["sum_s"] / total if total else float("nan"),
             "mean_s": r["mean_s"], "max_s": r["max_s"], "max_rss_mb": r["max_rss_mb"]} for r in [*stages, summary[-1]]]


def recorded_commands(work: Path, rule: str) -> list[dict]:
    """The shell commands Snakemake ran for `rule`'s jobs in `work`, as its metadata recorded them
    (`--detailed-summary`): what ran, not a rebuild. One entry per job: `command`, `outputs`, `logs`
    and `job`, the job's name in `job_benchmarks` (its log path under results/logs, as the
    workflow's rules name logs and benchmarks alike)."""
    work = Path(work)
    cmd = snakemake_command(work, "--cores", 1, "--configfile", work / "config.yaml", "--detailed-summary")
    proc = subprocess.run(cmd, env=thread_env(), capture_output=True, text=True)
    if proc.returncode != 0:
        sys.exit(f"snakemake --detailed-summary failed in {work}:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    lines = proc.stdout.splitlines()
    start = next((i for i, line in enumerate(lines) if line.startswith("output_file\t")), None)
    if start is None:
        raise RuntimeError(f"no summary table in snakemake --detailed-summary's output in {work}:\n{proc.stdout[-2000:]}")
    columns = lines[start].split("\t")
    jobs: dict[str, dict] = {}
    for line in lines[start + 1:]:
        row = dict(zip(columns, line.split("\t")))
        if row.get("rule") != rule or row.get("shellcmd", "-") == "-":
            continue
        job = jobs.setdefault(row["shellcmd"], {"command": row["shellcmd"], "outputs": [], "logs": []})
        job["outputs"].append(row["output_file"])
        job["logs"] = [log for log in row["log-file(s)"].split(",") if log != "-"]
    for job in jobs.values():
        if not job["logs"] or not job["logs"][0].startswith("results/logs/"):
            raise RuntimeError(f"{rule} job without a log under results/logs: {job['command']}")
        job["job"] = str(Path(job["logs"][0]).relative_to("results/logs").with_suffix(""))
    return list(jobs.values())


def run_alone(work: Path, job: dict, scratch: Path) -> float:
    """Wall seconds of `job`'s recorded command run again by itself in `work`, its outputs and logs moved
    under `scratch` (its inputs are the workflow's own). The environment is the one Snakemake gave the job:
    `run_snakemake`'s, with the thread variables Snakemake sets to the job's threads (its `--threads`)."""
    work, scratch = Path(work), Path(scratch).resolve()
    paths = sorted({*job["outputs"], *job["logs"]}, key=len, reverse=True)
    pattern = re.compile(r"(?<![\w/.-])(" + "|".join(map(re.escape, paths)) + r")(?![\w/.-])")
    command, moved = pattern.subn(lambda m: str(scratch / m.group(1)), job["command"])
    if not moved:
        raise RuntimeError(f"none of {paths} in the recorded command, so it would overwrite the workflow's files: {command}")
    for path in paths:
        (scratch / path).parent.mkdir(parents=True, exist_ok=True)
        (scratch / path).unlink(missing_ok=True)
    threads = re.search(r"--threads (\d+)", command)
    env = thread_env()
    if threads:
        env.update({var: threads.group(1) for var in ("OMP_NUM_THREADS", "GOTO_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                                      "MKL_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")})
    start = time.perf_counter()
    proc = subprocess.run(["bash", "-c", "set -euo pipefail; " + command], cwd=work, env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if proc.returncode != 0:
        logs = "".join((scratch / log).read_text()[-3000:] for log in job["logs"] if (scratch / log).exists())
        raise RuntimeError(f"{job['job']} failed when run alone:\n{command}\n{proc.stderr[-2000:]}{logs}")
    return seconds
