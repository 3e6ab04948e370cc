"""One settings tree: the presets, the schema, the runtime classes and the CLI agree on every key and default."""

import dataclasses
import inspect
import re
import typing
from pathlib import Path

import pytest
import yaml

from tritex.config import settings
from tritex.config.loading import PRESETS, SCHEMA_PATH, resolve, validate
from tritex.config.settings import CPU, DEFAULT_PRESET, DEFAULT_SEED, PAPER, SECTIONS, Settings, as_dict, replace_nested

SCHEMA = yaml.safe_load(Path(SCHEMA_PATH).read_text())
PY_TO_SCHEMA = {int: "integer", float: "number", bool: "boolean", str: "string", tuple: "array", list: "array", dict: "object"}


def section_class(name: str):
    return typing.get_type_hints(Settings)[name]


def schema_types(prop: dict) -> set[str]:
    """The JSON types a schema property allows ($ref and oneOf followed)."""
    if "$ref" in prop:
        return schema_types(SCHEMA["$defs"][prop["$ref"].rsplit("/", 1)[1]])
    if "oneOf" in prop:
        return set().union(*(schema_types(p) for p in prop["oneOf"]))
    kind = prop["type"]
    return {kind} if isinstance(kind, str) else set(kind)


def python_type(cls, key: str) -> str:
    hint = typing.get_type_hints(cls)[key]
    return PY_TO_SCHEMA[typing.get_origin(hint) or hint]


def minimal_config(**sections) -> dict:
    return {"categories": {"fish": {"sources": {"blub": "blub.glb"}}}, **sections}


def test_the_schema_has_exactly_the_trees_sections():
    schema_sections = {k for k, v in SCHEMA["properties"].items() if "properties" in v and k not in ("categories",)}
    assert schema_sections == set(SECTIONS)


@pytest.mark.parametrize("section", SECTIONS)
def test_schema_and_tree_agree_on_keys_and_types(section):
    props = SCHEMA["properties"][section]["properties"]
    keys = [f.name for f in dataclasses.fields(section_class(section))]
    assert set(props) - set(keys) == set(), f"schema keys of {section} missing from the settings tree"
    assert set(keys) - set(props) == set(), f"settings keys of {section} missing from the schema"
    for key in keys:
        assert python_type(section_class(section), key) in schema_types(props[key]), f"{section}.{key}: type differs"


def test_the_schema_carries_no_defaults_of_its_own():
    """Defaults live in tritex/config/settings.py only; if the schema ever carries some, they must be the tree's."""
    for section in SECTIONS:
        for key, prop in SCHEMA["properties"][section]["properties"].items():
            if "default" in prop:
                assert prop["default"] == as_dict(CPU)[section][key], f"{section}.{key}"


@pytest.mark.parametrize("preset", ["cpu", "paper"])
def test_every_preset_validates_against_the_schema(preset):
    validate(minimal_config(preset=preset, seed=DEFAULT_SEED, **PRESETS[preset]))


def test_presets_are_the_tree_as_dicts():
    assert PRESETS == {"cpu": as_dict(CPU), "paper": as_dict(PAPER)}
    assert as_dict(settings.PRESETS[DEFAULT_PRESET]) == PRESETS[DEFAULT_PRESET]
    assert CPU == Settings()
    # Lists, as a YAML config would give them, so a user's section lays over a preset's the same way.
    assert PRESETS["cpu"]["augment"]["scale"] == [0.5, 1.7] and PRESETS["paper"]["features"]["backend"] == ["diff3f"]


def test_the_paper_preset_is_written_as_changes_from_cpu():
    assert PAPER.model.mlp_hidden == 128 and CPU.model.mlp_hidden == 64
    assert PAPER.model.out_channels == CPU.model.out_channels  # not changed, so inherited
    assert PAPER.limits == CPU.limits and PAPER.evaluation == CPU.evaluation
    with pytest.raises(TypeError):
        replace_nested(CPU, {"model": {"no_such_key": 1}})
    with pytest.raises(KeyError):
        replace_nested(CPU, {"no_such_section": {}})
    with pytest.raises(dataclasses.FrozenInstanceError):
        CPU.train.steps = 1


def test_resolve_lays_the_users_sections_over_the_preset():
    out = resolve(minimal_config(preset="paper", model={"channels": 8}))
    assert out["model"] == {**as_dict(PAPER.model), "channels": 8}
    assert out["preset"] == "paper" and out["seed"] == DEFAULT_SEED
    assert resolve(minimal_config())["preset"] == DEFAULT_PRESET


