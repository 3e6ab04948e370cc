"""Rendering: embree ray-cast G-buffers, unlit albedo images, and shaded pyrender previews.

Geometry always comes from ray casting (exact for perspective and orthographic cameras);
pyrender is used only for pictures meant for people, and its depth is never read.

Colour convention (glTF): linear base colour = srgb_to_linear(texture(uv)) * factor *
vertex_colour; every image, loss and metric uses the display value linear_to_srgb(linear).
Alpha is ignored for colour.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from tritex.render.cameras import Camera
from tritex.geometry.mesh import Mesh

# Grey used in previews for meshes that carry no appearance, in display sRGB.
PREVIEW_GREY = 0.7


# ---------------------------------------------------------------------------------------------
# colour transfer functions


def _is_torch(x) -> bool:
    return type(x).__module__.startswith("torch")


def _float_array(x) -> np.ndarray:
    x = np.asarray(x)
    return x if np.issubdtype(x.dtype, np.floating) else x.astype(np.float64)


def srgb_to_linear(x):
    """Standard piecewise sRGB decoding of values in [0, 1] (numpy arrays or torch tensors)."""
    if _is_torch(x):
        import torch

        x = x.clamp(0.0, 1.0)
        return torch.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)
    x = np.clip(_float_array(x), 0.0, 1.0)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4).astype(x.dtype, copy=False)


def linear_to_srgb(x):
    """Standard piecewise sRGB encoding of linear values, clipped to [0, 1] (numpy or torch).

    The power branch is evaluated on values clamped above the knee so its gradient stays finite.
    """
    if _is_torch(x):
        import torch

        x = x.clamp(0.0, 1.0)
        return torch.where(x <= 0.0031308, 12.92 * x, 1.055 * x.clamp_min(0.0031308) ** (1 / 2.4) - 0.055)
    x = np.clip(_float_array(x), 0.0, 1.0)
    safe = np.maximum(x, 0.0031308)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * safe ** (1 / 2.4) - 0.055).astype(x.dtype, copy=False)


# ---------------------------------------------------------------------------------------------
# ray casting


class RayCaster:
    """First-hit ray queries against one mesh; the embree BVH is built once, here."""

    def __init__(self, mesh: Mesh):
        import trimesh
        from trimesh.ray.ray_pyembree import RayMeshIntersector

        if len(mesh.faces) == 0:
            raise ValueError("cannot ray cast a mesh with no faces")
        self.mesh = mesh
        self._tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
        self._triangles = np.asarray(self._tm.triangles)
        self._face_normals = np.asarray(self._tm.face_normals)
        self._intersector = RayMeshIntersector(self._tm)
        # One dummy query builds the BVH now rather than inside the first real cast.
        self._intersector.intersects_any(np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]]))
        self._vertex_normals = None

    def cast(self, origins: np.ndarray, directions: np.ndarray):
        """First hits of N rays.

        Returns (hit bool (N,), face int64 (N,) with -1 on a miss, bary (N, 3), points (N, 3),
        normals (N, 3)). Normals are geometric face normals flipped to face the ray's origin;
        bary is clipped to [0, 1] and sums to 1. Missed rays get zeros.
        """
        import trimesh

        origins = np.asarray(origins, np.float64).reshape(-1, 3)
        directions = np.asarray(directions, np.float64).reshape(-1, 3)
        if origins.shape != directions.shape:
            raise ValueError(f"origins {origins.shape} and directions {directions.shape} differ in shape")
        n = len(origins)
        hit = np.zeros(n, bool)
        face = np.full(n, -1, np.int64)
        bary = np.zeros((n, 3))
        points = np.zeros((n, 3))
        normals = np.zeros((n, 3))
        if n == 0:
            return hit, face, bary, points, normals
        tri, ray, loc = self._intersector.intersects_id(
            origins, directions, multiple_hits=False, return_locations=True
        )
        hit[ray] = True
        face[ray] = tri
        points[ray] = loc
        b = trimesh.triangles.points_to_barycentric(self._triangles[tri], loc)
        b = np.clip(np.nan_to_num(b, nan=1.0 / 3), 0.0, 1.0)
        bary[ray] = b / np.maximum(b.sum(axis=1, keepdims=True), 1e-12)
        nrm = self._face_normals[tri]
        facing = np.einsum("ij,ij->i", nrm, directions[ray]) > 0
        nrm[facing] *= -1
        normals[ray] = nrm
        return hit, face, bary, points, normals

    def smooth_normals(
        self, face: np.ndarray, bary: np.ndarray, facing: np.ndarray | None = None
    ) -> np.ndarray:
        """Vertex normals interpolated with barycentrics, unit length.

        Vertex normals are area-weighted and welded by position, so UV seams leave no crease.
        With `facing` (N, 3) normals given (e.g. from `cast`), each result is flipped to the
        same side as its facing normal. Entries with face -1 are zero.
        """
        if self._vertex_normals is None:
            v = self.mesh.vertices
            _, weld = np.unique(np.round(v, 9), axis=0, return_inverse=True)
            weld = weld.reshape(-1)
            t = self._triangles
            area_normals = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
            acc = np.zeros((weld.max() + 1, 3))
            for k in range(3):
                np.add.at(acc, weld[self.mesh.faces[:, k]], area_normals)
            vn = acc[weld]
            self._vertex_normals = vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)
        face = np.asarray(face, np.int64).reshape(-1)
        ok = face >= 0
        out = np.zeros((len(face), 3))
        corners = self._vertex_normals[self.mesh.faces[face[ok]]]
        n = np.einsum("ij,ijk->ik", np.asarray(bary).reshape(-1, 3)[ok], corners)
        if facing is not None:
            flip = np.einsum("ij,ij->i", n, np.asarray(facing).reshape(-1, 3)[ok]) < 0
            n[flip] *= -1
        out[ok] = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        return out


@dataclass
class GBuffer:
    """Per-pixel first-hit geometry of one view. Pixels with mask False hold zeros (face -1).

    `normal` is the geometric face normal turned towards the camera; `smooth_normal` the
    interpolated vertex normal on the same side; `depth` the distance along the view axis.
    """

    mask: np.ndarray  # (H, W) bool
    points: np.ndarray  # (H, W, 3) float64
    face: np.ndarray  # (H, W) int64
    bary: np.ndarray  # (H, W, 3) float64
    normal: np.ndarray  # (H, W, 3) float64
    depth: np.ndarray  # (H, W) float64
    smooth_normal: np.ndarray | None = None  # (H, W, 3) float64


def gbuffer(mesh_or_caster: Mesh | RayCaster, camera: Camera) -> GBuffer:
    """Cast one ray per pixel and return the first-hit G-buffer."""
    caster = mesh_or_caster if isinstance(mesh_or_caster, RayCaster) else RayCaster(mesh_or_caster)
    h, w = camera.height, camera.width
    origins, directions = camera.rays()
    hit, face, bary, points, normals = caster.cast(origins, directions)
    forward = camera.basis()[2]
    depth = np.where(hit, (points - camera.position) @ forward, 0.0)
    smooth = caster.smooth_normals(face, bary, facing=normals)
    return GBuffer(
        mask=hit.reshape(h, w),
        points=points.reshape(h, w, 3),
        face=face.reshape(h, w),
        bary=bary.reshape(h, w, 3),
        normal=normals.reshape(h, w, 3),
        depth=depth.reshape(h, w),
        smooth_normal=smooth.reshape(h, w, 3),
    )


# ---------------------------------------------------------------------------------------------
# albedo


def _rgb8(image: np.ndarray) -> np.ndarray:
    """(H, W, 3) view of a grey, grey+alpha, RGB or RGBA image; alpha is dropped."""
    image = np.asarray(image)
    if image.ndim == 2:
        image = image[..., None]
    if image.ndim != 3 or image.shape[2] == 0:
        raise ValueError(f"texture must be (H, W, C), got shape {image.shape}")
    return image[..., :3] if image.shape[2] >= 3 else np.repeat(image[..., :1], 3, axis=2)


def sample_texture(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup with wrap (repeat) addressing.

    image (H, W, C) uint8, uv (N, 2) in the trimesh/OpenGL convention (v up; texel centres at
    ((i + 0.5) / W, 1 - (j + 0.5) / H)). Returns (N, 3) float32 in [0, 1], still sRGB-encoded
    (filtering happens on encoded values, as GL does on a plain RGB8 texture).
    """
    rgb = _rgb8(image)
    h, w = rgb.shape[:2]
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    x = uv[:, 0] * w - 0.5
    y = (1.0 - uv[:, 1]) * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0 = x0.astype(np.int64) % w
    y0 = y0.astype(np.int64) % h
    x1, y1 = (x0 + 1) % w, (y0 + 1) % h
    top = rgb[y0, x0] * (1 - fx) + rgb[y0, x1] * fx
    bottom = rgb[y1, x0] * (1 - fx) + rgb[y1, x1] * fx
    return ((top * (1 - fy) + bottom * fy) / 255.0).astype(np.float32)


