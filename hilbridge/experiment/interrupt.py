"""Ctrl-C and SIGTERM: stop within a second, leave the drives safe, keep everything already done.

SIGINT raises ``KeyboardInterrupt`` (Python's default); with :func:`sigterm_raises` SIGTERM raises
:class:`Terminated`, a ``KeyboardInterrupt`` too, so that every path that keeps the data and puts
the drives in the safe state on Ctrl-C does the same on SIGTERM (the exit code differs: 130 / 143).

The laws run in parallel worker processes (the demo) need more than that, and
:func:`run_in_workers` does it:

- the parent does not raise on a signal while it waits: it notes it and tells every worker
  through a shared event, so a SIGTERM sent to the parent alone stops the workers too (a Ctrl-C
  in a terminal reaches every process of the group anyway);
- a worker turns the first signal during a law into ``KeyboardInterrupt`` (the law ends, its
  drives are left safe, the recorded rows go back to the parent as the exception's
  ``hilbridge_partial``), ignores any later one (a second Ctrl-C does not cut the drives'
  shutdown short nor print a traceback) and ignores signals between laws; a law not yet
  started when the stop comes is not started;
- the parent collects what each worker sends back (finished laws complete, the interrupted ones
  up to the interrupt) before it raises the interrupt to its caller.
"""

from __future__ import annotations

import _thread
import contextlib
import multiprocessing
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from typing import Any

from hilbridge.busopen import one_line_warnings

_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where SIGINT raises ``KeyboardInterrupt``."""


def interrupt_for(signum: int) -> KeyboardInterrupt:
    """The exception that stands for ``signum`` (SIGTERM: :class:`Terminated`)."""
    return Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()


def exit_code(exc: KeyboardInterrupt) -> int:
    """128 + the signal number, as a shell reports a process killed by it: 143 SIGTERM, 130 SIGINT."""
    return 128 + (signal.SIGTERM if isinstance(exc, Terminated) else signal.SIGINT)


def describe(exc: BaseException) -> str:
    """How an interrupt is named in messages and stop reasons."""
    return "SIGTERM" if isinstance(exc, Terminated) else "Ctrl-C (SIGINT)"


# An exception raised by a signal handler lands at whatever bytecode the main thread is at. Inside
# the locking code of threading and queue (Python-level __enter__, notify, put, get) it can leave a
# lock held for good: a ``with`` whose __enter__ is Python code is not atomic against it (CPython
# issue 29988). In one process the emulated drives' queue is touched by the master's thread every
# cycle (inline delivery), and a SIGTERM landing there once froze the demo in its shutdown, every
# thread waiting for the queue's mutex. There, the signal is delivered again RETRY_S later instead.
_LOCKING_FILES = frozenset({threading.__file__, queue.__file__})
# ... except in a blocking wait, which Python makes interruptible and which undoes itself on the
# way out (Condition.wait's finally); deferring there would hold Ctrl-C for the whole wait
_INTERRUPTIBLE = frozenset({"wait", "wait_for", "join", "_wait_for_tstate_lock"})
RETRY_S = 0.002
_retry: list[int] = []  # the signal to deliver again when the timer fires


def in_locking_code(frame: Any) -> bool:
    """The main thread, interrupted at ``frame``, is inside threading's or queue's own code outside
    a blocking wait: an exception raised there may leave a lock held.

    A frame of this module's own handlers is passed over: a signal can interrupt a handler (the
    retry timer's SIGALRM fired while a handler that deferred was still running, a loaded
    machine), and the code the first one interrupted is what decides. Judged on the handler's
    frame, the second signal raised through both handlers into the locking code below them and
    left a queue's lock held (seen in CI: ``tests/cli/test_interrupt_locks.py``)."""
    while frame is not None and frame.f_code.co_filename == __file__:
        frame = frame.f_back
    code = frame.f_code if frame is not None else None
    return code is not None and code.co_filename in _LOCKING_FILES and code.co_name not in _INTERRUPTIBLE


def _redeliver(_signum: int, frame: Any) -> None:
    # SIGALRM of the retry timer: the pending signal through whatever handler is in place now
    # (Python's, a worker's, a deferring one), as if it had come just now
    if not _retry:
        return
    signum = _retry.pop()
    handler = signal.getsignal(signum)
    if callable(handler):
        handler(signum, frame)
    else:  # SIG_DFL or SIG_IGN by now: what the process would have done with the signal
        signal.raise_signal(signum)


def raise_when_safe(signum: int, frame: Any) -> None:
    """Raise the interrupt for ``signum`` (:func:`interrupt_for`), unless ``frame`` is in locking
    code (:func:`in_locking_code`): then the signal is delivered again ``RETRY_S`` later."""
    if in_locking_code(frame):
        _deliver_later(signum)
        return
    raise interrupt_for(signum)


def _deliver_later(signum: int) -> None:
    # the signal again in RETRY_S (one pending at a time: a second one meanwhile is the same stop)
    if not _retry:
        _retry.append(signum)
        signal.signal(signal.SIGALRM, _redeliver)  # left in place: a timer may still fire later
        signal.setitimer(signal.ITIMER_REAL, RETRY_S)


@contextlib.contextmanager
def sigterm_raises() -> Iterator[None]:
    """SIGTERM raises :class:`Terminated` and SIGINT ``KeyboardInterrupt`` in the main thread within
    the block, neither inside the locking code of threading or queue (see :func:`raise_when_safe`)."""
    previous = {s: signal.signal(s, raise_when_safe) for s in _SIGNALS}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


