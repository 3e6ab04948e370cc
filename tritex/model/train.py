"""Per-source training: a bank of ground-truth views, train-time augmentation, the loop, checkpoints.

One model colours any 3D point of any mesh of the category from that mesh's features. Training
sees the textured source (full resolution, for ground truth) and the features of the source and
its augmented variants (simplified meshes, for the triplane). At each step the triplane is rebuilt
for a randomly transformed variant and the ground-truth surface points are moved the same way, so
the network cannot memorise absolute positions.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from tritex import __version__
from tritex.config.settings import CPU, DEFAULT_SEED
from tritex.render.cameras import random_views
from tritex.features.pca import PCA, fit_pca
from tritex.features.store import read_features
from tritex.runtime.atomic import atomic_path
from tritex.model.checkpoint import CHECKPOINT_FORMAT, read_checkpoint, save_checkpoint
from tritex.runtime.device import pick_device
from tritex.runtime.errors import CheckpointError, MeshError
from tritex.geometry.mesh_io import load_mesh
from tritex.model.losses import make_appearance_loss, masked_mse, point_loss
from tritex.geometry.stages import apply_transform, read_transform, rotation_matrix
from tritex.model.network import ModelConfig, TriTexNet, param_groups
from tritex.model.nn_reference import nn_reference, source_colours
from tritex.render.images import RayCaster, albedo, gbuffer
from tritex.model.triplane import BOUND, PlaneCaster, pe_channels, project

@dataclass
class TrainConfig:
    """The `train` section plus what training needs of the others; every default is the settings tree's (cpu preset)."""

    steps: int = CPU.train.steps
    views_per_step: int = CPU.train.views_per_step
    view_size: int = CPU.train.view_size
    view_bank: int = CPU.train.view_bank
    lr_network: float = CPU.train.lr_network
    lr_mlp: float = CPU.train.lr_mlp
    appearance_loss: str = CPU.train.appearance_loss
    appearance_weight: float = CPU.train.appearance_weight
    appearance_weights: str = CPU.train.appearance_weights
    use_mse: bool = CPU.train.use_mse
    augment: bool = CPU.train.augment
    aug_scale: tuple[float, float] = CPU.train.aug_scale
    aug_rotation_deg: float = CPU.train.aug_rotation_deg
    aug_translation: float = CPU.train.aug_translation
    checkpoint_every: int = CPU.train.checkpoint_every
    device: str = CPU.train.device
    seed: int = DEFAULT_SEED
    resolution: int = CPU.triplane.resolution
    pe_frequencies: int = CPU.triplane.pe_frequencies
    feature_dims: int = CPU.features.dims
    precision: str = CPU.train.precision  # of the triplane network's convs: fp32, bf16, or auto (bf16 where the CPU has it natively)

    @classmethod
    def from_sections(cls, resolved: dict) -> "TrainConfig":
        """Build from a resolved workflow config (`tritex.config.loading.resolve`)."""
        t = dict(resolved["train"])
        t["aug_scale"] = tuple(t["aug_scale"])
        return cls(
            **t,
            seed=int(resolved.get("seed", 0)),
            resolution=int(resolved["triplane"]["resolution"]),
            pe_frequencies=int(resolved["triplane"]["pe_frequencies"]),
            feature_dims=int(resolved["features"]["dims"]),
        )

    def settings_hash(self) -> str:
        """What a resumed run must share with the checkpoint it resumes (everything but the schedule)."""
        d = asdict(self)
        for k in ("steps", "checkpoint_every", "device"):
            d.pop(k)
        return hashlib.sha256(json.dumps(d, sort_keys=True, default=list).encode()).hexdigest()[:16]


# ---------------------------------------------------------------------------------------------
# data


@dataclass
class ViewBank:
    """Ground-truth surface points and colours of the source from random cameras."""

    points: np.ndarray  # (N, H, W, 3) in the source's normalized frame
    mask: np.ndarray  # (N, H, W) bool
    colors: np.ndarray  # (N, H, W, 3) display sRGB

    @property
    def size(self) -> int:
        return len(self.mask)


