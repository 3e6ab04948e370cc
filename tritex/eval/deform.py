"""Ground-truth transfer benchmarks: shape changes that keep semantics, with the texture carried along.

Each deformation moves a textured mesh's geometry and keeps its appearance arrays (UVs, vertex
colours, materials) attached, so rendering the deformed mesh gives the true colours of the
target. The model only ever sees the bare geometry of the deformed mesh. Shape changes are
functions of position, so vertices split along UV or colour seams move identically and the
surface never tears. `remesh` is the exception that changes the tessellation; it re-samples
the appearance at the new vertices instead.

All functions take and return `tritex.geometry.mesh.Mesh` and are deterministic for a given seed.
`make_benchmark` writes the targets in the pipeline's normalized frame (see `renormalize`).
"""

from __future__ import annotations

import inspect
import os
import tempfile
from pathlib import Path

import numpy as np

from tritex.runtime.atomic import write_json_atomic

from tritex.runtime.errors import MeshError

from tritex.geometry.mesh_io import load_mesh, save_glb
from tritex.geometry.provenance import make_record

from tritex.geometry.mesh import Mesh
from tritex.geometry.stages import normalization_transform, transformed
from tritex.geometry.cleanup import clean

# Edge midpoints in `remesh` slide to a random point in this fraction range of their edge.
SLIDE_RANGE = (0.3, 0.7)


