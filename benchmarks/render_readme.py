"""Render README.md's (and docs/*.md's) measured figures from the committed results files, benchmarks/results/<name>.json.

    python benchmarks/render_readme.py          # rewrite the marked blocks of README.md and docs/*.md
    python benchmarks/render_readme.py --check  # exit 1, naming the blocks, if a file differs

A block is `<!-- bench:NAME:start -->` ... `<!-- bench:NAME:end -->`; everything between the markers is
generated. NAME is `<results file>.<table>` (that table, as the benchmark printed it),
`<results file>.meta` (where and when it was measured, from what command), `<results file>.calibration`
(the run's calibration figure, benchmarks/calibrate.py), or one of the sentences and composite tables
in BLOCKS below, which quote the files' `values` and tables. A results file that records its run's
calibration (`meta["calibration"]`) has its times quoted as seconds and as multiples of that figure
("302 s (154× calibration)"), which carry to another machine: multiply by its own figure. Files
measured before the calibration existed render as they did. Each benchmark writes
its results file (`benchmarks/reporting.py::write_results`); `benchmarks/run_all.py` runs them all.
Prose outside the blocks carries no measured numbers. Stdlib only, so the test runs it in no time.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "benchmarks" / "results"
BLOCK = re.compile(r"(<!-- bench:([\w.]+):start -->\n)(.*?)(<!-- bench:\2:end -->)", re.S)


class Missing(Exception):
    pass


def load(results: Path = RESULTS) -> dict:
    return {p.stem: json.loads(p.read_text()) for p in sorted(results.glob("*.json"))}


# The results files the block being rendered has read, so a block that mixes CPUs says so.
_READ: set[str] = set()


def _doc(res: dict, name: str) -> dict:
    if name not in res:
        raise Missing(f"no results file benchmarks/results/{name}.json")
    _READ.add(name)
    return res[name]


def cpu_family(cpu: str) -> str:
    """"Intel(R) Xeon(R) Processor" -> "Intel Xeon", "AMD EPYC 7B13" -> "AMD EPYC": machines of one kind
    are one of these two families, and their figures differ by 2x and more."""
    words = re.sub(r"\((R|TM)\)", "", cpu).split()
    return " ".join(words[:2])


def cpus_note(res: dict, names) -> str:
    """A sentence naming each CPU family when the results files `names` were measured on more than one."""
    by_family: dict[str, list[str]] = {}
    for name in sorted(names):
        by_family.setdefault(cpu_family(_doc(res, name)["meta"]["cpu"]), []).append(f"`{name}.json`")
    if len(by_family) < 2:
        return ""
    return "*These figures come from different CPUs: " + "; ".join(
        f"{family} ({', '.join(files)})" for family, files in sorted(by_family.items())) + ".*"


def _value(res: dict, name: str, *keys):
    v = _doc(res, name).get("values", {})
    for k in keys:
        if not isinstance(v, dict) or k not in v:
            raise Missing(f"benchmarks/results/{name}.json has no value {'.'.join(keys)}")
        v = v[k]
    return v


def _table(res: dict, name: str, table: str) -> dict:
    tables = _doc(res, name)["tables"]
    if table not in tables:
        raise Missing(f"benchmarks/results/{name}.json has no table {table!r} (has {', '.join(tables)})")
    return tables[table]


def markdown(table: dict) -> str:
    out = ["| " + " | ".join(table["columns"]) + " |", "|" + "---|" * len(table["columns"])]
    out += ["| " + " | ".join(row) + " |" for row in table["rows"]]
    return "\n".join(out)


def rows(table: dict) -> list[dict]:
    return [dict(zip(table["columns"], r)) for r in table["rows"]]


def _calibration_s(res: dict, name: str) -> float | None:
    """The calibration figure recorded with `name`'s results (None for files measured before it existed)."""
    recorded = _doc(res, name)["meta"].get("calibration")
    return float(recorded["seconds"]) if recorded else None


