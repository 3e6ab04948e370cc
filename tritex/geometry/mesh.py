"""The in-memory mesh: plain arrays plus glTF-style materials.

Colour convention (glTF's): a surface point's base colour is
    factor[material] * texture[material](uv) * vertex_colour
where the texture is sRGB-encoded and the factor and vertex colours are linear. `tritex.render.images`
turns that into display (sRGB) values; see `albedo`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Material:
    """A glTF-style base colour: an optional sRGB texture times a linear RGBA factor."""

    image: np.ndarray | None = None  # (H, W, 3 or 4) uint8, sRGB
    factor: np.ndarray = field(default_factory=lambda: np.ones(4, np.float32))
    name: str = ""


@dataclass
class Mesh:
    """One triangle mesh with per-face materials, optional UVs and optional vertex colours."""

    vertices: np.ndarray  # (V, 3) float64
    faces: np.ndarray  # (F, 3) int64
    uv: np.ndarray | None = None  # (V, 2) float32, trimesh/OpenGL convention: v up, row = (1 - v) * H
    colors: np.ndarray | None = None  # (V, 4) float32 linear RGBA in [0, 1]
    face_material: np.ndarray | None = None  # (F,) int32 index into materials
    materials: list[Material] = field(default_factory=list)

    def __post_init__(self):
        self.vertices = np.asarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.asarray(self.faces, dtype=np.int64).reshape(-1, 3)
        if self.face_material is None:
            self.face_material = np.zeros(len(self.faces), np.int32)
        if not self.materials:
            self.materials = [Material()]

    @property
    def has_appearance(self) -> bool:
        """True when the surface carries colour information beyond one plain white material."""
        if self.colors is not None:
            return True
        for m in self.materials:
            if m.image is not None and self.uv is not None:
                return True
            if not np.allclose(m.factor[:3], 1.0):
                return True
        return False

    @property
    def has_texture(self) -> bool:
        return self.uv is not None and any(m.image is not None for m in self.materials)

    def copy(self) -> "Mesh":
        return Mesh(
            self.vertices.copy(),
            self.faces.copy(),
            None if self.uv is None else self.uv.copy(),
            None if self.colors is None else self.colors.copy(),
            self.face_material.copy(),
            list(self.materials),
        )

    def bare(self) -> "Mesh":
        """The same geometry with no appearance: what the model sees of a target."""
        return Mesh(self.vertices.copy(), self.faces.copy())

    def to_trimesh(self):
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, process=False)


def merge(pieces: list[Mesh]) -> Mesh:
    """Concatenate meshes into one, keeping every piece's materials, UVs and vertex colours.

    Materials that are the same (one decoded image, factor and name) become one, so the instances
    of a mesh do not each bring their own copy into the merged mesh and every file written from it.
    """
    if len(pieces) == 1:
        return pieces[0]
    any_uv = any(p.uv is not None for p in pieces)
    any_col = any(p.colors is not None for p in pieces)
    verts, faces, uvs, cols, fmat, mats = [], [], [], [], [], []
    index: dict[tuple, int] = {}
    offset = 0
    for p in pieces:
        verts.append(p.vertices)
        faces.append(p.faces + offset)
        if any_uv:
            uvs.append(p.uv if p.uv is not None else np.zeros((len(p.vertices), 2), np.float32))
        if any_col:
            cols.append(p.colors if p.colors is not None else np.ones((len(p.vertices), 4), np.float32))
        remap = []
        for m in p.materials:
            key = (id(m.image), np.asarray(m.factor, np.float32).tobytes(), m.name)
            if key not in index:
                index[key] = len(mats)
                mats.append(m)
            remap.append(index[key])
        fmat.append(np.asarray(remap, np.int32)[p.face_material])
        offset += len(p.vertices)
    return Mesh(
        np.concatenate(verts),
        np.concatenate(faces),
        np.concatenate(uvs).astype(np.float32) if any_uv else None,
        np.concatenate(cols).astype(np.float32) if any_col else None,
        np.concatenate(fmat).astype(np.int32),
        mats,
    )

