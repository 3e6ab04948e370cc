"""HDF5 files read nothing but themselves, and no dataset before its shape fits (features, maps, triplanes).

Each hostile file is written here with h5py from an honest feature file, with one dataset or link
changed, so each test controls exactly what is wrong.
"""

import h5py
import numpy as np
import pytest
import trimesh

from tritex.cli import main
from tritex.transfer.correspond import read_map
from tritex.runtime.errors import MeshError
from tritex.features import FeatureConfig, feature_attrs
from tritex.features.store import read_features, write_features
from tritex.model.triplane import load_triplane, save_triplane

SECRET = b"root:x:0:0:root:/root:/bin/bash\n" * 8  # what an external dataset would read back as features


def honest_features(path, rng=np.random.default_rng(0)):
    """A valid feature file of an icosphere (42 vertices, 80 faces, 4 feature channels)."""
    ball = trimesh.creation.icosphere(1)
    write_features(path, rng.normal(size=(len(ball.vertices), 4)), ball.vertices, ball.faces, feature_attrs(FeatureConfig()))
    return path


def rewritten(path, change):
    """The honest feature file at `path` rewritten with `change(file, datasets)` in place of its datasets."""
    honest_features(path)
    with h5py.File(path, "r") as f:
        data = {k: f[k][()] for k in ("features", "vertices", "faces")}
        attrs = dict(f.attrs)
    with h5py.File(path, "w") as f:
        for key, value in attrs.items():
            f.attrs[key] = value
        change(f, data)
        for key, value in data.items():
            if key not in f:
                f.create_dataset(key, data=value)
    return path