def seconds(res: dict, name: str, value: float, unit: str = "× calibration") -> str:
    """"302 s (154× calibration)": a time of `name`'s run in seconds and as a multiple of its calibration."""
    figure = _calibration_s(res, name)
    return f"{value:.0f} s" + (f" ({value / figure:.0f}{unit})" if figure else "")


def calibration(res: dict, name: str) -> str:
    """The `<results file>.calibration` block: the run's figure, and how a reader scales it to their machine."""
    c = _doc(res, name)["meta"].get("calibration")
    if not c:
        raise Missing(f"benchmarks/results/{name}.json records no calibration (measured before benchmarks/calibrate.py): "
                      "rerun its benchmark")
    return (f"*Calibration of this run: {c['seconds']:.2f} s ({c['cpu']}, {c['threads']} threads). "
            "`python benchmarks/calibrate.py` prints your machine's figure; multiply a multiple by it to know what to expect.*")


def meta(res: dict, name: str) -> str:
    d = _doc(res, name)
    m = d["meta"]
    cal = m.get("calibration")
    where = ", ".join(x for x in (m.get("date"), m.get("machine"),
                                  f"load average {m['load_average']}" if m.get("load_average") else "",
                                  f"calibration {cal['seconds']:.2f} s (`benchmarks/calibrate.py`)" if cal else "") if x)
    line = f"*Measured by `{m['command']}`: {where}. Results file `benchmarks/results/{name}.json`"
    if not d.get("source", "").startswith("measured by"):
        line += f" ({d['source']})"
    return line + ".*"


# ---------------------------------------------------------------------------------------------
# sentences and composite tables


def demo(res):
    if "demo" not in res:
        return ("The demo's run time on 2 cores is measured by `benchmarks/bench_demo.py` (a fresh work folder, "
                "`snakemake --cores 2`; `run_all.py` runs it): no run of it is recorded at this commit.")
    m, v = _doc(res, "demo")["meta"], _doc(res, "demo")["values"]
    minutes, secs = divmod(round(v["wall_s"]), 60)
    figure = _calibration_s(res, "demo")
    wall = f"{minutes} min {secs} s" + (f" ({v['wall_s'] / figure:.0f}× calibration)" if figure else "")
    train = ", ".join(f"{s} {seconds(res, 'demo', t, '×')}" for s, t in sorted(v["train_s"].items()))
    alone = ""
    if "alone_ratio" in v:
        worst = max(v["alone_ratio"], key=v["alone_ratio"].get)
        alone = (f"; in the workflow each took at most {v['alone_ratio'][worst]:.2f}x the time of its command run alone "
                 f"({worst}; goal <= 1.15x)")
    return (f"From a fresh work folder, `snakemake --cores 2` ran the demo's {v['jobs']} jobs in {wall} "
            f"({m['date']}, load average {m['load_average']}; the train jobs: {train}{alone}). " + meta(res, "demo"))


def correspondence_missing(res):
    """Sources without rows: those without cached scores, and those a run's --meshes left out."""
    sys.path.insert(0, str(REPO / "benchmarks"))
    from bench_correspondence import TEXTURED

    missing = {m.split("/")[0] for m in _value(res, "correspondence", "not_measured")}
    command = _doc(res, "correspondence")["meta"]["command"].split()
    if "--meshes" in command:
        chosen = set(command[command.index("--meshes") + 1:])
        missing |= {name for name in TEXTURED if name not in chosen}
    missing = sorted(missing)
    if not missing:
        return "Every textured mesh of the collection was measured."
    return (f"**Not measured:** {', '.join(missing)} (not run, or no scores cached, for this code when the table was "
            "made: their rows are missing, not zero).")


