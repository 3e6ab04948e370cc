"""Contact sheets of the three methods on the demo's cross-instance pairs (no ground truth exists).

Pairs: spot -> cow, pig, horse and blub -> clownfish, shark (resources/demo, spot turned 180
degrees as in config.yaml). Each source is prepared like the workflow prepares it; `network` is
a cpu-preset model trained for --steps steps on the source alone (no augmented variants, so it
is weaker than the workflow's), one per head of --heads (the colour head regresses colours, the
source-point head copies the source's texels), `nn` and `fmap` need no training. Per pair one PNG:
rows source, the network per head, nn, fmap (four turntable views each) and the correspondence
picture, in docs/cross_instance/.
The sheets are for eyes: whether parts land on the matching parts is judged by looking at them.

Run: .venv/bin/python benchmarks/bench_cross_instance.py [--steps 300] [--heads colour source_point] [--quick]
Writes docs/cross_instance/{source}_{target}.png and results/bench/cross_instance.md (timings).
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

PAIRS = {"spot": ["cow", "pig", "horse"], "blub": ["clownfish", "shark"]}
FILES = {"spot": "demo:quadrupeds/spot.glb", "cow": "demo:quadrupeds/cow.glb", "pig": "demo:quadrupeds/pig.glb",
         "horse": "demo:quadrupeds/horse.glb", "blub": "demo:fish/blub.glb", "clownfish": "demo:fish/clownfish.glb",
         "shark": "demo:fish/shark.glb"}
ROTATION = {"spot": (0.0, 180.0, 0.0)}


def main(argv=None):
    p = benchenv.parser(__doc__, "cross_instance")
    p.add_argument("--steps", type=int, default=300, help="training steps of the network (default 300)")
    p.add_argument("--heads", nargs="+", default=["colour", "source_point"], choices=["colour", "source_point"],
                   help="the network's heads, one model and one row each (default both)")
    p.add_argument("--sheets", default=str(benchenv.REPO / "docs" / "cross_instance"), help="output folder of the PNGs")
    a = p.parse_args(argv)
    benchenv.set_threads(a.threads)

    import io

    import numpy as np

    from tritex.config.loading import resolve
    from tritex.features import FeatureConfig, extract_to_file
    from tritex.geometry.mesh_io import load_mesh
    from tritex.geometry.stages import normalize_file, simplify_file
    from tritex.report.gallery import _label, _save_png, map_picture, turntable
    from tritex.model.train import TrainConfig, train
    from tritex.config.settings import Bake
    from tritex.transfer.source_asset import SourceAsset
    from tritex.transfer.network_field import load_model
    from tritex.transfer.apply import transfer_one

    steps = 20 if a.quick else a.steps
    work = Path(a.out) / "work" / "cross_instance"
    sheets = Path(a.sheets)
    resolved = resolve({"preset": "cpu"})
    fcfg = FeatureConfig(backends=resolved["features"]["backend"])
    settings = Bake(**resolved["bake"])
    size = 128 if a.quick else 192

    prepared_key = caches.cache_key({"faces": resolved["simplify"]["faces"], "features": repr(fcfg), "rotation": ROTATION},
                                    caches.PREPARE_MODULES)
    model_key = caches.cache_key({"steps": steps, "preset": "cpu", "prepared": prepared_key}, caches.TRAIN_MODULES)

    def prepare(name):
        d = work / name / prepared_key
        if not (d / "f.h5").exists():
            d.mkdir(parents=True, exist_ok=True)
            normalize_file(mesh_sets.mesh_file(FILES[name]), d / "n.glb", d / "n.json", ROTATION.get(name, (0.0, 0.0, 0.0)),
                           require_appearance=name in PAIRS)
            extract_to_file(simplify_file(d / "n.glb", d / "s.glb", resolved["simplify"]["faces"]), fcfg, d / "f.h5", name)
        return d / "n.glb", d / "f.h5", d / "n.json"

    timings = []
    for src_name, targets in PAIRS.items():
        src = prepare(src_name)
        source = SourceAsset.load(src[0], src[1])
        models = {}
        for head in a.heads:
            model_path = work / src_name / f"model_{head}_{steps}_{model_key}.pt"
            if not model_path.exists():
                cfg = TrainConfig.from_sections(resolved)
                cfg.steps, cfg.checkpoint_every = steps, steps
                (_, seconds) = measurement.timed(train, src[0], [src[1]], [], model_path, cfg, resolved["model"] | {"head": head},
                                            src[2], "cpu", log=io.StringIO())
                timings.append({"what": f"train {src_name} {head} head ({steps} steps)", "seconds": seconds})
            models[head] = load_model(model_path, "cpu")
        methods = [(f"network ({head.replace('_', ' ')} head)", "network", m) for head, m in models.items()]
        for tgt_name in targets:
            tgt = prepare(tgt_name)
            rows = [_label(turntable(load_mesh(src[0]), size), f"source {src_name}")]
            for label, method, m in (*methods, ("nn", "nn", None), ("fmap", "fmap", None)):
                out = work / "results" / f"{src_name}_{tgt_name}_{label.split(' ')[0]}{'_' + m.net.cfg.head if m else ''}.glb"
                (_, seconds) = measurement.timed(transfer_one, m, tgt[0], tgt[1], None, out, method, settings,
                                            resolved["transfer"]["palette"] if METHODS[method].snaps else "none", source, "auto",
                                            None, work / f"{src_name}_{tgt_name}.map.h5" if METHODS[method].needs_map else None)
                timings.append({"what": f"{src_name} -> {tgt_name} {label}", "seconds": seconds})
                rows.append(_label(turntable(load_mesh(out), size), label))
            picture = map_picture(src[0], tgt[0], src[1], tgt[1], work / f"{src_name}_{tgt_name}.map.h5",
                                  work / f"{src_name}_{tgt_name}_map.png", size)
            width = rows[0].shape[1]
            pad = np.full((picture.shape[0], max(width - picture.shape[1], 0), 3), 255, np.uint8)
            rows.append(np.concatenate([picture[:, :width], pad], axis=1))
            _save_png(np.concatenate(rows, axis=0), sheets / f"{src_name}_{tgt_name}.png")
            print(f"sheet {src_name} -> {tgt_name}", flush=True)
    markdown = ["# Cross-instance contact sheets", f"Network: {steps} steps on the source alone, heads {', '.join(a.heads)}.",
                reporting.Table("timings", timings, digits={"seconds": 1}), "## Machine\n\n" + reporting.machine_markdown()]
    reporting.write_report(a.out, "cross_instance", markdown, {"": reporting.fmt_rows(timings, {"seconds": 2})}, quick=a.quick,
                           sep="\n\n")


if __name__ == "__main__":
    main()
