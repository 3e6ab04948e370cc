"""Rule versions follow the code: tritex/runtime/codeversion.py hashes what each subcommand runs."""

import re
import shutil
import time

from conftest import REPO
from tritex.runtime.codeversion import code_versions


def package_copy(tmp_path):
    root = tmp_path / "tritex"
    shutil.copytree(REPO / "tritex", root, ignore=shutil.ignore_patterns("__pycache__"))
    return root


def test_a_module_change_changes_the_rules_that_reach_it_and_no_other(tmp_path):
    root = package_copy(tmp_path)
    before = code_versions(root)
    assert before == code_versions(REPO / "tritex")  # the copy hashes like the original: paths are relative
    with open(root / "transfer" / "bake.py", "a") as fh:
        fh.write("\n# a change\n")
    after = code_versions(root)
    assert {name for name in before if before[name] != after[name]} == {"transfer"}  # only transfer/apply.py bakes
    with open(root / "transfer" / "fmap_field.py", "a") as fh:
        fh.write("\n# a change\n")
    again = code_versions(root)
    changed = {name for name in after if after[name] != again[name]}
    assert {"transfer", "correspond", "map-picture", "gallery"} <= changed  # the map's field, and the map pictures
    assert not changed & {"normalize", "simplify", "augment", "scene-plan", "features", "evaluate", "train"}, changed


def test_a_subcommand_change_changes_only_its_rule(tmp_path):
    root = package_copy(tmp_path)
    before = code_versions(root)
    cli = (root / "cli.py").read_text()
    line = "from tritex.geometry.stages import simplify_file\n"
    assert cli.count(line) == 1
    (root / "cli.py").write_text(cli.replace(line, line.replace("\n", "  # changed\n")))
    after = code_versions(root)
    assert {name for name in before if before[name] != after[name]} == {"simplify"}


def test_a_data_file_a_module_names_counts(tmp_path):
    root = package_copy(tmp_path)
    before = code_versions(root)
    with open(root / "report" / "gallery.js", "a") as fh:
        fh.write("\n// a change\n")
    after = code_versions(root)
    assert before["gallery"] != after["gallery"] and before["normalize"] == after["normalize"]


def test_hashing_is_cheap():
    start = time.perf_counter()
    code_versions()
    assert time.perf_counter() - start < 1.0  # computed at DAG build time and in every job


def test_every_rule_versions_the_subcommand_it_runs():
    """Each rule (or `use rule`) that sets `version` names the subcommand its own or its parent's shell runs."""
    versions = code_versions()
    shells, checked = {}, 0
    for smk in sorted((REPO / "workflow" / "rules").glob("*.smk")):
        for block in re.split(r"(?m)^(?=(?:rule|checkpoint|use rule) )", smk.read_text()):
            own = re.match(r"(?:rule|checkpoint) (\w+):", block)
            parent = re.match(r"use rule (\w+) as", block)
            shell = re.search(r'(?:"|\| )tritex ([a-z-]+) ', block)  # the shell's command, or what a printf feeds
            if own and shell:
                shells[own.group(1)] = shell.group(1)
            for named in re.findall(r'version=CODE_VERSION\["([a-z-]+)"\]', block):
                want = shell.group(1) if shell else shells[parent.group(1)]
                assert named == want and named in versions, (smk.name, block[:60])
                checked += 1
            assert "version=TRITEX_VERSION" not in block
    assert checked >= 19


def test_benchmark_cache_keys_follow_the_modules_they_name(tmp_path):
    """benchmarks/caches.py::cache_key hashes modules_digest: a module's import closure, nothing else."""
    from tritex.runtime.codeversion import modules_digest

    root = package_copy(tmp_path)
    before = modules_digest(["tritex.eval.deform"], root)
    with open(root / "transfer" / "bake.py", "a") as fh:
        fh.write("\n# a change deform does not reach\n")
    assert modules_digest(["tritex.eval.deform"], root) == before
    with open(root / "geometry" / "mesh.py", "a") as fh:  # deform imports the mesh type
        fh.write("\n# a change it reaches\n")
    assert modules_digest(["tritex.eval.deform"], root) != before


def test_snakemake_reruns_a_job_after_a_change_to_its_code(tmp_path):
    """In a copy of the workflow: after a run, a change to mesh.py (which normalize reaches) plans the
    normalize job again; a change to bake.py (which it does not) plans nothing."""
    import subprocess
    import sys

    import yaml

    from conftest import DEMO, tool_env

    repo = tmp_path / "repo"
    shutil.copytree(REPO / "tritex", repo / "tritex", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copytree(REPO / "workflow", repo / "workflow")
    shutil.copytree(REPO / "envs", repo / "envs")
    shutil.copy(REPO / "Snakefile", repo / "Snakefile")
    work = tmp_path / "work"
    work.mkdir()
    shutil.copy(DEMO / "fish" / "clownfish.glb", work / "clownfish.glb")
    (work / "config.yaml").write_text(yaml.safe_dump(
        {"preset": "cpu", "categories": {"fish": {"sources": {"clownfish": "clownfish.glb"}, "targets": {}}}}))
    env = tool_env()
    env["PYTHONPATH"] = str(REPO)  # the jobs' `tritex` is this checkout's; the rule versions come from the copy

    def snakemake(*args):
        cmd = [sys.executable, "-m", "snakemake", "--snakefile", str(repo / "Snakefile"), "--directory", str(work),
               "--cores", "1", "--workflow-profile", "none", *args, "results/normalized/clownfish.glb"]
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
        return proc.stdout + proc.stderr

    snakemake()
    assert "Nothing to be done" in snakemake("-n")
    with open(repo / "tritex" / "transfer" / "bake.py", "a") as fh:
        fh.write("\n# a change normalize does not reach\n")
    assert "Nothing to be done" in snakemake("-n")
    with open(repo / "tritex" / "geometry" / "stages.py", "a") as fh:
        fh.write("\n# a change normalize reaches\n")
    planned = snakemake("-n")
    assert "normalize" in planned and "Nothing to be done" not in planned, planned[-2000:]
