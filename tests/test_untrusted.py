"""Untrusted files and names: a checkpoint cannot run code, a name cannot leave results/, caps hold from headers."""

import io
import json
import os
from pathlib import Path

import pytest
import torch

from conftest import DEMO
from tritex.cli import main
from tritex.io import MeshError
from tritex.train import CHECKPOINT_FORMAT, load_checkpoint, read_checkpoint


def run_cli(capsys, *argv):
    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err.strip()


# ---------------------------------------------------------------------------------------------
# model checkpoints


class CreatesFile:
    """Pickles as a call to open(marker, "w"): loading it with plain pickle creates the marker."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def malicious_checkpoint(path: Path, marker: Path) -> Path:
    torch.save({"format": CHECKPOINT_FORMAT, "model_state": {}, "payload": CreatesFile(marker)}, path)
    return path


def test_malicious_pickle_is_refused_without_running(tmp_path, capsys):
    marker = tmp_path / "pwned"
    evil = malicious_checkpoint(tmp_path / "evil.pt", marker)
    code, err = run_cli(capsys, "transfer", evil, DEMO / "fish" / "shark.glb", tmp_path / "out.glb")
    assert code == 2 and len(err.splitlines()) == 1, err
    assert str(evil) in err and "refused to load model checkpoint" in err and "open" in err and "tritex train" in err
    assert not marker.exists() and not (tmp_path / "out.glb").exists()
    # Control: the file really is hostile; a plain unpickling creates the marker.
    torch.load(evil, weights_only=False)
    assert marker.exists()


def test_malicious_partial_checkpoint_is_ignored_without_running(tmp_path):
    """The resume path reads the partial checkpoint through the same loader."""
    marker = tmp_path / "pwned"
    evil = malicious_checkpoint(tmp_path / "model.partial.pt", marker)
    with pytest.raises(MeshError, match="refused to load model checkpoint") as info:
        read_checkpoint(evil)
    assert info.value.path == str(evil)
    assert not marker.exists()


def test_checkpoint_with_numpy_arrays_and_rng_state_loads(tmp_path):
    """What train() writes (numpy PCA and NN arrays, numpy RNG state) is allowed, so old checkpoints load."""
    import numpy as np

    state = {"format": CHECKPOINT_FORMAT, "pca": {"mean": np.arange(3.0), "components": np.eye(3, dtype=np.float32)},
             "nn": {"samples": 3, "points": np.zeros((3, 3), np.float32)}, "labels": np.array(["a", "b"]),
             "rng_numpy": np.random.default_rng(0).bit_generator.state, "model_state": {"w": torch.ones(2)}}
    torch.save(state, tmp_path / "ok.pt")
    back = load_checkpoint(tmp_path / "ok.pt")
    assert np.array_equal(back["pca"]["mean"], np.arange(3.0)) and back["pca"]["components"].dtype == np.float32
    assert list(back["labels"]) == ["a", "b"] and torch.equal(back["model_state"]["w"], torch.ones(2))


def test_object_arrays_are_refused(tmp_path):
    """An object-dtype array could carry any pickled object, so it is not on the allow-list."""
    import numpy as np

    torch.save({"format": CHECKPOINT_FORMAT, "x": np.array([{"a": 1}], dtype=object)}, tmp_path / "obj.pt")
    with pytest.raises(MeshError, match="refused to load model checkpoint"):
        load_checkpoint(tmp_path / "obj.pt")


def test_foreign_checkpoint_says_how_to_regenerate(tmp_path):
    torch.save({"state_dict": {}}, tmp_path / "other.pt")
    with pytest.raises(MeshError, match=r"not a tritex model checkpoint.*regenerate it with `tritex train`"):
        load_checkpoint(tmp_path / "other.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a zip or a pickle")
    with pytest.raises(MeshError, match=r"cannot read model checkpoint.*regenerate"):
        load_checkpoint(tmp_path / "junk.pt")
