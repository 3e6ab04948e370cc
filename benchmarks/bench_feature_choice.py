"""Which feature backends carry best across shapes? Nearest-neighbour correspondence on deformed real meshes.

For each textured source and each semantics-keeping deformation (`tritex.eval.deform`), features of
the source and of the bare deformed copy are reduced by a PCA fitted on the source, and every
target vertex is matched to its nearest source vertex in feature space. The deformed copy keeps
the vertex order, so the true match is known. Reported per backend combination:
- corr_err: mean distance between the matched and the true source vertex (normalized frame,
  longest side 1);
- psnr: PSNR of the colours the match carries against the ground-truth vertex colours.

    .venv/bin/python benchmarks/bench_feature_choice.py [--meshes ...]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tritex.eval.deform import DEFORMATIONS, deformation_params, load_normalized, renormalize  # noqa: E402
from tritex.features import FeatureConfig, extract_features  # noqa: E402
from tritex.features.pca import fit_pca  # noqa: E402
from tritex.render.images import albedo  # noqa: E402
import reporting  # noqa: E402  (benchmarks/reporting.py, beside this script)

MESHES = REPO / "resources" / "meshes"
SOURCES = {
    "fish3": "fish/quaternius_fish3.glb",
    "cow": "quadrupeds/quaternius_cow.glb",
    "spot": "quadrupeds/spot_cow.glb",
    "blub": "fish/blub.glb",
    "fox": "quadrupeds/khronos_fox.glb",
}
COMBOS = (("geometric",), ("multiview",), ("geometric", "multiview"))
DEFORMS = ("aniso", "warp", "bend")


def vertex_colors(mesh) -> np.ndarray:
    """Albedo at each vertex, through a face that uses it."""
    face_of = np.empty(len(mesh.vertices), np.int64)
    corner = np.empty(len(mesh.vertices), np.int64)
    for k in range(3):
        face_of[mesh.faces[:, k]] = np.arange(len(mesh.faces))
        corner[mesh.faces[:, k]] = k
    bary = np.eye(3)[corner]
    return albedo(mesh, face_of, bary)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--meshes", nargs="+", default=list(SOURCES), choices=sorted(SOURCES))
    parser.add_argument("--dims", type=int, default=16)
    args = parser.parse_args(argv)
    rows = []
    for name in args.meshes:
        source = load_normalized(MESHES / SOURCES[name])
        colors = vertex_colors(source)
        targets = {d: renormalize(DEFORMATIONS[d](source, **{k: v for k, v in deformation_params(d).items()})) for d in DEFORMS}
        for combo in COMBOS:
            cfg = FeatureConfig(backends=list(combo))
            t0 = time.time()
            f_src = extract_features(source, cfg)
            pca = fit_pca([f_src], args.dims)
            tree = cKDTree(pca.apply(f_src))
            for d, target in targets.items():
                f_tgt = pca.apply(extract_features(target, cfg))
                match = tree.query(f_tgt)[1]
                err = np.linalg.norm(source.vertices[match] - source.vertices, axis=1).mean()
                mse = float(np.mean((colors[match] - colors) ** 2))
                rows.append({"mesh": name, "backend": "+".join(combo), "deformation": d, "corr_err": float(err),
                             "psnr": 10 * np.log10(1 / max(mse, 1e-10))})
            print(f"{name} {'+'.join(combo)}: {time.time() - t0:.1f} s", flush=True)
    summary = []
    for combo in COMBOS:
        sel = [r for r in rows if r["backend"] == "+".join(combo)]
        summary.append({"backend": "+".join(combo), "mean corr_err": float(np.mean([r["corr_err"] for r in sel])),
                        "mean psnr": float(np.mean([r["psnr"] for r in sel])), "cases": len(sel)})
    reporting.print_report("feature_choice", [reporting.Table("pairs", rows), reporting.Table("summary", summary)])


if __name__ == "__main__":
    main()
