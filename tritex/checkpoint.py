"""The model checkpoint format: what `tritex train` writes and `tritex transfer` reads, and how it is read safely."""

from __future__ import annotations

import io
import pickle
import re
from pathlib import Path

import numpy as np
import torch

from .atomic import write_bytes_atomic
from .errors import CheckpointError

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


def read_checkpoint(path, map_location="cpu") -> dict:
    """torch.load that runs no code from the file: only tensors, plain values and numeric numpy arrays.

    A pickle that names anything else (a function to call on load, a class) is refused
    before any of it runs, with a CheckpointError that names the file and what it asked for.
    """
    try:
        with torch.serialization.safe_globals(CHECKPOINT_GLOBALS):
            return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        wanted = re.search(r"GLOBAL (\S+)|got <class '([^']+)'>", str(exc))
        if wanted is None:
            raise CheckpointError(path, f"cannot read model checkpoint (not a torch file); {REGENERATE}") from None
        what = next(g for g in wanted.groups() if g)
        raise CheckpointError(path, f"refused to load model checkpoint: it asks to run or build {what}; {REGENERATE}") from None
    except Exception as exc:
        raise CheckpointError(path, f"cannot read model checkpoint ({type(exc).__name__}); {REGENERATE}") from None


def load_checkpoint(path, map_location="cpu") -> dict:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(path, "model checkpoint not found")
    ckpt = read_checkpoint(path, map_location)
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(path, f"not a tritex model checkpoint (expected format {CHECKPOINT_FORMAT}); {REGENERATE}")
    return ckpt
