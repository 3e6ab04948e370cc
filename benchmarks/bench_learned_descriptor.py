"""A learned descriptor per category, against the axiomatic one fmap fits its functional map from.

The TriTex idea of per-source training, moved to the category: a whole-dataset run has the category's
meshes to learn from. A DiffusionNet (geomfum's, Sharp et al. 2022) reads the axiomatic descriptor
channels of each mesh's spectral mesh (the features stage's intrinsic channels, standardized over the
category) and is trained unsupervised on random pairs of the category's meshes, with no pretrained
weights and no correspondences: the functional map solved from its descriptors (the regularized
least squares of Deep Shells / AttentiveFMaps / ULRSSM, with the resolvent Laplacian mask) should be
orthonormal, bijective and commute with the Laplacians. Training stops at --minutes.

Each same-category ordered pair is then mapped twice with the same code (`tritex.transfer.correspond.fit_map`):
from the axiomatic descriptors (what fmap does) and from the learned ones, and scored on the keypoints
of resources/meshes/keypoints.yaml as bench_keypoints.py scores them: the spectral map alone (where the
descriptor acts) and the whole fmap (after the starts, the registration and the pieces).

Run: .venv/bin/python benchmarks/bench_learned_descriptor.py --categories fish --minutes 8
Writes results/bench/learned_descriptor.md and benchmarks/results/learned_descriptor.json; the trained
network is cached under the work folder, keyed by the category's meshes, the settings and the code.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_keypoints  # noqa: E402
import benchenv  # noqa: E402
import caches  # noqa: E402
import reporting  # noqa: E402

SETTINGS = {"k_loss": 30, "k_diffusion": 64, "hidden": 64, "blocks": 4, "out": 128, "lr": 1e-3, "lap_weight": 1e-3,
            "mask_weight": 100.0, "seed": 0}
METHODS = ("spectral map", "fmap")


def category_inputs(features: dict):
    """Per mesh: the axiomatic descriptors at the spectral vertices, standardized with the category's statistics."""
    import numpy as np

    from tritex.transfer.correspond import descriptors

    raw = {n: descriptors(f.features, f.channels, f.spectral) for n, f in features.items()}
    stacked = np.concatenate(list(raw.values()))
    mean, scale = stacked.mean(axis=0), np.maximum(stacked.std(axis=0), 1e-9)
    return {n: ((d - mean) / scale).astype(np.float32) for n, d in raw.items()}


def operators(spectral, k: int) -> dict:
    """DiffusionNet's operators on one spectral mesh, computed once (`tritex.features.ulrssm_operators`)."""
    from tritex.features.ulrssm_operators import operators as diffusion_operators

    return diffusion_operators(spectral.vertices, spectral.faces, k)


def network(in_channels: int):
    from geomfum.wrap.diffusionnet import DiffusionNet

    return DiffusionNet(in_channels=in_channels, out_channels=SETTINGS["out"], hidden_channels=SETTINGS["hidden"],
                        n_block=SETTINGS["blocks"], k_eig=SETTINGS["k_diffusion"], dropout=False)


def describe(net, inputs, ops):
    """Unit-length descriptors per vertex (as ULRSSM's): the maps' losses cannot be met by shrinking them."""
    import torch

    out = net(torch.zeros(1, len(inputs), 3), None, torch.as_tensor(inputs)[None], **ops)[0]
    return torch.nn.functional.normalize(out, dim=-1)


