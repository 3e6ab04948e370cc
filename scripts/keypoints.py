"""Named keypoints for every mesh of resources/meshes, placed by rules in the canonical frame.

Each mesh is normalized as the workflow does (rotated about +Y to face +Z with +Y up, by the
rotation MANIFEST.md gives, bounding box centred, longest side 1); then per category a few rules
place its keypoints on the surface: extremes along the forward, up and lateral axes within a
region (the front quarter for the head, the back for the tail, a quadrant for a foot). +X is the
character's left. Every keypoint is snapped to a vertex of the normalized mesh.

Writes resources/meshes/keypoints.yaml (the collection's machine-readable manifest: each mesh's
category, file, rotation to the canonical frame and keypoints) and docs/keypoints/<category>.png
(every mesh from the side, the front and above, its keypoints marked), which is how each rule's
result was checked by eye.

Run: .venv/bin/python scripts/keypoints.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

MESHES = REPO / "resources" / "meshes"
# Degrees about +Y that turn each mesh to face +Z (MANIFEST.md, column "to canonical"); the rest face +Z.
TO_CANONICAL = {"bob_duck": 90.0, "quaternius_chick": -90.0, "spot_cow": 180.0, "quaternius_cat": -90.0,
                "quaternius_red_fox": 180.0, "quaternius_man": -90.0, "quaternius_woman": -90.0, "quaternius_zombie": -90.0}
X, Y, Z = 0, 1, 2


def _extreme(v: np.ndarray, axis: int, sign: float, mask=None) -> np.ndarray:
    """The vertex furthest along `sign` * `axis` (among `mask`)."""
    idx = np.flatnonzero(np.ones(len(v), bool) if mask is None else mask)
    return v[idx[np.argmax(sign * v[idx, axis])]]


def _lowest(v: np.ndarray, mask, tolerance: float = 0.02) -> np.ndarray:
    """The vertex nearest the middle of the lowest patch (within `tolerance` of the minimum height) of `mask`."""
    idx = np.flatnonzero(mask)
    low = idx[v[idx, Y] <= v[idx, Y].min() + tolerance]
    centre = v[low].mean(axis=0)
    return v[low[np.argmin(np.linalg.norm(v[low] - centre, axis=1))]]


def _zone(v: np.ndarray, axis: int, lo: float, hi: float) -> np.ndarray:
    """Vertices whose coordinate along `axis` lies in the share [lo, hi] of the mesh's extent."""
    a, b = v[:, axis].min(), v[:, axis].max()
    return (v[:, axis] >= a + lo * (b - a)) & (v[:, axis] <= a + hi * (b - a))


def _farthest_from_centre(mesh, mask) -> np.ndarray:
    """The vertex of `mask` geodesically farthest from the body's centre: the end of a limb or a tail."""
    import potpourri3d as pp3d
    import trimesh

    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=True)  # welded: one surface across UV seams
    centre = int(np.argmin(np.linalg.norm(tm.vertices - tm.vertices.mean(axis=0), axis=1)))
    distance = pp3d.MeshHeatMethodDistanceSolver(np.asarray(tm.vertices), np.asarray(tm.faces)).compute_distance(centre)
    distance = np.where(np.isfinite(distance), distance, -np.inf)
    welded = tm.vertices[np.argmax(np.where(_near(tm.vertices, mesh.vertices[mask]), distance, -np.inf))]
    return welded


