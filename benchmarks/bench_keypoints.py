"""Cross-instance maps, measured: where each target keypoint comes from, for every method and every pair.

Every mesh of resources/meshes is prepared in its canonical frame as the workflow prepares an asset
(normalize with its rotation from resources/meshes/keypoints.yaml, simplify, geometric features with
the spectrum). For every ordered pair of meshes of one category (every mesh is textured or coloured,
so both directions count), the source is position-coded (`tritex.eval.probe`: linear RGB = its normalized
coordinates) and transferred by each method to the target; the colour at each target keypoint decodes
to a source point, scored against the source's keypoint of the same name.
Methods:
  fmap           the dense correspondence (`tritex transfer --method fmap`), the preset's default, with the
                 descriptor of the cpu preset's `correspond.learned` (ULRSSM's checkpoint for the category's kind;
                 each mesh's learned features made once, as the workflow's learned stage makes them), or --learned
  spectral map   the map's first step alone (the functional map's precise images, before the
                 registration, the starts and the pieces): what fmap was before the cross-instance issue
  nn             nearest source sample in feature space (`--method nn`), in the canonical frame both meshes
                 are prepared in (`--align none`): the automatic alignment re-extracts the target's
                 features, 60-140 s a pair here, so it is the optional method "nn aligned"
  nearest point  each target point takes the source surface point nearest to it in the canonical frame
  fmap via the category  fmap through one intermediate mesh m (t -> m -> s) where both of its maps fit
                 better than the direct one by the registration's residual, else the direct map; the
                 best intermediate by the keypoints themselves (an oracle) is recorded beside it
Scores per pair: PCK at 5 % and 10 % of the longest side, mean keypoint error, swaps (a keypoint decoded
more than 30 % of the longest side from its partner); means over the pairs of a category, then over the
categories. The colour fields are evaluated at the keypoints directly (what a bake samples, without the
texture's 8-bit quantisation; `tests/test_probe.py` decodes a baked GLB too).
Parts, measured densely: SAMPLES area-weighted points of each target decode the same way, and a pair's
part score is the share of them whose source point lies on the source's part of the same name as the
target part they lie on (resources/meshes/parts.yaml, `tritex.eval.parts`), per part and over the target;
means and the worst pair per category and over every pair. And PCK@10 % by keypoint class
(KEYPOINT_CLASSES: tail tip, ear or horn, fin, hand, foot, nose or beak, wing tip, head top), over every
pair's keypoints of that class, for every method. The maps through the category carry the target's
samples through their intermediate mesh as they carry its keypoints.

Run: .venv/bin/python benchmarks/bench_keypoints.py [--categories fish ...] [--methods fmap nn "nearest point"]
Writes results/bench/keypoints.md, keypoints_pairs.csv, keypoints_parts.csv (every pair, method and part)
and benchmarks/results/keypoints.json; a run of some --categories writes keypoints_<categories>.*, its results
file under the output folder's results/ as --quick does, so it replaces no full run's figures. Prepared meshes, and each pair's map and decoded points, are cached
under the work folder, keyed by a hash of the code that makes them (read once a run).
"""

from __future__ import annotations

import functools
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import benchenv  # noqa: E402
import caches  # noqa: E402
import reporting  # noqa: E402
from tritex.runtime.atomic import write_bytes_atomic  # noqa: E402

METHODS = ("fmap", "spectral map", "nn", "nearest point", "nn aligned")
DEFAULT_METHODS = METHODS[:4]
GOALS = {"pck10": 0.9}
SAMPLES = 4000  # area-weighted points of each target whose decoded source points the part scores count
PARTS_FILE = benchenv.MESHES / "parts.yaml"
# Each keypoint's class for the table by class: the first word of its name.
KEYPOINT_CLASSES = {"tail": "tail tip", "ear": "ear or horn", "fin": "fin", "dorsal": "fin", "ventral": "fin", "hand": "hand",
                    "foot": "foot", "nose": "nose or beak", "beak": "nose or beak", "wing": "wing tip", "head": "head top"}
PAIR_MODULES = caches.PREPARE_MODULES + ["tritex.transfer.apply", "tritex.transfer.correspond", "tritex.transfer.register", "tritex.transfer.pieces",
                                         "tritex.eval.probe", "tritex.features.learned", "tritex.features.ulrssm"]


