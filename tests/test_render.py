"""Cameras, ray-cast G-buffers, ground-truth albedo and pyrender previews on real meshes."""

from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.ndimage import map_coordinates

from tritex.render.cameras import Camera, eval_views, fibonacci_views, random_views
from tritex.geometry.mesh_io import load_mesh
from tritex.geometry.mesh import Material, Mesh
from tritex.eval.evaluate import view_set
from tritex.render.images import (
    RayCaster,
    albedo,
    gbuffer,
    linear_to_srgb,
    preview,
    sample_texture,
    srgb_to_linear,
)

MESHES = Path(__file__).resolve().parents[1] / "resources" / "meshes"


def _normalized(mesh: Mesh) -> Mesh:
    v = mesh.vertices
    centre = (v.max(0) + v.min(0)) / 2
    mesh.vertices = (v - centre) / (v.max(0) - v.min(0)).max()
    return mesh


def _encode(x):
    """sRGB encoding written out independently of tritex.render.images."""
    x = np.clip(x, 0, 1)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


@pytest.fixture(scope="module")
def spot():
    return _normalized(load_mesh(MESHES / "quadrupeds/spot_cow.glb"))


@pytest.fixture(scope="module")
def fish3():
    return _normalized(load_mesh(MESHES / "fish/quaternius_fish3.glb"))


@pytest.fixture(scope="module")
def spot_caster(spot):
    return RayCaster(spot)


def _cube(materials, face_material=None, colors=None, uv=None) -> Mesh:
    box = trimesh.creation.box(extents=(0.8, 0.8, 0.8))
    return Mesh(
        box.vertices, box.faces, uv=uv, colors=colors, face_material=face_material, materials=materials
    )


# ---------------------------------------------------------------------------------------------
# colour


def test_srgb_transfer_known_values_and_round_trip():
    assert float(srgb_to_linear(np.float64(0.5))) == pytest.approx(0.21404, abs=1e-5)
    assert float(linear_to_srgb(np.float64(0.5))) == pytest.approx(0.73536, abs=1e-5)
    assert float(srgb_to_linear(np.float64(0.02))) == pytest.approx(0.02 / 12.92)
    x = np.linspace(0, 1, 1001)
    np.testing.assert_allclose(linear_to_srgb(srgb_to_linear(x)), x, atol=1e-9)
    np.testing.assert_allclose(linear_to_srgb(x), _encode(x), atol=1e-12)
    np.testing.assert_allclose(linear_to_srgb(np.float32([2.0, -1.0])), [1.0, 0.0], atol=1e-6)
    assert srgb_to_linear(np.zeros(3, np.float32)).dtype == np.float32


def test_srgb_transfer_torch_matches_numpy_and_has_finite_gradient():
    import torch
    x = np.linspace(0, 1, 257)
    t = torch.tensor(x, requires_grad=True)
    np.testing.assert_allclose(linear_to_srgb(t).detach().numpy(), linear_to_srgb(x), atol=1e-12)
    np.testing.assert_allclose(srgb_to_linear(t).detach().numpy(), srgb_to_linear(x), atol=1e-12)
    linear_to_srgb(t).sum().backward()
    assert torch.isfinite(t.grad).all()


