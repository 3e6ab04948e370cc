"""The learned stage (`tritex learned`, tritex/features/learned.py): ULRSSM's rows for a feature file's spectral
vertices; its reader refuses a file of another mesh, other weights or another format with the file's name;
`tritex correspond` maps from them or from the axiomatic channels; the workflow plans them from
`correspond.learned`, and a changed checkpoint reruns the learned, correspond and transfer jobs."""

import re
import subprocess
import sys

import h5py
import numpy as np
import pytest

from conftest import DEMO, REPO, run_snakemake, tool_env
from test_workflow import planned_jobs, tiny_project, write_config
from tritex.features import FeatureConfig, extract_to_file
from tritex.features.learned import LEARNED_FORMAT, learned_file, read_learned, read_learned_pair, write_learned
from tritex.features.store import read_features
from tritex.features.ulrssm_weights import CHECKPOINTS
from tritex.geometry.mesh import Mesh
from tritex.geometry.mesh_io import load_mesh
from tritex.geometry.stages import normalize_file, simplify_file
from tritex.runtime.errors import MeshError
from tritex.transfer.correspond import MapSettings, read_map, write_map
from tritex.transfer.register import RegisterSettings


@pytest.fixture(scope="module")
def fish(tmp_path_factory):
    """Feature files of two demo fish at 400 faces, and their smal rows (the stage, through its Python function)."""
    tmp = tmp_path_factory.mktemp("learned")
    for name in ("clownfish", "shark"):
        normalize_file(DEMO / "fish" / f"{name}.glb", tmp / f"{name}.glb", tmp / f"{name}.json")
        simplify_file(tmp / f"{name}.glb", tmp / f"{name}.s.glb", 400)
        extract_to_file(load_mesh(tmp / f"{name}.s.glb"), FeatureConfig(), tmp / f"{name}.h5", name)
        learned_file(tmp / f"{name}.h5", tmp / "smal" / f"{name}.h5", "smal")
    return tmp


def spectral_vertices(path) -> int:
    return len(read_features(path).spectral.vertices)


def test_the_stage_writes_unit_rows_at_the_spectral_vertices(fish):
    path, n = fish / "smal" / "clownfish.h5", spectral_vertices(fish / "clownfish.h5")
    with h5py.File(path, "r") as f:
        assert dict(f.attrs) == {"format": LEARNED_FORMAT, "checkpoint": "smal", "sha256": CHECKPOINTS["smal"].sha256, "vertices": n}
        assert f["features"].shape == (n, 256) and f["features"].dtype == np.float32
    rows, checkpoint = read_learned(path, n)
    assert checkpoint == "smal" and np.allclose(np.linalg.norm(rows, axis=1), 1.0, atol=1e-5)
    assert rows.std(axis=0).mean() > 0.01  # the rows differ along the fish


def test_a_mesh_gets_the_same_rows_bit_for_bit_whatever_the_process_solved_before():
    """A chunk job computes many meshes in one process, a per-target job one: ARPACK's start vector must
    not depend on what ran earlier, or the two runs write different files."""
    import scipy.sparse as sp
    import trimesh
    from scipy.sparse.linalg import eigsh

    from tritex.features.ulrssm import learned_features

    sphere = trimesh.creation.icosphere(3)  # 642 vertices: above the dense solver's limit, so ARPACK solves it
    vertices = sphere.vertices * [1.0, 0.6, 0.4]
    first = learned_features(vertices, sphere.faces, "dt4d")
    eigsh(sp.random(300, 300, density=0.05, random_state=1) + 5 * sp.eye(300), k=4)  # ARPACK's own seed moves on
    assert np.array_equal(learned_features(vertices, sphere.faces, "dt4d"), first)


def test_the_reader_refuses_a_file_it_cannot_trust_naming_it(fish, tmp_path):
    path, n = fish / "smal" / "clownfish.h5", spectral_vertices(fish / "clownfish.h5")
    cases = {"another mesh": (path, n + 1), "not a tritex learned feature file": (fish / "clownfish.h5", n),
             "not found": (tmp_path / "missing.h5", n)}
    garbage = tmp_path / "garbage.h5"
    garbage.write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(100))
    cases["not a readable learned feature file"] = (garbage, n)
    other = tmp_path / "other.h5"
    other.write_bytes(path.read_bytes())
    with h5py.File(other, "a") as f:
        f.attrs["sha256"] = "0" * 64
    cases["not the vendored ones"] = (other, n)
    for problem, (bad, count) in cases.items():
        with pytest.raises(MeshError) as err:
            read_learned(bad, count)
        assert str(bad) in str(err.value) and problem in str(err.value) and "\n" not in str(err.value), problem
    dt4d = tmp_path / "dt4d.h5"
    write_learned(dt4d, read_learned(fish / "smal" / "shark.h5", spectral_vertices(fish / "shark.h5"))[0], "dt4d")
    with pytest.raises(MeshError, match=re.escape(f"{dt4d}: made by checkpoint 'dt4d'")):
        read_learned_pair(path, dt4d, n, spectral_vertices(fish / "shark.h5"))


