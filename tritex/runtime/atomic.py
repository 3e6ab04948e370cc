"""One way to write a file: whole under its final name or not at all, and never through a link.

Disk errors (full, read-only, no permission) become a one-line WriteError naming the output.
A folder someone else filled is hostile: a symbolic link at an output's name, or in place of a folder
tritex writes into, would send the bytes elsewhere, so every write here checks its folders below
a root (`_check_folders`) and what is at the name (`_check_name`), then writes a temporary file
beside it and renames it into place. Where a user's file may turn up meanwhile (`replace=False`), the
last step cannot replace anything (`_place`). Files written as they go (a lock, a log) are opened
the same careful way (`open_in_place`, `open_new`). Standard library only.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import stat
import tempfile
from pathlib import Path

from tritex.runtime.errors import WriteError, display_path

_WRITE_PROBLEMS = {
    errno.ENOSPC: "no space left on device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EROFS: "read-only file system",
    errno.EACCES: "permission denied",
    errno.EPERM: "permission denied",
}
_NOT_REGULAR = {stat.S_IFDIR: "a folder", stat.S_IFIFO: "a pipe", stat.S_IFSOCK: "a socket", stat.S_IFCHR: "a device",
                stat.S_IFBLK: "a device"}
LINK_PROBLEM = "it is a symbolic link, and tritex writes no file through a link; remove it"
EXISTS_PROBLEM = "a file is already there (put there while tritex worked?), and tritex does not replace it"


def _write_error(path, exc: BaseException) -> WriteError | None:
    """The WriteError naming `path` for an OSError about the disk (full, read-only, no permission)."""
    if isinstance(exc, WriteError) or not isinstance(exc, OSError) or exc.errno not in _WRITE_PROBLEMS:
        return None
    return WriteError(path, _WRITE_PROBLEMS[exc.errno], exc.errno)


def _check_folders(path: Path, root=None) -> None:
    """Refuse `path` if a folder on its way below `root` is a symbolic link, before any is made.

    `root` is the folder the caller answers for (`tritex run`'s --out); without it, a relative path's
    first folder (`results`, which may be a link to a scratch disk) and an absolute path's own folder.
    """
    if root is None:
        root = Path(path.parts[0]) if not path.is_absolute() and len(path.parts) > 1 else path.parent
    folder = Path(root)
    for part in path.parent.relative_to(root).parts:
        folder = folder / part
        if folder.is_symlink():
            raise WriteError(path, f"its folder {display_path(folder)} is a symbolic link, and tritex writes only into real folders; "
                                   "remove the link")


def _check_name(path: Path) -> None:
    """Refuse `path` if what is there (if anything) is not a regular file: a link, a folder, a pipe, a device."""
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return
    if stat.S_ISLNK(mode):
        raise WriteError(path, LINK_PROBLEM)
    if not stat.S_ISREG(mode):
        raise WriteError(path, f"it is {_NOT_REGULAR.get(stat.S_IFMT(mode), 'not a regular file')}, not a file tritex may replace")


def check_destination(path, root=None) -> None:
    """Refuse to write `path` through a link: its folders below `root` real folders, and its name free or a regular file."""
    path = Path(path)
    _check_folders(path, root)
    _check_name(path)


@contextlib.contextmanager
def atomic_path(path, suffix: str | None = None, replace: bool = True, root=None):
    """Yield a temporary path beside `path`; put it in place of `path` only if the block succeeds.

    A crash or an exception leaves no file under the final name, and never a truncated one. With
    `replace=False` a file at `path` is never replaced, even one that appears while the block runs.
    """
    path = Path(path)
    check_destination(path, root)
    tmp = _temp_beside(path, suffix)
    try:
        yield Path(tmp)
        _place(tmp, path, replace)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        error = _failure(path, tmp, exc)
        if error is exc:
            raise
        raise error from None


def _place(tmp: str, path: Path, replace: bool) -> None:
    """Rename `tmp` to `path`; without `replace`, only if nothing is at `path`.

    The no-replace step is os.link(tmp, path) then unlink(tmp): POSIX and the standard library
    (renameat2's RENAME_NOREPLACE is Linux-only, through ctypes, and missing on some file systems),
    atomic, and refused for any existing name, a dangling link included. A file system without hard
    links falls back to claiming the name with O_EXCL first, then the rename.
    """
    if replace:
        _check_name(path)  # a rename replaces a link itself, never its target; this names it instead
        os.replace(tmp, path)
        return
    try:
        try:
            os.link(tmp, path)
        except OSError as exc:
            if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.EMLINK):
                raise
            os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600))
            os.replace(tmp, path)
        else:
            os.unlink(tmp)
    except FileExistsError:
        raise WriteError(path, EXISTS_PROBLEM, errno.EEXIST) from None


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


def _open(path: Path, flags: int) -> int:
    """os.open with O_NOFOLLOW, its folder made first; a link or a disk problem is one WriteError naming `path`."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        return os.open(path, flags | os.O_NOFOLLOW | os.O_CLOEXEC, 0o666)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise WriteError(path, LINK_PROBLEM) from None
        if exc.errno == errno.EEXIST:
            raise WriteError(path, EXISTS_PROBLEM, errno.EEXIST) from None
        error = _write_error(path, exc)
        if error is None:
            raise
        raise error from None


def open_in_place(path, root=None) -> int:
    """A file descriptor to read and rewrite `path` in place (a lock, which must keep its inode): made if
    absent, never through a link, and only this name's own regular file (one hard link), so truncating
    it changes no other file."""
    path = Path(path)
    _check_folders(path, root)
    fd = _open(path, os.O_RDWR | os.O_CREAT)
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode) or info.st_nlink != 1:
        os.close(fd)
        what = "has other hard links" if stat.S_ISREG(info.st_mode) else f"is {_NOT_REGULAR.get(stat.S_IFMT(info.st_mode), 'not a regular file')}"
        raise WriteError(path, f"it {what}, and tritex rewrites only a file of its own; remove it")
    return fd


def open_new(path, root=None):
    """`path` as a new text file to write as it goes (a log a person may follow): an earlier regular file is
    removed first (another hard link keeps its bytes), then the name is created exclusively, so nothing
    is written through a link or into a file put there meanwhile."""
    path = Path(path)
    check_destination(path, root)
    with contextlib.suppress(FileNotFoundError):
        os.unlink(path)
    return os.fdopen(_open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL), "w")


