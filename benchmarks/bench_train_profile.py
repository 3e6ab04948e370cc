"""Where a training step's time goes, before and after issue 16, and the whole `tritex train` command.

Part 1, per stage of `Trainer.step` (its `profile`): sample (variant, similarity, views, moving the
bank's points), triplane (`project` of the transformed variant), forward (network + queries), loss
(MSE + L_app), backward, optimizer. Two set-ups alternate in this process (A, B, A, B ... for
--rounds rounds, --steps steps each), on a cpu-preset Trainer of a demo source (its features only,
a 12-view bank):
  before   the code before issue 16: fp32, one conv per plane then a stack (the former
           `PlaneConv`/`TriplaneConv.forward`, kept here as reference code)
  after    the package as it is: grouped per-plane convs, the preset's `train.precision`
           (auto: bf16 on CPUs with native bf16, else fp32)
Both run in this process with the wait policy `tritex train` now sets (a short spin) and a fixed
thread count, so the table shows what the code changes cut; what the wait policy and the thread
tuner do is bench_train_load.py's subject.
(--head source_point profiles the source-point head instead.)

Part 2 (`--command`): the whole `tritex train` command on the demo source with the cpu preset and
its preprocessing variants (5, --quick 1), in a fresh process: wall time, the command's own
"seconds:" breakdown (source mesh, variants, view bank, nn reference, steps, pictures, checkpoint;
the rest of the wall time is interpreter start and imports), peak RSS, and the wall time as a multiple
of the run's calibration (benchmarks/calibrate.py, measured at the start, so it carries to other
machines). --rev REV runs the same command from a `git archive` of REV too (e.g. --rev main for
before/after; one after the other, so run it on a quiet machine), each revision with its own thread
set-up (main: libgomp's default spin, no thread tuner).
The goal (issue 16): <= 5 minutes for the cpu preset on a <= 20k-face source on 2 idle cores.

Run: .venv/bin/python benchmarks/bench_train_profile.py [--quick] [--steps 20] [--rounds 3]
         [--command [--rev main] [--train-steps N]] [--head source_point]
Expected time on a quiet 2-core machine: part 1 about 1 minute (--quick 20 s); --command about 4-5
minutes per run of 1500 steps (--quick: 50 steps, about 1 minute), twice with --rev.
Writes results/bench/train_profile.md and train_profile.csv (+ train_profile_command.csv).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tritex.runtime.threads import configure  # noqa: E402

configure(None)  # OpenMP's wait policy as `tritex train` sets it, before torch loads

import benchenv  # noqa: E402
import reporting  # noqa: E402
from bench_train_load import SOURCE, prepare  # noqa: E402


def before_forwards():
    """The per-plane conv forwards as they were before issue 16 (reference code for `before`)."""
    import torch

    from tritex.model.network import axis_context

    def plane(self, x):
        return torch.stack([conv(x[:, k]) for k, conv in enumerate(self.convs)], dim=1)

    def tri(self, x):
        context = axis_context(x)
        return torch.stack([conv(torch.cat([x[:, k], context[k]], dim=1)) for k, conv in enumerate(self.convs)], dim=1)

    return plane, tri


@contextlib.contextmanager
def setup(name: str):
    """The code of `before` or `after` for the block."""
    from tritex.model.network import PlaneConv, TriplaneConv

    now = PlaneConv.forward, TriplaneConv.forward
    if name == "before":
        PlaneConv.forward, TriplaneConv.forward = before_forwards()
    try:
        yield
    finally:
        PlaneConv.forward, TriplaneConv.forward = now


def make_trainer(files: dict, head: str, precision: str):
    import torch

    from tritex.config.loading import resolve
    from tritex.geometry.mesh_io import load_mesh
    from tritex.model.network import TriTexNet
    from tritex.model.train import TrainConfig, Trainer, build_model, build_view_bank, load_variants

    resolved = resolve({"preset": "cpu", "model": {"head": head}})
    cfg = TrainConfig.from_sections(resolved)
    cfg.view_bank, cfg.precision = 12, precision
    mesh = load_mesh(files["mesh"])
    variants, pca, _ = load_variants([files["features"]], [], cfg.feature_dims)
    cfg.feature_dims = pca.dims
    torch.manual_seed(0)
    return Trainer(mesh, variants, build_view_bank(mesh, cfg.view_bank, cfg.view_size, 0),
                   TriTexNet(build_model(resolved["model"], cfg)), cfg)


def profile_steps(files: dict, head: str, steps: int, rounds: int) -> tuple[list[dict], dict]:
    from tritex.config.loading import resolve
    from tritex.model.train import STAGES

    preset_precision = resolve({"preset": "cpu"})["train"]["precision"]
    trainers = {"before": make_trainer(files, head, "fp32"), "after": make_trainer(files, head, preset_precision)}
    totals = {name: {s: 0.0 for s in STAGES} | {"step": 0.0} for name in trainers}
    loads = []
    for r in range(rounds):
        for name, trainer in trainers.items():
            with setup(name):
                trainer.step()  # warm-up (first round: allocators, oneDNN kernels)
                trainer.profile = {}
                loads.append(os.getloadavg()[0])
                start = time.perf_counter()
                for _ in range(steps):
                    trainer.step()
                totals[name]["step"] += time.perf_counter() - start
                for s, v in trainer.profile.items():
                    totals[name][s] += v
                trainer.profile = None
            print(f"# round {r + 1} {name}: {totals[name]['step'] / ((r + 1) * steps):.3f} s/step", file=sys.stderr, flush=True)
    n = steps * rounds
    rows = []
    for stage in (*STAGES, "step"):
        b, a = totals["before"][stage] / n, totals["after"][stage] / n
        rows.append({"stage": stage if stage != "step" else "whole step", "before_ms": 1e3 * b, "after_ms": 1e3 * a,
                     "after/before": a / b if b else float("nan")})
    dtype = trainers["after"].dtype
    return rows, {"loads": loads, "precision": "fp32" if dtype is None else str(dtype).split(".")[-1]}


def make_variants(work: Path, files: dict, count: int) -> tuple[list[str], list[str]]:
    """The preset's preprocessing variants of the source (augment + features), made once."""
    from tritex.config.loading import resolve
    from tritex.features import FeatureConfig, extract_to_file
    from tritex.config.settings import Augment
    from tritex.geometry.stages import augment_file

    resolved = resolve({"preset": "cpu"})
    acfg = resolved["augment"]
    cfg = Augment(count, tuple(acfg["scale"]), acfg["rotation_deg"], acfg["anisotropic"])
    fcfg = FeatureConfig(backends=resolved["features"]["backend"])
    features, transforms = [files["features"]], []
    for k in range(count):
        h5, js = work / f"variant{k}.h5", work / f"variant{k}.json"
        if not h5.exists():  # the workflow augments the simplified source, so no second simplification
            mesh = augment_file(work / "simplified.glb", work / f"variant{k}.glb", js, k, cfg)
            extract_to_file(mesh, fcfg, h5, f"variant {k}")
        features.append(str(h5))
        transforms.append(str(js))
    return features, transforms