def _bbox(vertices: np.ndarray) -> tuple[np.ndarray, float]:
    """Bounding-box centre and longest side; deformations are sized relative to these."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    extent = float((hi - lo).max())
    if extent <= 0 or not np.isfinite(extent):
        raise ValueError("mesh has zero or non-finite extent")
    return (lo + hi) / 2.0, extent


def _moved(mesh: Mesh, vertices: np.ndarray) -> Mesh:
    """A copy of `mesh` with new vertex positions and every appearance array kept."""
    out = mesh.copy()
    out.vertices = np.asarray(vertices, np.float64)
    return out


def renormalize(mesh: Mesh) -> Mesh:
    """Centre the bounding box at the origin and scale its longest side to 1 (the pipeline frame)."""
    return transformed(mesh, normalization_transform(mesh.vertices))


def anisotropic_scale(mesh: Mesh, factors=(1.3, 0.8, 1.0)) -> Mesh:
    """Scale each axis by its own factor about the bounding-box centre (proportions change)."""
    factors = np.asarray(factors, np.float64).reshape(-1)
    if factors.shape != (3,) or not np.all(np.isfinite(factors)) or np.any(factors <= 0):
        raise ValueError(f"factors must be three positive numbers, got {factors.tolist()}")
    centre, _ = _bbox(mesh.vertices)
    return _moved(mesh, (mesh.vertices - centre) * factors + centre)


def smooth_warp(mesh: Mesh, amplitude: float = 0.05, frequency: float = 2.0, seed: int = 0, waves: int = 3) -> Mesh:
    """Displace every point by a smooth field: a convex mix of `waves` random plane waves.

    d(p) = amplitude * L * sum_k a_k u_k sin(2 pi frequency (w_k . (p - c) / L) + phi_k), with
    L the longest side, c the box centre, unit directions u_k, w_k and weights a_k summing to 1.
    So no point moves further than amplitude * L, and the field's Jacobian has norm at most
    2 pi amplitude frequency; below 1 the map is injective (the surface cannot fold), which
    is why larger products are refused.
    """
    if amplitude < 0 or frequency < 0 or waves < 1:
        raise ValueError(f"need amplitude >= 0, frequency >= 0, waves >= 1; got {amplitude}, {frequency}, {waves}")
    stretch = 2 * np.pi * amplitude * frequency
    if stretch >= 1.0:
        raise ValueError(
            f"warp amplitude {amplitude} at frequency {frequency} could fold the surface "
            f"(2*pi*amplitude*frequency = {stretch:.2f} must stay below 1)"
        )
    rng = np.random.default_rng(seed)
    wave_dir = rng.normal(size=(waves, 3))
    wave_dir /= np.linalg.norm(wave_dir, axis=1, keepdims=True)
    disp_dir = rng.normal(size=(waves, 3))
    disp_dir /= np.linalg.norm(disp_dir, axis=1, keepdims=True)
    phase = rng.uniform(0, 2 * np.pi, size=waves)
    weight = rng.uniform(0.5, 1.0, size=waves)
    weight /= weight.sum()
    centre, extent = _bbox(mesh.vertices)
    q = (mesh.vertices - centre) / extent
    s = np.sin(2 * np.pi * frequency * (q @ wave_dir.T) + phase) * weight  # (V, waves)
    return _moved(mesh, mesh.vertices + amplitude * extent * (s @ disp_dir))


def bend(mesh: Mesh, angle_deg: float = 30.0, axis: int = 2, up: int = 1) -> Mesh:
    """Bend the mesh along `axis` onto a circular arc that turns by `angle_deg` over its length.

    The neutral line (the box centre's height along `up`) keeps its length; the cross-section
    through the box centre stays fixed and both ends rise towards +up (fall for negative
    angles). Points above the neutral line move to a smaller radius, so a bend whose radius
    is smaller than the mesh's thickness on that side would fold it and is refused.
    """
    if axis not in (0, 1, 2) or up not in (0, 1, 2) or axis == up:
        raise ValueError(f"axis and up must be two different axes in 0..2, got axis={axis}, up={up}")
    theta = np.radians(float(angle_deg))
    if abs(theta) >= 2 * np.pi:
        raise ValueError(f"bend angle must lie within (-360, 360) degrees, got {angle_deg}")
    if theta == 0:
        return mesh.copy()
    v = mesh.vertices
    lo, hi = v.min(axis=0), v.max(axis=0)
    length = float(hi[axis] - lo[axis])
    if length <= 0:
        raise ValueError(f"mesh has no extent along axis {axis}")
    s0, h0 = (lo[axis] + hi[axis]) / 2, (lo[up] + hi[up]) / 2
    radius = length / theta  # signed: negative bends towards -up
    r = radius - (v[:, up] - h0)  # signed distance from the arc's centre
    if np.any(r * np.sign(radius) <= 0):
        raise ValueError(
            f"bend of {angle_deg} degrees folds the mesh: radius {abs(radius):.3f} is not larger "
            f"than its thickness on the inner side"
        )
    phi = (v[:, axis] - s0) / radius
    out = v.copy()
    out[:, axis] = s0 + r * np.sin(phi)
    out[:, up] = h0 + radius - r * np.cos(phi)
    return _moved(mesh, out)


def small_rotation(mesh: Mesh, max_deg: float = 10.0, seed: int = 0) -> Mesh:
    """Rotate about the box centre by an angle in [max_deg / 2, max_deg] about a random axis.

    The lower bound keeps every seed a visible change of orientation, not a near-identity.
    """
    if not 0 <= max_deg <= 180:
        raise ValueError(f"max_deg must lie in [0, 180], got {max_deg}")
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.radians(rng.uniform(0.5, 1.0) * max_deg)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    rot = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)  # Rodrigues
    centre, _ = _bbox(mesh.vertices)
    return _moved(mesh, (mesh.vertices - centre) @ rot.T + centre)


def rotated_bend(mesh: Mesh, angle_deg: float = 30.0, max_deg: float = 180.0, seed: int = 0) -> Mesh:
    """`bend`, then `small_rotation` by up to `max_deg`: a deformed target in another orientation,
    to compare with the same bend unrotated."""
    return small_rotation(bend(mesh, angle_deg), max_deg, seed)


# ---------------------------------------------------------------------------------------------
# part-wise deformations: species differences, in the canonical frame (+Y up, facing +Z)
#
# Each stretches one part by `factor` and leaves the rest, blended over a band of `blend` (share of the
# longest side) by a softplus, so the map is smooth and its derivative along the stretched axis stays
# between 1 and `factor`: monotonic, so the surface cannot fold. The texture rides along, so the
# ground truth is exact. The mesh must face +Z with +Y up (the collection's canonical rotations).

X, Y, Z = 0, 1, 2


def _ramp(d: np.ndarray, width: float) -> np.ndarray:
    """softplus(d / width) * width: 0 well below 0, d well above, smooth between."""
    return width * np.logaddexp(0.0, d / width)


def _stretch_beyond(v: np.ndarray, axis: int, level: float, direction: float, factor: float, blend: float) -> np.ndarray:
    """Points beyond `level` along `direction` * `axis` moved so that their distance past it grows by `factor`."""
    if not 0.2 < factor < 5:
        raise ValueError(f"part-wise factor must lie in (0.2, 5), got {factor}")
    out = v.copy()
    out[:, axis] += direction * (factor - 1) * _ramp(direction * (v[:, axis] - level), blend)
    return out


def _extent(v: np.ndarray, axis: int) -> tuple[float, float]:
    return float(v[:, axis].min()), float(v[:, axis].max())


def longer_legs(mesh: Mesh, factor: float = 1.6, belly: float = 0.35, blend: float = 0.02) -> Mesh:
    """Everything below `belly` (share of the height from the bottom) stretched downwards by `factor`."""
    lo, hi = _extent(mesh.vertices, Y)
    return _moved(mesh, _stretch_beyond(mesh.vertices, Y, lo + belly * (hi - lo), -1.0, factor, blend))


def shorter_tail(mesh: Mesh, factor: float = 1.6, base: float = 0.25, blend: float = 0.02) -> Mesh:
    """Everything behind `base` (share of the length from the back) pressed forwards to 1 / `factor` of its length."""
    lo, hi = _extent(mesh.vertices, Z)
    return _moved(mesh, _stretch_beyond(mesh.vertices, Z, lo + base * (hi - lo), -1.0, 1.0 / factor, blend))


def longer_neck(mesh: Mesh, factor: float = 1.6, base: float = 0.7, blend: float = 0.02) -> Mesh:
    """Everything in front of `base` (share of the length) pushed forwards and up: the neck's run grows by `factor`."""
    lo, hi = _extent(mesh.vertices, Z)
    level = lo + base * (hi - lo)
    out = _stretch_beyond(mesh.vertices, Z, level, 1.0, factor, blend)
    out[:, Y] += (out[:, Z] - mesh.vertices[:, Z])  # as far up as forwards: the neck rises at 45 degrees
    return _moved(mesh, out)


def fatter_body(mesh: Mesh, factor: float = 1.5, blend: float = 0.1) -> Mesh:
    """The body widened by `factor` (lateral, +X) in its middle, back to its own width towards both ends."""
    if not 1 <= factor < 5:
        raise ValueError(f"fatter_body factor must lie in [1, 5), got {factor}")
    v = mesh.vertices
    lo, hi = _extent(v, Z)
    middle = 1 / (1 + np.exp(-((v[:, Z] - lo) / (hi - lo) - 0.2) / blend)) / (1 + np.exp(((v[:, Z] - lo) / (hi - lo) - 0.8) / blend))
    out = v.copy()
    centre = (v[:, X].min() + v[:, X].max()) / 2
    out[:, X] = centre + (v[:, X] - centre) * (1 + (factor - 1) * middle)
    return _moved(mesh, out)


def larger_head(mesh: Mesh, factor: float = 1.4, head: float = 0.25, blend: float = 0.03, axis: int = Z) -> Mesh:
    """The last `head` share along +`axis` (the front; +Y for a standing humanoid) scaled by `factor` about
    its own centre, blended into the body over `blend`."""
    if not 1 <= factor < 3:
        raise ValueError(f"larger_head factor must lie in [1, 3), got {factor}")
    v = mesh.vertices
    lo, hi = _extent(v, axis)
    level = hi - head * (hi - lo)
    weight = 1 / (1 + np.exp(-(v[:, axis] - level) / (blend * (hi - lo))))
    part = v[v[:, axis] >= level]
    centre = (part.min(axis=0) + part.max(axis=0)) / 2
    centre[axis] = level  # grows away from the neck, not into the body
    return _moved(mesh, centre + (v - centre) * (1 + (factor - 1) * weight[:, None]))


# The part-wise deformations, and the categories whose body plan has that part.
PARTWISE = {
    "legs": (longer_legs, ("quadrupeds", "humanoids")),
    "neck": (longer_neck, ("quadrupeds", "birds")),
    "fat": (fatter_body, ("quadrupeds", "fish", "birds", "humanoids")),
    "tail": (shorter_tail, ("quadrupeds", "fish", "birds")),
    "head": (larger_head, ("quadrupeds", "fish", "birds")),
    "head_up": (lambda mesh, factor=1.4: larger_head(mesh, factor, head=0.15, axis=Y), ("humanoids",)),
}


# ---------------------------------------------------------------------------------------------
# remeshing


def _weld_ids(vertices: np.ndarray) -> np.ndarray:
    """Index of each vertex's position class (vertices split along seams share one)."""
    _, inverse = np.unique(np.round(vertices, 9), axis=0, return_inverse=True)
    return inverse.reshape(-1)


def subdivide_sliding(mesh: Mesh, seed: int = 0) -> Mesh:
    """Split every face into four at points that slide randomly along its edges.

    Each new vertex lies on an original edge and interpolates the UVs and colours of that
    edge's own endpoints, so the surface and its appearance stay exactly the same. The slide
    depends on the edge's position class only, so the copies of a seam edge get the same point.
    """
    welded = _weld_ids(mesh.vertices)
    f = mesh.faces
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])  # ab, bc, ca of every face
    unique_edges, edge_of = np.unique(np.sort(edges, axis=1), axis=0, return_inverse=True)
    wa, wb = welded[unique_edges[:, 0]], welded[unique_edges[:, 1]]
    swap = wa > wb
    first = np.where(swap, unique_edges[:, 1], unique_edges[:, 0])  # endpoint of lower position class
    second = np.where(swap, unique_edges[:, 0], unique_edges[:, 1])
    _, class_of = np.unique(np.stack([welded[first], welded[second]], axis=1), axis=0, return_inverse=True)
    class_of = class_of.reshape(-1)
    t = np.random.default_rng(seed).uniform(*SLIDE_RANGE, size=class_of.max() + 1)[class_of][:, None]

    def along(attr):
        a = np.asarray(attr, np.float64)
        return (1 - t) * a[first] + t * a[second]

    n = len(mesh.vertices)
    mid = (n + edge_of.reshape(-1)).reshape(3, -1).T  # new vertex on ab, bc, ca
    a, b, c = f.T
    faces = np.concatenate(
        [
            np.stack([a, mid[:, 0], mid[:, 2]], axis=1),
            np.stack([b, mid[:, 1], mid[:, 0]], axis=1),
            np.stack([c, mid[:, 2], mid[:, 1]], axis=1),
            mid,
        ]
    )
    return Mesh(
        np.concatenate([mesh.vertices, along(mesh.vertices)]),
        faces,
        None if mesh.uv is None else np.concatenate([mesh.uv, along(mesh.uv)]).astype(np.float32),
        None if mesh.colors is None else np.concatenate([mesh.colors, along(mesh.colors)]).astype(np.float32),
        np.tile(mesh.face_material, 4),
        list(mesh.materials),
    )