def external_storage(f, data):
    secret = f.filename.replace(".h5", ".secret")
    with open(secret, "wb") as out:
        out.write(SECRET)
    f.create_dataset("features", shape=(len(SECRET) // 4,), dtype="u4", external=[(secret, 0, len(SECRET))])


def external_link(f, data):
    other = f.filename.replace(".h5", "_other.h5")
    with h5py.File(other, "w") as o:
        o.create_dataset("features", data=data["features"])
    f["features"] = h5py.ExternalLink(other, "/features")


def virtual_dataset(f, data):
    other = f.filename.replace(".h5", "_other.h5")
    with h5py.File(other, "w") as o:
        o.create_dataset("features", data=data["features"])
    layout = h5py.VirtualLayout(shape=data["features"].shape, dtype=data["features"].dtype)
    layout[:] = h5py.VirtualSource(other, "features", shape=data["features"].shape)
    f.create_virtual_dataset("features", layout)


def soft_link(f, data):
    f.create_dataset("hidden", data=data.pop("features"))
    f["features"] = h5py.SoftLink("/hidden")


def declared_not_stored(f, data):
    f.create_dataset("vertices", shape=(100_000_000, 3), dtype="f4", chunks=(4096, 3))  # no chunk ever written


def compressed_zeros(f, data):
    f.create_dataset("features", data=np.zeros((2_000_000, 4), np.float16), compression="gzip", chunks=(200_000, 4))


def value_at(name, index, value):
    def change(f, data):
        data[name] = data[name].astype(np.float32 if name != "faces" else np.int32)
        data[name].flat[index] = value
    return change


HOSTILE = {
    "external raw storage": (external_storage, "dataset '/features' keeps its data in external file"),
    "external link": (external_link, "'/features' is an external link to"),
    "virtual dataset": (virtual_dataset, "dataset '/features' is a virtual dataset (it reads other files)"),
    "soft link": (soft_link, "'/features' is a soft link to /hidden"),
    "huge declared shape": (declared_not_stored, "dataset '/vertices' declares shape (100000000, 3) (1,200,000,000 bytes) but stores 0 bytes"),
    "compressed zeros": (compressed_zeros, "dataset '/features' declares shape (2000000, 4) (16,000,000 bytes) but stores"),
    "NaN features": (value_at("features", 5, np.nan), "features hold NaN or infinite values in 1 rows"),
    "infinite features": (value_at("features", 7, np.inf), "features hold NaN or infinite values in 1 rows"),
    "NaN vertices": (value_at("vertices", 4, np.nan), "vertices hold NaN or infinite values in 1 rows"),
    "negative face index": (value_at("faces", 3, -7), "face indices out of range: index -7 with 42 vertices"),
}


def test_the_honest_file_reads(tmp_path):
    """The control: what the generator writes before a change is read back whole."""
    features = read_features(rewritten(tmp_path / "ok.h5", lambda f, data: None))
    assert features.features.shape == (42, 4) and features.faces.shape == (80, 3)


@pytest.mark.parametrize("name", HOSTILE)
def test_a_hostile_feature_file_is_one_line_and_nothing_is_written(tmp_path, capsys, name):
    change, needle = HOSTILE[name]
    src = rewritten(tmp_path / "features.h5", change)
    before = src.read_bytes()
    listing = sorted(p.name for p in tmp_path.iterdir())
    code = main(["triplane", str(src), str(tmp_path / "out.h5")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith(f"tritex triplane: error: {src}: ") and needle in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == listing  # no output, no temporary file
    assert src.read_bytes() == before


def honest_map(path, n=6):
    from tritex.transfer.correspond import DenseMap, write_map

    dense = DenseMap(np.zeros((n, 3)), np.zeros(n, np.int64), np.full((n, 3), 1 / 3), np.zeros((n, 3)), np.eye(4), np.eye(4),
                     "intrinsic", 0.0, np.eye(4), np.zeros((n, 3)), np.ones((1, 1), bool))
    write_map(path, dense)
    return path


def test_a_map_file_reads_nothing_else_and_no_shape_it_does_not_hold(tmp_path):
    assert len(read_map(honest_map(tmp_path / "ok.h5"), target_vertices=6).target_vertices) == 6
    with pytest.raises(MeshError, match="made for another target mesh .6 spectral vertices, this one has 7"):
        read_map(tmp_path / "ok.h5", target_vertices=7)
    linked = honest_map(tmp_path / "linked.h5")
    with h5py.File(linked, "a") as f:
        del f["source_points"]
        f["source_points"] = h5py.ExternalLink(str(tmp_path / "ok.h5"), "/source_points")
    with pytest.raises(MeshError, match=r"linked\.h5: '/source_points' is an external link"):
        read_map(linked)
    huge = honest_map(tmp_path / "huge.h5")
    with h5py.File(huge, "a") as f:
        del f["fmap"]
        f.create_dataset("fmap", shape=(50_000, 50_000), dtype="f8", chunks=(100, 100))
    with pytest.raises(MeshError, match=r"huge\.h5: dataset '/fmap' declares shape \(50000, 50000\)"):
        read_map(huge)


def test_a_triplane_file_reads_no_shape_it_does_not_hold(tmp_path):
    save_triplane(tmp_path / "ok.h5", np.zeros((3, 2, 8, 8), np.float32))
    assert load_triplane(tmp_path / "ok.h5")[0].shape == (3, 2, 8, 8)
    with h5py.File(tmp_path / "huge.h5", "w") as f:
        f.create_dataset("triplane", shape=(3, 64, 8192, 8192), dtype="f4", chunks=(1, 1, 256, 256))
    with pytest.raises(MeshError, match=r"huge\.h5: dataset '/triplane' declares shape \(3, 64, 8192, 8192\)"):
        load_triplane(tmp_path / "huge.h5")


def test_a_filter_hdf5_does_not_build_in_is_refused(tmp_path, monkeypatch):
    """A third-party filter would make HDF5 load a plugin library; here gzip stands in for one."""
    import tritex.runtime.safe_hdf5

    src = rewritten(tmp_path / "gzip.h5", lambda f, data: f.create_dataset("features", data=data.pop("features"), compression="gzip"))
    assert read_features(src).features.shape == (42, 4)
    monkeypatch.setattr(tritex.runtime.safe_hdf5, "BUILTIN_FILTERS", {2, 3})
    with pytest.raises(MeshError, match=r"gzip\.h5: dataset '/features' uses HDF5 filter 1, which would load a plugin"):
        read_features(src)
