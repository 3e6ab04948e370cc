"""Which weight-free L_app restores the detail MSE alone blurs away? Held-out views of real meshes.

Trains the cpu preset on each source with L_app = none (MSE alone), gradient, ssim (two weights) and gram, and
scores self-reconstruction on the 10 fixed evaluation views, which no training camera uses:
PSNR (higher is better) and sharpness = mean luminance gradient of the render over the ground
truth's (1 is as sharp as the truth). The default must be sharper than MSE alone at equal or
better PSNR.

    .venv/bin/python benchmarks/bench_appearance_loss.py [--meshes spot zebra] [--steps 1500]

About 5 x (training time) per mesh: ~30 minutes per mesh on 2 quiet cores at 1500 steps.
"""

from __future__ import annotations

import argparse
import io
import sys
import tempfile
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tritex.config.loading import resolve  # noqa: E402
from tritex.eval.evaluate import evaluate_field  # noqa: E402
from tritex.features import FeatureConfig, extract_features, feature_attrs  # noqa: E402
from tritex.features.store import read_features, write_features  # noqa: E402
from tritex.geometry.mesh_io import load_mesh  # noqa: E402
from tritex.config.settings import Augment  # noqa: E402
from tritex.geometry.stages import augment_file, normalize_file, simplify_file  # noqa: E402
from tritex.model.train import TrainConfig, train  # noqa: E402
from tritex.features import settings_json as feature_settings_json  # noqa: E402
from tritex.transfer.network_field import load_model, network_field  # noqa: E402
import reporting  # noqa: E402  (benchmarks/reporting.py, beside this script)

MESHES = REPO / "resources" / "meshes"
SOURCES = {
    "spot": ("quadrupeds/spot_cow.glb", (0, 180, 0)),
    "zebra": ("quadrupeds/quaternius_zebra.glb", (0, 0, 0)),
    "blub": ("fish/blub.glb", (0, 0, 0)),
    "fish3": ("fish/quaternius_fish3.glb", (0, 0, 0)),
}
LOSSES = {"none (MSE only)": ("none", 0.0), "gradient": ("gradient", 0.5), "ssim": ("ssim", 0.5),
          "ssim (the default)": ("ssim", 0.2), "gram": ("gram", 50.0)}


def prepare(work: Path, rel: str, rotation, resolved: dict):
    """The workflow's preprocessing for one source, in-process."""
    normalize_file(MESHES / rel, work / "n.glb", work / "n.json", rotation)
    simplify_file(work / "n.glb", work / "s.glb", resolved["simplify"]["faces"])
    fcfg = FeatureConfig()
    meshes = [work / "s.glb"]
    transforms = []
    aug = Augment(count=resolved["augment"]["count"])
    for k in range(aug.count):
        augment_file(work / "s.glb", work / f"a{k}.glb", work / f"a{k}.json", k, aug)
        meshes.append(work / f"a{k}.glb")
        transforms.append(work / f"a{k}.json")
    paths = []
    for i, glb in enumerate(meshes):
        m = load_mesh(glb)
        path = work / f"f{i}.h5"
        write_features(path, extract_features(m, fcfg), m.vertices, m.faces, feature_attrs(fcfg) | {"settings": feature_settings_json(fcfg)})
        paths.append(path)
    return paths, transforms


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--meshes", nargs="+", default=["spot", "zebra"], choices=sorted(SOURCES))
    parser.add_argument("--steps", type=int, default=None, help="override the cpu preset's steps")
    args = parser.parse_args(argv)
    torch.set_num_threads(2)
    resolved = resolve({"preset": "cpu"})
    rows = []
    for name in args.meshes:
        rel, rotation = SOURCES[name]
        with tempfile.TemporaryDirectory() as tmp:
            work = Path(tmp)
            paths, transforms = prepare(work, rel, rotation, resolved)
            gt = load_mesh(work / "n.glb")
            source_features = read_features(paths[0])
            for label, (loss, weight) in LOSSES.items():
                cfg = TrainConfig.from_sections(resolved)
                cfg.appearance_loss, cfg.appearance_weight = loss, weight
                if args.steps:
                    cfg.steps = args.steps
                out = work / f"{loss}.pt"
                train(work / "n.glb", paths, transforms, out, cfg, resolved["model"], log=io.StringIO())
                scores = evaluate_field(gt, network_field(load_model(out, "cpu"), source_features))
                rows.append({"mesh": name, "L_app": label, "weight": weight, "psnr": scores["psnr"],
                             "sharpness": scores["sharpness"], "ssim": scores["ssim"]})
                print(rows[-1], flush=True)
    reporting.print_report("appearance_loss", [reporting.Table("losses", rows, ["mesh", "L_app", "weight", "psnr", "sharpness", "ssim"])])


if __name__ == "__main__":
    main()