def load_collection() -> dict[str, dict]:
    import yaml

    return yaml.safe_load((benchenv.MESHES / "keypoints.yaml").read_text())


def prepare(name: str, entry: dict, work: Path, faces: int, fcfg) -> tuple[Path, Path, Path]:
    """normalize (canonical rotation), simplify and features of one mesh: (normalized GLB, features, frame JSON)."""
    from tritex.features import extract_to_file
    from tritex.geometry.stages import normalize_file, simplify_file

    folder = work / name / caches.cache_key({"file": entry["file"], "rotate_y": entry["rotate_y"], "faces": faces,
                                             "features": repr(fcfg)}, caches.PREPARE_MODULES)
    done = (folder / "n.glb", folder / "f.h5", folder / "n.json")
    if not all(p.exists() for p in done):
        folder.mkdir(parents=True, exist_ok=True)
        normalize_file(benchenv.MESHES / entry["file"], done[0], done[2], (0.0, float(entry["rotate_y"]), 0.0))
        extract_to_file(simplify_file(done[0], folder / "s.glb", faces), fcfg, done[1], name)
    return done


def decoded_keypoints(method: str, source, target_features, dense, keypoints: dict) -> dict:
    """Each target keypoint's decoded source point under `method` (the source is position-coded)."""
    import numpy as np

    names = sorted(keypoints)
    return dict(zip(names, decoded_points(method, source, target_features, dense, np.array([keypoints[n] for n in names], np.float64))))


def decoded_points(method: str, source, target_features, dense, points):
    """The source point each of the target's `points` (its normalized frame) decodes to under `method`."""
    import numpy as np

    from tritex.features.spectral import locate
    from tritex.eval.probe import decoded
    from tritex.transfer.apply import target_field

    if method == "spectral map":  # step 1 of the map alone: the functional map's precise images, no registration
        target = target_features.spectral
        face, bary = locate(target.vertices, target.faces, points)
        found = np.einsum("nk,nkd->nd", bary, dense.spectral_points[target.faces[face]])
    elif method == "nearest point":
        face, bary = locate(source.mesh.vertices, source.mesh.faces, points)
        found = np.einsum("nk,nkd->nd", bary, source.mesh.vertices[source.mesh.faces[face]])
    else:
        align = "auto" if method == "nn aligned" else "none"
        found = decoded(target_field(None, target_features, method.split()[0], "none", source, align, dense)(points))
    return found


