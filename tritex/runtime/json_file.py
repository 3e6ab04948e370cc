"""Reading a JSON side file (a transform, a frame, a manifest, a record, a row of scores): one checked reader.

Python's json reads whatever a file holds: a list where an object belongs (then `.get` fails far from
the file), nesting past the recursion limit (RecursionError), an integer of thousands of digits
(ValueError about `sys.set_int_max_str_digits`), a file of gigabytes read whole. Here each of these is
one MeshError naming the file, checked before the caller looks at a field; the caller then checks the
fields it needs. Standard library only: the Snakefile's modules read chunk manifests with it.
"""

from __future__ import annotations

import json
import os
import stat

from tritex.runtime.errors import MeshError

# What tritex writes stays far below these: a few MB at most (the record of every result handed out),
# nested at most 6 levels, integers of at most 20 digits.
MAX_BYTES = 16 * 1024 * 1024
MAX_DEPTH = 64
MAX_INT_DIGITS = 100

_TYPE_NAMES = {dict: "a JSON object", list: "a list", str: "a string", int: "an integer", float: "a number",
               bool: "true or false", type(None): "null"}


class _LongInteger(ValueError):
    def __init__(self, digits: int):
        super().__init__(f"holds an integer of {digits:,} digits (at most {MAX_INT_DIGITS})")


def _integer(text: str) -> int:
    digits = len(text.lstrip("-"))
    if digits > MAX_INT_DIGITS:
        raise _LongInteger(digits)
    return int(text)


def depth(value) -> int:
    """How deeply lists and objects nest in `value` (a scalar is 0), walked without recursion."""
    deepest, stack = 0, [(value, 1)]
    while stack:
        item, level = stack.pop()
        children = item.values() if isinstance(item, dict) else item if isinstance(item, list) else None
        if children is None:
            continue
        deepest = max(deepest, level)
        stack.extend((child, level + 1) for child in children)
    return deepest


def read_json(path, expect: type = dict, what: str = "JSON file", max_bytes: int = MAX_BYTES, max_depth: int = MAX_DEPTH):
    """The JSON document in `path`, whose top level is an `expect`; anything else is one MeshError naming
    `path` and `what` it was read as. The size is checked from the open file before a byte is read."""

    def refuse(problem: str):
        return MeshError(path, f"cannot read {what}: {problem}")

    try:
        with open(path, "rb") as f:
            info = os.fstat(f.fileno())
            if not stat.S_ISREG(info.st_mode):
                raise refuse("not a regular file")
            if info.st_size > max_bytes:
                raise refuse(f"the file has {info.st_size:,} bytes, over the cap of {max_bytes:,}")
            data = f.read(max_bytes + 1)
    except FileNotFoundError:
        raise refuse("file not found") from None
    except IsADirectoryError:
        raise refuse("not a regular file") from None
    except OSError as exc:
        raise refuse(exc.strerror or type(exc).__name__) from None
    if len(data) > max_bytes:
        raise refuse(f"the file grew past the cap of {max_bytes:,} bytes while it was read")
    try:
        value = json.loads(data, parse_int=_integer)
    except _LongInteger as exc:
        raise refuse(str(exc)) from None
    except RecursionError:
        raise refuse(f"it nests deeper than {max_depth} levels") from None
    except UnicodeDecodeError:
        raise refuse("not UTF-8 text") from None
    except ValueError as exc:  # json.JSONDecodeError among them
        raise refuse(f"not valid JSON ({exc})") from None
    if depth(value) > max_depth:
        raise refuse(f"it nests deeper than {max_depth} levels")
    if not isinstance(value, expect):
        found = _TYPE_NAMES.get(type(value), type(value).__name__)
        raise refuse(f"expected {_TYPE_NAMES.get(expect, expect.__name__)} at the top level, found {found}")
    return value
