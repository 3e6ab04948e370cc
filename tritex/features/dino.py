"""DINOv2 features of untextured renders: Diff3F without the diffusion model.

Every view is rendered twice (head-light shading on white, near-is-bright disparity on black),
both images go through DINOv2 (`transformers`, loaded from a local directory), and the
L2-normalised patch features of the two are averaged, renormalised and unprojected with
`aggregate.unproject_to_vertices`. D = the model's hidden size (384 for ViT-S/14, 768 for B/14).

Weights: `cfg.weights["dino"]` = a local copy of e.g. facebook/dinov2-small. ViT-S/14 at
224 px runs on a CPU.
"""

from __future__ import annotations

import numpy as np
import torch

from tritex.features.weights import weights_dir
from tritex.features.fusion import disparity_image, gbuffer_views, shaded_image, unproject_to_vertices
from tritex.runtime.progress import stage_bar

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def torch_dtype(device: str) -> torch.dtype:
    """Half precision on GPUs, single precision elsewhere."""
    return torch.float16 if str(device).startswith("cuda") else torch.float32


def load_dino(path, device: str = "cpu"):
    """A DINOv2 model (`Dinov2Model` or the register variant) from a local directory, in eval mode."""
    from transformers import AutoModel

    model = AutoModel.from_pretrained(str(path), dtype=torch_dtype(device))
    if not hasattr(model.config, "patch_size"):
        raise ValueError(f"{path}: {type(model).__name__} is not a ViT with patches (expected DINOv2)")
    return model.to(device).eval()


@torch.no_grad()
def patch_features(model, images, size: int) -> torch.Tensor:
    """(B, h, w, C) L2-normalised patch tokens of images (B, H, W, 3) in [0, 1].

    Images are resized to `size` rounded to a multiple of the patch size; the CLS token and
    any register tokens are dropped and the rest reshaped to the patch grid.
    """
    patch = int(model.config.patch_size)
    side = max(patch, int(round(size / patch)) * patch)
    x = torch.as_tensor(np.asarray(images), dtype=torch.float32).permute(0, 3, 1, 2)
    x = torch.nn.functional.interpolate(x, size=(side, side), mode="bilinear", antialias=True, align_corners=False)
    mean = torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD).view(1, 3, 1, 1)
    x = ((x - mean) / std).to(model.device, model.dtype)
    tokens = model(pixel_values=x).last_hidden_state
    skip = 1 + int(getattr(model.config, "num_register_tokens", 0) or 0)
    grid = side // patch
    feats = tokens[:, skip:, :].float().reshape(len(x), grid, grid, -1)
    return torch.nn.functional.normalize(feats, dim=-1)


def dino_features(mesh, cfg) -> np.ndarray:
    """(V, hidden) float32 DINOv2 features of `mesh`'s untextured views."""
    model = load_dino(weights_dir(cfg, "dino", "dino"), cfg.device)
    cams, gbs, radius = gbuffer_views(mesh, cfg)
    maps = []
    for start in stage_bar(range(0, len(cams), cfg.batch_size), "dino view batches"):
        batch = list(zip(cams[start : start + cfg.batch_size], gbs[start : start + cfg.batch_size]))
        shade = [np.where(gb.mask, shaded_image(gb, cam), 1.0) for cam, gb in batch]
        depth = [disparity_image(gb, cam, radius) for cam, gb in batch]
        images = np.repeat(np.stack(shade + depth)[..., None], 3, axis=-1)
        f = patch_features(model, images, cfg.view_size)
        f = torch.nn.functional.normalize(f[: len(batch)] + f[len(batch) :], dim=-1)
        maps += list(f.cpu().numpy())
    return unproject_to_vertices(maps, gbs, mesh)