def fmap_losses(da, db, basis_a, basis_b) -> dict:
    """Unsupervised functional-map losses of one pair's descriptors: orthonormality, bijectivity, Laplacian commutativity."""
    import torch

    def project(d, basis):
        phi, area, _ = basis
        return phi.T @ (area[:, None] * d)  # (k, d): the descriptors in the basis, orthonormal under the areas

    def solve(a, b, evals_a, evals_b):
        """C with C a ~ b, each row regularized by the resolvent mask (geomfum's ForwardFunctionalMap)."""
        scale = torch.maximum(evals_a.max(), evals_b.max())
        ga, gb = (evals_a / scale)[None, :], (evals_b / scale)[:, None]
        mask = (gb / (gb**2 + 1) - ga / (ga**2 + 1)) ** 2 + (1 / (gb**2 + 1) - 1 / (ga**2 + 1)) ** 2
        lhs = (a @ a.T)[None] + SETTINGS["mask_weight"] * torch.diag_embed(mask)  # (k_b, k_a, k_a)
        return torch.linalg.solve(lhs, (b @ a.T)[:, :, None])[:, :, 0]

    a, b = project(da, basis_a), project(db, basis_b)
    la, lb = basis_a[2], basis_b[2]
    c_ab, c_ba = solve(a, b, la, lb), solve(b, a, lb, la)
    eye = torch.eye(len(la))
    scale = torch.maximum(la.max(), lb.max())
    return {"orthonormality": ((c_ab.T @ c_ab - eye) ** 2).sum() + ((c_ba.T @ c_ba - eye) ** 2).sum(),
            "bijectivity": ((c_ab @ c_ba - eye) ** 2).sum() + ((c_ba @ c_ab - eye) ** 2).sum(),
            "laplacian": SETTINGS["lap_weight"] * (((c_ab * la[None] - lb[:, None] * c_ab) / scale) ** 2).sum()
                         + SETTINGS["lap_weight"] * (((c_ba * lb[None] - la[:, None] * c_ba) / scale) ** 2).sum()}


def train_category(names, inputs, features, ops, minutes: float, cache: Path, log) -> tuple[object, dict]:
    """The category's network, trained for `minutes` on random pairs (or read back from `cache`)."""
    import numpy as np
    import torch

    torch.manual_seed(SETTINGS["seed"])
    net = network(next(iter(inputs.values())).shape[1])
    if cache.exists():
        record = torch.load(cache, weights_only=True)  # this script's own cache: tensors, numbers and names only
        net.load_state_dict(record["state"])
        return net.eval(), record["stats"]
    k = SETTINGS["k_loss"]
    basis = {n: tuple(torch.as_tensor(np.asarray(x), dtype=torch.float32) for x in
                      (features[n].spectral.evecs[:, :k], features[n].spectral.areas, features[n].spectral.evals[:k]))
             for n in names}
    optimizer = torch.optim.Adam(net.parameters(), lr=SETTINGS["lr"])
    rng = np.random.default_rng(SETTINGS["seed"])
    history, step, start = [], 0, time.perf_counter()
    while time.perf_counter() - start < 60 * minutes:
        a, b = rng.choice(len(names), 2, replace=False)
        na, nb = names[a], names[b]
        losses = fmap_losses(describe(net, inputs[na], ops[na]), describe(net, inputs[nb], ops[nb]), basis[na], basis[nb])
        loss = sum(losses.values())
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        history.append(float(loss))
        step += 1
        if step % 50 == 0:
            print(f"  step {step}: loss {np.mean(history[-50:]):.4f} ({time.perf_counter() - start:.0f} s)", file=log, flush=True)
    stats = {"steps": step, "train_seconds": time.perf_counter() - start,
             "first_loss": float(np.mean(history[:20])), "last_loss": float(np.mean(history[-20:]))}
    cache.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"state": net.state_dict(), "stats": stats}, cache)
    return net.eval(), stats


def learned_descriptors(net, names, inputs, ops) -> dict:
    import torch

    with torch.no_grad():
        return {n: describe(net, inputs[n], ops[n]).double().numpy()
                for n in names}