def test_runtime_classes_take_their_defaults_from_the_tree():
    from tritex.features import FeatureConfig
    from tritex.geometry.stages import augment_file
    from tritex.model.network import ModelConfig
    from tritex.geometry.safe_load import Limits
    from tritex.model.train import TrainConfig
    from tritex.transfer.bake import bake_texture
    from tritex.model.triplane import DEFAULT_PE_FREQUENCIES

    train = TrainConfig()
    assert {k: getattr(train, k) for k in as_dict(CPU.train)} == dataclasses.asdict(CPU.train)
    assert (train.seed, train.resolution, train.pe_frequencies, train.feature_dims) == (
        DEFAULT_SEED, CPU.triplane.resolution, CPU.triplane.pe_frequencies, CPU.features.dims)
    assert DEFAULT_PE_FREQUENCIES == CPU.triplane.pe_frequencies

    model = ModelConfig(in_channels=2 * 16 + 16)
    assert {k: getattr(model, k) for k in as_dict(CPU.model)} == dataclasses.asdict(CPU.model)
    for preset in (CPU, PAPER):
        built = ModelConfig.from_section(preset.model, 2 * 16 + 16)
        assert {k: getattr(built, k) for k in as_dict(preset.model)} == dataclasses.asdict(preset.model)

    features = FeatureConfig()
    assert (tuple(features.backends), features.weights, features.views, features.view_size, features.seed) == (
        CPU.features.backend, CPU.features.weights, CPU.features.views, CPU.features.view_size, DEFAULT_SEED)

    assert {k: inspect.signature(augment_file).parameters[k].default for k in ("cfg", "seed")} == {"cfg": CPU.augment, "seed": DEFAULT_SEED}

    bake_defaults = {k: v.default for k, v in inspect.signature(bake_texture).parameters.items() if k in ("size", "gutter", "uv_mode")}
    assert bake_defaults == {k: getattr(CPU.bake, k) for k in ("size", "gutter", "uv_mode")}
    assert Limits is settings.Limits and Limits() == CPU.limits

    from tritex.transfer.apply import colour_field, transfer_one, transfer_raw

    for fn in (transfer_one, transfer_raw, colour_field):  # the Python API's transfer defaults are the tree's
        params = inspect.signature(fn).parameters
        assert {k: params[k].default for k in ("method", "palette")} == {"method": CPU.transfer.method, "palette": CPU.transfer.palette}
    assert inspect.signature(transfer_one).parameters["align"].default == CPU.transfer.align
    assert inspect.signature(transfer_one).parameters["settings"].default is CPU.bake


# (subcommand, option dest) -> the settings key it mirrors ("seed" and "preset" are top-level keys).
CLI_MIRRORS = {
    ("normalize", "max_faces"): "limits.max_faces",
    ("normalize", "max_texture_size"): "limits.max_texture_size",
    ("normalize", "max_file_mb"): "limits.max_file_mb",
    ("normalize", "max_texture_pixels"): "limits.max_texture_pixels",
    ("normalize", "max_images"): "limits.max_images",
    ("normalize", "max_instanced_faces"): "limits.max_instanced_faces",
    ("normalize", "on_exceed"): "limits.on_exceed",
    ("augment", "seed"): "seed",
    ("augment", "scale"): "augment.scale",
    ("augment", "rotation"): "augment.rotation_deg",
    ("augment", "anisotropic"): "augment.anisotropic",
    ("features", "views"): "features.views",
    ("features", "view_size"): "features.view_size",
    ("features", "seed"): "seed",
    ("triplane", "resolution"): "triplane.resolution",
    ("triplane", "dims"): "features.dims",
    ("triplane", "pe_frequencies"): "triplane.pe_frequencies",
    ("train", "preset"): "preset",
    ("transfer", "preset"): "preset",
    ("transfer", "bake_mode"): "bake.mode",
    ("transfer", "bake_size"): "bake.size",
    ("transfer", "gutter"): "bake.gutter",
    ("transfer", "uv_mode"): "bake.uv_mode",
    ("run", "preset"): "preset",
    ("evaluate-pair", "size"): "evaluation.size",
    ("evaluate-pair", "inception"): "evaluation.inception_weights",
    ("evaluate-pair", "clip"): "evaluation.clip_weights",
}


def tree_default(key: str):
    if key == "seed":
        return DEFAULT_SEED
    if key == "preset":
        return DEFAULT_PRESET
    section, name = key.split(".")
    return getattr(getattr(CPU, section), name)


def cli_options() -> dict:
    from tritex.cli import build_parser

    subs = next(a for a in build_parser()._actions if a.dest == "command").choices
    return {(cmd, action.dest): action for cmd, sub in subs.items() for action in sub._actions}


