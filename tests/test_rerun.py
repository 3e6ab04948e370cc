"""Change detection covers the whole settings tree: editing any setting reruns exactly the rules that read it.

The table below is written by hand from what each stage does, not read off the workflow: for every
leaf of `tritex.config.settings.Settings` (and the seed) a new valid value and the rules whose jobs must
rerun because of it. The slow test runs a small workflow once, then changes one leaf at a time
and asks Snakemake, by dry run, which jobs would run and why. A job that reruns only because an
upstream job does ("input files updated by another job") is the DAG's doing and is not counted.
"""

import dataclasses
import re
import typing

import pytest
import yaml

from conftest import run_snakemake
from test_workflow import tiny_project, write_config
from tritex.config.settings import Settings

# Rules that rerun when a transfer's own settings change: the target's results and the scene's parts.
TRANSFERS = {"transfer", "transfer_compare", "scene_transfer"}
FEATURES = {"features", "features_augmented", "scene_features"}
EVALUATIONS = {"evaluate_pair", "evaluate_pair_compare"}

# dotted key -> (a new valid value, the rules that must rerun). The tiny project's config: the preset's
# fmap with the network beside it (transfer.compare: [network]), the geometric backend, a scene.
# An empty set is a setting that changes no output: it must rerun nothing.
RERUNS = {
    "seed": (3, {"augment", "train"} | FEATURES),
    "simplify.faces": (300, {"simplify", "scene_simplify"}),
    "augment.count": (2, {"augment", "features_augmented", "train"}),  # a new variant, and training reads it
    "augment.scale": ([0.6, 1.5], {"augment"}),
    "augment.rotation_deg": (10.0, {"augment"}),
    "augment.anisotropic": (True, {"augment"}),
    "features.backend": (["geometric", "multiview"], FEATURES),
    "features.weights": ({"dino": "/models/dinov2-small"}, set()),  # only dino and diff3f load weights
    "features.dims": (6, {"train", "triplane"}),
    "features.views": (8, set()),  # only the backends that render views read these
    "features.view_size": (128, set()),
    "triplane.resolution": (24, {"train", "triplane"}),
    "triplane.pe_frequencies": (2, {"train", "triplane"}),
    "model.channels": (8, {"train"}),
    "model.out_channels": (6, {"train"}),
    "model.unet_channels": ([8, 16], {"train"}),
    "model.groups": (2, {"train"}),
    "model.mlp_hidden": (16, {"train"}),
    "model.head": ("source_point", {"train", "transfer_compare"}),  # the source-point head has no palette step
    "train.steps": (21, {"train"}),
    "train.views_per_step": (3, {"train"}),
    "train.view_size": (40, {"train"}),
    "train.view_bank": (5, {"train"}),
    "train.lr_network": (2e-3, {"train"}),
    "train.lr_mlp": (2e-3, {"train"}),
    "train.appearance_loss": ("gradient", {"train"}),
    "train.appearance_weight": (0.5, {"train"}),
    "train.appearance_weights": ("/models/dino-vitb8", set()),  # read by the splice loss only
    "train.use_mse": (False, {"train"}),
    "train.augment": (False, {"train"}),
    "train.aug_scale": ([0.9, 1.1], {"train"}),
    "train.aug_rotation_deg": (5.0, {"train"}),
    "train.aug_translation": (0.05, {"train"}),
    "train.checkpoint_every": (7, set()),  # when partial checkpoints are written, not what is learnt
    "train.device": ("cpu", set()),  # where it trains
    "train.precision": ("fp32", {"train"}),
    "bake.size": (48, TRANSFERS),
    "bake.mode": ("vertex", TRANSFERS),
    "bake.gutter": (2, TRANSFERS),
    "bake.uv_mode": ("xatlas", TRANSFERS),
    "correspond.learned": ("dt4d", {"learned", "correspond", "scene_learned", "scene_transfer"}),  # new learned files, and
    # the maps that read them: the pairs' own, and those the scene's parts compute in their transfer
    "transfer.method": ("nn", {"transfer", "scene_transfer", "evaluate_pair", "gallery"}),  # the gallery's labels
    "transfer.compare": (["network", "nn"], {"transfer_compare", "compare_sheet", "evaluate_pair_compare", "evaluate",
                                             "gallery"}),
    "transfer.align": ("none", {"transfer_compare"}),  # fmap never aligns: only the network's transfer reads it
    "transfer.palette": ("none", {"transfer_compare"}),  # the network's only
    "evaluation.size": (48, EVALUATIONS),
    "evaluation.inception_weights": ("/models/inception.pth", EVALUATIONS),
    "evaluation.clip_weights": ("/models/clip", EVALUATIONS),
    "evaluation.ground_truth": ({"shark": "meshes/shark.glb"}, EVALUATIONS),
    "limits.max_faces": (500_000, set()),  # under on_exceed: refuse a cap can only refuse a file
    "limits.max_texture_size": (4096, set()),
    "limits.max_file_mb": (256, set()),
    "limits.on_exceed": ("simplify", {"normalize", "scene_normalize"}),
    "limits.max_texture_pixels": (4096 * 4096, set()),
    "limits.max_images": (64, set()),
    "limits.max_instanced_faces": (1_000_000, set()),
    "batch.targets": (7, set()),  # the tiny project is below min_targets: no chunks
    "batch.min_targets": (500, set()),
    "report.targets": (0, {"gallery"}),  # no target shown: the gallery's rows change
}