def export_rev(rev: str, work: Path) -> Path:
    """A `git archive` of REV under work/rev-<sha> (made once), to run its `tritex` from."""
    sha = subprocess.run(["git", "-C", str(benchenv.REPO), "rev-parse", "--short", rev], capture_output=True, text=True,
                         check=True).stdout.strip()
    folder = work / f"rev-{sha}"
    if not (folder / "tritex").is_dir():
        folder.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "-C", str(benchenv.REPO), "archive", sha, "tritex", "workflow/schemas"],
                                 capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(folder)], input=archive, check=True)
    return folder


def run_command(code: Path, files: dict, features, transforms, out: Path, steps: int | None, threads: int, head: str) -> dict:
    """`python -m tritex train ...` with PYTHONPATH=code: wall seconds, its "seconds:" line, peak RSS."""
    argv = [sys.executable, "-m", "tritex", "train", files["mesh"], str(out), "--features", *features,
            "--transforms", *transforms, "--normalization", files["frame"], "--threads", str(threads)]
    if steps:
        argv += ["--steps", str(steps)]
    if head != "colour":
        argv += ["--settings", json.dumps({"model": {"head": head}})]
    from tritex.runtime.threads import WAIT_VARS

    # not this process's wait policy: each revision's command sets up its own threads, as a user runs it
    env = {k: v for k, v in benchenv.thread_env(threads).items() if k not in WAIT_VARS} | {"PYTHONPATH": str(code)}
    out.with_suffix(".partial.pt").unlink(missing_ok=True)
    start = time.perf_counter()
    # cwd=code: `python -m` puts the working directory first on sys.path, so it must be that revision's
    proc = subprocess.run(["/usr/bin/time", "-f", "MAXRSS %M", *argv], env=env, capture_output=True, text=True, cwd=str(code))
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise RuntimeError(f"tritex train failed ({code}):\n{proc.stderr[-3000:]}")
    row = {"wall_s": wall, "peak_rss_mb": float(re.findall(r"MAXRSS (\d+)", proc.stderr)[-1]) / 1024}
    parts = re.findall(r"^seconds: (.+)$", proc.stderr, re.M)
    inner = 0.0
    for item in (parts[-1].split(", ") if parts else []):
        name, value = item.rsplit(" ", 1)
        row[f"{name}_s"] = float(value)
        inner += float(value)
    steps_line = re.findall(r"trained (\d+) steps in ([\d.]+) s", proc.stderr)
    if not parts and steps_line:
        row["steps_s"] = float(steps_line[-1][1])
        inner = row["steps_s"]
    row["startup, imports and other_s"] = wall - inner if parts else float("nan")
    return row


