"""At most one pending wake-up of Snakemake's job scheduler, instead of one more after every pass.

Snakemake 9.27's `JobScheduler` ends every scheduling pass by starting a `threading.Timer` of the
rate limiter's timespan (`--max-jobs-per-timespan`, 100/1s by default) that wakes the scheduler for
another pass. A pass woken by that timer starts the next timer, and a pass woken by a finished job
starts one more, so after N finished jobs about N timers fire every second: in the demo, while its
train job ran late in the run, the submitting Snakemake held about 100 threads and used 13-15 % of a
core (its utime and stime, sampled every 10 s), taken from the job on a 2-core machine. One pending
timer wakes the scheduler within one timespan of any pass, which is all the rate limit needs.

The Snakefile applies this to its own process (the submitting Snakemake); jobs never import it.
"""

from __future__ import annotations

import threading


def one_pending_timer(scheduler_class) -> bool:
    """Replace `scheduler_class._schedule_reevalutation` (sic, Snakemake's name) by one that keeps at
    most one live timer per scheduler. False when the class has no such method (another Snakemake
    version: left as it is) or it is already replaced."""
    original = getattr(scheduler_class, "_schedule_reevalutation", None)
    if original is None or getattr(original, "one_pending_timer", False):
        return False

    def schedule_reevaluation(self, delay) -> None:
        pending = getattr(self, "_pending_reevaluation", None)
        if pending is not None and pending.is_alive():
            return
        timer = threading.Timer(delay, self._open_jobs.release)
        timer.daemon = True
        self._pending_reevaluation = timer
        timer.start()

    schedule_reevaluation.one_pending_timer = True
    scheduler_class._schedule_reevalutation = schedule_reevaluation
    return True