def write_bytes_atomic(path, data: bytes, replace: bool = True, root=None) -> None:
    with atomic_path(path, replace=replace, root=root) as tmp:
        Path(tmp).write_bytes(data)


def json_bytes(obj) -> bytes:
    return (json.dumps(obj, indent=2, sort_keys=True) + "\n").encode()


def write_json_atomic(path, obj) -> None:
    write_bytes_atomic(path, json_bytes(obj))


def write_files_together(items: list[tuple[object, bytes]], fresh=()) -> None:
    """Write (path, bytes) outputs that belong together, such as a mesh and its transform.

    Each goes to a temporary file first; they are renamed into place, in order, only once every
    one is written, so a failure on one never leaves another new beside an old partner, and a
    kill leaves only hidden temporary files. An error names the output it happened on. The paths
    in `fresh` replace nothing (`replace=False` of `atomic_path`).
    """
    fresh = {os.fsdecode(p) for p in fresh}
    for path, _ in items:
        check_destination(path)
    temps: list[str] = []
    path, tmp = None, None
    try:
        for path, data in items:
            tmp = _temp_beside(Path(path))
            temps.append(tmp)
            Path(tmp).write_bytes(data)
        for tmp, (path, _) in zip(temps, items):
            _place(tmp, Path(path), replace=os.fsdecode(path) not in fresh)
    except BaseException as exc:
        for leftover in temps:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(leftover)
        error = _failure(Path(path), tmp, exc)
        if error is exc:
            raise
        raise error from None


def check_real_folders(top, levels: int = -1) -> None:
    """Refuse a symbolic link at `top`, or in place of a folder below it (`levels` deep; -1: all), before a run
    whose jobs and Snakemake write there without this module's checks (a job's log, Snakemake's records)."""
    pending = [(Path(top), levels)]
    while pending:
        folder, left = pending.pop()
        if folder.is_symlink():
            raise WriteError(folder, "it is a symbolic link in place of a folder tritex writes into; remove it")
        if left == 0 or not folder.is_dir():
            continue
        with os.scandir(folder) as entries:  # is_dir follows a link: a link to a folder is refused when popped
            pending += [(Path(entry.path), left - 1) for entry in entries if entry.is_dir()]