def test_sample_texture_bilinear_with_wrap():
    img = np.array([[[0, 0, 0], [255, 0, 0]], [[0, 255, 0], [0, 0, 255]]], np.uint8)  # 2x2
    # Texel centres: column i at u=(i+0.5)/2, row j at v=1-(j+0.5)/2 (row 0 at the top, v up).
    centres = np.array([[0.25, 0.75], [0.75, 0.75], [0.25, 0.25], [0.75, 0.25]])
    np.testing.assert_allclose(sample_texture(img, centres), img.reshape(4, 3) / 255.0, atol=1e-6)
    # Halfway between the two top texels, and across the wrap seam (u = 0 == u = 1).
    np.testing.assert_allclose(sample_texture(img, [[0.5, 0.75]])[0], [0.5, 0, 0], atol=1e-6)
    np.testing.assert_allclose(sample_texture(img, [[0.0, 0.75]])[0], [0.5, 0, 0], atol=1e-6)
    np.testing.assert_allclose(sample_texture(img, [[1.0, 0.75]])[0], [0.5, 0, 0], atol=1e-6)
    # Repeat addressing: shifting by whole periods changes nothing.
    uv = np.random.default_rng(0).uniform(0, 1, (50, 2))
    np.testing.assert_allclose(sample_texture(img, uv + [3, -2]), sample_texture(img, uv), atol=1e-5)
    # RGBA input: alpha dropped.
    rgba = np.concatenate([img, np.full((2, 2, 1), 7, np.uint8)], axis=2)
    assert sample_texture(rgba, centres).shape == (4, 3)


def test_gt_render_equals_texture_sampled_at_hits(spot, spot_caster):
    cam = eval_views(96)[2]  # spot faces -Z: the "back" view sees its face
    views = view_set(spot, cameras=[cam])
    image, mask = views.images[0], views.masks[0]
    gb = gbuffer(spot_caster, cam)
    assert (mask == gb.mask).all() and 0.1 < mask.mean() < 0.6
    assert np.all(image[~mask] == 1.0)

    face, bary = gb.face[mask], gb.bary[mask]
    uv = (bary[:, :, None] * spot.uv[spot.faces[face]]).sum(axis=1)
    tex = spot.materials[0].image[..., :3].astype(np.float64) / 255
    h, w = tex.shape[:2]
    rows, cols = (1 - uv[:, 1]) * h - 0.5, uv[:, 0] * w - 0.5
    expected = np.stack(
        [map_coordinates(tex[..., c], [rows, cols], order=1, mode="grid-wrap") for c in range(3)], axis=1
    )
    # factor 1 and no vertex colours: decode then encode is the identity
    np.testing.assert_allclose(image[mask], expected, atol=2e-4)

    # Nearest lookup agrees closely; the wrong vertical convention would not.
    near = tex[np.floor((1 - uv[:, 1]) * h).astype(int) % h, np.floor(uv[:, 0] * w).astype(int) % w]
    flipped = tex[np.floor(uv[:, 1] * h).astype(int) % h, np.floor(uv[:, 0] * w).astype(int) % w]
    err_near = np.abs(image[mask] - near).mean()
    assert err_near < 0.02
    assert np.abs(image[mask] - flipped).mean() > 5 * err_near


def test_vertex_colour_path_on_fish3(fish3):
    assert fish3.colors is not None and fish3.uv is None
    cam = eval_views(96)[1]  # the clownfish's flat side
    views = view_set(fish3, cameras=[cam])
    image, mask = views.images[0], views.masks[0]
    gb = gbuffer(fish3, cam)
    assert mask.mean() > 0.05
    face, bary = gb.face[mask], gb.bary[mask]
    lin = (bary[:, :, None] * fish3.colors[fish3.faces[face]][..., :3]).sum(axis=1)
    np.testing.assert_allclose(image[mask], _encode(lin), atol=1e-5)
    # The clownfish has three flat colours: most pixels show one of them exactly.
    palette = _encode(np.unique(fish3.colors[:, :3], axis=0))
    dist = np.abs(image[mask][:, None, :] - palette[None]).max(axis=2).min(axis=1)
    assert (dist < 1e-4).mean() > 0.9
    assert len(palette) >= 3


