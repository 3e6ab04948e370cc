"""ULRSSM's trained feature extractors (`tritex.features.ulrssm`) on the keypoint benchmark, against the axiomatic descriptor.

The meshes are bench_keypoints.py's own (canonical frame, simplified, geometric features with the spectrum);
each mesh's learned features are computed once on its spectral mesh, per checkpoint, and cached. For every
ordered same-category pair, with each checkpoint asked for (default: the category's, `checkpoint_for`, and
for fish and birds both, to choose theirs):
  nn (learned)            each target keypoint takes the source spectral vertex nearest in learned-feature
                          space (cosine), the raw features alone
  spectral map (learned)  the functional map fitted from the learned descriptors (`correspond.functional_map`
                          and `precise_map`, fmap's first step; ZoomOut included)
  fmap (learned)          the whole fmap (`correspond.fit_map`: starts, registration, pieces) from the learned
                          descriptors, on --fmap-pairs pairs of each category spread over its list (17 s a pair idle)
  spectral map, fmap (axiomatic, committed)  the same pairs' rows of the committed benchmarks/results/keypoints.json
                          (--rerun-axiomatic computes the spectral map here too: on the birds it scored as committed)
Scores as bench_keypoints.py: PCK at 5 % and 10 % of the longest side, mean error, pairs with a swap.
--frames instead scores nn (smal) on the quadrupeds in each of the eight frames with Y or Z up, to check
`tritex.features.ulrssm.SMAL_FRAME`.
--pairing instead measures the registration's feature-aware pairing (`RegisterSettings.feature_weight`): on the
--fmap-pairs pairs of each category, the whole fmap from the category's checkpoint with the learned descriptor, without
and with PAIRING_WEIGHT, scored on the keypoints and on parts as bench_keypoints.py scores them (SAMPLES points).

Run: .venv/bin/python benchmarks/bench_ulrssm.py --threads 1 --fmap-pairs 12 --both fish birds humanoids
Writes results/bench/ulrssm.md and benchmarks/results/ulrssm.json (--frames: ulrssm_frames, --pairing: ulrssm_pairing).
"""

from __future__ import annotations

import contextlib
import io
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_keypoints  # noqa: E402
import benchenv  # noqa: E402
import caches  # noqa: E402
import reporting  # noqa: E402
from tritex.runtime.atomic import write_bytes_atomic  # noqa: E402

FEATURE_MODULES = caches.PREPARE_MODULES + ["tritex.features.ulrssm", "tritex.features.ulrssm_operators",
                                            "tritex.features.ulrssm_weights"]
PAIRING_WEIGHT = 0.1  # feature_weight of the --pairing rows: of 0.05-0.2 tried on two bird pairs, all alike
BOTH = ("fish", "birds")  # the kinds with no checkpoint of their own: both are measured (--both changes them)


def frames():
    """The eight frames with Y or Z up: rows are the new axes in the canonical frame."""
    import numpy as np

    def yaw(deg):
        c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])

    z_up = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)  # canonical +Y becomes +Z, +Z becomes -Y
    return {f"{up} up, yaw {deg}": (base @ yaw(deg)).round(12) for up, base in (("Y", np.eye(3)), ("Z", z_up))
            for deg in (0, 90, 180, 270)}


def learned(name: str, spectral, checkpoint: str, cache: Path, frame=None):
    """(n, 256) learned features at the spectral vertices, cached per mesh, checkpoint and frame."""
    import numpy as np

    from tritex.features import ulrssm

    key = caches.cache_key({"mesh": name, "vertices": len(spectral.vertices), "checkpoint": checkpoint,
                            "frame": None if frame is None else frame.tolist()}, FEATURE_MODULES)
    path = cache / f"{name}-{checkpoint}-{key}.npy"
    if path.exists():
        return np.load(path)
    saved = ulrssm.SMAL_FRAME
    if frame is not None:
        ulrssm.SMAL_FRAME = frame
    try:
        out = ulrssm.learned_features(spectral.vertices, spectral.faces, checkpoint)
    finally:
        ulrssm.SMAL_FRAME = saved
    cache.mkdir(parents=True, exist_ok=True)
    np.save(path.with_suffix(".tmp.npy"), out)
    path.with_suffix(".tmp.npy").rename(path)
    return out


