"""The settings of every feature backend (the `features` section of the config, plus backend internals)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from tritex.config.settings import CPU, DEFAULT_SEED, uses_views, weight_keys


@dataclass
class FeatureConfig:
    """Settings of every backend. Fields a backend does not use are ignored by it.

    The `features` config keys (backend, weights, views, view_size) take their defaults from the
    settings tree (cpu preset); the rest are backend internals with no config key.
    """

    backends: list[str] = field(default_factory=lambda: list(CPU.features.backend))
    weights: dict[str, str] = field(default_factory=lambda: dict(CPU.features.weights))  # weight key -> local directory
    views: int = CPU.features.views  # Fibonacci views for the multi-view backends
    view_size: int = CPU.features.view_size  # render size of `multiview` and `dino`
    seed: int = DEFAULT_SEED
    device: str = "cpu"
    eig_pairs: int = 64  # Laplacian eigenpairs for HKS / WKS
    spectral_pairs: int = 160  # eigenpairs stored for the correspondence (ZoomOut needs 100+)
    spectral_min_vertices: int = 1000  # low-poly meshes are refined to this before the spectrum
    # geometric
    hks_scales: int = 8
    wks_scales: int = 8
    curvature_scales: tuple[float, ...] = (0.05, 0.1, 0.2)  # diffusion radii / sqrt(surface area)
    sdf_rays: int = 16
    sdf_cone_deg: float = 30.0  # half-angle of the inward ray cone
    # multi-view rendering
    fov_deg: float = 40.0
    view_margin: float = 1.1  # bounding sphere radius * margin fills the field of view
    filter_sigmas: tuple[float, ...] = (1.0, 2.0, 4.0, 8.0)  # pixels at 224 px, scaled with size
    batch_size: int = 8  # views per network call (dino)
    # diff3f
    diff3f_size: int = 512
    diff3f_steps: int = 30
    diff3f_guidance: float = 7.0
    diff3f_up_block: int = 1
    diff3f_feature_steps: str = "final"  # "final": one step (diff3f_feature_step); "diff3f": weighted last 3/4
    diff3f_feature_step: int = -1  # denoising step index whose UNet features are kept (-1: the last)
    diff3f_dino_size: int = 448  # DINOv2 input size for the generated image (32 x 32 patches)
    diff3f_controlnet_scale: tuple[float, float] = (1.0, 1.0)  # depth, normal
    prompt: str = "a 3d model"
    prompt_suffix: str = ", best quality, highly detailed, photorealistic, photo"
    negative_prompt: str = "lowres, low quality, monochrome, watermark"


# Read only by the backends that render views (`tritex.config.settings.FEATURE_BACKENDS`).
VIEW_FIELDS = ("views", "view_size", "fov_deg", "view_margin", "filter_sigmas", "batch_size", "diff3f_size",
               "diff3f_steps", "diff3f_guidance", "diff3f_up_block", "diff3f_feature_steps", "diff3f_feature_step",
               "diff3f_dino_size", "diff3f_controlnet_scale", "prompt", "prompt_suffix", "negative_prompt")


def effective_settings(cfg: FeatureConfig, backends: list[str] | None = None) -> dict:
    """The settings that can change features made with `cfg`: the view settings only with a backend that
    renders views, only the weights a backend loads, never the device. Two configs that differ
    elsewhere make identical feature files."""
    names = list(cfg.backends if backends is None else backends)
    out = asdict(cfg) | {"backends": names}
    out.pop("device")
    out["weights"] = {k: v for k, v in sorted(cfg.weights.items()) if k in weight_keys(names)}
    if not uses_views(names):
        for name in VIEW_FIELDS:
            out.pop(name)
    return out
