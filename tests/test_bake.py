"""Baking a colour field into a texture: texel placement, UV choice, gutters, GLB export."""

import json
import struct
from pathlib import Path

import numpy as np
import pytest
import trimesh

from tritex.transfer.bake import (
    ValidatorMissing,
    bake_texture,
    bake_vertex_colors,
    dilate,
    export_glb,
    own_uv_problem,
    rasterize_uv,
    validate_gltf,
)
from tritex.geometry.mesh_io import load_mesh
from tritex.geometry.mesh import Mesh
from tritex.render.images import sample_texture, srgb_to_linear

MESHES = Path(__file__).resolve().parents[1] / "resources" / "meshes"
Q = 1.0 / 255.0


def smooth_field(points):
    """A smooth colour field that never gets near black (so empty texels would stand out)."""
    p = np.asarray(points, np.float64)
    return (0.55 + 0.35 * np.sin(p * np.array([5.0, 7.0, 9.0]) + np.array([0.3, 1.1, 2.0]))).astype(np.float32)


def bilinear(image, uv):
    """Bilinear lookup with the renderer's convention: texel centres at ((i + 0.5) / W, 1 - (j + 0.5) / H)."""
    h, w = image.shape[:2]
    img = image.astype(np.float64) / 255.0
    x = uv[:, 0] * w - 0.5
    y = (1.0 - uv[:, 1]) * h - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0, x1 = np.mod(x0, w), np.mod(x0 + 1, w)
    y0, y1 = np.mod(y0, h), np.mod(y0 + 1, h)
    top = img[y0, x0] * (1 - fx) + img[y0, x1] * fx
    bottom = img[y1, x0] * (1 - fx) + img[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def height_field(n=20, margin=0.05):
    """A wavy sheet over [-0.5, 0.5]^2 whose UVs are an affine copy of (x, y): clean, no overlap."""
    xs = np.linspace(-0.5, 0.5, n)
    x, y = np.meshgrid(xs, xs, indexing="xy")
    z = 0.15 * np.sin(3 * x) * np.cos(2 * y)
    verts = np.stack([x, y, z], -1).reshape(-1, 3)
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    uv = (margin + (1 - 2 * margin) * (verts[:, :2] + 0.5)).astype(np.float32)
    return Mesh(verts, faces, uv=uv)


def random_surface_points(mesh, n, seed=0):
    """Random faces and interior barycentrics: (face, bary, 3D point, uv)."""
    rng = np.random.default_rng(seed)
    face = rng.integers(0, len(mesh.faces), n)
    bary = rng.dirichlet([2.0, 2.0, 2.0], n)
    corners = mesh.faces[face]
    points = np.einsum("nk,nkd->nd", bary, mesh.vertices[corners])
    uv = np.einsum("nk,nkd->nd", bary, mesh.uv[corners].astype(np.float64))
    return face, bary, points, uv


def texel_centres(size):
    j, i = np.mgrid[0:size, 0:size]
    return np.stack([(i + 0.5) / size, 1.0 - (j + 0.5) / size], -1)


def glb_json(path):
    data = Path(path).read_bytes()
    length = struct.unpack("<I", data[12:16])[0]
    return json.loads(data[20 : 20 + length])


def _with_uv_only(path):
    """A real mesh's geometry and UVs without its texture: what a target looks like to the baker."""
    m = load_mesh(path)
    return Mesh(m.vertices, m.faces, uv=m.uv)


@pytest.fixture(scope="module")
def blub():
    return _with_uv_only(MESHES / "fish" / "blub.glb")


# ---------------------------------------------------------------------------------------------
# rasterisation


def test_rasterize_covers_uv_area_and_inverts_to_texel_centres():
    mesh = height_field(n=6)
    size = 64
    r = rasterize_uv(mesh.uv, mesh.faces, size)
    # a 0.9 x 0.9 square of UV space holds 0.81 * 64^2 texel centres, give or take its border row
    assert abs(int(r["inside"].sum()) - 0.81 * size * size) < 2 * 0.9 * size
    assert int((r["overlap"] > 1).sum()) == 0
    # barycentrics of every inside texel rebuild that texel's centre from the face's UVs
    covered = r["inside"]
    uv = np.einsum("nk,nkd->nd", r["bary"][covered], mesh.uv[mesh.faces[r["face"][covered]]].astype(np.float64))
    np.testing.assert_allclose(uv, texel_centres(size)[covered], atol=1e-9)
    # margin texels (outside every triangle, within 1.5 texels) are clamped onto their face
    ring = (r["face"] >= 0) & ~covered
    assert ring.sum() > 0
    assert np.all(r["bary"][ring] >= 0) and np.allclose(r["bary"][ring].sum(-1), 1)


def test_rasterize_handles_both_windings():
    mesh = height_field(n=6)
    flipped = rasterize_uv(mesh.uv, mesh.faces[:, ::-1], 48)
    straight = rasterize_uv(mesh.uv, mesh.faces, 48)
    np.testing.assert_array_equal(flipped["inside"], straight["inside"])


# ---------------------------------------------------------------------------------------------
# the baked texture holds the field


def test_baked_texels_equal_field_at_their_3d_points():
    mesh = height_field()
    size = 128
    baked = bake_texture(mesh, smooth_field, size=size, gutter=2)
    np.testing.assert_array_equal(baked.uv, mesh.uv)  # own UVs were used
    image = baked.materials[0].image
    assert image.shape == (size, size, 3) and image.dtype == np.uint8
    assert np.allclose(baked.materials[0].factor, 1.0)

    # covered texels, found independently: texel centre uv -> (x, y) -> ray cast down onto the sheet
    uv = texel_centres(size).reshape(-1, 2)
    xy = (uv - 0.05) / 0.9 - 0.5
    inside = np.all(np.abs(xy) < 0.5 - 1e-6, axis=1)
    origins = np.column_stack([xy[inside], np.full(inside.sum(), 2.0)])
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    loc, ray, _ = tm.ray.intersects_location(origins, np.tile([0.0, 0.0, -1.0], (len(origins), 1)), multiple_hits=False)
    assert len(ray) == len(origins)
    points = np.empty_like(origins)
    points[ray] = loc
    got = bilinear(image, uv[inside])
    np.testing.assert_allclose(got, smooth_field(points), atol=Q * 0.5 + 1e-6)


def test_baked_texture_matches_field_at_random_surface_points():
    """Bilinear lookups anywhere inside triangles, edges included, see the field (v-flip would fail)."""
    mesh = height_field()
    baked = bake_texture(mesh, smooth_field, size=128)
    _, _, points, uv = random_surface_points(baked, 4000)
    err = np.abs(bilinear(baked.materials[0].image, uv) - smooth_field(points))
    assert err.max() < 2 * Q


def test_renderer_reads_the_baked_texture_back():
    """tritex.render.images samples texel centres unmixed and sees the field through albedo()."""
    from tritex.render.images import albedo

    mesh = height_field()
    baked = bake_texture(mesh, smooth_field, size=128)
    image = baked.materials[0].image
    centres = texel_centres(128).reshape(-1, 2)
    np.testing.assert_array_equal(np.round(sample_texture(image, centres) * 255).astype(np.uint8), image.reshape(-1, 3))
    face, bary, points, _ = random_surface_points(baked, 2000, seed=3)
    assert np.abs(albedo(baked, face, bary) - smooth_field(points)).max() < 3 * Q


# ---------------------------------------------------------------------------------------------
# which UVs


def test_real_mesh_with_clean_uvs_keeps_them(blub):
    assert own_uv_problem(blub, 256) is None
    baked = bake_texture(blub, smooth_field, size=256)
    np.testing.assert_array_equal(baked.uv, blub.uv)
    np.testing.assert_array_equal(baked.vertices, blub.vertices)
    np.testing.assert_array_equal(baked.faces, blub.faces)
    # blub's own layout gives some parts (about 7 % of the area) 100x fewer texels per unit area;
    # check the faces that own at least 4 texels, where a 256^2 texture can resolve the field
    face, _, points, uv = random_surface_points(baked, 6000, seed=1)
    t = blub.uv[blub.faces[face]].astype(np.float64)
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    resolved = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]) * 256**2 >= 4
    assert resolved.sum() > 1000
    err = np.abs(bilinear(baked.materials[0].image, uv[resolved]) - smooth_field(points[resolved]))
    assert err.max() < 2 * Q


