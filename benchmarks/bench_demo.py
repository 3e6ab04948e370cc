"""The demo as a user runs it: `snakemake --cores 2` on the repository's config.yaml, from a fresh work folder.

The work folder (results/bench/work/demo) is emptied first and links the repository's resources/, so
every job runs. Reported, from the same run:
  demo    wall time of the whole run, the number of jobs and their summed time (Snakemake's benchmark
          files), the wall time as a multiple of the run's calibration (benchmarks/calibrate.py,
          measured first, on the idle machine);
  stages  each stage's (the benchmark files' first folder, i.e. the rule) jobs, time and share of
          the summed job time;
  train   each train job's time inside the workflow (its benchmark file) and the same command alone:
          once the demo has finished, each train job's command as Snakemake recorded it runs again,
          one at a time with nothing else running, on the workflow's own inputs, with the same
          --threads and environment, writing to results/bench/work/demo_alone. The goal: every train
          job within 1.15x of its command alone.
--quick sets the training to 20 steps (not a figure to quote). A full run takes the demo's time and
its train jobs' again (on 2 idle cores about 11 minutes, then 9). run_all.py runs it last;
`run_all.py --skip demo` leaves it out.

Run: .venv/bin/python benchmarks/bench_demo.py [--quick]
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import benchenv  # noqa: E402
import calibrate  # noqa: E402
import reporting  # noqa: E402
import workflow_runs  # noqa: E402

GOAL_RATIO = 1.15


def train_alone(work: Path, scratch: Path, train_jobs: list[dict]) -> list[dict]:
    """Each train job's recorded command again, alone: its seconds in the workflow and alone, and their ratio."""
    commands = {c["job"]: c for c in workflow_runs.recorded_commands(work, "train")}
    missing = [j["job"] for j in train_jobs if j["job"] not in commands]
    if missing:
        raise RuntimeError(f"Snakemake recorded no command for {missing} (has {sorted(commands)})")
    shutil.rmtree(scratch, ignore_errors=True)
    rows = []
    for job in train_jobs:
        alone = workflow_runs.run_alone(work, commands[job["job"]], scratch)
        print(f"# {job['job']}: {job['s']:.1f} s in the workflow, {alone:.1f} s alone", file=sys.stderr, flush=True)
        rows.append({"source": Path(job["job"]).name, "train_s": job["s"], "alone_s": alone, "workflow / alone": job["s"] / alone,
                     "max_rss_mb": job["max_rss_mb"], "× calibration": reporting.times_calibration(job["s"])})
    return rows


def report(out: Path, work: Path, wall: float, calibration: dict, quick: bool) -> None:
    """The finished run's tables (its train commands run alone first) and results file."""
    jobs = workflow_runs.job_benchmarks(work)
    stages = workflow_runs.stage_shares(jobs)
    summed = stages[-1]["job_s"] if stages else 0.0
    train_rows = train_alone(work, out / "work" / "demo_alone", [j for j in jobs if j["rule"] == "train"])
    row = {"jobs": len(jobs), "wall_s": wall, "wall_min": wall / 60, "× calibration": reporting.times_calibration(wall),
           "summed job s": summed}
    worst = max(train_rows, key=lambda r: r["workflow / alone"], default=None)
    verdict = ("no train jobs" if worst is None else
               f"{'met' if worst['workflow / alone'] <= GOAL_RATIO else 'NOT met'} (largest: {worst['source']} "
               f"{worst['workflow / alone']:.2f}x)")
    md = [
        f"## The demo, `snakemake --cores 2` from a fresh work folder ({'quick' if quick else 'full'})\n",
        f"Times are also given as multiples of this run's calibration, {calibrate.describe(calibration)}, measured before the demo "
        "(`benchmarks/calibrate.py`; multiply by your machine's figure to know what to expect there).\n",
        reporting.Table("demo", [row], digits={"wall_s": 0, "wall_min": 1, "× calibration": 0, "summed job s": 0}),
        "### Each stage's share of the summed job time (Snakemake's benchmark files, by rule)\n",
        reporting.Table("stages", stages, digits={"job_s": 1, "share_pct": 1, "mean_s": 1, "max_s": 1, "max_rss_mb": 0}),
        "### Train jobs: inside the workflow and the same command alone, after the demo\n",
        reporting.Table("train", train_rows, digits={"train_s": 0, "alone_s": 0, "workflow / alone": 2, "max_rss_mb": 0,
                                                     "× calibration": 0}),
        f"Goal: every train job within {GOAL_RATIO}x of its command alone (same machine, same run): {verdict}.\n",
    ]
    values = {"jobs": len(jobs), "wall_s": wall, "summed_job_s": summed,
              "train_s": {r["source"]: r["train_s"] for r in train_rows},
              "alone_s": {r["source"]: r["alone_s"] for r in train_rows},
              "alone_ratio": {r["source"]: r["workflow / alone"] for r in train_rows},
              "stage_share_pct": {r["stage"]: r["share_pct"] for r in stages[:-1]}}
    reporting.write_report(out, "demo", md, {"": [row], "train": train_rows, "stages": stages}, values=values, quick=quick)


def main(argv=None):
    p = benchenv.parser(__doc__, "demo")
    a = p.parse_args(argv)
    import yaml

    calibration = reporting.calibration()
    out = Path(a.out)
    work = out / "work" / "demo"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    (work / "resources").symlink_to(benchenv.REPO / "resources")
    config = yaml.safe_load((benchenv.REPO / "config.yaml").read_text())
    if a.quick:
        config["train"] = dict(config.get("train") or {}, steps=20)
    workflow_runs.write_config(work, config)
    wall = workflow_runs.run_snakemake(work, [], cores=2)
    report(out, work, wall, calibration, a.quick)


if __name__ == "__main__":
    main()
