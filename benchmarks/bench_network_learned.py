"""The TriTex network on ULRSSM's learned features, against nn on the same features and fmap, on the keypoint probe.

The meshes, the position-coded sources, the keypoints, the part labels and their scores are
bench_keypoints.py's; the learned features are bench_ulrssm.py's (each mesh's spectral vertices, the
category's checkpoint, cached there). A fixed subset of pairs (SOURCES: each source onto three targets of
its category, by name), since every source trains four models at the cpu preset's settings:
  network (learned, HEAD)    the TriTex network trained on the position-coded source with the learned
                             features as its per-vertex input: each feature vertex takes the features of its
                             nearest spectral vertex (256 channels, reduced by the training's PCA to
                             `features.dims` like any feature file) and goes through the triplane as today
  network (axiomatic, HEAD)  the same network on the pipeline's default features (the prepared file itself)
  nn (learned), nn (axiomatic)  the nearest source sample in feature space (`--method nn`, no alignment), from
                             the same feature files the networks read
  fmap (committed)           the same pairs' rows of the committed benchmarks/results/keypoints.json
One model per source, feature kind and head of `tritex.model.heads`, trained on the source alone (no
augmented variants; train-time augmentation on) at the cpu preset's settings and steps (or --steps), cached
under the work folder keyed by the model code's files, those settings and its inputs' arrays, with the
seconds it took and the calibration of the process that trained it. Scores as bench_keypoints.py: PCK at 5 % and 10 % of the longest side, mean
keypoint error, swaps, and the part score (the share of the target's samples decoded onto the matching part).
The goal table compares each network with nn on the same features and with fmap, on mean keypoint error.

--networks learned trains only the networks on the learned features, --steps fewer steps: a step took
0.6-0.8 s on one AMD EPYC core (20-step models, 12-17 s), so a 1,500-step model is 15-20 CPU minutes and
the four a source needs outlast a session on a shared 2-core machine.

Run: .venv/bin/python benchmarks/bench_network_learned.py --threads 1 [--networks learned] [--steps 300]
Writes results/bench/network_learned.md and benchmarks/results/network_learned.json; a run of other
--sources (or --quick: one source, one target, 20 steps) writes its results file under the output
folder's results/ instead.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_keypoints  # noqa: E402
import bench_ulrssm  # noqa: E402
import benchenv  # noqa: E402
import caches  # noqa: E402
import measurement  # noqa: E402
import reporting  # noqa: E402
from tritex.model.heads import HEADS  # noqa: E402
from tritex.runtime.atomic import write_bytes_atomic  # noqa: E402

SOURCES = {"khronos_fox": ["quaternius_cat", "quaternius_horse", "spot_cow"],
           "cesium_man": ["kenney_character", "quaternius_man", "quaternius_woman"]}
KINDS = ("learned", "axiomatic")
# The code a model and a pair's fields are keyed by, as files (not followed through their imports, so an edit
# elsewhere in the package, such as a new settings section, does not retrain the models); the settings that
# shape a model are keyed by value.
MODEL_CODE = ["tritex/model/train.py", "tritex/model/network.py", "tritex/model/triplane.py", "tritex/model/heads.py",
              "tritex/model/losses.py", "tritex/model/nn_reference.py", "tritex/features/pca.py"]
FIELD_CODE = MODEL_CODE + ["tritex/transfer/network_field.py", "tritex/transfer/nn_field.py", "tritex/eval/probe.py"]


def sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def content(feature_path: Path) -> str:
    """A feature file's arrays, hashed: a file remade with the same values keys the same models."""
    from tritex.features.store import read_features

    f = read_features(feature_path)
    return hashlib.sha256(b"".join(a.tobytes() for a in (f.features, f.vertices, f.faces))).hexdigest()


