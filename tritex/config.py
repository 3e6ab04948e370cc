"""Workflow configuration: presets, schema validation with clear messages, and the asset table.

Only the standard library, PyYAML and jsonschema are imported here, so the Snakefile can use
this module in any Python that runs Snakemake (including `--sdm conda` base environments).
"""

from __future__ import annotations

import copy
import fnmatch
from dataclasses import dataclass, field
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
SCHEMA_PATH = PACKAGE_DIR.parent / "workflow" / "schemas" / "config.schema.yaml"

# Named parameter sets. A user's config sections override these key by key.
CPU_PRESET: dict[str, dict] = {
    "simplify": {"faces": 10000},
    "augment": {"count": 5, "scale": [0.5, 1.7], "rotation_deg": 15.0, "anisotropic": False},
    "features": {"backend": ["geometric"], "weights": {}, "dims": 16, "views": 16, "view_size": 224},
    "triplane": {"resolution": 64, "pe_frequencies": 4},
    "model": {"channels": 32, "out_channels": 12, "unet_channels": [32, 64], "groups": 8, "mlp_hidden": 64,
              "head": "colour"},
    "train": {
        "steps": 1500,
        "views_per_step": 4,
        "view_size": 96,
        "view_bank": 48,
        "lr_network": 1e-3,
        "lr_mlp": 1e-3,
        "appearance_loss": "ssim",
        "appearance_weight": 0.2,
        "appearance_weights": "",
        "use_mse": True,
        "augment": True,
        "aug_scale": [0.8, 1.2],
        "aug_rotation_deg": 15.0,
        "aug_translation": 0.1,
        "checkpoint_every": 250,
        "device": "auto",
        "precision": "auto",
    },
    "bake": {"size": 512, "mode": "texture", "gutter": 4, "uv_mode": "auto"},
    "transfer": {"method": "fmap", "compare": [], "align": "auto", "palette": "source"},
    "evaluation": {"size": 256, "inception_weights": "", "clip_weights": "", "ground_truth": {}},
    "limits": {"max_faces": 1000000, "max_texture_size": 8192, "max_file_mb": 512, "on_exceed": "refuse",
               "max_texture_pixels": 67108864, "max_images": 256, "max_instanced_faces": 4000000},
}

# The paper's sizes (one GPU): only what differs from the cpu preset.
PAPER_CHANGES: dict[str, dict] = {
    "simplify": {"faces": 20000},
    "features": {"backend": ["diff3f"], "dims": 128, "view_size": 512},
    "triplane": {"resolution": 256, "pe_frequencies": 6},
    "model": {"channels": 64, "unet_channels": [64, 128], "groups": 32, "mlp_hidden": 128},
    "train": {
        "steps": 5000,
        "views_per_step": 30,
        "view_size": 256,
        "view_bank": 300,
        "lr_network": 1e-2,
        "appearance_loss": "splice",
        "appearance_weight": 1.0,
    },
    "bake": {"size": 1024, "gutter": 8},
    "transfer": {"method": "network", "palette": "none"},
}


SECTIONS = ("simplify", "augment", "features", "triplane", "model", "train", "bake", "transfer", "evaluation", "limits")


# The schema's `$defs/name` pattern: every name that becomes part of a path (categories, assets,
# scenes, scene parts). No '/' and never '.' or '..', so no name can lead outside results/.
NAME = r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}"
NAME_RULE = "letters, digits, '_', '.' and '-', starting with a letter, digit or '_', at most 128 characters"


class ConfigError(ValueError):
    """A config problem, reported before any job runs."""


def _format_path(parts) -> str:
    return ".".join(str(p) for p in parts) or "<top level>"


def validate(config: dict, config_name: str = "config.yaml", schema_path: Path = SCHEMA_PATH) -> None:
    """Validate against the JSON schema; the error names the offending key."""
    import jsonschema
    import yaml

    schema = yaml.safe_load(Path(schema_path).read_text())
    validator = jsonschema.Draft202012Validator(schema)
    errors = sorted(validator.iter_errors(config), key=lambda e: list(e.absolute_path))
    if not errors:
        return
    err = errors[0]
    key = _format_path(err.absolute_path)
    if err.validator == "additionalProperties":
        known = sorted(err.schema.get("properties", {}))
        extra = sorted(set(err.instance) - set(known)) if isinstance(err.instance, dict) else []
        where = "" if not err.absolute_path else f" in '{key}'"
        raise ConfigError(
            f"{config_name}: unknown key {', '.join(repr(e) for e in extra)}{where} (known keys: {', '.join(known)})"
        )
    if "propertyNames" in err.schema_path:
        raise ConfigError(f"{config_name}: key '{key}': name {err.instance!r} is not allowed (names are {NAME_RULE})")
    raise ConfigError(f"{config_name}: key '{key}': {err.message}")


def deep_merge(base: dict, override: dict) -> dict:
    """`override` laid over `base` key by key; `weights` and `ground_truth` maps are replaced whole."""
    out = copy.deepcopy(base)
    for k, v in (override or {}).items():
        if isinstance(v, dict) and isinstance(out.get(k), dict) and k not in ("weights", "ground_truth"):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


PRESETS: dict[str, dict] = {"cpu": CPU_PRESET, "paper": deep_merge(CPU_PRESET, PAPER_CHANGES)}