# Every parameter is passed explicitly: pymeshlab remembers values from earlier calls of
# filters that share parameter names, so defaults left out would depend on call history.
_QUADRIC = dict(
    targetperc=0.0, qualitythr=0.3, extratcoordw=1.0, preserveboundary=False, boundaryweight=1.0,
    optimalplacement=True, preservenormal=False, planarquadric=False, selected=False,
)


def _quadric_with_wedges(vertices, faces, wedge_uv, target_faces: int, carried=None):
    """pymeshlab's texture-aware quadric decimation of a mesh with per-wedge coordinates.

    Wedge seams (a vertex with different coordinates in different faces) are kept as seams.
    `carried` (V,) float values ride along with the vertices (a collapse keeps one endpoint's).
    The input goes through an OBJ file because only pymeshlab's loaders bind wedge coordinates
    to a texture, which the filter requires; the 1x1 image is a placeholder.
    Returns (vertices (V', 3), faces (F', 3), wedge_uv (3F', 2), carried (V',) or None).
    """
    import pymeshlab
    from PIL import Image

    fv = faces + 1
    ft = np.arange(1, len(wedge_uv) + 1).reshape(-1, 3)
    corners = np.stack([fv, ft], axis=2).reshape(len(faces), 6)
    ms = pymeshlab.MeshSet()
    with tempfile.TemporaryDirectory(prefix="tritex_remesh_") as tmp:
        Image.new("RGB", (1, 1)).save(os.path.join(tmp, "t.png"))
        Path(tmp, "m.mtl").write_text("newmtl m0\nmap_Kd t.png\n")
        with open(os.path.join(tmp, "m.obj"), "w") as fh:
            fh.write("mtllib m.mtl\nusemtl m0\n")
            np.savetxt(fh, vertices, fmt="v %.17g %.17g %.17g")
            np.savetxt(fh, wedge_uv, fmt="vt %.17g %.17g")
            np.savetxt(fh, corners, fmt="f %d/%d %d/%d %d/%d")
        ms.load_new_mesh(os.path.join(tmp, "m.obj"))
    loaded = ms.current_mesh()
    if loaded.vertex_number() != len(vertices) or not np.allclose(loaded.vertex_matrix(), vertices):
        raise RuntimeError("pymeshlab reordered or merged vertices while loading the remesh input")
    if carried is not None:
        loaded.add_vertex_custom_scalar_attribute(np.asarray(carried, np.float64), "carried")
    ms.meshing_decimation_quadric_edge_collapse_with_texture(targetfacenum=int(target_faces), **_QUADRIC)
    out = ms.current_mesh()
    out.compact()
    kept = None if carried is None else out.vertex_custom_scalar_attribute_array("carried")
    return out.vertex_matrix(), out.face_matrix().astype(np.int64), out.wedge_tex_coord_matrix(), kept


