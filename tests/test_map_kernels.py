"""The correspondence's hot loops, written for speed, give their plain definitions' answers exactly:
farthest-point sampling, nearest rows in a spectral embedding, the registration's tips and its closest
points on the source (through an AABB tree built once)."""

import numpy as np
import pytest
import trimesh


def _cloud(n=2000, seed=0):
    rng = np.random.default_rng(seed)
    grid = np.stack(np.meshgrid(*[np.linspace(-1, 1, 8)] * 3), axis=-1).reshape(-1, 3)  # ties: equal distances
    return np.concatenate([grid, rng.normal(size=(n, 3))])


def _farthest_by_norm(points, count):
    chosen = np.zeros(count, np.int64)
    dist = np.linalg.norm(points - points[0], axis=1)
    for i in range(1, count):
        chosen[i] = int(np.argmax(dist))
        dist = np.minimum(dist, np.linalg.norm(points - points[chosen[i]], axis=1))
    return chosen


def test_farthest_points_picks_what_the_norm_definition_picks():
    from tritex.transfer.correspond import farthest_points

    points = _cloud()
    assert np.array_equal(farthest_points(points, 700), _farthest_by_norm(points, 700))
    assert np.array_equal(farthest_points(points, 10_000), np.arange(len(points)))


@pytest.mark.parametrize("dims", [3, 40])
def test_nearest_rows_finds_the_exact_nearest_row_across_chunks(dims):
    from scipy.spatial import cKDTree

    from tritex.transfer.correspond import nearest_rows

    rng = np.random.default_rng(dims)
    query, reference = rng.normal(size=(1000, dims)), rng.normal(size=(900, dims))
    expected = cKDTree(reference).query(query)[1]
    assert np.array_equal(nearest_rows(query, reference, chunk=97), expected)
    assert np.array_equal(nearest_rows(query, reference), expected)


def _tips_one_by_one(vertices, faces, radius):
    import potpourri3d as pp3d
    from scipy.spatial import cKDTree

    centre = int(np.argmin(np.linalg.norm(vertices - vertices.mean(axis=0), axis=1)))
    distance = pp3d.MeshHeatMethodDistanceSolver(vertices, faces).compute_distance(centre)
    distance = np.where(np.isfinite(distance), distance, 0.0)
    tree = cKDTree(vertices)
    out = []
    for i in np.argsort(-distance):
        near = tree.query_ball_point(vertices[i], radius)
        if distance[i] >= distance[near].max() and distance[i] - distance[near].min() >= radius / 2:
            out.append(i)
    return np.asarray(out, np.int64)


def _cat():
    from conftest import shared_mesh
    from tritex.eval.deform import load_normalized

    mesh = load_normalized(shared_mesh("quadrupeds/quaternius_cat.glb"))
    welded = trimesh.Trimesh(mesh.vertices, mesh.faces).subdivide().subdivide()  # welded on load, ~13k faces
    return np.asarray(welded.vertices, np.float64), np.asarray(welded.faces, np.int64)


def test_tips_are_the_one_by_one_definition_s_tips_in_its_order():
    from tritex.transfer.register import RegisterSettings, tips

    vertices, faces = _cat()
    radius = RegisterSettings().tip_radius
    found = tips(vertices, faces, radius)
    assert len(found) >= 5  # four feet and a nose at least
    assert np.array_equal(found, _tips_one_by_one(vertices, faces, radius))


def test_closest_points_through_the_source_s_tree_are_libigl_s_exact_ones():
    import igl

    from tritex.features.geometric import vertex_normals
    from tritex.transfer.register import RegisterSettings, _closest, face_normals, source_surface

    vertices, faces = _cat()
    settings = RegisterSettings()
    source = source_surface(vertices, faces, settings)
    query, query_normals = 1.03 * vertices[::3] + 0.01, vertex_normals(vertices, faces)[::3]  # a little off the surface
    closest, distance, _ = _closest(query, query_normals, source, settings)
    dist2, face, exact = igl.point_mesh_squared_distance(query, vertices, faces)
    on_face = (face_normals(vertices, faces)[face] * query_normals).sum(axis=1) >= settings.normal_agreement
    assert 0.5 < on_face.mean() < 1.0  # most points take the exact closest point, some a sample instead
    assert np.array_equal(closest[on_face], exact[on_face])
    assert np.array_equal(distance[on_face], np.sqrt(dist2[on_face]))
    sample_rows = {tuple(p) for p in source.points}
    assert all(tuple(p) in sample_rows for p in closest[~on_face])