def albedo(mesh: Mesh, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Display (sRGB) base colour (N, 3) float32 in [0, 1] at surface points (face, bary).

    Each face's material supplies a linear factor and, when the mesh has UVs, an sRGB texture
    sampled bilinearly with wrap; vertex colours (linear) are interpolated and multiplied in.
    """
    face = np.asarray(face, np.int64).reshape(-1)
    bary = np.asarray(bary, np.float64).reshape(-1, 3)
    if len(face) != len(bary):
        raise ValueError(f"face ({len(face)}) and bary ({len(bary)}) differ in length")
    if len(face) and (face.min() < 0 or face.max() >= len(mesh.faces)):
        raise ValueError(f"face ids must lie in [0, {len(mesh.faces)}); pass hits only")
    corners = mesh.faces[face]  # (N, 3) vertex ids
    linear = np.ones((len(face), 3), np.float64)
    mat_of = mesh.face_material[face]
    for mi in np.unique(mat_of):
        if not 0 <= mi < len(mesh.materials):
            raise ValueError(f"face_material index {mi} has no material ({len(mesh.materials)} defined)")
        mat = mesh.materials[mi]
        sel = np.flatnonzero(mat_of == mi)
        colour = np.broadcast_to(np.asarray(mat.factor, np.float64).reshape(-1)[:3], (len(sel), 3))
        if mat.image is not None and mesh.uv is not None:
            uv = np.einsum("ij,ijk->ik", bary[sel], mesh.uv[corners[sel]].astype(np.float64))
            colour = colour * srgb_to_linear(sample_texture(mat.image, uv).astype(np.float64))
        linear[sel] = colour
    if mesh.colors is not None:
        linear *= np.einsum("ij,ijk->ik", bary, mesh.colors[corners][..., :3].astype(np.float64))
    return linear_to_srgb(linear).astype(np.float32)


def _pyrender():
    """Import pyrender on the OSMesa platform (set before OpenGL is first imported)."""
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    import pyrender

    return pyrender


_OFFSCREEN: dict = {}


def _offscreen(pyrender, width: int, height: int):
    """One OffscreenRenderer kept alive for the latest image size: pyrender caches compiled
    shaders per renderer, and compiling them dominates the cost of a fresh one."""
    key = (width, height)
    if key not in _OFFSCREEN:
        for old in _OFFSCREEN.values():
            old.delete()
        _OFFSCREEN.clear()
        _OFFSCREEN[key] = pyrender.OffscreenRenderer(width, height)
    return _OFFSCREEN[key]


def _pyrender_camera(pyrender, camera: Camera):
    far = float(np.linalg.norm(camera.position - camera.target)) + 10.0
    if camera.orthographic:
        hw = camera.ortho_extent / 2
        ymag = hw * camera.height / camera.width
        return pyrender.OrthographicCamera(xmag=hw, ymag=ymag, znear=0.01, zfar=far)
    return pyrender.PerspectiveCamera(
        yfov=np.radians(camera.fov_deg), aspectRatio=camera.width / camera.height, znear=0.01, zfar=far
    )


def _key_light_pose(camera: Camera) -> np.ndarray:
    """Light travelling along the view, tilted to come from above and a little to the left."""
    right, up, forward = camera.basis()
    d = forward - 0.5 * up + 0.3 * right
    d /= np.linalg.norm(d)
    return Camera(position=camera.position, target=camera.position + d, up=up).pose()


def preview(mesh: Mesh, camera: Camera, colors: np.ndarray | None = None) -> np.ndarray:
    """Shaded picture (H, W, 3) uint8 for people: flat shading, a key light and ambient light
    over a white background.

    Colours come from `colors` ((V, 3) display sRGB, float in [0, 1] or uint8) if given, else
    from the mesh's own materials (texture * factor * vertex colours, as glTF), else grey.
    Faces are lit on the side facing the camera, so inconsistent winding does not show.
    """
    pyrender = _pyrender()

    if colors is not None:
        colors = np.asarray(colors)
        if colors.ndim != 2 or colors.shape[0] != len(mesh.vertices) or colors.shape[1] not in (3, 4):
            raise ValueError(f"colors must be (V, 3) with V={len(mesh.vertices)}, got shape {colors.shape}")
        colors = colors[:, :3] / 255.0 if np.issubdtype(colors.dtype, np.integer) else colors[:, :3]
        vertex_linear = srgb_to_linear(colors.astype(np.float32))
    elif mesh.colors is not None:
        vertex_linear = np.asarray(mesh.colors, np.float32)[:, :3]
    else:
        vertex_linear = None

    tri = mesh.vertices[mesh.faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-12)
    if camera.orthographic:
        towards = np.broadcast_to(-camera.basis()[2], fn.shape)
    else:
        towards = camera.position - tri.mean(axis=1)
    fn[np.einsum("ij,ij->i", fn, towards) < 0] *= -1

    scene = pyrender.Scene(bg_color=[1.0, 1.0, 1.0, 1.0], ambient_light=[0.35, 0.35, 0.35])
    grey = float(srgb_to_linear(np.float64(PREVIEW_GREY)))
    for mi, mat in enumerate(mesh.materials):
        sel = np.flatnonzero(mesh.face_material == mi)
        if sel.size == 0:
            continue
        corners = mesh.faces[sel].reshape(-1)
        kwargs = dict(
            positions=tri[sel].reshape(-1, 3).astype(np.float32),
            normals=np.repeat(fn[sel], 3, axis=0).astype(np.float32),
        )
        factor = np.ones(4, np.float32)
        texture = None
        if colors is not None:
            kwargs["color_0"] = vertex_linear[corners]
        elif mesh.has_appearance:
            factor[:3] = np.asarray(mat.factor, np.float32).reshape(-1)[:3]
            if vertex_linear is not None:
                kwargs["color_0"] = vertex_linear[corners]
            if mat.image is not None and mesh.uv is not None:
                kwargs["texcoord_0"] = mesh.uv[corners].astype(np.float32)
                texture = pyrender.Texture(
                    source=np.ascontiguousarray(_rgb8(mat.image)),
                    source_channels="RGB",
                    sampler=pyrender.Sampler(),
                )
        else:
            factor[:3] = grey
        material = pyrender.MetallicRoughnessMaterial(
            baseColorFactor=factor,
            baseColorTexture=texture,
            metallicFactor=0.0,
            roughnessFactor=1.0,
            doubleSided=True,
        )
        scene.add(pyrender.Mesh([pyrender.Primitive(material=material, **kwargs)]))

    scene.add(_pyrender_camera(pyrender, camera), pose=camera.pose())
    scene.add(pyrender.DirectionalLight(color=np.ones(3), intensity=2.2), pose=_key_light_pose(camera))
    color, _ = _offscreen(pyrender, camera.width, camera.height).render(scene)
    return np.ascontiguousarray(color[..., :3]).astype(np.uint8)
