"""A benchmark's report and results file, from the tables it hands over as named rows.

Every benchmark writes `results/bench/<name>.md` (its report: headings and prose around its tables),
`<name>.csv` and PNG plots there, and prints the report; `run_all.py` collects them into
`results/bench/README.md`. Each table is a `Table`: named rows, formatted once (`fmt_rows` digits).
The report shows them as markdown, and the results file benchmarks/results/<name>.json, from which
benchmarks/render_readme.py renders README.md's figures, stores each by its name cell for cell as
the report shows it: `tables: {NAME: {"columns": [...], "rows": [[cell, ...], ...]}}`.

Every results file also records `meta["calibration"]`, the figure of benchmarks/calibrate.py's fixed
workload measured in the same process run (`calibration`, once per process): a benchmark that quotes
its times as multiples of it (`times_calibration`) measures it first thing, the others when their
results file is written; either way it is the same run on the same machine as the figures beside it.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from benchenv import BENCH_DIR, REPO, RESULTS_DIR
from calibrate import calibrate, cpu_model, describe
from tritex.runtime.atomic import write_bytes_atomic

_CALIBRATION: dict = {}


def calibration() -> dict:
    """This process's calibration (`calibrate.calibrate`, 2 threads), measured at the first call: the
    run's times divided by it carry to other machines."""
    if not _CALIBRATION:
        _CALIBRATION.update(calibrate(2))
    return dict(_CALIBRATION)


def times_calibration(seconds: float) -> float:
    """`seconds` as a multiple of this run's calibration figure (the "× calibration" columns)."""
    return seconds / calibration()["seconds"]


def fmt_rows(rows: list[dict], digits: dict | None = None) -> list[dict]:
    """Round floats for display (default 3 significant-ish decimals)."""
    digits = digits or {}
    out = []
    for r in rows:
        o = {}
        for k, v in r.items():
            if isinstance(v, float):
                d = digits.get(k)
                o[k] = "nan" if np.isnan(v) else (f"{v:.{d}f}" if d is not None else f"{v:.4g}")
            else:
                o[k] = v
        out.append(o)
    return out


def _cell(value) -> str:
    """A cell as the markdown shows it: floats left by `fmt_rows` at 4 significant digits, None empty."""
    if isinstance(value, float):
        return f"{value:.4g}"
    return "" if value is None else str(value)


class Table:
    """Named rows, as a report shows them and its results file stores them.

    `name` is the table's key in the results file (README.md's blocks name it:
    `<!-- bench:BENCHMARK.NAME:start -->`); `columns` default to the first row's keys; floats are
    rounded by `digits` (`fmt_rows`); `right` names the columns the markdown aligns right."""

    def __init__(self, name: str, rows: list[dict], columns=None, digits: dict | None = None, right=()):
        self.name = name
        self.rows = list(rows)
        self.columns = list(columns or (self.rows[0] if self.rows else []))
        self.right = set(right)
        self.cells = [[_cell(r.get(c)) for c in self.columns] for r in fmt_rows(self.rows, digits)]

    def markdown(self) -> str:
        if not self.rows:
            return "(no rows)\n"
        out = ["| " + " | ".join(self.columns) + " |", "|" + "".join("---:|" if c in self.right else "---|" for c in self.columns)]
        out += ["| " + " | ".join(row) + " |" for row in self.cells]
        return "\n".join(out) + "\n"

    def result(self) -> dict:
        """The results file's entry: the columns and every row's cells, as the markdown shows them."""
        return {"columns": list(self.columns), "rows": [[cell.strip() for cell in row] for row in self.cells]}


def table(rows: list[dict], columns=None, digits: dict | None = None) -> str:
    """Markdown of rows the results file does not keep (the machine, a rounded view of a stored table)."""
    return Table("", rows, columns, digits).markdown()


def render(blocks, sep: str = "\n") -> str:
    """A report's markdown: its blocks (headings and prose as text, `Table`s as markdown) joined by `sep`."""
    return sep.join(b.markdown() if isinstance(b, Table) else b for b in blocks)


def write_csv(path, rows: list[dict], columns=None) -> None:
    columns = list(columns or (rows[0] if rows else []))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    write_bytes_atomic(path, buf.getvalue().encode())


