"""Training: overfitting works, resumption continues from the saved step, NN baseline is exact on self-transfer,
the source-point head copies the source, the CLI's thread settings reach the training process."""

import io
import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from conftest import shared_mesh, tool_env
from tritex.features import FeatureConfig, extract_features, feature_attrs
from tritex.features.store import read_features, write_features
from tritex.geometry.stages import augment_file, normalize_file, simplify_file
from tritex.model.checkpoint import load_checkpoint
from tritex.model.train import TrainConfig, picture_paths, train
from tritex.features import settings_json as feature_settings_json
from tritex.transfer.network_field import LoadedModel, load_model
from tritex.transfer.nn_field import nn_field

MODEL_SECTION = {"channels": 16, "out_channels": 12, "unet_channels": [16, 32], "groups": 4, "mlp_hidden": 32}


def prepare(tmp, rel="fish/quaternius_fish3.glb", variants=1):
    """normalize -> simplify -> features (+ augmented variants), as the workflow does."""
    normalize_file(shared_mesh(rel), tmp / "n.glb", tmp / "n.json")
    simplify_file(tmp / "n.glb", tmp / "s.glb", 2000)
    cfg = FeatureConfig()
    paths, transforms = [], []
    meshes = [(tmp / "s.glb", tmp / "f0.h5")]
    for k in range(variants):
        augment_file(tmp / "s.glb", tmp / f"a{k}.glb", tmp / f"a{k}.json", k)
        meshes.append((tmp / f"a{k}.glb", tmp / f"f{k + 1}.h5"))
        transforms.append(tmp / f"a{k}.json")
    from tritex.geometry.mesh_io import load_mesh

    for glb, h5 in meshes:
        m = load_mesh(glb)
        write_features(h5, extract_features(m, cfg), m.vertices, m.faces, feature_attrs(cfg) | {"settings": feature_settings_json(cfg)})
        paths.append(h5)
    return paths, transforms


def small_config(**kw):
    """A tiny training, fp32 on every CPU: `precision: auto` takes bf16 where the CPU has it natively
    (Intel Xeons with AVX512-BF16 or AMX) and fp32 elsewhere (AMD EPYCs with AVX2 only), so a test on
    auto would measure two different computations on the two families of the reference kind."""
    base = dict(steps=200, views_per_step=2, view_size=48, view_bank=12, resolution=32, pe_frequencies=2,
                feature_dims=8, checkpoint_every=50, appearance_loss="gradient", appearance_weight=0.2, seed=3,
                precision="fp32")
    return TrainConfig(**(base | kw))


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("train")
    torch.set_num_threads(1)
    paths, transforms = prepare(tmp)
    return tmp, paths, transforms


def test_overfitting_cuts_the_loss(prepared):
    tmp, paths, transforms = prepared
    cfg = small_config(augment=False, steps=300, lr_network=2e-3, lr_mlp=2e-3)
    ckpt = train(tmp / "n.glb", paths[:1], [], tmp / "overfit.pt", cfg, MODEL_SECTION, tmp / "n.json", log=io.StringIO())
    mse = np.array([h[2] for h in ckpt["history"]])
    assert len(mse) == 300
    assert mse[-30:].mean() < mse[:10].mean() / 4
    loss_png, views_png = picture_paths(tmp / "overfit.pt")
    assert loss_png.stat().st_size > 0 and views_png.stat().st_size > 0
    loaded = load_checkpoint(tmp / "overfit.pt")
    assert loaded["final"] and "optimizer_state" not in loaded
    assert loaded["train_config"]["feature_dims"] == 8 and loaded["pca"]["components"].shape[0] == 8


@pytest.mark.parametrize("head", ["colour", "source_point"])
def test_resumed_run_continues_from_saved_step(prepared, head):
    tmp, paths, transforms = prepared
    cfg = small_config(steps=40, checkpoint_every=10)
    section = MODEL_SECTION | {"head": head}
    out = tmp / f"resume_{head}.pt"
    train(tmp / "n.glb", paths, transforms, out, cfg, section, log=io.StringIO(), stop_after=25)
    partial = out.with_suffix(".partial.pt")
    assert partial.exists() and not out.exists()
    assert torch.load(partial, weights_only=False)["step"] == 25
    log = io.StringIO()
    resumed = train(tmp / "n.glb", paths, transforms, out, cfg, section, log=log)
    assert "resuming from" in log.getvalue() and "at step 25" in log.getvalue()
    assert [h[0] for h in resumed["history"]] == list(range(1, 41))
    assert out.exists() and not partial.exists()
    assert resumed["model_config"]["head"] == head
    # The resumed run is the uninterrupted run: same RNG stream, same weights.
    straight = train(tmp / "n.glb", paths, transforms, tmp / f"straight_{head}.pt", cfg, section, log=io.StringIO())
    for k, v in straight["model_state"].items():
        assert torch.allclose(v, resumed["model_state"][k], atol=1e-5), k


