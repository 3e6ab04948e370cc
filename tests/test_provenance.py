"""Labels cannot lie: every GLB records what made it, and a file is scored only under the method that made it."""

import json
import struct

import pytest

from conftest import shared_mesh
from tritex.transfer.bake import export_glb, validate_gltf
from tritex.cli import main
from tritex.geometry.stages import augment_file, normalize_file, simplify_file
from tritex.geometry.mesh_io import load_mesh
from tritex.geometry.provenance import check_transfer, make_record, read_record, settings_hash, stamped


def chunks(path) -> tuple[dict, bytes]:
    """(the JSON tree, every byte after the JSON chunk) of a GLB."""
    data = path.read_bytes()
    length = struct.unpack("<I", data[12:16])[0]
    return json.loads(data[20 : 20 + length]), data[20 + length :]


@pytest.fixture(scope="module")
def fish(normalized_fish):
    return normalized_fish


def test_a_stamp_keeps_every_other_byte_and_extra_and_the_file_stays_valid(fish, tmp_path):
    tree, rest = chunks(fish / "n.glb")
    tree["asset"]["extras"] = {"author": "someone", "tritex": {"stage": "old"}}
    text = json.dumps(tree).encode()
    text += b" " * (-len(text) % 4)
    glb = b"glTF" + struct.pack("<II", 2, 20 + len(text) + len(rest)) + struct.pack("<I", len(text)) + b"JSON" + text + rest
    record = make_record("transfer", "blub", {"method": "nn"}, method="nn")
    out = tmp_path / "stamped.glb"
    out.write_bytes(stamped(glb, record))
    new_tree, new_rest = chunks(out)
    assert new_rest == rest
    assert new_tree["asset"]["extras"] == {"author": "someone", "tritex": record}
    assert struct.unpack("<I", out.read_bytes()[8:12])[0] == out.stat().st_size
    assert validate_gltf(out)["issues"]["numErrors"] == 0
    assert read_record(out) == record
    with pytest.raises(ValueError):
        stamped(b"not a glb at all, not even close", record)


def test_the_settings_hash_sees_every_value_and_no_order():
    assert settings_hash({"a": 1, "b": [1, 2]}) == settings_hash({"b": (1, 2), "a": 1})
    assert settings_hash({"a": 1}) != settings_hash({"a": 2})


def test_every_mesh_stage_records_itself(fish, tmp_path):
    assert read_record(fish / "n.glb") | {"settings_hash": None} == {
        "stage": "normalize", "method": None, "source": "quaternius_fish3.glb", "settings_hash": None, "version": "0.1.0"}
    normalize_file(shared_mesh("fish/quaternius_fish3.glb"), tmp_path / "r.glb", tmp_path / "r.json", rotation_deg=(0, 90, 0))
    assert read_record(tmp_path / "r.glb")["settings_hash"] != read_record(fish / "n.glb")["settings_hash"]

    # Under the budget the mesh keeps its bytes; only its record says the simplify stage passed it on.
    simplify_file(fish / "n.glb", tmp_path / "s.glb", 100_000)
    assert chunks(tmp_path / "s.glb")[1] == chunks(fish / "n.glb")[1]
    assert read_record(tmp_path / "s.glb")["stage"] == "simplify"
    simplify_file(fish / "n.glb", tmp_path / "s2.glb", 300)
    assert read_record(tmp_path / "s2.glb")["stage"] == "simplify"
    assert read_record(tmp_path / "s2.glb")["settings_hash"] != read_record(tmp_path / "s.glb")["settings_hash"]

    augment_file(tmp_path / "s2.glb", tmp_path / "a.glb", tmp_path / "a.json", 0)
    assert read_record(tmp_path / "a.glb")["stage"] == "augment"


def transferred(fish, tmp_path, method="fmap", source="blub"):
    out = tmp_path / f"{method}.glb"
    export_glb(load_mesh(fish / "n.glb"), out, record=make_record("transfer", source, {"method": method}, method=method))
    return out


def test_check_transfer_names_the_file_the_record_and_the_expectation(fish, tmp_path):
    fmap = transferred(fish, tmp_path)
    assert check_transfer(fmap, "fmap", "blub")["method"] == "fmap"
    with pytest.raises(ValueError, match=r"fmap\.glb: made by method 'fmap' from source 'blub' .* expects method 'nn'"):
        check_transfer(fmap, "nn", "blub")
    with pytest.raises(ValueError, match="from source 'spot'"):
        check_transfer(fmap, "fmap", "spot")
    with pytest.raises(ValueError, match=r"n\.glb: no tritex transfer record"):
        check_transfer(fish / "n.glb", "fmap", "blub")  # a normalized mesh is not a transfer


def test_evaluate_pair_scores_under_the_files_own_method_and_refuses_a_wrong_label(fish, tmp_path, capsys):
    fmap = transferred(fish, tmp_path)
    base = ["evaluate-pair", str(fish / "n.glb"), str(fmap), "--frame", str(fish / "n.json"), "--size", "32"]
    assert main(base + [str(tmp_path / "wrong.json"), "--label", "fish", "blub", "fish3", "nn"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(fmap) in err[0] and "'fmap'" in err[0] and "'nn'" in err[0]
    assert not (tmp_path / "wrong.json").exists()
    assert main(base + [str(tmp_path / "right.json"), "--label", "fish", "blub", "fish3", "fmap"]) == 0
    assert json.loads((tmp_path / "right.json").read_text())["method"] == "fmap"
