"""Transfer: self-transfer reproduces the source, the frame round trip holds, raw targets run the whole chain."""

import io
import json

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial import cKDTree

from conftest import shared_mesh
from test_train import MODEL_SECTION, prepare, small_config
from tritex.transfer.bake import validate_gltf, ValidatorMissing
from tritex.eval.evaluate import evaluate_pair
from tritex.runtime.errors import MeshError
from tritex.geometry.mesh_io import load_mesh
from tritex.geometry.stages import normalize_file, read_transform, simplify_file
from tritex.model.train import train
from tritex.config.settings import Bake
from tritex.transfer.network_field import load_model
from tritex.transfer.apply import transfer_one, transfer_raw

SELF_PSNR_DB = 20.0  # 300 steps at R = 32 without augmentation, measured about 24-27 dB


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("transfer")
    torch.set_num_threads(1)
    paths, _ = prepare(tmp, variants=0)
    cfg = small_config(augment=False, steps=300, lr_network=2e-3, lr_mlp=2e-3, view_bank=16)
    train(tmp / "n.glb", paths, [], tmp / "m.pt", cfg, MODEL_SECTION, tmp / "n.json", log=io.StringIO())
    return tmp, load_model(tmp / "m.pt", "cpu")


def test_self_transfer_reproduces_the_source(model):
    tmp, m = model
    out = tmp / "self.glb"
    transfer_one(m, tmp / "n.glb", tmp / "f0.h5", tmp / "n.json", out, "network", Bake(size=256), palette="none", align="none")
    src = shared_mesh("fish/quaternius_fish3.glb")
    net = evaluate_pair(tmp / "n.glb", out, read_transform(tmp / "n.json"), src, size=128)
    assert net["psnr"] > SELF_PSNR_DB, net
    nn_out = tmp / "self_nn.glb"
    transfer_one(m, tmp / "n.glb", tmp / "f0.h5", tmp / "n.json", nn_out, "nn", Bake(size=256), palette="none", align="none")
    nn = evaluate_pair(tmp / "n.glb", nn_out, read_transform(tmp / "n.json"), src, size=128)
    assert nn["psnr"] > SELF_PSNR_DB, nn
    # Not a constant colour: the result carries the source's palette.
    assert net["sharpness"] > 0.3 and net["hist_to_source"] < 0.8


@pytest.mark.parametrize("mode", ["texture", "vertex"])
def test_frame_round_trip_restores_original_vertices(model, tmp_path, mode):
    _, m = model
    src = shared_mesh("fish/quaternius_shark.glb")
    normalize_file(src, tmp_path / "n.glb", tmp_path / "n.json", (0, 35, 10))
    simplified = simplify_file(tmp_path / "n.glb", tmp_path / "s.glb", 2000)
    from tritex.features import FeatureConfig, extract_features, feature_attrs
    from tritex.features.store import write_features
    from tritex.features import settings_json as feature_settings_json

    cfg = FeatureConfig()
    write_features(tmp_path / "f.h5", extract_features(simplified, cfg), simplified.vertices, simplified.faces,
                   feature_attrs(cfg) | {"settings": feature_settings_json(cfg)})
    out = tmp_path / "out.glb"
    transfer_one(m, tmp_path / "n.glb", tmp_path / "f.h5", tmp_path / "n.json", out, "network", Bake(mode=mode, size=128), palette="none", align="none")
    original = load_mesh(src).vertices
    result = trimesh.load(out, force="mesh")
    dist, _ = cKDTree(original).query(result.vertices)
    assert dist.max() < 1e-5 * np.ptp(original, axis=0).max()
    back, _ = cKDTree(result.vertices).query(original)
    assert back.max() < 1e-5 * np.ptp(original, axis=0).max()
    if mode == "vertex":
        assert np.allclose(result.vertices, original, atol=1e-4)
    try:
        report = validate_gltf(out)
    except ValidatorMissing as exc:  # scripts/setup.sh installs it: missing is a broken setup, not a skip
        pytest.fail(f"{exc} (scripts/setup.sh installs it)")
    assert report["issues"]["numErrors"] == 0


def test_features_from_another_backend_are_refused(model, tmp_path):
    tmp, m = model
    from tritex.features.store import read_features, write_features

    f = read_features(tmp / "f0.h5")
    write_features(tmp_path / "other.h5", f.features, f.vertices, f.faces, {**f.attrs, "backend": "multiview"})
    with pytest.raises(MeshError, match="backend"):
        transfer_one(m, tmp / "n.glb", tmp_path / "other.h5", tmp / "n.json", tmp_path / "x.glb", "network", align="none")
    assert not (tmp_path / "x.glb").exists()