def _split_by_wedge(faces: np.ndarray, wedge_key: np.ndarray):
    """One output vertex per distinct (vertex, wedge key): seams become split vertices again.

    Returns (vertex id of each new vertex, its key row, new faces)."""
    rows = np.concatenate([faces.reshape(-1, 1).astype(np.float64), wedge_key], axis=1)
    unique, new_of_corner = np.unique(rows, axis=0, return_inverse=True)
    return unique[:, 0].astype(np.int64), unique[:, 1:], new_of_corner.reshape(-1, 3)


def decimate_with_appearance(mesh: Mesh, target_faces: int) -> Mesh:
    """Quadric edge-collapse decimation that keeps UVs, vertex colours and materials.

    The mesh is welded by position and its appearance discontinuities become wedge seams, which
    the texture-aware quadric preserves: the UVs themselves when there are any (material and
    colour borders are then kept split), otherwise a palette coordinate per distinct
    (material, colour), decoded exactly afterwards. Colours are never re-quantised.
    """
    corner_vertex = mesh.faces.reshape(-1)
    corner_material = np.repeat(mesh.face_material, 3)
    if mesh.uv is None:
        # Each distinct (material, colour) gets a palette cell; its centre is the wedge coordinate.
        key = [corner_material[:, None].astype(np.float64)]
        if mesh.colors is not None:
            key.append(mesh.colors[corner_vertex].astype(np.float64))
        palette, cell = np.unique(np.concatenate(key, axis=1), axis=0, return_inverse=True)
        n = len(palette)
        wedge = np.stack([(cell.reshape(-1) + 0.5) / n, np.full(len(corner_vertex), 0.5)], axis=1)
        _, first, group = np.unique(np.round(mesh.vertices, 9), axis=0, return_index=True, return_inverse=True)
        vertices, faces, out_wedge, _ = _quadric_with_wedges(
            mesh.vertices[first], group.reshape(-1)[mesh.faces], wedge, target_faces
        )
        out_cell = np.clip(np.floor(out_wedge[:, :1] * n), 0, n - 1)
        vid, cells, new_faces = _split_by_wedge(faces, out_cell)
        cells = cells[:, 0].astype(np.int64)
        face_material = palette[cells[new_faces[:, 0]], 0].astype(np.int32)
        colors = None if mesh.colors is None else palette[cells, 1:].astype(np.float32)
        return Mesh(vertices[vid], new_faces, None, colors, face_material, list(mesh.materials))

    # With UVs: merge by position, material and colour; each merged vertex carries the id of a
    # source vertex, whose exact colour and material it takes back.
    key = [np.round(mesh.vertices[corner_vertex], 9), corner_material[:, None].astype(np.float64)]
    if mesh.colors is not None:
        key.append(mesh.colors[corner_vertex].astype(np.float64))
    _, first, group = np.unique(np.concatenate(key, axis=1), axis=0, return_index=True, return_inverse=True)
    source = corner_vertex[first]
    vertices, faces, out_wedge, carried = _quadric_with_wedges(
        mesh.vertices[source], group.reshape(-1, 3), mesh.uv[mesh.faces].reshape(-1, 2).astype(np.float64),
        target_faces, carried=np.arange(len(source)),
    )
    origin = np.round(carried).astype(np.int64)  # merged-vertex index of each output vertex
    vid, uv, new_faces = _split_by_wedge(faces, out_wedge)
    face_material = corner_material[first][origin[vid[new_faces[:, 0]]]].astype(np.int32)
    colors = None if mesh.colors is None else mesh.colors[source[origin[vid]]]
    return Mesh(vertices[vid], new_faces, uv.astype(np.float32), colors, face_material, list(mesh.materials))