def main(argv=None):
    p = benchenv.parser(__doc__, "keypoints")
    p.add_argument("--categories", nargs="+", help="only these categories (default: all)")
    p.add_argument("--methods", nargs="+", default=list(DEFAULT_METHODS), choices=METHODS)
    p.add_argument("--learned", help="correspond.learned for the maps (auto, none, or a checkpoint; default: the cpu preset's)")
    a = p.parse_args(argv)
    benchenv.set_threads(a.threads)

    from tritex.config.loading import resolve
    from tritex.features import FeatureConfig
    from tritex.features.store import read_features
    from tritex.geometry.mesh_io import load_mesh
    from tritex.eval.probe import position_coded
    from tritex.transfer.source_asset import SourceAsset

    from tritex.config.settings import learned_checkpoint

    resolved = resolve({"preset": "cpu"})
    fcfg = FeatureConfig(backends=resolved["features"]["backend"])
    setting = a.learned or resolved["correspond"]["learned"]
    work = Path(a.out) / "work" / "keypoints"
    entries = {n: e for n, e in load_collection().items() if not a.categories or e["category"] in a.categories}
    if a.quick:
        first = {}
        for n, e in sorted(entries.items()):
            first.setdefault(e["category"], []).append(n)
        entries = {n: entries[n] for names in first.values() for n in names[:2]}
    prepared = {n: prepare(n, e, work, resolved["simplify"]["faces"], fcfg) for n, e in sorted(entries.items())}
    probes = {n: SourceAsset(position_coded(load_mesh(files[0])), read_features(files[1]), str(files[1]))
              for n, files in prepared.items()}
    checkpoints = {n: learned_checkpoint(setting, e["category"]) for n, e in entries.items()}
    learned = {n: learned_rows(prepared[n][1], checkpoints[n]) for n in sorted(entries)}

    rows, seconds, found, residual, folders = [], {m: 0.0 for m in ("map", *a.methods)}, {}, {}, {}
    for s in sorted(entries):
        for t in sorted(entries):
            if s == t or entries[s]["category"] != entries[t]["category"]:
                continue
            cached = pair_folder(work, s, t, entries, checkpoints[s])
            complete = all((cached / f).exists() for f in ("rows.json", "map.h5", "samples.npz"))
            pair = json.loads((cached / "rows.json").read_text()) if complete else None
            missing = [m for m in a.methods if pair is None or m not in {r["method"] for r in pair["rows"]}]
            if missing:  # a new pair, or one cached by a run of other methods: its map is reused
                pair = score_pair(s, t, entries, probes, missing, cached, pair, (learned[s], learned[t]) if checkpoints[s] else None)
            pair = dict(pair, rows=[r for m in a.methods for r in pair["rows"] if r["method"] == m])
            folders[s, t] = cached
            rows += [{**r, "via": r.get("via", "")} for r in pair["rows"]]
            for key in seconds:  # the map's time where a run of other methods made it
                seconds[key] += pair["seconds"].get(key, 0.0)
            found[s, t], residual[s, t] = pair["found"], pair["rows"][0]["residual"]

    routed, oracle = composed_rows(entries, probes, folders, found, residual, a.methods, lambda s, t: rows_of(rows, s, t))
    rows += routed
    methods = [*a.methods, *([COMPOSED] if routed else [])]
    per_part = add_part_scores(rows, entries, probes, folders)
    summary, parts, shares, classes = summarise(rows, methods), summarise_parts(rows, methods), part_shares(per_part, methods), by_class(rows, methods)
    shown = [{k: v for k, v in r.items() if k != "errors"} for r in rows]
    # the report rounds; the results file keeps the tables at four significant digits
    md = ["## Cross-instance keypoints\n\n", reporting.table(summary, digits={"pck5": 2, "pck10": 2, "mean error": 3}),
          "\n\n### Parts: the share of each target on the source's part of the same name\n\n",
          reporting.table(parts, digits={"mean": 3, "min pair": 3}), "\n\n### Per part\n\n", reporting.table(shares, digits=dict.fromkeys(methods, 3)),
          "\n\n### PCK@10 % by keypoint class\n\n", reporting.table(classes, digits=dict.fromkeys(methods, 2)),
          "\n\n### Pairs\n\n", reporting.table(shown, digits={"pck5": 2, "pck10": 2, "mean error": 3, "torn": 3, "residual": 4, "parts": 3}),
          "\n\n", reporting.machine_markdown(), "\n"]
    values = {"descriptor": {c: checkpoints[n] or "axiomatic" for n, c in ((n, e["category"]) for n, e in entries.items())},
              "oracle_path_pck10": oracle, "seconds": seconds, "pairs": len(rows) // max(len(methods), 1), "samples": SAMPLES,
              "overall": {r["method"]: r for r in summary if r["category"] == "ALL (mean of categories)"},
              "parts": {r["method"]: {"mean": r["mean"], "min pair": r["min pair"]} for r in parts if r["category"].startswith("ALL")}}
    name = "keypoints" if not a.categories else "keypoints_" + "_".join(sorted(set(a.categories)))
    reporting.write_report(a.out, name, md, {"pairs": shown, "parts": per_part}, values=values, quick=a.quick or bool(a.categories), sep="",
                           stored=[reporting.Table("summary", summary), reporting.Table("parts", parts), reporting.Table("part_shares", shares),
                                   reporting.Table("classes", classes), reporting.Table("pairs", shown)])


def learned_rows(features_path: Path, checkpoint: str | None):
    """The learned features at a prepared mesh's spectral vertices (`caches.learned_beside`), or None."""
    from tritex.features.learned import read_learned
    from tritex.features.store import read_features

    path = caches.learned_beside(features_path, checkpoint)
    return None if path is None else read_learned(path, len(read_features(features_path).spectral.vertices))[0]


def pair_folder(work: Path, s: str, t: str, entries: dict, checkpoint: str | None = None) -> Path:
    """Where one pair's map, rows and decoded samples are cached, keyed by the code that makes them (read once a
    run: code edited while it runs does not move the pairs it has written) and the map's descriptor (`checkpoint`,
    None for the axiomatic one). Every method's rows share the folder: a run of more methods adds theirs."""
    settings = {"source": s, "target": t, "samples": SAMPLES, "entries": [entries[s], entries[t]], "code": _pair_code()}
    if checkpoint is not None:
        settings["learned"] = checkpoint
    return work / "pairs" / caches.cache_key(settings, [])


