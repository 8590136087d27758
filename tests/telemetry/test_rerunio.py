"""The telemetry's threads off the cycle thread's real-time policy and CPU (hilbridge.rerunio)."""

from __future__ import annotations

import os
import threading

import pytest

from hilbridge import rerunio


def _in_thread(fn):
    out: list = []
    err: list = []

    def run():
        try:
            out.append(fn())
        except BaseException as e:  # noqa: BLE001 - handed to the test
            err.append(e)

    t = threading.Thread(target=run)
    t.start()
    t.join(10)
    if err:
        raise err[0]
    return out[0]


def _fifo_on_one_cpu() -> None:
    """What rt.setup_process gives the process's first thread: SCHED_FIFO 10 on one CPU."""
    try:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
    except (PermissionError, AttributeError) as err:
        pytest.skip(f"no SCHED_FIFO here ({err})")


@pytest.mark.parametrize("holds_interpreter, policy, priority", [(True, "FIFO", 1), (False, "OTHER", 0)])
def test_a_background_thread_leaves_the_real_time_priority_and_cpu(holds_interpreter, policy, priority):
    def probe():
        _fifo_on_one_cpu()
        rerunio.background_thread_settings(holds_interpreter=holds_interpreter)
        return os.sched_getscheduler(0), os.sched_getparam(0).sched_priority, os.sched_getaffinity(0)

    got_policy, got_priority, cpus = _in_thread(probe)
    assert (got_policy, got_priority) == (getattr(os, f"SCHED_{policy}"), priority)
    assert len(cpus) == min(os.cpu_count() or 1, len(os.sched_getaffinity(0)))


def test_the_threads_a_background_thread_starts_inherit_its_settings():
    # what rerun's own threads do when the recording stream is made in in_background_thread
    def probe():
        _fifo_on_one_cpu()

        def started_there():
            seen: list = []
            t = threading.Thread(target=lambda: seen.append(os.sched_getscheduler(0)))
            t.start()
            t.join()
            return seen[0]

        return rerunio.in_background_thread(started_there)

    assert _in_thread(probe) == os.SCHED_OTHER


def test_a_failure_in_the_background_thread_is_raised_to_the_caller():
    with pytest.raises(ValueError, match="no stream"):
        rerunio.in_background_thread(lambda: (_ for _ in ()).throw(ValueError("no stream")))
