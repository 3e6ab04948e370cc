import json
import math

import numpy as np
import pytest
import torch
from scipy import ndimage

from tritex.eval.metrics.protocol import average_by_category
from tritex.eval.metrics.colour import ciede2000, srgb_to_lab
from tritex.eval.metrics.image import delta_e, lab_histogram_distance, masked_psnr, masked_ssim, mean_gradient_magnitude, sharpness_ratio
from tritex.eval.metrics.models import clip_similarity, clip_similarity_views, frechet_distance, InceptionStem, load_clip, load_inception_stem, sifid, sifid_views
from tritex.runtime.errors import MeshError

torch.set_num_threads(1)


def texture_image(seed=0, size=48):
    """A smooth random colour field plus stripes: detail at several scales, values in [0, 1]."""
    rng = np.random.default_rng(seed)
    img = ndimage.gaussian_filter(rng.random((size, size, 3)), (2, 2, 0))
    img = (img - img.min()) / (img.max() - img.min())
    stripes = ((np.arange(size) // 3) % 2).astype(float)
    img[..., 0] = 0.6 * img[..., 0] + 0.4 * stripes[None, :]
    return img


def disk_mask(size=48, radius=18):
    y, x = np.mgrid[:size, :size]
    return (y - size / 2) ** 2 + (x - size / 2) ** 2 < radius**2


# --- PSNR ------------------------------------------------------------------------------------


def test_psnr_known_mse_and_mask():
    gt = np.zeros((16, 16, 3))
    mask = np.zeros((16, 16), bool)
    mask[4:12, 4:12] = True
    pred = np.where(mask[..., None], 0.1, np.ones((16, 16, 3)))  # error 0.1 inside, 1.0 outside (ignored)
    assert masked_psnr(pred, gt, mask) == pytest.approx(20.0, abs=1e-9)
    pred2 = np.where(mask[..., None], 0.01, np.ones((16, 16, 3)))
    assert masked_psnr(pred2, gt, mask) == pytest.approx(40.0, abs=1e-9)
    assert masked_psnr(gt, gt, mask) == math.inf


def test_bad_inputs_raise():
    img = np.zeros((8, 8, 3))
    with pytest.raises(ValueError, match="empty"):
        masked_psnr(img, img, np.zeros((8, 8), bool))
    with pytest.raises(ValueError, match="mask shape"):
        masked_ssim(img, img, np.ones((8, 9), bool))
    with pytest.raises(ValueError, match="one shape"):
        delta_e(img, np.zeros((8, 8, 4)), np.ones((8, 8), bool))


# --- SSIM ------------------------------------------------------------------------------------


def test_ssim_identity_noise_and_mask():
    x = texture_image()
    mask = disk_mask()
    assert masked_ssim(x, x, mask) == pytest.approx(1.0, abs=1e-9)
    rng = np.random.default_rng(1)
    noise = rng.normal(size=x.shape)
    s_small = masked_ssim(np.clip(x + 0.02 * noise, 0, 1), x, mask)
    s_large = masked_ssim(np.clip(x + 0.2 * noise, 0, 1), x, mask)
    assert 1.0 > s_small > s_large
    assert s_large < 0.7
    # Pixels outside the mask never enter a window.
    outside = np.where(mask[..., None], x, rng.random(x.shape))
    assert masked_ssim(outside, x, mask) == pytest.approx(1.0, abs=1e-9)


# --- colour difference -----------------------------------------------------------------------


def test_srgb_to_lab_reference_values():
    # Lindbloom's calculator, sRGB D65: red, green, white.
    lab = srgb_to_lab(np.array([[1.0, 0, 0], [0, 1.0, 0], [1.0, 1.0, 1.0]]))
    np.testing.assert_allclose(lab[0], [53.2408, 80.0925, 67.2032], atol=2e-3)
    np.testing.assert_allclose(lab[1], [87.7347, -86.1827, 83.1793], atol=2e-3)
    np.testing.assert_allclose(lab[2], [100.0, 0.0, 0.0], atol=2e-3)


@pytest.mark.parametrize(
    "lab1, lab2, expected",
    [  # Sharma, Wu & Dalal (2005), CIEDE2000 test data, pairs 1, 2, 3, 7, 17-20.
        ((50, 2.6772, -79.7751), (50, 0, -82.7485), 2.0425),
        ((50, 3.1571, -77.2803), (50, 0, -82.7485), 2.8615),
        ((50, 2.8361, -74.0200), (50, 0, -82.7485), 3.4412),
        ((50, 0, 0), (50, -1, 2), 2.3669),
        ((50, 2.5, 0), (73, 25, -18), 27.1492),
        ((50, 2.5, 0), (61, -5, 29), 22.8977),
        ((50, 2.5, 0), (56, -27, -3), 31.9030),
        ((50, 2.5, 0), (58, 24, 15), 19.4535),
    ],
)
def test_ciede2000_sharma_pairs(lab1, lab2, expected):
    assert float(ciede2000(np.array(lab1), np.array(lab2))) == pytest.approx(expected, abs=1e-4)
    assert float(ciede2000(np.array(lab2), np.array(lab1))) == pytest.approx(expected, abs=1e-4)


def test_delta_e_identical_and_red_green():
    x = texture_image()
    mask = disk_mask()
    assert delta_e(x, x, mask) == pytest.approx(0.0, abs=1e-9)
    red = np.zeros((4, 4, 3))
    red[..., 0] = 1
    green = np.zeros((4, 4, 3))
    green[..., 1] = 1
    full = np.ones((4, 4), bool)
    assert delta_e(red, green, full, "cie76") == pytest.approx(170.565, abs=0.01)
    assert delta_e(red, green, full) == pytest.approx(86.608, abs=0.01)
    with pytest.raises(ValueError, match="formula"):
        delta_e(red, green, full, "cie94")


# --- colour histogram ------------------------------------------------------------------------


def test_histogram_distance_identity_shift_and_sizes():
    x = texture_image()
    mask = disk_mask()
    assert lab_histogram_distance(x, mask, x, mask) == pytest.approx(0.0, abs=1e-12)
    assert lab_histogram_distance(x, mask, x, mask, method="emd") == pytest.approx(0.0, abs=1e-9)
    small = np.clip(x * np.array([1.0, 0.9, 0.9]), 0, 1)
    large = np.clip(x * np.array([1.0, 0.4, 0.4]), 0, 1)
    for method in ("chi2", "emd"):
        d_small = lab_histogram_distance(small, mask, x, mask, method=method)
        d_large = lab_histogram_distance(large, mask, x, mask, method=method)
        assert 0 < d_small < d_large, method
    # Disjoint colours -> chi2 is 1; images of different sizes are comparable.
    red = np.zeros((10, 10, 3))
    red[..., 0] = 1
    blue = np.zeros((20, 30, 3))
    blue[..., 2] = 1
    d = lab_histogram_distance(red, np.ones((10, 10), bool), blue, np.ones((20, 30), bool))
    assert d == pytest.approx(1.0)
    # Same colour distribution at another resolution: 0.
    big = np.kron(x, np.ones((2, 2, 1)))
    big_mask = np.kron(mask, np.ones((2, 2))).astype(bool)
    assert lab_histogram_distance(big, big_mask, x, mask) == pytest.approx(0.0, abs=1e-12)


# --- sharpness -------------------------------------------------------------------------------


def test_sharpness_ratio_blur_identity_and_silhouette():
    x = texture_image()
    mask = disk_mask()
    assert sharpness_ratio(x, x, mask) == pytest.approx(1.0)
    blurred = ndimage.gaussian_filter(x, (1.5, 1.5, 0))
    assert sharpness_ratio(blurred, x, mask) < 0.7
    # A flat colour inside the mask against a contrasting background has no interior gradient.
    flat = np.where(mask[..., None], 0.8, np.zeros((48, 48, 3)))
    assert mean_gradient_magnitude(flat, mask) == 0.0
    assert math.isnan(sharpness_ratio(x, flat, mask))


# --- category averaging ----------------------------------------------------------------------


def test_average_by_category_differs_from_pooled_mean():
    rows = [
        {"category": "fish", "sifid": 1.0, "clip": 0.9},
        {"category": "fish", "sifid": 1.0, "clip": 0.9},
        {"category": "fish", "sifid": 1.0, "clip": 0.9},
        {"category": "bed", "sifid": 4.0, "clip": 0.5},
    ]
    out = average_by_category(rows, ["sifid", "clip"])
    assert out["per_category"]["fish"] == {"sifid": 1.0, "clip": pytest.approx(0.9), "n": 3}
    assert out["per_category"]["bed"]["sifid"] == 4.0
    assert out["overall"]["sifid"] == pytest.approx(2.5)  # pooled mean would be 1.75
    assert out["overall"]["clip"] == pytest.approx(0.7)  # pooled mean would be 0.8


def test_average_by_category_nan_and_errors():
    rows = [
        {"category": "a", "s": math.nan},
        {"category": "a", "s": 2.0},
        {"category": "b", "s": math.nan},
    ]
    out = average_by_category(rows, ["s"])
    assert out["per_category"]["a"]["s"] == 2.0
    assert math.isnan(out["per_category"]["b"]["s"])
    assert out["overall"]["s"] == 2.0
    with pytest.raises(ValueError, match="lacks"):
        average_by_category([{"category": "a"}], ["s"])
    with pytest.raises(ValueError, match="category"):
        average_by_category([{"s": 1.0}], ["s"])


# --- SIFID -----------------------------------------------------------------------------------


def random_inception_file(tmp_path, dims=192):
    """A random-init stem saved like a torchvision inception_v3 state dict (plus an unrelated key)."""
    torch.manual_seed(0)
    stem = InceptionStem(dims)
    with torch.no_grad():
        for name, buf in stem.named_buffers():
            if name.endswith("running_mean"):
                buf.copy_(torch.randn(buf.shape) * 0.1)
            elif name.endswith("running_var"):
                buf.copy_(torch.rand(buf.shape) + 0.5)
    state = dict(stem.state_dict())
    state["fc.weight"] = torch.zeros(1000, 2048)
    path = tmp_path / "inception_v3_google-0cc3c7bd.pth"
    torch.save(state, path)
    return path, stem


def test_inception_stem_loads_torchvision_names(tmp_path):
    path, reference = random_inception_file(tmp_path)
    stem = load_inception_stem(path, dims=64)
    ref = reference.state_dict()
    for k, v in stem.state_dict().items():
        assert torch.equal(v, ref[k]), k
    assert not any(p.requires_grad for p in stem.parameters())
    assert "Conv2d_2b_3x3.bn.running_var" in stem.state_dict()
    x = torch.rand(1, 3, 40, 40)
    assert stem(x).shape == (1, 64, 73, 73)
    assert load_inception_stem(path, dims=192)(x).shape == (1, 192, 35, 35)


def test_inception_stem_errors(tmp_path):
    with pytest.raises(MeshError, match="inception_v3_google-0cc3c7bd.pth"):
        load_inception_stem(tmp_path / "missing.pth")
    with pytest.raises(ValueError, match="inception_weights"):
        load_inception_stem(None)
    garbage = tmp_path / "garbage.pth"
    garbage.write_bytes(b"not a checkpoint")
    with pytest.raises(MeshError, match="cannot read") as err:
        load_inception_stem(garbage)
    assert "\n" not in str(err.value)
    bad = tmp_path / "bad.pth"
    torch.save({"Conv2d_1a_3x3.conv.weight": torch.zeros(32, 3, 3, 3)}, bad)
    with pytest.raises(MeshError, match="lacks"):
        load_inception_stem(bad)


def test_sifid_orders_differences(tmp_path):
    path, _ = random_inception_file(tmp_path, dims=64)
    stem = load_inception_stem(path)
    x = texture_image(0)
    rng = np.random.default_rng(3)
    slight = np.clip(x + 0.01 * rng.normal(size=x.shape), 0, 1)
    other = texture_image(7)[::-1] ** 2
    d_same = sifid(x, x, stem)
    d_slight = sifid(x, slight, stem)
    d_other = sifid(x, other, stem)
    assert abs(d_same) < 1e-6 * d_other
    assert 0 < d_slight < d_other
    mask = disk_mask()
    views = sifid_views([x, x], [x, other], stem, masks_a=[mask, mask], masks_b=[mask, mask])
    assert views == pytest.approx(0.5 * sifid(x, other, stem, mask, mask), rel=1e-6, abs=1e-9)


def test_frechet_distance_of_gaussians():
    mu1, mu2 = np.zeros(3), np.array([1.0, 2.0, 2.0])
    s1 = np.diag([1.0, 4.0, 9.0])
    s2 = np.diag([4.0, 4.0, 1.0])
    # |mu1-mu2|^2 + sum (sqrt(a) - sqrt(b))^2 for diagonal covariances.
    assert frechet_distance(mu1, s1, mu2, s2) == pytest.approx(9.0 + 1.0 + 0.0 + 4.0)


# --- CLIP ------------------------------------------------------------------------------------

TINY_VISION = dict(
    hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=64, image_size=32, patch_size=8
)


def test_clip_similarity_full_model(tmp_path):
    from transformers import CLIPConfig, CLIPModel

    torch.manual_seed(0)
    config = CLIPConfig(
        text_config=dict(hidden_size=32, num_hidden_layers=1, num_attention_heads=2, intermediate_size=64,
                         vocab_size=100, max_position_embeddings=16, bos_token_id=0, eos_token_id=2, pad_token_id=1),
        vision_config=TINY_VISION,
        projection_dim=16,
    )
    model = CLIPModel(config)
    model.save_pretrained(tmp_path)
    clip = load_clip(tmp_path)
    assert (clip.resize, clip.crop) == (32, (32, 32))
    x = texture_image(0)
    y = texture_image(5)[:, ::-1]
    assert clip_similarity(x, x, clip) == pytest.approx(1.0, abs=1e-5)
    s = clip_similarity(x, y, clip)
    assert -1.0 <= s <= 1.0 and s < 1.0 - 1e-4
    # Same embedding as the model's own forward pass on the same pixels.
    pixels = torch.rand(1, 3, 32, 32)
    mean = torch.tensor(clip.mean).view(1, 3, 1, 1)
    std = torch.tensor(clip.std).view(1, 3, 1, 1)
    ours = clip.embed(pixels)
    with torch.no_grad():
        theirs = model(input_ids=torch.tensor([[0, 5, 2]]), pixel_values=(pixels - mean) / std).image_embeds
    torch.testing.assert_close(ours, torch.nn.functional.normalize(theirs, dim=-1), atol=1e-5, rtol=1e-4)
    # Masked renders are composited on white: what lies outside the mask does not matter.
    mask = disk_mask()
    noisy_bg = np.where(mask[..., None], x, np.random.default_rng(0).random(x.shape))
    assert clip_similarity(x, noisy_bg, clip, mask, mask) == pytest.approx(1.0, abs=1e-5)


def test_clip_vision_model_with_preprocessor_config(tmp_path):
    from transformers import CLIPVisionConfig, CLIPVisionModelWithProjection

    torch.manual_seed(0)
    model = CLIPVisionModelWithProjection(CLIPVisionConfig(**TINY_VISION, projection_dim=16))
    model.save_pretrained(tmp_path)
    (tmp_path / "preprocessor_config.json").write_text(
        json.dumps({"size": {"shortest_edge": 40}, "crop_size": {"height": 32, "width": 32},
                    "image_mean": [0.5, 0.5, 0.5], "image_std": [0.25, 0.25, 0.25]})
    )
    clip = load_clip(tmp_path)
    assert (clip.resize, clip.crop, clip.mean, clip.std) == (40, (32, 32), (0.5, 0.5, 0.5), (0.25, 0.25, 0.25))
    x = texture_image(1)
    views = clip_similarity_views([x, x], [x, texture_image(2)], clip)
    assert -1.0 <= views < 1.0
    assert clip_similarity(x, x, clip) == pytest.approx(1.0, abs=1e-5)


def test_clip_errors(tmp_path):
    with pytest.raises(MeshError, match="clip_weights"):
        load_clip(tmp_path / "nowhere")
    with pytest.raises(ValueError, match="clip_weights"):
        load_clip(None)
    from transformers import ViTConfig, ViTModel

    ViTModel(ViTConfig(hidden_size=16, num_hidden_layers=1, num_attention_heads=2, intermediate_size=32,
                       image_size=16, patch_size=8)).save_pretrained(tmp_path / "vit")
    with pytest.raises(MeshError, match="not a CLIP model"):
        load_clip(tmp_path / "vit")
