import numpy as np
import pytest
import torch
from scipy import ndimage

from tritex.model import losses as L
from tritex.runtime.errors import MeshError

torch.set_num_threads(1)
H = 48


def stripes():
    """Vertical red and horizontal green stripes of period 8: sharp edges everywhere."""
    s = ((np.arange(H) // 4) % 2).astype(np.float32)
    img = np.zeros((1, 3, H, H), np.float32)
    img[0, 0] = s[None, :]
    img[0, 1] = s[:, None] * 0.5 + 0.25
    img[0, 2] = 0.3
    return img


def mask():
    m = torch.ones(1, 1, H, H)
    m[..., :4, :] = 0
    m[..., :, -3:] = 0
    return m


def cases():
    """gt, a 1-px shifted copy (sharp but misplaced) and a blur with about the same MSE."""
    g = stripes()
    gt = torch.tensor(g)
    shifted = torch.roll(gt, 1, dims=3)
    blurred = torch.tensor(ndimage.gaussian_filter(g, (0, 0, 2.8, 2.8), mode="wrap"))
    return gt, shifted, blurred


def test_masked_mse_known_value_and_mask():
    gt = torch.zeros(2, 3, 8, 8)
    m = torch.zeros(2, 1, 8, 8, dtype=torch.bool)
    m[:, :, 2:6, 2:6] = True
    pred = torch.where(m, torch.tensor(0.1), torch.tensor(5.0)).expand(2, 3, 8, 8)
    assert L.masked_mse(pred, gt, m).item() == pytest.approx(0.01, rel=1e-5)
    with pytest.raises(ValueError, match="mask"):
        L.masked_mse(pred, gt, m[:, :, :4])


def test_blur_and_shift_have_comparable_mse():
    gt, shifted, blurred = cases()
    m = mask()
    mse_shift = L.masked_mse(shifted, gt, m).item()
    mse_blur = L.masked_mse(blurred, gt, m).item()
    assert mse_blur == pytest.approx(mse_shift, rel=0.1)


@pytest.mark.parametrize("name", ["gradient", "ssim", "gram"])
def test_weight_free_losses_rank_blur_worst(name):
    loss = L.make_appearance_loss(name)
    gt, shifted, blurred = cases()
    m = mask()
    assert loss(gt, gt, m).item() == pytest.approx(0.0, abs=1e-6)
    l_shift = loss(shifted, gt, m).item()
    l_blur = loss(blurred, gt, m).item()
    # At about equal MSE, the blurred prediction is the worse one: this is the detail MSE misses.
    assert l_blur > 1.3 * l_shift > 0


@pytest.mark.parametrize("name", ["gradient", "ssim", "gram"])
def test_weight_free_losses_gradients_and_mask(name):
    loss = L.make_appearance_loss(name)
    gt, _, blurred = cases()
    m = mask()
    pred = blurred.clone().requires_grad_(True)
    value = loss(pred, gt, m)
    assert value.ndim == 0
    value.backward()
    assert torch.isfinite(pred.grad).all()
    assert pred.grad.abs().sum() > 0
    # Only pixels inside the mask count.
    noise = torch.rand(gt.shape, generator=torch.Generator().manual_seed(0))
    outside = torch.where(m.bool(), blurred, noise)
    assert loss(outside, gt, m).item() == pytest.approx(loss(blurred, gt, m).item(), rel=1e-5, abs=1e-8)


def test_gram_network_is_deterministic_and_frozen():
    a, b = L.RandomFeatures(seed=0), L.RandomFeatures(seed=0)
    for pa, pb in zip(a.parameters(), b.parameters()):
        assert torch.equal(pa, pb)
        assert not pa.requires_grad
    assert not torch.equal(a.layers[0].weight, L.RandomFeatures(seed=1).layers[0].weight)


def test_ssim_loss_matches_metric():
    from tritex.eval.metrics.image import masked_ssim

    gt, _, blurred = cases()
    m = mask()
    ours = 1 - L.ssim_loss(blurred.double(), gt.double(), m.double()).item()
    ref = masked_ssim(blurred[0].permute(1, 2, 0).numpy(), gt[0].permute(1, 2, 0).numpy(), m[0, 0].numpy() > 0)
    assert ours == pytest.approx(ref, abs=2e-3)


def test_none_and_unknown():
    gt, shifted, _ = cases()
    loss = L.make_appearance_loss("none")
    assert loss(shifted, gt, mask()).item() == 0.0
    with pytest.raises(ValueError, match="unknown appearance loss"):
        L.make_appearance_loss("lpips")


# --- splice (DINO ViT) -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny_dino(tmp_path_factory):
    from transformers import ViTConfig, ViTModel

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("dino")
    config = ViTConfig(hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=64,
                       image_size=224, patch_size=16)
    ViTModel(config, add_pooling_layer=False).save_pretrained(path)
    return path


def test_splice_loss(tiny_dino):
    loss = L.make_appearance_loss("splice", weights=tiny_dino)
    model = loss.model
    before = [p.detach().clone() for p in model.parameters()]
    gt, shifted, blurred = cases()
    m = mask()
    assert loss(gt, gt, m).item() == pytest.approx(0.0, abs=1e-10)
    pred = blurred.clone().requires_grad_(True)
    value = loss(pred, gt, m)
    assert value.item() > 0
    value.backward()
    assert torch.isfinite(pred.grad).all() and pred.grad.abs().sum() > 0
    assert all(p.grad is None and not p.requires_grad for p in model.parameters())
    assert all(torch.equal(a, b) for a, b in zip(before, model.parameters()))
    # Outside the mask does not count (both images are composited on white).
    noise = torch.rand(gt.shape, generator=torch.Generator().manual_seed(0))
    assert loss(torch.where(m.bool(), gt, noise), gt, m).item() == pytest.approx(0.0, abs=1e-10)


def test_splice_uses_cls_before_final_layernorm(tiny_dino):
    loss = L.make_appearance_loss("splice", weights=tiny_dino)
    images = torch.rand(2, 3, 56, 56)
    tokens = loss.cls_tokens(images)
    x = torch.nn.functional.interpolate(images, size=(224, 224), mode="bilinear", align_corners=False, antialias=True)
    x = (x - torch.tensor(L._IMAGENET_MEAN).view(1, 3, 1, 1)) / torch.tensor(L._IMAGENET_STD).view(1, 3, 1, 1)
    out = loss.model(pixel_values=x, output_hidden_states=True)
    torch.testing.assert_close(tokens, out.hidden_states[-1][:, 0])
    assert not torch.allclose(tokens, out.last_hidden_state[:, 0])
    # Non-square renders: short side to 224, position embeddings interpolated.
    assert loss.cls_tokens(torch.rand(1, 3, 40, 60)).shape == (1, 32)


def test_splice_missing_weights(tmp_path):
    with pytest.raises(ValueError, match="facebook/dino-vitb8") as err:
        L.make_appearance_loss("splice")
    assert "appearance_weights" in str(err.value) and "need no download" in str(err.value)
    with pytest.raises(MeshError, match="facebook/dino-vitb8"):
        L.make_appearance_loss("splice", weights=tmp_path / "absent")
