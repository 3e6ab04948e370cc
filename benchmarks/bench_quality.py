"""Quality of the cpu preset on real meshes: self-reconstruction and deformed ground-truth targets.

For each source mesh the benchmark makes deformed copies that keep the texture as ground truth
(`tritex.eval.deform`), runs the real workflow (normalize ... train ... transfer, cpu preset) on the
source with the bare deformed copies and the source itself as targets, and scores the baked
results against ground truth on the 10 evaluation views. The nearest-neighbour-in-feature
baseline (`--method nn`) is scored on the same targets from the same model file, and so is the
network without the palette snap (`raw`: `--palette none`), to show what the snap changes.

    .venv/bin/python benchmarks/bench_quality.py [--meshes fish3 spot ...] [--steps N] [--head source_point] [--fmap] [--out DIR]

With --head source_point the workflow trains the source-point head; everything goes to DIR/source_point,
and a full-length run writes benchmarks/results/quality_source_point.json beside the colour head's
quality.json (same targets, same seeds), so README can set the heads side by side. --fmap also scores
the functional-map correspondence (no network; the cpu preset's default method) on the same targets.

Prints a markdown table and writes it with a CSV to DIR (default results/bench/quality).
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tritex.eval.deform import make_benchmark  # noqa: E402
from tritex.eval.evaluate import evaluate_pair, markdown_table  # noqa: E402
from tritex.runtime.snakemake_runner import snakemake_command, tool_env  # noqa: E402
from tritex.config.settings import Bake  # noqa: E402
from tritex.geometry.stages import read_transform  # noqa: E402
from tritex.transfer.source_asset import SourceAsset  # noqa: E402
from tritex.transfer.network_field import load_model  # noqa: E402
from tritex.transfer.apply import transfer_one  # noqa: E402
from tritex.transfer.methods import METHODS  # noqa: E402

MESHES = REPO / "resources" / "meshes"
SOURCES = {
    "fish3": ("fish/quaternius_fish3.glb", "vertex"),
    "cow": ("quadrupeds/quaternius_cow.glb", "vertex"),
    "zebra": ("quadrupeds/quaternius_zebra.glb", "vertex"),
    "spot": ("quadrupeds/spot_cow.glb", "uv"),
    "blub": ("fish/blub.glb", "uv"),
    "fox": ("quadrupeds/khronos_fox.glb", "uv"),
}
DEFORMATIONS = ["aniso", "warp", "bend"]
TARGET_PSNR = {"vertex": 25.0, "uv": 22.0}


def run_workflow(work: Path, config: dict, targets: list[str]) -> float:
    (work / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    env = tool_env()
    cmd = snakemake_command(work, "--cores", "2", "--configfile", work / "config.yaml", "--rerun-incomplete", "--", *targets)
    t0 = time.time()
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        sys.exit(f"workflow failed in {work}:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return time.time() - t0


def train_seconds(work: Path, name: str) -> tuple[float, float]:
    """Wall time and max RSS (MB) of the train job, from Snakemake's benchmark file."""
    with open(work / "results" / "benchmarks" / "train" / name / f"{name}.tsv") as fh:
        row = next(csv.DictReader(fh, delimiter="\t"))
    return float(row["s"]), float(row["max_rss"])