@pytest.mark.parametrize("option, key", sorted(CLI_MIRRORS.items()), ids=lambda v: "-".join(v) if isinstance(v, tuple) else v)
def test_cli_options_that_mirror_a_setting_have_its_default_and_show_it(option, key):
    action = cli_options()[option]
    default = tree_default(key)
    assert action.default == default, f"tritex {option[0]} --{option[1]}: default {action.default!r}, settings {key} = {default!r}"
    if isinstance(default, (int, float, str)) and not isinstance(default, bool) and default != "":
        assert f"default {default}" in action.help, f"tritex {option[0]} --{option[1]}: help does not show the default"


# (subcommand, option dest) -> the settings key whose preset value it takes when not given: these default
# to None, resolved at run time from the preset (a checkpoint's own, or --preset), and their help shows the cpu value.
PRESET_MIRRORS = {
    ("train", "steps"): "train.steps",
    ("run", "method"): "transfer.method",
    ("transfer", "method"): "transfer.method",
    ("transfer", "align"): "transfer.align",
    ("transfer", "palette"): "transfer.palette",
    ("features", "backend"): "features.backend",
    ("correspond", "learned"): "correspond.learned",
    ("transfer", "learned"): "correspond.learned",
}


@pytest.mark.parametrize("option, key", sorted(PRESET_MIRRORS.items()), ids=lambda v: "-".join(v) if isinstance(v, tuple) else v)
def test_cli_options_that_take_the_presets_value_show_it(option, key):
    action = cli_options()[option]
    value = tree_default(key)
    shown = " ".join(value) if isinstance(value, tuple) else str(value)
    assert action.default is None, f"tritex {option[0]} --{option[1]}: default {action.default!r}, not the preset's"
    assert f"{shown} for cpu" in action.help, f"tritex {option[0]} --{option[1]}: help does not show the cpu preset's {shown}"


def test_cli_options_named_after_a_setting_are_in_the_tables():
    """An option whose help names a settings key (`section.key`) must be checked above, with no exceptions."""
    named = {opt for opt, action in cli_options().items()
             if action.help and re.search(r"\b(" + "|".join(SECTIONS) + r")\.[a-z_]+", action.help)}
    assert named <= set(CLI_MIRRORS) | set(PRESET_MIRRORS), named - set(CLI_MIRRORS) - set(PRESET_MIRRORS)


def test_the_schema_and_the_cli_offer_the_tables_choices():
    """The methods and heads are tables (`tritex.transfer.methods`, `tritex.model.heads`): the schema's enums
    and the CLI's choices are theirs."""
    from tritex.model.heads import HEADS
    from tritex.transfer.methods import ALIGN_MODES, METHODS, PALETTES

    transfer = SCHEMA["properties"]["transfer"]["properties"]
    assert transfer["method"]["enum"] == list(METHODS) and transfer["compare"]["items"]["enum"] == list(METHODS)
    assert transfer["align"]["enum"] == list(ALIGN_MODES) and transfer["palette"]["enum"] == list(PALETTES)
    assert SCHEMA["properties"]["model"]["properties"]["head"]["enum"] == list(HEADS)
    assert list(cli_options()[("transfer", "method")].choices) == list(METHODS) == list(cli_options()[("run", "method")].choices)


@pytest.mark.parametrize("hint", ["INCEPTION_HINT", "CLIP_HINT"])
def test_weight_hints_name_a_key_the_schema_accepts(hint):
    from tritex.eval.metrics import models

    text = getattr(models, hint)
    section, key = re.search(r"set (\w+): \{(\w+): ", text).groups()
    validate(minimal_config(**{section: {key: "/path"}}))


def test_every_option_shows_its_default_in_help():
    """`tritex COMMAND --help` shows each option's default (a setting's, where it mirrors one)."""
    from tritex.cli import build_parser

    subs = next(a for a in build_parser()._actions if a.dest == "command").choices
    for name, sub in subs.items():
        text = " ".join(sub.format_help().split())
        for action in sub._actions:
            if not action.option_strings or action.dest in ("help", "threads") or action.default in (None, False, []):
                continue
            value = action.default
            shown = {str(value)} | ({" ".join(map(str, value)), "-".join(map(str, value))} if isinstance(value, (tuple, list)) else set())
            assert any(f"default {s}" in text or f"default: {s}" in text for s in shown), f"tritex {name} {action.option_strings[0]}: no default shown"
    assert "(default: texture)" not in " ".join(subs["transfer"].format_help().split())  # said once, by its own help