def build_view_bank(mesh, count: int, size: int, seed: int) -> ViewBank:
    caster = RayCaster(mesh)
    cams = random_views(count, seed=seed, size=size)
    pts = np.zeros((count, size, size, 3), np.float32)
    mask = np.zeros((count, size, size), bool)
    cols = np.ones((count, size, size, 3), np.float32)
    for i, cam in enumerate(cams):
        g = gbuffer(caster, cam)
        pts[i] = g.points
        mask[i] = g.mask
        hit = g.mask
        cols[i][hit] = albedo(mesh, g.face[hit], g.bary[hit])
    if not mask.any():
        raise ValueError("no training view sees the source mesh")
    return ViewBank(pts, mask, cols)


@dataclass
class Variant:
    """One feature-bearing copy of the source: the source itself or a preprocessing augmentation."""

    vertices: np.ndarray
    faces: np.ndarray
    features: np.ndarray  # (V, dims) after PCA
    transform: np.ndarray  # source normalized frame -> this variant's frame
    caster: PlaneCaster = field(repr=False, default=None)


def load_variants(feature_paths, transform_paths, dims: int) -> tuple[list[Variant], PCA, dict]:
    """Read the feature files, fit the PCA on all of them, and reduce each."""
    files = [read_features(p) for p in feature_paths]
    widths = {f.features.shape[1] for f in files}
    if len(widths) != 1:
        raise ValueError(f"feature files disagree on width: {sorted(widths)} ({', '.join(map(str, feature_paths))})")
    backends = {f.attrs.get("backend") for f in files}
    if len(backends) != 1:
        raise ValueError(f"feature files come from different backends: {sorted(map(str, backends))}")
    pca = fit_pca([f.features for f in files], dims)
    transforms = [np.eye(4)] + [read_transform(p) for p in transform_paths]
    if len(transforms) != len(files):
        raise ValueError(f"{len(files)} feature files but {len(transforms)} transforms (the first file is the source)")
    variants = []
    for f, t in zip(files, transforms):
        v = Variant(f.vertices.astype(np.float64), f.faces.astype(np.int64), pca.apply(f.features).astype(np.float32), t)
        v.caster = PlaneCaster(v.vertices, v.faces)
        variants.append(v)
    return variants, pca, dict(files[0].attrs)


def random_similarity(rng: np.random.Generator, cfg: TrainConfig) -> np.ndarray:
    """Train-time augmentation: uniform scale, rotation up to ±deg per axis, translation up to ±t."""
    s = rng.uniform(*cfg.aug_scale)
    rot = rotation_matrix(rng.uniform(-cfg.aug_rotation_deg, cfg.aug_rotation_deg, size=3))
    out = rot @ np.diag([s, s, s, 1.0])
    out[:3, 3] = rng.uniform(-cfg.aug_translation, cfg.aug_translation, size=3)
    return out


def fit_in_bounds(transform: np.ndarray, vertices: np.ndarray, limit: float = 0.95 * BOUND) -> np.ndarray:
    """Shrink a transform about the origin so the moved mesh stays inside the triplane's extent."""
    reach = np.abs(apply_transform(vertices, transform)).max()
    if reach <= limit:
        return transform
    shrink = np.diag([limit / reach] * 3 + [1.0])
    return shrink @ transform


# ---------------------------------------------------------------------------------------------
# the loop


@dataclass
class StepResult:
    loss: float
    mse: float  # the colour head's MSE; the source-point head's mean point distance
    appearance: float


PRECISIONS = ("auto", "fp32", "bf16")


