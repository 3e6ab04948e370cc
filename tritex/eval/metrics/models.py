"""The weighted metrics and their networks: SIFID (InceptionV3 stem, as SinGAN defines it) and CLIP image similarity."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy import linalg
from torch import nn
from torch.nn import functional as F

from tritex.runtime.errors import MeshError
from tritex.runtime.json_file import read_json


# ---------------------------------------------------------------------------------------------
# images -> torch batches for the weighted metrics


def _composite(img, mask, background: float):
    img = np.asarray(img, np.float32)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) image, got {img.shape}")
    if mask is None:
        return img
    mask = np.asarray(mask, bool)
    if mask.shape != img.shape[:2]:
        raise ValueError(f"mask shape {mask.shape} does not match image shape {img.shape[:2]}")
    return np.where(mask[..., None], img, np.float32(background))


def _to_tensor(img):
    return torch.from_numpy(np.ascontiguousarray(img, np.float32)).permute(2, 0, 1)[None]


# ---------------------------------------------------------------------------------------------
# SIFID (single-image FID, as SinGAN defines it and Sin3DM uses it)

INCEPTION_FILE = "inception_v3_google-0cc3c7bd.pth"
INCEPTION_URL = "https://download.pytorch.org/models/inception_v3_google-0cc3c7bd.pth"
INCEPTION_HINT = (
    f"download torchvision's ImageNet InceptionV3 weights {INCEPTION_FILE} ({INCEPTION_URL}; "
    "pytorch-fid's pt_inception-2015-12-05-6726825d.pth also works) and set "
    "evaluation: {inception_weights: /path/to/file} in config.yaml"
)

# torchvision Inception3 stem: name -> (in, out, kernel, stride, padding).
_STEM_LAYERS = {
    "Conv2d_1a_3x3": (3, 32, 3, 2, 0),
    "Conv2d_2a_3x3": (32, 32, 3, 1, 0),
    "Conv2d_2b_3x3": (32, 64, 3, 1, 1),
    "Conv2d_3b_1x1": (64, 80, 1, 1, 0),
    "Conv2d_4a_3x3": (80, 192, 3, 1, 0),
}
_STEM_FOR_DIMS = {64: ("Conv2d_1a_3x3", "Conv2d_2a_3x3", "Conv2d_2b_3x3"), 192: tuple(_STEM_LAYERS)}


class BasicConv2d(nn.Module):
    """torchvision's BasicConv2d: conv without bias, BatchNorm (eps 0.001), ReLU."""

    def __init__(self, cin, cout, kernel, stride, padding):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, kernel, stride=stride, padding=padding, bias=False)
        self.bn = nn.BatchNorm2d(cout, eps=0.001)

    def forward(self, x):
        return F.relu(self.bn(self.conv(x)))


class InceptionStem(nn.Module):
    """The first layers of torchvision's InceptionV3, with its parameter names.

    dims 64: Conv2d_1a, 2a, 2b, then max-pool (pytorch-fid block 0, SinGAN/Sin3DM's SIFID).
    dims 192: additionally Conv2d_3b, 4a and the second max-pool (pytorch-fid block 1).
    Input: (B, 3, H, W) display RGB in [0, 1]; it is resized to 299 x 299 (bilinear) and
    mapped to [-1, 1], which is what ImageNet normalisation followed by torchvision's
    transform_input feeds the Google weights.
    """

    def __init__(self, dims: int = 64):
        super().__init__()
        if dims not in _STEM_FOR_DIMS:
            raise ValueError(f"SIFID feature dims must be 64 or 192, got {dims}")
        self.dims = dims
        for name in _STEM_FOR_DIMS[dims]:
            self.add_module(name, BasicConv2d(*_STEM_LAYERS[name]))

    def forward(self, x):
        x = F.interpolate(x, size=(299, 299), mode="bilinear", align_corners=False)
        x = 2.0 * x - 1.0
        x = self.Conv2d_1a_3x3(x)
        x = self.Conv2d_2a_3x3(x)
        x = self.Conv2d_2b_3x3(x)
        x = F.max_pool2d(x, kernel_size=3, stride=2)
        if self.dims == 192:
            x = self.Conv2d_3b_1x1(x)
            x = self.Conv2d_4a_3x3(x)
            x = F.max_pool2d(x, kernel_size=3, stride=2)
        return x


