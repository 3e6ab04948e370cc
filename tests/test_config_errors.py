"""Config errors are found when Snakemake builds the DAG: one line naming the key or name, before any job runs."""

import re

import pytest
import yaml

from conftest import DEMO, run_snakemake

BLUB = str(DEMO / "fish" / "blub.glb")
SHARK = str(DEMO / "fish" / "shark.glb")
CLOWNFISH = str(DEMO / "fish" / "clownfish.glb")
FARM = str(DEMO / "scenes" / "farm.glb")


def valid_config() -> dict:
    return {
        "categories": {"fish": {"sources": {"blub": BLUB}, "targets": {"shark": SHARK}}},
        "scenes": {"farm": {"file": FARM, "assign": {"fish_*": "fish/blub"}}},
        "simplify": {"faces": 400},
    }


def with_changes(**sections) -> dict:
    return valid_config() | sections


def snakemake_with(tmp_path, config: dict, *args):
    """Snakemake in an empty work dir with `config` as its only config file (no config.yaml in the dir)."""
    work = tmp_path / "work"
    work.mkdir()
    cfg = tmp_path / "cfg" / "config.yaml"
    cfg.parent.mkdir()
    cfg.write_text(yaml.safe_dump(config))
    proc = run_snakemake(work, *args, "--cores", "1", "--configfile", str(cfg), check=False, timeout=300)
    return work, proc


CASES = {
    "unknown top-level key": (with_changes(colour=1), ["unknown key 'colour'", "known keys:"]),
    "unknown nested key": (with_changes(train={"step": 10}), ["unknown key 'step' in 'train'"]),
    "wrong type": (with_changes(simplify={"faces": "many"}), ["key 'simplify.faces'", "'many' is not of type 'integer'"]),
    "wrong type in a list": (with_changes(augment={"scale": [0.5, "big"]}), ["key 'augment.scale.1'", "'big'"]),
    "unknown category in a scene": (
        with_changes(scenes={"s": {"file": FARM, "assign": {"cow*": "nope/x"}}}),
        ["scenes.s.assign.cow*", "unknown category 'nope'"],
    ),
    "unknown source in a scene": (
        with_changes(scenes={"s": {"file": FARM, "assign": {"cow*": "fish/notasource"}}}),
        ["scenes.s.assign.cow*", "'notasource' is not a source of category 'fish'"],
    ),
    "duplicate asset name": (
        with_changes(categories={"fish": {"sources": {"blub": BLUB}}, "more": {"sources": {"shark": SHARK}, "targets": {"blub": CLOWNFISH}}}),
        ["asset name 'blub'", BLUB, CLOWNFISH, "unique"],
    ),
    "missing asset file": (
        with_changes(categories={"fish": {"sources": {"blub": BLUB}, "targets": {"ghost": "/nonexistent/ghost.glb"}}}),
        ["missing asset files", "ghost (/nonexistent/ghost.glb)"],
    ),
    "missing scene file": (
        with_changes(scenes={"farm": {"file": "/nonexistent/farm.glb", "assign": {"fish_*": "fish/blub"}}}),
        ["missing scene files", "farm (/nonexistent/farm.glb)"],
    ),
    "assets override of an unknown asset": (with_changes(assets={"whale": {"rotate_y": 90}}), ["assets.whale", "'whale'"]),
    "scene name that climbs out of results": (
        with_changes(scenes={"../../../x": {"file": FARM, "assign": {"fish_*": "fish/blub"}}}),
        ["key 'scenes'", "name '../../../x' is not allowed"],
    ),
    "category name with a slash": (
        with_changes(categories={"fish/../..": {"sources": {"blub": BLUB}}}, scenes={}),
        ["key 'categories'", "name 'fish/../..' is not allowed"],
    ),
    "no categories": (with_changes(categories={}, scenes={}), ["key 'categories'", "should be non-empty"]),
}


def error_line(output: str) -> str:
    """The one line that holds the config error (`<file>config.yaml: ...`)."""
    lines = [line for line in output.splitlines() if re.search(r"config\.yaml: ", line)]
    assert len(lines) == 1, output[-3000:]
    return lines[0]


@pytest.mark.parametrize("name", CASES)
def test_config_error_is_one_line_before_any_job(tmp_path, name):
    config, needles = CASES[name]
    work, proc = snakemake_with(tmp_path, config, "-n")
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0, out[-3000:]
    line = error_line(out)
    for needle in needles:
        assert needle in line, (needle, line)
    assert "Building DAG of jobs" not in out
    assert not (work / "results").exists()


