"""The model checkpoint format: what `tritex train` writes and `tritex transfer` reads, and how it is read safely."""

from __future__ import annotations

import io
import pickle
import re
from pathlib import Path

import numpy as np
import torch

from tritex.runtime.atomic import write_bytes_atomic
from tritex.runtime.errors import CheckpointError, schema_message
from tritex.runtime.expansion import expanded_values
from tritex.model.network import HEADS
from tritex.config.settings import PRESETS
from tritex.model.triplane import DEFAULT_PE_FREQUENCIES, pe_channels

CHECKPOINT_FORMAT = "tritex-model/1"


def save_checkpoint(path, payload: dict) -> None:
    """Serialise in memory, then write atomically: torch.save reports a full disk as an opaque RuntimeError."""
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    write_bytes_atomic(path, buffer.getvalue())


# What a checkpoint may hold besides tensors and plain values: numpy arrays of numbers or text
# (PCA, nearest-neighbour reference, RNG state). No object arrays, no other classes or functions.
CHECKPOINT_GLOBALS = [
    np.ndarray,
    np.dtype,
    np.zeros(0).__reduce__()[0],  # numpy's array-rebuilding function, wherever this numpy keeps it
    *{type(np.dtype(code)) for code in "?bhilqpBHILQPefdgFDGSU"},
]
REGENERATE = "regenerate it with `tritex train` (in a workflow: delete it and rerun snakemake)"
# Values a checkpoint's pickle may stand for with its shared references expanded (`tritex.runtime.expansion`):
# a model holds a few thousand (state names, loss history); a pickle of 200 bytes can stand for billions.
MAX_CHECKPOINT_VALUES = 1_000_000
# The largest triplane a checkpoint may ask transfer to build (the config schema's triplane.resolution maximum).
MAX_RESOLUTION = 1024


def _check_archive(path) -> None:
    """A torch zip archive whose every record is stored, so nothing in it inflates beyond the file's own size.

    torch.save writes records stored (they are memory-mapped); a deflated record could hold a
    zip bomb, and the legacy non-zip format declares storage sizes that are allocated before they are read.
    """
    import zipfile

    if not zipfile.is_zipfile(path):
        raise CheckpointError(path, f"cannot read model checkpoint (not a torch file); {REGENERATE}")
    with zipfile.ZipFile(path) as archive:
        packed = [r for r in archive.infolist() if r.compress_type != zipfile.ZIP_STORED or r.file_size != r.compress_size]
    if packed:
        worst = max(packed, key=lambda r: r.file_size)
        raise CheckpointError(path, f"refused to load model checkpoint: its record {worst.filename!r} is compressed "
                                    f"({worst.compress_size:,} bytes that inflate to {worst.file_size:,}); torch writes "
                                    f"none; {REGENERATE}")


def read_checkpoint(path, map_location="cpu") -> dict:
    """torch.load that runs no code from the file: only tensors, plain values and numeric numpy arrays.

    A pickle that names anything else (a function to call on load, a class) is refused
    before any of it runs, with a CheckpointError that names the file and what it asked for; so is
    an archive with compressed records (`_check_archive`) and a pickle whose shared references
    stand for more than MAX_CHECKPOINT_VALUES values.
    """
    _check_archive(path)
    try:
        with torch.serialization.safe_globals(CHECKPOINT_GLOBALS):
            ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        wanted = re.search(r"GLOBAL (\S+)|got <class '([^']+)'>", str(exc))
        if wanted is None:
            raise CheckpointError(path, f"cannot read model checkpoint (not a torch file); {REGENERATE}") from None
        what = next(g for g in wanted.groups() if g)
        raise CheckpointError(path, f"refused to load model checkpoint: it asks to run or build {what}; {REGENERATE}") from None
    except Exception as exc:
        raise CheckpointError(path, f"cannot read model checkpoint ({type(exc).__name__}); {REGENERATE}") from None
    if expanded_values(ckpt, MAX_CHECKPOINT_VALUES) > MAX_CHECKPOINT_VALUES:
        raise CheckpointError(path, f"refused to load model checkpoint: its shared references stand for more than "
                                    f"{MAX_CHECKPOINT_VALUES:,} values, or nest too deep; {REGENERATE}")
    return ckpt