def test_spot_uvs_leave_unit_square_so_auto_uses_xatlas():
    spot = _with_uv_only(MESHES / "quadrupeds" / "spot_cow.glb")
    assert "[0, 1]" in own_uv_problem(spot, 128)
    with pytest.raises(ValueError, match="unusable"):
        bake_texture(spot, smooth_field, size=128, uv_mode="own")
    baked = bake_texture(spot, smooth_field, size=128)
    assert len(baked.vertices) > len(spot.vertices)  # split along the new chart seams
    assert len(baked.faces) == len(spot.faces)
    assert own_uv_problem(baked, 128) is None  # the new atlas is itself clean
    # re-indexed vertices are the input's: every output vertex is an input vertex
    tree = trimesh.Trimesh(spot.vertices, spot.faces, process=False).kdtree
    assert tree.query(baked.vertices)[0].max() == 0.0
    _, _, points, uv = random_surface_points(baked, 4000, seed=2)
    err = np.abs(bilinear(baked.materials[0].image, uv) - smooth_field(points))
    assert np.percentile(err, 99) < 0.03


def test_overlapping_or_missing_uvs_fall_back_to_xatlas():
    sheet = height_field(n=10)
    # two sheets stacked in UV space: every covered texel is claimed twice
    other = sheet.vertices + [0.0, 0.0, 0.5]
    doubled = Mesh(
        np.concatenate([sheet.vertices, other]),
        np.concatenate([sheet.faces, sheet.faces + len(sheet.vertices)]),
        uv=np.concatenate([sheet.uv, sheet.uv]),
    )
    assert "overlap" in own_uv_problem(doubled, 128)
    with pytest.raises(ValueError, match="overlap"):
        bake_texture(doubled, smooth_field, size=128, uv_mode="own")
    for mesh in (doubled, doubled.bare()):
        baked = bake_texture(mesh, smooth_field, size=128, uv_mode="auto")
        assert own_uv_problem(baked, 128) is None
        _, _, points, uv = random_surface_points(baked, 3000, seed=4)
        err = np.abs(bilinear(baked.materials[0].image, uv) - smooth_field(points))
        assert np.percentile(err, 99) < 0.03
    # "xatlas" replaces even clean UVs
    assert not np.array_equal(bake_texture(sheet, smooth_field, size=64, uv_mode="xatlas").uv, sheet.uv)


