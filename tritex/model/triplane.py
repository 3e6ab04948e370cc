"""Triplane projection of per-vertex features, and THE sampling convention.

Three axis-aligned planes cover [-BOUND, BOUND]^2 each: XY, XZ and YZ (`PLANE_AXES`); the axis a
plane lacks is the direction its rays travel. A plane is stored as an image (C, H, W) whose width
runs along the plane's first axis and whose height runs along its second:

    pixel (row j, col i)  <->  u = -BOUND + (i + 0.5) * 2 BOUND / R   (axis PLANE_AXES[k][0])
                               v = -BOUND + (j + 0.5) * 2 BOUND / R   (axis PLANE_AXES[k][1])

which is exactly what `torch.nn.functional.grid_sample(align_corners=False)` reads for grid
x = u / BOUND, y = v / BOUND. `project` writes planes that way and `sample` reads them that way;
the model and the tests use nothing else.

Channels of each projected plane, for D-dimensional vertex features:
    [0, D)      first hit of rays travelling towards +w (the surface nearest the -w side)
    [D, 2D)     first hit of rays travelling towards -w (the surface nearest the +w side)
    [2D, 2D+P)  positional encoding of (u, v), P = 4 * pe_frequencies, on every pixel
Pixels no ray hits hold zero features.

The projection runs at every training step on an augmented (moved) mesh, so it is built for
speed: one embree BVH for the untransformed mesh, rays mapped into the mesh's frame by the
inverse transform (first hits and barycentrics are invariant under affine maps), rays only inside
the mesh's projected bounding box, and opposite rays only where the forward ray hit.
"""

from __future__ import annotations

import functools

import numpy as np

from tritex.config.settings import CPU

BOUND = 1.0
PLANE_AXES = ((0, 1), (0, 2), (1, 2))
PLANE_NAMES = ("xy", "xz", "yz")
DEFAULT_PE_FREQUENCIES = CPU.triplane.pe_frequencies


def ray_axis(plane: int) -> int:
    """The axis a plane lacks: its rays travel along it."""
    return 3 - sum(PLANE_AXES[plane])


def pe_channels(pe_frequencies: int) -> int:
    return 4 * pe_frequencies


def pixel_centres(resolution: int) -> np.ndarray:
    """Plane coordinate of each pixel centre along one axis, (R,) float64."""
    step = 2.0 * BOUND / resolution
    return -BOUND + (np.arange(resolution) + 0.5) * step


@functools.lru_cache(maxsize=8)
def _positional_encoding(resolution: int, pe_frequencies: int) -> np.ndarray:
    pe = positional_encoding_uv(pixel_centres(resolution), pixel_centres(resolution), pe_frequencies)
    pe.setflags(write=False)
    return pe


def positional_encoding_uv(u: np.ndarray, v: np.ndarray, pe_frequencies: int) -> np.ndarray:
    """(4F, len(v), len(u)) float32: for k < F, [sin, cos](2^k pi u) then [sin, cos](2^k pi v).

    The features come from 32x32 views and carry little spatial detail; the encoding gives the
    network where a pixel is.
    """
    uu, vv = np.meshgrid(np.asarray(u, np.float64), np.asarray(v, np.float64), indexing="xy")
    out = []
    for k in range(pe_frequencies):
        w = (2.0**k) * np.pi / BOUND
        out += [np.sin(w * uu), np.cos(w * uu), np.sin(w * vv), np.cos(w * vv)]
    if not out:
        return np.zeros((0, len(v), len(u)), np.float32)
    return np.stack(out).astype(np.float32)