def write_report(out_dir, name: str, blocks: list, csv_rows: dict[str, list[dict]] | None = None,
                 values: dict | None = None, quick: bool = False, sep: str = "\n", stored=()) -> Path:
    """results/bench/<name>.md (printed too): `blocks`, headings and prose as text and `Table`s, joined by
    `sep`; one CSV per entry of `csv_rows` (<name>.csv or <name>_<key>.csv); and the results file
    (`write_results`) of the report's tables and `values`. `stored`: tables the results file keeps that
    the report does not show as they are (it shows a rounded `table` of the same rows, or nothing)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    markdown = render(blocks, sep)
    path = out_dir / f"{name}.md"
    write_bytes_atomic(path, markdown.encode())
    for key, rows in (csv_rows or {}).items():
        if rows:
            write_csv(out_dir / (f"{name}.csv" if key == "" else f"{name}_{key}.csv"), rows)
    write_results(name, [*(b for b in blocks if isinstance(b, Table)), *stored], values, quick=quick, out_dir=out_dir)
    print(markdown, flush=True)
    return path


def print_report(name: str, blocks: list, values: dict | None = None, sep: str = "\n") -> None:
    """The report of a benchmark that only prints it (run_all.py saves what it prints as <name>.md); its
    results file is written only where run_all.py names the folder (TRITEX_BENCH_RESULTS), so a run of
    the script by hand replaces no committed figure."""
    print(render(blocks, sep), flush=True)
    if os.environ.get("TRITEX_BENCH_RESULTS"):
        write_results(name, [b for b in blocks if isinstance(b, Table)], values)


def write_results(name: str, tables=(), values: dict | None = None, quick: bool = False, out_dir=None) -> Path:
    """benchmarks/results/<name>.json: `tables` (each `Table` under its name, cells as the report shows
    them; a table without rows is left out), `values` (figures README.md's sentences quote) and where
    they come from (machine, date, load, command line, git commit, this run's calibration). A --quick
    run writes to <out_dir>/results/ instead: tiny runs never replace the committed figures."""
    stored = {}
    for t in tables:
        if t.name in stored:
            raise ValueError(f"{name}: two tables named {t.name!r}")
        if t.rows:
            stored[t.name] = t.result()
    machine = machine_description()
    command = " ".join(["benchmarks/" + Path(sys.argv[0]).name, *sys.argv[1:]])
    command = command.replace(str(REPO) + "/", "")  # the checkout's own paths, relative
    command = " ".join("<scratch folder>" if word.startswith("/") else word for word in command.split(" "))
    doc = {
        "benchmark": name,
        "source": f"measured by {command}",
        "meta": {
            "date": time.strftime("%Y-%m-%d"),
            "cpu": machine["cpu"],
            "machine": f"{machine['cpu']}, {machine['cores (visible / usable)']} cores, {machine['ram_gb']} GB RAM, torch {machine['torch']}",
            "load_average": machine["load average (1, 5, 15 min)"],
            "command": command,
            "git_commit": machine["tritex"],
            "calibration": calibration(),
        },
        "tables": stored,
        "values": values or {},
    }
    folder = Path(out_dir or BENCH_DIR) / "results" if quick else RESULTS_DIR
    if os.environ.get("TRITEX_BENCH_RESULTS"):  # run_all.py: --quick runs, and the scripts that only print
        folder = Path(os.environ["TRITEX_BENCH_RESULTS"])
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.json"
    write_bytes_atomic(path, (json.dumps(doc, indent=1, sort_keys=True, default=float) + "\n").encode())
    return path


def machine_description() -> dict:
    """CPU model, cores, RAM, library versions, date and load: the context of every figure."""
    import torch

    cpu = cpu_model()
    mem_gb = float("nan")
    with contextlib.suppress(OSError, StopIteration):
        kb = next(int(l.split()[1]) for l in Path("/proc/meminfo").read_text().splitlines() if l.startswith("MemTotal:"))
        mem_gb = kb / 1024**2
    commit = ""
    with contextlib.suppress(OSError, subprocess.SubprocessError):
        commit = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    import tritex

    return {
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "cpu": cpu,
        "cores (visible / usable)": f"{os.cpu_count()} / {len(os.sched_getaffinity(0))}",
        "ram_gb": f"{mem_gb:.1f}",
        "load average (1, 5, 15 min)": " ".join(f"{x:.2f}" for x in os.getloadavg()),
        "python": platform.python_version(),
        "torch": f"{torch.__version__} ({torch.get_num_threads()} threads default, cuda {torch.cuda.is_available()})",
        "numpy": np.__version__,
        "tritex": f"{tritex.__version__} (git {commit or 'unknown'})",
        "os": platform.platform(),
    }


def machine_markdown() -> str:
    """The machine section of a report: `machine_description` and this run's calibration."""
    items = machine_description() | {"calibration (benchmarks/calibrate.py)": describe(calibration())}
    return table([{"item": k, "value": v} for k, v in items.items()])
