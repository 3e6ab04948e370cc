# tritex: texture transfer from one textured mesh to every mesh of its category (TriTex, CVPR 2025).
# Run: snakemake --cores 2          (profiles/default is picked up automatically)
import os
from pathlib import Path

from snakemake.utils import min_version

min_version("9.0")


# config.yaml of the working directory; `--configfile` adds to it or, with no config.yaml, stands alone.
# `tritex run` sets TRITEX_ONLY_CONFIGFILE: it runs on the config it wrote and nothing else.
if Path("config.yaml").exists() and not os.environ.get("TRITEX_ONLY_CONFIGFILE"):

    configfile: "config.yaml"


report: "workflow/report/workflow.rst"


include: "workflow/rules/common.smk"
include: "workflow/rules/commands.smk"
include: "workflow/rules/chunks.smk"
include: "workflow/rules/prepare.smk"
include: "workflow/rules/features.smk"
include: "workflow/rules/train.smk"
include: "workflow/rules/transfer.smk"
include: "workflow/rules/scene.smk"
include: "workflow/rules/eval.smk"


# Cheap aggregation jobs run on the submit host under cluster executors.
localrules:
    all,
    transfers,
    triplanes,
    evaluate,
    failures,
    gallery,


rule all:
    default_target: True
    input:
        all_outputs(),


# `tritex run`'s target: every result of `transfer.method`, made by per-target jobs or by chunks.
rule transfers:
    input:
        method_results(),


# Inspection only, not part of `all`: `snakemake --cores 2 triplanes` writes results/triplanes/{asset}.h5,
# the triplane each asset projects to (what the network sees), for looking at; no rule reads them.
rule triplanes:
    input:
        triplane_outputs(),