def test_resume_ignores_a_checkpoint_with_other_settings(prepared):
    tmp, paths, transforms = prepared
    out = tmp / "other.pt"
    train(tmp / "n.glb", paths, transforms, out, small_config(steps=20), MODEL_SECTION, log=io.StringIO(), stop_after=10)
    log = io.StringIO()
    ckpt = train(tmp / "n.glb", paths, transforms, out, small_config(steps=20, seed=4), MODEL_SECTION, log=log)
    assert "other settings" in log.getvalue()
    assert ckpt["history"][0][0] == 1 and len(ckpt["history"]) == 20


def test_training_is_deterministic(prepared):
    tmp, paths, transforms = prepared
    a = train(tmp / "n.glb", paths, transforms, tmp / "d1.pt", small_config(steps=15), MODEL_SECTION, log=io.StringIO())
    b = train(tmp / "n.glb", paths, transforms, tmp / "d2.pt", small_config(steps=15), MODEL_SECTION, log=io.StringIO())
    for k in a["model_state"]:
        assert torch.equal(a["model_state"][k], b["model_state"][k]), k


def test_nn_baseline_is_exact_on_self_transfer(prepared):
    tmp, paths, transforms = prepared
    train(tmp / "n.glb", paths[:1], [], tmp / "nn.pt", small_config(steps=1), MODEL_SECTION, log=io.StringIO())
    model = load_model(tmp / "nn.pt", "cpu")
    source_features = read_features(paths[0])
    field = nn_field(model, source_features)
    ref = model.checkpoint["nn"]
    got = field(np.asarray(ref["points"], np.float64))
    assert np.array_equal(got, np.asarray(ref["colors"]))
    # fish3 has 3 flat colours: the baseline reproduces the palette, no blends.
    assert len(np.unique(np.round(got, 3), axis=0)) <= 6


def test_ablation_switches_change_the_loss(prepared):
    tmp, paths, transforms = prepared
    no_app = train(tmp / "n.glb", paths[:1], [], tmp / "noapp.pt", small_config(steps=5, appearance_weight=0.0, appearance_loss="none"),
                   MODEL_SECTION, log=io.StringIO())
    assert all(h[3] == 0.0 for h in no_app["history"])
    assert all(abs(h[1] - h[2]) < 1e-9 for h in no_app["history"])
    no_mse = train(tmp / "n.glb", paths[:1], [], tmp / "nomse.pt", small_config(steps=5, use_mse=False),
                   MODEL_SECTION, log=io.StringIO())
    assert all(abs(h[1] - 0.2 * h[3]) < 1e-6 for h in no_mse["history"])


def self_transfer_psnr(model_path, mesh_path, features_path, source=None) -> float:
    """PSNR of a model's field on its own source, at the hit pixels of views it was not trained on."""
    from tritex.geometry.mesh_io import load_mesh
    from tritex.model.train import build_view_bank
    from tritex.transfer.network_field import network_field

    bank = build_view_bank(load_mesh(mesh_path), 8, 64, seed=99)
    field = network_field(load_model(model_path, "cpu"), read_features(features_path), source=source)
    err = np.mean((field(bank.points[bank.mask]) - bank.colors[bank.mask]) ** 2)
    return float(-10 * np.log10(max(err, 1e-10)))


@pytest.mark.slow  # 1,000 training steps: 60 s on an idle Xeon
def test_source_point_head_copies_the_source(prepared):
    """Trained on the source and a preprocessing variant (scaled and rotated: the head must undo it to
    find the source point), the head reproduces the source on self-transfer with the source's texels."""
    from tritex.transfer.source_asset import SourceAsset
    from tritex.transfer.network_field import source_point_colours

    tmp, paths, transforms = prepared
    # 1000 steps, on the flat part of the curve. The score depends on the CPU's kernels: in fp32 it was
    # 30.54 dB on an AMD EPYC and 26.15 dB on an Intel Xeon (2026-12-17), and 23.63 dB on the EPYC with
    # OMP_NUM_THREADS=1. A constant (the mean colour) scores 14.2 dB on these views; 22 dB means under
    # about 4 % of the hit pixels take a wrong one of fish3's three colours.
    cfg = small_config(augment=False, steps=1000, lr_network=1e-3, lr_mlp=1e-3)
    out = tmp / "source_point.pt"
    ckpt = train(tmp / "n.glb", paths, transforms, out, cfg, MODEL_SECTION | {"head": "source_point"}, tmp / "n.json",
                 log=io.StringIO())
    distance = np.array([h[2] for h in ckpt["history"]])
    assert distance[-50:].mean() < distance[:10].mean() / 4  # it learned to undo the variant's transform
    assert all(h[3] == 0.0 for h in ckpt["history"])  # no colour loss for a point head
    model = load_model(out, "cpu")
    assert model.net.cfg.head == "source_point"
    psnr = self_transfer_psnr(out, tmp / "n.glb", paths[0], SourceAsset.load(tmp / "n.glb", paths[0]))
    assert psnr >= 22.0, psnr
    # Without the source's files a source point takes the colour of the nearest sample the checkpoint carries.
    ref = model.checkpoint["nn"]
    assert np.array_equal(source_point_colours(model, None)(np.asarray(ref["points"])), np.asarray(ref["colors"]))


