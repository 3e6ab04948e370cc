"""Workflow configuration: presets, schema validation with clear messages, and the asset table.

Only the standard library, PyYAML and jsonschema are imported here, so the Snakefile can use
this module in any Python that runs Snakemake (including `--sdm conda` base environments).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path

from tritex.runtime.errors import ConfigError, display_path, schema_message, short_repr
from tritex.runtime.expansion import expanded_values
from tritex.config.objaverse import is_objaverse, objaverse_uid, resolve_asset_path
from tritex.config.settings import DEFAULT_PRESET, DEFAULT_SEED, SECTIONS, as_dict
from tritex.config.settings import PRESETS as SETTINGS_PRESETS

PACKAGE_DIR = Path(__file__).resolve().parents[1]
SCHEMA_PATH = PACKAGE_DIR.parent / "workflow" / "schemas" / "config.schema.yaml"

# Named parameter sets, from the settings tree (`tritex.config.settings`): a user's config sections
# override these key by key.
PRESETS: dict[str, dict] = {name: as_dict(settings) for name, settings in SETTINGS_PRESETS.items()}


# The schema's `$defs/name` pattern: every name that becomes part of a path (categories, assets,
# scenes, scene parts). No '/' and never '.' or '..', so no name can lead outside results/.
NAME = r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}"
NAME_RULE = "letters, digits, '_', '.' and '-', starting with a letter, digit or '_', at most 128 characters"


# The schema's `$defs/path` pattern, for every file the config names. Snakemake formats the paths an input
# function returns, so `meshes/{asset}.glb` would be tracked as meshes/t1.glb while the command reads the
# literal file, and `fish{1}.glb` fails the whole run (docs/robustness.md): such paths are refused.
PATH_PATTERN = "^[^{}]*$"


def braces_problem(path) -> str:
    """Why a path with '{' or '}' is refused, naming it."""
    return (f"path {short_repr(display_path(path), 200)} holds '{{' or '}}', which Snakemake reads as a wildcard "
            "(it would track another file, or fail); rename the file, or name a link to it, without braces")


def check_no_braces(path, where: str) -> None:
    """Refuse a path with '{' or '}' before any workflow sees it: one ConfigError naming `where` and the path."""
    if "{" in str(path) or "}" in str(path):
        raise ConfigError(f"{where}: {braces_problem(path)}")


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
    if err.validator == "pattern" and err.validator_value == PATH_PATTERN:
        raise ConfigError(f"{config_name}: key '{key}': {braces_problem(err.instance)}")
    if "propertyNames" in err.schema_path:
        raise ConfigError(f"{config_name}: key '{key}': name {short_repr(err.instance)} is not allowed (names are {NAME_RULE})")
    raise ConfigError(f"{config_name}: key '{key}': {schema_message(err)}")


def deep_merge(base: dict, override: dict) -> dict:
    """`override` laid over `base` key by key; `weights` and `ground_truth` maps are replaced whole."""
    out = copy.deepcopy(base)
    for k, v in (override or {}).items():
        if isinstance(v, dict) and isinstance(out.get(k), dict) and k not in ("weights", "ground_truth"):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def resolve(config: dict) -> dict:
    """The preset's sections overlaid with the user's; feature backends always a list."""
    preset = config.get("preset", DEFAULT_PRESET)
    if preset not in PRESETS:
        raise ConfigError(f"config.yaml: key 'preset': unknown preset {preset!r} (known: {', '.join(PRESETS)})")
    out = {k: v for k, v in config.items() if k not in SECTIONS}
    for section in SECTIONS:
        out[section] = deep_merge(PRESETS[preset][section], config.get(section) or {})
    backend = out["features"]["backend"]
    out["features"]["backend"] = [backend] if isinstance(backend, str) else list(backend)
    out.setdefault("seed", DEFAULT_SEED)
    out["preset"] = preset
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


# Values a config may hold once its YAML aliases are expanded: an anchor that names another alias,
# nested a few times, is a file of a few lines that stands for billions of values, and validation,
# copying and error messages all see the expanded document (`tritex.runtime.expansion`).
MAX_CONFIG_VALUES = 1_000_000


def _config_loader():
    """A SafeLoader that refuses a key twice in one mapping (plain YAML keeps the last silently)."""
    import yaml

    class ConfigLoader(yaml.SafeLoader):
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

    return ConfigLoader


class _DuplicateKey(Exception):
    def __init__(self, key, line: int):
        super().__init__(f"line {line}: duplicate key {key!r} (YAML would silently keep only the last one)")


def load_yaml(path) -> dict:
    """A YAML file as a mapping; a missing file, bad YAML, a duplicate key or an alias bomb is a one-line ConfigError."""
    import yaml

    path = Path(path)
    try:
        data = yaml.load(path.read_text(), Loader=_config_loader())
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except _DuplicateKey as exc:
        raise ConfigError(f"{path}: {exc}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    except RecursionError:
        raise ConfigError(f"{path}: not valid YAML (nested too deeply to read)") from None
    if expanded_values(data, MAX_CONFIG_VALUES) > MAX_CONFIG_VALUES:  # aliases are shared objects until expanded
        raise ConfigError(f"{path}: its YAML aliases expand to more than {MAX_CONFIG_VALUES:,} values, or nest too deep "
                          "(an alias bomb?); write the values out instead of nesting aliases")
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level")
    return data