def bench_source(name: str, out: Path, steps: int | None, head: str = "colour", fmap: bool = False) -> list[dict]:
    rel, kind = SOURCES[name]
    work = out / name
    work.mkdir(parents=True, exist_ok=True)
    src = MESHES / rel
    rows = make_benchmark({"meshes": {name: str(src)}, "deformations": DEFORMATIONS, "seed": 0}, work / "gt")
    targets = {name: str(src)} | {f"{name}_{r['deformation']}": str(work / "gt" / r["bare"]) for r in rows}
    gt = {f"{name}_{r['deformation']}": str(work / "gt" / r["gt"]) for r in rows}
    # `net` is the network: the cpu preset's own default method is fmap (scored by bench_correspondence.py)
    config = {"preset": "cpu", "categories": {name: {"sources": {name: str(src)}, "targets": targets}},
              "transfer": {"method": "network"}, "evaluation": {"ground_truth": gt}}
    if steps:
        config["train"] = {"steps": steps}
    if head != "colour":
        config["model"] = {"head": head}
    wanted = [f"results/eval/pairs/{name}/{name}/{t}.json" for t in targets]
    wall = run_workflow(work, config, wanted)
    train_s, train_rss = train_seconds(work, name)
    model = load_model(work / "results" / "models" / name / f"{name}.pt", "cpu")
    source = SourceAsset.load(work / "results" / "normalized" / f"{name}.glb", work / "results" / "features" / f"{name}.h5")
    result = []
    for t in targets:
        net = json.loads((work / "results" / "eval" / "pairs" / name / name / f"{t}.json").read_text())
        prepared = [work / "results" / "normalized" / f"{t}.glb", work / "results" / "features" / f"{t}.h5",
                    work / "results" / "normalized" / f"{t}.json"]
        scored = {}
        # label, method, palette
        scorings = [("nn", "nn", "none"), ("raw", "network", "none")] + ([("fmap", "fmap", "none")] if fmap else [])
        for label, method, palette in scorings:
            glb = work / label / f"{t}.glb"
            # the source-point head copies the full-resolution source's texels, as in the workflow; fmap needs no model
            transfer_one(model if METHODS[method].needs_model or METHODS[method].reference_stands_in else None, *prepared, glb, method, Bake(),
                         palette, source if METHODS[method].needs_source or METHODS[method].needs_model else None, align="none")
            scored[label] = evaluate_pair(work / "results" / "normalized" / f"{name}.glb", glb,
                                          read_transform(work / "results" / "normalized" / f"{t}.json"), gt.get(t, str(src)))
        nn, raw = scored["nn"], scored["raw"]
        deformation = "self" if t == name else t.split("_")[-1]
        result.append({
            "source": name, "kind": kind, "target": deformation,
            "psnr_net": net["psnr"], "psnr_nn": nn["psnr"], "psnr_raw": raw["psnr"],
            "sharp_net": net["sharpness"], "sharp_nn": nn["sharpness"], "sharp_raw": raw["sharpness"],
            "hist_net": net["hist_to_source"], "hist_nn": nn["hist_to_source"], "hist_raw": raw["hist_to_source"],
            "ssim_net": net["ssim"], "ssim_nn": nn["ssim"],
            "train_s": train_s, "train_rss_mb": train_rss, "workflow_s": wall,
        } | ({"psnr_fmap": scored["fmap"]["psnr"], "sharp_fmap": scored["fmap"]["sharpness"],
              "hist_fmap": scored["fmap"]["hist_to_source"]} if fmap else {}))
    return result


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--meshes", nargs="+", default=["fish3", "cow", "spot", "blub", "fox"], choices=sorted(SOURCES))
    parser.add_argument("--steps", type=int, help="override train.steps (default: the cpu preset's)")
    parser.add_argument("--head", default="colour", choices=["colour", "source_point"], help="model.head (default colour)")
    parser.add_argument("--fmap", action="store_true", help="also score fmap (the correspondence, no network) on the same targets")
    parser.add_argument("--out", default=str(REPO / "results" / "bench" / "quality"))
    args = parser.parse_args(argv)
    out = Path(args.out) if args.head == "colour" else Path(args.out) / args.head
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in args.meshes:
        rows += bench_source(name, out, args.steps, args.head, args.fmap)
        print(markdown_table(rows[-len(DEFORMATIONS) - 1:], list(rows[0])), flush=True)
    cols = list(rows[0])
    with open(out / "quality.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    table = markdown_table(rows, cols)
    deformed = [r for r in rows if r["target"] != "self"]
    mean = lambda key: sum(r[key] for r in deformed) / len(deformed)  # noqa: E731
    summary = [
        "",
        f"deformed targets ({len(deformed)}): mean PSNR network {mean('psnr_net'):.2f} dB vs NN {mean('psnr_nn'):.2f} dB; "
        f"sharpness network {mean('sharp_net'):.3f} (NN {mean('sharp_nn'):.3f}); "
        f"histogram distance network {mean('hist_net'):.3f} vs NN {mean('hist_nn'):.3f}",
        f"without the palette snap: mean PSNR {mean('psnr_raw'):.2f} dB, sharpness {mean('sharp_raw'):.3f}, "
        f"histogram distance {mean('hist_raw'):.3f}",
    ]
    if args.fmap:
        summary.append(f"fmap: mean PSNR {mean('psnr_fmap'):.2f} dB, sharpness {mean('sharp_fmap'):.3f}, "
                       f"histogram distance {mean('hist_fmap'):.3f}")
    for r in deformed:
        ok = r["psnr_net"] > r["psnr_nn"] and r["sharp_net"] >= 0.9 and r["hist_net"] <= r["hist_nn"]
        summary.append(f"deformed {r['source']} {r['target']}: beats NN without blur "
                       f"(PSNR > NN, sharpness >= 0.9, histogram <= NN): {'met' if ok else 'NOT met'}")
    for r in rows:
        if r["target"] == "self":
            need = TARGET_PSNR[r["kind"]]
            summary.append(f"self-reconstruction {r['source']}: {r['psnr_net']:.2f} dB (target >= {need:.0f}: {'met' if r['psnr_net'] >= need else 'NOT met'})")
    text = table + "\n".join(summary) + "\n"
    (out / "quality.md").write_text(text)
    print(text)
    # only full cpu-preset runs (the preset's steps) replace the committed results files, one per head
    write_results(rows, reduced=args.steps is not None, out=out, head=args.head)


def write_results(rows: list[dict], reduced: bool = False, out: Path | None = None, head: str = "colour") -> None:
    """benchmarks/results/quality.json (quality_source_point.json for that head): the README's table (one
    row per target, the goal each misses; fmap's columns when it was scored) and each source's training
    time and peak memory."""
    sys.path.insert(0, str(REPO / "benchmarks"))
    import reporting

    def goal(r):
        if r["target"] == "self":
            need = TARGET_PSNR[r["kind"]]
            return f"self >= {need:.0f} dB: {'yes' if r['psnr_net'] >= need else 'no'}"
        missed = [name for name, ok in (("PSNR", r["psnr_net"] > r["psnr_nn"]), ("sharpness", r["sharp_net"] >= 0.9),
                                        ("histogram", r["hist_net"] <= r["hist_nn"])) if not ok]
        return f"no ({', '.join(missed)})" if missed else "yes"

    table = [{"source": r["source"], "kind": r["kind"], "target": r["target"],
              "PSNR net": f"{r['psnr_net']:.2f}", "PSNR NN": f"{r['psnr_nn']:.2f}", "sharp net": f"{r['sharp_net']:.2f}",
              "sharp NN": f"{r['sharp_nn']:.2f}", "hist net": f"{r['hist_net']:.3f}", "hist NN": f"{r['hist_nn']:.3f}",
              "net without snap: PSNR / sharp / hist": f"{r['psnr_raw']:.2f} / {r['sharp_raw']:.2f} / {r['hist_raw']:.3f}",
              **({"PSNR fmap": f"{r['psnr_fmap']:.2f}", "sharp fmap": f"{r['sharp_fmap']:.2f}", "hist fmap": f"{r['hist_fmap']:.3f}"}
                 if "psnr_fmap" in r else {}),
              "goal met": goal(r)} for r in rows]
    train = {r["source"]: {"s": r["train_s"], "rss_gb": r["train_rss_mb"] / 1024} for r in rows}
    name = "quality" if head == "colour" else f"quality_{head}"
    reporting.write_results(name, [reporting.Table("pairs", table)], {"train": train}, quick=reduced, out_dir=out)


if __name__ == "__main__":
    main()
