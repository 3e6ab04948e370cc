"""Objaverse objects as assets: `objaverse:<uid>` in a config, fetched once into a local cache.

A config may name an asset by its Objaverse ID instead of a file, e.g.
`sources: {dragon_01: "objaverse:31a959e19e85458488d2ebff9ecb9793"}`. The asset's file is then
`resources/objaverse/<uid>.glb`, which the `fetch_objaverse` rule produces with `tritex
fetch-objaverse`. Downloading goes through the `objaverse` PyPI package (imported only when
something is fetched), which keeps its own copy under ~/.objaverse; we copy that file into the cache
atomically, so the pipeline never sees a half-written GLB.

Only the standard library is imported at module level: `tritex.config.loading` and the Snakefile use the
helpers here at DAG build time.
"""

from __future__ import annotations

import importlib
import re
import shutil
from pathlib import Path
from typing import Callable, Iterable

from tritex.runtime.atomic import atomic_path
from tritex.runtime.errors import ConfigError

PREFIX = "objaverse:"
DEFAULT_CACHE = "resources/objaverse"
_UID = re.compile(r"[0-9a-f]{32}")
_GLB_MAGIC = b"glTF"

Downloader = Callable[[list[str]], dict]


class ObjaverseError(RuntimeError):
    """Objects could not be fetched (package missing, no network, unknown IDs)."""


def is_objaverse(path_str) -> bool:
    """True for a config value that names an Objaverse object rather than a file."""
    return isinstance(path_str, str) and path_str.strip().startswith(PREFIX)


def check_uid(uid: str) -> str:
    """The uid in canonical form (lower-case), or a ConfigError saying what an ID looks like."""
    canon = str(uid).strip().lower()
    if not _UID.fullmatch(canon):
        raise ConfigError(
            f"{uid!r} is not an Objaverse ID: expected 32 hexadecimal characters, "
            "e.g. objaverse:31a959e19e85458488d2ebff9ecb9793"
        )
    return canon


def objaverse_uid(path_str: str) -> str:
    """The uid of an `objaverse:<uid>` config value."""
    if not is_objaverse(path_str):
        raise ConfigError(f"{path_str!r} does not name an Objaverse object (expected {PREFIX}<32 hex characters>)")
    rest = path_str.strip()[len(PREFIX):]
    try:
        return check_uid(rest)
    except ConfigError:
        raise ConfigError(
            f"{path_str!r}: an Objaverse ID is 32 hexadecimal characters, "
            "e.g. objaverse:31a959e19e85458488d2ebff9ecb9793"
        ) from None


def as_uid(value: str) -> str:
    """Accept either a bare uid or an `objaverse:<uid>` value (the CLI takes both)."""
    return objaverse_uid(value) if is_objaverse(value) else check_uid(value)


def cache_path(uid: str, cache_dir=DEFAULT_CACHE) -> Path:
    """Where the fetched GLB of `uid` lives; this is the asset's file in the workflow."""
    return Path(cache_dir) / f"{check_uid(uid)}.glb"


def resolve_asset_path(path_str, cache_dir=DEFAULT_CACHE) -> str:
    """The file behind a config value: the cache path for `objaverse:<uid>`, the value itself otherwise."""
    if is_objaverse(path_str):
        return str(cache_path(objaverse_uid(path_str), cache_dir))
    return str(path_str)


def objaverse_downloader(uids: list[str]) -> dict:
    """Download through the `objaverse` package: {uid: path under ~/.objaverse}. Unknown IDs are left out.

    The package writes its ID index (object-paths.json.gz) in place, not atomically, so parallel
    fetch jobs reading it half-written would fail: downloads on one machine take turns under a lock.
    """
    try:
        package = importlib.import_module("objaverse")
    except ImportError:
        raise ObjaverseError(
            "fetching Objaverse objects needs the objaverse package: pip install objaverse"
        ) from None
    import fcntl

    base = Path(getattr(package, "BASE_PATH", Path.home() / ".objaverse"))
    base.mkdir(parents=True, exist_ok=True)
    with open(base / ".tritex-download.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        return package.load_objects(uids=list(uids), download_processes=1)


def _is_glb(path: Path) -> bool:
    try:
        with open(path, "rb") as fh:
            return fh.read(4) == _GLB_MAGIC
    except OSError:
        return False


def _copy_into_cache(src: Path, dest: Path) -> None:
    with atomic_path(dest) as tmp:
        shutil.copyfile(src, tmp)


def _manual_hint(uids: list[str], cache_dir: Path) -> str:
    example = cache_path(uids[0], cache_dir)
    return f"download them where there is network access and place each at {cache_dir}/<uid>.glb (e.g. {example})"


def fetch(uids: Iterable[str], cache_dir=DEFAULT_CACHE, downloader: Downloader | None = None) -> dict[str, Path]:
    """Make sure every uid has its GLB in `cache_dir`; {uid: cached path}.

    Objects already cached are not downloaded again (so a rerun works offline). Whatever the
    downloader returns is copied in even when some objects are missing, then the missing ones are
    reported together in one ObjaverseError.
    """
    cache_dir = Path(cache_dir)
    wanted = list(dict.fromkeys(as_uid(u) for u in uids))
    out = {u: cache_path(u, cache_dir) for u in wanted if _is_glb(cache_path(u, cache_dir))}
    todo = [u for u in wanted if u not in out]
    if not todo:
        return out
    downloader = downloader or objaverse_downloader
    try:
        got = downloader(todo) or {}
    except (OSError, EOFError) as exc:
        raise ObjaverseError(
            f"could not download Objaverse objects {', '.join(todo)} (no network? {type(exc).__name__}: {exc}); "
            + _manual_hint(todo, cache_dir)
        ) from None
    got = {str(k).strip().lower().removesuffix(".glb"): Path(v) for k, v in got.items()}
    missing, not_glb = [], []
    for uid in todo:
        src = got.get(uid)
        if src is None or not src.is_file():
            missing.append(uid)
        elif not _is_glb(src):
            not_glb.append(f"{uid} ({src})")
        else:
            _copy_into_cache(src, cache_path(uid, cache_dir))
            out[uid] = cache_path(uid, cache_dir)
    problems = []
    if missing:
        problems.append(f"could not get Objaverse objects {', '.join(missing)} (unknown IDs, or the download failed)")
    if not_glb:
        problems.append(f"downloaded files are not GLB: {', '.join(not_glb)}")
    if problems:
        raise ObjaverseError("; ".join(problems) + "; " + _manual_hint(missing or todo, cache_dir))
    return {u: out[u] for u in wanted}


def fetch_command(uids: Iterable[str], cache_dir=DEFAULT_CACHE, downloader: Downloader | None = None) -> dict[str, Path]:
    """`tritex fetch-objaverse UID... --cache DIR`: fetch and print one line per object."""
    paths = fetch(uids, cache_dir, downloader=downloader)
    for uid, path in paths.items():
        print(f"objaverse:{uid} -> {path}")
    return paths