def main(argv=None):
    p = benchenv.parser(__doc__, "learned_descriptor")
    p.add_argument("--categories", nargs="+", default=["fish"], help="categories of resources/meshes/keypoints.yaml")
    p.add_argument("--minutes", type=float, default=8.0, help="training time per category (the budget is 15)")
    a = p.parse_args(argv)
    benchenv.set_threads(a.threads)

    import contextlib
    import io

    from tritex.config.loading import resolve
    from tritex.transfer.correspond import MapSettings, descriptors, fit_map
    from tritex.features import FeatureConfig
    from tritex.features.store import read_features
    from tritex.geometry.mesh_io import load_mesh
    from tritex.eval.probe import keypoint_scores, position_coded
    from tritex.transfer.source_asset import SourceAsset

    resolved = resolve({"preset": "cpu"})
    fcfg = FeatureConfig(backends=resolved["features"]["backend"])
    work = Path(a.out) / "work" / "keypoints"  # the prepared meshes are bench_keypoints.py's own
    entries = {n: e for n, e in bench_keypoints.load_collection().items() if e["category"] in a.categories}
    minutes = 0.3 if a.quick else a.minutes
    rows, trained = [], {}
    for category in sorted({e["category"] for e in entries.values()}):
        names = sorted(n for n, e in entries.items() if e["category"] == category)
        if a.quick:
            names = names[:3]
        prepared = {n: bench_keypoints.prepare(n, entries[n], work, resolved["simplify"]["faces"], fcfg) for n in names}
        features = {n: read_features(files[1]) for n, files in prepared.items()}
        probes = {n: SourceAsset(position_coded(load_mesh(files[0])), features[n], str(files[1])) for n, files in prepared.items()}
        inputs = category_inputs(features)
        cache = Path(a.out) / "work" / "learned" / category / caches.cache_key(
            {"meshes": [entries[n] for n in names], "settings": SETTINGS, "minutes": minutes},
            caches.PREPARE_MODULES + ["tritex.transfer.correspond"]) / "net.pt"
        print(f"{category}: training on {len(names)} meshes for {minutes} min", flush=True)
        start = time.perf_counter()
        ops = {n: operators(features[n].spectral, SETTINGS["k_diffusion"]) for n in names}  # for training and for use
        operator_seconds = time.perf_counter() - start
        net, stats = train_category(names, inputs, features, ops, minutes, cache, sys.stdout)
        trained[category] = {**stats, "operator_seconds": operator_seconds, "meshes": len(names)}
        learned = learned_descriptors(net, names, inputs, ops)
        axiomatic = {n: descriptors(f.features, f.channels, f.spectral) for n, f in features.items()}
        for s in names:
            for t in names:
                if s == t:
                    continue
                for label, desc in (("axiomatic", axiomatic), ("learned", learned)):
                    with contextlib.redirect_stderr(io.StringIO()):
                        dense = fit_map(features[s].spectral, desc[s], features[t].spectral, desc[t],
                                        (features[s].vertices, features[s].faces), (features[t].vertices, features[t].faces),
                                        MapSettings())
                    for method in METHODS:
                        with contextlib.redirect_stderr(io.StringIO()):
                            points = bench_keypoints.decoded_keypoints(method, probes[s], features[t], dense, entries[t]["keypoints"])
                        score = keypoint_scores(points, entries[s]["keypoints"])
                        rows.append({"category": category, "source": s, "target": t, "method": f"{method} ({label})",
                                     "keypoints": score["keypoints"], "pck5": score["pck5"], "pck10": score["pck10"],
                                     "mean error": score["mean_error"], "swaps": len(score["swaps"]), "start": dense.start})
                    print(f"{s} -> {t} {label}: " + ", ".join(f"{r['method']} pck10 {r['pck10']:.2f}" for r in rows[-2:]), flush=True)
    methods = [f"{m} ({label})" for m in METHODS for label in ("axiomatic", "learned")]
    summary = bench_keypoints.summarise(rows, methods)
    training = [{"category": c, **{k: (round(v, 4) if isinstance(v, float) else v) for k, v in s.items()}} for c, s in trained.items()]
    # the report rounds; the results file keeps summary and pairs at four significant digits
    md = ["## A learned descriptor per category\n\n", reporting.table(summary, digits={"pck5": 2, "pck10": 2, "mean error": 3}),
          "\n\n### Training\n\n", reporting.Table("training", training),
          "\n\n### Pairs\n\n", reporting.table(rows, digits={"pck5": 2, "pck10": 2, "mean error": 3}),
          "\n\n", reporting.machine_markdown(), "\n"]
    values = {"settings": SETTINGS, "training": trained,
              "overall": {r["method"]: r for r in summary if r["category"] == "ALL (mean of categories)"}}
    reporting.write_report(a.out, "learned_descriptor", md, {"learned_descriptor_pairs": rows}, values=values, quick=a.quick,
                           sep="", stored=[reporting.Table("summary", summary), reporting.Table("pairs", rows)])
    print(json.dumps(trained))


if __name__ == "__main__":
    main()
