"""Feature extraction time and peak memory per backend against vertex count.

Run: .venv/bin/python benchmarks/bench_features.py [--sizes 5000 20000 80000] [--threads 1]
     [--backends geometric multiview dino]
Meshes: fish/blub (7.3k vertices, welded) subdivided and simplified with fast_simplification
to about the requested vertex count. Each (backend, size) runs in its own subprocess, so the
peak resident memory (VmHWM) is that case's alone; "extra" is the peak minus the resident
size after imports and mesh loading, i.e. what the extraction itself added. `dino` uses a tiny
random DINOv2 (hidden 32, 2 layers) built here: it measures the rendering/unprojection
machinery, not a real ViT. Settings are the FeatureConfig defaults (64 eigenpairs, 16 views at
224 px). Prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
BLUB = REPO.parent / "shared" / "data" / "meshes" / "fish" / "blub.glb"


def make_mesh(n_vertices: int, path: Path) -> int:
    """Blub remeshed to about `n_vertices` vertices, saved as npz; returns the vertex count."""
    import fast_simplification
    import trimesh

    from tritex.features.geometric import weld
    from tritex.geometry.mesh_io import load_mesh

    mesh = load_mesh(BLUB)
    v, f, _ = weld(mesh.vertices, mesh.faces)
    while len(v) < n_vertices:
        v, f = trimesh.remesh.subdivide(v, f)
    if len(v) > 1.05 * n_vertices:
        v, f = fast_simplification.simplify(v, f, target_reduction=1 - n_vertices / len(v))
    lo, hi = v.min(0), v.max(0)
    v = (v - (lo + hi) / 2) / (hi - lo).max()
    np.savez(path, vertices=v, faces=f)
    return len(v)


def _status_mb(field: str) -> float:
    """A memory figure of this process from /proc/self/status (VmHWM: peak, VmRSS: now), in MB.

    VmHWM belongs to the process image, unlike ru_maxrss, which survives exec and so would
    report the parent's peak."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"{field} not in /proc/self/status")


def run_case(backend: str, mesh_path: str, weights: str, threads: int) -> dict:
    """Child process: time one extraction and read its own peak memory."""
    import time

    if backend in ("dino", "diff3f"):
        import torch

        torch.set_num_threads(threads)
    from tritex.features import FeatureConfig, extract_features
    from tritex.geometry.mesh import Mesh

    data = np.load(mesh_path)
    mesh = Mesh(data["vertices"], data["faces"])
    cfg = FeatureConfig(backends=[backend], weights={"dino": weights} if weights else {})
    base = _status_mb("VmHWM")
    t = time.perf_counter()
    feats = extract_features(mesh, cfg)
    seconds = time.perf_counter() - t
    peak = _status_mb("VmHWM")
    return {"seconds": seconds, "peak_mb": peak, "extra_mb": peak - base, "dims": feats.shape[1]}


def tiny_dino(path: Path) -> str:
    import torch
    from transformers import Dinov2Config, Dinov2Model

    torch.manual_seed(0)
    config = Dinov2Config(hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=64,
                          patch_size=14, image_size=56)
    Dinov2Model(config).save_pretrained(path)
    return str(path)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[5000, 20000, 80000])
    ap.add_argument("--backends", nargs="+", default=["geometric", "multiview", "dino"])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--case", nargs=3, metavar=("BACKEND", "MESH", "WEIGHTS"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.case:
        backend, mesh_path, weights = a.case
        print(json.dumps(run_case(backend, mesh_path, weights if weights != "-" else "", a.threads)))
        return
    import reporting  # benchmarks/reporting.py, beside this script (not in a case's own process, whose peak it measures)

    env = dict(os.environ, OMP_NUM_THREADS=str(a.threads), OPENBLAS_NUM_THREADS=str(a.threads),
               MKL_NUM_THREADS=str(a.threads), PYOPENGL_PLATFORM=os.environ.get("PYOPENGL_PLATFORM", "osmesa"))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        weights = tiny_dino(tmp / "dino") if "dino" in a.backends else "-"
        meshes = {}
        for n in a.sizes:
            path = tmp / f"mesh_{n}.npz"
            meshes[n] = (str(path), make_mesh(n, path))
        for backend in a.backends:
            for n in a.sizes:
                path, verts = meshes[n]
                cmd = [sys.executable, __file__, "--threads", str(a.threads), "--case", backend, path,
                       weights if backend == "dino" else "-"]
                proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
                if proc.returncode != 0:
                    raise SystemExit(f"{backend} at {verts} vertices failed:\n{proc.stderr[-3000:]}")
                result = json.loads(proc.stdout.strip().splitlines()[-1])
                rows.append((backend, verts, result))
                print(f"# {backend} {verts}: {result['seconds']:.2f} s", file=sys.stderr, flush=True)

    table = [{"backend": "dino (tiny random ViT)" if backend == "dino" else backend, "vertices": verts, "D": r["dims"],
              "time (s)": f"{r['seconds']:.2f}", "peak RSS (MB)": f"{r['peak_mb']:.0f}", "extra over baseline (MB)": f"{r['extra_mb']:.0f}"}
             for backend, verts, r in rows]
    columns = list(table[0])
    reporting.print_report("features", [
        f"\nFeature extraction, {a.threads} thread(s), {os.cpu_count()} CPU cores visible, FeatureConfig defaults\n",
        reporting.Table("features", table, columns, right=columns[1:]),
    ])


if __name__ == "__main__":
    main()