def fmap_speed_goal(res, goal_s=20.0, goal_times=8.0):
    """The 20k-face target's end-to-end time: seconds against the first speed issue's 20 s, and multiples of
    the run's calibration against the learned-correspondence issue's 8× (files that predate the column: seconds)."""
    table = rows(_table(res, "fmap_speed", "stages"))
    near = min({int(r["faces"]) for r in table}, key=lambda f: abs(f - 20000))
    sel = {r["method"]: r for r in table if int(r["faces"]) == near}
    seconds = {m: float(r["end to end s"]) for m, r in sel.items()}
    verdict = "under" if all(t <= goal_s for t in seconds.values()) else "over"
    if "× calibration" not in sel["fmap"]:
        return (f"A {near}-face target takes {seconds['fmap']:.2f} s end to end with fmap and {seconds['nn']:.2f} s with nn: "
                f"{verdict} the {goal_s:.0f} s goal.")
    times = {m: float(r["× calibration"]) for m, r in sel.items()}
    within = "within" if times["fmap"] <= goal_times else "over"
    return (f"A {near}-face target takes {seconds['fmap']:.2f} s end to end with fmap on learned features "
            f"({times['fmap']:.1f}× this run's calibration: {within} the {goal_times:.0f}× goal), "
            f"{seconds['fmap, axiomatic']:.2f} s ({times['fmap, axiomatic']:.1f}×) with fmap on the axiomatic descriptor "
            f"and {seconds['nn']:.2f} s ({times['nn']:.1f}×) with nn; {verdict} the {goal_s:.0f} s goal by seconds.")


def _mean(table_rows: list[dict], column: str) -> float:
    return sum(float(r[column]) for r in table_rows) / len(table_rows)


def _count(cell: str) -> int:
    """A table's integer cell, thousands separators and all ("19,018")."""
    return int(cell.replace(",", ""))


def quality_summary(res):
    table = [r for r in rows(_table(res, "quality", "pairs")) if r["target"] != "self"]
    return (f"Over the {len(table)} deformed targets the network's mean PSNR is {_mean(table, 'PSNR net'):.2f} dB against "
            f"NN's {_mean(table, 'PSNR NN'):.2f} dB, with mean sharpness {_mean(table, 'sharp net'):.2f} (goal >= 0.9); "
            "per target and goal, the table.")


def heads(res):
    """The heads side by side on the ground-truth benchmark: means over the deformed targets and over the
    self-reconstructions of quality.json (colour head) and quality_source_point.json (source-point head,
    with nn and fmap scored on the same targets, same seeds)."""
    colour = rows(_table(res, "quality", "pairs"))
    point = rows(_table(res, "quality_source_point", "pairs"))
    if sorted((r["source"], r["target"]) for r in colour) != sorted((r["source"], r["target"]) for r in point):
        raise ValueError("quality.json and quality_source_point.json score different targets")
    out = [{"method": "network, colour head", "table": colour, "suffix": "net"},
           {"method": "network, source-point head", "table": point, "suffix": "net"},
           {"method": "nn (no network)", "table": point, "suffix": "NN"},
           {"method": "fmap (no network)", "table": point, "suffix": "fmap"}]
    columns = ["method", "deformed: PSNR", "sharpness", "histogram", "self: PSNR"]
    lines = []
    for m in out:
        deformed = [r for r in m["table"] if r["target"] != "self"]
        selves = [r for r in m["table"] if r["target"] == "self"]
        psnr, sharp, hist = (f"{key} {m['suffix']}" for key in ("PSNR", "sharp", "hist"))
        lines.append([m["method"], f"{_mean(deformed, psnr):.2f}", f"{_mean(deformed, sharp):.2f}",
                      f"{_mean(deformed, hist):.3f}", f"{_mean(selves, psnr):.2f}"])
    n_def = sum(r["target"] != "self" for r in point)
    n_self = len(point) - n_def
    return (markdown({"columns": columns, "rows": lines}) +
            f"\n\n*Means over {n_def} deformed targets and {n_self} self-reconstructions of "
            f"{', '.join(sorted({r['source'] for r in point}))}: the colour head's rows from `quality.json`, the others from "
            "`quality_source_point.json` (the same targets and seeds).*")


def _nearest(table_rows, key, to):
    near = min((_count(x[key]) for x in table_rows), key=lambda f: abs(f - to))
    return [r for r in table_rows if _count(r[key]) == near]


