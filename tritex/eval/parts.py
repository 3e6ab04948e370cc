"""Named body parts of a mesh, and how much of a target a map sends to the matching part of its source.

Keypoints score a map at a few tips; parts score it everywhere. Each mesh's parts are given by rules in
its normalized canonical frame (+Y up, facing +Z, +X its left, longest side 1), one ordered list per mesh
in resources/meshes/parts.yaml: a part is a list of linear inequalities such as `z > 0.3` or
`y + 0.5 z > 0.1`, and a face takes the first part whose inequalities its centroid meets (a part with
none takes every face left). Decoded through the position-coded probe, each target point names a
source point; the score is the area share of the target whose source point lies on the part of the
same name.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from tritex.runtime.errors import InputError

# The parts every mesh of a category is cut into (resources/meshes/parts.yaml lists them per mesh).
CATEGORY_PARTS = {
    "quadrupeds": ("head", "neck", "torso", "tail", "leg_front_left", "leg_front_right", "leg_back_left", "leg_back_right"),
    "birds": ("head", "body", "tail", "wing_left", "wing_right"),
    "fish": ("body", "tail", "fin_left", "fin_right", "fin_dorsal"),
    "humanoids": ("head", "torso", "arm_left", "arm_right", "leg_left", "leg_right"),
}
_TERM = re.compile(r"\s*([+-]?)\s*(\d*\.?\d*)\s*\*?\s*([xyz])\s*")
_CONDITION = re.compile(r"^(.+?)\s*([<>])\s*([+-]?\d*\.?\d+)\s*$")


def inequality(text: str, where: str) -> tuple[np.ndarray, float, float]:
    """`"y + 0.5 z > 0.1"` -> (coefficients over x, y, z; bound; +1 for > or -1 for <)."""
    m = _CONDITION.match(str(text))
    if not m:
        raise ValueError(f"{where}: {text!r} is not a condition such as 'z > 0.3' or 'y + 0.5 z < 0.1'")
    lhs, op, bound = m.groups()
    coef, pos = np.zeros(3), 0
    while pos < len(lhs):
        term = _TERM.match(lhs, pos)
        if not term or term.end() == pos or (pos > 0 and not term.group(1)):
            raise ValueError(f"{where}: {text!r} is not a condition such as 'z > 0.3' or 'y + 0.5 z < 0.1'")
        sign, number, axis = term.groups()
        coef["xyz".index(axis)] += (-1.0 if sign == "-" else 1.0) * (float(number) if number else 1.0)
        pos = term.end()
    return coef, float(bound), 1.0 if op == ">" else -1.0


def load_rules(path: Path) -> dict[str, dict[str, list]]:
    """parts.yaml: {mesh: {part: [condition, ...]}} in the order the parts are tried."""
    import yaml

    try:
        doc = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise InputError(path, f"cannot read part rules: {exc}") from None
    if not isinstance(doc, dict) or not all(isinstance(p, dict) for p in doc.values()):
        raise InputError(path, "part rules must map each mesh to {part: [condition, ...]}")
    return doc


def face_labels(vertices: np.ndarray, faces: np.ndarray, rules: dict[str, list], where: str = "<rules>") -> tuple[np.ndarray, list[str]]:
    """Each face's part (an index into the returned names), by its centroid and the first rule it meets."""
    centroid = np.asarray(vertices, np.float64)[np.asarray(faces)].mean(axis=1)
    names = list(rules)
    label = np.full(len(centroid), -1, np.int64)
    for index, name in enumerate(names):
        meets = label < 0
        for text in rules[name] or []:
            coef, bound, side = inequality(text, f"{where}: part {name}")
            meets &= side * (centroid @ coef - bound) > 0
        label[meets] = index
    if (label < 0).any():
        raise ValueError(f"{where}: {int((label < 0).sum())} faces meet no part's rule (give the last part no conditions)")
    return label, names


def mesh_labels(rules_file: Path, name: str, category: str, vertices, faces) -> tuple[np.ndarray, list[str]]:
    """`name`'s face labels from `rules_file`, checked against its category's part names."""
    rules = load_rules(rules_file)
    if name not in rules:
        raise InputError(rules_file, f"no parts for mesh {name!r}")
    expected = CATEGORY_PARTS.get(category)
    if expected is not None and sorted(rules[name]) != sorted(expected):
        raise InputError(rules_file, f"mesh {name!r} has parts {', '.join(rules[name])}; a {category} mesh has {', '.join(expected)}")
    try:
        return face_labels(vertices, faces, rules[name], f"{name}")
    except ValueError as exc:
        raise InputError(rules_file, str(exc)) from None


def area_samples(vertices: np.ndarray, faces: np.ndarray, count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """`count` points spread over the surface by area (each stands for the same share of it): (points, faces)."""
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    rng = np.random.default_rng(seed)
    face = rng.choice(len(tri), size=count, p=area / area.sum())
    a, b = rng.random((2, count))
    flip = a + b > 1
    a, b = np.where(flip, 1 - a, a), np.where(flip, 1 - b, b)
    t = tri[face]
    return t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0]), face


def parts_at(vertices: np.ndarray, faces: np.ndarray, labels: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The label of the face nearest each point (a decoded source point lies on or near the source's surface)."""
    from tritex.features.spectral import locate

    return np.asarray(labels)[locate(vertices, faces, points)[0]]


def part_agreement(target_parts: list[str], source_parts: list[str]) -> dict:
    """Given, per target sample, its part and the part of the source point it decoded to: the share of
    samples on the matching part, overall and per target part (samples stand for equal areas)."""
    target_parts, source_parts = np.asarray(target_parts), np.asarray(source_parts)
    same = target_parts == source_parts
    return {"share": float(same.mean()),
            "parts": {str(p): float(same[target_parts == p].mean()) for p in sorted(set(target_parts.tolist()))}}
