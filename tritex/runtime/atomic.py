"""Atomic writes: an output appears whole under its final name, or not at all.

Disk errors (full, read-only, no permission) become a one-line WriteError naming the output.
Standard library only.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import tempfile
from pathlib import Path

from tritex.runtime.errors import WriteError

_WRITE_PROBLEMS = {
    errno.ENOSPC: "no space left on device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EROFS: "read-only file system",
    errno.EACCES: "permission denied",
    errno.EPERM: "permission denied",
}


def _write_error(path, exc: BaseException) -> WriteError | None:
    """The WriteError naming `path` for an OSError about the disk (full, read-only, no permission)."""
    if isinstance(exc, WriteError) or not isinstance(exc, OSError) or exc.errno not in _WRITE_PROBLEMS:
        return None
    return WriteError(path, _WRITE_PROBLEMS[exc.errno], exc.errno)



@contextlib.contextmanager
def atomic_path(path, suffix: str | None = None):
    """Yield a temporary path beside `path`; rename it over `path` only if the block succeeds.

    A crash or an exception leaves no file under the final name, and never a truncated one.
    """
    path = Path(path)
    tmp = _temp_beside(path, suffix)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        error = _failure(path, tmp, exc)
        if error is exc:
            raise
        raise error from None


def _temp_beside(path: Path, suffix: str | None = None) -> str:
    """A new hidden temporary file beside `path` (its folder made if need be), with the umask's mode."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(
            prefix=f".{path.name}.", suffix=suffix if suffix is not None else path.suffix, dir=path.parent
        )
    except OSError as exc:
        error = _write_error(path, exc)
        if error is None:
            raise
        raise error from None
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())
    return tmp


def _failure(path: Path, tmp, exc: BaseException) -> BaseException:
    """What to raise for `exc` while writing `path` through `tmp`: a WriteError naming `path` for disk errors."""
    # An error about another file opened meanwhile (an unreadable input) stays as it is.
    other_file = isinstance(exc, OSError) and exc.filename not in (None, tmp)
    return (None if other_file else _write_error(path, exc)) or exc


def _umask() -> int:
    """The process umask (read without changing it for longer than the call)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_bytes_atomic(path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data)


def json_bytes(obj) -> bytes:
    return (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode()


def write_json_atomic(path, obj) -> None:
    write_bytes_atomic(path, json_bytes(obj))


def write_files_together(items: list[tuple[object, bytes]]) -> None:
    """Write (path, bytes) outputs that belong together, such as a mesh and its transform.

    Each goes to a temporary file first; they are renamed into place, in order, only once every
    one is written, so a failure on one never leaves another new beside an old partner, and a
    kill leaves only hidden temporary files. An error names the output it happened on.
    """
    temps: list[str] = []
    path, tmp = None, None
    try:
        for path, data in items:
            tmp = _temp_beside(Path(path))
            temps.append(tmp)
            Path(tmp).write_bytes(data)
        for tmp, (path, _) in zip(temps, items):
            os.replace(tmp, path)
    except BaseException as exc:
        for leftover in temps:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(leftover)
        error = _failure(Path(path), tmp, exc)
        if error is exc:
            raise
        raise error from None

