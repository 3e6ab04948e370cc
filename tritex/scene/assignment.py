"""Which scene meshes go to which model: a scene's (glob, category, source) rules, and the one glob rule.

Light to import (the standard library and glTF headers only): the Snakefile reads the rules and warns
about globs that match nothing at DAG build time; `tritex.scene.stylize` assigns nodes by the same rule.
"""

from __future__ import annotations

import fnmatch

from tritex.geometry.gltf_header import mesh_node_names, read_header
from tritex.runtime.errors import ConfigError


def node_matches(name: str, pattern: str) -> bool:
    """Whether a scene node's name matches a config glob: case-sensitive, the one rule every scene assignment uses."""
    return fnmatch.fnmatchcase(name, pattern)


def scene_assignments(config: dict) -> dict[str, list[tuple[str, str, str]]]:
    """Per scene, its (glob, category, source) rules; unknown category/source is a config error."""
    out = {}
    categories = config.get("categories") or {}
    for scene, spec in (config.get("scenes") or {}).items():
        rules = []
        for pattern, target in (spec.get("assign") or {}).items():
            if "/" not in target:
                raise ConfigError(f"config.yaml: key 'scenes.{scene}.assign.{pattern}': expected 'category/source', got {target!r}")
            cat, src = target.split("/", 1)
            if cat not in categories:
                raise ConfigError(f"config.yaml: key 'scenes.{scene}.assign.{pattern}': unknown category {cat!r}")
            if src not in (categories[cat].get("sources") or {}):
                raise ConfigError(f"config.yaml: key 'scenes.{scene}.assign.{pattern}': {src!r} is not a source of category {cat!r}")
            rules.append((pattern, cat, src))
        out[scene] = rules
    return out


def unmatched_scene_globs(config: dict, assignments: dict) -> list[str]:
    """A warning for every scene glob that matches no mesh node of its glTF/GLB file (header only).

    A warning, not an error: the scene is still stylized for the globs that do match.
    """
    out = []
    for scene, rules in assignments.items():
        path = config["scenes"][scene]["file"]
        header = read_header(path)
        if not header:
            continue  # other formats, or a file the scene_plan job will report
        names = mesh_node_names(header)
        shown = ", ".join(names[:8]) + (", ..." if len(names) > 8 else "")
        for pattern, _, _ in rules:
            if not any(node_matches(name, pattern) for name in names):
                out.append(f"config.yaml: key 'scenes.{scene}.assign.{pattern}': the glob matches no mesh node of {path} (mesh nodes: {shown or 'none'})")
    return out