def test_the_valid_config_passes_the_same_checks(tmp_path):
    """Control for the cases above: the same harness accepts the config they each break."""
    work, proc = snakemake_with(tmp_path, valid_config(), "-n")
    out = proc.stdout + proc.stderr
    assert proc.returncode == 0, out[-3000:]
    assert not re.search(r"config\.yaml: ", out)
    assert re.search(r"^normalize\s+2$", out, re.M)
    assert "scene_plan" in out


def test_a_real_run_with_a_bad_config_runs_no_job(tmp_path):
    """Not a dry run: a bad value deep in the config stops the workflow before its first job."""
    work, proc = snakemake_with(tmp_path, with_changes(augment={"count": "two"}))
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0
    assert "key 'augment.count'" in error_line(out)
    assert not (work / "results").exists() and "Select jobs to execute" not in out


def test_a_duplicate_key_is_one_line_before_any_job(tmp_path):
    """YAML itself keeps the last of two equal keys; here the second `bake` is an error naming its line."""
    work = tmp_path / "work"
    work.mkdir()
    cfg = tmp_path / "config.yaml"
    text = yaml.safe_dump(valid_config())
    cfg.write_text(text + "bake: {mode: texture}\nbake: {mode: vertex}\n")
    proc = run_snakemake(work, "-n", "--cores", "1", "--configfile", str(cfg), check=False, timeout=300)
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0
    line_no = len(text.splitlines()) + 2
    assert f"{cfg}: line {line_no}: duplicate key 'bake'" in error_line(out)
    assert "Building DAG of jobs" not in out and not (work / "results").exists()


def alias_bomb(levels: int = 9, width: int = 9) -> str:
    """YAML lines for `model.unet_channels` that alias one list `width` times per level: width**levels values
    (387,420,489 by default) in about 500 bytes."""
    rows = ["    - &a0 [" + ", ".join(["1"] * width) + "]"]
    rows += [f"    - &a{i} [" + ", ".join([f"*a{i - 1}"] * width) + "]" for i in range(1, levels)]
    return "model:\n  unet_channels:\n" + "\n".join(rows) + "\n"


def test_a_yaml_alias_bomb_is_one_line_before_any_job(tmp_path):
    """Validation would expand it (and quote it in its message); it is refused as it is read."""
    work = tmp_path / "work"
    work.mkdir()
    cfg = tmp_path / "config.yaml"
    cfg.write_text(yaml.safe_dump(valid_config()) + alias_bomb())
    before = cfg.read_bytes()
    assert len(alias_bomb()) < 600
    proc = run_snakemake(work, "-n", "--cores", "1", "--configfile", str(cfg), check=False, timeout=300)
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0
    assert f"{cfg}: its YAML aliases expand to more than 1,000,000 values" in error_line(out)
    assert "Building DAG of jobs" not in out and not (work / "results").exists()
    assert cfg.read_bytes() == before


def test_yaml_anchors_of_an_honest_size_still_load(tmp_path):
    """The control: aliases are allowed; only what they expand to is capped."""
    from tritex.config.loading import load_yaml

    cfg = tmp_path / "config.yaml"
    cfg.write_text(f"categories:\n  fish: {{sources: &src {{blub: {BLUB}}}, targets: {{shark: {SHARK}}}}}\n"
                   "  more: {sources: *src}\n" + alias_bomb(levels=3, width=4))
    config = load_yaml(cfg)
    assert config["categories"]["more"]["sources"] == {"blub": BLUB}
    assert len(config["model"]["unet_channels"][2]) == 4


def test_a_scene_glob_that_matches_no_node_warns_before_any_job(tmp_path):
    """Read from the scene's header when the workflow is parsed (here: only listing rules, no DAG, no job)."""
    config = with_changes(scenes={"farm": {"file": FARM, "assign": {"fish_*": "fish/blub", "fsh_*": "fish/blub"}}})
    work, proc = snakemake_with(tmp_path, config, "--list-rules")
    assert proc.returncode == 0, (proc.stdout + proc.stderr)[-3000:]
    warning = f"warning: config.yaml: key 'scenes.farm.assign.fsh_*': the glob matches no mesh node of {FARM} (mesh nodes: cow_1,"
    assert warning in proc.stderr and "scene_plan" in proc.stdout and not (work / "results").exists()
    assert proc.stderr.count("the glob matches no mesh node") == 1  # fish_* matches
