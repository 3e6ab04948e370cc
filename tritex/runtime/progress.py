"""One progress line for `tritex run`: Snakemake's log folded into jobs done of the total and the stages running.

Snakemake prints a screenful per job; a person running one command wants to see how far it got.
The full log goes to a file, the terminal gets one line (rewritten in place on a terminal, a new
line per change otherwise), and a failure prints the end of the log, where Snakemake names the
rule that failed and its log file.
"""

from __future__ import annotations

import re
import subprocess
import sys
from collections import Counter, deque
from pathlib import Path

JOB_START = re.compile(r"^(?:local)?(?:rule|checkpoint) (\w+):$")
JOB_ID = re.compile(r"^\s+jobid: (\d+)$")
JOB_DONE = re.compile(r"^Finished jobid: (\d+)")
STEPS = re.compile(r"^(\d+) of (\d+) steps \(\d+%\) done")
PLANNED = re.compile(r"^total\s+(\d+)$")
PASS_THROUGH = re.compile(r"^(warning:|Nothing to be done)")  # lines a person must see as they are
FAILURE_TAIL = 40


class Progress:
    """Reads Snakemake's log line by line and keeps the jobs done, the total and the running stages."""

    def __init__(self):
        self.done = 0
        self.total = 0
        self.running: dict[str, str] = {}  # jobid -> rule
        self._rule = None

    def feed(self, line: str) -> bool:
        """Take one log line; True when the progress line changed."""
        line = line.rstrip("\n")
        before = self.line()
        if m := JOB_START.match(line):
            self._rule = m.group(1)
        elif (m := JOB_ID.match(line)) and self._rule:
            self.running[m.group(1)] = self._rule
            self._rule = None
        elif m := JOB_DONE.match(line):
            self.running.pop(m.group(1), None)
        elif m := STEPS.match(line):
            self.done, self.total = int(m.group(1)), int(m.group(2))
        elif (m := PLANNED.match(line)) and not self.done:
            self.total = int(m.group(1))
        return self.line() != before

    def line(self) -> str:
        stages = Counter(self.running.values())
        running = ", ".join(f"{rule} x{n}" if n > 1 else rule for rule, n in sorted(stages.items()))
        head = f"[{self.done}/{self.total} jobs done]"
        if running:
            return f"{head} running: {running}"
        return head if self.total and self.done == self.total else f"{head} waiting"


class Follower:
    """Folds a Snakemake run's output into one progress line on `out`, the full text into `log_path`."""

    def __init__(self, log_path, out=None):
        self.out = out or sys.stderr
        self.log_path = Path(log_path)
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self.log = open(self.log_path, "w")
        self.progress = Progress()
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