def test_own_uv_problems_are_named():
    sheet = height_field(n=4)
    assert own_uv_problem(sheet.bare(), 64) == "mesh has no UVs"
    nan = Mesh(sheet.vertices, sheet.faces, uv=np.where(np.arange(16)[:, None] == 3, np.nan, sheet.uv))
    assert "NaN" in own_uv_problem(nan, 64)
    flat = Mesh(sheet.vertices, sheet.faces, uv=np.zeros_like(sheet.uv))
    assert "no UV area" in own_uv_problem(flat, 64)


# ---------------------------------------------------------------------------------------------
# gutters


def test_dilate_grows_one_chebyshev_ring_per_pass():
    image = np.zeros((11, 11, 3), np.float32)
    filled = np.zeros((11, 11), bool)
    image[5, 5] = [0.2, 0.4, 0.6]
    filled[5, 5] = True
    out, grown = dilate(image, filled, 3)
    assert grown.sum() == 49 and grown[2:9, 2:9].all()
    np.testing.assert_allclose(out[grown], np.tile([0.2, 0.4, 0.6], (49, 1)), atol=1e-6)
    out, grown = dilate(image, filled, 100)  # stops once everything is filled
    assert grown.all()


def test_gutter_texels_near_islands_are_filled():
    from scipy import ndimage

    mesh = height_field(n=10, margin=0.25)  # one island in the middle half of the texture
    size, gutter = 128, 4
    baked = bake_texture(mesh, smooth_field, size=size, gutter=gutter)
    image = baked.materials[0].image.astype(np.int32)
    # texels the field was queried for: inside a triangle or within its 1.5-texel edge margin
    islands = rasterize_uv(baked.uv, baked.faces, size)["face"] >= 0
    near = ndimage.binary_dilation(islands, np.ones((3, 3), bool), iterations=gutter)
    gutter_texels = near & ~islands
    assert gutter_texels.sum() > 0
    assert image[near].min() >= np.floor(0.2 * 255)  # the field is >= 0.2: nothing black near islands
    # dilated colours come from the nearby island (within its local colour range), not a global fill
    window = 2 * gutter + 3
    for ch in range(3):
        lo = ndimage.minimum_filter(np.where(islands, image[..., ch], 255), size=window)
        hi = ndimage.maximum_filter(np.where(islands, image[..., ch], 0), size=window)
        v = image[..., ch][gutter_texels]
        assert np.all(v >= lo[gutter_texels] - 1) and np.all(v <= hi[gutter_texels] + 1)
    # beyond the gutter the background is the mean colour, never black
    far = ~ndimage.binary_dilation(islands, np.ones((3, 3), bool), iterations=gutter + 2)
    assert far.sum() > 0
    np.testing.assert_allclose(image[far], np.broadcast_to(image[far][0], image[far].shape))
    assert image.min() > 0


# ---------------------------------------------------------------------------------------------
# GLB export and validation


def test_glb_roundtrip_keeps_texture_vertices_and_pbr_material(tmp_path):
    mesh = height_field(n=8)
    baked = bake_texture(mesh, smooth_field, size=64)
    path = tmp_path / "baked.glb"
    export_glb(baked, path)
    back = trimesh.load(path, force="mesh", process=False)
    assert back.visual.kind == "texture"
    assert back.visual.material.baseColorTexture.size == (64, 64)
    np.testing.assert_allclose(back.vertices, baked.vertices, atol=1e-6)
    np.testing.assert_allclose(back.visual.uv, baked.uv, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(back.visual.material.baseColorTexture.convert("RGB")), baked.materials[0].image)
    (material,) = glb_json(path)["materials"]
    pbr = material["pbrMetallicRoughness"]
    assert "baseColorTexture" in pbr
    assert pbr.get("baseColorFactor", [1, 1, 1, 1]) == [1, 1, 1, 1]
    assert pbr.get("metallicFactor", 1.0) == 0.0 and pbr.get("roughnessFactor", 1.0) == 1.0
    assert not list(tmp_path.glob(".*"))  # atomic write left no temporary file