def remesh(mesh: Mesh, seed: int = 0, target_faces: int | None = None, face_ratio: float = 2.0) -> Mesh:
    """A different tessellation of the same surface that carries the same appearance.

    Subdivide with randomly sliding edge points (exact surface and colours), then decimate to
    `target_faces` (default: `face_ratio` times the input's faces) with an appearance-preserving
    quadric, so vertices end up in new places. The default ratio is above 1 because decimating
    a low-poly mesh back to its own budget mostly recovers its original corners. A target of at
    least four times the input's faces keeps the exact subdivision.
    """
    target = int(round(face_ratio * len(mesh.faces))) if target_faces is None else int(target_faces)
    if target < 4:
        raise ValueError(f"remesh needs a target of at least 4 faces, got {target}")
    fine = subdivide_sliding(mesh, seed)
    if target >= len(fine.faces):
        return fine
    return clean(decimate_with_appearance(fine, target), "<remeshed>")


# ---------------------------------------------------------------------------------------------
# benchmark generation

def turn(mesh: Mesh, angle_deg: float = 150.0, axis=(0.3, 1.0, 0.2)) -> Mesh:
    """A rigid rotation by `angle_deg` about a fixed oblique axis through the box centre: `turn10` and
    `turn150` are twins that differ only in how far the target is turned."""
    a = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    angle = np.radians(angle_deg)
    rot = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)
    centre, _ = _bbox(mesh.vertices)
    return _moved(mesh, (mesh.vertices - centre) @ rot.T + centre)


