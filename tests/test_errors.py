"""Bad input: one clear line naming the file and the problem, a non-zero exit, nothing left behind."""

import numpy as np
import pytest
import trimesh
import yaml

from conftest import REPO, run_snakemake, shared_mesh
from tritex.cli import main
from tritex.config.loading import asset_table, resolve, validate
from tritex.runtime.errors import ConfigError


def run_cli(capsys, *argv):
    code = main(list(argv))
    err = capsys.readouterr().err.strip()
    return code, err


def assert_clean_failure(code, err, tmp_path, *needles):
    assert code != 0
    assert len(err.splitlines()) == 1, err
    for needle in needles:
        assert needle in err, err
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.startswith(("out", ".out"))]
    assert leftovers == []


def normalize_args(tmp_path, src, *extra):
    return ("normalize", str(src), str(tmp_path / "out.glb"), "--transform", str(tmp_path / "out.json"), *extra)


def write_off(path, verts, faces):
    lines = ["OFF", f"{len(verts)} {len(faces)} 0"]
    lines += [" ".join(map(str, v)) for v in verts]
    lines += ["3 " + " ".join(map(str, f)) for f in faces]
    path.write_text("\n".join(lines) + "\n")


def test_missing_file(tmp_path, capsys):
    src = tmp_path / "nope.glb"
    code, err = run_cli(capsys, *normalize_args(tmp_path, src))
    assert_clean_failure(code, err, tmp_path, str(src), "file not found")


@pytest.mark.parametrize("content,problem", [(b"", "empty"), (b"glTF\x02\x00\x00\x00garbage" * 3, "cannot read mesh"), (b"\x00\xff" * 64, "cannot read mesh")])
def test_unreadable_or_empty_file(tmp_path, capsys, content, problem):
    src = tmp_path / "bad.glb"
    src.write_bytes(content)
    code, err = run_cli(capsys, *normalize_args(tmp_path, src))
    assert_clean_failure(code, err, tmp_path, str(src), problem)


def test_mesh_without_triangles(tmp_path, capsys):
    src = tmp_path / "points.ply"
    trimesh.PointCloud(np.random.default_rng(0).random((10, 3))).export(src)
    code, err = run_cli(capsys, *normalize_args(tmp_path, src))
    assert_clean_failure(code, err, tmp_path, str(src))


def test_nan_vertices(tmp_path, capsys):
    src = tmp_path / "nan.off"
    write_off(src, [[0, 0, 0], [1, 0, 0], ["nan", 1, 0], [0, 0, 1]], [[0, 1, 2], [0, 1, 3]])
    code, err = run_cli(capsys, *normalize_args(tmp_path, src))
    assert_clean_failure(code, err, tmp_path, str(src), "NaN")


def test_all_faces_degenerate(tmp_path, capsys):
    src = tmp_path / "flat.off"
    write_off(src, [[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], [[0, 1, 2], [1, 2, 3]])
    code, err = run_cli(capsys, *normalize_args(tmp_path, src))
    assert_clean_failure(code, err, tmp_path, str(src), "degenerate")


def test_source_without_appearance(tmp_path, capsys):
    src = tmp_path / "ball.off"
    trimesh.creation.icosphere(1).export(src)
    code, err = run_cli(capsys, *normalize_args(tmp_path, src, "--require-appearance"))
    assert_clean_failure(code, err, tmp_path, str(src), "appearance")
    # The same bare mesh is a fine target.
    assert run_cli(capsys, *normalize_args(tmp_path, src))[0] == 0


def test_unsupported_suffix(tmp_path, capsys):
    src = tmp_path / "mesh.fbx"
    src.write_bytes(b"xx")
    code, err = run_cli(capsys, *normalize_args(tmp_path, src))
    assert_clean_failure(code, err, tmp_path, str(src), "unsupported format")


def test_existing_output_survives_a_failed_run(tmp_path, capsys):
    good = shared_mesh("fish/quaternius_fish3.glb")
    assert run_cli(capsys, *normalize_args(tmp_path, good))[0] == 0
    before = (tmp_path / "out.glb").read_bytes()
    bad = tmp_path / "bad.glb"
    bad.write_bytes(b"not a mesh at all")
    code, _ = run_cli(capsys, *normalize_args(tmp_path, bad))
    assert code != 0
    assert (tmp_path / "out.glb").read_bytes() == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]


BASE = {"categories": {"fish": {"sources": {"a": "a.glb"}, "targets": {"b": "b.glb"}}}}


@pytest.mark.parametrize(
    "config,needle",
    [
        ({**BASE, "colour": 1}, "unknown key 'colour'"),
        ({**BASE, "simplify": {"faces": "many"}}, "simplify.faces"),
        ({**BASE, "simplify": {"face": 10}}, "unknown key 'face' in 'simplify'"),
        ({**BASE, "preset": "gpu"}, "preset"),
        ({"categories": {"fish": {"targets": {"b": "b.glb"}}}}, "sources"),
        ({**BASE, "assets": {"a": {"rotate_y": "ninety"}}}, "assets.a.rotate_y"),
    ],
)
def test_config_errors_name_the_key(config, needle):
    with pytest.raises(ConfigError) as info:
        validate(config)
    assert needle in str(info.value)
    assert len(str(info.value).splitlines()) == 1


def test_duplicate_asset_names_and_missing_files(tmp_path):
    cfg = resolve({"categories": {"x": {"sources": {"a": "a.glb"}}, "y": {"sources": {"s": "s.glb"}, "targets": {"a": "other.glb"}}}})
    with pytest.raises(ConfigError, match="unique"):
        asset_table(cfg, tmp_path)
    with pytest.raises(ConfigError, match=r"missing asset files: a \(a.glb\)"):
        asset_table(resolve(BASE), tmp_path, check_files=True)
    # One asset may be a source in one category and a target in another (same file).
    (tmp_path / "a.glb").write_bytes(b"x")
    (tmp_path / "s.glb").write_bytes(b"x")
    table = asset_table(resolve({"categories": {"x": {"sources": {"a": "a.glb"}}, "y": {"sources": {"s": "s.glb"}, "targets": {"a": "a.glb"}}}}), tmp_path)
    assert table["a"].roles == {"source", "target"}


def test_snakemake_reports_config_error_before_any_job(tmp_path):
    (tmp_path / "config.yaml").write_text(yaml.safe_dump({**BASE, "simplify": {"faces": "many"}}))
    proc = run_snakemake(tmp_path, "-n", "--cores", "1", "--configfile", str(tmp_path / "config.yaml"), check=False)
    assert proc.returncode != 0
    assert "simplify.faces" in proc.stdout + proc.stderr
    assert not (tmp_path / "results").exists()
