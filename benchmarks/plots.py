"""The benchmarks' PNG plots: lines over shared x values, grouped bars."""

from __future__ import annotations

import io

import numpy as np

from tritex.runtime.atomic import write_bytes_atomic


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path) -> None:
    plt = _pyplot()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    write_bytes_atomic(path, buf.getvalue())


def plot_lines(path, x, series: dict[str, list[float]], xlabel: str, ylabel: str, title: str,
               logx: bool = False, logy: bool = False) -> None:
    """One line per series over the same x values (NaN points are skipped)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, ys in series.items():
        ys = np.asarray(ys, np.float64)
        keep = ~np.isnan(ys)
        ax.plot(np.asarray(x)[keep], ys[keep], marker="o", label=label)
    from matplotlib.ticker import ScalarFormatter

    if logx:
        ax.set_xscale("log")
        ax.xaxis.set_major_formatter(ScalarFormatter())
    if logy:
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(ScalarFormatter())
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save(fig, path)


def plot_bars(path, groups: list[str], series: dict[str, list[float]], ylabel: str, title: str, horizontal: bool = False) -> None:
    """Grouped bars: one group per entry of `groups`, one bar per series."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(max(5, 1.2 * len(groups) * max(1, len(series)) / 2), 4))
    width = 0.8 / max(1, len(series))
    pos = np.arange(len(groups))
    for i, (label, ys) in enumerate(series.items()):
        if horizontal:
            ax.barh(pos + i * width, ys, height=width, label=label)
        else:
            ax.bar(pos + i * width, ys, width=width, label=label)
    ticks = pos + width * (len(series) - 1) / 2
    if horizontal:
        ax.set_yticks(ticks, groups)
        ax.set_xlabel(ylabel)
    else:
        ax.set_xticks(ticks, groups, rotation=20, ha="right")
        ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3, axis="x" if horizontal else "y")
    if len(series) > 1:
        ax.legend(fontsize=8)
    _save(fig, path)
