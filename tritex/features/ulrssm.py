"""Learned per-vertex features from ULRSSM's trained feature extractors (`ulrssm_weights`).

Why: a network trained for shape matching on thousands of deformed animals and humans gives per-vertex
descriptors that tell parts apart where the axiomatic ones (heat and wave kernels, curvature) are alike.
Each mesh is prepared as the checkpoint's training data was: refined by midpoint subdivision to at least
`MIN_VERTICES` (SMAL_r's meshes have 3,889, DT4D_r's about 5,000), centred on its mean vertex and scaled
to unit area (ULRSSM's preprocess.py), with DiffusionNet's operators on it (`ulrssm_operators`). The
`wks` checkpoints read 128 wave kernel signatures and do not depend on the mesh's frame; the `xyz` ones
(smal) read the positions in the training data's frame, `SMAL_FRAME` from tritex's canonical one.
Rows are unit length, as ULRSSM compares them.
"""

from __future__ import annotations

import numpy as np

from tritex.features.ulrssm_weights import CHECKPOINTS, vendored_extractor

MIN_VERTICES = 3000
MAX_REFINEMENTS = 3
# Rows: SMAL_r's axes in tritex's canonical frame (+Y up, facing +Z, +X its left); positions map by
# p @ SMAL_FRAME.T. SMAL_r is +Z up, facing +X, +Y its left: of the eight frames with Y or Z up, nn on the
# keypoint benchmark's quadrupeds scored PCK@10 0.61 in it, 0.56 facing -X, 0.44-0.47 in the other six
# (benchmarks/results/ulrssm_frames.json, `bench_ulrssm.py --frames`).
SMAL_FRAME = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def refined(vertices, faces, min_vertices: int = MIN_VERTICES):
    """Midpoint subdivision until `min_vertices`; the given vertices stay the first rows."""
    import trimesh

    v, f = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    for _ in range(MAX_REFINEMENTS):
        if len(v) >= min_vertices:
            break
        v, f = trimesh.remesh.subdivide(v, f)
    return np.asarray(v, np.float64), np.asarray(f, np.int64)


def unit_area(vertices, faces) -> np.ndarray:
    """Centred on the mean vertex and scaled to a surface area of 1."""
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    if not area > 0:
        raise ValueError("the mesh has no surface area")
    return (vertices - vertices.mean(axis=0)) / np.sqrt(area)


def wave_kernel_signatures(evals, evecs, mass, count: int = 128) -> np.ndarray:
    """ULRSSM's input to its wks checkpoints: `count` scaled WKS energies spread over the log spectrum,
    each channel normalised to unit L2 norm under the mass."""
    evals, evecs, mass = (np.asarray(a, np.float64) for a in (evals, evecs, mass))
    keep = evals > 1e-5
    logs = np.log(evals[keep])
    phi2 = evecs[:, keep] ** 2
    e_min, e_max = np.log(np.sort(np.abs(evals))[1]), logs.max()
    sigma = 7 * (e_max - e_min) / count
    energies = np.linspace(e_min + 2 * sigma, e_max - 2 * sigma, count)
    coefs = np.exp(-((energies[:, None] - logs[None, :]) ** 2) / (2 * sigma**2))  # (count, k)
    wks = (phi2 @ coefs.T) / coefs.sum(axis=1)[None, :]
    return wks / np.sqrt((mass[:, None] * wks**2).sum(axis=0))[None, :]


def learned_features(vertices, faces, checkpoint: str) -> np.ndarray:
    """(V, 256) float32 unit-length features of the mesh's vertices (canonical frame) from `checkpoint`."""
    import torch

    from tritex.features.ulrssm_operators import operators

    spec = CHECKPOINTS[checkpoint]
    n = len(vertices)
    v, f = refined(vertices, faces)
    v = unit_area(v, f)
    if spec.input == "xyz":
        v = v @ SMAL_FRAME.T
    ops = operators(v, f, spec.k_eig)
    if spec.input == "wks":
        inputs = wave_kernel_signatures(ops["evals"][0].numpy(), ops["evecs"][0].numpy(), ops["mass"][0].numpy(),
                                        spec.in_channels)
    else:
        inputs = v
    net = vendored_extractor(checkpoint)
    x = torch.as_tensor(np.asarray(inputs), dtype=torch.float32)[None]
    with torch.no_grad():
        out = net(torch.as_tensor(v, dtype=torch.float32)[None], None, x, **ops)[0, :n]
    return torch.nn.functional.normalize(out, dim=-1).numpy().astype(np.float32)
