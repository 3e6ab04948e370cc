"""Speed and peak memory of every stage on one ~23k-face target, and one target end to end.

Target: Spot (quadrupeds/spot_cow.glb, 5,856 faces) subdivided once (23,424 faces), warped so it
is not the source, geometry only, in Spot's original frame (so normalize has work to do).
Model: a cpu-preset model trained here on Spot for a few steps (its quality is irrelevant, only
its cost), or `--model PATH` (a checkpoint made with the geometric backend).

Stages (cpu preset, the geometric backend, each timed alone with its own peak RSS):
  normalize          load the raw GLB, clean, centre/scale, write GLB + JSON
  simplify           weld + fast-simplification to the preset's 10,000 faces
  features geometric extraction + HDF5 write (the preset's backend)
  features multiview extraction only (the other CPU backend; not part of the end-to-end chain)
  triplane           PCA + `project` at the model's resolution
  train step         median `Trainer.step` (cpu preset sizes: 4 views of 96^2, R 64; bank of 12 views)
  field              `network_field`: PCA + projection + one network pass
  query 100k         the colour field at 100,000 surface points
  bake 512 / 1024    `bake_texture` with the network field (xatlas atlas: the target has no UVs)
  export             `export_glb` of the 512^2 bake in the original frame
  end to end         `transfer_raw` (normalize + simplify + features + triplane + network + bake
                     + export) in this process, and `tritex transfer MODEL RAW OUT` as a command
                     (a fresh interpreter: imports included). The issue's target: <= 30 s on 2 cores.

Run: .venv/bin/python benchmarks/bench_stages.py [--quick] [--model PATH] [--threads 2]
Expected time: full about 1.5 minutes on a quiet 2-core machine (most of it the tiny model's
training: 20 steps plus the view bank and NN reference); --quick about 40 s.
Writes results/bench/stages.md and stages.csv.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import benchenv  # noqa: E402
import caches  # noqa: E402
import measurement  # noqa: E402
import mesh_sets  # noqa: E402
import reporting  # noqa: E402
from tritex.geometry.mesh_io import load_mesh, save_glb  # noqa: E402


def make_target(work: Path) -> Path:
    from tritex.eval.deform import smooth_warp, subdivide_sliding

    path = work / caches.cache_key({"mesh": "quadrupeds/spot_cow.glb", "amplitude": 0.03, "seed": 1}, ["tritex.eval.deform"]) / "target_raw.glb"
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.exists():
        spot = load_mesh(mesh_sets.mesh_file("quadrupeds/spot_cow.glb"))
        save_glb(smooth_warp(subdivide_sliding(spot), amplitude=0.03, seed=1).bare(), path)
    return path


def main(argv=None):
    p = benchenv.parser(__doc__, "stages")
    p.add_argument("--model", help="a trained checkpoint (geometric features) instead of the tiny one trained here")
    p.add_argument("--steps", type=int, help="train steps to time (default 20, quick 3)")
    a = p.parse_args(argv)
    benchenv.set_threads(a.threads)
    import numpy as np
    import trimesh

    from tritex.transfer.bake import export_glb, xatlas_uvs
    from tritex.config.loading import resolve
    from tritex.features import extract_features, feature_attrs
    from tritex.features.store import read_features, write_features
    from tritex.geometry.mesh_io import load_mesh
    from tritex.geometry.stages import normalize_file, simplify_file
    from tritex.model.train import TrainConfig, Trainer, build_model, build_view_bank, load_variants
    from tritex.features import settings_json as feature_settings_json
    from tritex.config.settings import Bake
    from tritex.transfer.bake import bake
    from tritex.transfer.network_field import feature_config_from_model, load_model, network_field
    from tritex.geometry.stages import read_frame
    from tritex.transfer.apply import transfer_raw
    from tritex.model.triplane import project
    from tritex.model.network import TriTexNet

    out = Path(a.out)
    work = out / "work" / "stages"
    work.mkdir(parents=True, exist_ok=True)
    steps = a.steps or (3 if a.quick else 20)
    preset = resolve({"preset": "cpu"})
    raw = make_target(work)
    model_path = Path(a.model) if a.model else caches.shared_tiny_model(out, a.quick)
    model = load_model(model_path, "cpu")
    fcfg = feature_config_from_model(model, "cpu")
    st = measurement.Stages()

    with st("normalize"):
        normalize_file(raw, work / "n.glb", work / "n.json")
    with st("simplify"):
        simplified = simplify_file(work / "n.glb", work / "s.glb", preset["simplify"]["faces"])
    with st("features geometric", backend=",".join(fcfg.backends)):
        feats = extract_features(simplified, fcfg)
        write_features(work / "f.h5", feats, simplified.vertices, simplified.faces,
                       feature_attrs(fcfg) | {"settings": feature_settings_json(fcfg)})
    mv = type(fcfg)(backends=["multiview"])
    with st("features multiview (not in e2e)"):
        extract_features(simplified, mv)
    features = read_features(work / "f.h5")
    with st("triplane", resolution=model.resolution):
        project(features.vertices, features.faces, model.pca.apply(features.features).astype(np.float32),
                model.resolution, model.pe_frequencies)

    # one train step with cpu preset sizes, on the tiny model's source
    cfg = TrainConfig.from_sections(preset)
    cfg.view_bank = 12
    source_dir = model_path.parent
    if (source_dir / "source.h5").exists():
        variants, _, _ = load_variants([source_dir / "source.h5"], [], cfg.feature_dims)
        src_mesh = load_mesh(source_dir / "source.glb")
        bank = build_view_bank(src_mesh, cfg.view_bank, cfg.view_size, 0)
        trainer = Trainer(src_mesh, variants, bank, TriTexNet(build_model(preset["model"], cfg)), cfg)
        median, times = measurement.median_time(trainer.step, steps)
        st.add("train step (median)", median, measurement.peak_rss_mb(), steps=steps, min_s=min(times), max_s=max(times))
        del trainer, bank

    mesh = load_mesh(work / "n.glb")
    with st("field (PCA + triplane + network pass)"):
        field = network_field(model, features)
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    points = trimesh.sample.sample_surface(tm, 100_000, seed=0)[0]
    with st("query 100k points"):
        field(points)
    with st("xatlas atlas (part of bake)"):
        xatlas_uvs(mesh, 512, 4)
    baked = {}
    for size in (512, 1024):
        with st(f"bake {size}^2", texels=size * size):
            baked[size] = bake(mesh, field, Bake(size=size))
    with st("GLB export (512^2)"):
        export_glb(baked[512], work / "out.glb", read_frame(work / "n.json"))

    settings = Bake(**preset["bake"])
    with st("END TO END in process (transfer_raw)"):
        transfer_raw(model, raw, work / "e2e.glb", "network", settings)
    cli = measurement.measure_command("tritex.cli", ["transfer", str(model_path), str(raw), str(work / "e2e_cli.glb"),
                                                "--threads", str(a.threads)], threads=a.threads)
    st.add("END TO END command (tritex transfer)", cli["seconds"], cli["peak_rss_mb"], inner_s=cli["inner_seconds"])

    chain = ["normalize", "simplify", "features geometric", "field (PCA + triplane + network pass)", "bake 512^2", "GLB export (512^2)"]
    chain_sum = sum(st.seconds(s) for s in chain)
    e2e = st.seconds("END TO END command (tritex transfer)")
    rows = [{"stage": r["stage"], "seconds": r["seconds"], "peak_rss_mb": r["peak_rss_mb"]} for r in st.rows]
    md = [
        f"## Speed per stage ({'quick' if a.quick else 'full'})\n",
        f"Target: Spot subdivided and warped, {len(mesh.faces)} faces / {len(mesh.vertices)} vertices "
        f"(simplified to {len(simplified.faces)} faces for features); model {model_path.name} "
        f"(R {model.resolution}, {model.pca.dims} PCA dims); {a.threads} threads; "
        f"load average {' '.join(f'{x:.1f}' for x in os.getloadavg())}.\n",
        reporting.Table("stages", rows, digits={"seconds": 2, "peak_rss_mb": 0}),
        f"Sum of the chain's stages ({', '.join(chain)}): {chain_sum:.1f} s. "
        f"End to end as a command: {e2e:.1f} s ({cli['inner_seconds']:.1f} s after interpreter start), "
        f"peak RSS {cli['peak_rss_mb']:.0f} MB; target <= 30 s: {'met' if e2e <= 30 else 'NOT met'}.\n",
    ]
    values = {"target": {"command_s": e2e, "in_process_s": cli["inner_seconds"]}}
    if any(r["stage"] == "train step (median)" for r in st.rows):
        values["train_step_median_s"] = st.seconds("train step (median)")
    reporting.write_report(out, "stages", md, {"": st.rows}, values=values, quick=a.quick)


if __name__ == "__main__":
    main()
