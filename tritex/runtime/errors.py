"""The errors and warnings every stage reports with: one line that names the file (or config key) and the problem.

Standard library only: the Snakefile's config module raises ConfigError.
"""

from __future__ import annotations

import os
import warnings


# The most characters of a problem a message shows: whatever a file holds, its error stays one short line.
MESSAGE_LIMIT = 500


class ConfigError(ValueError):
    """A config problem, reported before any job runs: one line of bounded length."""

    def __init__(self, message: str):
        super().__init__(one_line(str(message), 2 * MESSAGE_LIMIT))


class InputError(ValueError):
    """Bad input file: the message is one line that names the file and the problem."""

    def __init__(self, path, problem: str):
        try:
            self.path = os.fsdecode(path)
        except TypeError:
            self.path = str(path)
        self.problem = one_line(str(problem))
        super().__init__(f"{display_path(path)}: {self.problem}")


class MeshError(InputError):
    """A mesh (or a file that comes with it: transform, features, scene) that cannot be used."""


class CheckpointError(InputError):
    """A model checkpoint that is missing, unreadable, refused as unsafe, or not a tritex model."""


class WriteError(OSError):
    """An output could not be written (disk full, read-only, no permission): one line naming the file."""

    def __init__(self, path, problem: str, code: int | None = None):
        super().__init__(f"{display_path(path)}: cannot write: {problem}")
        self.errno = code
        self.path = os.fsdecode(path)
        self.problem = problem


class MeshWarning(UserWarning):
    """Input that loads, but not entirely: a texture left out, a name repaired, a mesh decimated."""


def display_path(path) -> str:
    """A path as one printable line: undecodable bytes as \\xNN, control characters escaped."""
    try:
        raw = os.fsencode(path)
    except TypeError:
        return printable(str(path))
    return printable(raw.decode("utf-8", "backslashreplace"))


def printable(text: str) -> str:
    text = text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def one_line(text: str, limit: int = MESSAGE_LIMIT) -> str:
    """`text` as one printable line of at most `limit` characters before escaping (the rest cut, and counted)."""
    if len(text) > limit:
        text = f"{text[:limit]}... ({len(text) - limit:,} more characters)"
    return printable(text)


def short_repr(value, limit: int = 80) -> str:
    """repr(value) when short, else what it is: a message quotes a value, never pages of it."""
    text = repr(value)
    if len(text) <= limit:
        return text
    size = f" of {len(value):,} items" if isinstance(value, (list, tuple, dict)) else f" of {len(text):,} characters"
    return f"a {type(value).__name__}{size}"


def schema_message(err) -> str:
    """A jsonschema ValidationError's message, which starts with the whole offending value, unless that value is long."""
    if len(err.message) <= 200:
        return err.message
    return f"{short_repr(err.instance)} does not satisfy {err.validator}: {short_repr(err.validator_value)}"


def warn_mesh(path, problem: str) -> None:
    """A MeshWarning naming `path` (attributed to the caller's caller)."""
    warnings.warn(MeshWarning(f"{display_path(path)}: {one_line(problem)}"), stacklevel=3)


def warn(message: str) -> None:
    """A warning a run's log shows as one line on stderr (`warning: ...`)."""
    import sys

    print(f"warning: {one_line(message)}", file=sys.stderr)
