"""ULRSSM's trained DiffusionNet feature extractors, vendored in the package and loaded only if intact.

Why vendored: each checkpoint is about 2 MB and a clone needs no download; `weights_ulrssm/PROVENANCE.json`
names the repository, the commit and each file's sha256, `weights_ulrssm/LICENSE` is its MIT licence.
Why checked: a .pth is a pickle. A file whose sha256 differs from the one recorded here is refused before
anything in it is read, and the recorded ones are read with `torch.load(weights_only=True)`, which builds
tensors and containers only and refuses any other object a pickle names.
"""

from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass
from pathlib import Path

from tritex.runtime.errors import CheckpointError

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights_ulrssm"


@dataclass(frozen=True)
class Checkpoint:
    file: str
    sha256: str
    input: str  # "xyz": vertex positions in the training data's frame; "wks": 128 wave kernel signatures
    in_channels: int
    out_channels: int = 256
    hidden_channels: int = 128
    blocks: int = 4
    k_eig: int = 128  # eigenpairs of DiffusionNet's spectral diffusion (ULRSSM's network default)


CHECKPOINTS = {
    "smal": Checkpoint("smal.pth", "e2ebd645c735b48b1469eb5cc936cf02e0f1d9f675e28c189a5724b5c0456037", "xyz", 3),
    "dt4d": Checkpoint("dt4d.pth", "1a783f607294d2aef46d1aef946407e8d54d153be89af48f0322d804e3e4cbc4", "wks", 128),
}


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def read_checkpoint(path) -> dict:
    """The feature extractor's state dict of a ULRSSM checkpoint, through `weights_only=True` (no code runs)."""
    import pickle

    import torch

    try:
        record = torch.load(path, map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError, ValueError) as exc:
        raise CheckpointError(path, f"refused: not a plain tensor checkpoint ({type(exc).__name__}: {exc})") from None
    try:
        return dict(record["networks"]["feature_extractor"])
    except (KeyError, TypeError):
        raise CheckpointError(path, "not a ULRSSM checkpoint: no networks.feature_extractor") from None


def load_extractor(name: str, path=None):
    """geomfum's DiffusionNet with checkpoint `name`'s weights (every key matched), in eval mode.

    `path` defaults to the vendored file; whatever it is, its sha256 must be the one recorded for `name`.
    """
    if name not in CHECKPOINTS:
        raise ValueError(f"unknown ULRSSM checkpoint {name!r}; known: {sorted(CHECKPOINTS)}")
    spec = CHECKPOINTS[name]
    path = Path(path) if path is not None else WEIGHTS_DIR / spec.file
    if not path.is_file():
        raise CheckpointError(path, f"ULRSSM checkpoint {name!r} not found")
    found = sha256_of(path)
    if found != spec.sha256:
        raise CheckpointError(path, f"sha256 {found[:12]}... is not the recorded {spec.sha256[:12]}... of {name!r}: refused")
    state = read_checkpoint(path)
    from geomfum.wrap.diffusionnet import DiffusionNet

    net = DiffusionNet(in_channels=spec.in_channels, out_channels=spec.out_channels, hidden_channels=spec.hidden_channels,
                       n_block=spec.blocks, k_eig=spec.k_eig, dropout=True)
    try:
        net.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise CheckpointError(path, f"does not fit geomfum's DiffusionNet: {exc}") from None
    return net.eval()


@functools.lru_cache(maxsize=None)
def vendored_extractor(name: str):
    """`load_extractor(name)` of the vendored file, checked and loaded once per process."""
    return load_extractor(name)