def learned_file(name: str, features, checkpoint: str, cache: Path, folder: Path) -> Path:
    """A feature file of the learned features at the feature mesh's vertices (each its nearest spectral
    vertex's row), beside the prepared file's geometry and spectrum, so training and the fields read it
    as any feature file."""
    import numpy as np
    from scipy.spatial import cKDTree

    from tritex.features.store import write_features

    rows = bench_ulrssm.learned(name, features.spectral, checkpoint, cache)
    nearest = cKDTree(features.spectral.vertices).query(np.asarray(features.vertices, np.float64))[1]
    path = folder / f"{name}-{checkpoint}-{hashlib.sha256(rows.tobytes()).hexdigest()[:16]}.h5"
    if not path.exists():
        folder.mkdir(parents=True, exist_ok=True)
        attrs = dict(features.attrs, backend=f"ulrssm {checkpoint}", config_hash=f"ulrssm {checkpoint}",
                     channels=json.dumps([f"{checkpoint}{i}" for i in range(rows.shape[1])]))
        write_features(path, rows[nearest], features.vertices, features.faces, attrs, features.spectral)
    return path


def trained(work: Path, coded_glb: Path, feature_path: Path, frame_json: Path, head: str, resolved: dict, steps: int) -> tuple[Path, dict]:
    """The model of one source, feature file and head, trained once (cached with its seconds and the
    calibration of the process that trained it): (checkpoint, {"seconds", "calibration_s"})."""
    from tritex.model.train import TrainConfig, train

    shaping = {k: resolved[k] for k in ("train", "model", "triplane", "seed")} | {"dims": resolved["features"]["dims"]}
    key = caches.cache_key({"source": sha256(coded_glb), "features": content(feature_path), "frame": sha256(frame_json),
                            "head": head, "steps": steps, "settings": shaping}, MODEL_CODE)
    model, record = work / "models" / f"{key}.pt", work / "models" / f"{key}.json"
    if model.exists() and record.exists():
        return model, json.loads(record.read_text())
    model.parent.mkdir(parents=True, exist_ok=True)
    cfg = TrainConfig.from_sections(resolved)
    cfg.steps, cfg.checkpoint_every = steps, steps
    _, seconds = measurement.timed(train, coded_glb, [feature_path], [], model, cfg, resolved["model"] | {"head": head},
                                   frame_json, "cpu", log=io.StringIO())
    timing = {"seconds": seconds, "calibration_s": reporting.calibration()["seconds"]}
    write_bytes_atomic(record, json.dumps(timing).encode())
    return model, timing


def decoded_by(method: str, model, source, target_features, points):
    """The source points `points` of the target decode to under the network (`model`) or nn."""
    from tritex.eval.probe import decoded
    from tritex.transfer.apply import colour_field

    with contextlib.redirect_stderr(io.StringIO()):
        return decoded(colour_field(model, target_features, method, "none", source)(points))


def score_pair(s: str, t: str, entries: dict, probes: dict, fields: dict, folder: Path) -> list[dict]:
    """One pair's rows for every method of `fields` (label -> (method, model, source asset, target features)),
    and the decoded samples of them all (samples.npz, for bench_keypoints.add_part_scores). Each field's decoded
    points are cached in `folder` on their own, a network's under its model's name, so a run of more networks
    decodes only theirs."""
    import numpy as np

    from tritex.eval.parts import area_samples
    from tritex.eval.probe import keypoint_scores

    samples, faces = area_samples(probes[t].mesh.vertices, probes[t].mesh.faces, bench_keypoints.SAMPLES)
    names = sorted(entries[t]["keypoints"])
    points = np.concatenate([np.array([entries[t]["keypoints"][n] for n in names], np.float64), samples])
    rows, decoded_samples = [], {"faces": faces}
    folder.mkdir(parents=True, exist_ok=True)
    for label, (method, model, source, target_features) in fields.items():
        saved = folder / f"{bench_keypoints._npz_key(label)}-{Path(model.path).stem if model else 'source'}.npz"
        if saved.exists():
            with np.load(saved) as z:
                found, seconds = z["found"], float(z["seconds"])
        else:
            start = time.perf_counter()
            found = decoded_by(method, model, source, target_features, points)
            seconds = time.perf_counter() - start
            buffer = io.BytesIO()
            np.savez(buffer, found=found, seconds=seconds)
            write_bytes_atomic(saved, buffer.getvalue())
        decoded_samples[bench_keypoints._npz_key(label)] = found[len(names):]
        score = keypoint_scores(dict(zip(names, found[:len(names)])), entries[s]["keypoints"])
        rows.append(bench_keypoints.score_row(entries[s]["category"], s, t, label, score, "", None, None) | {"seconds": seconds})
        print(f"{s} -> {t} {label}: pck10 {score['pck10']:.2f}, error {score['mean_error']:.3f}, {seconds:.1f} s", flush=True)
    buffer = io.BytesIO()
    np.savez(buffer, **decoded_samples)
    write_bytes_atomic(folder / "samples.npz", buffer.getvalue())
    return rows