class PlaneCaster:
    """First-hit ray queries with barycentrics on one fixed mesh; build once, reuse every step.

    `intersector` may be any object with trimesh's `intersects_first` or `intersects_id`
    (e.g. a `trimesh.ray.ray_pyembree.RayMeshIntersector`) built on the same vertices and faces.
    """

    def __init__(self, vertices, faces, intersector=None):
        self.vertices = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.ascontiguousarray(faces, dtype=np.int64).reshape(-1, 3)
        if len(self.faces) == 0:
            raise ValueError("PlaneCaster: mesh has no faces")
        if self.faces.min() < 0 or self.faces.max() >= len(self.vertices):
            raise ValueError("PlaneCaster: face indices out of range of the vertices")
        if intersector is None:
            import trimesh
            from trimesh.ray.ray_pyembree import RayMeshIntersector

            intersector = RayMeshIntersector(trimesh.Trimesh(self.vertices, self.faces, process=False))
        self.intersector = intersector
        tri = self.vertices[self.faces]
        self._a = tri[:, 0]
        self._e1 = tri[:, 1] - tri[:, 0]
        self._e2 = tri[:, 2] - tri[:, 0]

    def first_faces(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """(N,) int64 index of the first face each ray hits, -1 on a miss."""
        if hasattr(self.intersector, "intersects_first"):
            return np.asarray(self.intersector.intersects_first(origins, directions), np.int64)
        tri, ray = self.intersector.intersects_id(origins, directions, multiple_hits=False)
        face = np.full(len(origins), -1, np.int64)
        face[np.asarray(ray, np.int64)] = np.asarray(tri, np.int64)
        return face

    def barycentrics(self, face: np.ndarray, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """(N, 3) barycentrics of where each ray meets the plane of its hit face (Moller-Trumbore).

        Equivalent to `trimesh.triangles.points_to_barycentric` at the hit location, without
        computing the location first.
        """
        e1, e2 = self._e1[face], self._e2[face]
        s = origins - self._a[face]
        p = np.cross(directions, e2)
        det = np.einsum("ij,ij->i", e1, p)
        q = np.cross(s, e1)
        safe = np.abs(det) > 1e-30
        inv = np.where(safe, 1.0 / np.where(safe, det, 1.0), 0.0)
        b1 = np.einsum("ij,ij->i", s, p) * inv
        b2 = np.einsum("ij,ij->i", directions, q) * inv
        bary = np.stack([1.0 - b1 - b2, b1, b2], axis=1)
        bary[~safe] = 1.0 / 3.0
        np.clip(bary, 0.0, 1.0, out=bary)
        bary /= bary.sum(axis=1, keepdims=True)
        return bary

    def cast(self, origins: np.ndarray, directions: np.ndarray):
        """First hits: (face (N,) int64 with -1 on a miss, bary (N, 3) float64, zero on a miss)."""
        face = self.first_faces(origins, directions)
        bary = np.zeros((len(face), 3))
        hit = face >= 0
        if hit.any():
            bary[hit] = self.barycentrics(face[hit], origins[hit], directions[hit])
        return face, bary


def _check_transform(transform) -> np.ndarray | None:
    if transform is None:
        return None
    t = np.asarray(transform, np.float64)
    if t.shape != (4, 4):
        raise ValueError(f"transform must be a 4x4 matrix, got shape {t.shape}")
    if not np.allclose(t[3], (0, 0, 0, 1)):
        raise ValueError("transform must be affine (last row 0 0 0 1)")
    if abs(np.linalg.det(t[:3, :3])) < 1e-12:
        raise ValueError("transform is singular")
    return t


def cast_planes(caster: PlaneCaster, resolution: int, transform=None):
    """Hits of the orthographic plane rays on the mesh transformed by `transform`.

    Returns (face (3, 2, R, R) int64, -1 where empty; bary (3, 2, R, R, 3) float32), with
    index [plane, direction, row, col]; direction 0 travels towards +w, direction 1 towards -w.
    """
    if int(resolution) != resolution or resolution < 1:
        raise ValueError(f"resolution must be a positive integer, got {resolution!r}")
    R = int(resolution)
    t = _check_transform(transform)
    if t is None:
        world = caster.vertices
        to_local = np.eye(4)
    else:
        world = caster.vertices @ t[:3, :3].T + t[:3, 3]
        to_local = np.linalg.inv(t)
    lo, hi = world.min(axis=0), world.max(axis=0)
    margin = 1e-3 * (1.0 + float((hi - lo).max()))
    centres = pixel_centres(R)
    step = 2.0 * BOUND / R

    face_out = np.full((3, 2, R, R), -1, np.int64)
    bary_out = np.zeros((3, 2, R, R, 3), np.float32)
    for k, (a0, a1) in enumerate(PLANE_AXES):
        w = ray_axis(k)
        # Only pixels whose centre lies inside the mesh's projected bounding box can be hit.
        i0, i1 = np.searchsorted(centres, [lo[a0] - step, hi[a0] + step])
        j0, j1 = np.searchsorted(centres, [lo[a1] - step, hi[a1] + step])
        if i1 <= i0 or j1 <= j0:
            continue
        cols, rows = np.meshgrid(np.arange(i0, i1), np.arange(j0, j1), indexing="xy")
        cols, rows = cols.ravel(), rows.ravel()
        n = len(cols)
        origins = np.empty((n, 3))
        origins[:, a0] = centres[cols]
        origins[:, a1] = centres[rows]
        for direction, (start, sign) in enumerate(((lo[w] - margin, 1.0), (hi[w] + margin, -1.0))):
            if direction == 1:
                # A line that meets the mesh from one side meets it from the other.
                keep = face_out[k, 0, rows, cols] >= 0
                rows_d, cols_d, orig = rows[keep], cols[keep], origins[keep]
            else:
                rows_d, cols_d, orig = rows, cols, origins
            if len(orig) == 0:
                continue
            orig = orig.copy()
            orig[:, w] = start
            d = np.zeros((1, 3))
            d[0, w] = sign
            o_local = orig @ to_local[:3, :3].T + to_local[:3, 3]
            d_local = d @ to_local[:3, :3].T
            d_local /= np.linalg.norm(d_local)
            face, bary = caster.cast(o_local, np.broadcast_to(d_local, o_local.shape))
            face_out[k, direction, rows_d, cols_d] = face
            bary_out[k, direction, rows_d, cols_d] = bary
    return face_out, bary_out


def interpolate(faces: np.ndarray, features: np.ndarray, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """Barycentric interpolation of per-vertex features at hits, (N, D) float32."""
    corners = faces[face]
    b = bary.astype(np.float32)
    out = features[corners[:, 0]] * b[:, 0:1]
    out += features[corners[:, 1]] * b[:, 1:2]
    out += features[corners[:, 2]] * b[:, 2:3]
    return out


def project(
    vertices,
    faces,
    features,
    resolution: int,
    pe_frequencies: int = DEFAULT_PE_FREQUENCIES,
    caster: PlaneCaster | None = None,
    transform=None,
) -> np.ndarray:
    """Project per-vertex features onto the three planes, (3, 2D + P, R, R) float32.

    `transform` (4x4) projects the mesh transformed by it without moving or rebuilding anything:
    the features stay per-vertex. `caster` is a `PlaneCaster` (or a trimesh intersector) built
    once on the *untransformed* `vertices`/`faces`; pass it to reuse the BVH across calls.
    """
    vertices = np.asarray(vertices, np.float64).reshape(-1, 3)
    faces = np.asarray(faces, np.int64).reshape(-1, 3)
    features = np.asarray(features, np.float32)
    if features.ndim != 2 or features.shape[0] != len(vertices):
        raise ValueError(f"features must be (V, D) with V = {len(vertices)}, got shape {features.shape}")
    if pe_frequencies < 0:
        raise ValueError(f"pe_frequencies must be >= 0, got {pe_frequencies}")
    if caster is None:
        caster = PlaneCaster(vertices, faces)
    elif not isinstance(caster, PlaneCaster):
        caster = PlaneCaster(vertices, faces, intersector=caster)
    elif len(caster.faces) != len(faces) or len(caster.vertices) != len(vertices):
        raise ValueError("caster was built on a different mesh (vertex or face count differs)")

    R = int(resolution)
    D = features.shape[1]
    P = pe_channels(pe_frequencies)
    face, bary = cast_planes(caster, R, transform)
    out = np.zeros((3, 2 * D + P, R, R), np.float32)
    for k in range(3):
        for direction in range(2):
            pix = np.flatnonzero(face[k, direction] >= 0)
            if pix.size == 0:
                continue
            vals = interpolate(
                faces, features, face[k, direction].reshape(-1)[pix], bary[k, direction].reshape(-1, 3)[pix]
            )
            block = out[k, direction * D : (direction + 1) * D].reshape(D, R * R)
            block[:, pix] = vals.T
    if P:
        out[:, 2 * D :] = _positional_encoding(R, int(pe_frequencies))[None]
    return out


def sample(planes, points, padding_mode: str = "border"):
    """Bilinearly sample the three planes at 3D points: (N, 3) -> (N, 3C), planes in PLANE_AXES order.

    planes: (3, C, R, R) or batched (B, 3, C, R, R) torch tensor; points: (N, 3), or (B, N, 3) for
    batched planes (an (N, 3) array is shared across the batch). Output (N, 3C) or (B, N, 3C),
    laid out [XY channels, XZ channels, YZ channels].
    """
    import torch
    import torch.nn.functional as F

    if padding_mode not in ("zeros", "border"):
        raise ValueError(f"padding_mode must be 'zeros' or 'border', got {padding_mode!r}")
    batched = planes.dim() == 5
    if not batched:
        if planes.dim() != 4 or planes.shape[0] != 3:
            raise ValueError(f"planes must be (3, C, R, R) or (B, 3, C, R, R), got {tuple(planes.shape)}")
        planes = planes.unsqueeze(0)
        if points.dim() != 2:
            raise ValueError(f"points must be (N, 3) for unbatched planes, got {tuple(points.shape)}")
    if planes.shape[1] != 3:
        raise ValueError(f"planes must have 3 planes on dim -4, got {tuple(planes.shape)}")
    if points.shape[-1] != 3:
        raise ValueError(f"points must have 3 coordinates on the last dim, got {tuple(points.shape)}")
    B, _, C, H, W = planes.shape
    points = points.to(planes.dtype)
    if points.dim() == 2:
        points = points.unsqueeze(0).expand(B, -1, -1)
    N = points.shape[1]
    grid = torch.stack([points[..., list(ax)] for ax in PLANE_AXES], dim=1) / BOUND  # (B, 3, N, 2)
    out = F.grid_sample(
        planes.reshape(B * 3, C, H, W),
        grid.reshape(B * 3, 1, N, 2),
        mode="bilinear",
        padding_mode=padding_mode,
        align_corners=False,
    )  # (B*3, C, 1, N)
    out = out.reshape(B, 3, C, N).permute(0, 3, 1, 2).reshape(B, N, 3 * C)
    return out if batched else out[0]


def save_triplane(path, array: np.ndarray, attrs: dict | None = None) -> None:
    """Write a projected triplane as HDF5 dataset `triplane` (float32) with scalar/str attrs, atomically."""
    import h5py

    from tritex.runtime.atomic import atomic_path

    array = np.asarray(array, np.float32)
    if array.ndim != 4 or array.shape[0] != 3 or array.shape[2] != array.shape[3]:
        raise ValueError(f"triplane must be (3, C, R, R), got shape {array.shape}")
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.create_dataset("triplane", data=array)
            for key, value in (attrs or {}).items():
                f.attrs[key] = value


def load_triplane(path) -> tuple[np.ndarray, dict]:
    """(triplane (3, C, R, R) float32, attrs) from `save_triplane`'s file; MeshError on a bad or unsafe file
    (read through `tritex.runtime.safe_hdf5`: nothing outside the file, no dataset before its shape is checked)."""
    from tritex.runtime.errors import MeshError
    from tritex.runtime.safe_hdf5 import dataset_shape, open_hdf5, read_array, read_attrs

    with open_hdf5(path, "triplane file") as f:
        shape = dataset_shape(f, "triplane", path)
        if len(shape) != 4 or shape[0] != 3 or shape[2] != shape[3]:
            raise MeshError(path, f"triplane has shape {shape}, expected (3, C, R, R)")
        array = np.asarray(read_array(f, "triplane", path, shape, "f"), np.float32)
        attrs = read_attrs(f)
    if not np.isfinite(array).all():
        raise MeshError(path, "triplane holds NaN or infinite values")
    return array, attrs


def project_feature_file(features_h5, out_h5, resolution: int, dims: int, pe_frequencies: int = DEFAULT_PE_FREQUENCIES):
    """The triplane of one asset's features, reduced by a PCA of that asset alone, for inspection.

    Training and transfer rebuild triplanes with the model's own PCA (fitted on the source and
    its variants), so this file is a per-asset artefact for reports and debugging.
    """
    from tritex.features.pca import fit_pca
    from tritex.features.store import read_features

    f = read_features(features_h5)
    pca = fit_pca([f.features], dims)
    planes = project(f.vertices, f.faces, pca.apply(f.features), resolution, pe_frequencies)
    save_triplane(out_h5, planes, {"features": str(features_h5), "dims": int(pca.dims), "pe_frequencies": int(pe_frequencies), "resolution": int(resolution)})
    return planes