def test_train_command_applies_the_thread_settings(prepared):
    """`tritex train --threads 1` runs torch with one intra-op and one inter-op thread and OpenMP's
    short spin, as read back inside the training process (the checkpoint records them)."""
    from tritex.runtime.threads import SHORT_SPIN, THREAD_VARS, WAIT_VARS

    tmp, paths, transforms = prepared
    settings = {"train": {"steps": 2, "views_per_step": 2, "view_size": 32, "view_bank": 4, "checkpoint_every": 2},
                "model": MODEL_SECTION, "triplane": {"resolution": 16, "pe_frequencies": 2}, "features": {"dims": 8}}
    env = {k: v for k, v in tool_env().items() if k not in WAIT_VARS and k not in THREAD_VARS}
    out = tmp / "threads.pt"
    proc = subprocess.run([sys.executable, "-m", "tritex", "train", str(tmp / "n.glb"), str(out), "--features", str(paths[0]),
                           "--settings", json.dumps(settings), "--threads", "1"], env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "threads: torch_threads=1 interop_threads=1" in proc.stderr
    recorded = load_checkpoint(out)["threads"]
    assert recorded["torch_threads"] == 1 and recorded["interop_threads"] == 1
    assert all(recorded[var] == "1" for var in THREAD_VARS)
    assert all(recorded[key] == value for key, value in SHORT_SPIN.items()) and recorded["OMP_WAIT_POLICY"] == ""
    assert load_checkpoint(out)["thread_choices"] == []  # one thread: nothing to choose


def test_thread_tuner_keeps_the_faster_count(monkeypatch):
    """Probes N and 1 threads every `every` steps and keeps the faster; records each change."""
    from tritex.runtime.threads import ThreadTuner

    count = {"n": 2}
    monkeypatch.setattr(torch, "set_num_threads", lambda n: count.update(n=n))
    monkeypatch.setattr(torch, "get_num_threads", lambda: count["n"])
    step_seconds = {2: 0.5, 1: 0.2}  # a loaded machine: one thread is faster
    tuner = ThreadTuner(2, every=20, probe=3)
    used = []
    for ran in range(40):
        tuner.before(ran, ran)
        used.append(count["n"])
        tuner.after(ran, step_seconds[count["n"]])
        if ran == 15:
            step_seconds = {2: 0.1, 1: 0.2}  # the other process ended
    assert used[:6] == [2, 2, 2, 1, 1, 1] and used[6:20] == [1] * 14
    assert used[20:26] == [2, 2, 2, 1, 1, 1] and used[26:] == [2] * 14
    assert tuner.choices[0] == (3, 1) and tuner.choices[-1] == (26, 2)
    assert ThreadTuner(1).options == [] and ThreadTuner(None).options == []


def test_thread_tuner_keeps_n_threads_unless_one_is_clearly_faster(monkeypatch):
    """Noisy steps on idle cores: one thread only a little faster in a probe is not chosen."""
    from tritex.runtime.threads import ThreadTuner

    count = {"n": 2}
    monkeypatch.setattr(torch, "set_num_threads", lambda n: count.update(n=n))
    monkeypatch.setattr(torch, "get_num_threads", lambda: count["n"])
    tuner = ThreadTuner(2, every=20, probe=3, margin=0.85)
    used = []
    for ran, step_seconds in enumerate([{2: 0.20, 1: 0.18}] * 20 + [{2: 0.20, 1: 0.16}] * 20):
        tuner.before(ran, ran)
        used.append(count["n"])
        tuner.after(ran, step_seconds[count["n"]])
    assert used[6:20] == [2] * 14  # 0.18 s is not 15 % faster than 0.20 s
    assert used[26:] == [1] * 14  # 0.16 s is