def resolve(config: dict) -> dict:
    """The preset's sections overlaid with the user's; feature backends always a list."""
    preset = config.get("preset", "cpu")
    if preset not in PRESETS:
        raise ConfigError(f"config.yaml: key 'preset': unknown preset {preset!r} (known: {', '.join(PRESETS)})")
    out = {k: v for k, v in config.items() if k not in SECTIONS}
    for section in SECTIONS:
        out[section] = deep_merge(PRESETS[preset][section], config.get(section) or {})
    backend = out["features"]["backend"]
    out["features"]["backend"] = [backend] if isinstance(backend, str) else list(backend)
    out.setdefault("seed", 0)
    return out


@dataclass
class AssetSpec:
    name: str
    path: str
    rotate_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    roles: set[str] = field(default_factory=set)  # "source" and/or "target"
    categories: set[str] = field(default_factory=set)
    uid: str | None = None  # Objaverse ID of an `objaverse:<uid>` entry; `path` is then its cache file


OBJAVERSE_CACHE = "resources/objaverse"


def asset_table(config: dict, base_dir: Path | str = ".", check_files: bool = True) -> dict[str, AssetSpec]:
    """Every asset named in the config, with its file and overrides; checks names and files.

    An `objaverse:<uid>` value stands for OBJAVERSE_CACHE/<uid>.glb, fetched by a rule, so it is
    not required to exist yet.
    """
    from .objaverse import is_objaverse, objaverse_uid, resolve_asset_path

    base_dir = Path(base_dir)
    table: dict[str, AssetSpec] = {}
    for cat, spec in (config.get("categories") or {}).items():
        if not spec.get("sources"):
            raise ConfigError(f"config.yaml: key 'categories.{cat}.sources': a category needs at least one source")
        for role in ("sources", "targets"):
            for name, value in (spec.get(role) or {}).items():
                try:
                    path = resolve_asset_path(value, OBJAVERSE_CACHE)
                    uid = objaverse_uid(value) if is_objaverse(value) else None
                except ConfigError as exc:
                    raise ConfigError(f"config.yaml: key 'categories.{cat}.{role}.{name}': {exc}") from None
                previous = table.get(name)
                if previous is not None and previous.path != path:
                    raise ConfigError(
                        f"config.yaml: asset name {name!r} is used for two files ({previous.path} and {path}); "
                        "asset names must be unique across the config"
                    )
                entry = previous or AssetSpec(name, path, uid=uid)
                entry.roles.add(role[:-1])
                entry.categories.add(cat)
                table[name] = entry
    for name, overrides in (config.get("assets") or {}).items():
        if name not in table:
            raise ConfigError(f"config.yaml: key 'assets.{name}': no category lists an asset named {name!r}")
        table[name].rotate_deg = (
            float(overrides.get("rotate_x", 0.0)),
            float(overrides.get("rotate_y", 0.0)),
            float(overrides.get("rotate_z", 0.0)),
        )
    if check_files:
        missing = [f"{a.name} ({a.path})" for a in table.values() if a.uid is None and not (base_dir / a.path).is_file()]
        if missing:
            raise ConfigError(f"config.yaml: missing asset files: {', '.join(missing)}")
    return table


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
    from .gltf_header import glob_matches_a_node, mesh_node_names, read_header

    out = []
    for scene, rules in assignments.items():
        path = config["scenes"][scene]["file"]
        header = read_header(path)
        if not header:
            continue  # other formats, or a file the scene_plan job will report
        names = mesh_node_names(header)
        shown = ", ".join(names[:8]) + (", ..." if len(names) > 8 else "")
        for pattern, _, _ in rules:
            if not glob_matches_a_node(pattern, names):
                out.append(f"config.yaml: key 'scenes.{scene}.assign.{pattern}': the glob matches no mesh node of {path} (mesh nodes: {shown or 'none'})")
    return out


def match_assignment(node_name: str, rules) -> tuple[str, str] | None:
    """First (category, source) whose glob matches a scene node name."""
    for pattern, cat, src in rules:
        if fnmatch.fnmatchcase(node_name, pattern):
            return cat, src
    return None


def _unique_keys_loader():
    """A SafeLoader that refuses a key twice in one mapping (plain YAML keeps the last silently)."""
    import yaml

    class UniqueKeyLoader(yaml.SafeLoader):
        def construct_mapping(self, node, deep=False):
            seen = set()
            for key_node, _ in node.value:
                key = self.construct_object(key_node, deep=deep)
                if not isinstance(key, (str, int, float, bool)):
                    continue  # SafeLoader itself refuses unhashable keys
                if key in seen:
                    raise _DuplicateKey(key, key_node.start_mark.line + 1)
                seen.add(key)
            return super().construct_mapping(node, deep)

    return UniqueKeyLoader


class _DuplicateKey(Exception):
    def __init__(self, key, line: int):
        super().__init__(f"line {line}: duplicate key {key!r} (YAML would silently keep only the last one)")


def load_yaml(path) -> dict:
    """A YAML file as a mapping; a missing file, bad YAML or a duplicate key is a one-line ConfigError."""
    import yaml

    path = Path(path)
    try:
        data = yaml.load(path.read_text(), Loader=_unique_keys_loader())
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except _DuplicateKey as exc:
        raise ConfigError(f"{path}: {exc}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    return data