def _validator():
    """jsonschema for checkpoints, with `tensor` and `ndarray` (numeric numpy arrays) among its types."""
    import jsonschema

    checker = jsonschema.Draft202012Validator.TYPE_CHECKER.redefine_many({
        "tensor": lambda _, value: isinstance(value, torch.Tensor),
        "ndarray": lambda _, value: isinstance(value, np.ndarray) and value.dtype.kind in "biuf",
    })
    return jsonschema.validators.extend(jsonschema.Draft202012Validator, type_checker=checker)(CHECKPOINT_SCHEMA)


_COUNT = {"type": "integer", "minimum": 1}
# What transfer reads of a checkpoint, with the types and bounds it relies on. The other keys a
# checkpoint holds (training history, thread choices, RNG states) are read by nobody but a resumed run.
CHECKPOINT_SCHEMA = {
    "type": "object",
    "required": ["format", "train_config", "model_config", "model_state", "pca", "nn"],
    "properties": {
        "format": {"const": CHECKPOINT_FORMAT},
        "preset": {"enum": list(PRESETS)},
        "settings_hash": {"type": "string", "maxLength": 64},
        "train_config": {
            "type": "object",
            "required": ["resolution", "pe_frequencies"],
            "properties": {"resolution": {"type": "integer", "minimum": 8, "maximum": MAX_RESOLUTION},
                           "pe_frequencies": {"type": "integer", "minimum": 0}},
        },
        "model_config": {
            "type": "object",
            "required": ["in_channels"],
            "additionalProperties": False,
            "properties": {
                "in_channels": _COUNT, "channels": _COUNT, "out_channels": _COUNT, "groups": _COUNT, "mlp_hidden": _COUNT,
                "unet_channels": {"type": "array", "items": _COUNT, "minItems": 2, "maxItems": 2},
                "res_blocks": {"type": "integer", "minimum": 0, "maximum": 64},
                "pe_frequencies": {"type": "integer", "minimum": 0},
                "padding_mode": {"enum": ["zeros", "border"]},
                "head": {"enum": list(HEADS)},
            },
        },
        "model_state": {"type": "object", "additionalProperties": {"type": "tensor"}},
        "pca": {
            "type": "object",
            "required": ["mean", "components", "explained_variance"],
            "properties": {"mean": {"type": "ndarray"}, "components": {"type": "ndarray"},
                           "explained_variance": {"type": "ndarray"}, "whiten": {"type": "boolean"}},
        },
        "nn": {
            "type": "object",
            "required": ["features", "colors", "points"],
            "properties": {"features": {"type": "ndarray"}, "colors": {"type": "ndarray"}, "points": {"type": "ndarray"},
                           "samples": {"type": "integer", "minimum": 0}, "seed": {"type": "integer"}},
        },
        "features": {"type": "object", "additionalProperties": {"type": ["string", "integer", "number", "boolean"]}},
    },
}


