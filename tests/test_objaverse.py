"""Objaverse assets: ID validation, cache paths, fetching through an injected downloader, the paper config."""

import sys
import threading
import time
import types
import urllib.error
from pathlib import Path

import pytest
import yaml

from tritex.config import objaverse as ov
from tritex.config.loading import asset_table, resolve, validate
from tritex.runtime.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]
PAPER_CONFIG = REPO / "config" / "paper_benchmark.yaml"
SHARED_IDS = REPO / "tests" / "data" / "paper_benchmark_objaverse_ids.yaml"

UID_A = "31a959e19e85458488d2ebff9ecb9793"
UID_B = "62b512c628da4b16ba4a82cb0acdbc62"
UID_C = "942c32cd4f8b4f028aee817a3c7947d9"

# The paper's list (supplementary, "Full list of objects"), copied here so the test stands alone.
PAPER_IDS = {
    "bird": "a268cb1c8e3c4b328a4a797632805a22 8b99562d27d84a29bfad2c33306bd172 80cc44761a294682bd998b5b17287c8c "
    "b8c3b9076fd14b0e934f2784d8de105a 32a49fbded87487383f875b7f8998fc2 234a8576b3d0409aab8545c72ba7e1db "
    "e05d043c884d4c5bb916e4c43871750a",
    "fish": "7de2969ef2ce44578746588729f19459 9945e1eb5a6247cf9623506025d92e7b 793c85d819f140c29d14a5dc424c128a "
    "551d23edef9c4a78b67b6bba9e8f6294 f42aa80e36a44ccab242aa6868b3b5c2 74e57a9de7a24975b02d236ea3be614f",
    "vase_with_flowers": "9ea304aab8b345e5839eb31d4d88e157 39db0a1edb6449ee98cf3cb64afb72c1 cbafed33e2f7412c97ba3941c399b2df "
    "647a28ca37a84e0bbc312d0b8044452d f011d24ce98a4de49dbb68a2472a8580 4f1403f9b68441daa824179c9f62c53a "
    "f5241a92db634dfba7c237fe47bc909b",
    "bed": "b19855811635449288827767b45d4b38 952e4e69261b4f419d1a7f7e9df955dc 210be84bcb5449f5a9f66a923c8ae307 "
    "7b13b36ba2304912afc9840caea731c6",
    "guitar": "2007af7561fe46958d1f7e92dff8a40d 4dd67b2cea5143e7b56450629f8cb120 a44930f9c14544a6ae6967d5544417e8 "
    "0f4e0e54644e4fa1b96eaf033e17db6f",
    "dragon": "31a959e19e85458488d2ebff9ecb9793 62b512c628da4b16ba4a82cb0acdbc62 942c32cd4f8b4f028aee817a3c7947d9 "
    "268a461b9fae45adb20e0e208a0861a4 ff88bccf5b2c4b0fa1fb1ee19c80d5a4",
    "animal": "6a0a93cf64ef4cfdb06fef0641286a06 cd236d93f16346c580bbf9f0b03d0e14 7d8266ae0e764478a03c2477dde6629f "
    "977f9efc21084dfab70a9ed35f66873b 64998ee900d641d2b5096caaa5cdf006 f653fb955a4848e99c29b7da1e0a0a42 "
    "b4ce5dbdc0da4c72a6d00c06ec8db662 6ff3ec85501e444db8d0161c0dcfaedb c67d1a28ed8f4069916d9f6d999590f9 "
    "b4215f3c452c4e7cbe845b56251d2877",
    "character": "e1502d8f865f451c8022e7164521c22b bc851b9f608146f193b8a3dc78506b9f 88ed6191446749b9a9e24b995bcb5e1d "
    "5aa0a3cfcd4b44bba5a992a14238619a e93f7209713c442390ca9bb959caee3d",
    "plant": "6f171aa67ad4434895366886abd02dbb 54c7520ace8446e89daad21ea03d7dca 1bb0cf7261174670ad1134093875e1d1 "
    "57972124483145b4a4bbf4fd4caca6e7",
}
PAPER_IDS = {cat: ids.split() for cat, ids in PAPER_IDS.items()}


def fake_glb(uid: str) -> bytes:
    return b"glTF" + b"\x02\x00\x00\x00" + uid.encode() * 4


class FakeDownloader:
    """Like objaverse.load_objects: writes files for the uids it knows into its own dir, skips the rest."""

    def __init__(self, store: Path, known):
        self.store, self.known, self.calls = store, set(known), []

    def __call__(self, uids):
        self.calls.append(list(uids))
        out = {}
        for uid in uids:
            if uid in self.known:
                path = self.store / "glbs" / "000-001" / f"{uid}.glb"
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_bytes(fake_glb(uid))
                out[uid] = str(path)
        return out


def cache_listing(cache: Path) -> list[str]:
    return sorted(p.name for p in cache.iterdir()) if cache.exists() else []


# ---- IDs and paths ----