DEFORMATIONS = {
    "aniso": anisotropic_scale,
    "warp": smooth_warp,
    "bend": bend,
    "remesh": remesh,
    "rotate": small_rotation,
    "bend_rotate": rotated_bend,
    "turn10": lambda mesh, angle_deg=10.0: turn(mesh, angle_deg),
    "turn150": lambda mesh, angle_deg=150.0: turn(mesh, angle_deg),
    **{name: fn for name, (fn, _) in PARTWISE.items()},
}


def load_normalized(path) -> Mesh:
    """Load a textured source mesh, drop degenerate faces and bring it into the normalized frame."""
    mesh = clean(load_mesh(path), path)
    if not mesh.has_appearance:
        raise MeshError(
            path, "a benchmark source needs an appearance (UV texture, base colour or vertex colours); found none"
        )
    try:
        return renormalize(mesh)
    except ValueError as exc:
        raise MeshError(path, str(exc)) from None


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def deformation_params(deformation: str, overrides: dict | None = None, seed: int = 0) -> dict:
    """Complete keyword arguments for one deformation: its defaults, the seed, then `overrides`."""
    if deformation not in DEFORMATIONS:
        raise ValueError(f"unknown deformation {deformation!r} (known: {', '.join(DEFORMATIONS)})")
    signature = inspect.signature(DEFORMATIONS[deformation])
    accepted = [p for p in signature.parameters.values() if p.name != "mesh"]
    params = {p.name: p.default for p in accepted}
    if "seed" in params:
        params["seed"] = int(seed)
    unknown = sorted(set(overrides or {}) - set(params))
    if unknown:
        raise ValueError(
            f"deformation {deformation!r} has no parameter {', '.join(unknown)} (has: {', '.join(params)})"
        )
    params.update(overrides or {})
    return _jsonable(params)