# The figures the speed table quotes from a print-only benchmark's own table, where its results file has
# no `values` (a run through run_all.py writes only the tables such a script prints).
def _projection_ms(res):
    sel = _nearest(rows(_table(res, "projection", "projection")), "faces", 20000)
    return {r["R"]: float(r["static ms"]) for r in sel}


def _features_geometric(res):
    sel = [r for r in rows(_table(res, "features", "features")) if r["backend"].split()[0] == "geometric"]
    big = max(sel, key=lambda r: int(r["vertices"]))
    return {"s": {r["vertices"]: float(r["time (s)"]) for r in sel}, "peak_gb": float(big["peak RSS (MB)"]) / 1024}


def _bake_no_uvs(res):
    sel = _nearest(rows(_table(res, "bake", "bake")), "faces", 20000)
    return {"s": {r["size"]: float(r["bake_texture s"]) for r in sel},
            "xatlas_pct": 100 * float(sel[0]["xatlas s"]) / float(sel[0]["bake_texture s"])}


def _train_step_paper(res):
    r = next(r for r in rows(_table(res, "train_step", "step")) if r["preset"] == "paper")
    return {"s": float(r["s/step (median)"]), "rss_gb": float(r["peak memory GiB"])}


FROM_TABLES = {"projection": _projection_ms, "features": _features_geometric, "bake": _bake_no_uvs, "train_step": _train_step_paper}


def _fmt_or_missing(res, name, keys, fmt, rerun):
    try:
        v = _value(res, name, *keys)
    except Missing:
        try:
            v = FROM_TABLES[name](res)
        except (KeyError, Missing, StopIteration, ValueError):
            return f"(not in `benchmarks/results/{name}.json`: rerun `{rerun}`)"
    return fmt(v)


def _by_size(values: dict) -> list:
    """(size, value) pairs in increasing size: keys such as "5k", "20k" or "512"."""
    return sorted(values.items(), key=lambda kv: float(kv[0].rstrip("k")) * (1000 if kv[0].endswith("k") else 1))


def speed(res):
    def get(name, *keys):
        return _value(res, name, *keys)

    train = get("quality", "train")
    order = ["fish3", "spot", "cow", "blub"]
    lines = ["| what | figure | goal |", "|---|---|---|"]
    lines.append("| train the cpu preset (`ssim` L_app), clownfish / Spot / Quaternius cow / Blub | "
                 + " / ".join(f"{train[s]['s']:.0f}" for s in order) + " s, peak RSS "
                 + " / ".join(f"{train[s]['rss_gb']:.2f}" for s in order)
                 + " GB (Snakemake benchmark of the train job, `bench_quality.py`) | <= 10 min, <= 6 GB for <= 20k faces |")
    lines.append("| one train step, cpu preset | " + _fmt_or_missing(
        res, "stages", ["train_step_median_s"], lambda v: f"{v:.2f} s median (`bench_stages.py`)", "benchmarks/bench_stages.py") + " | |")
    lines.append("| one train step, paper preset, on the CPU (2 threads) | " + _fmt_or_missing(
        res, "train_step", ["paper_cpu"], lambda v: f"{v['s']:.0f} s, peak RSS {v['rss_gb']:.1f} GB for the whole process "
        "(`bench_train_step.py --preset paper --device cpu --steps 2`, MSE only); no GPU was lent, so there is no CUDA time: "
        "`bench_train_step.py --preset paper --device cuda --steps 300` is the prepared check", "run_all.py --only train_step")
        + " | fits one 80 GB GPU |")
    lines.append("| one target end to end (normalize, simplify, geometric features, triplane, network, bake, GLB) | " + _fmt_or_missing(
        res, "stages", ["target"], lambda v: f"{v['command_s']:.1f} s as a command, {v['in_process_s']:.1f} s in process (`bench_stages.py`)",
        "benchmarks/bench_stages.py") + " | <= 30 s |")
    lines.append("| a 50-asset scene, models trained beforehand | " + _fmt_or_missing(
        res, "scene", ["scene"], lambda v: f"{v['wall_s']:.0f} s for the whole scene, {v['per_asset_s']:.1f} s per asset; per rule: "
        f"features {v['features_mean_s']:.1f} s, transfer {v['transfer_mean_s']:.1f} s mean per job (`bench_scene.py`)",
        "benchmarks/bench_scene.py") + " | <= 10 min |")
    lines.append("| triplane projection, 20k faces | " + _fmt_or_missing(
        res, "projection", ["ms"], lambda v: f"{v['64']:.0f} ms at R 64, {v['256']:.0f} ms at R 256 (`bench_projection.py`)",
        "run_all.py --only projection") + " | <= 50 ms, <= 0.5 s |")
    lines.append("| geometric features | " + _fmt_or_missing(
        res, "features", ["geometric"], lambda v: ", ".join(f"{s:.1f} s at {n}" for n, s in _by_size(v["s"]))
        + f" vertices; peak {v['peak_gb']:.1f} GB at the largest (`bench_features.py`)", "run_all.py --only features") + " | |")
    lines.append("| bake, 20k faces, no UVs | " + _fmt_or_missing(
        res, "bake", ["no_uvs"], lambda v: ", ".join(f"{s:.1f} s at {n}²" for n, s in _by_size(v["s"]))
        + f" (xatlas is {v['xatlas_pct']:.0f} %) (`bench_bake.py`)", "run_all.py --only bake") + " | |")
    return "\n".join(lines)


