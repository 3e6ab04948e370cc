"""The multi-view half of Diff3F, shared by `multiview`, `dino` and `diff3f`: cameras that frame
the mesh, G-buffers, the control images every backend renders, and unprojection of per-pixel
feature maps onto vertices.

Unprojection (one code path for all backends): each foreground pixel of a view resamples the
view's feature map bilinearly at the pixel centre (maps may be coarser than the G-buffer, e.g.
32 x 32 UNet features for a 512 px view), then splats that feature onto the three vertices of
the face it hit, weighted by its barycentrics. A vertex's feature is the weighted average over
all views; vertices that no view sees copy their nearest seen neighbour. The work is one sparse
(vertices x map cells) matrix per view, so a coarse map costs little however big the view.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from tritex.render.cameras import Camera, fibonacci_views
from tritex.geometry.mesh import Mesh
from tritex.render.images import GBuffer, RayCaster, gbuffer

from tritex.features.geometric import weld


def view_cameras(vertices: np.ndarray, n: int, size: int, seed: int = 0, fov_deg: float = 40.0, margin: float = 1.1):
    """Fibonacci views around the bounding-sphere centre, at the distance where the sphere
    (radius times `margin`) just fills the field of view, so no view clips the mesh whatever
    its scale or offset."""
    vertices = np.asarray(vertices, np.float64)
    centre = (vertices.min(axis=0) + vertices.max(axis=0)) / 2
    radius = max(float(np.linalg.norm(vertices - centre, axis=1).max()), 1e-9)
    distance = radius * margin / np.sin(np.radians(fov_deg) / 2)
    cams = fibonacci_views(n=n, radius=distance, size=size, seed=seed, fov_deg=fov_deg)
    return [replace(c, position=c.position + centre, target=centre) for c in cams], centre, radius


def gbuffer_views(mesh, cfg, size: int | None = None):
    """(cameras, G-buffers, bounding radius) of `cfg.views` views of `mesh`'s bare geometry."""
    cams, _, radius = view_cameras(
        mesh.vertices, cfg.views, size or cfg.view_size, cfg.seed, cfg.fov_deg, cfg.view_margin
    )
    caster = RayCaster(Mesh(mesh.vertices, mesh.faces))
    return cams, [gbuffer(caster, c) for c in cams], radius


# ---------------------------------------------------------------------------------------------
# control images (all in [0, 1], background 0 unless stated)


def _normals(gb: GBuffer) -> np.ndarray:
    return gb.smooth_normal if gb.smooth_normal is not None else gb.normal


def disparity_image(gb: GBuffer, camera: Camera, radius: float) -> np.ndarray:
    """(H, W) near-is-bright depth as depth ControlNets expect: 1 at the front of the bounding
    sphere, 0 at its back and on the background."""
    centre_dist = float(np.linalg.norm(camera.target - camera.position))
    d = 1.0 - (gb.depth - (centre_dist - radius)) / (2 * radius)
    return np.where(gb.mask, np.clip(d, 0.0, 1.0), 0.0)


def camera_normals(gb: GBuffer, camera: Camera) -> np.ndarray:
    """(H, W, 3) normals in camera space: x right, y up, z towards the viewer."""
    right, up, forward = camera.basis()
    return _normals(gb) @ np.stack([right, up, -forward], axis=1)


def shaded_image(gb: GBuffer, camera: Camera) -> np.ndarray:
    """(H, W) Lambert shading under a head light (cosine between normal and view axis)."""
    return np.where(gb.mask, np.clip(camera_normals(gb, camera)[..., 2], 0.0, 1.0), 0.0)


def normal_image(gb: GBuffer, camera: Camera) -> np.ndarray:
    """(H, W, 3) colour-coded normals in the ScanNet/BAE convention of normal-BAE ControlNets:
    red grows towards the left, green upwards, blue towards the viewer; background black."""
    n = camera_normals(gb, camera)
    rgb = np.stack([1 - n[..., 0], 1 + n[..., 1], 1 + n[..., 2]], axis=-1) / 2
    return np.where(gb.mask[..., None], np.clip(rgb, 0.0, 1.0), 0.0)