def make_benchmark(config: dict, out_dir) -> list[dict]:
    """Write ground truth and model input for every (mesh, deformation) pair, plus a manifest.

    config: {"meshes": {name: path}, "deformations": [names] (default all), "seed": int,
    "params": {deformation: {kwarg: value}}}. For each pair, `{name}__{deformation}.glb` is the
    deformed textured mesh (ground truth) and `{name}__{deformation}_bare.glb` its geometry
    only (the input), both renormalized. manifest.json lists one row per pair
    {name, source, deformation, gt, bare, params}, with gt/bare relative to `out_dir`; the same
    rows are returned.
    """
    unknown = sorted(set(config) - {"meshes", "deformations", "seed", "params"})
    if unknown:
        raise ValueError(f"unknown benchmark config keys: {', '.join(unknown)}")
    meshes = config.get("meshes")
    if not isinstance(meshes, dict) or not meshes:
        raise ValueError("benchmark config needs 'meshes': a non-empty mapping of name to mesh path")
    for name in meshes:
        if not isinstance(name, str) or not name or "/" in name or "\\" in name or name.startswith("."):
            raise ValueError(f"mesh name {name!r} cannot be used in a file name")
    deformations = list(config.get("deformations", DEFORMATIONS))
    seed = int(config.get("seed", 0))
    overrides = config.get("params", {}) or {}
    stray = sorted(set(overrides) - set(deformations))
    if stray:
        raise ValueError(f"params given for deformations not in the list: {', '.join(stray)}")
    params = {d: deformation_params(d, overrides.get(d), seed) for d in deformations}

    out_dir = Path(out_dir)
    rows = []
    for name, path in meshes.items():
        source = load_normalized(path)
        for deformation in deformations:
            target = renormalize(DEFORMATIONS[deformation](source, **params[deformation]))
            gt, bare = f"{name}__{deformation}.glb", f"{name}__{deformation}_bare.glb"
            record = make_record("make-benchmark", Path(path).name, {"deformation": deformation, **params[deformation]},
                                 method=deformation)
            save_glb(target, out_dir / gt, record)
            save_glb(target.bare(), out_dir / bare, record)
            rows.append(
                {"name": name, "source": str(path), "deformation": deformation, "gt": gt, "bare": bare,
                 "params": params[deformation]}
            )
    write_json_atomic(out_dir / "manifest.json", rows)
    return rows