def baselines_sentence(res):
    summary = {r["method"]: float(r["psnr"]) for r in rows(_table(res, "baselines", "summary"))}
    cats = rows(_table(res, "baselines", "categories"))
    delta = {c: float(next(r["psnr"] for r in cats if r["category"] == c and r["method"] == "network"))
             - float(next(r["psnr"] for r in cats if r["category"] == c and r["method"] == "nn"))
             for c in dict.fromkeys(r["category"] for r in cats)}
    per = "; ".join(f"{c} {d:+.1f} dB" for c, d in delta.items())
    lead = "edges out" if summary["network"] > summary["nn"] else "trails"
    return (f"The network {lead} NN on PSNR overall ({summary['network']:.2f} vs {summary['nn']:.2f} dB; {per}), against "
            f"nearest point's {summary['nearest point']:.2f} and mean colour's {summary['mean colour']:.2f}.")


def scaling_sentence(res):
    assets = rows(_table(res, "scaling", "assets"))
    many = [float(r["wall_per_target_s"]) for r in assets if int(r["targets"]) >= 10]
    dry = max(float(r["dry_run_s"]) for r in assets)
    top = max(int(r["targets"]) for r in assets)
    out = (f"Wall time per target is {min(many):.1f}-{max(many):.1f} s from 10 targets on (two jobs at a time); the DAG is "
           f"built in at most {dry:.1f} s for up to {top} targets (thousands: `docs/cluster.md`).")
    jobs = _doc(res, "scaling").get("values", {}).get("jobs")
    if jobs:
        out += (f" Per job: features {jobs['features_s']:.1f} s, transfer {jobs['transfer_s']:.1f} s, normalize and simplify "
                f"{jobs['normalize_s']:.1f} s each (mean over the {top}-target batch), at most {jobs['max_rss_gb']:.2f} GB.")
    return out


def ablation_train(res):
    t = _value(res, "ablation", "train")
    return f"Each training took {t['min_s']:.0f}-{t['max_s']:.0f} s at {t['min_rss_gb']:.2f}-{t['max_rss_gb']:.2f} GB."


def _full_dry_runs(res) -> list[dict]:
    """bench_dag's rows of the dry runs that plan everything with the default settings, one per project size."""
    return [r for r in rows(_table(res, "dag", "dag")) if r["plan"].startswith("dry run, everything") and "per-target" not in r["plan"]]


def dag_sentence(res):
    return ("DAG build time, measured by dry run on 2 cores (`benchmarks/bench_dag.py`): "
            + ", ".join(f"{_count(r['targets']):,} targets {float(r['wall (s)']):.0f} s" for r in _full_dry_runs(res))
            + " (dry-run listing included).")


