"""Run every benchmark with one command and collect the tables into results/bench/README.md.

    .venv/bin/python benchmarks/run_all.py [--quick] [--only NAME ...] [--skip NAME ...] [--steps N]

Each benchmark runs as its own process, one after the other (they would only compete for the
2 cores otherwise), with its output in results/bench/logs/<name>.log. The suite's own scripts
(stages, scaling, scene, baselines, ablation, correspondence, cross_instance, fmap_speed, demo) write
results/bench/<name>.md, CSVs and PNGs; the older ones (projection, features, bake, feature_choice, dag,
hostile, appearance_loss, train_step) print it, which is saved as <name>.md; quality writes
results/bench/quality/quality.md, and quality_source_point (the same benchmark with the source-point
head, scoring fmap too) results/bench/quality/source_point/quality.md. README.md then holds the machine (CPU model, cores, RAM, torch, date,
load), a status line per benchmark and every table.
A failing benchmark is reported in README.md and does not stop the others (exit status 1 at the end).

Every benchmark also writes its committed results file, benchmarks/results/<name>.json (its tables,
handed over as named rows, `reporting.Table`; the figures the README's sentences quote, machine, date,
load, command line, git commit), from which `benchmarks/render_readme.py` renders the README's measured
figures; then run that script. --quick
runs write theirs to results/bench/results/ instead, so tiny runs never replace the committed figures.
`--skip demo` leaves out the demo run (a fresh `snakemake --cores 2` of the demo config, about a
quarter of an hour).

Expected time on a quiet 2-core machine: --quick about 15-20 minutes (every script in its tiny
mode; measured 25 minutes on a machine loaded 3-4x); the full suite about 5-6 hours at the cpu
preset's 1,500 training steps (ablation about 3 h, quality about 1 h, baselines 40-50 min,
scaling about 15 min, scene about 10 min, the rest 15-20 min), or about 2.5 hours with
`--steps 500`.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import benchenv  # noqa: E402
import ground_truth  # noqa: E402
import reporting  # noqa: E402
from tritex.runtime.atomic import write_bytes_atomic  # noqa: E402

HERE = Path(__file__).resolve().parent

# name -> (script, title, arguments in --quick mode, arguments in full mode, takes --steps, takes weights)
BENCHMARKS = {
    "stages": ("bench_stages.py", "Speed per stage and one target end to end", ["--quick"], [], False, False),
    "scaling": ("bench_scaling.py", "Scaling with mesh size and number of assets", ["--quick"], [], False, False),
    "scene": ("bench_scene.py", "A 50-asset scene", ["--quick"], [], False, False),
    "baselines": ("bench_baselines.py", "Quality: network against baselines", ["--quick"], [], True, True),
    "ablation": ("bench_ablation.py", "Ablation", ["--quick"], [], True, True),
    "ablation_heads": ("bench_ablation.py", "Heads: colour against source point, nn and fmap (reduced: two sources, 300 steps)",
                       ["--quick", "--variants", "full", "source-point head", "w/o network (nn)", "fmap (no network)",
                        "--results-name", "ablation_heads"],
                       ["--sources", "fish3", "spot", "--steps", "300", "--variants", "full", "source-point head",
                        "w/o network (nn)", "fmap (no network)", "--results-name", "ablation_heads"], False, True),
    "projection": ("bench_projection.py", "Triplane projection and model step", ["--repeats", "2"], [], False, False),
    "features": ("bench_features.py", "Feature extraction against vertex count",
                 ["--sizes", "5000", "--backends", "geometric", "multiview"], [], False, False),
    "bake": ("bench_bake.py", "Bake time per stage", [], [], False, False),
    "feature_choice": ("bench_feature_choice.py", "Which feature backends carry across shapes", ["--meshes", "fish3"], [], False, False),
    "quality": ("bench_quality.py", "Quality of the cpu preset (self-reconstruction, deformed targets)",
                ["--meshes", "fish3", "--steps", "20"], ["--meshes", "fish3", "spot", "cow", "blub"], True, False),
    "quality_source_point": ("bench_quality.py", "Quality of the source-point head and of fmap (same targets as quality)",
                             ["--meshes", "fish3", "--steps", "20", "--head", "source_point", "--fmap"],
                             ["--meshes", "fish3", "spot", "cow", "blub", "--head", "source_point", "--fmap"], True, False),
    "dag": ("bench_dag.py", "Workflow DAG build time for thousands of targets", ["--sizes", "1000"], [], False, False),
    "hostile": ("bench_hostile.py", "Hostile files refused from their headers", [], [], False, False),
    "correspondence": ("bench_correspondence.py", "Correspondence (fmap) against nn and nearest point", ["--quick"],
                       ["--meshes", "fish3", "spot"], False, False),
    "cross_instance": ("bench_cross_instance.py", "Cross-instance contact sheets", ["--quick"], ["--steps", "200"], False, False),
    "keypoints": ("bench_keypoints.py", "Cross-instance keypoints, every same-category pair", ["--quick"],
                  ["--methods", "fmap", "spectral map", "nearest point"], False, False),
    "learned_descriptor": ("bench_learned_descriptor.py", "A learned descriptor per category (DiffusionNet) against the axiomatic one",
                           ["--quick"], ["--categories", "fish", "birds", "--minutes", "6"], False, False),
    "fmap_speed": ("bench_fmap_speed.py", "fmap speed per target", ["--quick"], [], False, False),
    "ulrssm": ("bench_ulrssm.py", "ULRSSM's learned features (vendored checkpoints) on the keypoint benchmark",
               ["--quick"], ["--fmap-pairs", "12", "--both", "fish", "birds", "humanoids"], False, False),
    "ulrssm_pairing": ("bench_ulrssm.py", "Feature-aware pairing in the registration (learned features)", ["--quick", "--pairing"],
                       ["--pairing", "--fmap-pairs", "3"], False, False),
    "ulrssm_frames": ("bench_ulrssm.py", "ULRSSM smal: nn in each candidate frame (quadrupeds)", ["--quick", "--frames"],
                      ["--frames"], False, False),
    "network_learned": ("bench_network_learned.py", "The TriTex network on ULRSSM's learned features against nn on them and fmap "
                        "(reduced: two sources, 300 steps)", ["--quick"], ["--steps", "300"], False, False),
    "appearance_loss": ("bench_appearance_loss.py", "Appearance loss (L_app) choice",
                        ["--meshes", "fish3", "--steps", "5"], ["--meshes", "fish3", "--steps", "600"], False, False),
    "train_step": ("bench_train_step.py", "One training step at the paper preset's sizes",
                   ["--steps", "1"], ["--preset", "paper", "--device", "cpu", "--steps", "2"], False, False),
    "train_profile": ("bench_train_profile.py", "Training step per stage, and the whole train command against the code before issue 16",
                      ["--quick"], ["--command", "--rev", "024f09e"], False, False),
    "train_load": ("bench_train_load.py", "Training step with and without a competing process", ["--quick"], [], False, False),
    "demo": ("bench_demo.py", "The demo from a fresh work folder (snakemake --cores 2)", ["--quick"], [], False, False),
}
# Scripts with the shared options (--out, --threads) that write <out>/<name>.md and their results file themselves.
OWN = ("stages", "scaling", "scene", "baselines", "ablation", "correspondence", "cross_instance", "keypoints", "learned_descriptor", "fmap_speed", "ulrssm", "ulrssm_frames", "ulrssm_pairing", "network_learned", "demo", "train_profile", "train_load", "ablation_heads")
QUALITY = {"quality": Path("quality") / "quality.md", "quality_source_point": Path("quality") / "source_point" / "quality.md"}
# The others only print their report (saved here as <name>.md); each writes its results file where
# TRITEX_BENCH_RESULTS names the folder (`reporting.print_report`), which run_all sets for them in full mode too.


def markdown_path(name: str, out: Path) -> Path:
    """Where a benchmark's markdown lands: bench_quality.py writes its own under <out>/quality/."""
    return out / QUALITY.get(name, f"{name}.md")