# Why a file would be made again for a reason of its own (`snakemake --summary`'s status column);
# a file whose only reason is an upstream job's shows "ok" there, "update pending" in its plan.
OWN_REASONS = {"missing", "rule implementation changed", "set of input files changed", "params changed"}


def tree_leaves() -> list[str]:
    """Every leaf of the settings tree: `section.key` for each field of each section, and the seed."""
    hints = typing.get_type_hints(Settings)
    return ["seed"] + [f"{s.name}.{f.name}" for s in dataclasses.fields(Settings) for f in dataclasses.fields(hints[s.name])]


def test_the_table_has_exactly_the_trees_leaves():
    leaves = tree_leaves()
    assert sorted(set(leaves) - set(RERUNS)) == [], "settings without an entry in RERUNS"
    assert sorted(set(RERUNS) - set(leaves)) == [], "RERUNS entries the settings tree does not have"


def changed(config: dict, key: str, value) -> dict:
    out = yaml.safe_load(yaml.safe_dump(config))
    if "." not in key:
        out[key] = value
        return out
    section, leaf = key.split(".")
    out.setdefault(section, {})[leaf] = value
    return out


def summary(proc) -> list[dict]:
    lines = [line.split("\t") for line in proc.stdout.splitlines() if "\t" in line]
    header = lines[0]
    assert header[:3] == ["output_file", "date", "rule"], proc.stdout[:500]
    return [dict(zip(header, row)) for row in lines[1:]]


def reruns(work) -> tuple[set[str], set[str], str]:
    """(rules with a file to make for a reason of its own, rules with a job the dry run plans, the reasons)."""
    rows = summary(run_snakemake(work, "--summary", "--cores", "2", "all", "triplanes"))
    own = {r["rule"] for r in rows if r["status"] in OWN_REASONS}
    dry = run_snakemake(work, "-n", "--cores", "2", "all", "triplanes")
    planned = set(re.findall(r"^(?:local)?(?:rule|checkpoint) (\w+):$", dry.stdout + dry.stderr, re.M)) - {"all", "triplanes"}
    why = "\n".join(f"{r['rule']}: {r['output_file']}: {r['status']}" for r in rows if r["status"] != "ok")
    return own, planned, why


@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    """A tiny project that has run to the end, its triplanes too."""
    work = tmp_path_factory.mktemp("rerun")
    config = tiny_project(work)
    run_snakemake(work, "--cores", "2", "all", "triplanes")
    proc = run_snakemake(work, "-n", "--cores", "2", "all", "triplanes")
    assert "Nothing to be done" in proc.stdout + proc.stderr
    return work, config


@pytest.mark.slow
@pytest.mark.parametrize("key", sorted(RERUNS))
def test_every_setting_reruns_exactly_the_rules_that_read_it(ran, key):
    work, config = ran
    value, rules = RERUNS[key]
    write_config(work, changed(config, key, value))
    try:
        own, planned, why = reruns(work)
    finally:
        write_config(work, config)
    assert own == rules, why
    assert own <= planned  # what reruns for a reason of its own is planned; the rest of the plan is downstream of it
    if not rules:
        assert not planned, why