def test_export_applies_transform_and_flips_reflections(tmp_path):
    baked = bake_texture(height_field(n=8), smooth_field, size=32)
    t = np.eye(4)
    t[:3, :3] = 2.5 * trimesh.transformations.rotation_matrix(0.7, [1, 2, 3])[:3, :3]
    t[:3, 3] = [1.0, -2.0, 0.5]
    export_glb(baked, tmp_path / "moved.glb", transform=t)
    back = trimesh.load(tmp_path / "moved.glb", force="mesh", process=False)
    np.testing.assert_allclose(back.vertices, baked.vertices @ t[:3, :3].T + t[:3, 3], atol=1e-5)
    np.testing.assert_array_equal(back.faces, baked.faces)
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0])
    export_glb(baked, tmp_path / "mirrored.glb", transform=mirror)
    back = trimesh.load(tmp_path / "mirrored.glb", force="mesh", process=False)
    np.testing.assert_array_equal(back.faces, baked.faces[:, ::-1])
    with pytest.raises(ValueError, match="4x4"):
        export_glb(baked, tmp_path / "bad.glb", transform=np.eye(3))
    with pytest.raises(ValueError, match="affine"):
        export_glb(baked, tmp_path / "bad.glb", transform=np.ones((4, 4)))
    assert not (tmp_path / "bad.glb").exists()


def test_vertex_color_roundtrip(tmp_path):
    mesh = height_field(n=8)
    coloured = bake_vertex_colors(mesh, smooth_field)
    np.testing.assert_allclose(coloured.colors[:, :3], srgb_to_linear(smooth_field(mesh.vertices)), atol=1e-6)
    assert np.all(coloured.colors[:, 3] == 1.0)
    export_glb(coloured, tmp_path / "vc.glb")
    back = trimesh.load(tmp_path / "vc.glb", force="mesh", process=False)
    assert back.visual.kind == "vertex"
    np.testing.assert_allclose(back.vertices, mesh.vertices, atol=1e-6)
    want = srgb_to_linear(smooth_field(mesh.vertices)) * 255
    assert np.abs(back.visual.vertex_colors[:, :3].astype(float) - want).max() <= 0.5 + 1e-3


def test_khronos_validator_finds_no_errors(tmp_path):
    sheet = height_field(n=8)
    export_glb(bake_texture(sheet, smooth_field, size=64), tmp_path / "tex.glb")
    export_glb(bake_vertex_colors(sheet, smooth_field), tmp_path / "vc.glb")
    try:
        reports = [validate_gltf(tmp_path / name) for name in ("tex.glb", "vc.glb")]
    except ValidatorMissing as exc:  # scripts/setup.sh installs it: missing is a broken setup, not a skip
        pytest.fail(f"{exc} (scripts/setup.sh installs it)")
    for report in reports:
        assert report["issues"]["numErrors"] == 0, report["issues"]["messages"]
        assert report["info"]["version"] == "2.0"
    assert reports[0]["info"]["materialCount"] == 1
    # the validator does catch a broken file
    data = (tmp_path / "tex.glb").read_bytes()
    (tmp_path / "cut.glb").write_bytes(data[: len(data) // 2])
    assert validate_gltf(tmp_path / "cut.glb")["issues"]["numErrors"] > 0


# ---------------------------------------------------------------------------------------------
# conventions and bad input


def test_srgb_to_linear_reference_values():
    np.testing.assert_allclose(srgb_to_linear([0.0, 0.04045, 0.5, 1.0]), [0.0, 0.04045 / 12.92, 0.21404, 1.0], atol=1e-5)


def test_bad_arguments_raise():
    sheet = height_field(n=4)
    with pytest.raises(ValueError, match="uv_mode"):
        bake_texture(sheet, smooth_field, size=32, uv_mode="planar")
    with pytest.raises(ValueError, match="size"):
        bake_texture(sheet, smooth_field, size=0)
    with pytest.raises(ValueError, match="gutter"):
        bake_texture(sheet, smooth_field, size=32, gutter=-1)
    with pytest.raises(ValueError, match="shape"):
        bake_texture(sheet, lambda p: np.zeros((len(p), 4)), size=32)
    with pytest.raises(ValueError, match="NaN"):
        bake_texture(sheet, lambda p: np.full((len(p), 3), np.nan), size=32)