def committed_fmap(pairs) -> list[dict]:
    """fmap's rows of `pairs` in the committed keypoint benchmark, its part score included."""
    import render_readme

    scores = bench_ulrssm.committed("fmap")
    table = json.loads((benchenv.RESULTS_DIR / "keypoints.json").read_text())["tables"]["pairs"]
    parts = {(r["source"], r["target"]): r for r in render_readme.rows(table) if r["method"] == "fmap"}
    return [{"category": parts[p]["category"], "source": p[0], "target": p[1], "method": "fmap (committed)", **scores[p],
             "parts": float(parts[p]["parts"]), "worst part": parts[p]["worst part"], "seconds": None}
            for p in pairs if p in scores]


def goal_rows(summary: list[dict], methods) -> list[dict]:
    """Each network's mean keypoint error (mean of categories) beside nn on the same features and fmap."""
    overall = {r["method"]: r for r in summary if r["category"].startswith("ALL")}
    fmap = overall.get("fmap (committed)")
    out = []
    for method in (m for m in methods if m.startswith("network")):
        kind = method.split("(")[1].split(",")[0]
        nn = overall[f"nn ({kind})"]
        out.append({"network": method, "mean error": overall[method]["mean error"], "nn, same features": nn["mean error"],
                    "beats nn": "yes" if overall[method]["mean error"] < nn["mean error"] else "no",
                    "fmap": fmap["mean error"] if fmap else None, "pck10": overall[method]["pck10"],
                    "nn pck10": nn["pck10"], "fmap pck10": fmap["pck10"] if fmap else None})
    return out