def network_dtype(precision: str, device: torch.device) -> torch.dtype | None:
    """The autocast dtype of the triplane network's convs, None for plain fp32.

    `auto` takes bf16 on a CPU with native bf16 (AVX512-BF16 / AMX, where oneDNN's bf16 convs run
    about twice as fast as fp32 ones) and fp32 elsewhere (GPUs included: not measured there yet).
    Weights, optimiser state, the MLP and the losses stay fp32.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"train.precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision == "fp32":
        return None
    if precision == "bf16":
        return torch.bfloat16
    if device.type == "cpu" and torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported():
        return torch.bfloat16
    return None


STAGES = ("sample", "triplane", "forward", "loss", "backward", "optimizer")


class Trainer:
    """Holds the data, the model and the optimiser; `step()` is one iteration.

    Set `profile` to a dict to have `step()` add the seconds of each of STAGES to it.
    """

    def __init__(self, source_mesh, variants: list[Variant], bank: ViewBank, model: TriTexNet, cfg: TrainConfig):
        self.mesh = source_mesh
        self.variants = variants
        self.bank = bank
        self.model = model
        self.cfg = cfg
        self.device = next(model.parameters()).device
        self.head = model.head
        self.dtype = network_dtype(cfg.precision, self.device)
        self.optimizer = torch.optim.Adam(param_groups(model, cfg.lr_network, cfg.lr_mlp))
        uses_app = self.head.trains_on_colours and cfg.appearance_weight > 0
        self.app_loss = make_appearance_loss(cfg.appearance_loss, cfg.appearance_weights or None, str(self.device)) if uses_app else None
        self.rng = np.random.default_rng(cfg.seed)
        self.step_index = 0
        self.history: list[tuple[int, float, float, float]] = []
        self.profile: dict[str, float] | None = None

    @contextlib.contextmanager
    def _stage(self, name: str):
        if self.profile is None:
            yield
            return
        start = time.perf_counter()
        yield
        self.profile[name] = self.profile.get(name, 0.0) + time.perf_counter() - start

    def feature_triplane(self, variant: Variant, extra: np.ndarray) -> torch.Tensor:
        planes = project(
            variant.vertices, variant.faces, variant.features, self.cfg.resolution, self.cfg.pe_frequencies,
            caster=variant.caster, transform=extra,
        )
        return torch.from_numpy(planes).to(self.device)

    def output_planes(self, feature_planes: torch.Tensor) -> torch.Tensor:
        """The network's output triplane (fp32), its convs in the trainer's precision."""
        if self.dtype is None:
            return self.model(feature_planes)
        with torch.autocast(self.device.type, dtype=self.dtype):
            return self.model(feature_planes).float()

    def step(self) -> StepResult:
        cfg = self.cfg
        rng = self.rng
        with self._stage("sample"):
            variant = self.variants[rng.integers(len(self.variants))]
            extra = random_similarity(rng, cfg) if cfg.augment else np.eye(4)
            extra = fit_in_bounds(extra, variant.vertices)
            to_step = extra @ variant.transform
            views = rng.choice(self.bank.size, size=min(cfg.views_per_step, self.bank.size), replace=False)
            mask_np = self.bank.mask[views]
            source_pts = self.bank.points[views][mask_np]
            pts = apply_transform(source_pts.astype(np.float64), to_step).astype(np.float32)

        self.model.train()
        with self._stage("triplane"):
            feature_planes = self.feature_triplane(variant, extra)
        with self._stage("forward"):
            planes = self.output_planes(feature_planes)
            out = self.model.query(planes, torch.from_numpy(pts).to(self.device))
        with self._stage("loss"):
            if self.head.trains_on_colours:
                mse, app = self.colour_losses(out, views, mask_np)
                loss = (mse if cfg.use_mse else 0.0) + cfg.appearance_weight * app
            else:
                mse = point_loss(out, torch.from_numpy(source_pts).to(self.device))
                app = torch.zeros((), device=self.device)
                loss = mse
        with self._stage("backward"):
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
        with self._stage("optimizer"):
            self.optimizer.step()
        self.step_index += 1
        result = StepResult(loss.item(), mse.item(), app.item())
        self.history.append((self.step_index, result.loss, result.mse, result.appearance))
        return result

    def colour_losses(self, colors: torch.Tensor, views, mask_np) -> tuple[torch.Tensor, torch.Tensor]:
        """MSE and L_app of the predicted colours at the hit pixels of `views` against the bank."""
        mask = torch.from_numpy(mask_np).to(self.device)
        gt = torch.from_numpy(self.bank.colors[views]).to(self.device)
        pred = torch.ones_like(gt)
        pred = pred.masked_scatter(mask[..., None].expand_as(pred), colors)
        pred_img, gt_img = pred.permute(0, 3, 1, 2), gt.permute(0, 3, 1, 2)
        mask_img = mask[:, None].float()
        mse = masked_mse(pred_img, gt_img, mask_img)
        app = self.app_loss(pred_img, gt_img, mask_img) if self.app_loss is not None else torch.zeros((), device=self.device)
        return mse, app

    # -- checkpoints ------------------------------------------------------------------------
    def state(self) -> dict:
        return {
            "step": self.step_index,
            "model_state": self.model.state_dict(),
            "optimizer_state": self.optimizer.state_dict(),
            "rng_numpy": self.rng.bit_generator.state,
            "rng_torch": torch.get_rng_state(),
            "history": list(self.history),
        }

    def load_state(self, state: dict) -> None:
        self.model.load_state_dict(state["model_state"])
        self.optimizer.load_state_dict(state["optimizer_state"])
        self.rng.bit_generator.state = state["rng_numpy"]
        torch.set_rng_state(state["rng_torch"])
        self.step_index = int(state["step"])
        self.history = [tuple(h) for h in state["history"]]


def build_model(model_section: dict, cfg: TrainConfig) -> ModelConfig:
    return ModelConfig(
        in_channels=2 * cfg.feature_dims + pe_channels(cfg.pe_frequencies),
        channels=int(model_section["channels"]),
        out_channels=int(model_section["out_channels"]),
        unet_channels=tuple(model_section["unet_channels"]),
        groups=int(model_section["groups"]),
        mlp_hidden=int(model_section["mlp_hidden"]),
        pe_frequencies=cfg.pe_frequencies,
        head=str(model_section.get("head", CPU.model.head)),  # model sections written before the head key
    )


def train(
    source_glb,
    feature_paths,
    transform_paths,
    out_path,
    cfg: TrainConfig,
    model_section: dict,
    normalization_json=None,
    preset: str = "cpu",
    log=sys.stderr,
    stop_after: int | None = None,
    threads: int | None = None,
) -> dict:
    """Train (or resume) one source's model and write the checkpoint plus its pictures.

    `stop_after` ends the run early after that many steps in this call, leaving a resumable
    checkpoint (used by tests of resumption). `threads` (the job's cores, from the CLI) lets a
    `ThreadTuner` switch between that many and 1 threads, whichever runs faster at the time; without
    it the thread count stays as it is (and a run is bitwise reproducible).
    """
    from tqdm import tqdm

    out_path = Path(out_path)
    partial = out_path.with_suffix(".partial.pt")
    from tritex.runtime.threads import ThreadTuner, settings as thread_settings

    torch.manual_seed(cfg.seed)
    device = pick_device(cfg.device)
    thread_info = thread_settings()
    print("threads: " + " ".join(f"{k}={v}" for k, v in thread_info.items()), file=log)
    setup: dict[str, float] = {}
    clock = time.perf_counter()

    def lap(name):
        nonlocal clock
        now = time.perf_counter()
        setup[name] = now - clock
        clock = now

    mesh = load_mesh(source_glb)
    if not mesh.has_appearance:
        raise MeshError(source_glb, "the source has no appearance to learn")
    lap("source mesh")
    variants, pca, feature_attrs = load_variants(feature_paths, transform_paths, cfg.feature_dims)
    normalization = None if normalization_json is None else read_transform(normalization_json).tolist()  # before training
    cfg.feature_dims = pca.dims
    lap("variants")
    bank = build_view_bank(mesh, cfg.view_bank, cfg.view_size, cfg.seed)
    lap("view bank")
    model_cfg = build_model(model_section, cfg)
    model = TriTexNet(model_cfg).to(device)
    trainer = Trainer(mesh, variants, bank, model, cfg)
    print(f"head {model_cfg.head}, network precision {'fp32' if trainer.dtype is None else str(trainer.dtype).split('.')[-1]}", file=log)

    settings = cfg.settings_hash()
    nn = nn_reference(mesh, variants[0])  # the same at every checkpoint: computed once
    lap("nn reference")
    if partial.exists():
        try:
            state = read_checkpoint(partial, map_location=device)
            if state.get("settings_hash") == settings:
                trainer.load_state(state)
                print(f"resuming from {partial} at step {trainer.step_index}", file=log)
            else:
                print(f"ignoring {partial}: it was made with other settings", file=log)
        except Exception as exc:  # a checkpoint from an older, broken or hostile run is not fatal
            reason = exc.problem if isinstance(exc, CheckpointError) else type(exc).__name__
            print(f"ignoring unreadable {partial} ({reason})", file=log)

    def payload(final: bool) -> dict:
        return {
            "format": CHECKPOINT_FORMAT,
            "version": __version__,
            "final": final,
            "settings_hash": settings,
            "preset": preset,
            "train_config": asdict(cfg),
            "model_config": model_cfg.to_dict(),
            "pca": pca.to_dict(),
            "features": feature_attrs,
            "normalization": normalization,
            "nn": nn,
            "threads": thread_info,
            "thread_choices": [list(c) for c in tuner.choices],
            "setup_seconds": dict(setup),
            **trainer.state(),
        }

    start = trainer.step_index
    t0 = time.time()
    bar = tqdm(total=cfg.steps, initial=start, file=log, mininterval=5.0, desc="train", dynamic_ncols=False, ncols=100)
    ran = 0
    tuner = ThreadTuner(threads if device.type == "cpu" else None)
    while trainer.step_index < cfg.steps:
        tuner.before(ran, trainer.step_index)
        started = time.perf_counter()
        r = trainer.step()
        tuner.after(ran, time.perf_counter() - started)
        ran += 1
        bar.update(1)
        bar.set_postfix(loss=f"{r.loss:.4f}", mse=f"{r.mse:.4f}", refresh=False)
        if trainer.step_index % cfg.checkpoint_every == 0 and trainer.step_index < cfg.steps:
            save_checkpoint(partial, payload(final=False))
        if stop_after is not None and ran >= stop_after:
            save_checkpoint(partial, payload(final=False))
            bar.close()
            return payload(final=False)
    bar.close()
    setup["steps"] = time.time() - t0
    print(f"trained {trainer.step_index - start} steps in {setup['steps']:.1f} s", file=log)
    if tuner.choices:
        print("thread count changes (step, threads): " + " ".join(f"{a}:{b}" for a, b in tuner.choices), file=log)
    clock = time.perf_counter()
    write_training_pictures(out_path, trainer)
    lap("pictures")
    ckpt = payload(final=True)
    ckpt.pop("optimizer_state")  # only a partial checkpoint needs it, to resume
    save_checkpoint(out_path, ckpt)
    lap("checkpoint")
    partial.unlink(missing_ok=True)
    print("seconds: " + ", ".join(f"{k} {v:.2f}" for k, v in setup.items()), file=log)
    return ckpt


def picture_paths(out_path) -> tuple[Path, Path]:
    out_path = Path(out_path)
    stem = out_path.with_suffix("")
    return Path(f"{stem}_loss.png"), Path(f"{stem}_views.png")


@torch.no_grad()
def predict_bank_views(trainer: Trainer, views) -> np.ndarray:
    """The model's colours on bank views, for the source itself without augmentation."""
    model = trainer.model
    model.eval()
    source = trainer.variants[0]
    planes = trainer.output_planes(trainer.feature_triplane(source, np.eye(4)))
    out = np.ones((len(views),) + trainer.bank.colors.shape[1:], np.float32)
    for i, v in enumerate(views):
        m = trainer.bank.mask[v]
        pts = torch.from_numpy(trainer.bank.points[v][m]).to(trainer.device)
        values = model.query(planes, pts).cpu().numpy()
        out[i][m] = trainer.head.colours(values, lambda points: source_colours(trainer.mesh, points))
    return out



def write_training_pictures(out_path, trainer: Trainer) -> None:
    """Loss curve and ground truth next to prediction on a few training views."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    loss_png, views_png = picture_paths(out_path)
    hist = np.asarray(trainer.history, np.float64).reshape(-1, 4)
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    if len(hist):
        ax.semilogy(hist[:, 0], hist[:, 1], lw=0.8, label="total")
        ax.semilogy(hist[:, 0], np.maximum(hist[:, 2], 1e-8), lw=0.8,
                    label=trainer.head.loss_label)
        if np.any(hist[:, 3] > 0):
            ax.semilogy(hist[:, 0], np.maximum(hist[:, 3], 1e-8), lw=0.8, label=f"L_app ({trainer.cfg.appearance_loss})")
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.legend()
    ax.set_title(Path(out_path).stem)
    fig.tight_layout()
    with atomic_path(loss_png) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)

    views = np.arange(min(4, trainer.bank.size))
    pred = predict_bank_views(trainer, views)
    rows = [np.concatenate([trainer.bank.colors[v], pred[i]], axis=1) for i, v in enumerate(views)]
    grid = (np.clip(np.concatenate(rows, axis=0), 0, 1) * 255).astype(np.uint8)
    from PIL import Image

    with atomic_path(views_png) as tmp:
        Image.fromarray(grid).save(tmp, format="png")
