"""DAG build time and memory of the workflow for 1,000, 10,000 and 50,000 targets, printed as a markdown table.

Run: .venv/bin/python benchmarks/bench_dag.py [--sizes 1000 10000 50000] [--sources 3] [--profile N]
Each size gets a temporary project: one category, a few sources and N targets, all symlinks to one
small demo mesh (DAG building reads no mesh), with the default settings, under which more than
`batch.min_targets` targets run in chunks (tritex.runtime.batch). Every figure is one
`snakemake -n --quiet rules host` process from start to exit, measured with /usr/bin/time (wall
seconds, peak RSS), and a cluster-mode start until its first submission. Up to 1,000 targets the
per-target plan (chunking off) is measured beside it, for comparison.
`--profile N` also runs cProfile on the full dry run at size N and prints where the time goes:
per snakemake phase, in this repository's code, and the top functions by own time.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tritex.runtime.snakemake_runner import snakemake_command, tool_env  # noqa: E402
import reporting  # noqa: E402  (benchmarks/reporting.py, beside this script)

MESH = REPO / "resources" / "demo" / "fish" / "clownfish.glb"


def make_project(root: Path, n_targets: int, n_sources: int, changes: dict | None = None) -> Path:
    """A project whose config lists n_sources sources and n_targets targets, all one mesh (`changes`:
    sections added to its config)."""
    meshes = root / "meshes"
    meshes.mkdir(parents=True)
    shutil.copy(MESH, meshes / "base.glb")
    names = {f"s{i}": f"meshes/s{i}.glb" for i in range(n_sources)} | {f"t{i:05d}": f"meshes/t{i:05d}.glb" for i in range(n_targets)}
    for path in names.values():
        os.symlink("base.glb", root / path)
    sources = {k: v for k, v in names.items() if k.startswith("s")}
    targets = {k: v for k, v in names.items() if k.startswith("t")}
    config = {"preset": "cpu", "categories": {"fish": {"sources": sources, "targets": targets}}, "scenes": {}} | (changes or {})
    (root / "config.yaml").write_text(yaml.safe_dump(config))
    return root


def set_config(root: Path, changes: dict) -> None:
    config = yaml.safe_load((root / "config.yaml").read_text())
    config = {k: v for k, v in config.items() if k != "batch"} | changes
    (root / "config.yaml").write_text(yaml.safe_dump(config))


def snakemake_cmd(work: Path, *extra) -> list[str]:
    return snakemake_command(work, "--configfile", work / "config.yaml", "--cores", "1", "-n", "--quiet", "rules", "host", *extra)


def measure(cmd: list[str]) -> tuple[float, float, int]:
    """(wall s, peak RSS MB, job count) of one dry run."""
    proc = subprocess.run(["/usr/bin/time", "-f", "TIME %e %M", *cmd], env=tool_env(), capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"dry run failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    wall, rss_kb = re.findall(r"^TIME ([\d.]+) (\d+)$", proc.stderr, re.M)[-1]
    total = re.findall(r"^total\s+(\d+)$", proc.stdout + proc.stderr, re.M)
    return float(wall), int(rss_kb) / 1024, int(total[-1]) if total else 0


PLANS = (  # (label, config changes, extra snakemake arguments)
    ("dry run, everything (`snakemake -n`), default settings", {}, ()),
    ("dry run, everything, per-target jobs (`batch: {min_targets: 1000000}`)", {"batch": {"min_targets": 1_000_000}}, ()),
)
PER_TARGET_UP_TO = 1000  # the per-target plan is measured up to this size (5,000 targets took 269 s and 2.3 GB)
PHASES = (  # (label, file suffix, function name) of the snakemake steps a dry run spends its time in
    ("parse Snakefile + rules (incl. common.smk top level)", "snakemake/workflow.py", "include"),
    ("build DAG", "snakemake/dag.py", "init"),
    ("dry-run job listing (resources per job)", "snakemake/executors/dryrun.py", "printjob"),
)


def first_submission(work: Path, *extra: str) -> tuple[float, float]:
    """(seconds from start to the first job submission, peak RSS MB) of a real cluster-mode run.

    The cluster-generic executor's submit command only notes the time and refuses the job, so the
    run stops there: this is the wait before a cluster sees its first job (parse, DAG, scheduling).
    """
    stamp = work / "first_submission"
    stamp.unlink(missing_ok=True)
    script = work / "note_and_refuse.sh"
    script.write_text(f"#!/bin/sh\n[ -f {stamp} ] || date +%s.%N > {stamp}\nexit 1\n")
    script.chmod(0o755)
    cmd = snakemake_command(
        work, "--configfile", work / "config.yaml", "--workflow-profile", "none", "--executor", "cluster-generic",
        "--cluster-generic-submit-cmd", script, "--jobs", "1", "--quiet", "rules", "host", *extra,
    )
    start = time.time()
    proc = subprocess.run(["/usr/bin/time", "-f", "TIME %e %M", *cmd], env=tool_env(), capture_output=True, text=True)
    if not stamp.exists():
        raise RuntimeError(f"no job was submitted:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    rss_kb = re.findall(r"^TIME ([\d.]+) (\d+)$", proc.stderr, re.M)[-1][1]
    shutil.rmtree(work / ".snakemake", ignore_errors=True)
    return float(stamp.read_text()) - start, int(rss_kb) / 1024


def profile(work: Path, top: int = 15) -> str:
    """cProfile of one full dry run: time per phase, time in this repository's code, top functions."""
    import io
    import pstats

    out = work / "dag.prof"
    cmd = snakemake_cmd(work)
    cmd[1:3] = ["-m", "cProfile", "-o", str(out), "-m", "snakemake"]
    subprocess.run(cmd, env=tool_env(), capture_output=True, text=True, check=True)
    stats = pstats.Stats(str(out))
    total = max(ct for (_, _, _, ct, _) in stats.stats.values())
    lines = [f"profile of the full dry run, {total:.1f} s under cProfile:"]
    for label, suffix, name in PHASES:
        cum = sum(ct for (f, _, fn), (_, _, _, ct, _) in stats.stats.items() if f.endswith(suffix) and fn == name)
        lines.append(f"  {label}: {cum:.1f} s ({100 * cum / total:.0f} %)")
    ours = [(f, fn, tt) for (f, _, fn), (_, _, tt, _, _) in stats.stats.items() if f.startswith(str(REPO)) and "/.venv/" not in f]
    lines.append(f"  own time of this repository's code (Snakefile, rules, tritex): {sum(tt for *_, tt in ours):.1f} s")
    for f, fn, tt in sorted(ours, key=lambda r: -r[2])[:5]:
        lines.append(f"    {Path(f).relative_to(REPO)}:{fn} {tt:.2f} s")
    buf = io.StringIO()
    pstats.Stats(str(out), stream=buf).sort_stats("tottime").print_stats(top)
    return "\n".join(lines) + "\n" + buf.getvalue()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="*", default=[1000, 10000, 50000])
    ap.add_argument("--sources", type=int, default=3)
    ap.add_argument("--profile", type=int, help="also profile the full dry run at this size")
    args = ap.parse_args()
    reporting.calibration()  # first thing, on the idle machine

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in sorted(set(args.sizes) | ({args.profile} if args.profile else set())):
            work = make_project(Path(tmp) / f"n{n}", n, args.sources)
            if n in args.sizes:
                for label, changes, extra in PLANS:
                    if changes and n > PER_TARGET_UP_TO:
                        continue
                    set_config(work, changes)
                    wall, rss, jobs = measure(snakemake_cmd(work, *extra))
                    rows.append((n, label, jobs, wall, rss))
                    print(f"  {n} targets, {label}: {jobs} jobs, {wall:.1f} s, {rss:.0f} MB", file=sys.stderr, flush=True)
                set_config(work, {})
                wall, rss = first_submission(work)
                planned = next(r[2] for r in rows if r[0] == n and r[1] == PLANS[0][0])
                rows.append((n, "cluster run, default settings: start until the first job is submitted", planned, wall, rss))
                print(f"  {n} targets, first submission after {wall:.1f} s, {rss:.0f} MB", file=sys.stderr, flush=True)
            if n == args.profile:
                print(profile(work), file=sys.stderr, flush=True)

    table = [{"targets": f"{n:,}", "plan": label, "jobs": f"{jobs:,}", "jobs per target": f"{jobs / n:.2f}", "wall (s)": f"{wall:.1f}",
              "peak RSS (MB)": f"{rss:,.0f}", "ms per job": f"{1000 * wall / max(jobs, 1):.2f}"} for n, label, jobs, wall, rss in rows]
    reporting.print_report("dag", [
        f"\nDAG build, {args.sources} sources, one category, preset cpu: dry runs (`snakemake -n`) and a cluster-mode start\n",
        reporting.Table("dag", table, right=["targets", "jobs", "jobs per target", "wall (s)", "peak RSS (MB)", "ms per job"]),
    ])


if __name__ == "__main__":
    main()