def main(argv=None):
    p = benchenv.parser(__doc__, "network_learned")
    p.add_argument("--sources", nargs="+", default=list(SOURCES), choices=list(SOURCES), help="only these sources")
    p.add_argument("--networks", nargs="+", default=list(KINDS), choices=KINDS,
                   help="the features networks are trained on (nn runs on both kinds whatever this says)")
    p.add_argument("--steps", type=int, help="training steps (default: the cpu preset's)")
    p.add_argument("--heads", nargs="+", default=list(HEADS), choices=list(HEADS), help="only these heads of tritex.model.heads")
    a = p.parse_args(argv)
    benchenv.set_threads(a.threads)

    from tritex.config.loading import resolve
    from tritex.eval.probe import position_coded
    from tritex.features import FeatureConfig
    from tritex.features.store import read_features
    from tritex.config.settings import checkpoint_for
    from tritex.geometry.mesh_io import load_mesh, save_glb
    from tritex.transfer.network_field import load_model
    from tritex.transfer.source_asset import SourceAsset

    reporting.calibration()  # first thing: the figure the trainings' seconds are read against
    resolved = resolve({"preset": "cpu"})
    steps = 20 if a.quick else a.steps or int(resolved["train"]["steps"])
    fcfg = FeatureConfig(backends=resolved["features"]["backend"])
    work = Path(a.out) / "work" / "network_learned"
    pairs = [(s, t) for s in a.sources for t in SOURCES[s][:1 if a.quick else None]]
    sources = list(dict.fromkeys(s for s, _ in pairs))
    collection = bench_keypoints.load_collection()
    entries = {n: collection[n] for pair in pairs for n in pair}
    prepared = {n: bench_keypoints.prepare(n, e, work.parent / "keypoints", resolved["simplify"]["faces"], fcfg)
                for n, e in sorted(entries.items())}
    axiomatic = {n: files[1] for n, files in prepared.items()}
    learned = {n: learned_file(n, read_features(f), checkpoint_for(entries[n]["category"]), work.parent / "ulrssm", work / "features")
               for n, f in axiomatic.items()}
    files = {"learned": learned, "axiomatic": axiomatic}
    probes = {n: SourceAsset(position_coded(load_mesh(f[0])), read_features(f[1]), str(f[1])) for n, f in prepared.items()}

    timings, models = [], {}
    for s in sources:
        coded = work / "sources" / f"{s}-{sha256(prepared[s][0])[:16]}.glb"
        if not coded.exists():
            coded.parent.mkdir(parents=True, exist_ok=True)
            save_glb(probes[s].mesh, coded)
        for kind in a.networks:
            for head in a.heads:
                path, timing = trained(work, coded, files[kind][s], prepared[s][2], head, resolved, steps)
                models[s, kind, head] = load_model(path, "cpu")
                timings.append({"source": s, "features": kind, "head": head, "steps": steps, "seconds": timing["seconds"],
                                "calibration_s": timing["calibration_s"], "x calibration": timing["seconds"] / timing["calibration_s"]})
                print(f"trained {s} {kind} {head}: {timing['seconds']:.0f} s", flush=True)

    rows, folders = [], {}
    for s, t in pairs:
        assets = {kind: SourceAsset(probes[s].mesh, read_features(files[kind][s]), str(files[kind][s])) for kind in KINDS}
        targets = {kind: read_features(files[kind][t]) for kind in KINDS}
        fields = {f"network ({kind}, {head})": ("network", models[s, kind, head], assets[kind], targets[kind])
                  for kind in a.networks for head in a.heads}
        fields |= {f"nn ({kind})": ("nn", None, assets[kind], targets[kind]) for kind in KINDS}
        folders[s, t] = work / "pairs" / caches.cache_key(
            {"source": s, "target": t, "samples": bench_keypoints.SAMPLES, "files": [content(files[k][n]) for k in KINDS for n in (s, t)],
             "entries": [entries[s], entries[t]]}, FIELD_CODE)
        rows += score_pair(s, t, entries, probes, fields, folders[s, t])
    methods = list(dict.fromkeys(r["method"] for r in rows))
    bench_keypoints.add_part_scores(rows, entries, probes, folders)
    fmap = committed_fmap(pairs)
    rows += fmap
    methods += ["fmap (committed)"] if fmap else []
    summary = bench_keypoints.summarise(rows, methods)
    parts = bench_keypoints.summarise_parts(rows, methods)
    goal = goal_rows(summary, methods)
    shown = [{k: v for k, v in r.items() if k not in ("errors", "start", "torn", "residual", "via")} for r in rows]
    md = ["## The TriTex network on learned features, against nn on the same features and fmap\n\n",
          reporting.Table("goal", goal, digits={"mean error": 3, "nn, same features": 3, "fmap": 3, "pck10": 2, "nn pck10": 2,
                                                "fmap pck10": 2}),
          "\n\n### Keypoints\n\n", reporting.Table("summary", summary, digits={"pck5": 2, "pck10": 2, "mean error": 3}),
          "\n\n### Parts: the share of each target on the source's part of the same name\n\n",
          reporting.Table("parts", parts, digits={"mean": 3, "min pair": 3}),
          "\n\n### Training (the cpu preset's settings, on the source alone)\n\n",
          reporting.Table("training", timings, digits={"seconds": 1, "calibration_s": 2, "x calibration": 1}),
          "\n\n### Pairs\n\n", reporting.table(shown, digits={"pck5": 2, "pck10": 2, "mean error": 3, "parts": 3, "seconds": 1}),
          "\n\n", reporting.machine_markdown(), "\n"]
    values = {"steps": steps, "pairs": len(pairs), "samples": bench_keypoints.SAMPLES,
              "overall": {r["method"]: r for r in summary if r["category"].startswith("ALL")}}
    reporting.write_report(a.out, "network_learned", md, {"pairs": shown}, values=values, sep="",
                           quick=a.quick or a.sources != list(SOURCES), stored=[reporting.Table("pairs", shown)])


if __name__ == "__main__":
    main()
