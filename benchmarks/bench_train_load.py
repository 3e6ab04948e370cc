"""Training steps on idle cores and beside one competing CPU-bound process, per thread setting.

Every measurement is a fresh process (the OpenMP wait policy is read when torch loads), set up
like `tritex train --threads N` sets itself up (`tritex.runtime.threads`): it builds a cpu-preset Trainer
on a demo source (the source's features only, a 12-view bank) and times `--steps` steps after 3
warm-up steps. "loaded" runs it while this script keeps one competing process busy: a pure-Python
loop, one core's worth of work, started just before and killed just after (and ending by itself
after --load-seconds in any case). Settings and load alternate (A, B, A, B ...) for --rounds
rounds, so a slow minute of a shared machine hits every setting alike.

Settings:
  spin, 2 threads      torch's defaults: libgomp spins at barriers (no wait-policy variables)
  passive, 2 threads   OMP_WAIT_POLICY=PASSIVE, GOMP_SPINCOUNT=0, KMP_BLOCKTIME=0 (tritex.runtime.threads)
  short spin, 2 threads  GOMP_SPINCOUNT=10000, KMP_BLOCKTIME=1: spin briefly, then sleep
  passive, 1 thread    passive with one thread
  tritex train         what `tritex train --threads 2` does: short spin and the ThreadTuner,
                       which every 100 steps runs 6 steps at 2 and 6 at 1 threads and keeps 2
                       unless 1 is clearly (15 %) faster (here every 30 steps, so that a
                       measurement sees it choose)
  (--threads sets the 2; --settings picks a subset)

The goal (issue 16): with one other CPU-bound process, a step at most 2.5x slower than on idle
cores. The table gives, per setting, the median step on idle cores, beside the load, and their
ratio, and each loaded median against the best idle median of all settings; the slowest single
step of each shows how steady a setting is (on a shared machine "idle" means without this script's
competing process only).

Run: .venv/bin/python benchmarks/bench_train_load.py [--quick] [--steps 20] [--rounds 2]
Expected time on a quiet 2-core machine: about 3 minutes (--quick: 1 round of 8 steps, about 1.5).
Writes results/bench/train_load.md and train_load.csv.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import benchenv  # noqa: E402
import mesh_sets  # noqa: E402
import reporting  # noqa: E402

BUSY = "import time\nend = time.time() + float(__import__('sys').argv[1])\nx = 0\nwhile time.time() < end:\n    x += 1\n"
SOURCE = "demo:fish/blub.glb"


def settings(threads: int) -> dict[str, tuple[int, dict, bool]]:
    """name -> (threads, wait-policy variables, thread tuner on)."""
    from tritex.runtime.threads import PASSIVE_WAIT, SHORT_SPIN

    return {f"spin, {threads} threads": (threads, {}, False),
            f"passive, {threads} threads": (threads, dict(PASSIVE_WAIT), False),
            f"short spin, {threads} threads": (threads, dict(SHORT_SPIN), False),
            "passive, 1 thread": (1, dict(PASSIVE_WAIT), False),
            f"tritex train: short spin + tuner ({threads} or 1)": (threads, dict(SHORT_SPIN), True)}


def prepare(work: Path, source: str = SOURCE) -> dict:
    """Normalized source and its features (cpu preset), made once in `work`."""
    from tritex.config.loading import resolve
    from tritex.features import FeatureConfig, extract_to_file
    from tritex.geometry.stages import normalize_file, simplify_file

    work.mkdir(parents=True, exist_ok=True)
    files = {"mesh": work / "source.glb", "frame": work / "source.json", "features": work / "source.h5"}
    if not files["features"].exists():
        resolved = resolve({"preset": "cpu"})
        normalize_file(mesh_sets.mesh_file(source), files["mesh"], files["frame"], require_appearance=True)
        simplified = simplify_file(files["mesh"], work / "simplified.glb", resolved["simplify"]["faces"])
        extract_to_file(simplified, FeatureConfig(backends=resolved["features"]["backend"]), files["features"], source)
    return {k: str(v) for k, v in files.items()}


def worker(spec: dict) -> None:
    """In the measuring process: a cpu-preset Trainer, warm-up, then the timed steps (JSON on stdout)."""
    from tritex.runtime.threads import ThreadTuner, apply_torch, settings as thread_settings

    apply_torch(spec["threads"])
    import torch

    from tritex.config.loading import resolve
    from tritex.geometry.mesh_io import load_mesh
    from tritex.model.network import TriTexNet
    from tritex.model.train import TrainConfig, Trainer, build_model, build_view_bank, load_variants

    resolved = resolve({"preset": "cpu", "model": {"head": spec.get("head", "colour")}})
    cfg = TrainConfig.from_sections(resolved)
    cfg.view_bank = 12
    if spec.get("precision"):
        cfg.precision = spec["precision"]
    mesh = load_mesh(spec["mesh"])
    variants, pca, _ = load_variants([spec["features"]], [], cfg.feature_dims)
    cfg.feature_dims = pca.dims
    bank = build_view_bank(mesh, cfg.view_bank, cfg.view_size, 0)
    torch.manual_seed(0)
    trainer = Trainer(mesh, variants, bank, TriTexNet(build_model(resolved["model"], cfg)), cfg)
    for _ in range(3):
        trainer.step()
    trainer.profile = {}
    times = []
    tuner = ThreadTuner(spec["threads"] if spec.get("tuner") else None, every=30)
    for ran in range(spec["steps"]):
        tuner.before(ran, ran)
        start = time.perf_counter()
        trainer.step()
        times.append(time.perf_counter() - start)
        tuner.after(ran, times[-1])
    print(json.dumps({"times": times, "profile": {k: v / spec["steps"] for k, v in trainer.profile.items()},
                      "threads": thread_settings()}))


def measure(spec: dict, wait: dict, loaded: bool, load_seconds: float) -> dict:
    from tritex.runtime.threads import WAIT_VARS, environment

    base = {k: v for k, v in os.environ.items() if k not in WAIT_VARS}
    env = benchenv.thread_env(spec["threads"], environment(spec["threads"], base, wait=wait))
    busy = subprocess.Popen([sys.executable, "-c", BUSY, str(load_seconds)]) if loaded else None
    try:
        time.sleep(0.2 if loaded else 0.0)
        proc = subprocess.run([sys.executable, __file__, "--worker", json.dumps(spec)], env=env, capture_output=True,
                              text=True, timeout=load_seconds + 60)
    finally:
        if busy is not None:
            busy.kill()
            busy.wait()
    if proc.returncode != 0:
        raise RuntimeError(f"worker failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv=None):
    p = benchenv.parser(__doc__, "train_load")
    p.add_argument("--steps", type=int, help="timed steps per measurement (default 30, quick 12)")
    p.add_argument("--rounds", type=int, help="alternating rounds (default 2, quick 1)")
    p.add_argument("--settings", nargs="+", help="only these settings (names as in the table)")
    p.add_argument("--precision", choices=["auto", "fp32", "bf16"], help="train.precision (default: the preset's)")
    p.add_argument("--load-seconds", type=float, default=240.0, help="the competing process ends by itself after this")
    p.add_argument("--worker", help=argparse_hidden())
    a = p.parse_args(argv)
    if a.worker:
        return worker(json.loads(a.worker))
    out = Path(a.out)
    files = prepare(out / "work" / "train_profile")
    steps = a.steps or (12 if a.quick else 30)
    rounds = a.rounds or (1 if a.quick else 2)
    chosen = {k: v for k, v in settings(a.threads).items() if not a.settings or k in a.settings}
    samples: dict[tuple[str, str], list[float]] = {}
    recorded = {}
    loads = []
    for r in range(rounds):
        for name, (threads, wait, tuned) in chosen.items():
            for load in ("idle", "loaded"):
                spec = {**files, "threads": threads, "steps": steps, "precision": a.precision, "tuner": tuned}
                loads.append(os.getloadavg()[0])
                result = measure(spec, wait, load == "loaded", a.load_seconds)
                samples.setdefault((name, load), []).extend(result["times"])
                recorded[name] = result["threads"]
                print(f"# round {r + 1} {name} {load}: median {statistics.median(result['times']):.3f} s/step "
                      f"(load average {loads[-1]:.2f})", file=sys.stderr, flush=True)
    best_idle = min(statistics.median(samples[n, "idle"]) for n in chosen)
    rows = []
    for name in chosen:
        idle, loaded = samples[name, "idle"], samples[name, "loaded"]
        mi, ml = statistics.median(idle), statistics.median(loaded)
        rows.append({"setting": name, "idle_s": mi, "idle_max_s": max(idle), "loaded_s": ml, "loaded_max_s": max(loaded),
                     "loaded/idle": ml / mi, "loaded/best idle": ml / best_idle,
                     "goal <= 2.5x": "met" if ml / best_idle <= 2.5 else "NOT met"})
    thread_rows = [{"setting": n, **t} for n, t in recorded.items()]
    md = [
        f"## Training step under load ({'quick' if a.quick else 'full'})\n",
        f"cpu preset step (R 64, 4 views of 96², source {SOURCE}), {steps} timed steps per measurement, "
        f"{rounds} alternating rounds; load: one busy pure-Python process. Load average (1 min) before the "
        f"measurements: {min(loads):.2f}-{max(loads):.2f} (this script's own load included).\n",
        reporting.Table("load", rows, digits={"idle_s": 3, "idle_max_s": 3, "loaded_s": 3, "loaded_max_s": 3, "loaded/idle": 2, "loaded/best idle": 2}),
        "What each measuring process ran with (`tritex.runtime.threads.settings()`):\n",
        reporting.Table("threads", thread_rows),
        "## Machine\n\n" + reporting.machine_markdown(),
    ]
    reporting.write_report(out, "train_load", md, {"": rows}, quick=a.quick)


def argparse_hidden():
    import argparse

    return argparse.SUPPRESS


if __name__ == "__main__":
    main()