def command(name: str, a, out: Path) -> list[str]:
    script, _, quick_args, full_args, takes_steps, takes_weights = BENCHMARKS[name]
    cmd = [sys.executable, str(HERE / script), *(quick_args if a.quick else full_args)]
    if name in OWN:
        cmd += ["--out", str(out), "--threads", str(a.threads)]
        if name == "cross_instance" and a.quick:  # tiny sheets stay out of docs/
            cmd += ["--sheets", str(out / "cross_instance_sheets")]
    elif name in QUALITY:
        cmd += ["--out", str(out / "quality")]
    elif name in ("projection", "features", "train_step"):
        cmd += ["--threads", str(a.threads)]
    if takes_steps and a.steps and not a.quick:
        cmd += ["--steps", str(a.steps)]
    if takes_weights:
        cmd += (["--inception", a.inception] if a.inception else []) + (["--clip", a.clip] if a.clip else [])
        cmd += ["--sources", *a.sources] if a.sources else []
    return cmd


def run_one(name: str, a, out: Path) -> dict:
    """Run one benchmark; returns its status row and the markdown it produced."""
    if not (HERE / BENCHMARKS[name][0]).is_file():
        return {"benchmark": name, "status": "missing", "wall_s": 0.0, "command": BENCHMARKS[name][0],
                "text": f"`benchmarks/{BENCHMARKS[name][0]}` is not in this checkout.\n"}
    md_path = markdown_path(name, out)
    md_path.unlink(missing_ok=True)
    cmd = command(name, a, out)
    log = out / "logs" / f"{name}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    env = benchenv.thread_env()
    env["PYTHONPATH"] = str(benchenv.REPO) + os.pathsep + env.get("PYTHONPATH", "")
    if a.quick:  # tiny runs never replace the committed results files
        env["TRITEX_BENCH_RESULTS"] = str(out / "results")
    elif name not in OWN and name not in QUALITY:  # a script that only prints writes its results file only when told where
        env["TRITEX_BENCH_RESULTS"] = str(benchenv.RESULTS_DIR)
    print(f"== {name}: {' '.join(cmd)}", flush=True)
    start = time.perf_counter()
    try:
        proc = subprocess.run(cmd, cwd=benchenv.REPO, env=env, capture_output=True, text=True, timeout=a.timeout)
        rc, stdout, stderr = proc.returncode, proc.stdout, proc.stderr
    except subprocess.TimeoutExpired as exc:
        rc, stdout, stderr = "timeout", exc.stdout or "", (exc.stderr or "") + f"\ntimed out after {a.timeout} s"
        stdout, stderr = (s.decode() if isinstance(s, bytes) else s for s in (stdout, stderr))
    seconds = time.perf_counter() - start
    log.write_text(f"$ {' '.join(cmd)}\n\n--- stdout\n{stdout}\n--- stderr\n{stderr}")
    if rc == 0 and name not in OWN and name not in QUALITY:
        write_bytes_atomic(md_path, stdout.encode())
    if rc == 0 and md_path.exists():
        text = md_path.read_text()
    else:
        tail = "\n".join(stderr.strip().splitlines()[-15:])
        text = f"**failed** (exit {rc}); last lines of logs/{name}.log:\n\n```\n{tail}\n```\n"
    status = "ok" if rc == 0 else f"FAILED ({rc})"
    print(f"== {name}: {status} in {seconds:.0f} s", flush=True)
    return {"benchmark": name, "status": status, "wall_s": seconds, "command": " ".join(Path(c).name if c.endswith(".py") else c for c in cmd[1:]), "text": text}


