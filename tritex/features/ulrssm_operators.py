"""DiffusionNet's operators on one mesh, computed once: geomfum's cotangent Laplacian with its lumped mass,
the first k eigenpairs (ARPACK from a fixed start, so a mesh gets the same rows in any process, whatever
it solved before), the tangent frames and the gradient matrices (split into real and imaginary parts,
as DiffusionNet takes them). Shared by the ULRSSM backend and the category-trained network of
benchmarks/bench_learned_descriptor.py."""

from __future__ import annotations

import numpy as np


def operators(vertices, faces, k: int) -> dict:
    """The keyword arguments geomfum's `DiffusionNet.forward` takes besides the input, batched (1, ...)."""
    import torch
    from geomfum.shape import TriangleMesh

    from tritex.features.geometric import eigenpairs

    def sparse(m):
        m = m.tocoo()
        return torch.sparse_coo_tensor(np.vstack([m.row, m.col]), m.data.astype(np.float32), m.shape,
                                       check_invariants=False).coalesce()  # scipy's COO is valid; saying so stops torch's warning

    mesh = TriangleMesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64))
    laplacian, mass = mesh.laplacian.find()
    evals, evecs = eigenpairs(laplacian, mass, k)  # geomfum's own solver starts ARPACK at random
    grad = mesh.gradient.gradient_matrix
    f32 = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
    return {"frames": f32(mesh.vertex_tangent_frames)[None], "mass": f32(mass.diagonal())[None],
            "L": sparse(laplacian).unsqueeze(0), "evals": f32(evals)[None], "evecs": f32(evecs)[None],
            "gradX": sparse(grad.real).unsqueeze(0), "gradY": sparse(grad.imag).unsqueeze(0)}
