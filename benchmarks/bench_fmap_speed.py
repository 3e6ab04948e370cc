"""Speed of the correspondence transfer (fmap) against nn, per target, from 5k to 80k faces.

Source: Blub (fish/blub.glb), prepared once like the workflow prepares a source. Targets: Blub
as bare geometry at 5k, 20k and 80k faces (`mesh_sets.at_face_count`: subdivided, then decimated),
bent, in its original frame, so the map has real work to do. Per size and method, in process,
each stage timed: normalize, simplify (to the preset's 10k faces), features (geometric, with the
Laplacian spectrum), learned features (fmap with the preset's `correspond.learned`, ULRSSM's checkpoint
for fish; the source's made beforehand), correspondence (fmap, and nn for its automatic alignment), colour
field and bake 512^2 with export. "fmap, axiomatic" is fmap with `correspond.learned: none`. `end to end` is their sum: a raw file in, a textured GLB out, as
`tritex transfer --method fmap` does it. `× calibration` is that sum over this run's calibration
(benchmarks/calibrate.py, measured first), so the figure carries to another machine; the learned-correspondence
issue's goal is a 20k-face target in at most 8× with the default method. tritex has no per-pair test-time
adaptation, so there is no "adaptation on" row.

Run: .venv/bin/python benchmarks/bench_fmap_speed.py [--quick] [--sizes 5000 20000 80000]
Time it on an idle machine: a second CPU-bound process slows every stage.
Writes results/bench/fmap_speed.md and fmap_speed.csv.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import benchenv  # noqa: E402
import caches  # noqa: E402
import measurement  # noqa: E402
import mesh_sets  # noqa: E402
import reporting  # noqa: E402
from tritex.transfer.methods import METHODS  # noqa: E402


def main(argv=None):
    p = benchenv.parser(__doc__, "fmap_speed")
    p.add_argument("--sizes", type=int, nargs="+", help="target face counts (default 5000 20000 80000)")
    a = p.parse_args(argv)
    benchenv.set_threads(a.threads)
    reporting.calibration()  # first, before any stage warms a cache

    from tritex.transfer.bake import export_glb
    from tritex.config.loading import resolve
    from tritex.eval.deform import bend, load_normalized
    from tritex.features import FeatureConfig, extract_to_file
    from tritex.features.store import read_features
    from tritex.geometry.mesh_io import load_mesh, save_glb
    from tritex.geometry.stages import normalize_file, simplify_file
    from tritex.config.settings import Bake
    from tritex.transfer.source_asset import SourceAsset
    from tritex.transfer.align import aligned_target, in_source_frame
    from tritex.transfer.bake import bake
    from tritex.transfer.apply import colour_field, prepare_raw
    from tritex.transfer.fmap_field import correspondence
    from tritex.geometry.stages import read_frame
    from tritex.config.settings import learned_checkpoint
    from tritex.features.learned import learned_file, read_learned

    sizes = a.sizes or ([2000, 5000] if a.quick else [5000, 20000, 80000])
    out = Path(a.out)
    resolved = resolve({"preset": "cpu"})
    fcfg = FeatureConfig(backends=resolved["features"]["backend"])
    budget = resolved["simplify"]["faces"]
    key = caches.cache_key({"faces": budget, "features": repr(fcfg)}, ["tritex.transfer.apply", "tritex.eval.deform", "benchmarks/mesh_sets.py"])
    work = out / "work" / "fmap_speed" / key
    work.mkdir(parents=True, exist_ok=True)
    settings = Bake(**resolved["bake"])
    source_files = prepare_raw(mesh_sets.mesh_file("fish/blub.glb"), work, budget, fcfg) if not (work / "features.h5").exists() \
        else (work / "normalized.glb", work / "features.h5", work / "frame.json")
    source = SourceAsset.load(source_files[0], source_files[1])
    checkpoint = learned_checkpoint(resolved["correspond"]["learned"], "fish")
    source_learned = caches.learned_beside(source_files[1], checkpoint)  # work/learned_{checkpoint}.h5
    bent = bend(load_normalized(mesh_sets.mesh_file("fish/blub.glb")))
    rows = []
    for faces in sizes:
        raw = work / f"target_{faces}.glb"
        if not raw.exists():
            save_glb(mesh_sets.at_face_count(bent, faces), raw)
        for label in ("fmap", "fmap, axiomatic", "nn"):
            method = label.split(",")[0]
            uses_learned = checkpoint is not None and label == "fmap"
            d = work / f"{label.replace(', ', '_')}_{faces}"
            d.mkdir(exist_ok=True)
            stages = measurement.Stages()
            with stages("normalize"):
                normalize_file(raw, d / "n.glb", d / "n.json")
            with stages("simplify"):
                simplified = simplify_file(d / "n.glb", d / "s.glb", budget)
            with stages("features + spectrum"):
                extract_to_file(simplified, fcfg, d / "f.h5")
            learned = None
            if uses_learned:
                with stages("learned features"):
                    rows_t = learned_file(d / "f.h5", d / "l.h5", checkpoint)
                learned = (read_learned(source_learned, len(source.features.spectral.vertices))[0], rows_t)
            with stages("correspondence"):
                target = read_features(d / "f.h5")
                dense = correspondence(source.features, target, learned=learned)
            transform = None
            if METHODS[method].aligns:
                with stages("align (features again)"):
                    target, transform = aligned_target(target, dense, fcfg)
            with stages("field + bake + export"):
                mesh = load_mesh(d / "n.glb")
                field = in_source_frame(colour_field(None, target, method, "none", source, dense), transform)
                export_glb(bake(mesh, field, settings), d / "out.glb", read_frame(d / "n.json"))
            total = sum(r["seconds"] for r in stages.rows)
            row = {"faces": len(load_mesh(raw).faces), "method": label,
                   **{r["stage"]: r["seconds"] for r in stages.rows}, "end to end s": total,
                   "× calibration": reporting.times_calibration(total),
                   "peak_rss_mb": max(r["peak_rss_mb"] for r in stages.rows)}
            rows.append(row)
            print(f"{faces} faces {label}: {total:.2f} s", flush=True)
    columns = ["faces", "method", "normalize", "simplify", "features + spectrum", "learned features", "correspondence", "align (features again)",
               "field + bake + export", "end to end s", "× calibration", "peak_rss_mb"]
    for r in rows:
        r.setdefault("align (features again)", 0.0)
        r.setdefault("learned features", 0.0)
    digits = {c: 2 for c in columns[2:-1]} | {"× calibration": 1, "peak_rss_mb": 0}
    markdown = [
        "# fmap and nn speed per target",
        "Source Blub, prepared beforehand; targets: bent Blub at each face count; seconds per stage, in process.",
        reporting.Table("stages", rows, columns, digits),
        "## Machine\n\n" + reporting.machine_markdown(),
    ]
    reporting.write_report(out, "fmap_speed", markdown, {"": reporting.fmt_rows(rows, digits)}, quick=a.quick, sep="\n\n")


if __name__ == "__main__":
    main()