def strip_heading(text: str) -> str:
    """Drop a script's own top-level '## ' heading: README.md gives each section its title."""
    lines = text.lstrip().splitlines()
    if lines and lines[0].startswith("## "):
        lines = lines[1:]
    return "\n".join(lines).strip() + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="every benchmark in its tiny mode")
    p.add_argument("--only", nargs="+", choices=list(BENCHMARKS),
                   help="run only these; README.md keeps the other sections from their earlier files")
    p.add_argument("--skip", nargs="+", default=[], choices=list(BENCHMARKS), help="leave these out")
    p.add_argument("--steps", type=int, help="training steps for quality, baselines and ablation (full mode)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--inception", default="", help="InceptionV3 weights for SIFID (baselines, ablation)")
    p.add_argument("--clip", default="", help="local CLIP model directory (baselines, ablation)")
    p.add_argument("--sources", nargs="+", choices=ground_truth.GT_SOURCES,
                   help="ground-truth source meshes of baselines and ablation (default: all four)")
    p.add_argument("--timeout", type=float, help="seconds allowed per benchmark (default: none)")
    p.add_argument("--out", default=str(benchenv.BENCH_DIR))
    a = p.parse_args(argv)
    out = Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    names = [n for n in (a.only or BENCHMARKS) if n not in a.skip]
    machine = reporting.machine_markdown()
    started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    t0 = time.perf_counter()
    results = [run_one(name, a, out) for name in names]
    total = time.perf_counter() - t0
    if a.only:  # keep the sections of benchmarks not rerun now, from their files of an earlier run
        for name in (n for n in BENCHMARKS if n not in names):
            md_path = markdown_path(name, out)
            if md_path.is_file():
                when = time.strftime("%Y-%m-%d %H:%M", time.localtime(md_path.stat().st_mtime))
                results.append({"benchmark": name, "status": f"earlier run ({when})", "wall_s": float("nan"),
                                "command": "", "text": md_path.read_text()})
        results.sort(key=lambda r: list(BENCHMARKS).index(r["benchmark"]))

    doc = [
        "# tritex benchmarks\n",
        f"Mode: **{'quick (tiny sizes, for checking the scripts; not figures to quote)' if a.quick else 'full'}**. "
        f"Started {started}, {total / 60:.1f} minutes in all. "
        f"Regenerate: `.venv/bin/python benchmarks/run_all.py{' --quick' if a.quick else ''}`. "
        "Every timing depends on the load of the machine: the load average is recorded below.\n",
        "## Machine\n",
        machine,
        f"Load average at the end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}.\n",
        "## Benchmarks run\n",
        reporting.table([{k: r[k] for k in ("benchmark", "status", "wall_s", "command")} for r in results], digits={"wall_s": 0}),
    ]
    for r in results:
        doc += [f"## {BENCHMARKS[r['benchmark']][1]} (`{BENCHMARKS[r['benchmark']][0]}`)\n", strip_heading(r["text"])]
    write_bytes_atomic(out / "README.md", "\n".join(doc).encode())
    print(f"-> {out / 'README.md'}")
    return 0 if all(r["status"] == "ok" or r["status"].startswith(("missing", "earlier")) for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