@contextlib.contextmanager
def deferred(*, reraise: bool = True) -> Iterator[None]:
    """SIGINT and SIGTERM wait until the block is over (the drives' shutdown, writing the outputs:
    work an interrupt must not cut in half). With ``reraise`` the first signal received in the
    block is raised when it ends normally; without, it is dropped (the caller is stopping anyway).
    Outside the main thread (where Python cannot set handlers) the block runs as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list[int] = []
    previous = {s: signal.signal(s, lambda signum, _frame: got.append(signum)) for s in _SIGNALS}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    if got and reraise:
        signal.raise_signal(got[0])  # through the handler in place again (Python's, a worker's, ...)


# --- worker processes ---------------------------------------------------------------------------
_stop: Any = None  # in a worker: the pool's stop event; _signum: the signal the parent got
_signum: Any = None
_armed = False  # in a worker: a law is running and has not been interrupted yet


def _worker_signal(signum: int, frame: Any) -> None:
    global _armed
    if _armed:
        if in_locking_code(frame):
            _deliver_later(signum)  # still armed
            return
        _armed = False  # one interrupt per law: later signals do not cut its shutdown short
        raise interrupt_for(signum)


def _watch_stop() -> None:
    _stop.wait()
    _thread.interrupt_main(_signum.value or signal.SIGINT)  # through _worker_signal, in the main thread


def _worker_init(stop: Any, signum: Any) -> None:
    global _stop, _signum
    _stop, _signum = stop, signum
    one_line_warnings("hilbridge")
    for s in _SIGNALS:
        signal.signal(s, _worker_signal)
    threading.Thread(target=_watch_stop, name="hilbridge-stop", daemon=True).start()
    # the parent blocked these while it started this process (a Ctrl-C during the start-up would
    # print a traceback from the middle of an import); pending ones arrive now, disarmed
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _SIGNALS)


def _call(fn: Callable[..., Any], args: tuple) -> Any:
    """A task in a worker: None when the stop came before it started."""
    global _armed
    if _stop.is_set():
        return None
    _armed = True
    try:
        if _stop.is_set():  # set between the check and the arming: the watcher's signal was ignored
            _armed = False
            return None
        return fn(*args)
    finally:
        _armed = False


@contextlib.contextmanager
def _blocked() -> Iterator[None]:
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def run_in_workers(tasks: list[tuple[str, Callable[..., Any], tuple]], jobs: int,
                   record: Callable[[str, Any], None], *, on_partial: Callable[[str, Any], None] | None = None,
                   grace_s: float = 30.0) -> None:
    """Run ``fn(*args)`` of each (name, fn, args) in ``jobs`` spawned worker processes; ``record(name,
    result)`` for each as it finishes (in the parent, in completion order).

    On SIGINT or SIGTERM in the parent (or a worker's law interrupted): the workers are told,
    laws not started are dropped, ``on_partial(name, partial)`` gets each interrupted law's rows
    (the exception's ``hilbridge_partial``), and the interrupt is raised (``KeyboardInterrupt`` or
    :class:`Terminated`) once every worker has answered (at most ``grace_s``; then they are
    terminated). Another exception of a law is raised after the other laws have finished.
    ``fn`` and ``args`` must be picklable (top-level functions).
    """
    ctx = multiprocessing.get_context("spawn")  # no inherited threads or pinocchio state
    stop, signum = ctx.Event(), ctx.Value("i", 0)
    got: list[int] = []
    pool = ProcessPoolExecutor(max_workers=max(1, min(jobs, len(tasks))), mp_context=ctx,
                               initializer=_worker_init, initargs=(stop, signum))
    main = threading.current_thread() is threading.main_thread()
    previous = {s: signal.signal(s, lambda n, _f: got.append(n)) for s in _SIGNALS} if main else {}
    first_error: BaseException | None = None
    interrupted: BaseException | None = None
    try:
        with _blocked():  # the workers start with the signals blocked (see _worker_init)
            futures: dict[Future, str] = {pool.submit(_call, fn, args): name for name, fn, args in tasks}
        pending = set(futures)
        told = False
        deadline: float | None = None
        while pending:
            if got and not told:
                signum.value = got[0]
                stop.set()
                told = True
                print(f"[hilbridge] {describe(interrupt_for(got[0]))}: stopping the runs (the drives are left "
                      f"safe, what was recorded is kept)", file=sys.stderr, flush=True)
            done, pending = wait(pending, timeout=0.1, return_when=FIRST_COMPLETED)
            for fut in done:
                name = futures[fut]
                try:
                    result = fut.result()
                except KeyboardInterrupt as exc:  # the worker's law was interrupted
                    interrupted = interrupted or exc
                    partial = getattr(exc, "hilbridge_partial", None)
                    if partial is not None and on_partial is not None:
                        on_partial(name, partial)
                    if not told:  # a worker alone was signalled: stop the others as well
                        got.append(signal.SIGTERM if isinstance(exc, Terminated) else signal.SIGINT)
                except BaseException as exc:  # noqa: BLE001 - raised below, after the others
                    first_error = first_error or exc
                else:
                    if result is not None:
                        record(name, result)
            if told:
                now = time.monotonic()
                deadline = deadline or now + grace_s
                if now > deadline:
                    print(f"[hilbridge] the workers did not stop in {grace_s:g} s: terminating them",
                          file=sys.stderr, flush=True)
                    for p in multiprocessing.active_children():
                        p.terminate()
                    break
    finally:
        # interrupted: every law has answered; the workers' own exit (about 2 s on a loaded machine)
        # overlaps with writing the outputs instead of coming before it (Python waits at its exit)
        pool.shutdown(wait=not got, cancel_futures=True)
        for s, handler in previous.items():
            signal.signal(s, handler)
    if got:
        raise interrupt_for(got[0]) from None
    if interrupted is not None:
        raise interrupted
    if first_error is not None:
        raise first_error