def nn_points(source, source_feats, target, target_feats, keypoints: dict) -> dict:
    """Each target keypoint's nearest source spectral vertex in learned-feature space (cosine)."""
    import numpy as np

    from tritex.features.spectral import locate

    names = sorted(keypoints)
    face, bary = locate(target.vertices, target.faces, np.array([keypoints[n] for n in names], np.float64))
    query = np.einsum("nk,nkd->nd", bary, target_feats[target.faces[face]].astype(np.float64))
    best = np.argmax(query @ source_feats.T.astype(np.float64), axis=1)
    return dict(zip(names, source.vertices[best]))


def spectral_points(source, source_desc, target, target_desc, keypoints: dict) -> dict:
    """fmap's first step alone (functional map, ZoomOut, precise map) at the target keypoints."""
    import numpy as np

    from tritex.features.spectral import locate
    from tritex.transfer.correspond import MapSettings, functional_map, precise_map

    fm, p2p = functional_map(source, source_desc, target, target_desc, MapSettings())
    face, bary = precise_map(source, target, fm, p2p)
    mapped = np.einsum("nk,nkd->nd", bary, source.vertices[source.faces[face]])
    names = sorted(keypoints)
    tf, tb = locate(target.vertices, target.faces, np.array([keypoints[n] for n in names], np.float64))
    return dict(zip(names, np.einsum("nk,nkd->nd", tb, mapped[target.faces[tf]])))


def row(category, s, t, method, score, seconds) -> dict:
    return {"category": category, "source": s, "target": t, "method": method, "keypoints": score["keypoints"],
            "pck5": score["pck5"], "pck10": score["pck10"], "mean error": score["mean_error"],
            "swaps": len(score["swaps"]), "seconds": seconds}


def committed(method: str) -> dict:
    """(source, target) -> the committed keypoint benchmark's row of `method` (its cells are strings)."""
    pairs = json.loads((Path(__file__).resolve().parent / "results" / "keypoints.json").read_text())["tables"]["pairs"]
    rows = [dict(zip(pairs["columns"], cells)) for cells in pairs["rows"]]
    kinds = {"keypoints": int, "pck5": float, "pck10": float, "mean error": float, "swaps": int}
    return {(r["source"], r["target"]): {k: f(r[k]) for k, f in kinds.items()} for r in rows if r["method"] == method}


def summary_of(rows: list[dict]) -> list[dict]:
    """bench_keypoints.summarise per category over the methods it has, then each method's mean over the
    categories that have it (a checkpoint measured on some categories only)."""
    import numpy as np

    per = []
    for category in sorted({r["category"] for r in rows}):
        sel = [r for r in rows if r["category"] == category]
        methods = list(dict.fromkeys(r["method"] for r in sel))
        per += [r for r in bench_keypoints.summarise(sel, methods) if r["category"] == category]
    out = []
    for method in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in per if r["method"] == method]
        out += mine
        out.append({"category": f"ALL (mean of {len(mine)} categories)", "method": method, "pairs": sum(r["pairs"] for r in mine),
                    **{k: float(np.mean([r[k] for r in mine])) for k in ("pck5", "pck10", "mean error")},
                    "pairs with a swap": sum(r["pairs with a swap"] for r in mine)})
    return out


def frame_rows(entries, features, cache) -> list[dict]:
    """nn (smal) on the quadrupeds' pairs in each candidate frame."""
    from tritex.eval.probe import keypoint_scores

    names = sorted(n for n, e in entries.items() if e["category"] == "quadrupeds")
    rows = []
    for label, frame in frames().items():
        feats = {n: learned(n, features[n].spectral, "smal", cache, frame) for n in names}
        for s in names:
            for t in names:
                if s != t:
                    points = nn_points(features[s].spectral, feats[s], features[t].spectral, feats[t], entries[t]["keypoints"])
                    rows.append(row("quadrupeds", s, t, f"nn (smal, {label})", keypoint_scores(points, entries[s]["keypoints"]), 0.0))
        print(label, sum(r["pck10"] for r in rows[-len(names) * (len(names) - 1):]) / (len(names) * (len(names) - 1)), flush=True)
    return rows