def test_factor_path_and_per_face_materials():
    mesh = _cube([Material(factor=np.float32([0.5, 0.2, 0.1, 1.0]))])
    views = view_set(mesh, cameras=[eval_views(64)[4]])
    image, mask = views.images[0], views.masks[0]
    assert mask.mean() > 0.2
    expected = np.broadcast_to([0.7354, 0.4845, 0.3492], image[mask].shape)
    np.testing.assert_allclose(image[mask], expected, atol=1e-3)
    np.testing.assert_allclose(image[mask][0], linear_to_srgb(np.float32([0.5, 0.2, 0.1])), atol=1e-6)

    # face_material picks the material per face.
    fm = (np.arange(12) % 2).astype(np.int32)
    red, blue = Material(factor=np.float32([1, 0, 0, 1])), Material(factor=np.float32([0, 0, 1, 0.3]))
    mesh = _cube([red, blue], face_material=fm)
    out = albedo(mesh, np.arange(12), np.full((12, 3), 1 / 3))
    np.testing.assert_allclose(out[fm == 0], [[1, 0, 0]] * 6)
    np.testing.assert_allclose(out[fm == 1], [[0, 0, 1]] * 6)  # alpha ignored


def test_texture_times_factor_times_vertex_colour():
    v = 8
    img = np.full((4, 4, 3), 128, np.uint8)
    mesh = _cube(
        [Material(image=img, factor=np.float32([0.5, 1.0, 1.0, 1.0]))],
        colors=np.tile(np.float32([1.0, 0.5, 1.0, 1.0]), (v, 1)),
        uv=np.random.default_rng(1).uniform(0, 1, (v, 2)).astype(np.float32),
    )
    t = ((128 / 255 + 0.055) / 1.055) ** 2.4
    out = albedo(mesh, np.arange(12), np.full((12, 3), 1 / 3))
    expected = _encode(np.array([0.5 * t, 0.5 * t, t]))
    np.testing.assert_allclose(out, np.broadcast_to(expected, out.shape), atol=1e-5)


def test_albedo_rejects_misses(spot):
    with pytest.raises(ValueError, match="face ids"):
        albedo(spot, np.array([0, -1]), np.full((2, 3), 1 / 3))


# ---------------------------------------------------------------------------------------------
# geometry


@pytest.mark.parametrize("orthographic", [False, True])
def test_gbuffer_points_lie_on_surface(spot, spot_caster, orthographic):
    cam = Camera(position=[1.4, 0.9, 1.5], width=80, height=64, orthographic=orthographic, ortho_extent=1.4)
    gb = gbuffer(spot_caster, cam)
    m = gb.mask
    assert gb.mask.shape == (64, 80) and gb.points.shape == (64, 80, 3)
    assert 0.08 < m.mean() < 0.7
    pts = gb.points[m]
    _, dist, _ = trimesh.proximity.closest_point(spot.to_trimesh(), pts)
    assert dist.max() < 1e-5
    np.testing.assert_allclose(gb.bary[m].sum(axis=1), 1.0, atol=1e-9)
    assert (gb.bary[m] >= 0).all()
    # Points and barycentrics describe the same location on the hit face.
    recon = (gb.bary[m][:, :, None] * spot.vertices[spot.faces[gb.face[m]]]).sum(axis=1)
    assert np.abs(recon - pts).max() < 1e-5
    assert (gb.face[~m] == -1).all() and (gb.depth[~m] == 0).all()

    origins, dirs = cam.rays()
    origins, dirs = origins[m.reshape(-1)], dirs[m.reshape(-1)]
    # Depth is the distance along the view axis.
    forward = -cam.pose()[:3, 2]
    np.testing.assert_allclose(gb.depth[m], (pts - cam.position) @ forward, atol=1e-9)
    assert (gb.depth[m] > 0).all()
    # Normals are unit length and face the camera; the smooth ones are on the same side.
    assert np.allclose(np.linalg.norm(gb.normal[m], axis=1), 1, atol=1e-6)
    assert (np.einsum("ij,ij->i", gb.normal[m], dirs) <= 1e-9).all()
    assert (np.einsum("ij,ij->i", gb.smooth_normal[m], gb.normal[m]) >= 0).all()

    # First hits agree with trimesh's independent pure-python intersector.
    sub = np.random.default_rng(0).choice(len(pts), 300, replace=False)
    ref = trimesh.ray.ray_triangle.RayMeshIntersector(spot.to_trimesh())
    loc, ray, _ = ref.intersects_location(origins[sub], dirs[sub], multiple_hits=True)
    first = np.full(len(sub), np.inf)
    np.minimum.at(first, ray, np.linalg.norm(loc - origins[sub][ray], axis=1))
    np.testing.assert_allclose(np.linalg.norm(pts[sub] - origins[sub], axis=1), first, atol=1e-5)


