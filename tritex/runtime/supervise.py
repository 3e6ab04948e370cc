"""The Snakemake child of `tritex run`: one run per folder, signals passed on, stale locks cleared, failures named.

Snakemake's lock (DIR/.snakemake/locks) outlives a run killed with SIGKILL, and then every later
run fails. Here the run holds an flock on DIR/.tritex-run.lock, shared with its guard process,
which the kernel frees when the last of them dies; a Snakemake lock found while no live process
works in DIR is stale and is removed with `snakemake --unlock`. The guard leads the run's process
group and is signalled when `tritex run` dies (Linux PR_SET_PDEATHSIG), so even a `kill -9` of
`tritex run` stops Snakemake and its jobs instead of orphaning them.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from tritex.runtime.atomic import open_in_place
from tritex.runtime.errors import ConfigError
from tritex.runtime.snakemake_runner import tool_env

# Set for the child: the Snakefile then reads no config.yaml of the folder, only --configfile.
ONLY_CONFIGFILE = "TRITEX_ONLY_CONFIGFILE"
LOCK_NAME = ".tritex-run.lock"
STOP_GRACE_S = 30.0  # how long a stopped Snakemake may take to cancel its jobs before they are killed


def child_env() -> dict:
    return tool_env(**{ONLY_CONFIGFILE: "1"})


@contextlib.contextmanager
def exclusive_use(out_dir: Path):
    """Hold DIR/.tritex-run.lock for the block (yields its fd); refuse if another run holds it, or if the
    lock's name is a link or a file with other names (its pid is written over it: `open_in_place`)."""
    import fcntl

    fd = open_in_place(out_dir / LOCK_NAME, root=out_dir)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
            raise ConfigError(f"{out_dir}: another tritex run (pid {holder}) is using this folder; wait for it or stop it") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield fd
    finally:
        os.close(fd)


_WORKFLOW_PROCESS = re.compile(rb"snakemake|(^|[\0/ ])tritex[\0 ]")


def _ancestors() -> set[int]:
    """This process and its parents (a shell that started `tritex run` in the folder is no worker)."""
    out, pid = set(), os.getpid()
    while pid > 1 and pid not in out:
        out.add(pid)
        try:
            pid = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            break
    return out


def workers_in(folder: Path) -> list[tuple[int, str]]:
    """(pid, command) of live Snakemake or tritex processes whose working directory is `folder`."""
    out = []
    mine = _ancestors()
    for entry in Path("/proc").glob("[0-9]*"):
        pid = int(entry.name)
        if pid in mine:
            continue
        try:
            if os.readlink(entry / "cwd") != str(folder):
                continue
            cmdline = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        if _WORKFLOW_PROCESS.search(cmdline):
            out.append((pid, cmdline.replace(b"\0", b" ").decode(errors="replace").strip()[:80]))
    return out


def unlock_if_stale(out_dir: Path, snakemake_base: list[str]) -> bool:
    """Remove Snakemake's lock on DIR if it is left over from a killed run; True if it did."""
    locks = out_dir / ".snakemake" / "locks"
    if not locks.is_dir() or not any(locks.iterdir()):
        return False
    workers = workers_in(out_dir)
    if workers:
        pid, what = workers[0]
        raise ConfigError(f"{out_dir}: locked by Snakemake, and process {pid} ({what}) still works there; wait for it or stop it")
    proc = subprocess.run([*snakemake_base, "--unlock"], env=child_env(), capture_output=True, text=True)
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or [f"exit {proc.returncode}"]
        raise RuntimeError(f"{out_dir}: could not remove the lock a killed run left ({tail[0]})")
    print(f"tritex run: {out_dir} was locked by a run that was killed; unlocked it", file=sys.stderr)
    return True