# ---------------------------------------------------------------------------------------------
# unprojection


def bilinear_cells(rows: np.ndarray, cols: np.ndarray, full_hw: tuple[int, int], map_hw: tuple[int, int]):
    """Bilinear resampling of an (h, w) map at the centres of pixels (rows, cols) of an (H, W)
    image (half-pixel aligned, edges clamped). Returns (cell ids (N, 4) into the flattened map,
    weights (N, 4) summing to 1)."""
    (H, W), (h, w) = full_hw, map_hw
    y = np.clip((np.asarray(rows) + 0.5) * h / H - 0.5, 0, h - 1)
    x = np.clip((np.asarray(cols) + 0.5) * w / W - 0.5, 0, w - 1)
    y0, x0 = np.floor(y).astype(np.int64), np.floor(x).astype(np.int64)
    y1, x1 = np.minimum(y0 + 1, h - 1), np.minimum(x0 + 1, w - 1)
    fy, fx = y - y0, x - x0
    cells = np.stack([y0 * w + x0, y0 * w + x1, y1 * w + x0, y1 * w + x1], axis=1)
    weights = np.stack([(1 - fy) * (1 - fx), (1 - fy) * fx, fy * (1 - fx), fy * fx], axis=1)
    return cells, weights


def unproject_to_vertices(view_features, gbuffers, mesh, return_seen: bool = False):
    """Average per-pixel features of several views onto the mesh's vertices.

    view_features: per view an (h, w, C) array (numpy or torch), any resolution;
    gbuffers: the matching G-buffers; mesh: anything with `vertices` and `faces` (the mesh the
    G-buffers were cast against). Returns (V, C) float32, and with `return_seen` also a (V,)
    bool mask of the vertices some view saw (the others hold their nearest seen neighbour's
    value). Seam copies of a vertex are welded first, so they get identical features.
    """
    if len(view_features) != len(gbuffers):
        raise ValueError(f"{len(view_features)} feature maps for {len(gbuffers)} G-buffers")
    if not view_features:
        raise ValueError("no views to unproject")
    welded, _, index = weld(mesh.vertices, mesh.faces)
    corners = index[np.asarray(mesh.faces, np.int64)]
    n = len(welded)
    acc = None
    weight = np.zeros(n)
    for feat, gb in zip(view_features, gbuffers):
        feat = np.asarray(feat.detach().cpu().float() if hasattr(feat, "detach") else feat, np.float32)
        if feat.ndim != 3:
            raise ValueError(f"feature maps must be (h, w, C), got shape {feat.shape}")
        h, w, c = feat.shape
        if acc is None:
            acc = np.zeros((n, c), np.float32)
        elif c != acc.shape[1]:
            raise ValueError(f"feature maps differ in channels: {c} vs {acc.shape[1]}")
        rows, cols = np.nonzero(gb.mask)
        if len(rows) == 0:
            continue
        cells, cw = bilinear_cells(rows, cols, gb.mask.shape, (h, w))
        verts = corners[gb.face[rows, cols]]  # (N, 3)
        bary = gb.bary[rows, cols]  # (N, 3)
        data = (bary[:, :, None] * cw[:, None, :]).astype(np.float32).ravel()
        r = np.broadcast_to(verts[:, :, None], (len(rows), 3, 4)).ravel()
        k = np.broadcast_to(cells[:, None, :], (len(rows), 3, 4)).ravel()
        splat = sp.csr_matrix((data, (r, k)), shape=(n, h * w))
        acc += splat @ feat.reshape(h * w, c)
        weight += np.bincount(verts.ravel(), weights=bary.ravel(), minlength=n)
    seen = weight > 1e-12
    if not seen.any():
        raise ValueError("no view sees the mesh: every G-buffer is empty")
    out = np.zeros_like(acc)
    out[seen] = acc[seen] / weight[seen, None].astype(np.float32)
    if not seen.all():
        _, nearest = cKDTree(welded[seen]).query(welded[~seen])
        out[~seen] = out[seen][nearest]
    if return_seen:
        return out[index], seen[index]
    return out[index]
