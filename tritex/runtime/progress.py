"""One progress line for `tritex run`: Snakemake's log folded into jobs done of the total and the stages running,
and for a chunked run (tritex.runtime.batch) the targets scored of all and the time left.

Snakemake prints a screenful per job; a person running one command wants to see how far it got.
The full log goes to a file, the terminal gets one line (rewritten in place on a terminal, a new
line per change otherwise), and a failure prints the end of the log, where Snakemake names the
rule that failed and its log file.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from collections import Counter, deque
from pathlib import Path

from tritex.runtime.atomic import open_new
from tritex.runtime.batch import read_manifest
from tritex.runtime.errors import MeshError

JOB_START = re.compile(r"^(?:local)?(?:rule|checkpoint) (\w+):$")
JOB_ID = re.compile(r"^\s+jobid: (\d+)$")
JOB_DONE = re.compile(r"^Finished jobid: (\d+)")
JOB_OUTPUT = re.compile(r"^\s+output: (\S+)")
# A chunk of transfers: its targets are done (textured, or failed) once it is (results/chunks/transfer-METHOD/K.json).
TRANSFER_CHUNK = re.compile(r"^results/chunks/transfer-[\w.-]+/\d+\.json$")
STEPS = re.compile(r"^(\d+) of (\d+) steps \(\d+%\) done")
PLANNED = re.compile(r"^total\s+(\d+)$")
PASS_THROUGH = re.compile(r"^(warning:|Nothing to be done)")  # lines a person must see as they are
FAILURE_TAIL = 40


def duration(seconds: float) -> str:
    """A time left as a person says it: 40 s, 12 min, 2 h 5 min."""
    seconds = max(0, round(seconds))
    if seconds < 60:
        return f"{seconds} s"
    if seconds < 3600:
        return f"{round(seconds / 60)} min"
    return f"{seconds // 3600} h {round(seconds % 3600 / 60)} min"


class Progress:
    """Reads Snakemake's log line by line and keeps the jobs done, the total and the running stages.

    With `workdir` and `targets` (the run's number of targets), each finished chunk of transfers is
    read from its manifest: the targets done (textured or failed) of all, and the time left at the
    rate so far."""

    def __init__(self, workdir=None, targets: int = 0, clock=time.monotonic):
        self.done = 0
        self.total = 0
        self.running: dict[str, str] = {}  # jobid -> rule
        self._rule = None
        self._output = None
        self.outputs: dict[str, str] = {}  # jobid -> its first output
        self.workdir = Path(workdir) if workdir else None
        self.targets = int(targets)
        self.finished: set[str] = set()  # targets of finished transfer chunks
        self.failed: set[str] = set()
        self.clock = clock
        self.started = clock()

    def feed(self, line: str) -> bool:
        """Take one log line; True when the progress line changed."""
        line = line.rstrip("\n")
        before = self.line()
        if m := JOB_START.match(line):
            self._rule, self._output = m.group(1), None
        elif (m := JOB_OUTPUT.match(line)) and self._rule:
            self._output = m.group(1).rstrip(",")
        elif (m := JOB_ID.match(line)) and self._rule:
            self.running[m.group(1)] = self._rule
            if self._output:
                self.outputs[m.group(1)] = self._output
            self._rule = None
        elif m := JOB_DONE.match(line):
            self.running.pop(m.group(1), None)
            self._count_targets(self.outputs.pop(m.group(1), ""))
        elif m := STEPS.match(line):
            self.done, self.total = int(m.group(1)), int(m.group(2))
        elif (m := PLANNED.match(line)) and not self.done:
            self.total = int(m.group(1))
        return self.line() != before

    def _count_targets(self, output: str) -> None:
        if not (self.workdir and self.targets and TRANSFER_CHUNK.match(output)):
            return
        try:
            items = read_manifest(self.workdir / output)["items"]
        except MeshError:
            return  # a progress line never stops a run
        for item in items:
            self.finished.add(item["target"])
            if item["status"] in ("failed", "skipped"):
                self.failed.add(item["target"])

    def targets_part(self) -> str:
        """", 1,250/10,000 targets (3 failed), about 2 h 5 min left" once a chunk of transfers is done."""
        if not self.finished:
            return ""
        done = min(len(self.finished), self.targets)
        left = (self.clock() - self.started) / done * (self.targets - done)
        failed = f" ({len(self.failed)} failed)" if self.failed else ""
        return f", {done:,}/{self.targets:,} targets{failed}" + (f", about {duration(left)} left" if done < self.targets else "")

    def line(self) -> str:
        stages = Counter(self.running.values())
        running = ", ".join(f"{rule} x{n}" if n > 1 else rule for rule, n in sorted(stages.items()))
        head = f"[{self.done}/{self.total} jobs done{self.targets_part()}]"
        if running:
            return f"{head} running: {running}"
        return head if self.total and self.done == self.total else f"{head} waiting"


class Follower:
    """Folds a Snakemake run's output into one progress line on `out`, the full text into `log_path`."""

    def __init__(self, log_path, out=None, workdir=None, targets: int = 0):
        self.out = out or sys.stderr
        self.log_path = Path(log_path)
        self.log = open_new(self.log_path, root=workdir)  # never through a link at its name or among its folders
        self.progress = Progress(workdir, targets)
        self.tty = self.out.isatty()
        self.tail: deque[str] = deque(maxlen=FAILURE_TAIL)

    def feed(self, line: str) -> None:
        self.log.write(line)
        self.tail.append(line)
        if PASS_THROUGH.match(line):
            self.out.write(("\r\033[K" if self.tty else "") + line)
        if self.progress.feed(line):
            self.out.write(("\r\033[K" if self.tty else "") + self.progress.line() + ("" if self.tty else "\n"))
        self.out.flush()

    def finish(self, returncode: int) -> None:
        """Close the log; on failure print its last lines, where Snakemake names the failed rule."""
        self.log.close()
        if self.tty:
            self.out.write("\n")
        if returncode != 0:
            self.out.write("".join(self.tail))
        self.out.write(f"full log: {self.log_path}\n")


def follow(cmd: list[str], log_path, env=None, out=None) -> subprocess.CompletedProcess:
    """Run `cmd` (a Snakemake command line) with its output in `log_path` and one progress line on
    `out` (stderr), like `subprocess.run`. On failure the last lines of the log are printed too."""
    follower = Follower(log_path, out)
    with subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1) as proc:
        for line in proc.stdout:
            follower.feed(line)
    follower.finish(proc.returncode)
    return subprocess.CompletedProcess(cmd, proc.returncode)


def stage_bar(iterable, desc: str, total: int | None = None):
    """tqdm over a long stage's steps, written to stderr (the rule's log) at most every 5 s, so a
    log of a stage still running says how far it got."""
    from tqdm import tqdm

    return tqdm(iterable, desc=desc, total=total, file=sys.stderr, mininterval=5.0, ncols=100, ascii=True)