def load_inception_stem(path, dims: int = 64, device: str = "cpu"):
    """Load the InceptionV3 stem from a torchvision / pytorch-fid `inception_v3` state dict file.

    Only the stem's keys are read (the rest of the network is ignored); every conv and BatchNorm
    tensor of the stem must be present. Returns the module in eval mode, frozen.
    """
    if path is None:
        raise ValueError(f"SIFID needs InceptionV3 weights: {INCEPTION_HINT}")
    path = Path(path)
    if not path.is_file():
        raise MeshError(path, f"InceptionV3 weights not found: {INCEPTION_HINT}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        first_line = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise MeshError(path, f"cannot read as a torch state dict ({type(exc).__name__}: {first_line})") from exc
    if isinstance(state, dict) and isinstance(state.get("state_dict"), dict):
        state = state["state_dict"]
    if not isinstance(state, dict):
        raise MeshError(path, f"expected a state dict, found {type(state).__name__}")
    state = {k.removeprefix("module."): v for k, v in state.items()}

    stem = InceptionStem(dims)
    wanted = stem.state_dict()
    required = [k for k in wanted if not k.endswith("num_batches_tracked")]
    missing = [k for k in required if k not in state]
    if missing:
        raise MeshError(
            path, f"not an InceptionV3 state dict: lacks {len(missing)} stem keys, e.g. {missing[0]!r}"
        )
    subset = {k: v for k, v in state.items() if k in wanted}
    for k in required:
        if tuple(subset[k].shape) != tuple(wanted[k].shape):
            raise MeshError(path, f"{k} has shape {tuple(subset[k].shape)}, expected {tuple(wanted[k].shape)}")
    stem.load_state_dict(subset, strict=False)
    stem.eval().requires_grad_(False)
    return stem.to(device)


def frechet_distance(mu1, sigma1, mu2, sigma2, eps: float = 1e-6) -> float:
    """Fréchet distance between two Gaussians (pytorch-fid's formula and regularisation)."""
    diff = mu1 - mu2
    with warnings.catch_warnings():
        # Dead ReLU channels make covariances singular; the regularised retry below covers it.
        warnings.simplefilter("ignore", linalg.LinAlgWarning)
        covmean = linalg.sqrtm(sigma1.dot(sigma2))
        if not np.isfinite(covmean).all():
            offset = np.eye(sigma1.shape[0]) * eps
            covmean = linalg.sqrtm((sigma1 + offset).dot(sigma2 + offset))
    if np.iscomplexobj(covmean):
        covmean = covmean.real
    return float(diff.dot(diff) + np.trace(sigma1) + np.trace(sigma2) - 2 * np.trace(covmean))


def _stem_statistics(img, mask, stem, background: float):
    x = _to_tensor(_composite(img, mask, background))
    device = next(stem.parameters()).device
    with torch.no_grad():
        feat = stem(x.to(device))[0]
    samples = feat.reshape(feat.shape[0], -1).T.double().cpu().numpy()
    return samples.mean(axis=0), np.cov(samples, rowvar=False)


def sifid(img_a, img_b, stem, mask_a=None, mask_b=None, background: float = 1.0) -> float:
    """SIFID between two views: Fréchet distance of the stem's features, each position a sample.

    Masked images are composited on a plain background (white by default) first, as renders
    are shown. Lower is better; 0 for identical images.
    """
    mu_a, cov_a = _stem_statistics(img_a, mask_a, stem, background)
    mu_b, cov_b = _stem_statistics(img_b, mask_b, stem, background)
    return frechet_distance(mu_a, cov_a, mu_b, cov_b)


def mean_over_views(metric, views_a, views_b, masks_a=None, masks_b=None) -> float:
    """`metric(a, b, mask_a, mask_b)` per view pair (same cameras), averaged over the views."""
    views_a, views_b = list(views_a), list(views_b)
    if len(views_a) != len(views_b) or not views_a:
        raise ValueError(f"need the same positive number of views, got {len(views_a)} and {len(views_b)}")
    masks_a = list(masks_a) if masks_a is not None else [None] * len(views_a)
    masks_b = list(masks_b) if masks_b is not None else [None] * len(views_b)
    return float(np.mean([metric(a, b, ma, mb) for a, b, ma, mb in zip(views_a, views_b, masks_a, masks_b)]))


def sifid_views(views_a, views_b, stem, masks_a=None, masks_b=None, background: float = 1.0) -> float:
    """SIFID per view pair (same cameras), averaged over the views."""
    return mean_over_views(lambda a, b, ma, mb: sifid(a, b, stem, ma, mb, background), views_a, views_b, masks_a, masks_b)


# ---------------------------------------------------------------------------------------------
# CLIP image similarity

CLIP_HINT = (
    "download a CLIP model directory (e.g. openai/clip-vit-base-patch32: config.json, "
    "model.safetensors, preprocessor_config.json) and set evaluation: {clip_weights: /path/to/dir} in config.yaml"
)
_CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
_CLIP_STD = (0.26862954, 0.26130258, 0.27577711)


@dataclass
class ClipScorer:
    """A frozen CLIP vision tower with its projection and the preprocessing it was trained with."""

    model: object  # CLIPModel or CLIPVisionModelWithProjection (both have vision_model, visual_projection)
    resize: int  # shortest edge after resizing
    crop: tuple[int, int]  # (height, width) of the centre crop
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    device: str = "cpu"

    def embed(self, images: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) RGB in [0, 1] -> (B, D) L2-normalised image embeddings."""
        h, w = images.shape[-2:]
        scale = self.resize / min(h, w)
        size = (max(self.crop[0], round(h * scale)), max(self.crop[1], round(w * scale)))
        x = F.interpolate(images, size=size, mode="bicubic", align_corners=False, antialias=True)
        top = (x.shape[-2] - self.crop[0]) // 2
        left = (x.shape[-1] - self.crop[1]) // 2
        x = x[..., top : top + self.crop[0], left : left + self.crop[1]].clamp(0, 1)
        mean = torch.tensor(self.mean, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
        std = torch.tensor(self.std, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
        x = (x - mean) / std
        with torch.no_grad():
            pooled = self.model.vision_model(pixel_values=x.to(self.device)).pooler_output
            emb = self.model.visual_projection(pooled)
        return F.normalize(emb.float(), dim=-1)


def _preprocessor_settings(path: Path, image_size: int):
    resize, crop, mean, std = image_size, (image_size, image_size), _CLIP_MEAN, _CLIP_STD
    cfg_file = path / "preprocessor_config.json"
    if cfg_file.is_file():
        cfg = read_json(cfg_file, dict, "CLIP preprocessor config")
        try:
            size = cfg.get("size", resize)
            if isinstance(size, dict):
                size = size.get("shortest_edge", size.get("height", resize))
            resize = int(size)
            c = cfg.get("crop_size", crop)
            crop = (int(c["height"]), int(c["width"])) if isinstance(c, dict) else (int(c), int(c))
            mean = tuple(float(v) for v in cfg.get("image_mean", mean))
            std = tuple(float(v) for v in cfg.get("image_std", std))
        except (KeyError, TypeError, ValueError, OverflowError) as exc:
            raise MeshError(cfg_file, f"CLIP preprocessor config: 'size', 'crop_size', 'image_mean' or 'image_std' "
                                      f"is not what CLIP's preprocessing reads ({type(exc).__name__})") from None
        if not (0 < resize <= 4096 and all(0 < n <= 4096 for n in crop)) or len(mean) != 3 or len(std) != 3:
            raise MeshError(cfg_file, "CLIP preprocessor config: sizes must lie in 1..4096 and image_mean and image_std hold 3 values")
    return resize, crop, mean, std


def load_clip(path, device: str = "cpu") -> ClipScorer:
    """Load a CLIP model (CLIPModel or CLIPVisionModelWithProjection) from a local directory.

    Preprocessing follows preprocessor_config.json when the directory has one, otherwise
    CLIP's own (resize the short side to the model's image size, centre crop, CLIP mean/std).
    """
    if path is None:
        raise ValueError(f"CLIP similarity needs CLIP weights: {CLIP_HINT}")
    path = Path(path)
    if not (path / "config.json").is_file():
        raise MeshError(path, f"no CLIP model here (config.json missing): {CLIP_HINT}")
    from transformers import AutoConfig, CLIPModel, CLIPVisionModelWithProjection

    config = AutoConfig.from_pretrained(path)
    if config.model_type == "clip":
        model = CLIPModel.from_pretrained(path)
        image_size = config.vision_config.image_size
    elif config.model_type == "clip_vision_model":
        model = CLIPVisionModelWithProjection.from_pretrained(path)
        image_size = config.image_size
    else:
        raise MeshError(path, f"model_type {config.model_type!r} is not a CLIP model: {CLIP_HINT}")
    model.eval().requires_grad_(False).to(device)
    resize, crop, mean, std = _preprocessor_settings(path, image_size)
    return ClipScorer(model, resize, crop, mean, std, device)


def clip_similarity(img_a, img_b, clip: ClipScorer, mask_a=None, mask_b=None, background: float = 1.0) -> float:
    """Cosine similarity of the CLIP image embeddings of two renders (composited on white), in [-1, 1]."""
    a = _to_tensor(_composite(img_a, mask_a, background))
    b = _to_tensor(_composite(img_b, mask_b, background))
    if a.shape == b.shape:
        emb = clip.embed(torch.cat([a, b]))
        ea, eb = emb[0], emb[1]
    else:
        ea, eb = clip.embed(a)[0], clip.embed(b)[0]
    return float(torch.clamp((ea * eb).sum(), -1.0, 1.0))


def clip_similarity_views(
    views_a, views_b, clip: ClipScorer, masks_a=None, masks_b=None, background: float = 1.0
) -> float:
    """CLIP similarity per view pair (same cameras), averaged over the views."""
    return mean_over_views(
        lambda a, b, ma, mb: clip_similarity(a, b, clip, ma, mb, background), views_a, views_b, masks_a, masks_b
    )
