"""The demo as a user runs it: `snakemake --cores 2` on the repository's config.yaml, from a fresh work folder.

The work folder (results/bench/work/demo) is emptied first and links the repository's resources/, so
every job runs: wall time of the whole run, the number of jobs, and the training jobs' own time and
peak memory (their Snakemake benchmark files). --quick sets the training to 20 steps (not a figure
to quote). run_all.py runs it last; `run_all.py --skip demo` leaves it out.

Run: .venv/bin/python benchmarks/bench_demo.py [--quick]
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import benchenv  # noqa: E402
import reporting  # noqa: E402
import workflow_runs  # noqa: E402


def main(argv=None):
    p = benchenv.parser(__doc__, "demo")
    a = p.parse_args(argv)
    import yaml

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
    jobs = workflow_runs.job_benchmarks(work)
    train = [j for j in jobs if j["rule"] == "train"]
    row = {"jobs": len(jobs), "wall_s": wall, "wall_min": wall / 60}
    train_rows = [{"source": Path(j["job"]).name, "train_s": j["s"], "max_rss_mb": j["max_rss_mb"]} for j in train]
    md = [
        f"## The demo, `snakemake --cores 2` from a fresh work folder ({'quick' if a.quick else 'full'})\n",
        reporting.Table("demo", [row], digits={"wall_s": 0, "wall_min": 1}),
        reporting.Table("train", train_rows, digits={"train_s": 0, "max_rss_mb": 0}),
    ]
    values = {"jobs": len(jobs), "wall_s": wall, "train_s": {r["source"]: r["train_s"] for r in train_rows}}
    reporting.write_report(out, "demo", md, {"": [row], "train": train_rows}, values=values, quick=a.quick)


if __name__ == "__main__":
    main()