def test_raw_target_runs_the_whole_chain(model, tmp_path):
    _, m = model
    src = shared_mesh("fish/quaternius_fish2.glb")
    out = tmp_path / "fish2.glb"
    baked = transfer_raw(m, src, out, "nn", Bake(size=128), palette="none", align="none")
    assert baked.has_texture
    scene = trimesh.load(out)
    assert len(scene.geometry) == 1
    assert np.allclose(trimesh.load(out, force="mesh").bounds, trimesh.load(src, force="mesh").bounds, atol=1e-4)


def test_source_palette_is_exact_for_flat_colours_and_absent_for_textures():
    from tritex.transfer.palette import source_palette

    rng = np.random.default_rng(0)
    flat = np.array([[1.0, 0.5, 0.0], [1.0, 1.0, 1.0], [0.0, 0.0, 0.0]])[rng.integers(3, size=5000)]
    assert sorted(map(tuple, source_palette(flat).round(4))) == [(0, 0, 0), (1, 0.502, 0), (1, 1, 1)]
    assert source_palette(rng.random((20000, 3))) is None
    assert len(source_palette(rng.integers(0, 4, (20000, 3)) / 3.0)) == 64
    assert source_palette(rng.integers(0, 4, (20000, 3)) / 3.0, max_colors=63) is None


def test_palette_transfer_uses_only_source_colours(model):
    from tritex.features.store import read_features
    from tritex.transfer.apply import colour_field
    from tritex.transfer.palette import source_palette

    tmp, m = model
    features = read_features(tmp / "f0.h5")
    points = features.vertices.astype(np.float32)
    palette = source_palette(m.checkpoint["nn"]["colors"])
    snapped = colour_field(m, features, "network", "source")(points)
    raw = colour_field(m, features, "network", "none")(points)
    distance = np.min(np.linalg.norm(snapped[:, None] - palette[None], axis=-1), axis=1)
    assert distance.max() < 1e-6
    assert np.min(np.linalg.norm(raw[:, None] - palette[None], axis=-1), axis=1).max() > 1e-3
    # Snapping picks the nearest palette colour, so it never moves a colour further than any other choice.
    chosen = np.linalg.norm(snapped - raw, axis=1)
    best = np.min(np.linalg.norm(raw[:, None] - palette[None], axis=-1), axis=1)
    assert np.allclose(chosen, best, atol=1e-5)
    with pytest.raises(ValueError, match="unknown palette"):
        colour_field(m, features, "network", "off")


def test_cli_transfer_snaps_by_the_models_preset(model, tmp_path):
    """By hand, `tritex transfer` gives what the workflow gives: the cpu preset snaps a flat-coloured source."""
    from tritex.cli import main
    from tritex.render.images import linear_to_srgb
    from tritex.transfer.palette import source_palette

    tmp, m = model
    palette = source_palette(m.checkpoint["nn"]["colors"])
    assert palette is not None and len(palette) <= 8  # the clownfish has a handful of flat colours
    common = [str(tmp / "n.glb")]
    flags = ["--features", str(tmp / "f0.h5"), "--frame", str(tmp / "n.json"), "--bake-mode", "vertex", "--method", "network"]
    colours = {}
    for label, extra in (("default", []), ("none", ["--palette", "none"])):
        out = tmp_path / f"{label}.glb"
        assert main(["transfer", str(tmp / "m.pt"), *common, str(out), *flags, *extra]) == 0
        colours[label] = linear_to_srgb(load_mesh(out).colors[:, :3])
    off_palette = lambda c: np.min(np.linalg.norm(c[:, None] - palette[None], axis=-1), axis=1).max()  # noqa: E731
    # 8-bit linear storage costs up to a few sRGB levels in the darks.
    assert off_palette(colours["default"]) < 0.03
    assert off_palette(colours["none"]) > 0.1


def test_cli_transfer_takes_the_presets_method(model, tmp_path, capsys):
    """Without --method, a transfer runs the preset's transfer.method (fmap for cpu), as the workflow would:
    from a checkpoint alone that method cannot run, and the error says which method and what it lacks."""
    from tritex.cli import main

    tmp, _ = model
    out = tmp_path / "x.glb"
    assert main(["transfer", str(tmp / "m.pt"), str(tmp / "n.glb"), str(out), "--features", str(tmp / "f0.h5"),
                 "--frame", str(tmp / "n.json")]) == 1
    err = capsys.readouterr().err
    assert "--method fmap (the preset's transfer.method) needs the source's normalized mesh and feature file" in err, err
    assert "--method network" in err and not out.exists()
