"""Diff3F features (Dutt et al. 2024), the features TriTex uses.

Per view: render depth (near-is-bright disparity) and normal images of the untextured mesh,
generate an image with Stable Diffusion 1.5 conditioned on both through ControlNets (DDIM,
`diff3f_steps` steps, guidance `diff3f_guidance`), capture the UNet's up-block-1 output with a
forward hook (conditional half of the classifier-free-guidance batch; at the final step, a
chosen step, or Diff3F's weighted sum over the last three quarters of the steps), run DINOv2 on
the generated image, L2-normalise both per pixel and concatenate 0.5 * SD and 0.5 * DINO.
The maps are unprojected with `aggregate.unproject_to_vertices`.
D = 1280 + 768 = 2048 with SD 1.5 and DINOv2 ViT-B/14.

Weights, local directories (`cfg.weights`):
  sd                 runwayml/stable-diffusion-v1-5 (a diffusers folder with model_index.json)
  controlnet_depth   lllyasviel/control_v11f1p_sd15_depth
  controlnet_normal  lllyasviel/control_v11p_sd15_normalbae
  dino               facebook/dinov2-base
or one `diff3f: ROOT` entry whose subfolders carry those four names; explicit keys win.
Runs on a GPU in half precision; on a CPU in single precision (small models only).
"""

from __future__ import annotations

import numpy as np
import torch
from PIL import Image

from tritex.features.weights import weights_dir
from tritex.features.fusion import disparity_image, normal_image, gbuffer_views, unproject_to_vertices
from tritex.runtime.progress import stage_bar
from tritex.features.dino import load_dino, patch_features, torch_dtype


def load_pipeline(cfg):
    """StableDiffusionControlNetPipeline (depth + normal ControlNets, DDIM) from local folders."""
    from diffusers import ControlNetModel, DDIMScheduler, StableDiffusionControlNetPipeline

    dtype = torch_dtype(cfg.device)
    sd = weights_dir(cfg, "sd", "diff3f")
    controlnets = [
        ControlNetModel.from_pretrained(str(weights_dir(cfg, key, "diff3f")), dtype=dtype)
        for key in ("controlnet_depth", "controlnet_normal")
    ]
    pipe = StableDiffusionControlNetPipeline.from_pretrained(
        str(sd), controlnet=controlnets, safety_checker=None, requires_safety_checker=False, dtype=dtype
    )
    pipe.scheduler = DDIMScheduler.from_config(pipe.scheduler.config)
    pipe.set_progress_bar_config(disable=True)
    return pipe.to(cfg.device)


def step_weights(cfg) -> dict[int, float]:
    """Denoising step index -> weight of its UNet features in the per-view feature map."""
    n = cfg.diff3f_steps
    if cfg.diff3f_feature_steps == "final":
        step = cfg.diff3f_feature_step % n
        return {step: 1.0}
    if cfg.diff3f_feature_steps == "diff3f":
        count = max(1, (3 * n) // 4)
        return {n - count + i: float(w) for i, w in enumerate(np.linspace(0.1, 1.0, count))}
    raise ValueError(f"diff3f_feature_steps must be 'final' or 'diff3f', got {cfg.diff3f_feature_steps!r}")


class UpBlockTap:
    """Forward hook on a UNet up block: sums the L2-normalised conditional features of the
    steps in `weights`, counting one call per denoising step."""

    def __init__(self, weights: dict[int, float]):
        self.weights = weights
        self.step = 0
        self.features = None

    def __call__(self, module, args, output):
        w = self.weights.get(self.step)
        self.step += 1
        if w is None:
            return
        out = output[0] if isinstance(output, tuple) else output
        f = torch.nn.functional.normalize(out[-1:].float(), dim=1) * w  # last = conditional half
        self.features = f if self.features is None else self.features + f


def _pil(image: np.ndarray) -> Image.Image:
    return Image.fromarray(np.round(np.clip(image, 0, 1) * 255).astype(np.uint8))


def view_feature_map(pipe, dino, control: list[Image.Image], cfg, seed: int):
    """(h, w, C_sd + C_dino) feature map of one view, and the generated image (H, W, 3)."""
    tap = UpBlockTap(step_weights(cfg))
    handle = pipe.unet.up_blocks[cfg.diff3f_up_block].register_forward_hook(tap)
    try:
        image = pipe(
            cfg.prompt + cfg.prompt_suffix,
            image=control,
            negative_prompt=cfg.negative_prompt,
            num_inference_steps=cfg.diff3f_steps,
            guidance_scale=cfg.diff3f_guidance,
            controlnet_conditioning_scale=list(cfg.diff3f_controlnet_scale),
            height=cfg.diff3f_size,
            width=cfg.diff3f_size,
            generator=torch.Generator(device="cpu").manual_seed(seed),
            output_type="np",
        ).images[0]
    finally:
        handle.remove()
    if tap.features is None:
        raise ValueError(f"UNet up block {cfg.diff3f_up_block} produced no features (too few steps?)")
    sd = tap.features  # (1, C, h, w)
    dn = patch_features(dino, image[None], cfg.diff3f_dino_size).permute(0, 3, 1, 2).to(sd.device)
    side = max(sd.shape[-1], dn.shape[-1])
    parts = [
        torch.nn.functional.normalize(
            torch.nn.functional.interpolate(t, size=(side, side), mode="bilinear", align_corners=False), dim=1
        )
        for t in (sd, dn)
    ]
    fmap = torch.cat([0.5 * parts[0], 0.5 * parts[1]], dim=1)[0].permute(1, 2, 0)
    return fmap.cpu().numpy(), image


@torch.no_grad()
def diff3f_features(mesh, cfg, return_images: bool = False):
    """(V, C_sd + C_dino) float32 Diff3F features; with `return_images` also the generated views."""
    pipe = load_pipeline(cfg)
    dino = load_dino(weights_dir(cfg, "dino", "diff3f"), cfg.device)
    cams, gbs, radius = gbuffer_views(mesh, cfg, size=cfg.diff3f_size)
    maps, images = [], []
    for i, (cam, gb) in enumerate(stage_bar(zip(cams, gbs), "diff3f views", total=len(cams))):
        depth = np.repeat(disparity_image(gb, cam, radius)[..., None], 3, axis=-1)
        control = [_pil(depth), _pil(normal_image(gb, cam))]
        fmap, image = view_feature_map(pipe, dino, control, cfg, cfg.seed + i)
        maps.append(fmap)
        images.append(image)
    feats = unproject_to_vertices(maps, gbs, mesh)
    return (feats, images) if return_images else feats
