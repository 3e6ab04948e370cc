"""The paper's protocol: average each metric within a category, then across categories."""

from __future__ import annotations

import math

import numpy as np


def average_by_category(rows: list[dict], metric_keys, category_key: str = "category") -> dict:
    """Average each metric within each category, then across categories.

    rows: one dict per evaluated pair, holding `category_key` and each metric. NaN values are
    skipped (a flat ground truth has no sharpness ratio). Returns
    {"per_category": {cat: {key: mean, ..., "n": rows}}, "overall": {key: mean of category means}}.
    A category whose values for a key are all NaN gives NaN there and is left out of the overall
    mean of that key.
    """
    metric_keys = list(metric_keys)
    if not rows:
        raise ValueError("no rows to average")
    groups: dict[str, list[dict]] = {}
    for i, row in enumerate(rows):
        if category_key not in row:
            raise ValueError(f"row {i} has no {category_key!r} key")
        missing = [k for k in metric_keys if k not in row]
        if missing:
            raise ValueError(f"row {i} (category {row[category_key]!r}) lacks metrics {missing}")
        groups.setdefault(str(row[category_key]), []).append(row)

    per_category = {}
    for cat in sorted(groups):
        entry = {}
        for k in metric_keys:
            values = np.array([float(r[k]) for r in groups[cat]])
            finite = values[~np.isnan(values)]
            entry[k] = float(finite.mean()) if len(finite) else math.nan
        entry["n"] = len(groups[cat])
        per_category[cat] = entry

    overall = {}
    for k in metric_keys:
        means = np.array([per_category[c][k] for c in per_category])
        finite = means[~np.isnan(means)]
        overall[k] = float(finite.mean()) if len(finite) else math.nan
    return {"per_category": per_category, "overall": overall}
