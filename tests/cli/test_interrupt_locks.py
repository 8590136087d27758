"""A signal never leaves a lock of threading or queue held (hilbridge.experiment.interrupt).

A ``KeyboardInterrupt`` raised by a signal handler the instant a Python-level ``__enter__`` has
taken its lock (Condition.__enter__, under every Queue.get and put) leaves the lock held for good:
in one process the demo then froze in its shutdown, every thread waiting for the emulated drives'
queue. With :func:`interrupt.sigterm_raises` the signal is delivered again once the main thread is
out of that code; these tests check that it still comes, and that no lock is left behind.
"""

from __future__ import annotations

import os
import queue
import random
import signal
import sys
import threading
import time

import pytest

from hilbridge.experiment import interrupt

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals and timers")


def _frame_in(path: str):
    """A frame whose code claims to be in ``path`` (as the interrupted frame would be)."""
    ns: dict = {"sys": sys}
    exec(compile("def here():\n    return sys._getframe()\n", path, "exec"), ns)  # noqa: S102
    return ns["here"]()


def test_locking_code_is_recognised_and_waits_are_not():
    assert interrupt.in_locking_code(_frame_in(threading.__file__))
    assert interrupt.in_locking_code(_frame_in(queue.__file__))
    assert not interrupt.in_locking_code(sys._getframe())
    assert not interrupt.in_locking_code(None)
    # a blocking wait is interruptible by design (its finally restores the lock)
    ns: dict = {"sys": sys}
    exec(compile("def wait():\n    return sys._getframe()\n", threading.__file__, "exec"), ns)  # noqa: S102
    assert not interrupt.in_locking_code(ns["wait"]())


def _handler_frame_over(path: str):
    """A frame of the interrupt module's own code whose caller is in ``path``: a handler running
    over locking code, as the interpreter passes it to a second signal's handler."""
    ns: dict = {"sys": sys}
    exec(compile("def handler():\n    return sys._getframe()\n", interrupt.__file__, "exec"), ns)  # noqa: S102
    exec(compile("def locked():\n    return handler()\n", path, "exec"), ns)  # noqa: S102
    return ns["locked"]()


def test_a_signal_that_interrupts_a_handler_is_judged_on_the_code_the_handler_interrupted():
    # seen in CI: the retry timer's SIGALRM fired while a handler that had deferred (inside
    # Condition.__enter__) was still running; judged on the handler's own frame it raised through
    # both handlers into __enter__, and the queue's lock was left held
    over_lock = _handler_frame_over(threading.__file__)
    assert over_lock.f_code.co_filename == interrupt.__file__
    assert interrupt.in_locking_code(over_lock)
    assert not interrupt.in_locking_code(_handler_frame_over(__file__))


def test_a_signal_in_locking_code_is_raised_a_moment_later_outside_it():
    with interrupt.sigterm_raises():
        # the handler as the interpreter would call it, the main thread inside threading.py
        assert interrupt.raise_when_safe(signal.SIGTERM, _frame_in(threading.__file__)) is None
        t0 = time.monotonic()
        with pytest.raises(interrupt.Terminated):
            while time.monotonic() - t0 < 2.0:
                time.sleep(0.0005)
        assert time.monotonic() - t0 < 0.5


def test_a_deferred_signal_meets_the_handler_in_place_when_it_is_delivered_again():
    # deferred and then the block ends in a deferring block: noted there, not raised
    got: list[int] = []
    with interrupt.sigterm_raises():
        interrupt.raise_when_safe(signal.SIGINT, _frame_in(queue.__file__))
        previous = signal.signal(signal.SIGINT, lambda n, _f: got.append(n))
        try:
            t0 = time.monotonic()
            while not got and time.monotonic() - t0 < 2.0:
                time.sleep(0.0005)
        finally:
            signal.signal(signal.SIGINT, previous)
    assert got == [signal.SIGINT]


def test_signals_under_queue_traffic_leave_no_lock_held():
    """The main thread puts and gets on a queue that another thread also waits on (as the drives'
    receive thread does) while SIGTERMs come at random instants: every one is raised, and after
    each the queue's lock is free and the other thread still gets its items."""
    q: queue.Queue[int] = queue.Queue()
    got = []
    stop = threading.Event()

    def other() -> None:
        while not stop.is_set():
            try:
                got.append(q.get(True, 0.01))
            except queue.Empty:
                pass

    t = threading.Thread(target=other, daemon=True)
    t.start()
    rng = random.Random(7)
    raised = 0
    try:
        with interrupt.sigterm_raises():
            for _ in range(150):
                killer = threading.Timer(rng.uniform(0.0, 0.003), os.kill, (os.getpid(), signal.SIGTERM))
                try:
                    killer.start()
                    end = time.monotonic() + 2.0
                    while time.monotonic() < end:
                        q.put(1)
                        try:
                            q.get_nowait()
                        except queue.Empty:
                            pass
                except interrupt.Terminated:
                    raised += 1
                killer.join()
                assert q.mutex.acquire(timeout=1.0), "the queue's lock was left held"
                q.mutex.release()
        assert raised == 150
        q.put(2)
        end = time.monotonic() + 2.0
        while 2 not in got[-3:] and time.monotonic() < end:
            time.sleep(0.001)
        assert 2 in got[-3:], "the other thread no longer gets from the queue"
    finally:
        stop.set()
        t.join(2.0)