def scored_rows(kind: str, s: str, t: str, label: str, source_desc, target_desc, features, probes, entries) -> list[dict]:
    """One pair's rows from one descriptor (`label`: a checkpoint, or "axiomatic"): kind "maps" is nn (learned
    descriptors only) and the spectral map, kind "fmap" the whole fmap."""
    from tritex.eval.probe import keypoint_scores
    from tritex.transfer.correspond import MapSettings, fit_map

    fs, ft, kp = features[s].spectral, features[t].spectral, entries[t]["keypoints"]
    found = []
    start = time.perf_counter()
    if kind == "fmap":
        with contextlib.redirect_stderr(io.StringIO()):
            dense = fit_map(fs, source_desc, ft, target_desc, (features[s].vertices, features[s].faces),
                            (features[t].vertices, features[t].faces), MapSettings())
            found.append((f"fmap ({label})", bench_keypoints.decoded_keypoints("fmap", probes[s], features[t], dense, kp),
                          time.perf_counter() - start))
    else:
        if label != "axiomatic":
            found.append((f"nn ({label})", nn_points(fs, source_desc, ft, target_desc, kp), time.perf_counter() - start))
        start = time.perf_counter()
        with contextlib.redirect_stderr(io.StringIO()):
            found.append((f"spectral map ({label})", spectral_points(fs, source_desc, ft, target_desc, kp), time.perf_counter() - start))
    return [row(entries[s]["category"], s, t, method, keypoint_scores(points, entries[s]["keypoints"]), seconds)
            for method, points, seconds in found]


def pairing_rows(s: str, t: str, checkpoint: str, feats, features, probes, entries, labels) -> list[dict]:
    """One pair's whole fmap from the learned descriptor, without and with feature-aware pairing: keypoint and part scores."""
    import dataclasses

    import numpy as np

    from tritex.eval.parts import area_samples, part_agreement, parts_at
    from tritex.eval.probe import keypoint_scores
    from tritex.transfer.correspond import MapSettings, fit_map
    from tritex.transfer.register import RegisterSettings

    kp = entries[t]["keypoints"]
    names = sorted(kp)
    samples, sample_faces = area_samples(probes[t].mesh.vertices, probes[t].mesh.faces, bench_keypoints.SAMPLES)
    query = np.concatenate([np.array([kp[n] for n in names], np.float64), samples])
    out = []
    for method, weight in ((f"fmap (learned, {checkpoint})", 0.0), (f"fmap (learned, {checkpoint}, paired by feature)", PAIRING_WEIGHT)):
        settings = MapSettings(register=dataclasses.replace(RegisterSettings(), feature_weight=weight))
        start = time.perf_counter()
        with contextlib.redirect_stderr(io.StringIO()):
            dense = fit_map(features[s].spectral, feats[s], features[t].spectral, feats[t], (features[s].vertices, features[s].faces),
                            (features[t].vertices, features[t].faces), settings, (feats[s], feats[t]))
            found = bench_keypoints.decoded_points("fmap", probes[s], features[t], dense, query)
        seconds = time.perf_counter() - start
        source = probes[s].mesh
        parts = part_agreement(labels[t][sample_faces], parts_at(source.vertices, source.faces, labels[s], found[len(names):]))
        r = row(entries[s]["category"], s, t, method, keypoint_scores(dict(zip(names, found[:len(names)])), entries[s]["keypoints"]), seconds)
        out.append({**r, "parts": parts["share"]})
    return out


def pairing_summary(rows: list[dict]) -> list[dict]:
    """Per category and method, then over every pair: means of the keypoint and part scores."""
    import numpy as np

    out = []
    for category in [*sorted({r["category"] for r in rows}), "ALL (mean over pairs)"]:
        for method in dict.fromkeys(r["method"] for r in rows):
            sel = [r for r in rows if r["method"] == method and category in (r["category"], "ALL (mean over pairs)")]
            out.append({"category": category, "method": method, "pairs": len(sel),
                        **{k: float(np.mean([r[k] for r in sel])) for k in ("parts", "pck5", "pck10", "mean error")},
                        "min parts": float(min(r["parts"] for r in sel)), "pairs with a swap": sum(r["swaps"] > 0 for r in sel),
                        "seconds": float(np.mean([r["seconds"] for r in sel]))})
    return out