def test_a_mesh_the_operators_fail_on_is_refused_naming_it(tmp_path):
    line = Mesh(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], np.float32), np.array([[0, 1, 2], [1, 2, 3]], np.int32))
    features = tmp_path / "line.h5"
    extract_to_file(line, FeatureConfig(), features, "line")
    with pytest.raises(MeshError, match=re.escape(f"{features}: its spectral mesh") + ".*takes no learned features"):
        learned_file(features, tmp_path / "out.h5", "smal")
    assert not (tmp_path / "out.h5").exists()


def correspond(fish, out, *learned):
    return subprocess.run([sys.executable, "-m", "tritex.cli", "correspond", fish / "clownfish.h5", fish / "shark.h5", out,
                           *learned, "--threads", "1"], env=tool_env(), capture_output=True, text=True, cwd=REPO)


def test_the_learned_rows_are_the_learned_starts_descriptor_beside_the_axiomatic_one(fish, monkeypatch):
    from tritex.transfer import correspond as module
    from tritex.transfer.fmap_field import correspondence

    seen, fit = [], module.functional_map
    monkeypatch.setattr(module, "functional_map", lambda s, a, t, b, settings: seen.append((a, b)) or fit(s, a, t, b, settings))
    source, target = read_features(fish / "clownfish.h5"), read_features(fish / "shark.h5")
    rows, checkpoint = read_learned_pair(fish / "smal" / "clownfish.h5", fish / "smal" / "shark.h5", len(source.spectral.vertices),
                                         len(target.spectral.vertices))
    every_start = MapSettings(register=RegisterSettings(settle_stages=len(RegisterSettings().schedule)))  # none stopped early
    dense = correspondence(source, target, learned=rows, checkpoint=checkpoint, settings=every_start)
    assert len(seen) == 2 and seen[1][0] is rows[0] and seen[1][1] is rows[1]  # the intrinsic start's, then the learned one's
    assert seen[0][0].shape[0] == len(source.spectral.vertices) and seen[0][0].shape[1] != 256  # the axiomatic channels
    assert set(dense.energies) == {"canonical", "intrinsic", "learned"} and dense.start in dense.energies
    assert dense.energies[dense.start] == min(dense.energies.values())
    assert checkpoint == "smal" and dense.descriptor == "smal"
    write_map(fish / "recorded.h5", dense)
    assert read_map(fish / "recorded.h5").descriptor == "smal"  # the map file says what it was fitted from
    with h5py.File(fish / "recorded.h5", "a") as f:
        del f.attrs["descriptor"]
    with pytest.raises(MeshError, match="records no descriptor"):
        read_map(fish / "recorded.h5")
    assert len(dense.source_points) == len(target.spectral.vertices) and np.isfinite(dense.source_points).all()
    with pytest.raises(ValueError, match="do not fit the spectral meshes"):
        correspondence(source, target, learned=rows[::-1])


def test_correspond_refuses_learned_files_of_other_meshes_naming_them(fish):
    swapped = correspond(fish, fish / "swapped.h5", "--learned-source", fish / "smal" / "shark.h5",
                         "--learned-target", fish / "smal" / "clownfish.h5")
    assert swapped.returncode == 2 and not (fish / "swapped.h5").exists()
    assert swapped.stderr.strip().splitlines()[-1].startswith(f"tritex correspond: error: {fish / 'smal' / 'shark.h5'}: made for another mesh")
    alone = correspond(fish, fish / "alone.h5", "--learned-source", fish / "smal" / "clownfish.h5")
    assert alone.returncode == 1 and "go together" in alone.stderr and not (fish / "alone.h5").exists()
    files = ("--learned-source", fish / "smal" / "clownfish.h5", "--learned-target", fish / "smal" / "shark.h5")
    both = correspond(fish, fish / "both.h5", "--learned", "none", *files)
    assert both.returncode == 1 and "--learned none is the axiomatic descriptor" in both.stderr and not (fish / "both.h5").exists()
    other = correspond(fish, fish / "other.h5", "--learned", "dt4d", *files)
    assert other.returncode == 2 and not (fish / "other.h5").exists(), other.stderr
    assert other.stderr.strip().splitlines()[-1].startswith(
        f"tritex correspond: error: {fish / 'smal' / 'shark.h5'}: made by checkpoint 'smal', but the map is asked for 'dt4d'")


