"""Training losses: `L = MSE + delta_app * L_app`.

Images are torch tensors (B, 3, H, W) of display sRGB values in [0, 1]; masks are (B, 1, H, W)
(bool or float) and mark the pixels where a camera ray hits the mesh. MSE alone averages
uncertain colours into blur, so an appearance term restores detail. The paper's term
(`splice`) needs a frozen DINO ViT-B/8; three weight-free terms need nothing:

- `gradient`: L1 between finite-difference image gradients at 3 scales (edges where they are).
- `ssim`: 1 - SSIM with a Gaussian window (local contrast and structure).
- `gram`: Gram statistics of a fixed, seeded random conv network (texture statistics that
  ignore where exactly an edge sits).

`make_appearance_loss(name, weights, device)` returns one callable(pred, gt, mask) -> scalar.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

from tritex.runtime.errors import MeshError

APPEARANCE_LOSSES = ("none", "gradient", "ssim", "gram", "splice")

SPLICE_HINT = (
    "download facebook/dino-vitb8 (a transformers ViTModel: config.json and model.safetensors) and set "
    "train: {appearance_loss: splice, appearance_weights: /path/to/dino-vitb8} in config.yaml; "
    "the weight-free appearance losses (gradient, ssim, gram) need no download"
)


def _check(pred, gt, mask):
    if pred.ndim != 4 or pred.shape[1] != 3 or pred.shape != gt.shape:
        raise ValueError(
            f"expected pred and gt of one shape (B, 3, H, W), got {tuple(pred.shape)} and {tuple(gt.shape)}"
        )
    if mask.ndim != 4 or mask.shape[1] != 1 or mask.shape[0] != pred.shape[0] or mask.shape[2:] != pred.shape[2:]:
        raise ValueError(f"expected mask (B, 1, H, W) matching {tuple(pred.shape)}, got {tuple(mask.shape)}")
    return mask.to(pred.dtype)


def masked_mse(pred, gt, mask) -> torch.Tensor:
    """Mean squared error over masked pixels and channels; 0 when the mask is empty."""
    m = _check(pred, gt, mask)
    count = m.sum() * pred.shape[1]
    return ((pred - gt) ** 2 * m).sum() / count.clamp(min=1.0)


def point_loss(pred, target) -> torch.Tensor:
    """Mean Euclidean distance between predicted and true points, (N, 3) each; 0 for no points.

    The source-point head's loss. A distance, not its square: its gradient has unit length
    wherever the error is, so where a point is ambiguous (two fins) the prediction goes towards
    the geometric median, a point of one of them, not halfway between them.
    """
    if pred.shape != target.shape or pred.shape[-1] != 3:
        raise ValueError(f"expected two (N, 3) point sets of one shape, got {tuple(pred.shape)} and {tuple(target.shape)}")
    if pred.shape[0] == 0:
        return pred.sum() * 0.0
    return ((pred - target.to(pred.dtype)).square().sum(dim=-1) + 1e-12).sqrt().mean()


def _composite(img, m, background: float = 1.0):
    return img * m + background * (1 - m)


# ---------------------------------------------------------------------------------------------
# weight-free appearance losses


def gradient_loss(pred, gt, mask, scales=(1, 2, 4)) -> torch.Tensor:
    """Multi-scale gradient matching: mean L1 between finite differences of pred and gt.

    At each scale both images are average-pooled by that factor and horizontal and vertical
    differences compared where both pixels of the difference lie fully inside the mask, so the
    silhouette edge never counts. Averaged over scales.
    """
    m = _check(pred, gt, mask)
    total = pred.new_zeros(())
    for s in scales:
        p, g, k = pred, gt, m
        if s > 1:
            p, g = F.avg_pool2d(pred, s), F.avg_pool2d(gt, s)
            k = (F.avg_pool2d(m, s) > 0.999).to(pred.dtype)
        d = p - g
        kx = k[..., :, 1:] * k[..., :, :-1]
        ky = k[..., 1:, :] * k[..., :-1, :]
        ex = (d[..., :, 1:] - d[..., :, :-1]).abs() * kx
        ey = (d[..., 1:, :] - d[..., :-1, :]).abs() * ky
        count = (kx.sum() + ky.sum()) * pred.shape[1]
        total = total + (ex.sum() + ey.sum()) / count.clamp(min=1.0)
    return total / len(scales)


def _gaussian_kernel(sigma: float, radius: int, dtype, device):
    x = torch.arange(-radius, radius + 1, dtype=dtype, device=device)
    k = torch.exp(-0.5 * (x / sigma) ** 2)
    return k / k.sum()


def _gaussian_blur(x, sigma: float = 1.5, radius: int = 5):
    """Separable Gaussian blur per channel, zero padding (callers normalise by a blurred mask)."""
    c = x.shape[1]
    k = _gaussian_kernel(sigma, radius, x.dtype, x.device)
    x = F.conv2d(x, k.view(1, 1, 1, -1).expand(c, 1, 1, -1), padding=(0, radius), groups=c)
    return F.conv2d(x, k.view(1, 1, -1, 1).expand(c, 1, -1, 1), padding=(radius, 0), groups=c)


def ssim_map(pred, gt, m, sigma: float = 1.5):
    """Per-pixel, per-channel SSIM (K1 0.01, K2 0.03, range 1) with mask-normalised windows.

    Local means and (co)variances are Gaussian-weighted averages over masked pixels only, the
    same definition as `tritex.eval.metrics.image.masked_ssim`.
    """
    radius = int(3.5 * sigma + 0.5)
    weight = _gaussian_blur(m, sigma, radius).clamp(min=1e-6)

    def local(x):
        return _gaussian_blur(x * m, sigma, radius) / weight

    mx, my = local(pred), local(gt)
    vx = local(pred * pred) - mx * mx
    vy = local(gt * gt) - my * my
    cxy = local(pred * gt) - mx * my
    c1, c2 = 0.01**2, 0.03**2
    return ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx**2 + my**2 + c1) * (vx + vy + c2))


def ssim_loss(pred, gt, mask) -> torch.Tensor:
    """1 - mean SSIM over masked pixels and channels (differentiable)."""
    m = _check(pred, gt, mask)
    s = ssim_map(pred, gt, m)
    count = m.sum() * pred.shape[1]
    return 1 - (s * m).sum() / count.clamp(min=1.0)


class RandomFeatures(nn.Module):
    """A fixed random conv network (seeded), whose Gram matrices describe texture.

    Random conv filters with ReLU respond to local patterns of several sizes; their
    second-order statistics tell sharp stripes from blurred ones without any training.
    """

    def __init__(self, seed: int = 0, channels=(32, 48, 64)):
        super().__init__()
        gen = torch.Generator().manual_seed(seed)
        layers = []
        cin = 3
        for i, cout in enumerate(channels):
            conv = nn.Conv2d(cin, cout, 3, stride=1 if i == 0 else 2, padding=1)
            with torch.no_grad():
                conv.weight.copy_(torch.randn(conv.weight.shape, generator=gen) * math.sqrt(2.0 / (cin * 9)))
                conv.bias.zero_()
            layers.append(conv)
            cin = cout
        self.layers = nn.ModuleList(layers)
        self.eval().requires_grad_(False)

    def forward(self, x, m):
        """Features and matching masks per layer: list of ((B, C, h, w), (B, 1, h, w))."""
        out = []
        x = x - 0.5
        for conv in self.layers:
            x = F.relu(conv(x))
            if conv.stride[0] > 1:
                m = (F.avg_pool2d(m, 2, ceil_mode=True) > 0.999).to(x.dtype)
            out.append((x, m))
        return out


def _gram(f, m):
    count = m.sum(dim=(1, 2, 3)).clamp(min=1.0)
    fm = (f * m).flatten(2)
    return torch.einsum("bcn,bdn->bcd", fm, fm) / count.view(-1, 1, 1)


class GramLoss:
    """Mean squared difference of masked Gram matrices of `RandomFeatures`, summed over layers.

    Both images are composited on the same white background first, so the convolutions that
    straddle the silhouette read the same outside pixels.
    """

    def __init__(self, device="cpu", seed: int = 0):
        self.net = RandomFeatures(seed).to(device)

    def __call__(self, pred, gt, mask) -> torch.Tensor:
        m = _check(pred, gt, mask)
        with torch.no_grad():
            target = [_gram(f, k) for f, k in self.net(_composite(gt, m), m)]
        total = pred.new_zeros(())
        for (f, k), g in zip(self.net(_composite(pred, m), m), target):
            total = total + ((_gram(f, k) - g) ** 2).mean()
        return total


# ---------------------------------------------------------------------------------------------
# the paper's Splice appearance loss (frozen DINO ViT-B/8)

_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)


def load_dino(path, device="cpu"):
    """A frozen transformers ViTModel (facebook/dino-vitb8) from a local directory."""
    if path is None:
        raise ValueError(f"appearance loss 'splice' needs DINO weights: {SPLICE_HINT}")
    path = Path(path)
    if not (path / "config.json").is_file():
        raise MeshError(path, f"no DINO ViT model here (config.json missing): {SPLICE_HINT}")
    from transformers import ViTModel

    model = ViTModel.from_pretrained(path, add_pooling_layer=False)
    return model.eval().requires_grad_(False).to(device)


class SpliceLoss:
    """MSE between DINO [CLS] tokens of rendered and true images (Tumanyan et al., Splice).

    The token is the last block's output before the final LayerNorm (hidden_states[-1][:, 0]).
    Images are composited on white with the same mask, resized so the short side is 224 and
    ImageNet-normalised.
    """

    def __init__(self, model, size: int = 224):
        self.model = model
        self.size = size
        self.device = next(model.parameters()).device

    def cls_tokens(self, images):
        h, w = images.shape[-2:]
        scale = self.size / min(h, w)
        x = F.interpolate(
            images, size=(round(h * scale), round(w * scale)), mode="bilinear", align_corners=False, antialias=True
        )
        mean = x.new_tensor(_IMAGENET_MEAN).view(1, 3, 1, 1)
        std = x.new_tensor(_IMAGENET_STD).view(1, 3, 1, 1)
        x = ((x - mean) / std).to(self.device)
        out = self.model(pixel_values=x, output_hidden_states=True, interpolate_pos_encoding=True)
        return out.hidden_states[-1][:, 0]

    def __call__(self, pred, gt, mask) -> torch.Tensor:
        m = _check(pred, gt, mask)
        with torch.no_grad():
            target = self.cls_tokens(_composite(gt, m))
        tokens = self.cls_tokens(_composite(pred, m))
        return F.mse_loss(tokens, target).to(pred.device)


# ---------------------------------------------------------------------------------------------


def _no_appearance_loss(pred, gt, mask) -> torch.Tensor:
    _check(pred, gt, mask)
    return pred.new_zeros(())


def make_appearance_loss(name: str, weights=None, device="cpu"):
    """The appearance term `L_app` by name: none, gradient, ssim, gram or splice.

    weights: local directory of facebook/dino-vitb8, needed by `splice` only.
    Returns callable(pred, gt, mask) -> scalar tensor, differentiable in pred.
    """
    if name == "none":
        return _no_appearance_loss
    if name == "gradient":
        return gradient_loss
    if name == "ssim":
        return ssim_loss
    if name == "gram":
        return GramLoss(device)
    if name == "splice":
        return SpliceLoss(load_dino(weights, device))
    raise ValueError(f"unknown appearance loss {name!r}; choose one of {', '.join(APPEARANCE_LOSSES)}")
