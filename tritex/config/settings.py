"""The settings tree: every default of every config section, in one place.

One frozen dataclass per config section; `Settings` holds one of each. The presets are
instances of the tree: `CPU` is the defaults (sized for two CPU cores), `PAPER` is written as
its differences from `CPU`. `tritex.config.loading` turns them into the dicts a user's config.yaml is laid
over. The sections that need nothing more are used as they are (`Bake` by transfer, `Augment` by
the augment stage, `Limits` by safe loading); the runtime classes that add structural fields
(TrainConfig, ModelConfig, FeatureConfig) take their defaults from here; the CLI shows them in its help, and a test holds
`workflow/schemas/config.schema.yaml` to the same keys, types and defaults.

Standard library only: the Snakefile imports this (through `tritex.config.loading`) in any Python that
runs Snakemake.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

DEFAULT_PRESET = "cpu"
DEFAULT_SEED = 0


@dataclass(frozen=True)
class Simplify:
    faces: int = 10000  # face budget of the feature mesh


@dataclass(frozen=True)
class Augment:
    """Preprocessing augmentations of each source (features are computed for each variant)."""

    count: int = 5
    scale: tuple[float, float] = (0.5, 1.7)
    rotation_deg: float = 15.0
    anisotropic: bool = False


@dataclass(frozen=True)
class Features:
    backend: tuple[str, ...] = ("geometric",)
    weights: dict[str, str] = field(default_factory=dict)  # weight key -> local directory
    dims: int = 16  # PCA width before the triplane
    views: int = 16
    view_size: int = 224


# What each feature backend reads besides the geometry: whether it renders views (features.views,
# features.view_size) and which `features.weights` keys it loads. Settings no chosen backend reads
# neither reach the features stage nor enter the feature files' config hash, so editing them reruns nothing.
FEATURE_BACKENDS: dict[str, dict] = {
    "geometric": {"views": False, "weights": ()},
    "multiview": {"views": True, "weights": ()},
    "dino": {"views": True, "weights": ("dino",)},
    "diff3f": {"views": True, "weights": ("diff3f", "sd", "controlnet_depth", "controlnet_normal", "dino")},
}


def uses_views(backends) -> bool:
    return any(FEATURE_BACKENDS[b]["views"] for b in backends)


def weight_keys(backends) -> set[str]:
    """The `features.weights` keys the backends load."""
    return {k for b in backends for k in FEATURE_BACKENDS[b]["weights"]}


@dataclass(frozen=True)
class Triplane:
    resolution: int = 64
    pe_frequencies: int = 4


@dataclass(frozen=True)
class Model:
    channels: int = 32
    out_channels: int = 12
    unet_channels: tuple[int, int] = (32, 64)
    groups: int = 8
    mlp_hidden: int = 64
    head: str = "colour"  # "colour": regress RGB (the paper); "source_point": predict the source point, copy its texel


@dataclass(frozen=True)
class Train:
    steps: int = 1500
    views_per_step: int = 4
    view_size: int = 96
    view_bank: int = 48
    lr_network: float = 1e-3
    lr_mlp: float = 1e-3
    appearance_loss: str = "ssim"
    appearance_weight: float = 0.2
    appearance_weights: str = ""
    use_mse: bool = True
    augment: bool = True
    aug_scale: tuple[float, float] = (0.8, 1.2)
    aug_rotation_deg: float = 15.0
    aug_translation: float = 0.1
    checkpoint_every: int = 250
    device: str = "auto"
    precision: str = "auto"  # of the triplane network's convs: fp32, bf16, or auto (bf16 where the CPU has it natively)


@dataclass(frozen=True)
class Bake:
    size: int = 512
    mode: str = "texture"
    gutter: int = 4
    uv_mode: str = "auto"


@dataclass(frozen=True)
class Correspond:
    """The learned start's descriptor: a spectral map from ULRSSM's learned features (the `learned` stage),
    beside the one from the feature file's axiomatic channels, by the checkpoint the category's kind picks
    (`auto`, `checkpoint_for`) or a named one; `none` for the axiomatic map alone
    (benchmarks/results/ulrssm.json: spectral map PCK@10 0.41 learned against 0.18)."""

    learned: str = "auto"


# ULRSSM's vendored checkpoints (`tritex.features.ulrssm_weights.CHECKPOINTS`), and the one per category kind,
# the better one on the keypoint benchmark (benchmarks/results/ulrssm.json, PCK@10 of the spectral map from the
# learned descriptors, smal against dt4d): birds 0.17 / 0.03, fish 0.27 / 0.11, humanoids 0.62 / 0.27 (dt4d's
# WKS input cannot tell left from right), quadrupeds smal's own data (0.57).
LEARNED_CHECKPOINTS = ("smal", "dt4d")
LEARNED_CHOICES = ("auto", "none") + LEARNED_CHECKPOINTS
CATEGORY_CHECKPOINT = {"quadrupeds": "smal", "humanoids": "smal", "fish": "smal", "birds": "smal"}
DEFAULT_CHECKPOINT = "dt4d"  # frame-independent: the safe choice for a kind whose meshes may not face +Z


def checkpoint_for(kind: str) -> str:
    return CATEGORY_CHECKPOINT.get(kind, DEFAULT_CHECKPOINT)


def learned_checkpoint(setting: str, kind: str) -> str | None:
    """The checkpoint `correspond.learned` names for a category of `kind`; None for the axiomatic descriptor."""
    if setting not in LEARNED_CHOICES:
        raise ValueError(f"correspond.learned must be one of {', '.join(LEARNED_CHOICES)}, got {setting!r}")
    return None if setting == "none" else checkpoint_for(kind) if setting == "auto" else setting


@dataclass(frozen=True)
class Transfer:
    method: str = "fmap"
    compare: tuple[str, ...] = ()
    align: str = "auto"
    palette: str = "source"


@dataclass(frozen=True)
class Evaluation:
    size: int = 256
    inception_weights: str = ""
    clip_weights: str = ""
    ground_truth: dict[str, str] = field(default_factory=dict)  # target asset -> ground-truth mesh


@dataclass(frozen=True)
class Limits:
    """Caps on what one input file may cost to load; `on_exceed` says whether to refuse or reduce.

    "simplify" decimates geometry-only meshes to `max_faces` (fast-simplification) and downsamples
    textures to `max_texture_size`; a mesh whose appearance decimation would drop is still refused.
    This section is also the runtime class (`tritex.geometry.safe_load.Limits`).
    """

    max_faces: int = 1_000_000
    max_texture_size: int = 8192
    max_file_mb: float = 512
    on_exceed: str = "refuse"  # or "simplify"
    # Checked from the glTF header before anything is parsed, whatever `on_exceed` says: a small
    # file can name one big image many times, or one mesh in many instances.
    max_texture_pixels: int = 8192 * 8192  # decoded base colour pixels, all textures of the asset together
    max_images: int = 256
    max_instanced_faces: int = 4_000_000  # faces once every instance is expanded

    def __post_init__(self):
        if self.on_exceed not in ("refuse", "simplify"):
            raise ValueError(f"limits.on_exceed must be 'refuse' or 'simplify', got {self.on_exceed!r}")
        for name in ("max_faces", "max_texture_size", "max_file_mb", "max_texture_pixels", "max_images", "max_instanced_faces"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
                raise ValueError(f"limits.{name} must be a positive number, got {value!r}")
        if self.max_faces < 4:
            raise ValueError(f"limits.max_faces must be at least 4, got {self.max_faces}")

    @property
    def max_file_bytes(self) -> int:
        return int(self.max_file_mb * 2**20)


@dataclass(frozen=True)
class Batch:
    """Whole datasets: above `min_targets` targets, the per-target stages run one job per chunk of
    about `targets` targets (tritex.runtime.batch), which keeps the DAG small enough to plan."""

    targets: int = 50
    min_targets: int = 200


@dataclass(frozen=True)
class Report:
    """The gallery shows the first `targets` targets of each category (every target is still scored
    in metrics.csv); their pictures are the only per-target ones made."""

    targets: int = 50


@dataclass(frozen=True)
class Settings:
    simplify: Simplify = field(default_factory=Simplify)
    augment: Augment = field(default_factory=Augment)
    features: Features = field(default_factory=Features)
    triplane: Triplane = field(default_factory=Triplane)
    model: Model = field(default_factory=Model)
    train: Train = field(default_factory=Train)
    bake: Bake = field(default_factory=Bake)
    correspond: Correspond = field(default_factory=Correspond)
    transfer: Transfer = field(default_factory=Transfer)
    evaluation: Evaluation = field(default_factory=Evaluation)
    limits: Limits = field(default_factory=Limits)
    batch: Batch = field(default_factory=Batch)
    report: Report = field(default_factory=Report)


SECTIONS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(Settings))


def replace_nested(settings: Settings, changes: dict[str, dict]) -> Settings:
    """`settings` with `changes` ({section: {key: value}}) applied, each section through dataclasses.replace."""
    unknown = sorted(set(changes) - set(SECTIONS))
    if unknown:
        raise KeyError(f"unknown settings sections: {', '.join(unknown)}")
    return dataclasses.replace(
        settings, **{name: dataclasses.replace(getattr(settings, name), **values) for name, values in changes.items()}
    )


def _plain(value):
    """Tuples as lists, recursively: the shape a config section has when read from YAML or JSON."""
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def as_dict(settings) -> dict:
    """A settings tree (or one section) as plain nested dicts and lists, keys in field order."""
    return _plain(dataclasses.asdict(settings))


# The presets.
CPU = Settings()

# The paper's sizes (one GPU): only what differs from the cpu preset.
PAPER = replace_nested(CPU, {
    "simplify": {"faces": 20000},
    "features": {"backend": ("diff3f",), "dims": 128, "view_size": 512},
    "triplane": {"resolution": 256, "pe_frequencies": 6},
    "model": {"channels": 64, "unet_channels": (64, 128), "groups": 32, "mlp_hidden": 128},
    "train": {
        "steps": 5000,
        "views_per_step": 30,
        "view_size": 256,
        "view_bank": 300,
        "lr_network": 1e-2,
        "appearance_loss": "splice",
        "appearance_weight": 1.0,
    },
    "bake": {"size": 1024, "gutter": 8},
    "transfer": {"method": "network", "palette": "none"},
})

PRESETS: dict[str, Settings] = {"cpu": CPU, "paper": PAPER}