def dag_per_target(res):
    """docs/cluster.md: jobs per target with the default settings, at the largest size measured."""
    largest = max(_full_dry_runs(res), key=lambda r: _count(r["targets"]))
    return (f"With the default settings a run of {largest['targets']} targets and 3 sources plans {largest['jobs']} jobs, "
            f"{largest['jobs per target']} per target.")


def _keypoint_summary(res) -> dict:
    return {r["method"]: r for r in rows(_table(res, "keypoints", "summary")) if r["category"].startswith("ALL")}


def keypoints_goals(res):
    """The cross-instance goals of the default method against the keypoint benchmark."""
    summary = _keypoint_summary(res)
    fmap = summary["fmap"]
    pck, swaps = float(fmap["pck10"]), int(fmap["pairs with a swap"])
    error = {m: float(r["mean error"]) for m, r in summary.items()}
    others = [m for m in ("nearest point", "nn") if m in error]
    text = (f"Over {fmap['pairs']} same-category pairs, fmap's mean PCK@10 % is {pck:.2f} (goal >= 0.9: "
            f"{'met' if pck >= 0.9 else 'not met'}), with a swap on {swaps} pairs (goal: none: {'met' if not swaps else 'not met'}); "
            f"its mean keypoint error is {error['fmap']:.3f} of the longest side, against "
            + " and ".join(f"{error[m]:.3f} for {m}" for m in others)
            + f" (goal: below {'both' if len(others) > 1 else 'it'}: {'met' if all(error['fmap'] < error[m] for m in others) else 'not met'}"
            + ("" if "nn" in error else "; nn was not run") + ").")
    if "spectral map" in summary:
        spectral = summary["spectral map"]
        text += (f" The spectral map alone, fmap's first step and what fmap was before, scores {float(spectral['pck10']):.2f} "
                 f"with a swap on {spectral['pairs with a swap']} pairs.")
    oracle = _doc(res, "keypoints").get("values", {}).get("oracle_path_pck10")
    if "fmap via the category" in summary and oracle is not None:
        routed = summary["fmap via the category"]
        text += (f" Through the category, paths chosen by the residual score {float(routed['pck10']):.2f}; chosen by the "
                 f"keypoints themselves (an oracle), {oracle:.2f}.")
    return text


def keypoints_parts_goals(res, method="fmap"):
    """Issue 30's goals for the parts and the fine keypoint classes, against the keypoint benchmark's tables."""
    parts = {r["category"]: r for r in rows(_table(res, "keypoints", "parts")) if r["method"] == method}
    overall = parts.pop(next(c for c in parts if c.startswith("ALL")))
    mean, low = float(overall["mean"]), float(overall["min pair"])
    under = int(next(v for k, v in overall.items() if k.startswith("pairs under")))
    classes = {r["class"]: float(r[method]) for r in rows(_table(res, "keypoints", "classes"))}
    fine = [c for c in ("tail tip", "fin", "hand") if c in classes]
    per = "; ".join(f"{c} {float(r['mean']):.2f}" for c, r in sorted(parts.items()))
    return (f"{method} puts {mean:.2f} of each target's surface on the source's part of the same name, the mean over "
            f"{overall['pairs']} pairs (goal >= 0.93: {'met' if mean >= 0.93 else 'not met'}; by category: {per}); its worst pair, "
            f"{overall['worst pair']}, {low:.2f}, and {under} pairs under 0.80 (goal: none: {'met' if not under else 'not met'}). "
            "PCK@10 % by class: " + ", ".join(f"{c} {classes[c]:.2f}" for c in fine)
            + f" (goal >= 0.85 each: {'met' if all(classes[c] >= 0.85 for c in fine) else 'not met'}).")


def keypoints_starts(res):
    """How often each start of the registration won, and how fmap scored where it did."""
    pairs = [r for r in rows(_table(res, "keypoints", "pairs")) if r["method"] == "fmap"]
    parts = []
    for start in sorted({r["start"] for r in pairs}):
        won = [r for r in pairs if r["start"] == start]
        parts.append(f"the {start} start won on {len(won)} pairs (fmap's mean PCK@10 % there {_mean(won, 'pck10'):.2f})")
    return "Of the " + f"{len(pairs)} pairs, " + "; ".join(parts) + "."