@pytest.mark.parametrize("flags, expected", [([], "dt4d"), (["--kind", "fish"], "smal"), (["--learned", "dt4d", "--kind", "fish"], "dt4d"),
                                             (["--learned", "none"], None)])
def test_a_raw_transfer_by_hand_maps_from_the_presets_descriptor_unless_told(fish, monkeypatch, flags, expected):
    """`tritex transfer` onto a raw file computes its map in the process: from the preset's `auto` checkpoint
    (for --kind; an unknown kind's is dt4d), and from the axiomatic channels only when asked."""
    from tritex import cli
    from tritex.transfer import apply

    seen = []
    monkeypatch.setattr(apply, "transfer_raw", lambda *args: seen.append(args[-1]))
    assert cli.main(["transfer", str(fish / "clownfish.glb"), str(DEMO / "fish" / "shark.glb"), str(fish / "raw.glb"),
                     "--method", "fmap", "--source-features", str(fish / "clownfish.h5"), *flags]) == 0
    assert seen == [expected]


@pytest.mark.slow  # 90 s on the shared 2-core Xeon (load 5) with two maps; now three, each fitted in its own process, and a transfer
def test_correspond_maps_from_learned_files_or_the_axiomatic_channels(fish):
    learned = correspond(fish, fish / "learned.h5", "--learned-source", fish / "smal" / "clownfish.h5",
                         "--learned-target", fish / "smal" / "shark.h5")
    axiomatic = correspond(fish, fish / "axiomatic.h5", "--learned", "none")
    by_hand = correspond(fish, fish / "by_hand.h5", "--kind", "fish")  # the preset's auto: smal's rows, computed here
    assert learned.returncode == 0 and "(descriptor smal)" in learned.stdout, learned.stderr
    assert axiomatic.returncode == 0 and "(descriptor axiomatic)" in axiomatic.stdout, axiomatic.stderr
    assert by_hand.returncode == 0 and "(descriptor smal)" in by_hand.stdout, by_hand.stderr
    n = spectral_vertices(fish / "shark.h5")
    maps = [read_map(fish / f"{kind}.h5", n) for kind in ("learned", "axiomatic", "by_hand")]
    assert [m.descriptor for m in maps] == ["smal", "axiomatic", "smal"]
    assert not np.allclose(maps[0].fmap, maps[1].fmap)  # another descriptor, another spectral map
    np.testing.assert_allclose(maps[2].source_points, maps[0].source_points, atol=1e-9)  # the files' rows, made here
    # a transfer that computes its map (a scene's part) reads the same files, and writes the map it fitted
    transfer = subprocess.run([sys.executable, "-m", "tritex.cli", "transfer", fish / "clownfish.glb", fish / "shark.glb",
                               fish / "shark.out.glb", "--features", fish / "shark.h5", "--frame", fish / "shark.json",
                               "--method", "fmap", "--source-features", fish / "clownfish.h5", "--map-out", fish / "again.h5",
                               "--learned-source", fish / "smal" / "clownfish.h5", "--learned-target", fish / "smal" / "shark.h5",
                               "--bake-size", "64", "--threads", "1"], env=tool_env(), capture_output=True, text=True, cwd=REPO)
    assert transfer.returncode == 0, transfer.stderr
    np.testing.assert_allclose(read_map(fish / "again.h5", n).fmap, maps[0].fmap)


def shell_commands(proc, rule: str) -> list[str]:
    return re.findall(rf"^rule {rule}:$.*?^Shell command: (.*?)$", proc.stdout, re.M | re.S)