def _die_with_parent() -> None:
    """In the guard before exec: get SIGTERM when the parent dies (Linux), so a killed run stops."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def run_workflow(cmd: list[str], lock_fd: int, on_line=None) -> int:
    """Run Snakemake under a guard in a new process group; SIGINT and SIGTERM stop the whole group.

    The guard (`python -m tritex.runtime.supervise CMD`) leads the group, holds the folder's lock and is
    signalled when this process dies, even by SIGKILL. After a signal this process exits with
    128 + its number once the run has stopped. `on_line` gets every line the run prints
    (stdout and stderr together), for the progress line; without it the output is inherited.
    """
    piped = {"stdout": subprocess.PIPE, "stderr": subprocess.STDOUT, "text": True, "bufsize": 1} if on_line else {}
    guard = subprocess.Popen([sys.executable, "-m", "tritex.runtime.supervise", str(os.getpid()), *cmd], env=child_env(),
                             pass_fds=(lock_fd,), start_new_session=True, preexec_fn=_die_with_parent, **piped)
    received: list[int] = []

    def forward(signum, frame):
        received.append(signum)
        with contextlib.suppress(ProcessLookupError):
            guard.send_signal(signal.SIGTERM)

    previous = {s: signal.signal(s, forward) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        if on_line:
            for line in guard.stdout:
                on_line(line)
        code = guard.wait()
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    if received:
        name = signal.Signals(received[0]).name
        print(f"tritex run: stopped by {name}; the workflow and its jobs were stopped (rerun to continue)", file=sys.stderr)
        sys.exit(128 + received[0])
    return code


def guard(parent: int, cmd: list[str]) -> int:
    """Run `cmd` in this process group until it ends; on SIGTERM or SIGINT stop the group.

    Stopping sends the group SIGINT, as Ctrl-C in a terminal would: Snakemake cancels, and its
    jobs, which share the group, stop too (its own SIGTERM would wait for running jobs). What is
    left after STOP_GRACE_S is killed.
    """
    deadline: list[float] = []

    def stop(signum, frame):
        if not deadline:
            deadline.append(time.monotonic() + STOP_GRACE_S)
            os.killpg(0, signal.SIGINT)  # reaches this process too: `stop` then does nothing

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    child = subprocess.Popen(cmd)
    if os.getppid() != parent:  # the parent died before the death signal was armed
        stop(signal.SIGTERM, None)
    code = 1
    while True:
        try:
            code = child.wait(timeout=0.5)
            break
        except subprocess.TimeoutExpired:
            if deadline and time.monotonic() > deadline[0]:
                break
    if deadline:
        os.killpg(0, signal.SIGKILL)  # Snakemake or jobs that did not stop in time; ends this process too
    return code


def failure_message(out_dir: Path, code: int) -> str:
    """One line naming the failed job(s) and their logs, from Snakemake's log of this run."""
    logs = sorted((out_dir / ".snakemake" / "log").glob("*.snakemake.log"), key=lambda p: p.stat().st_mtime)
    text = logs[-1].read_text(errors="replace") if logs else ""
    failed, job_logs = [], []
    for match in re.finditer(r"^Error in rule (\S+?):\n((?:[ \t]+.*\n?)*)", text, re.M):
        rule, block = match.groups()  # the block: the indented lines under the header, nothing after
        wildcards = re.search(r"^\s+wildcards: (.+)$", block, re.M)
        log = re.search(r"^\s+log: (\S+)", block, re.M)
        job = f"{rule} ({wildcards.group(1)})" if wildcards else rule
        failed.append(f"job {job} failed, see {out_dir / log.group(1)}" if log else f"job {job} failed")
        if log:
            job_logs.append(out_dir / log.group(1))
    if not failed:
        where = f"; Snakemake's log: {logs[-1]}" if logs else ""
        return f"the workflow failed (exit {code}){where}"
    detail = _error_line(job_logs[0]) if job_logs else ""
    return f"the workflow failed (exit {code}): {'; '.join(dict.fromkeys(failed))}{detail}"


def _error_line(job_log: Path) -> str:
    """' (<the job log's last error line>)' when it has one, else ''."""
    try:
        lines = job_log.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    errors = [line for line in lines if ": error: " in line]
    return f" ({errors[-1].strip()})" if errors else ""

if __name__ == "__main__":
    sys.exit(guard(int(sys.argv[1]), sys.argv[2:]))