def test_cast_handles_misses_and_empty_input(spot_caster):
    origins = np.array([[5.0, 5, 5], [0, 0, 3]])
    hit, face, bary, pts, nrm = spot_caster.cast(origins, np.array([[1.0, 0, 0], [0, 0, -1]]))
    assert hit.tolist() == [False, True]
    assert face[0] == -1 and face[1] >= 0 and np.all(pts[0] == 0)
    assert nrm[1] @ [0, 0, -1] < 0
    assert spot_caster.cast(np.zeros((0, 3)), np.zeros((0, 3)))[0].shape == (0,)
    with pytest.raises(ValueError):
        spot_caster.cast(np.zeros((2, 3)), np.zeros((3, 3)))


# ---------------------------------------------------------------------------------------------
# cameras


def test_rays_conventions():
    cam = Camera(position=[0, 0, 3], width=5, height=3, fov_deg=60)
    o, d = cam.rays()
    assert o.shape == (15, 3) and np.allclose(np.linalg.norm(d, axis=1), 1)
    centre = d[7]
    np.testing.assert_allclose(centre, [0, 0, -1], atol=1e-12)
    assert d[0, 1] > 0 and d[-1, 1] < 0  # row 0 is the top
    assert d[0, 0] < 0 and d[4, 0] > 0  # column 0 is the left
    # Vertical field of view: the top row's centre ray sits at (1 - 1/H) of the half-angle tangent.
    assert d[2, 1] / -d[2, 2] == pytest.approx(np.tan(np.radians(30)) * (1 - 1 / 3))

    ortho = Camera(position=[0, 0, 3], width=4, height=2, orthographic=True, ortho_extent=2.0)
    o, d = ortho.rays()
    assert np.allclose(d, [0, 0, -1])
    np.testing.assert_allclose(o[:, 0].reshape(2, 4)[0], [-0.75, -0.25, 0.25, 0.75])
    np.testing.assert_allclose(o[:, 1].reshape(2, 4)[:, 0], [0.25, -0.25])


@pytest.mark.parametrize("orthographic", [False, True])
def test_project_inverts_rays(orthographic):
    cam = Camera(position=[1.0, 2.0, 1.5], target=[0.1, 0, 0], width=7, height=5, orthographic=orthographic)
    o, d = cam.rays()
    pix, depth = cam.project(o + 1.7 * d)
    cols, rows = np.meshgrid(np.arange(7) + 0.5, np.arange(5) + 0.5)
    np.testing.assert_allclose(pix, np.stack([cols.ravel(), rows.ravel()], 1), atol=1e-9)
    assert (depth > 0).all()


def test_camera_sets_deterministic_and_seeded():
    def positions(cams):
        return np.stack([c.position for c in cams])

    a, b, c = fibonacci_views(16, seed=0), fibonacci_views(16, seed=0), fibonacci_views(16, seed=1)
    assert len(a) == 16 and a[0].width == 256
    np.testing.assert_array_equal(positions(a), positions(b))
    assert not np.allclose(positions(a), positions(c))
    np.testing.assert_allclose(np.linalg.norm(positions(a), axis=1), 2.2)
    # Even spread: nearly zero mean, no two views closer than a third of a radian.
    dirs = positions(a) / 2.2
    assert np.linalg.norm(dirs.mean(0)) < 0.05
    cos = dirs @ dirs.T - 2 * np.eye(16)
    assert np.arccos(cos.max()) > 0.33

    r1, r2, r3 = (random_views(30, seed=s, size=64) for s in (5, 5, 6))
    np.testing.assert_array_equal(positions(r1), positions(r2))
    np.testing.assert_array_equal(np.stack([c.target for c in r1]), np.stack([c.target for c in r2]))
    assert not np.allclose(positions(r1), positions(r3))
    dist = np.array([np.linalg.norm(c.position - c.target) for c in r1])
    assert dist.min() >= 1.8 and dist.max() <= 2.6
    assert max(np.abs(c.target).max() for c in r1) <= 0.05
    assert r1[0].width == 64 and r1[0].height == 64


