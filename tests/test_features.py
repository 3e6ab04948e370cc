"""Feature backends, unprojection, the HDF5 store and PCA.

Weighted backends run on tiny random models that the tests build and save with
save_pretrained, then load through the same code path as a user's downloaded weights.
"""

import io
import json
import os

import h5py
import numpy as np
import pytest
import trimesh
from conftest import shared_mesh
from scipy.spatial import cKDTree

from tritex.features import (
    REGISTRY,
    FeatureConfig,
    MissingWeightsError,
    config_hash,
    extract_features,
    feature_attrs,
)
from tritex.features.fusion import bilinear_cells, gbuffer_views, unproject_to_vertices
from tritex.features.geometric import channel_names, geometric_features, vertex_areas, weld
from tritex.features.pca import PCA, fit_pca, pca_colors
from tritex.features.store import read_features, write_features
from tritex.runtime.errors import MeshError
from tritex.geometry.mesh_io import load_mesh
from tritex.geometry.mesh import Mesh


def _normalized(mesh: Mesh) -> Mesh:
    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
    return Mesh((mesh.vertices - (lo + hi) / 2) / (hi - lo).max(), mesh.faces)


@pytest.fixture(scope="module")
def spot():
    return _normalized(load_mesh(shared_mesh("quadrupeds/spot_cow.glb")))


@pytest.fixture(scope="module")
def fish():
    return _normalized(load_mesh(shared_mesh("fish/quaternius_fish3.glb")))


def _weighted_moments(x, w):
    w = w / w.sum()
    mean = w @ x
    return mean, np.sqrt(w @ (x - mean) ** 2)


# ---------------------------------------------------------------------------------------------
# geometric


def test_geometric_is_tessellation_independent(spot):
    """Subdivide + simplify to 60 % of the faces: features at nearest points nearly agree."""
    import fast_simplification

    cfg = FeatureConfig()
    fa = geometric_features(spot, cfg)
    v, f, _ = weld(spot.vertices, spot.faces)
    v2, f2 = trimesh.remesh.subdivide(v, f)
    v3, f3 = fast_simplification.simplify(v2, f2, target_reduction=1 - 0.6 * len(f) / len(f2))
    assert abs(len(f3) - 0.6 * len(f)) < 0.05 * len(f)
    fb = geometric_features(Mesh(v3, f3), cfg)
    _, nearest = cKDTree(spot.vertices).query(v3)
    ref = fa[nearest]
    corr = np.array([np.corrcoef(ref[:, i], fb[:, i])[0, 1] for i in range(fa.shape[1])])
    rmse = np.sqrt(np.mean((ref - fb) ** 2, axis=0))  # channels have unit std
    assert corr.min() > 0.9, dict(zip(channel_names(cfg), corr.round(3)))
    assert rmse.mean() < 0.2 and rmse.max() < 0.6, dict(zip(channel_names(cfg), rmse.round(3)))


def test_geometric_layout_and_standardisation(spot):
    cfg = FeatureConfig()
    feats = geometric_features(spot, cfg)
    assert feats.shape == (len(spot.vertices), len(channel_names(cfg))) == (len(spot.vertices), 26)
    assert feats.dtype == np.float32 and np.isfinite(feats).all()
    v, f, index = weld(spot.vertices, spot.faces)
    welded = np.zeros((len(v), feats.shape[1]))
    welded[index] = feats
    mean, std = _weighted_moments(welded, vertex_areas(v, f))
    np.testing.assert_allclose(mean, 0, atol=1e-4)
    np.testing.assert_allclose(std, 1, atol=1e-4)
    # the normal channels follow the outward normals: +x side of the cow has positive normal_x
    names = channel_names(cfg)
    nx, x = feats[:, names.index("normal_x")], feats[:, names.index("x")]
    assert np.corrcoef(nx, x)[0, 1] > 0.3