def _near(points: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    from scipy.spatial import cKDTree

    return cKDTree(allowed).query(points)[0] < 1e-9


def _head(v: np.ndarray, head) -> dict:
    """The head's top on the midline, and an ear or horn on each side where they rise above it."""
    midline = head & (np.abs(v[:, X]) < 0.1 * np.ptp(v[:, X]))
    out = {"head_top": _extreme(v, Y, 1, midline)}
    for side, sx in (("left", 1), ("right", -1)):
        tip = _extreme(v, Y, 1, head & (sx * v[:, X] > 0.1 * np.ptp(v[:, X])))
        if tip[Y] > out["head_top"][Y] + 0.02:
            out[f"ear_{side}"] = tip
    return out


def quadruped(mesh):
    v = mesh.vertices
    front, back = _zone(v, Z, 0.75, 1.0), _zone(v, Z, 0.0, 0.3)
    legs = _zone(v, Y, 0.0, 0.35)
    feet_zone = _zone(v, Y, 0.0, 0.1)
    z_split = np.median(v[feet_zone, Z])
    out = {"nose": _extreme(v, Z, 1), **_head(v, front),
           "tail_tip": _farthest_from_centre(mesh, back & ~_zone(v, Y, 0.0, 0.12))}
    for side, sx in (("left", 1), ("right", -1)):
        for end, sz in (("front", 1), ("back", -1)):
            out[f"foot_{end}_{side}"] = _lowest(v, legs & (sx * v[:, X] > 0) & (sz * (v[:, Z] - z_split) > 0))
    return out


def fish(mesh):
    v = mesh.vertices
    tail, body = _zone(v, Z, 0.0, 0.15), _zone(v, Z, 0.2, 1.0)
    midline = body & (np.abs(v[:, X]) < 0.1 * np.ptp(v[:, X]))
    return {"nose": _extreme(v, Z, 1), "tail_top": _extreme(v, Y, 1, tail), "tail_bottom": _extreme(v, Y, -1, tail),
            "dorsal": _extreme(v, Y, 1, midline), "ventral": _extreme(v, Y, -1, midline),
            "fin_left": _extreme(v, X, 1, body), "fin_right": _extreme(v, X, -1, body)}


def bird(mesh):
    v = mesh.vertices
    midline = _zone(v, Z, 0.7, 1.0) & (np.abs(v[:, X]) < 0.1 * np.ptp(v[:, X]))
    return {"beak": _extreme(v, Z, 1), "tail": _extreme(v, Z, -1), "head_top": _extreme(v, Y, 1, midline),
            "wing_left": _extreme(v, X, 1), "wing_right": _extreme(v, X, -1)}


def humanoid(mesh):
    v = mesh.vertices
    head = _zone(v, Y, 0.88, 1.0)
    out = {"head_top": _extreme(v, Y, 1), "nose": _extreme(v, Z, 1, head),
           "hand_left": _extreme(v, X, 1, _zone(v, Y, 0.25, 1.0)), "hand_right": _extreme(v, X, -1, _zone(v, Y, 0.25, 1.0))}
    for side, sx in (("left", 1), ("right", -1)):
        out[f"foot_{side}"] = _lowest(v, sx * v[:, X] > 0)
    return out


RULES = {"quadrupeds": quadruped, "fish": fish, "birds": bird, "humanoids": humanoid}


def collection() -> dict[str, dict]:
    """Every mesh of resources/meshes: {name: {category, file, rotate_y, keypoints}}."""
    from tritex.geometry.stages import normalize

    out = {}
    for path in sorted(MESHES.glob("*/*.glb")):
        category, name = path.parent.name, path.stem
        mesh = normalize(path, (0.0, TO_CANONICAL.get(name, 0.0), 0.0)).mesh
        points = RULES[category](mesh)
        out[name] = {"category": category, "file": f"{category}/{path.name}", "rotate_y": TO_CANONICAL.get(name, 0.0),
                     "keypoints": {k: [round(float(c), 4) for c in p] for k, p in points.items()}, "mesh": mesh}
    return out


VIEWS = [("side, front to the right", (Z, Y), X), ("front", (X, Y), Z), ("top, front up", (X, Z), Y)]


def draw_view(ax, mesh, view: tuple, face_colours=None) -> None:
    """One view of `mesh` on `ax`: faces drawn far to near from the +depth side, shaded by their normal,
    each face in its colour of `face_colours` (N, 3) or grey."""
    from matplotlib.collections import PolyCollection

    _, (h, w), depth = view
    tri = mesh.vertices[mesh.faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    order = np.argsort(tri[:, :, depth].mean(axis=1))
    shade = (0.35 + 0.6 * np.abs(normal[order, depth]))[:, None]
    base = np.ones((len(tri), 3)) if face_colours is None else np.asarray(face_colours, np.float64)
    colours = np.clip(base[order] * (shade if face_colours is None else 0.45 + 0.55 * shade), 0, 1)
    ax.add_collection(PolyCollection(tri[order][:, :, [h, w]], facecolors=colours, edgecolors="none"))
    ax.set_xlim(-0.55, 0.55)
    ax.set_ylim(-0.55, 0.55)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def picture(category: str, entries: dict[str, dict], out: Path) -> None:
    """Each mesh from the side (+X), the front (+Z) and above (+Y), shaded faces in depth order, keypoints marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted(entries)
    fig, axes = plt.subplots(len(names), 3, figsize=(10, 3.1 * len(names)))
    colours = plt.get_cmap("tab10")
    for row, name in enumerate(names):
        mesh, keypoints = entries[name]["mesh"], entries[name]["keypoints"]
        for col, view in enumerate(VIEWS):
            title, (h, w), _ = view
            ax = axes[row, col]
            draw_view(ax, mesh, view)
            for k, (kname, p) in enumerate(sorted(keypoints.items())):
                ax.plot(p[h], p[w], "o", ms=5, color=colours(k % 10), markeredgecolor="k")
                if col == 0 or "left" in kname or "right" in kname:
                    ax.annotate(kname, (p[h], p[w]), fontsize=6, xytext=(3, 3), textcoords="offset points")
            ax.set_title(f"{name}: {title}" if col == 0 else title, fontsize=7)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=80)
    plt.close(fig)


def main() -> None:
    import yaml

    entries = collection()
    for category in RULES:
        picture(category, {n: e for n, e in entries.items() if e["category"] == category}, REPO / "docs" / "keypoints" / f"{category}.png")
    doc = {n: {k: v for k, v in e.items() if k != "mesh"} for n, e in entries.items()}
    header = ("# The mesh collection's machine-readable manifest (MANIFEST.md has the provenance): each mesh's category,\n"
              "# file, rotation about +Y (degrees) to the canonical frame (+Y up, facing +Z, +X its left), and named keypoints\n"
              "# in its normalized canonical frame (longest side 1). Written by scripts/keypoints.py; pictures in docs/keypoints/.\n")
    (MESHES / "keypoints.yaml").write_text(header + yaml.safe_dump(doc, sort_keys=True, default_flow_style=None, width=120))
    print(f"{len(doc)} meshes -> {MESHES / 'keypoints.yaml'}")


if __name__ == "__main__":
    main()
