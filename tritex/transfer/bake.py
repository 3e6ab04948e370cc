"""Bake a colour field into a texture: UV atlas, texel rasterisation, gutter dilation, GLB export.

The colour field is any function from 3D points to display sRGB colours (the trained network).
Baking rasterises every triangle in UV space, finds the 3D point under each texel centre, asks the
field for its colour there and dilates the result into the empty texels around the islands, so
bilinear filtering and mip-mapping do not pull background into the surface.

Texel convention (the one `tritex.render.images` samples with): `Mesh.uv` has v up, texel (row r, col c)
of an H x W image has its centre at u = (c + 0.5) / W, v = 1 - (r + 0.5) / H. In "pixel
coordinates" x = u W - 0.5, y = (1 - v) H - 0.5 the texel centres are the integer points, which is
where a bilinear sampler returns one texel unmixed.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np

from tritex.geometry.mesh_io import save_glb

from tritex.geometry.mesh import Material, Mesh
from tritex.geometry.stages import transformed
from tritex.runtime.progress import stage_bar
from tritex.render.images import srgb_to_linear
from tritex.config.settings import CPU, Bake

UV_MODES = ("auto", "own", "xatlas")
# Texels covered by two triangles that are not on a shared edge, as a fraction of covered texels.
MAX_OVERLAP_FRACTION = 1e-3
# How far (in texels) outside a triangle its own surface is still baked: every texel a bilinear
# lookup inside the triangle touches lies within sqrt(2) of it.
EDGE_MARGIN = 1.5
# Texel-budget per rasterisation chunk (candidate texels held in memory at once).
_CHUNK = 1 << 20

VALIDATOR_DIR = Path(__file__).resolve().parents[2] / "tools" / "gltf-validate"


class ValidatorMissing(RuntimeError):
    """node or the Khronos glTF validator is not installed."""


# ---------------------------------------------------------------------------------------------
# rasterisation


def rasterize_uv(uv: np.ndarray, faces: np.ndarray, size: int, margin: float = EDGE_MARGIN) -> dict:
    """Which triangle lies under each texel centre of a size x size image, and where.

    Returns a dict of (size, size) arrays:
      face     int64, -1 where no triangle is within `margin` texels of the texel centre;
      bary     (size, size, 3) float64 barycentrics on that face (clamped onto the triangle);
      inside   bool, the texel centre lies inside its face (not only within the margin);
      overlap  int32, how many triangles contain the texel centre strictly inside.
    A texel within reach of several triangles takes the one it lies deepest inside (or nearest).
    """
    uv = np.asarray(uv, np.float64)
    faces = np.asarray(faces, np.int64)
    h = w = int(size)
    px = np.stack([uv[:, 0] * w - 0.5, (1.0 - uv[:, 1]) * h - 0.5], axis=1)
    tri = px[faces]  # (F, 3, 2)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    area2 = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    ok = np.abs(area2) > 1e-12
    # altitude over each vertex's opposite edge: barycentric * altitude = distance to that edge
    edge_len = np.stack(
        [np.linalg.norm(c - b, axis=1), np.linalg.norm(a - c, axis=1), np.linalg.norm(b - a, axis=1)], axis=1
    )
    altitude = np.abs(area2)[:, None] / np.maximum(edge_len, 1e-300)

    lo = np.ceil(tri.min(axis=1) - margin).astype(np.int64)
    hi = np.floor(tri.max(axis=1) + margin).astype(np.int64)
    lo = np.clip(lo, 0, [w - 1, h - 1])
    hi = np.clip(hi, 0, [w - 1, h - 1])
    span = np.maximum(hi - lo + 1, 0) * ok[:, None]
    count = span[:, 0] * span[:, 1]
    start = np.concatenate([[0], np.cumsum(count)])
    total = int(start[-1])

    best_score = np.full(h * w, -np.inf)
    best_face = np.full(h * w, -1, np.int64)
    overlap = np.zeros(h * w, np.int32)
    for k0 in stage_bar(range(0, total, _CHUNK), "bake: rasterise UV chunks"):
        k = np.arange(k0, min(k0 + _CHUNK, total), dtype=np.int64)
        f = np.searchsorted(start, k, side="right") - 1
        local = k - start[f]
        col = lo[f, 0] + local % span[f, 0]
        row = lo[f, 1] + local // span[f, 0]
        score = (_barycentric(a[f], b[f], c[f], area2[f], col, row) * altitude[f]).min(axis=1)
        keep = score >= -margin
        texel, score, f = row[keep] * w + col[keep], score[keep], f[keep]
        overlap += np.bincount(texel[score > 1e-6], minlength=h * w).astype(np.int32)
        # keep the candidate each texel lies deepest inside (ties are shared edges: same point)
        np.maximum.at(best_score, texel, score)
        win = score >= best_score[texel]
        best_face[texel[win]] = f[win]

    bary = np.zeros((h * w, 3))
    texel = np.flatnonzero(best_face >= 0)
    f = best_face[texel]
    inner = _barycentric(a[f], b[f], c[f], area2[f], texel % w, texel // w)
    inner = np.clip(inner, 0.0, None)
    bary[texel] = inner / inner.sum(axis=1, keepdims=True)
    return {
        "face": best_face.reshape(h, w),
        "bary": bary.reshape(h, w, 3),
        "inside": (best_score >= -1e-9).reshape(h, w),
        "overlap": overlap.reshape(h, w),
    }


def _barycentric(a, b, c, area2, x, y) -> np.ndarray:
    """(N, 3) barycentrics of points (x, y) in triangles (a, b, c) with signed doubled area area2;
    dividing the edge functions by the signed area makes them independent of orientation."""
    w0 = ((c[:, 0] - b[:, 0]) * (y - b[:, 1]) - (c[:, 1] - b[:, 1]) * (x - b[:, 0])) / area2
    w1 = ((a[:, 0] - c[:, 0]) * (y - c[:, 1]) - (a[:, 1] - c[:, 1]) * (x - c[:, 0])) / area2
    return np.stack([w0, w1, 1.0 - w0 - w1], axis=1)


# ---------------------------------------------------------------------------------------------
# UV choice


def own_uv_problem(mesh: Mesh, size: int) -> str | None:
    """Why the mesh's own UVs cannot hold a baked texture of size x size, or None when they can.

    Usable UVs are present, finite, inside [0, 1] (no wrapping), give every triangle with surface
    area some UV area, and do not overlap: texels inside two triangles (shared edges aside) stay
    below MAX_OVERLAP_FRACTION of the covered texels at the bake resolution.
    """
    return _check_own_uvs(mesh, size)[0]


def _check_own_uvs(mesh: Mesh, size: int) -> tuple[str | None, dict | None]:
    """(problem or None, the UV rasterisation when it got that far)."""
    uv = mesh.uv
    if uv is None:
        return "mesh has no UVs", None
    uv = np.asarray(uv, np.float64)
    if uv.shape != (len(mesh.vertices), 2):
        return f"UV array has shape {uv.shape}, expected ({len(mesh.vertices)}, 2)", None
    if not np.all(np.isfinite(uv)):
        return "UVs contain NaN or infinite values", None
    if uv.min() < -1e-4 or uv.max() > 1 + 1e-4:
        return f"UVs leave [0, 1] (range {uv.min():.4f} .. {uv.max():.4f}); wrapped UVs cannot be baked", None
    t = uv[mesh.faces]
    e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
    uv_area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    p = mesh.vertices[mesh.faces]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    flat = uv_area < 1e-12
    if area.sum() > 0 and area[flat].sum() > 1e-3 * area.sum():
        return f"{int(flat.sum())} faces have no UV area", None
    raster = rasterize_uv(uv, mesh.faces, size)
    covered = int((raster["overlap"] > 0).sum())
    if covered == 0:
        return "UV triangles cover no texel centre", raster
    doubled = int((raster["overlap"] > 1).sum())
    if doubled > MAX_OVERLAP_FRACTION * covered:
        return f"UV triangles overlap ({doubled} of {covered} covered texels lie in two or more)", raster
    return None, raster


def xatlas_uvs(mesh: Mesh, size: int, padding: int) -> Mesh:
    """A copy of the geometry with a fresh xatlas atlas packed for a size x size texture.

    Vertices are split along chart seams (`vertices[vmapping]`); positions keep float64.
    """
    import xatlas

    atlas = xatlas.Atlas()
    atlas.add_mesh(mesh.vertices.astype(np.float32), mesh.faces.astype(np.uint32))
    pack = xatlas.PackOptions()
    pack.resolution = int(size)
    pack.padding = int(padding)
    pack.bilinear = True
    atlas.generate(xatlas.ChartOptions(), pack)
    if atlas.atlas_count != 1:
        raise ValueError(f"xatlas packed the mesh into {atlas.atlas_count} atlases, expected 1")
    vmapping, indices, uvs = atlas[0]
    if indices.shape != mesh.faces.shape:
        raise ValueError(f"xatlas returned {len(indices)} faces for {len(mesh.faces)}")
    return Mesh(
        mesh.vertices[vmapping.astype(np.int64)],
        indices.astype(np.int64),
        uv=np.asarray(uvs, np.float32),
    )


def _uv_mesh_and_raster(mesh: Mesh, size: int, uv_mode: str, gutter: int) -> tuple[Mesh, dict]:
    if uv_mode in ("auto", "own"):
        problem, raster = _check_own_uvs(mesh, size)
        if problem is None:
            return Mesh(mesh.vertices.copy(), mesh.faces.copy(), uv=np.array(mesh.uv, np.float32)), raster
        if uv_mode == "own":
            raise ValueError(f"uv_mode='own' but the mesh's UVs are unusable: {problem}")
    atlas = xatlas_uvs(mesh, size, padding=max(gutter, 2))
    return atlas, rasterize_uv(atlas.uv, atlas.faces, size)


# ---------------------------------------------------------------------------------------------
# baking


def query_colors(color_fn, points: np.ndarray, batch_size: int = 65536) -> np.ndarray:
    """color_fn over `points` in batches, checked to be (N, 3) finite, clipped to [0, 1]."""
    out = np.empty((len(points), 3), np.float32)
    for i in stage_bar(range(0, len(points), batch_size), "bake: colour texels"):
        chunk = points[i : i + batch_size]
        col = np.asarray(color_fn(chunk), np.float32)
        if col.shape != (len(chunk), 3):
            raise ValueError(f"color_fn returned shape {col.shape} for {len(chunk)} points, expected ({len(chunk)}, 3)")
        if not np.all(np.isfinite(col)):
            raise ValueError("color_fn returned NaN or infinite colours")
        out[i : i + batch_size] = col
    return np.clip(out, 0.0, 1.0)


def dilate(image: np.ndarray, filled: np.ndarray, iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """Push colours into empty texels: each pass fills every empty texel that has a filled
    8-neighbour with their mean. Stops early when nothing is left to fill."""
    image = image.copy()
    filled = filled.copy()
    h, w = filled.shape
    for _ in range(int(iterations)):
        if filled.all():
            break
        pad_img = np.pad(image * filled[..., None], ((1, 1), (1, 1), (0, 0)))
        pad_mask = np.pad(filled.astype(np.float32), 1)
        total = np.zeros_like(image)
        count = np.zeros((h, w), np.float32)
        for dy in (0, 1, 2):
            for dx in (0, 1, 2):
                if dy == 1 and dx == 1:
                    continue
                total += pad_img[dy : dy + h, dx : dx + w]
                count += pad_mask[dy : dy + h, dx : dx + w]
        grow = ~filled & (count > 0)
        image[grow] = total[grow] / count[grow, None]
        filled = filled | grow
    return image, filled


def bake_texture(
    mesh: Mesh, color_fn, size: int = CPU.bake.size, uv_mode: str = CPU.bake.uv_mode, gutter: int = CPU.bake.gutter,
    batch_size: int = 65536,
) -> Mesh:
    """A new mesh with one material whose sRGB texture holds `color_fn` over the surface.

    color_fn(points (N, 3) float64) -> (N, 3) display sRGB colours in [0, 1]. The mesh's own UVs
    are used when `own_uv_problem` finds none (uv_mode "auto") or always ("own", which raises
    otherwise); "xatlas" always builds a new atlas. Texels beyond the islands get `gutter` passes of
    dilation and the mean colour after that.
    """
    if uv_mode not in UV_MODES:
        raise ValueError(f"uv_mode must be one of {UV_MODES}, got {uv_mode!r}")
    if int(size) != size or size < 2:
        raise ValueError(f"size must be an integer >= 2, got {size!r}")
    if int(gutter) != gutter or gutter < 0:
        raise ValueError(f"gutter must be a non-negative integer, got {gutter!r}")
    if len(mesh.faces) == 0:
        raise ValueError("mesh has no faces")
    size, gutter = int(size), int(gutter)
    out, raster = _uv_mesh_and_raster(mesh, size, uv_mode, gutter)

    face, bary = raster["face"], raster["bary"]
    covered = face >= 0
    corners = out.vertices[out.faces[face[covered]]]  # (N, 3, 3)
    points = np.einsum("nk,nkd->nd", bary[covered], corners)
    image = np.zeros((size, size, 3), np.float32)
    image[covered] = query_colors(color_fn, points, batch_size)

    image, filled = dilate(image, covered, gutter)
    if not filled.all():
        image[~filled] = image[filled].mean(axis=0)
    texture = np.clip(np.round(image * 255.0), 0, 255).astype(np.uint8)
    out.materials = [Material(image=texture, factor=np.ones(4, np.float32), name="baked")]
    out.face_material = np.zeros(len(out.faces), np.int32)
    return out


def bake_vertex_colors(mesh: Mesh, color_fn, batch_size: int = 65536) -> Mesh:
    """A new mesh coloured per vertex: COLOR_0 = srgb_to_linear(color_fn(vertices)), alpha 1."""
    col = srgb_to_linear(query_colors(color_fn, mesh.vertices, batch_size))
    rgba = np.concatenate([col, np.ones((len(col), 1), np.float32)], axis=1)
    return Mesh(mesh.vertices.copy(), mesh.faces.copy(), colors=rgba)


# ---------------------------------------------------------------------------------------------
# export and validation


def export_glb(mesh: Mesh, path, transform=None, record: dict | None = None) -> None:
    """Write `mesh` as GLB (atomically), first moving it by the 4x4 affine `transform` if given,
    e.g. the inverse of the normalisation so results land in the target's original frame;
    `record` is its provenance (`tritex.geometry.provenance`)."""
    if transform is not None:
        t = np.asarray(transform, np.float64)
        if t.shape != (4, 4) or not np.all(np.isfinite(t)):
            raise ValueError(f"transform must be a finite 4x4 matrix, got shape {t.shape}")
        if not np.allclose(t[3], [0, 0, 0, 1]):
            raise ValueError("transform must be affine (last row 0, 0, 0, 1)")
        if abs(np.linalg.det(t[:3, :3])) < 1e-12:
            raise ValueError("transform is singular")
        mesh = transformed(mesh, t)
    save_glb(mesh, path, record)


def validate_gltf(path) -> dict:
    """The Khronos glTF validator's report on `path` (a dict; see report['issues']['numErrors']).

    Runs tools/gltf-validate/validate.js with node. Raises ValidatorMissing when node or the
    validator's node_modules are absent, ValueError when the file cannot be validated at all.
    """
    node = shutil.which("node")
    if node is None:
        raise ValidatorMissing("node is not on PATH; install Node.js to validate glTF files")
    script = VALIDATOR_DIR / "validate.js"
    if not (VALIDATOR_DIR / "node_modules" / "gltf-validator").is_dir():
        raise ValidatorMissing(f"gltf-validator is not installed; run: cd {VALIDATOR_DIR} && npm ci")
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: file not found")
    proc = subprocess.run([node, str(script), str(path)], capture_output=True, text=True, timeout=300)
    if proc.returncode not in (0, 1):
        raise ValueError(f"{path}: glTF validator failed: {proc.stderr.strip() or proc.stdout.strip()}")
    return json.loads(proc.stdout)


def bake(mesh: Mesh, color_fn, settings: Bake = CPU.bake) -> Mesh:
    """A colour field baked as the `bake` section says: a texture, or per-vertex colours."""
    if settings.mode == "vertex":
        return bake_vertex_colors(mesh.bare(), color_fn)
    if settings.mode == "texture":
        return bake_texture(mesh, color_fn, size=settings.size, uv_mode=settings.uv_mode, gutter=settings.gutter)
    raise ValueError(f"unknown bake mode {settings.mode!r} (texture or vertex)")