def test_the_workflow_plans_the_learned_files_of_the_setting(tmp_path):
    config = tiny_project(tmp_path, scene=False) | {"transfer": {"compare": []}}
    config["categories"]["fish"]["kind"] = "robots"  # a kind the table does not know: dt4d, frame-independent
    write_config(tmp_path, config)
    dry = run_snakemake(tmp_path, "-n", "-p", "--cores", "1")
    assert planned_jobs(dry)["learned"] == 2
    assert shell_commands(dry, "correspond") == [
        "tritex correspond results/features/clownfish.h5 results/features/shark.h5 results/maps/fish/clownfish/shark.h5 "
        "--learned dt4d --learned-source results/learned/dt4d/clownfish.h5 --learned-target results/learned/dt4d/shark.h5 --threads 1 "
        "> results/logs/correspond/fish/clownfish/shark.log 2>&1"]
    write_config(tmp_path, config | {"correspond": {"learned": "none"}})
    dry = run_snakemake(tmp_path, "-n", "-p", "--cores", "1")
    assert "learned" not in planned_jobs(dry) and "--learned none --threads" in shell_commands(dry, "correspond")[0]
    assert "--learned-source" not in shell_commands(dry, "correspond")[0]


@pytest.mark.slow  # 142 s on the shared 2-core Xeon (load 5): the fmap chain of one pair runs before the dry runs
def test_a_changed_checkpoint_reruns_the_learned_correspond_and_transfer_jobs(tmp_path):
    config = tiny_project(tmp_path, scene=False) | {"transfer": {"compare": []}}
    write_config(tmp_path, config)
    transfer = "results/transfer/fish/clownfish/shark.glb"
    run_snakemake(tmp_path, "--cores", "2", transfer)
    assert (tmp_path / "results/learned/smal/shark.h5").is_file()  # fish: smal, by the category's name
    assert "Nothing to be done" in run_snakemake(tmp_path, "-n", "--cores", "2", transfer).stdout
    write_config(tmp_path, config | {"correspond": {"learned": "dt4d"}})
    dry = run_snakemake(tmp_path, "-n", "--cores", "2", transfer)
    assert planned_jobs(dry) == {"learned": 2, "correspond": 1, "transfer": 1}, dry.stdout[-3000:]
    write_config(tmp_path, config | {"correspond": {"learned": "none"}})
    assert planned_jobs(run_snakemake(tmp_path, "-n", "--cores", "2", transfer)) == {"correspond": 1, "transfer": 1}


def test_the_settings_offer_the_vendored_checkpoints_and_the_schema_agrees():
    import yaml

    from tritex.config.loading import SCHEMA_PATH
    from tritex.config.settings import CATEGORY_CHECKPOINT, LEARNED_CHECKPOINTS, LEARNED_CHOICES, learned_checkpoint

    schema = yaml.safe_load(open(SCHEMA_PATH))["properties"]
    assert LEARNED_CHECKPOINTS == tuple(CHECKPOINTS) and set(CATEGORY_CHECKPOINT.values()) <= set(CHECKPOINTS)
    assert schema["correspond"]["properties"]["learned"]["enum"] == list(LEARNED_CHOICES)
    assert [learned_checkpoint(s, "quadrupeds") for s in LEARNED_CHOICES] == [CATEGORY_CHECKPOINT["quadrupeds"], None, "smal", "dt4d"]
    assert learned_checkpoint("auto", "robots") == "dt4d"
    with pytest.raises(ValueError, match="correspond.learned must be one of"):
        learned_checkpoint("faust", "fish")


def test_tritex_run_names_its_kind_and_the_schema_checks_it(tmp_path):
    from tritex.config.loading import validate
    from tritex.oneshot import CATEGORY, oneshot_config
    from tritex.runtime.errors import ConfigError

    config = oneshot_config(tmp_path / "spot.glb", [tmp_path / "cow.glb"], "fmap", "cpu", "quadrupeds")
    assert config["categories"][CATEGORY]["kind"] == "quadrupeds"
    validate(config)
    assert "kind" not in oneshot_config(tmp_path / "spot.glb", [tmp_path / "cow.glb"], "fmap", "cpu")["categories"][CATEGORY]
    config["categories"][CATEGORY]["kind"] = "four/legs"
    with pytest.raises(ConfigError, match="kind"):
        validate(config)


def test_the_learned_rules_version_follows_the_backends_code(tmp_path):
    import shutil

    from tritex.runtime.codeversion import code_versions

    root = tmp_path / "tritex"
    shutil.copytree(REPO / "tritex", root, ignore=shutil.ignore_patterns("__pycache__", "*.pth"))
    before = code_versions(root)
    with open(root / "features" / "ulrssm_operators.py", "a") as fh:
        fh.write("\n# a change\n")
    after = code_versions(root)
    changed = {name for name in before if before[name] != after[name]}
    # correspond and transfer read learned files through tritex.features.learned, which imports the backend in the
    # function that makes them: their versions follow too (they would rerun anyway, on the new learned files)
    assert changed == {"learned", "correspond", "transfer"}, changed