def test_geometric_seams_do_not_matter(spot):
    """UV-seam copies get identical features, and so does the welded version of the mesh."""
    cfg = FeatureConfig()
    feats = geometric_features(spot, cfg)
    v, f, index = weld(spot.vertices, spot.faces)
    assert len(v) < len(spot.vertices)  # spot really has seams
    dup = np.flatnonzero(np.bincount(index)[index] > 1)
    for i in dup[:50]:
        np.testing.assert_array_equal(feats[i], feats[np.flatnonzero(index == index[i])[0]])
    np.testing.assert_allclose(geometric_features(Mesh(v, f), cfg)[index], feats, atol=1e-5)


def test_geometric_components_tiny_meshes_and_loose_vertices():
    cfg = FeatureConfig()
    a = trimesh.creation.icosphere(subdivisions=3, radius=0.3)
    b = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
    verts = np.vstack([a.vertices, b.vertices + [0.6, 0, 0], [[0.61, 0.0, 0.0]]])  # + one loose vertex
    faces = np.vstack([a.faces, b.faces + len(a.vertices)])
    feats = geometric_features(Mesh(verts, faces), cfg)
    assert feats.shape == (len(verts), 26) and np.isfinite(feats).all()
    loose, nearest = len(verts) - 1, len(a.vertices) + np.argmin(np.linalg.norm(b.vertices + [0.6, 0, 0] - verts[-1], axis=1))
    np.testing.assert_array_equal(feats[loose], feats[nearest])
    # the small sphere is thinner than the big one
    thick = feats[:, channel_names(cfg).index("thickness")]
    assert thick[len(a.vertices) : -1].mean() < thick[: len(a.vertices)].mean() - 1
    for mesh in (Mesh(np.eye(3), [[0, 1, 2]]), Mesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])):
        out = geometric_features(mesh, cfg)
        assert out.shape == (len(mesh.vertices), 26) and np.isfinite(out).all()
    with pytest.raises(ValueError, match="no non-degenerate faces"):
        geometric_features(Mesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 0, 1]]), cfg)


def test_features_are_deterministic(fish):
    cfg = FeatureConfig(backends=["geometric", "multiview"], views=4, view_size=64)
    a, b = extract_features(fish, cfg), extract_features(fish, cfg)
    assert a.shape == (len(fish.vertices), 26 + 32)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(a[:, :26], extract_features(fish, cfg, backends=["geometric"]))


def test_registry_and_config_hash():
    assert set(REGISTRY) == {"geometric", "multiview", "dino", "diff3f"}
    cfg = FeatureConfig()
    assert config_hash(cfg) == config_hash(FeatureConfig()) == config_hash(FeatureConfig(device="cuda"))
    assert config_hash(cfg) != config_hash(FeatureConfig(eig_pairs=32))
    assert config_hash(cfg) != config_hash(FeatureConfig(backends=["multiview"]))
    assert len(config_hash(cfg)) == 16
    attrs = feature_attrs(FeatureConfig(backends=["geometric", "dino"], views=8))
    assert attrs["backend"] == "geometric,dino" and attrs["views"] == 8
    assert feature_attrs(cfg)["views"] == 0
    with pytest.raises(ValueError, match="unknown feature backend"):
        extract_features(Mesh(np.eye(3), [[0, 1, 2]]), FeatureConfig(backends=["nope"]))


# ---------------------------------------------------------------------------------------------
# unprojection and the multiview backend


def test_bilinear_cells_reproduce_a_linear_map():
    """A coarse map holding its own cell centres in full-res pixel units resamples exactly."""
    H, W, h, w = 48, 40, 12, 10
    rows, cols = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    rows, cols = rows.ravel(), cols.ravel()
    cy = (np.arange(h) + 0.5) * H / h - 0.5
    cx = (np.arange(w) + 0.5) * W / w - 0.5
    fmap = np.stack(np.meshgrid(cy, cx, indexing="ij"), axis=-1).reshape(h * w, 2)
    cells, weights = bilinear_cells(rows, cols, (H, W), (h, w))
    np.testing.assert_allclose(weights.sum(1), 1)
    value = np.einsum("nk,nkc->nc", weights, fmap[cells])
    inside = (rows >= cy[0]) & (rows <= cy[-1]) & (cols >= cx[0]) & (cols <= cx[-1])
    np.testing.assert_allclose(value[inside], np.stack([rows, cols], 1)[inside], atol=1e-9)


