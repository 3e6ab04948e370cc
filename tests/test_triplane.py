"""Triplane projection and the sampling convention, end to end on a real mesh."""

from pathlib import Path

import numpy as np
import pytest
import torch

from tritex.model import triplane as tp
from tritex.runtime.errors import MeshError
from tritex.geometry.mesh_io import load_mesh

SPOT = Path(__file__).resolve().parents[1] / "resources" / "meshes" / "quadrupeds" / "spot_cow.glb"


def rotation(ax, ay, az):
    cx, sx, cy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


@pytest.fixture(scope="module")
def spot():
    assert SPOT.exists(), f"test mesh missing from the checkout: {SPOT}"
    mesh = load_mesh(SPOT)
    v = mesh.vertices
    lo, hi = v.min(axis=0), v.max(axis=0)
    v = (v - (lo + hi) / 2) / (hi - lo).max()
    return v, mesh.faces, tp.PlaneCaster(v, mesh.faces)


def coordinate_features(v):
    """xyz plus a constant 1: the 1 channel sampled back is the bilinear coverage of hit pixels."""
    return np.concatenate([v, np.ones((len(v), 1))], axis=1).astype(np.float32)


def surface_points(v, f, n, seed):
    rng = np.random.default_rng(seed)
    tri = v[f]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    idx = rng.choice(len(f), n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    bary = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
    return np.einsum("nk,nkd->nd", bary, tri[idx])


def test_shapes_and_positional_encoding(spot):
    v, f, caster = spot
    feats = np.random.default_rng(0).random((len(v), 5)).astype(np.float32)
    out = tp.project(v, f, feats, 32, caster=caster)
    assert out.shape == (3, 2 * 5 + 16, 32, 32) and out.dtype == np.float32
    assert tp.project(v, f, feats, 24, pe_frequencies=0, caster=caster).shape == (3, 10, 24, 24)
    # PE channel 0 is sin(pi u) with u along the width, channel 2 sin(pi v) along the height.
    c = tp.pixel_centres(32)
    np.testing.assert_allclose(out[1, 10], np.broadcast_to(np.sin(np.pi * c)[None, :], (32, 32)), atol=1e-6)
    np.testing.assert_allclose(out[2, 12], np.broadcast_to(np.sin(np.pi * c)[:, None], (32, 32)), atol=1e-6)
    np.testing.assert_allclose(out[0, 10 + 4 * 3 + 1], np.cos(8 * np.pi * c)[None, :].repeat(32, 0), atol=1e-5)


def first_hits(v, f, plane, direction, n, seed):
    """First-hit points of rays through random (not pixel-centre) plane positions, by plain trimesh."""
    import trimesh

    rng = np.random.default_rng(seed)
    a0, a1 = tp.PLANE_AXES[plane]
    w = tp.ray_axis(plane)
    origins = np.zeros((n, 3))
    origins[:, a0] = rng.uniform(v[:, a0].min(), v[:, a0].max(), n)
    origins[:, a1] = rng.uniform(v[:, a1].min(), v[:, a1].max(), n)
    origins[:, w] = -2.0 if direction == 0 else 2.0
    dirs = np.zeros((n, 3))
    dirs[:, w] = 1.0 if direction == 0 else -1.0
    mesh = trimesh.Trimesh(v, f, process=False)
    loc, _, _ = mesh.ray.intersects_location(origins, dirs, multiple_hits=False)
    return loc


def test_coordinate_round_trip_through_project_and_sample(spot):
    """Projecting xyz and sampling back at surface points returns the point: the axis convention."""
    v, f, caster = spot
    R = 64
    pixel = 2 * tp.BOUND / R
    planes = torch.from_numpy(tp.project(v, f, coordinate_features(v), R, caster=caster))
    C = planes.shape[1]
    pts = surface_points(v, f, 4000, seed=1)
    s = tp.sample(planes, torch.from_numpy(pts)).numpy().reshape(len(pts), 3, C)
    for k, (a0, a1) in enumerate(tp.PLANE_AXES):
        w = tp.ray_axis(k)
        for direction in range(2):
            # In-plane coordinates come back whichever surface the ray met first.
            block = s[:, k, direction * 4 : direction * 4 + 4]
            inside = block[:, 3] > 0.999  # all four bilinear neighbours were hit
            assert inside.mean() > 0.5
            err = np.abs(block[inside][:, [a0, a1]] - pts[inside][:, [a0, a1]])
            assert err.max() < pixel, (k, direction, err.max())
            # All three coordinates come back at points that are the first hit in that direction.
            hits = first_hits(v, f, k, direction, 1500, seed=10 + 2 * k + direction)
            h = tp.sample(planes, torch.from_numpy(hits)).numpy().reshape(len(hits), 3, C)
            block = h[:, k, direction * 4 : direction * 4 + 4]
            inside = block[:, 3] > 0.999
            assert inside.mean() > 0.8
            err = np.abs(block[inside, :3] - hits[inside])
            assert np.median(err) < 0.1 * pixel, (k, direction, np.median(err))
            assert np.quantile(err[:, w], 0.9) < pixel, (k, direction, np.quantile(err[:, w], 0.9))
        # From the -w side the first hit has the smaller w, from the +w side the larger.
        both = (s[:, k, 3] > 0.999) & (s[:, k, 7] > 0.999)
        assert np.all(s[both, k, w] <= s[both, k, 4 + w] + 1e-4)


def test_two_directions_differ_and_empty_pixels_are_zero(spot):
    v, f, caster = spot
    R = 48
    feats = coordinate_features(v)
    out = tp.project(v, f, feats, R, caster=caster)
    for k in range(3):
        w = tp.ray_axis(k)
        hit_pos, hit_neg = out[k, 3] > 0.5, out[k, 7] > 0.5
        assert np.array_equal(hit_pos, hit_neg)
        assert 0.03 < hit_pos.mean() < 0.25  # the cow covers part of the [-1, 1]^2 plane
        depth = out[k, 4 + w][hit_pos] - out[k, w][hit_pos]
        assert depth.min() >= -1e-5 and depth.mean() > 0.1
        empty = ~hit_pos
        assert np.all(out[k, :8][:, empty] == 0)
        assert np.all(np.abs(out[k, 8:]).sum(axis=0) > 0)  # PE covers every pixel
    # A pixel outside the mesh's projected footprint is empty; one through the body is not.
    assert out[0, 3, 0, 0] == 0 and out[0, 3, R // 2, R // 2] == 1


def test_pixel_rows_follow_the_second_axis(spot):
    """The cow is taller (y) than wide (x): rows of the XY plane span y, columns span x."""
    v, f, caster = spot
    out = tp.project(v, f, coordinate_features(v), 64, caster=caster)
    c = tp.pixel_centres(64)
    hit = out[0, 3] > 0.5
    rows, cols = np.nonzero(hit)
    extent = v.max(axis=0) - v.min(axis=0)
    assert abs((c[rows].max() - c[rows].min()) - extent[1]) < 3 * (c[1] - c[0])
    assert abs((c[cols].max() - c[cols].min()) - extent[0]) < 3 * (c[1] - c[0])
    np.testing.assert_allclose(out[0, 1][hit], c[rows], atol=c[1] - c[0])


def test_transform_path_equals_projecting_the_transformed_mesh(spot):
    v, f, caster = spot
    t = np.eye(4)
    t[:3, :3] = 1.3 * rotation(0.2, -0.25, 0.15)
    t[:3, 3] = (0.08, -0.05, 0.1)
    feats = np.concatenate([v, np.random.default_rng(2).random((len(v), 3))], axis=1).astype(np.float32)
    fast = tp.project(v, f, feats, 64, caster=caster, transform=t)
    moved = v @ t[:3, :3].T + t[:3, 3]
    direct = tp.project(moved, f, feats, 64)
    diff = np.abs(fast - direct).max(axis=1)
    assert (diff < 1e-4).mean() > 0.995
    assert np.abs(fast - direct).mean() < 1e-4
    # and the transform did move the projection
    assert np.abs(fast - tp.project(v, f, feats, 64, caster=caster)).mean() > 1e-2


def test_trimesh_intersector_as_caster(spot):
    import trimesh
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    v, f, caster = spot
    feats = coordinate_features(v)
    other = RayMeshIntersector(trimesh.Trimesh(v, f, process=False))
    reference = tp.project(v, f, feats, 32, caster=caster)
    np.testing.assert_array_equal(tp.project(v, f, feats, 32, caster=other), reference)

    class IdOnly:
        """An intersector with only `intersects_id`, like trimesh's pure-python one."""

        def intersects_id(self, origins, directions, multiple_hits=True):
            return other.intersects_id(origins, directions, multiple_hits=multiple_hits)

    np.testing.assert_array_equal(tp.project(v, f, feats, 32, caster=IdOnly()), reference)


def test_bad_inputs(spot):
    v, f, caster = spot
    with pytest.raises(ValueError, match="features must be"):
        tp.project(v, f, np.zeros((len(v) - 1, 2)), 16, caster=caster)
    with pytest.raises(ValueError, match="singular"):
        tp.project(v, f, np.zeros((len(v), 2)), 16, caster=caster, transform=np.diag([1, 0, 1, 1.0]))
    with pytest.raises(ValueError, match="4x4"):
        tp.project(v, f, np.zeros((len(v), 2)), 16, caster=caster, transform=np.eye(3))
    with pytest.raises(ValueError, match="padding_mode"):
        tp.sample(torch.zeros(3, 2, 4, 4), torch.zeros(5, 3), padding_mode="reflection")


def test_sample_batched_matches_unbatched():
    g = torch.Generator().manual_seed(0)
    planes = torch.randn(2, 3, 5, 8, 8, generator=g)
    pts = torch.rand(7, 3, generator=g) * 2 - 1
    out = tp.sample(planes, pts)
    assert out.shape == (2, 7, 15)
    torch.testing.assert_close(out[1], tp.sample(planes[1], pts))
    # Points at a pixel centre read that pixel exactly: pixel (row 2, col 5) of plane XZ.
    c = tp.pixel_centres(8)
    p = torch.tensor([[c[5], 0.3, c[2]]])
    torch.testing.assert_close(tp.sample(planes[0], p)[0, 5:10], planes[0, 1, :, 2, 5])


def test_save_load_round_trip(tmp_path):
    arr = np.random.default_rng(3).random((3, 6, 8, 8)).astype(np.float32)
    path = tmp_path / "t.h5"
    tp.save_triplane(path, arr, {"resolution": 8, "pe_frequencies": 1, "source": "spot"})
    back, attrs = tp.load_triplane(path)
    np.testing.assert_array_equal(back, arr)
    assert attrs == {"resolution": 8, "pe_frequencies": 1, "source": "spot"}
    assert [p.name for p in tmp_path.iterdir()] == ["t.h5"]  # no temp file left behind
    with pytest.raises(ValueError, match="triplane must be"):
        tp.save_triplane(tmp_path / "bad.h5", arr[0])
    (tmp_path / "junk.h5").write_bytes(b"not hdf5")
    with pytest.raises(MeshError, match="junk.h5"):
        tp.load_triplane(tmp_path / "junk.h5")