@functools.lru_cache(maxsize=1)
def _pair_code() -> str:
    return caches.cache_key({}, PAIR_MODULES)


def _npz_key(method: str) -> str:
    return method.replace(" ", "_")


def score_pair(s: str, t: str, entries: dict, probes: dict, methods, cached: Path, earlier: dict | None, learned=None) -> dict:
    """One pair's map (saved as map.h5 beside its rows, for the maps through the category), the scores of
    `methods`, fmap's decoded keypoints, and the source points the target's SAMPLES area-weighted points decode
    to under each method (samples.npz, for the part scores). `earlier`: the pair as a run of other methods
    cached it, whose map, rows and samples are kept and added to. `learned`: the source's and the target's learned
    rows, the map's descriptor (None: the axiomatic one)."""
    import contextlib
    import io

    import numpy as np

    from tritex.eval.parts import area_samples
    from tritex.eval.probe import keypoint_scores
    from tritex.transfer.correspond import write_map
    from tritex.transfer.fmap_field import correspondence, load_dense_map

    pair_rows, pair_seconds = [], {}
    samples, sample_faces = area_samples(probes[t].mesh.vertices, probes[t].mesh.faces, SAMPLES)
    decoded_samples = {"faces": sample_faces}
    names = sorted(entries[t]["keypoints"])
    keypoints = np.array([entries[t]["keypoints"][n] for n in names], np.float64)
    start = time.perf_counter()
    if earlier is None:
        with contextlib.redirect_stderr(io.StringIO()):  # each fallback's warning; the scores say enough
            dense = correspondence(probes[s].features, probes[t].features, probes[s].path, probes[t].path, learned=learned)
        pair_seconds["map"] = time.perf_counter() - start
    else:
        dense = load_dense_map(cached / "map.h5", probes[s], probes[t].features)
        with np.load(cached / "samples.npz") as z:
            decoded_samples = dict(z)
        if not np.array_equal(decoded_samples["faces"], sample_faces):
            raise ValueError(f"{cached / 'samples.npz'}: its samples are not this target's; delete the folder")
    decoded_fmap = None
    for method in methods:
        start = time.perf_counter()
        with contextlib.redirect_stderr(io.StringIO()):  # the keypoints and the samples through one field
            both = decoded_points(method, probes[s], probes[t].features, dense, np.concatenate([keypoints, samples]))
        pair_seconds[method] = time.perf_counter() - start
        points, decoded_samples[_npz_key(method)] = dict(zip(names, both[:len(names)])), both[len(names):]
        decoded_fmap = points if method == "fmap" else decoded_fmap
        score = keypoint_scores(points, entries[s]["keypoints"])
        pair_rows.append(score_row(entries[s]["category"], s, t, method, score, dense.start, dense.torn, dense.residual))
        print(f"{s} -> {t} {method}: pck10 {score['pck10']:.2f}, error {score['mean_error']:.3f}, "
              f"swaps {' '.join(score['swaps']) or '-'}", flush=True)
    if decoded_fmap is None and earlier is None:  # fmap not among the methods: the maps through the category need its points
        with contextlib.redirect_stderr(io.StringIO()):
            decoded_fmap = decoded_keypoints("fmap", probes[s], probes[t].features, dense, entries[t]["keypoints"])
    found = earlier["found"] if decoded_fmap is None else {k: [float(x) for x in v] for k, v in decoded_fmap.items()}
    if earlier is not None:
        pair_rows = earlier["rows"] + pair_rows
        pair_seconds = {k: earlier["seconds"].get(k, 0.0) + pair_seconds.get(k, 0.0) for k in {*earlier["seconds"], *pair_seconds}}
    cached.mkdir(parents=True, exist_ok=True)
    if earlier is None:
        write_map(cached / "map.h5", dense)
    buffer = io.BytesIO()
    np.savez(buffer, **decoded_samples)
    write_bytes_atomic(cached / "samples.npz", buffer.getvalue())
    pair = {"rows": pair_rows, "seconds": pair_seconds, "found": found}
    write_bytes_atomic(cached / "rows.json", json.dumps(pair).encode())
    return pair