def test_unprojecting_positions_recovers_vertices(spot):
    """Feature = the hit point: seen vertices get (nearly) their own position back, within a
    fraction of an edge at full resolution and about an edge from a quarter-resolution map."""
    cfg = FeatureConfig(views=8, view_size=96)
    _, gbs, _ = gbuffer_views(spot, cfg)
    edge = spot.to_trimesh().edges_unique_length.mean()
    for step, median, p90 in ((1, 0.25, 0.5), (4, 1.5, 5.0)):
        maps = [gb.points[step // 2 :: step, step // 2 :: step] for gb in gbs]
        pos, seen = unproject_to_vertices(maps, gbs, spot, return_seen=True)
        assert seen.mean() > 0.95
        err = np.linalg.norm(pos - spot.vertices, axis=1)[seen] / edge
        assert np.median(err) < median and np.percentile(err, 90) < p90, (step, np.median(err), np.percentile(err, 90))


def test_multiview_standardised_and_unseen_vertices_copy_neighbours():
    outer = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    inner = trimesh.creation.icosphere(subdivisions=1, radius=0.2)
    verts = np.vstack([outer.vertices, inner.vertices])
    faces = np.vstack([outer.faces, inner.faces + len(outer.vertices)])
    mesh = Mesh(verts, faces)
    cfg = FeatureConfig(backends=["multiview"], views=6, view_size=64)
    feats = extract_features(mesh, cfg)
    assert feats.shape == (len(verts), 32) and np.isfinite(feats).all()
    mean, std = _weighted_moments(feats.astype(np.float64), vertex_areas(verts, faces))
    np.testing.assert_allclose(mean, 0, atol=1e-4)
    np.testing.assert_allclose(std[std > 0], 1, atol=1e-4)
    _, gbs, _ = gbuffer_views(mesh, cfg)
    _, seen = unproject_to_vertices([gb.normal for gb in gbs], gbs, mesh, return_seen=True)
    n_out = len(outer.vertices)
    assert not seen[n_out:].any() and seen[:n_out].all()
    _, nearest = cKDTree(verts[:n_out]).query(verts[n_out:])
    np.testing.assert_array_equal(feats[n_out:], feats[nearest])


# ---------------------------------------------------------------------------------------------
# store


def _attrs():
    return feature_attrs(FeatureConfig())


def test_hdf5_round_trip_and_layout(tmp_path, rng):
    feats = rng.normal(size=(50, 7)).astype(np.float32)
    verts = rng.normal(size=(50, 3))
    faces = rng.integers(0, 50, size=(20, 3))
    path = tmp_path / "a" / "f.h5"
    write_features(path, feats, verts, faces, _attrs())
    with h5py.File(path, "r") as f:
        assert f["features"].dtype == np.float16 and f["features"].shape == (50, 7)
        assert f["vertices"].dtype == np.float32 and f["faces"].dtype == np.int32
        assert {"backend", "version", "dims", "views", "config_hash"} <= set(f.attrs)
    back = read_features(path)
    assert back.features.dtype == np.float32
    np.testing.assert_allclose(back.features, feats, rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(back.vertices, verts, rtol=1e-6)
    np.testing.assert_array_equal(back.faces, faces)
    assert back.attrs["dims"] == 7 and back.attrs["backend"] == "geometric"
    assert back.attrs["config_hash"] == config_hash(FeatureConfig())
    assert back.attrs["version"] == __import__("tritex").__version__
    assert os.listdir(path.parent) == ["f.h5"]


def test_hdf5_atomic_write_leaves_nothing_on_error(tmp_path, rng):
    path = tmp_path / "f.h5"
    feats = rng.normal(size=(10, 4))
    write_features(path, feats, np.zeros((10, 3)), np.zeros((1, 3), int), _attrs())
    bad_attrs = dict(_attrs(), extra={"a dict": "h5py cannot store"})
    with pytest.raises(Exception):
        write_features(path, feats * 2, np.zeros((10, 3)), np.zeros((1, 3), int), bad_attrs)
    assert os.listdir(tmp_path) == ["f.h5"]  # no temp file left behind
    np.testing.assert_allclose(read_features(path).features, feats, atol=1e-2)  # old file intact
    with pytest.raises(ValueError, match="NaN"):
        write_features(tmp_path / "g.h5", np.full((10, 4), np.nan), np.zeros((10, 3)), np.zeros((1, 3), int), _attrs())
    with pytest.raises(ValueError, match="float16"):
        write_features(tmp_path / "g.h5", np.full((10, 4), 1e6), np.zeros((10, 3)), np.zeros((1, 3), int), _attrs())
    with pytest.raises(ValueError, match="attrs lack"):
        write_features(tmp_path / "g.h5", feats, np.zeros((10, 3)), np.zeros((1, 3), int), {"backend": "x"})
    assert os.listdir(tmp_path) == ["f.h5"]


def test_hdf5_read_errors_name_the_file(tmp_path):
    with pytest.raises(MeshError, match="missing.h5: feature file not found"):
        read_features(tmp_path / "missing.h5")
    corrupt = tmp_path / "corrupt.h5"
    corrupt.write_bytes(b"not an hdf5 file at all" * 10)
    with pytest.raises(MeshError, match="corrupt.h5: not a readable HDF5"):
        read_features(corrupt)
    partial = tmp_path / "partial.h5"
    with h5py.File(partial, "w") as f:
        f.create_dataset("features", data=np.zeros((3, 2), np.float16))
    with pytest.raises(MeshError, match="partial.h5: feature file has no 'vertices' dataset"):
        read_features(partial)


# ---------------------------------------------------------------------------------------------
# PCA


def test_pca_fit_apply_and_top_variance(rng):
    d, variances = 40, np.array([25.0, 9.0, 4.0] + [0.01] * 37)
    rot, _ = np.linalg.qr(rng.normal(size=(d, d)))
    sample = lambda n: (rng.normal(size=(n, d)) * np.sqrt(variances)) @ rot.T + 3.0  # noqa: E731
    pca = fit_pca([sample(4000), sample(3000)], dims=3)
    assert pca.components.shape == (3, d) and pca.dims == 3
    np.testing.assert_allclose(pca.explained_variance, variances[:3], rtol=0.08)
    np.testing.assert_allclose(np.abs(pca.components @ rot[:, :3]), np.eye(3), atol=0.02)
    target = sample(5000)
    y = pca.apply(target)
    assert y.shape == (5000, 3) and y.dtype == np.float32
    np.testing.assert_allclose(y.var(0), variances[:3], rtol=0.08)
    # same input, same PCA; D <= dims keeps every axis (a rotation)
    again = fit_pca([pca.apply(target)], dims=8)
    assert again.dims == 3
    np.testing.assert_allclose(np.abs(np.linalg.det(again.components)), 1, atol=1e-9)
    x = sample(500)
    np.testing.assert_array_equal(fit_pca([x], 3).components, fit_pca([x.copy()], 3).components)
    white = fit_pca([x], 3, whiten=True).apply(x)
    np.testing.assert_allclose(white.var(0, ddof=1), 1, rtol=1e-3)


def test_pca_serialises(rng):
    import torch

    x = rng.normal(size=(200, 6))
    pca = fit_pca([x], 4)
    buf = io.BytesIO()
    torch.save({"pca": pca.to_dict()}, buf)
    buf.seek(0)
    back = PCA.from_dict(torch.load(buf, weights_only=False)["pca"])
    np.testing.assert_array_equal(back.apply(x), pca.apply(x))
    with pytest.raises(ValueError, match="6-D"):
        pca.apply(x[:, :5])


def test_pca_colors(rng):
    x = rng.normal(size=(300, 10)) * np.array([5.0, 3.0, 2.0] + [0.1] * 7)
    c = pca_colors(x)
    assert c.shape == (300, 3) and c.min() >= 0 and c.max() <= 1
    assert abs(np.corrcoef(c[:, 0], x[:, 0])[0, 1]) > 0.95
    flat = pca_colors(np.column_stack([x[:, 0], np.zeros(300)]))
    np.testing.assert_array_equal(flat[:, 2], 0.5)


# ---------------------------------------------------------------------------------------------
# weighted backends: missing weights, tiny random models


def test_missing_weights_say_what_to_download(tmp_path, fish):
    with pytest.raises(MissingWeightsError) as err:
        extract_features(fish, FeatureConfig(backends=["dino"]))
    msg = str(err.value)
    assert "facebook/dinov2-small" in msg and "weights: {dino: /path}" in msg and "'geometric' backend needs no weights" in msg
    with pytest.raises(MissingWeightsError, match=r"runwayml/stable-diffusion-v1-5.*subfolders sd, controlnet_depth"):
        extract_features(fish, FeatureConfig(backends=["diff3f"], weights={"diff3f": str(tmp_path / "nowhere")}))
    (tmp_path / "empty").mkdir()
    with pytest.raises(MissingWeightsError, match="no config.json"):
        extract_features(fish, FeatureConfig(backends=["dino"], weights={"dino": str(tmp_path / "empty")}))
    (tmp_path / "sd").mkdir()
    (tmp_path / "sd" / "model_index.json").write_text("{}")
    with pytest.raises(MissingWeightsError, match="control_v11f1p_sd15_depth"):
        extract_features(fish, FeatureConfig(backends=["diff3f"], weights={"diff3f": str(tmp_path)}))


def _tiny_dino(path):
    import torch
    from transformers import Dinov2Config, Dinov2Model

    torch.manual_seed(0)
    config = Dinov2Config(
        hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=64, patch_size=14, image_size=56
    )
    Dinov2Model(config).save_pretrained(path)
    return path


def test_dino_tiny_model_through_the_user_path(tmp_path, fish):
    import torch

    torch.set_num_threads(1)
    cfg = FeatureConfig(backends=["dino"], weights={"dino": str(_tiny_dino(tmp_path / "dino"))}, views=3, view_size=56)
    feats = extract_features(fish, cfg)
    assert feats.shape == (len(fish.vertices), 32) and np.isfinite(feats).all()
    norms = np.linalg.norm(feats, axis=1)
    assert norms.max() <= 1 + 1e-5 and norms.min() > 0.1  # averages of unit patch features
    assert feats.std(0).mean() > 1e-3  # not constant over the mesh
    np.testing.assert_array_equal(feats, extract_features(fish, cfg))


def _byte_vocab() -> list[str]:
    """The 256 printable stand-ins for bytes that CLIP's byte-level BPE uses."""
    keep = list(range(ord("!"), ord("~") + 1)) + list(range(ord("¡"), ord("¬") + 1)) + list(range(ord("®"), ord("ÿ") + 1))
    codes, extra = keep[:], 0
    for b in range(256):
        if b not in keep:
            codes.append(256 + extra)
            extra += 1
    return [chr(c) for c in codes]


def _tiny_diff3f(root):
    """Tiny random SD (UNet, VAE, CLIP text encoder + tokenizer, DDIM), two ControlNets and
    DINOv2, saved as the four subfolders a user's real weights would have."""
    import torch
    from diffusers import AutoencoderKL, ControlNetModel, DDIMScheduler, StableDiffusionPipeline, UNet2DConditionModel
    from transformers import CLIPTextConfig, CLIPTextModel, CLIPTokenizer

    torch.manual_seed(0)
    unet = UNet2DConditionModel(
        block_out_channels=(32, 64), layers_per_block=1, sample_size=16, in_channels=4, out_channels=4,
        down_block_types=("DownBlock2D", "CrossAttnDownBlock2D"), up_block_types=("CrossAttnUpBlock2D", "UpBlock2D"),
        cross_attention_dim=32, norm_num_groups=8, attention_head_dim=4,
    )
    vae = AutoencoderKL(
        block_out_channels=(16, 32), in_channels=3, out_channels=3, latent_channels=4, norm_num_groups=8,
        down_block_types=("DownEncoderBlock2D",) * 2, up_block_types=("UpDecoderBlock2D",) * 2, sample_size=32,
    )
    chars = _byte_vocab()
    vocab = {t: i for i, t in enumerate(chars + [c + "</w>" for c in chars] + ["<|startoftext|>", "<|endoftext|>"])}
    src = root / "tokenizer_src"
    src.mkdir(parents=True)
    (src / "vocab.json").write_text(json.dumps(vocab))
    (src / "merges.txt").write_text("#version: 0.2\n")
    tokenizer = CLIPTokenizer(str(src / "vocab.json"), str(src / "merges.txt"), model_max_length=77)
    eos = vocab["<|endoftext|>"]
    text_encoder = CLIPTextModel(CLIPTextConfig(
        vocab_size=len(vocab), hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2,
        max_position_embeddings=77, bos_token_id=vocab["<|startoftext|>"], eos_token_id=eos, pad_token_id=eos,
    ))
    scheduler = DDIMScheduler(beta_start=0.00085, beta_end=0.012, beta_schedule="scaled_linear", clip_sample=False,
                              set_alpha_to_one=False, steps_offset=1)
    StableDiffusionPipeline(vae=vae, text_encoder=text_encoder, tokenizer=tokenizer, unet=unet, scheduler=scheduler,
                            safety_checker=None, feature_extractor=None, requires_safety_checker=False).save_pretrained(root / "sd")
    for key in ("controlnet_depth", "controlnet_normal"):
        ControlNetModel.from_unet(unet, conditioning_embedding_out_channels=(8, 16)).save_pretrained(root / key)
    _tiny_dino(root / "dino")
    return root


def test_diff3f_tiny_models_through_the_user_path(tmp_path, fish):
    import torch

    from tritex.features.diff3f import UpBlockTap, diff3f_features, step_weights

    torch.set_num_threads(1)
    root = _tiny_diff3f(tmp_path / "weights")
    cfg = FeatureConfig(backends=["diff3f"], weights={"diff3f": str(root)}, views=2, diff3f_size=64,
                        diff3f_steps=2, diff3f_dino_size=56)
    feats, images = diff3f_features(fish, cfg, return_images=True)
    assert feats.shape == (len(fish.vertices), 32 + 32) and np.isfinite(feats).all()
    assert len(images) == 2 and images[0].shape == (64, 64, 3)
    # both halves carry weight 0.5 of a unit vector: each half's norm is at most 0.5
    assert np.linalg.norm(feats[:, :32], axis=1).max() <= 0.5 + 1e-5
    assert np.linalg.norm(feats[:, 32:], axis=1).min() > 0.05
    np.testing.assert_array_equal(feats, extract_features(fish, cfg))
    # explicit keys reach the same folders; the Diff3F step weighting runs too
    explicit = {k: str(root / k) for k in ("sd", "controlnet_depth", "controlnet_normal", "dino")}
    weighted = FeatureConfig(backends=["diff3f"], weights=explicit, views=2, diff3f_size=64, diff3f_steps=4,
                             diff3f_dino_size=56, diff3f_feature_steps="diff3f")
    assert step_weights(weighted) == pytest.approx({1: 0.1, 2: 0.55, 3: 1.0})
    assert np.isfinite(extract_features(fish, weighted)).all()
    tap = UpBlockTap({1: 1.0})
    for step in range(3):
        tap(None, None, torch.full((2, 3, 2, 2), float(step + 1)))
    assert tap.step == 3
    np.testing.assert_allclose(tap.features.numpy(), 1 / np.sqrt(3))
