"""Time and memory of one training step at a preset's sizes (cpu or paper), on the CPU or a GPU.

A step is what `tritex.model.train.Trainer.step` does to the network: the feature triplane through the
residual blocks and the triplane-aware UNet, colour queries at every hit pixel of the step's views,
MSE, backward and Adam. The triplane and the query points are synthetic at the preset's shapes (the
projection and the view bank are measured by bench_projection.py / bench_stages.py), so the figure is
the network's own cost and peak memory: on CUDA `torch.cuda.max_memory_allocated`, on the CPU the
process's peak RSS.

    .venv/bin/python benchmarks/bench_train_step.py --preset paper [--device cuda] [--steps 5]

Use it for the check that the paper preset fits one 80 GB GPU, with a few hundred steps there.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from tritex.config.loading import resolve  # noqa: E402
from tritex.model.losses import make_appearance_loss, masked_mse  # noqa: E402
from tritex.model.network import TriTexNet, param_groups  # noqa: E402
from tritex.model.train import TrainConfig, build_model  # noqa: E402
import reporting  # noqa: E402  (benchmarks/reporting.py, beside this script)

HIT_FRACTION = 0.35  # share of a view's pixels that hit a normalized mesh, measured on the demo meshes


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="cpu", choices=["cpu", "paper"])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--appearance", action="store_true",
                        help="include the preset's L_app (ssim in place of splice, which needs weights)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    resolved = resolve({"preset": args.preset})
    cfg = TrainConfig.from_sections(resolved)
    model_cfg = build_model(resolved["model"], cfg)
    device = torch.device(args.device)
    net = TriTexNet(model_cfg).to(device)
    opt = torch.optim.Adam(param_groups(net, cfg.lr_network, cfg.lr_mlp))
    R, views, size = cfg.resolution, cfg.views_per_step, cfg.view_size
    n_points = int(views * size * size * HIT_FRACTION)
    app_name = "ssim" if cfg.appearance_loss == "splice" else cfg.appearance_loss
    app = make_appearance_loss(app_name) if args.appearance else None
    g = torch.Generator().manual_seed(0)
    planes_in = torch.randn(3, model_cfg.in_channels, R, R, generator=g).to(device)
    points = (torch.rand(n_points, 3, generator=g) - 0.5).to(device)
    target = torch.rand(n_points, 3, generator=g).to(device)
    times = []
    for i in range(args.steps + 1):
        if device.type == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        colors = net.query(net(planes_in), points)
        loss = ((colors - target) ** 2).mean()
        if app is not None:
            side = int((n_points / views) ** 0.5)
            img = colors[: views * side * side].reshape(views, side, side, 3).permute(0, 3, 1, 2)
            ref = target[: views * side * side].reshape(views, side, side, 3).permute(0, 3, 1, 2)
            mask = torch.ones(views, 1, side, side, device=device)
            loss = masked_mse(img, ref, mask) + app(img, ref, mask)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if device.type == "cuda":
            torch.cuda.synchronize()
        if i:  # the first step warms up allocators and kernels
            times.append(time.perf_counter() - t0)
    if device.type == "cuda":
        peak = torch.cuda.max_memory_allocated() / 2**30
        where = f"GPU {torch.cuda.get_device_name()}"
    else:
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
        where = f"CPU, {args.threads} threads"
    params = sum(p.numel() for p in net.parameters())
    times.sort()
    row = {"preset": args.preset, "device": where, "R": f"{R}", "C": f"{model_cfg.channels}", "in channels": f"{model_cfg.in_channels}",
           "points/step": f"{n_points}", "params": f"{params / 1e6:.2f} M", "s/step (median)": f"{times[len(times) // 2]:.3f}",
           "peak memory GiB": f"{peak:.2f}"}
    reporting.print_report("train_step", [reporting.Table("step", [row])])


if __name__ == "__main__":
    main()