def score_row(category, s, t, method, score, start, torn, residual, via="") -> dict:
    """A pair's row; "parts" and "worst part" are filled in by `add_part_scores`, "errors" (each keypoint's) is not shown."""
    return {"category": category, "source": s, "target": t, "method": method, "keypoints": score["keypoints"],
            "pck5": score["pck5"], "pck10": score["pck10"], "mean error": score["mean_error"],
            "swaps": len(score["swaps"]), "swapped": " ".join(score["swaps"]), "start": start, "torn": torn, "residual": residual,
            "via": via, "parts": None, "worst part": "", "errors": score["errors"]}


def rows_of(rows: list[dict], s: str, t: str) -> dict:
    return {r["method"]: r for r in rows if r["source"] == s and r["target"] == t}


COMPOSED = "fmap via the category"


def composed_rows(entries: dict, probes: dict, folders: dict, found: dict, residual: dict, methods, pair_rows) -> list[dict]:
    """fmap through one intermediate mesh m of the category (t -> m -> s) where both maps' residuals are below
    the direct map's (the path of least distortion, a path's distortion its worse map's), the residual being
    the registration's own fit.

    The target's keypoints decoded on m (the m <- t map) are carried on by the s <- m map, and so are its
    samples for the part scores (a row's "decoded", taken by `add_part_scores`). Also printed: what the best
    intermediate by its keypoints would score (an oracle no user has)."""
    import contextlib
    import io

    import numpy as np

    from tritex.eval.probe import decoded, keypoint_scores
    from tritex.transfer.fmap_field import load_dense_map
    from tritex.transfer.apply import target_field

    if "fmap" not in methods:
        return [], None
    cache = {}
    pairs = sorted(found)

    def field(s, m):  # the s <- m map's colour field
        if (s, m) not in cache:
            dense = load_dense_map(folders[s, m] / "map.h5", probes[s], probes[m].features)
            cache[s, m] = target_field(None, probes[m].features, "fmap", "none", probes[s], "none", dense)
        return cache[s, m]

    def carried(s, m, t):  # t's keypoints through m onto s
        names = sorted(found[m, t])
        with contextlib.redirect_stderr(io.StringIO()):
            points = decoded(field(s, m)(np.array([found[m, t][n] for n in names], np.float64)))
        return dict(zip(names, points))

    def carried_samples(s, m, t):  # t's samples through m onto s
        with np.load(folders[m, t] / "samples.npz") as z:
            on_m = z[_npz_key("fmap")]
        with contextlib.redirect_stderr(io.StringIO()):
            return decoded(field(s, m)(on_m))

    out, oracle = [], []
    for s, t in pairs:
        direct = pair_rows(s, t)["fmap"]
        middles = [m for m in entries if m not in (s, t) and (m, t) in found and (s, m) in found]
        scored = {m: keypoint_scores(carried(s, m, t), entries[s]["keypoints"]) for m in middles}
        best = min(middles, key=lambda m: max(residual[m, t], residual[s, m]), default=None)
        if best is not None and max(residual[best, t], residual[s, best]) < residual[s, t]:
            row = score_row(direct["category"], s, t, COMPOSED, scored[best], direct["start"], direct["torn"],
                            max(residual[best, t], residual[s, best]), via=best)
            row["decoded"] = carried_samples(s, best, t)
        else:
            row = dict(direct, method=COMPOSED, via="")
        out.append(row)
        oracle.append(max([direct["pck10"], *(sc["pck10"] for sc in scored.values())]))
        print(f"{s} -> {t} {COMPOSED}: via {row['via'] or '-'}, pck10 {row['pck10']:.2f} (direct {direct['pck10']:.2f})", flush=True)
    if oracle:
        print(f"best path by its keypoints (an oracle): mean PCK@10 {np.mean(oracle):.3f} over {len(oracle)} pairs", flush=True)
    return out, (float(np.mean(oracle)) if oracle else None)


def summarise(rows: list[dict], methods) -> list[dict]:
    """Per category and method: pairs, mean PCK, mean error, pairs with a swap; then the mean over categories."""
    import numpy as np

    out = []
    categories = sorted({r["category"] for r in rows})
    for method in methods:
        per = []
        for c in categories:
            sel = [r for r in rows if r["category"] == c and r["method"] == method]
            per.append({"category": c, "method": method, "pairs": len(sel),
                        "pck5": float(np.mean([r["pck5"] for r in sel])), "pck10": float(np.mean([r["pck10"] for r in sel])),
                        "mean error": float(np.mean([r["mean error"] for r in sel])),
                        "pairs with a swap": sum(r["swaps"] > 0 for r in sel)})
        out += per
        out.append({"category": "ALL (mean of categories)", "method": method, "pairs": sum(r["pairs"] for r in per),
                    **{k: float(np.mean([r[k] for r in per])) for k in ("pck5", "pck10", "mean error")},
                    "pairs with a swap": sum(r["pairs with a swap"] for r in per)})
    return out


