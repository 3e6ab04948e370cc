"""ULRSSM's vendored checkpoints: only intact files load, a pickle payload runs nothing, and the learned
features survive a re-tessellation (both checkpoints) and a turn (the WKS-input one)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from tritex.features.ulrssm import learned_features
from tritex.features.ulrssm_weights import CHECKPOINTS, WEIGHTS_DIR, load_extractor, read_checkpoint, sha256_of
from tritex.runtime.errors import CheckpointError

SPOT = Path(__file__).resolve().parents[1] / "resources" / "demo" / "quadrupeds" / "spot.glb"


def test_vendored_files_match_their_provenance():
    record = json.loads((WEIGHTS_DIR / "PROVENANCE.json").read_text())
    assert len(record["commit"]) == 40 and (WEIGHTS_DIR / "LICENSE").read_text().startswith("MIT License")
    for name, spec in CHECKPOINTS.items():
        assert record["files"][spec.file]["sha256"] == spec.sha256 == sha256_of(WEIGHTS_DIR / spec.file)


def test_each_checkpoint_loads_strictly():
    for name, spec in CHECKPOINTS.items():
        net = load_extractor(name)
        assert net.first_linear.in_features == spec.in_channels and net.last_linear.out_features == 256
        assert not net.training


def test_an_altered_checkpoint_is_refused(tmp_path):
    altered = tmp_path / "smal.pth"
    shutil.copy(WEIGHTS_DIR / "smal.pth", altered)
    data = bytearray(altered.read_bytes())
    data[len(data) // 2] ^= 0x01
    altered.write_bytes(bytes(data))
    with pytest.raises(CheckpointError) as err:
        load_extractor("smal", altered)
    message = str(err.value)
    assert "\n" not in message and str(altered) in message and "sha256" in message and "refused" in message


class _Payload:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def test_a_pickle_payload_runs_nothing(tmp_path):
    import torch

    marker = tmp_path / "ran"
    evil = tmp_path / "dt4d.pth"
    torch.save({"networks": {"feature_extractor": _Payload(marker)}}, evil)
    with pytest.raises(CheckpointError, match="sha256"):
        load_extractor("dt4d", evil)  # refused before it is unpickled
    with pytest.raises(CheckpointError) as err:
        read_checkpoint(evil)  # and unpickled on its own, weights_only refuses the call
    assert not marker.exists()
    assert str(evil) in str(err.value) and "refused" in str(err.value) and "\n" not in str(err.value)


@pytest.fixture(scope="module")
def spot():
    """Spot decimated to 3,000 faces (1,501 welded vertices) and a re-tessellated copy of it: every face split
    at sliding edge points, decimated to 4,000 faces (1,958 vertices)."""
    from tritex.eval.deform import subdivide_sliding
    from tritex.features.spectral import spectral_mesh
    from tritex.geometry.cleanup import simplify
    from tritex.geometry.mesh import Mesh
    from tritex.geometry.mesh_io import load_mesh

    m = simplify(load_mesh(SPOT), 3000)
    v, f, *_ = spectral_mesh(m.vertices, m.faces, 0)
    c = simplify(subdivide_sliding(Mesh(v.astype(np.float32), f.astype(np.int32))), 4000)
    cv, cf, *_ = spectral_mesh(c.vertices, c.faces, 0)
    return (v, f), (cv, cf)


@pytest.fixture(scope="module")
def learned(spot):
    """features(mesh, checkpoint) of "original", "copy" and "turned" (the original turned 90 degrees about X
    and 30 about Y), each computed once."""
    import functools

    from tritex.geometry.stages import rotation_matrix

    (v, f), copy = spot
    meshes = {"original": (v, f), "copy": copy, "turned": (v @ rotation_matrix((90.0, 30.0, 0.0))[:3, :3].T, f)}
    return functools.cache(lambda mesh, checkpoint: learned_features(*meshes[mesh], checkpoint))


# Measured (2026-12-22): the mean cosine of the copy's features and the original's interpolated at the copy's
# vertices is 0.984 for dt4d and 0.976 for smal; a random pairing of the vertices gives 0.275 and 0.139.
@pytest.mark.parametrize("checkpoint, threshold", [("dt4d", 0.95), ("smal", 0.94)])
def test_a_retessellated_copy_has_the_same_features(spot, learned, checkpoint, threshold):
    from tritex.features.spectral import locate

    (v, f), (cv, cf) = spot
    face, bary = locate(v, f, cv)
    at = np.einsum("nk,nkd->nd", bary, learned("original", checkpoint)[f[face]])
    at /= np.linalg.norm(at, axis=1, keepdims=True)
    copy = learned("copy", checkpoint)
    shuffled = at[np.random.default_rng(0).permutation(len(at))]
    assert (at * copy).sum(axis=1).mean() > threshold
    assert (shuffled * copy).sum(axis=1).mean() < 0.5


def test_the_wks_checkpoint_ignores_a_turn_and_smal_does_not(learned):
    """dt4d reads wave kernel signatures, intrinsic to the surface; smal reads positions. Measured (2026-12-22):
    mean cosine of the turned copy's features and the original's, vertex by vertex: dt4d 0.968, smal 0.741."""
    cosine = {c: float((learned("original", c) * learned("turned", c)).sum(axis=1).mean()) for c in ("dt4d", "smal")}
    assert cosine["dt4d"] > 0.93
    assert cosine["smal"] < 0.85
