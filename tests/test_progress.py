"""`tritex run`'s progress line, read from Snakemake's log as Snakemake 9 prints it."""

import io
import json
import sys

from tritex.runtime.progress import Progress, duration, follow

# Excerpts of a real `snakemake --cores 2` log (the tiny config of test_workflow.py), in order.
LOG = """\
Job stats:
job                    count
-------------------  -------
normalize                  2
all                        1
total                     23

Select jobs to execute...
Execute 2 jobs...

[Wed Dec 16 15:49:02 2026]
localrule normalize:
    input: meshes/clownfish.glb
    jobid: 1
    wildcards: asset=clownfish
[Wed Dec 16 15:49:02 2026]
localrule normalize:
    input: meshes/shark.glb
    jobid: 2
Select jobs to execute...
[Wed Dec 16 15:49:03 2026]
Finished jobid: 1 (Rule: normalize)
1 of 23 steps (4%) done
[Wed Dec 16 15:49:03 2026]
localcheckpoint scene_plan:
    jobid: 16
Finished jobid: 2 (Rule: normalize)
2 of 23 steps (9%) done
Finished jobid: 16 (Rule: scene_plan)
3 of 23 steps (13%) done
Updating checkpoint dependencies.
rule scene_extract:
    jobid: 27
Finished jobid: 27 (Rule: scene_extract)
28 of 28 steps (100%) done
"""


def test_progress_follows_jobs_and_stages():
    progress = Progress()
    lines = []
    for line in LOG.splitlines(keepends=True):
        if progress.feed(line):
            lines.append(progress.line())
    assert lines == [
        "[0/23 jobs done] waiting",
        "[0/23 jobs done] running: normalize",
        "[0/23 jobs done] running: normalize x2",
        "[0/23 jobs done] running: normalize",
        "[1/23 jobs done] running: normalize",
        "[1/23 jobs done] running: normalize, scene_plan",
        "[1/23 jobs done] running: scene_plan",
        "[2/23 jobs done] running: scene_plan",
        "[2/23 jobs done] waiting",
        "[3/23 jobs done] waiting",
        "[3/23 jobs done] running: scene_extract",  # a checkpoint grew the DAG: the total follows
        "[3/23 jobs done] waiting",
        "[28/28 jobs done]",
    ]


def test_follow_keeps_the_log_and_shows_the_failure(tmp_path):
    script = "import sys; print('rule train:\\n    jobid: 4'); print('warning: mesh x decimated'); print('Error in rule train'); sys.exit(3)"
    out = io.StringIO()
    proc = follow([sys.executable, "-c", script], tmp_path / "logs" / "run.log", out=out)
    assert proc.returncode == 3
    log = (tmp_path / "logs" / "run.log").read_text()
    assert log.splitlines() == ["rule train:", "    jobid: 4", "warning: mesh x decimated", "Error in rule train"]
    shown = out.getvalue().splitlines()
    assert shown[0] == "[0/0 jobs done] running: train"
    assert "warning: mesh x decimated" in shown  # passed through as it is
    assert shown[-2] == "Error in rule train"  # the end of the log, where Snakemake says what failed
    assert shown[-1] == f"full log: {tmp_path / 'logs' / 'run.log'}"


CHUNK_LOG = """\
rule chunk:
    input: results/chunks/normalize/0.json, results/chunks/transfer-fmap/0.json
    output: results/chunks/transfer-fmap/0.json
    log: results/logs/chunks/transfer-fmap/0.log
    jobid: 7
    wildcards: stage=transfer-fmap, chunk=0
rule chunk:
    input: results/chunks/features/1.json
    output: results/chunks/sheet-fmap/1.json
    jobid: 8
Finished jobid: 8 (Rule: chunk)
5 of 12 steps (42%) done
Finished jobid: 7 (Rule: chunk)
6 of 12 steps (50%) done
"""


def test_a_chunked_run_counts_the_targets_its_transfer_chunks_finish_and_the_time_left(tmp_path):
    manifest = tmp_path / "results/chunks/transfer-fmap/0.json"
    manifest.parent.mkdir(parents=True)
    items = [{"name": t, "target": t, "status": s, "outputs": [f"results/transfer/c/s/{t}.glb"]}
             for t, s in (("a", "done"), ("b", "kept"), ("c", "skipped"), ("d", "done"))]
    manifest.write_text(json.dumps({"stage": "transfer-fmap", "items": items}))
    now = [100.0]
    progress = Progress(tmp_path, targets=10, clock=lambda: now[0])
    lines = []
    for line in CHUNK_LOG.splitlines(keepends=True):
        now[0] += 10
        if progress.feed(line):
            lines.append(progress.line())
    # the sheet chunk adds no target; the transfer chunk 4 of 10 after 140 s: 6 more at 35 s each
    assert "[5/12 jobs done] running: chunk" in lines and not any("targets" in x for x in lines[:lines.index("[5/12 jobs done] running: chunk") + 1])
    assert lines[-1] == "[6/12 jobs done, 4/10 targets (1 failed), about 4 min left] waiting"
    assert duration(7530) == "2 h 6 min" and duration(42) == "42 s"