def add_part_scores(rows: list[dict], entries: dict, probes: dict, folders: dict) -> list[dict]:
    """Each pair and method's part score (`tritex.eval.parts.part_agreement` over the target's decoded samples;
    a map through the category's carried samples, its row's "decoded") into its row ("parts": the share on the
    matching part; "worst part"); returns one row per pair, method and part."""
    import numpy as np

    from tritex.eval.parts import mesh_labels, part_agreement, parts_at

    labels = {}
    for n in sorted({n for pair in folders for n in pair}):
        index, names = mesh_labels(PARTS_FILE, n, entries[n]["category"], probes[n].mesh.vertices, probes[n].mesh.faces)
        labels[n] = np.asarray(names)[index]
    out = []
    for r in rows:
        key = _npz_key("fmap" if r["method"] == COMPOSED else r["method"])  # a direct path is fmap's own map
        with np.load(folders[r["source"], r["target"]] / "samples.npz") as z:
            target_parts = labels[r["target"]][z["faces"]]
            decoded = r.pop("decoded") if "decoded" in r else z[key] if key in z else None
        if decoded is None:
            continue
        source = probes[r["source"]].mesh
        agreement = part_agreement(target_parts, parts_at(source.vertices, source.faces, labels[r["source"]], decoded))
        worst = min(agreement["parts"], key=agreement["parts"].get)
        r["parts"], r["worst part"] = agreement["share"], f"{worst} {agreement['parts'][worst]:.2f}"
        out += [{"category": r["category"], "source": r["source"], "target": r["target"], "method": r["method"], "part": part,
                 "share": share} for part, share in agreement["parts"].items()]
    return out


def summarise_parts(rows: list[dict], methods, floor: float = 0.8) -> list[dict]:
    """Per category and method: the mean over pairs of the share on the matching part, the worst pair, and the
    pairs under `floor`; then the same over every pair."""
    import numpy as np

    out = []
    categories = sorted({r["category"] for r in rows})
    for method in methods:
        for c in [*categories, None]:
            sel = [r for r in rows if r["method"] == method and r["parts"] is not None and c in (None, r["category"])]
            if not sel:
                continue
            worst = min(sel, key=lambda r: r["parts"])
            out.append({"category": c or "ALL (mean over pairs)", "method": method, "pairs": len(sel),
                        "mean": float(np.mean([r["parts"] for r in sel])), "min pair": worst["parts"],
                        "worst pair": f"{worst['source']} -> {worst['target']}", f"pairs under {floor}": sum(r["parts"] < floor for r in sel)})
    return out


def part_shares(per_part: list[dict], methods) -> list[dict]:
    """Per category and part: each method's mean share over the pairs of the part's targets landing on it."""
    import numpy as np

    keys = sorted({(r["category"], r["part"]) for r in per_part})
    return [{"category": c, "part": part, **{m: float(np.mean([r["share"] for r in per_part if r["method"] == m and
                                                              r["category"] == c and r["part"] == part] or [np.nan]))
                                            for m in methods}} for c, part in keys]


def by_class(rows: list[dict], methods) -> list[dict]:
    """PCK@10 % per keypoint class (`KEYPOINT_CLASSES`) and method, over every pair's keypoints of that class."""
    import numpy as np

    errors: dict[str, dict[str, list]] = {}
    for r in rows:
        for name, error in r["errors"].items():
            errors.setdefault(KEYPOINT_CLASSES[name.split("_")[0]], {}).setdefault(r["method"], []).append(error)
    order = list(dict.fromkeys(KEYPOINT_CLASSES.values()))
    return [{"class": c, "keypoints": len(errors[c][methods[0]]),
             **{m: float(np.mean(np.asarray(errors[c].get(m, [np.nan])) < 0.10)) for m in methods}} for c in order if c in errors]


if __name__ == "__main__":
    main()