def keypoints_torn(res):
    """The torn-map warning's threshold against the pairs the keypoints call wrong (a swap, or PCK@10 % under 0.5)."""
    sys.path.insert(0, str(REPO))
    from tritex.transfer.correspond import TORN_SHARE

    pairs = [r for r in rows(_table(res, "keypoints", "pairs")) if r["method"] == "fmap"]
    wrong = [r for r in pairs if int(r["swaps"]) > 0 or float(r["pck10"]) < 0.5]
    right = [r for r in pairs if r not in wrong]
    flagged = lambda sel: sum(float(r["torn"]) > TORN_SHARE for r in sel)  # noqa: E731
    return (f"The torn-map warning fires above {100 * TORN_SHARE:.0f} % of torn edges: on {flagged(wrong)} of the "
            f"{len(wrong)} pairs the keypoints call wrong (a swap, or PCK@10 % under 0.5) and on {flagged(right)} of "
            f"the {len(right)} right ones.")


BLOCKS = {
    "keypoints.goals": keypoints_goals,
    "keypoints.parts_goals": keypoints_parts_goals,
    "keypoints.starts": keypoints_starts,
    "keypoints.torn": keypoints_torn,
    "demo": demo,
    "correspondence.missing": correspondence_missing,
    "fmap_speed.goal": fmap_speed_goal,
    "quality.summary": quality_summary,
    "heads": heads,
    "speed": speed,
    "baselines.sentence": baselines_sentence,
    "scaling.sentence": scaling_sentence,
    "ablation.train": ablation_train,
    "dag.sentence": dag_sentence,
    "dag.per_target": dag_per_target,
}


def _render_block(name: str, res: dict) -> str:
    if name in BLOCKS:
        return BLOCKS[name](res)
    file, _, part = name.partition(".")
    if part == "meta":
        return meta(res, file)
    if part == "calibration":
        return calibration(res, file)
    if part:
        return markdown(_table(res, file, part))
    raise Missing(f"unknown block {name!r}")


def render_block(name: str, res: dict) -> str:
    """A block's text; one that quotes results measured on different CPU families says so under it."""
    _READ.clear()
    body = _render_block(name, res)
    note = cpus_note(res, set(_READ))
    return body.rstrip("\n") + "\n\n" + note if note else body


def render(text: str, res: dict) -> tuple[str, list[str]]:
    """README text with every block rendered; and the errors (a block that cannot be rendered keeps its text)."""
    errors = []

    def sub(m):
        try:
            body = render_block(m.group(2), res).rstrip("\n") + "\n"
        except (Missing, KeyError, ValueError, StopIteration) as exc:
            errors.append(f"{m.group(2)}: {exc}")
            body = m.group(3)
        return m.group(1) + body + m.group(4)

    return BLOCK.sub(sub, text), errors


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--check", action="store_true", help="change nothing; exit 1 if a file is not what the results render")
    p.add_argument("--readme", nargs="+", help="the files to render (default: README.md and docs/*.md)")
    p.add_argument("--results", default=str(RESULTS))
    a = p.parse_args(argv)
    files = [Path(f) for f in a.readme] if a.readme else [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
    results = load(Path(a.results))
    failed = False
    for readme in files:
        text = readme.read_text()
        new, errors = render(text, results)
        for e in errors:
            print(f"render_readme: cannot render block {e} of {readme.name}", file=sys.stderr)
        failed |= bool(errors)
        if a.check:
            stale = [m.group(2) for m, n in zip(BLOCK.finditer(text), BLOCK.finditer(new)) if m.group(3) != n.group(3)]
            for n in stale:
                print(f"render_readme: block {n} of {readme.name} differs from benchmarks/results: run benchmarks/render_readme.py",
                      file=sys.stderr)
            failed |= bool(stale)
        elif new != text:
            readme.write_text(new)
            print(f"render_readme: {readme} updated")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