def _shape_problem(ckpt: dict) -> str | None:
    """The first array whose shape does not fit the others, or None: the PCA maps D features to the
    network's k, and the nn reference holds one colour, point and k features per sample."""
    pca, nn = ckpt["pca"], ckpt["nn"]
    arrays = {"pca.mean": 1, "pca.components": 2, "pca.explained_variance": 1, "nn.features": 2, "nn.colors": 2, "nn.points": 2}
    for key, ndim in arrays.items():
        section, name = key.split(".")
        if ckpt[section][name].ndim != ndim:
            return f"{key} has shape {ckpt[section][name].shape}, not {ndim}-D"
    mean, components, variance = pca["mean"], pca["components"], pca["explained_variance"]
    pe_frequencies = ckpt["model_config"].get("pe_frequencies", DEFAULT_PE_FREQUENCIES)
    width = (ckpt["model_config"]["in_channels"] - pe_channels(pe_frequencies)) / 2
    rows = len(nn["points"])
    checks = [
        (components.shape[1] == len(mean), f"pca: components {components.shape} do not fit mean {mean.shape}"),
        (variance.shape == (components.shape[0],), f"pca: explained_variance {variance.shape} does not fit components {components.shape}"),
        (components.shape[0] == width, f"pca: {components.shape[0]} components, but model_config takes {width:g} feature channels"),
        (ckpt["train_config"]["pe_frequencies"] == pe_frequencies,
         "train_config and model_config disagree on pe_frequencies"),
        (nn["points"].shape == (rows, 3) and nn["colors"].shape == (rows, 3), f"nn: points {nn['points'].shape} and colors {nn['colors'].shape} are not (N, 3) each"),
        (nn["features"].shape == (rows, components.shape[0]), f"nn: features {nn['features'].shape} do not fit {rows} points of {components.shape[0]} channels"),
        (nn.get("samples", 0) <= rows, f"nn: {nn.get('samples', 0):,} samples, but it holds {rows:,}"),
    ]
    for ok, problem in checks:
        if not ok:
            return problem
    for name, value in (("pca", pca), ("nn", nn)):
        if not all(np.isfinite(a).all() for a in value.values() if isinstance(a, np.ndarray)):
            return f"{name} holds NaN or infinite values"
    return None


def load_checkpoint(path, map_location="cpu") -> dict:
    """A tritex model checkpoint, read safely (`read_checkpoint`) and checked against CHECKPOINT_SCHEMA and
    its arrays' shapes before anything is built from it; CheckpointError names the file and the key."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(path, "model checkpoint not found")
    ckpt = read_checkpoint(path, map_location)
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(path, f"not a tritex model checkpoint (expected format {CHECKPOINT_FORMAT}); {REGENERATE}")
    errors = sorted(_validator().iter_errors(ckpt), key=lambda e: [str(p) for p in e.absolute_path])
    if errors:
        key = ".".join(str(p) for p in errors[0].absolute_path) or "<top level>"
        raise CheckpointError(path, f"malformed model checkpoint: key '{key}': {schema_message(errors[0])}; {REGENERATE}")
    problem = _shape_problem(ckpt)
    if problem:
        raise CheckpointError(path, f"malformed model checkpoint: {problem}; {REGENERATE}")
    return ckpt


def check_state(path, state: dict, expected: dict) -> None:
    """The checkpoint's model_state against the state a network of its config has (`expected`, built on
    the meta device, so it costs no memory): the same names and shapes, real numbers, finite, and no more
    bytes than the file holds (a tensor can be a zero-stride view of one number, or share another's storage)."""
    missing, extra = sorted(set(expected) - set(state)), sorted(set(state) - set(expected))
    if missing or extra:
        which = f"lacks {missing[0]!r}" if missing else f"has {extra[0]!r}, which its network does not"
        raise CheckpointError(path, f"model_state does not fit its model_config: it {which} "
                                    f"({len(missing)} missing, {len(extra)} unexpected); {REGENERATE}")
    for name, want in expected.items():
        got = state[name]
        if tuple(got.shape) != tuple(want.shape) or not got.dtype.is_floating_point:
            raise CheckpointError(path, f"model_state does not fit its model_config: {name!r} is {got.dtype} "
                                        f"{tuple(got.shape)}, its network has {want.dtype} {tuple(want.shape)}; {REGENERATE}")
    held = sum(t.numel() * t.element_size() for t in state.values())
    if held > Path(path).stat().st_size:
        raise CheckpointError(path, f"model_state stands for {held:,} bytes of weights, more than the file's "
                                    f"{Path(path).stat().st_size:,}; {REGENERATE}")
    bad = next((name for name, t in state.items() if not torch.isfinite(t).all()), None)
    if bad is not None:
        raise CheckpointError(path, f"model_state {bad!r} holds NaN or infinite weights; {REGENERATE}")
