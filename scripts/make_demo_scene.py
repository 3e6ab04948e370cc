"""Build the demo scene resources/demo/scenes/farm.glb from the demo animals (Quaternius, CC0).

    farm
    ├── barnyard: cow_1, cow_2, cow_3 (one shared cow geometry), pig_1, horse_1
    ├── pond:     fish_1, fish_2 (one shared clownfish geometry), shark_1
    └── ground    (a flat box with a plain base colour)

The meshes keep their own data and vertex colours; every placement (a sensible world size in
metres, standing on the ground, a heading) lives in the node transforms, so each mesh's local
frame is its source file's frame. Run: `.venv/bin/python scripts/make_demo_scene.py [out.glb]`.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import trimesh

REPO = Path(__file__).resolve().parents[1]
DEMO = REPO / "resources" / "demo"
OUT = DEMO / "scenes" / "farm.glb"

sys.path.insert(0, str(REPO))
from tritex.runtime.atomic import write_bytes_atomic  # noqa: E402

# geometry name -> (file, body length in metres along the mesh's long axis z)
ASSETS = {
    "cow": ("quadrupeds/cow.glb", 2.0),
    "pig": ("quadrupeds/pig.glb", 1.3),
    "horse": ("quadrupeds/horse.glb", 2.3),
    "clownfish": ("fish/clownfish.glb", 0.6),
    "shark": ("fish/shark.glb", 2.2),
}

# node -> (group, geometry, position of the mesh's base centre (x, height, z), heading in degrees)
PLACEMENTS = {
    "cow_1": ("barnyard", "cow", (-1.5, 0.0, -1.2), 20.0),
    "cow_2": ("barnyard", "cow", (1.0, 0.0, -1.8), -35.0),
    "cow_3": ("barnyard", "cow", (0.2, 0.0, 1.5), 160.0),
    "pig_1": ("barnyard", "pig", (-1.8, 0.0, 1.6), 75.0),
    "horse_1": ("barnyard", "horse", (2.4, 0.0, 0.6), -100.0),
    "fish_1": ("pond", "clownfish", (-0.6, 0.4, 0.3), 30.0),
    "fish_2": ("pond", "clownfish", (0.5, 0.6, -0.4), -120.0),
    "shark_1": ("pond", "shark", (0.0, 0.2, 1.2), 90.0),
}

GROUPS = {"barnyard": (-3.0, 0.0, 0.0), "pond": (4.0, 0.0, 0.0)}
GROUND_SIZE = (14.0, 0.1, 8.0)
GROUND_COLOR = (118, 150, 78, 255)  # sRGB grass green


def load_asset(rel: str) -> trimesh.Trimesh:
    """The single mesh of a demo file, with its own visuals (vertex colours for these)."""
    loaded = trimesh.load(str(DEMO / rel), force="scene", process=False)
    if len(loaded.geometry) != 1:
        raise ValueError(f"{rel}: expected one mesh, found {len(loaded.geometry)}")
    return next(iter(loaded.geometry.values()))


def placement(mesh: trimesh.Trimesh, length: float, position, heading_deg: float) -> np.ndarray:
    """Scale the mesh to `length` along z, put its base centre at `position`, turn it about y."""
    lo, hi = mesh.bounds
    base = np.array([(lo[0] + hi[0]) / 2, lo[1], (lo[2] + hi[2]) / 2])
    scale = length / (hi[2] - lo[2])
    matrix = trimesh.transformations.translation_matrix(position)
    matrix = matrix @ trimesh.transformations.rotation_matrix(np.radians(heading_deg), [0, 1, 0])
    matrix = matrix @ trimesh.transformations.scale_matrix(scale)
    return matrix @ trimesh.transformations.translation_matrix(-base)


def build_scene() -> trimesh.Scene:
    scene = trimesh.Scene()
    scene.graph.update(frame_to="farm", frame_from=scene.graph.base_frame, matrix=np.eye(4))
    for group, offset in GROUPS.items():
        scene.graph.update(frame_to=group, frame_from="farm", matrix=trimesh.transformations.translation_matrix(offset))
    meshes = {name: load_asset(rel) for name, (rel, _) in ASSETS.items()}
    for name, mesh in meshes.items():
        scene.geometry[name] = mesh
    for node, (group, geom, position, heading) in PLACEMENTS.items():
        matrix = placement(meshes[geom], ASSETS[geom][1], position, heading)
        scene.graph.update(frame_to=node, frame_from=group, matrix=matrix, geometry=geom)

    ground = trimesh.creation.box(extents=GROUND_SIZE)
    material = trimesh.visual.material.PBRMaterial(
        name="grass", baseColorFactor=GROUND_COLOR, metallicFactor=0.0, roughnessFactor=1.0
    )
    ground.visual = trimesh.visual.TextureVisuals(material=material)
    scene.geometry["ground"] = ground
    below = trimesh.transformations.translation_matrix((0.5, -GROUND_SIZE[1] / 2, 0.0))
    scene.graph.update(frame_to="ground", frame_from="farm", matrix=below, geometry="ground")
    return scene


def main(out=OUT) -> Path:
    out = Path(out)
    data = build_scene().export(file_type="glb")
    write_bytes_atomic(out, data)
    print(f"wrote {out} ({len(data) / 1024:.0f} KiB)")
    return out


if __name__ == "__main__":
    main(*sys.argv[1:2])
