"""How big a parsed document really is: a value shared by reference counts once per place it appears.

A YAML alias and a pickle's memo both let a file of a few lines name one list from many places,
nested, so that it stands for billions of values while it holds a few dozen. Anything that walks
it (schema validation, copying, `str()`, an error message quoting it) pays for the billions. The
config and checkpoint readers count it here, in time proportional to what the file holds, and refuse
it above their cap before anything else looks at it.

Standard library only: the Snakefile's config module uses it.
"""

from __future__ import annotations


def expanded_values(value, limit: int) -> int:
    """The values under `value` (itself included) with every shared reference expanded, counted up to
    `limit + 1`; a reference cycle, or nesting past Python's recursion limit, counts as over the limit.
    Lists, tuples and dicts (keys and values) are walked; anything else is one value."""
    sizes: dict[int, int] = {}
    open_ids: set[int] = set()
    keep = []  # the walked containers stay alive, so no id is reused while `sizes` holds it

    def count(item) -> int:
        if not isinstance(item, (list, tuple, dict)):
            return 1
        key = id(item)
        if key in sizes:
            return sizes[key]
        if key in open_ids:
            return limit + 1
        open_ids.add(key)
        keep.append(item)
        total = 1
        for child in (x for pair in item.items() for x in pair) if isinstance(item, dict) else item:
            total = min(total + count(child), limit + 1)
            if total > limit:
                break
        open_ids.discard(key)
        sizes[key] = total
        return total

    try:
        return count(value)
    except RecursionError:
        return limit + 1