def pair_cache(cache: Path, kind: str, s: str, t: str, label: str, entries: dict) -> Path:
    """Where one pair's rows of one descriptor and kind are kept, keyed by the code that makes them."""
    key = caches.cache_key({"kind": kind, "source": s, "target": t, "descriptor": label, "entries": [entries[s], entries[t]]},
                           FEATURE_MODULES + bench_keypoints.PAIR_MODULES)
    return cache / "pairs" / f"{s}-{t}-{label}-{kind}-{key}.json"


def main(argv=None):
    p = benchenv.parser(__doc__, "ulrssm")
    p.add_argument("--categories", nargs="+", help="only these categories (default: all)")
    p.add_argument("--fmap-pairs", type=int, default=5, help="pairs per category that also get the whole fmap")
    p.add_argument("--both", nargs="+", default=list(BOTH), help="categories measured with both checkpoints")
    p.add_argument("--rerun-axiomatic", action="store_true", help="compute the axiomatic spectral map instead of reading it")
    p.add_argument("--frames", action="store_true", help="score smal's nn in the eight candidate frames instead")
    p.add_argument("--pairing", action="store_true", help="measure the registration's feature-aware pairing instead")
    a = p.parse_args(argv)
    benchenv.set_threads(a.threads)

    from tritex.config.loading import resolve
    from tritex.eval.probe import position_coded
    from tritex.features import FeatureConfig
    from tritex.features.store import read_features
    from tritex.config.settings import checkpoint_for
    from tritex.geometry.mesh_io import load_mesh
    from tritex.transfer.correspond import descriptors
    from tritex.transfer.source_asset import SourceAsset

    resolved = resolve({"preset": "cpu"})
    fcfg = FeatureConfig(backends=resolved["features"]["backend"])
    work = Path(a.out) / "work" / "keypoints"  # bench_keypoints.py's prepared meshes
    cache = Path(a.out) / "work" / "ulrssm"
    entries = {n: e for n, e in bench_keypoints.load_collection().items() if not a.categories or e["category"] in a.categories}
    if a.quick:
        first = {}
        for n, e in sorted(entries.items()):
            first.setdefault(e["category"], []).append(n)
        entries = {n: entries[n] for names in first.values() for n in names[:2]}
    prepared = {n: bench_keypoints.prepare(n, e, work, resolved["simplify"]["faces"], fcfg) for n, e in sorted(entries.items())}
    features = {n: read_features(files[1]) for n, files in prepared.items()}
    if a.frames:
        rows = frame_rows(entries, features, cache)
        summary = summary_of(rows)
        md = ["## ULRSSM smal: nn in each candidate frame (quadrupeds)\n\n",
              reporting.table(summary, digits={"pck5": 2, "pck10": 2, "mean error": 3}), "\n\n", reporting.machine_markdown(), "\n"]
        reporting.write_report(a.out, "ulrssm_frames", md, {"ulrssm_frames_pairs": rows}, quick=a.quick, sep="",
                               stored=[reporting.Table("summary", summary)])
        return

    if a.pairing:
        import numpy as np

        from tritex.eval.parts import mesh_labels

        rows = []
        for category in sorted({e["category"] for e in entries.values()}):
            names = sorted(n for n, e in entries.items() if e["category"] == category)
            checkpoint = checkpoint_for(category)
            feats = {n: learned(n, features[n].spectral, checkpoint, cache) for n in names}
            probes = {n: SourceAsset(position_coded(load_mesh(prepared[n][0])), features[n], str(prepared[n][1])) for n in names}
            labels = {}
            for n in names:
                index, parts = mesh_labels(bench_keypoints.PARTS_FILE, n, category, probes[n].mesh.vertices, probes[n].mesh.faces)
                labels[n] = np.asarray(parts)[index]
            pairs = [(s, t) for s in names for t in names if s != t]
            step = max(1, len(pairs) // max(a.fmap_pairs, 1))
            for s, t in pairs[::step][:a.fmap_pairs]:
                saved = pair_cache(cache, "pairing", s, t, checkpoint, entries)
                if not saved.exists():
                    made = pairing_rows(s, t, checkpoint, feats, features, probes, entries, labels)
                    saved.parent.mkdir(parents=True, exist_ok=True)
                    write_bytes_atomic(saved, json.dumps(made).encode())
                rows += json.loads(saved.read_text())
                print(f"{s} -> {t}: " + ", ".join(f"{r['method']} parts {r['parts']:.3f} pck10 {r['pck10']:.2f}" for r in rows[-2:]), flush=True)
        summary = pairing_summary(rows)
        digits = {"parts": 3, "min parts": 3, "pck5": 2, "pck10": 2, "mean error": 3, "seconds": 1}
        md = ["## Feature-aware pairing in the registration\n\n", reporting.table(summary, digits=digits),
              "\n\n### Pairs\n\n", reporting.table(rows, digits=digits), "\n\n", reporting.machine_markdown(), "\n"]
        values = {"weight": PAIRING_WEIGHT, "fmap_pairs_per_category": a.fmap_pairs,
                  "overall": {r["method"]: r for r in summary if r["category"].startswith("ALL")}}
        reporting.write_report(a.out, "ulrssm_pairing", md, {"ulrssm_pairing_pairs": rows}, values=values, quick=a.quick, sep="",
                               stored=[reporting.Table("summary", summary), reporting.Table("pairs", rows)])
        return

    earlier = {m: committed(m) for m in ("spectral map", "fmap")}
    axiomatic = {n: descriptors(f.features, f.channels, f.spectral) for n, f in features.items()}
    rows = []
    for category in sorted({e["category"] for e in entries.values()}):
        names = sorted(n for n, e in entries.items() if e["category"] == category)
        checkpoints = ("smal", "dt4d") if category in a.both else (checkpoint_for(category),)
        feats = {c: {n: learned(n, features[n].spectral, c, cache) for n in names} for c in checkpoints}
        probes = {n: SourceAsset(position_coded(load_mesh(prepared[n][0])), features[n], str(prepared[n][1])) for n in names}
        pairs = [(s, t) for s in names for t in names if s != t]
        step = max(1, len(pairs) // max(a.fmap_pairs, 1))
        descriptors_of = {f"learned, {c}": feats[c] for c in checkpoints}
        if a.rerun_axiomatic:
            descriptors_of["axiomatic"] = axiomatic
        for index, (s, t) in enumerate(pairs):
            whole = a.fmap_pairs > 0 and index % step == 0 and index // step < a.fmap_pairs
            for kind in ("maps", "fmap") if whole else ("maps",):
                for label, desc in descriptors_of.items():
                    if kind == "fmap" and label == "axiomatic":
                        continue
                    saved = pair_cache(cache, kind, s, t, label, entries)
                    if not saved.exists():  # else kept by an earlier run
                        made = scored_rows(kind, s, t, label, desc[s], desc[t], features, probes, entries)
                        saved.parent.mkdir(parents=True, exist_ok=True)
                        write_bytes_atomic(saved, json.dumps(made).encode())
                    rows += json.loads(saved.read_text())
            for method in ("spectral map", "fmap") if whole else ("spectral map",):
                if (s, t) in earlier[method]:
                    rows.append({"category": category, "source": s, "target": t, "method": f"{method} (axiomatic, committed)",
                                 **earlier[method][s, t], "seconds": None})
            print(f"{s} -> {t}: " + ", ".join(f"{r['method']} {r['pck10']:.2f}" for r in rows if r["source"] == s and r["target"] == t),
                  flush=True)
    summary = summary_of(rows)
    md = ["## ULRSSM's learned features on the keypoint benchmark\n\n",
          reporting.table(summary, digits={"pck5": 2, "pck10": 2, "mean error": 3}),
          "\n\n### Pairs\n\n", reporting.table(rows, digits={"pck5": 2, "pck10": 2, "mean error": 3, "seconds": 1}),
          "\n\n", reporting.machine_markdown(), "\n"]
    values = {"fmap_pairs_per_category": a.fmap_pairs,
              "overall": {r["method"]: r for r in summary if r["category"].startswith("ALL")}}
    reporting.write_report(a.out, "ulrssm", md, {"ulrssm_pairs": rows}, values=values, quick=a.quick, sep="",
                           stored=[reporting.Table("summary", summary), reporting.Table("pairs", rows)])


if __name__ == "__main__":
    main()
