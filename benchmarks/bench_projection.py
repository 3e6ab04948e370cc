"""Triplane projection speed (rebuilt every training step) and the CPU model's step time.

Run: .venv/bin/python benchmarks/bench_projection.py [--repeats 7] [--threads 2]
Prints markdown tables. Columns of the projection table:
  static     project() of the untransformed mesh with a reused PlaneCaster
  transform  project(..., transform=T) with the same caster: the per-step training path
  rebuild    transform the vertices and project them with a fresh BVH (what the transform path avoids)
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

import measurement  # noqa: E402  (benchmarks/measurement.py, beside this script; puts the repository on sys.path)
import reporting  # noqa: E402
from tritex.model import triplane as tp
from tritex.geometry.mesh_io import load_mesh
from tritex.config.settings import CPU
from tritex.model.network import ModelConfig, TriTexNet, param_groups

MESHES = Path(__file__).resolve().parents[1] / "resources" / "meshes"
FEATURE_DIMS = 16


def normalized(path, subdivisions=0):
    import trimesh

    mesh = load_mesh(path)
    v, f = mesh.vertices, mesh.faces
    for _ in range(subdivisions):
        v, f = trimesh.remesh.subdivide(v, f)
    lo, hi = v.min(axis=0), v.max(axis=0)
    return (v - (lo + hi) / 2) / (hi - lo).max(), np.asarray(f, np.int64)


def random_transform(rng):
    """Train-time augmentation: scale 0.5-1.7, up to 15 degrees about each axis, shift 0.1."""
    from scipy.spatial.transform import Rotation

    t = np.eye(4)
    t[:3, :3] = rng.uniform(0.5, 1.7) * Rotation.from_euler("xyz", rng.uniform(-15, 15, 3), degrees=True).as_matrix()
    t[:3, 3] = rng.uniform(-0.1, 0.1, 3)
    return t


def median_time(fn, repeats):
    """Median seconds of `repeats` calls after one warm-up call."""
    return measurement.median_time(fn, repeats)[0]


def bench_projection(repeats) -> list:
    cases = [
        ("blub", MESHES / "fish/blub.glb", 0),
        ("spot x4", MESHES / "quadrupeds/spot_cow.glb", 1),
        ("blub x4", MESHES / "fish/blub.glb", 1),
        ("spot x16", MESHES / "quadrupeds/spot_cow.glb", 2),
    ]
    rows = []
    for name, path, subdivisions in cases:
        v, f = normalized(path, subdivisions)
        feats = np.random.default_rng(0).random((len(v), FEATURE_DIMS)).astype(np.float32)
        start = time.perf_counter()
        caster = tp.PlaneCaster(v, f)
        caster.first_faces(np.zeros((1, 3)), np.ones((1, 3)))  # embree builds its BVH lazily
        build = time.perf_counter() - start
        for R in (64, 128, 256):
            rng = np.random.default_rng(1)
            transforms = [random_transform(rng) for _ in range(repeats + 1)]
            it = iter(transforms * 2)

            def rebuild():
                t = next(it)
                tp.project(v @ t[:3, :3].T + t[:3, 3], f, feats, R)

            static = median_time(lambda: tp.project(v, f, feats, R, caster=caster), repeats)
            moved = median_time(lambda: tp.project(v, f, feats, R, caster=caster, transform=next(it)), repeats)
            fresh = median_time(rebuild, repeats)
            rows.append((name, len(f), R, build, static, moved, fresh))
    labels = ("BVH build ms", "static ms", "transform ms", "rebuild ms")
    table = [{"mesh": name, "faces": faces, "R": R, **{k: f"{t * 1e3:.1f}" for k, t in zip(labels, times)}}
             for name, faces, R, *times in rows]
    return [f"### project(), D = {FEATURE_DIMS} (out channels {2 * FEATURE_DIMS + 16}), median of {repeats}\n",
            reporting.Table("projection", table, right=["faces", "R", *labels])]


def bench_model(repeats, points=20000) -> list:
    torch.manual_seed(0)
    cfg = ModelConfig.from_section(CPU.model, 2 * FEATURE_DIMS + 16)
    net = TriTexNet(cfg)
    opt = torch.optim.Adam(param_groups(net))
    x = torch.randn(3, cfg.in_channels, 64, 64)
    pts = torch.rand(points, 3) - 0.5
    target = torch.rand(points, 3)

    def forward_backward():
        planes = net(x)
        loss = torch.nn.functional.mse_loss(net.query(planes, pts), target)
        opt.zero_grad()
        loss.backward()

    def step():
        forward_backward()
        opt.step()

    def forward():
        with torch.no_grad():
            net(x)

    fwd = median_time(forward, repeats)
    fb = median_time(forward_backward, repeats)
    full = median_time(step, repeats)
    n_params = sum(p.numel() for p in net.parameters())
    row = {"forward (no grad) ms": f"{fwd * 1e3:.0f}", "fwd+bwd ms": f"{fb * 1e3:.0f}", "fwd+bwd+Adam ms": f"{full * 1e3:.0f}"}
    return [f"### the cpu preset's network, R = 64, Cin = {cfg.in_channels}, {n_params} parameters, "
            f"{torch.get_num_threads()} threads, {points} query points, median of {repeats}\n",
            reporting.Table("model_step", [row], right=list(row))]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    reporting.print_report("projection", [*bench_projection(args.repeats), *bench_model(args.repeats)])


if __name__ == "__main__":
    main()
