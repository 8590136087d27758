"""``firmware-sim`` in a process of its own, for the benchmarks and tests that need two processes."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

from hilbridge.errors import HilbridgeError


@contextlib.contextmanager
def firmware_sim(args: Sequence[str], stderr_path: Path, *, start_timeout_s: float = 60.0,
                 stop_signal: int = signal.SIGTERM) -> Iterator[subprocess.Popen]:
    """Run ``firmware-sim ARGS`` (this Python's ``firmware_sim.cli``), yield it once its drives are
    on the bus (its ``--ready-file``), and stop it at the end: ``stop_signal``, then a kill after
    20 s. Its stderr goes to ``stderr_path`` (the ready file sits beside it). A process that exits
    or is not ready within ``start_timeout_s`` raises ``HilbridgeError`` with its stderr."""
    ready = stderr_path.with_suffix(".ready")
    ready.unlink(missing_ok=True)
    with open(stderr_path, "w") as err:
        proc = subprocess.Popen([sys.executable, "-m", "firmware_sim.cli", *args, "--ready-file", str(ready)],
                                stdout=subprocess.DEVNULL, stderr=err)
    try:
        t0 = time.monotonic()
        while not ready.exists():
            if proc.poll() is not None or time.monotonic() - t0 > start_timeout_s:
                raise HilbridgeError(f"firmware-sim did not start: {stderr_path.read_text()}")
            time.sleep(0.05)
        yield proc
    finally:
        stop(proc, stop_signal)


def stop(proc: subprocess.Popen, stop_signal: int = signal.SIGTERM, timeout_s: float = 20.0) -> None:
    """End ``proc``: ``stop_signal`` if it still runs, then a kill after ``timeout_s``; reaped."""
    if proc.poll() is None:
        proc.send_signal(stop_signal)
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