def test_uid_validation():
    assert ov.objaverse_uid(f"objaverse:{UID_A}") == UID_A
    assert ov.objaverse_uid(f" objaverse:{UID_A.upper()} ") == UID_A
    assert ov.as_uid(UID_B) == UID_B and ov.as_uid(f"objaverse:{UID_B}") == UID_B
    for bad in ("objaverse:", f"objaverse:{UID_A[:-1]}", f"objaverse:{UID_A}0", f"objaverse:{UID_A[:-1]}g",
                f"objaverse:{UID_A}.glb"):
        with pytest.raises(ConfigError, match="32 hexadecimal characters") as exc:
            ov.objaverse_uid(bad)
        assert repr(bad) in str(exc.value)
    with pytest.raises(ConfigError, match="does not name an Objaverse object"):
        ov.objaverse_uid(f"resources/{UID_A}.glb")
    with pytest.raises(ConfigError, match="not an Objaverse ID"):
        ov.as_uid("dragon")


def test_is_objaverse_and_paths():
    assert ov.is_objaverse(f"objaverse:{UID_A}")
    assert not ov.is_objaverse("resources/demo/fish/blub.glb")
    assert not ov.is_objaverse(Path("objaverse:x"))  # only config strings name objects
    assert ov.cache_path(UID_A) == Path("resources/objaverse") / f"{UID_A}.glb"
    assert ov.cache_path(UID_A.upper(), "/data/ov") == Path("/data/ov") / f"{UID_A}.glb"
    assert ov.resolve_asset_path(f"objaverse:{UID_A}") == f"resources/objaverse/{UID_A}.glb"
    assert ov.resolve_asset_path(f"objaverse:{UID_A}", "cache") == f"cache/{UID_A}.glb"
    assert ov.resolve_asset_path("resources/demo/fish/blub.glb", "cache") == "resources/demo/fish/blub.glb"
    with pytest.raises(ConfigError):
        ov.resolve_asset_path("objaverse:nothex")


# ---- fetching ----


def test_fetch_copies_into_cache_and_skips_cached(tmp_path):
    cache = tmp_path / "cache"
    dl = FakeDownloader(tmp_path / "home", [UID_A, UID_B])
    paths = ov.fetch([UID_A, f"objaverse:{UID_B}", UID_A], cache, downloader=dl)
    assert dl.calls == [[UID_A, UID_B]]  # de-duplicated, canonical uids
    assert paths == {UID_A: cache / f"{UID_A}.glb", UID_B: cache / f"{UID_B}.glb"}
    assert (cache / f"{UID_A}.glb").read_bytes() == fake_glb(UID_A)
    assert (cache / f"{UID_B}.glb").read_bytes() == fake_glb(UID_B)
    assert cache_listing(cache) == sorted([f"{UID_A}.glb", f"{UID_B}.glb"])  # no temporary files left

    # Cached objects are not downloaded again: a rerun needs no network at all.
    def offline(uids):
        raise AssertionError(f"downloader called for cached objects {uids}")

    assert ov.fetch([UID_B, UID_A], cache, downloader=offline) == {UID_B: paths[UID_B], UID_A: paths[UID_A]}


