"""The submitting Snakemake keeps one pending scheduler wake-up (tritex.runtime.scheduler_timers)."""

import threading
import time

from snakemake.scheduling.job_scheduler import JobScheduler

from tritex.runtime.scheduler_timers import one_pending_timer


class Original:
    """Snakemake 9.27's method as it is: a new timer every call."""

    def __init__(self):
        self._open_jobs = threading.Semaphore(0)

    def _schedule_reevalutation(self, delay):
        threading.Timer(delay, lambda: self._open_jobs.release()).start()


def wake_ups(scheduler, calls=50, delay=0.2) -> int:
    for _ in range(calls):
        scheduler._schedule_reevalutation(delay)
    time.sleep(delay + 0.3)
    count = 0
    while scheduler._open_jobs.acquire(blocking=False):
        count += 1
    return count


def test_fifty_passes_leave_one_wake_up_where_snakemake_leaves_fifty():
    assert wake_ups(Original()) == 50

    class Patched(Original):
        pass

    assert one_pending_timer(Patched) is True
    assert one_pending_timer(Patched) is False  # already replaced
    assert wake_ups(Patched()) == 1
    assert wake_ups(Patched()) == 1  # and again once the first has fired


def test_the_pinned_snakemake_has_the_method_it_replaces():
    class Scheduler(JobScheduler):
        pass

    assert one_pending_timer(Scheduler) is True
    assert one_pending_timer(type("Other", (), {})) is False