def main(argv=None):
    p = benchenv.parser(__doc__, "train_profile")
    p.add_argument("--steps", type=int, help="profiled steps per round and set-up (default 20, quick 5)")
    p.add_argument("--rounds", type=int, help="alternating rounds (default 3, quick 1)")
    p.add_argument("--head", default="colour", choices=["colour", "source_point"])
    p.add_argument("--command", action="store_true", help="also time the whole `tritex train` command")
    p.add_argument("--rev", help="with --command: also run the command of this git revision (e.g. main)")
    p.add_argument("--train-steps", type=int, help="with --command: --steps of the command (default the preset's; quick 50)")
    p.add_argument("--variants", type=int, help="with --command: preprocessing variants (default the preset's 5; quick 1)")
    a = p.parse_args(argv)
    reporting.calibration()  # first, on the machine as the run finds it; the results file and "× calibration" use it
    benchenv.set_threads(a.threads)
    from tritex.config.loading import resolve
    from tritex.runtime.threads import settings as thread_settings

    out = Path(a.out)
    work = out / "work" / "train_profile"
    files = prepare(work)
    steps, rounds = a.steps or (5 if a.quick else 20), a.rounds or (1 if a.quick else 3)
    rows, info = profile_steps(files, a.head, steps, rounds)
    md = [
        f"## Training step per stage ({'quick' if a.quick else 'full'}, {a.head} head)\n",
        f"cpu preset (R 64, C 32, 4 views of 96²), source {SOURCE}; {steps} steps x {rounds} rounds per set-up, "
        f"alternating; `after` runs the network in {info['precision']}. {a.threads} threads "
        f"({thread_settings()}); load average (1 min) during the rounds "
        f"{min(info['loads']):.2f}-{max(info['loads']):.2f}.\n",
        reporting.Table("stages", rows, digits={"before_ms": 1, "after_ms": 1, "after/before": 2}),
    ]
    csv = {"": rows}
    if a.command:
        count = a.variants if a.variants is not None else (1 if a.quick else resolve({"preset": "cpu"})["augment"]["count"])
        features, transforms = make_variants(work, files, count)
        train_steps = a.train_steps or (50 if a.quick else None)
        codes = {"now": benchenv.REPO}
        if a.rev:
            codes[a.rev] = export_rev(a.rev, work)
        cmd_rows = []
        for name, code in codes.items():
            load = os.getloadavg()[0]
            row = run_command(code, files, features, transforms, work / f"model_{re.sub(r'[^A-Za-z0-9]', '_', name)}.pt",
                              train_steps, a.threads, a.head)
            cmd_rows.append({"code": name, "load_avg": load, "wall_s": row["wall_s"],
                             "× calibration": reporting.times_calibration(row["wall_s"]), **row})
            print(f"# command {name}: {row['wall_s']:.1f} s", file=sys.stderr, flush=True)
        steps_label = train_steps or resolve({"preset": "cpu"})["train"]["steps"]
        md += [
            f"## The whole `tritex train` command ({steps_label} steps, {count} preprocessing variants, {a.threads} threads)\n",
            reporting.Table("command", cmd_rows, digits={k: 1 for k in cmd_rows[0] if k.endswith("_s")}
                           | {"load_avg": 2, "peak_rss_mb": 0, "× calibration": 0}),
            f"Goal: <= 300 s on 2 idle cores for {steps_label} steps: "
            + ", ".join(f"{r['code']} {'met' if r['wall_s'] <= 300 else 'NOT met'}" for r in cmd_rows) + ".\n",
        ]
        csv["command"] = cmd_rows
    md.append("## Machine\n\n" + reporting.machine_markdown())
    reporting.write_report(out, "train_profile", md, csv, quick=a.quick)


if __name__ == "__main__":
    main()