def test_fetch_copy_is_atomic(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    dl = FakeDownloader(tmp_path / "home", [UID_A])

    def broken_copy(src, dst):
        Path(dst).write_bytes(b"glTF-partial")
        raise OSError("disk full")

    monkeypatch.setattr(ov.shutil, "copyfile", broken_copy)
    with pytest.raises(OSError, match="disk full"):
        ov.fetch([UID_A], cache, downloader=dl)
    assert cache_listing(cache) == []  # neither a truncated GLB nor a temporary file


def test_fetch_reports_missing_ids_and_keeps_the_rest(tmp_path):
    cache = tmp_path / "cache"
    dl = FakeDownloader(tmp_path / "home", [UID_B])
    with pytest.raises(ov.ObjaverseError) as exc:
        ov.fetch([UID_A, UID_B, UID_C], cache, downloader=dl)
    msg = str(exc.value)
    assert UID_A in msg and UID_C in msg and UID_B not in msg.split(";")[0]
    assert str(cache) in msg  # says where to put them by hand
    assert cache_listing(cache) == [f"{UID_B}.glb"]
    # The rerun asks only for what is still missing.
    dl.known.add(UID_A)
    dl.known.add(UID_C)
    assert set(ov.fetch([UID_A, UID_B, UID_C], cache, downloader=dl)) == {UID_A, UID_B, UID_C}
    assert dl.calls[-1] == [UID_A, UID_C]


@pytest.mark.parametrize("error", [ConnectionError("Network is unreachable"),
                                   urllib.error.URLError("[Errno -3] Temporary failure in name resolution"),
                                   TimeoutError("timed out")])
def test_fetch_offline(tmp_path, error):
    def offline(uids):
        raise error

    cache = tmp_path / "cache"
    with pytest.raises(ov.ObjaverseError) as exc:
        ov.fetch([UID_A, UID_C], cache, downloader=offline)
    msg = str(exc.value)
    assert "could not download Objaverse objects" in msg and UID_A in msg and UID_C in msg
    assert "no network?" in msg and type(error).__name__ in msg
    assert cache_listing(cache) == []


def test_fetch_refuses_a_download_that_is_not_glb(tmp_path):
    page = tmp_path / "home" / f"{UID_A}.glb"
    page.parent.mkdir()
    page.write_bytes(b"<html>rate limited</html>")
    cache = tmp_path / "cache"
    with pytest.raises(ov.ObjaverseError, match=f"not GLB: {UID_A}"):
        ov.fetch([UID_A], cache, downloader=lambda uids: {UID_A: str(page)})
    assert cache_listing(cache) == []


def test_fetch_rejects_bad_ids_before_downloading(tmp_path):
    dl = FakeDownloader(tmp_path / "home", [UID_A])
    with pytest.raises(ConfigError, match="not an Objaverse ID"):
        ov.fetch([UID_A, "1234"], tmp_path / "cache", downloader=dl)
    assert dl.calls == []


def test_missing_package_says_pip_install(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "objaverse", None)  # makes `import objaverse` raise ImportError
    with pytest.raises(ov.ObjaverseError, match="pip install objaverse"):
        ov.fetch([UID_A], tmp_path / "cache")
    assert not (tmp_path / "cache").exists()


def test_default_downloader_calls_load_objects(tmp_path, monkeypatch):
    """The adapter matches objaverse 0.1.7: load_objects(uids=[...], download_processes=1) -> {uid: path}."""
    calls = []
    store = FakeDownloader(tmp_path / "home", [UID_A])

    def load_objects(uids, download_processes=1):
        calls.append((list(uids), download_processes))
        return store(uids)

    package = types.SimpleNamespace(load_objects=load_objects, BASE_PATH=str(tmp_path / "objaverse_home"))
    monkeypatch.setitem(sys.modules, "objaverse", package)
    paths = ov.fetch([UID_A], tmp_path / "cache")
    assert calls == [([UID_A], 1)]
    assert paths[UID_A].read_bytes() == fake_glb(UID_A)


def test_parallel_downloads_take_turns(tmp_path, monkeypatch):
    """Parallel fetch jobs must not run load_objects at once (it writes its ID index in place)."""
    active, overlaps = [], []

    def load_objects(uids, download_processes=1):
        active.append(1)
        overlaps.append(len(active))
        time.sleep(0.1)
        active.pop()
        return {}

    package = types.SimpleNamespace(load_objects=load_objects, BASE_PATH=str(tmp_path / "objaverse_home"))
    monkeypatch.setitem(sys.modules, "objaverse", package)
    threads = [threading.Thread(target=ov.objaverse_downloader, args=([uid],)) for uid in (UID_A, UID_B, UID_C)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert overlaps == [1, 1, 1]


def test_fetch_command_prints_each_object(tmp_path, capsys):
    cache = tmp_path / "cache"
    ov.fetch_command([UID_A], cache, downloader=FakeDownloader(tmp_path / "home", [UID_A]))
    assert capsys.readouterr().out.strip() == f"objaverse:{UID_A} -> {cache / (UID_A + '.glb')}"


# ---- the paper benchmark config ----


def load_paper_config() -> dict:
    return yaml.safe_load(PAPER_CONFIG.read_text())


def test_paper_config_matches_the_paper_list():
    config = load_paper_config()
    validate(config, config_name=str(PAPER_CONFIG))
    cfg = resolve(config)
    assert cfg["preset"] == "paper"
    cats = cfg["categories"]
    assert list(cats) == list(PAPER_IDS)
    all_uids = []
    for cat, spec in cats.items():
        assert spec["sources"] == spec["targets"], f"{cat}: every object is a source and a target"
        assert list(spec["sources"]) == [f"{cat}_{i:02d}" for i in range(1, len(PAPER_IDS[cat]) + 1)]
        uids = [ov.objaverse_uid(v) for v in spec["sources"].values()]
        assert uids == PAPER_IDS[cat]
        all_uids += uids
    assert len(all_uids) == len(set(all_uids)) == 52
    table = asset_table(cfg, check_files=False)  # names unique across the config
    assert len(table) == 52
    files = {n: ov.resolve_asset_path(v) for spec in cats.values() for n, v in spec["sources"].items()}
    assert all(files[n] == f"resources/objaverse/{ov.objaverse_uid(v)}.glb" for spec in cats.values() for n, v in spec["sources"].items())
    pairs = [(s, t) for spec in cats.values() for s in spec["sources"] for t in spec["targets"] if s != t]
    assert len(pairs) == 280


def test_paper_config_matches_the_shared_list():
    shared = yaml.safe_load(SHARED_IDS.read_text())
    cats = load_paper_config()["categories"]
    assert {c: [ov.objaverse_uid(v) for v in s["sources"].values()] for c, s in cats.items()} == shared