def test_eval_views_cover_the_object():
    views = eval_views(128)
    assert len(views) == 10
    dirs = np.stack([v.position / np.linalg.norm(v.position) for v in views])
    for axis in ([0, 0, 1], [0, 0, -1], [1, 0, 0], [-1, 0, 0], [0, 1, 0]):  # front, back, sides, top
        assert (dirs @ axis).max() > 0.99
    assert len(np.unique(np.round(dirs, 6), axis=0)) == 10
    for v in views:  # every basis is orthonormal, including the top view
        r, u, f = v.basis()
        np.testing.assert_allclose(np.stack([r, u, f]) @ np.stack([r, u, f]).T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(f, -v.position / np.linalg.norm(v.position), atol=1e-12)
    top = views[8]
    assert top.basis()[1] @ [0, 0, -1] > 0.99  # looking down, the object's front is at the bottom


def test_camera_rejects_bad_input():
    with pytest.raises(ValueError, match="coincide"):
        Camera(position=[0, 0, 0])
    with pytest.raises(ValueError, match="size"):
        Camera(position=[0, 0, 2], width=0)
    with pytest.raises(ValueError, match="fov"):
        Camera(position=[0, 0, 2], fov_deg=180)


# ---------------------------------------------------------------------------------------------
# previews


@pytest.mark.parametrize("orthographic", [False, True])
def test_preview_matches_gbuffer_silhouette(spot, spot_caster, orthographic):
    cam = Camera(position=[-1.2, 0.8, -1.8], width=96, height=80, orthographic=orthographic, ortho_extent=1.4)
    grey = np.full((len(spot.vertices), 3), 0.5)
    img = preview(spot, cam, colors=grey)
    assert img.shape == (80, 96, 3) and img.dtype == np.uint8
    fg = (img != 255).any(axis=2)
    mask = gbuffer(spot_caster, cam).mask
    iou = (fg & mask).sum() / (fg | mask).sum()
    assert iou > 0.95
    assert (img[~fg] == 255).all()
    shade = img[fg].astype(int)
    assert np.abs(shade[:, 0] - shade[:, 2]).max() <= 2  # grey stays grey under white light
    assert shade[:, 0].std() > 5  # lit, not flat


def test_preview_uses_texture_vertex_colours_and_colors_arg(spot, fish3):
    cam = eval_views(64)[2]
    textured = preview(spot, cam)
    fg = (textured != 255).any(axis=2)
    assert fg.mean() > 0.1
    # Spot's texture is mostly near-white: with PBR factor 1 it is not darkened to 40 %.
    assert np.median(textured[fg].astype(int).sum(axis=1)) > 3 * 0.55 * 255

    side = eval_views(64)[1]
    fish = preview(fish3, side)
    ffg = (fish != 255).any(axis=2)
    assert ffg.mean() > 0.05
    assert (fish[ffg, 0].astype(int) - fish[ffg, 2]).mean() > 40  # clownfish: orange dominates

    red = np.tile([1.0, 0.0, 0.0], (len(fish3.vertices), 1))
    reds = preview(fish3, side, colors=red)[ffg].astype(int)
    assert (reds[:, 0] > 60).all() and (reds[:, 1:] <= 2).all()

    bare = preview(fish3.bare(), side)[ffg].astype(int)
    assert np.abs(bare[:, 0] - bare[:, 2]).max() <= 2
    with pytest.raises(ValueError, match="colors"):
        preview(fish3, side, colors=red[:5])
