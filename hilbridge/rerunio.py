"""rerun for both sides of the bus: the ``--rerun`` option, the viewer endpoints, blocks of rows as Arrow.

Shared by the controller's telemetry (:mod:`hilbridge.telemetry`, orchestration) and the emulated
drives' (``firmware-sim --rerun``, :mod:`firmware_sim.telemetry`), which may import only the core:

- :func:`add_arguments`, :func:`parse_choice`: ``--rerun spawn | connect URL | save FILE | serve | off``,
  a bad choice the parser's one-line error;
- :func:`listening`, :func:`spawn_viewer`, :func:`serve_web_viewer`, :func:`stop_group`: the
  endpoints (a native viewer on a free port, ``rerun --serve-web`` bound to 127.0.0.1 only);
- :func:`background_thread_settings`: a sending thread (and the rerun threads it starts) off the
  real-time policy and CPU that :func:`hilbridge.rt.setup_process` gave the whole process;
- :func:`state_name`, :func:`nmt_name`: the drive states as the recordings name them.

The standard library only (the option is on every command line: no rerun import at start-up);
the Arrow writer, which imports rerun and pyarrow, is :mod:`hilbridge.rerunarrow`.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from urllib.parse import urlparse

from hilbridge.errors import ConfigError
from hilbridge.protocol.constants import Cia402State, NmtState

MODES = ("off", "save", "connect", "spawn", "serve")
DEFAULT_FILE = "telemetry.rrd"


def add_arguments(parser: argparse.ArgumentParser, *, default_save: bool) -> None:
    """The ``--rerun`` option (``default_save``: the demo's default, ``save <out>/telemetry.rrd``)."""
    default = f"save <out>/{DEFAULT_FILE}" if default_save else "off"
    parser.add_argument(
        "--rerun", nargs="+", metavar="MODE", action=_RerunAction,
        help="live telemetry and recording in rerun: 'spawn' (a native viewer), 'connect URL' "
             "(rerun+http://HOST:PORT/proxy), 'save FILE' (.rrd), 'serve' (web viewer on 127.0.0.1, "
             f"kept up until Ctrl-C after the run) or 'off' (default: {default}; docs/telemetry.md)")


class _RerunAction(argparse.Action):
    """Checks the words when the command line is parsed: a bad choice is the parser's one-line error."""

    def __call__(self, parser, namespace, values, option_string=None):
        words = list(values) if isinstance(values, (list, tuple)) else [str(values)]
        try:
            parse_choice(words, out_dir=".", default_save=False)
        except ConfigError as err:
            parser.error(str(err))
        setattr(namespace, self.dest, words)


def parse_choice(words: Sequence[str] | None, *, out_dir: str | Path, default_save: bool) -> tuple[str, str | None]:
    """(mode, argument) of ``--rerun`` words; ConfigError (one line) for a bad one."""
    if not words:
        return ("save", str(Path(out_dir) / DEFAULT_FILE)) if default_save else ("off", None)
    mode, rest = words[0], list(words[1:])
    if mode not in MODES:
        raise ConfigError(f"--rerun: unknown mode {mode!r}; choose from {list(MODES)}")
    needs = {"save": "FILE", "connect": "URL"}
    if mode in needs:
        if len(rest) != 1:
            raise ConfigError(f"--rerun {mode} takes one {needs[mode]}, got {rest or 'none'}")
        return mode, rest[0]
    if rest:
        raise ConfigError(f"--rerun {mode} takes no argument, got {rest}")
    return mode, None


def host_port(url: str) -> tuple[str, int]:
    u = urlparse(url)
    if u.scheme not in ("rerun", "rerun+http", "rerun+https") or not u.hostname or u.path.rstrip("/") != "/proxy":
        raise ConfigError(f"--rerun connect: {url!r} is not a rerun URL (rerun+http://HOST:PORT/proxy)")
    return u.hostname, u.port or (443 if u.scheme == "rerun+https" else 9876)


def listening(host: str, port: int, timeout_s: float = 1.0) -> bool:
    """Whether something accepts TCP connections at host:port."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_listening(port: int, timeout_s: float, proc: subprocess.Popen | None = None) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if listening("127.0.0.1", port, 0.2):
            return True
        if proc is not None and proc.poll() is not None:
            return False
        time.sleep(0.1)
    return False


def rerun_executable() -> str | None:
    """The ``rerun`` command of this environment (next to the Python that runs us), else on PATH."""
    beside = Path(sys.executable).with_name("rerun")
    return str(beside) if beside.is_file() else shutil.which("rerun")


def stop_group(proc: subprocess.Popen) -> None:
    """Stop a process started in its own session and everything it started (the ``rerun`` command
    is a Python launcher that runs the viewer binary as its child): SIGTERM to the group, SIGKILL
    after 5 s, until no process of the group is left."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            proc.poll()
            return
        end = time.monotonic() + 5.0
        while time.monotonic() < end:
            proc.poll()  # reap the launcher: a zombie still counts as a member of the group
            try:
                os.killpg(proc.pid, 0)
            except (ProcessLookupError, PermissionError):
                return
            time.sleep(0.05)


#: a native viewer without a display opens its port, then exits: alive this long after, it runs
SPAWN_SETTLE_S = 3.0


def spawn_viewer(say: Callable[[str], None]) -> str | None:
    """A native viewer (``rerun``) on a free port; its URL (``rerun+http://127.0.0.1:PORT/proxy``),
    or None, said through ``say``, where none can start (no executable, no display). It stays open
    after the command (the user closes it)."""
    exe = rerun_executable()
    if exe is None:
        say("telemetry off: no 'rerun' viewer executable found (pip install rerun-sdk)")
        return None
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        say("telemetry off: no display for a native viewer (DISPLAY is not set); "
            "use --rerun serve (web viewer) or --rerun save FILE")
        return None
    port = free_port()
    proc = subprocess.Popen([exe, "--port", str(port), "--expect-data-soon"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    started = wait_listening(port, 10.0, proc)
    if started:
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(SPAWN_SETTLE_S)
    if not started or proc.poll() is not None:
        say("telemetry off: the viewer did not start (no display? try --rerun serve or --rerun save FILE)")
        stop_group(proc)
        return None
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    say(f"telemetry: a viewer is up at {url} (process {proc.pid}; it stays open after the run)")
    return url


def serve_web_viewer(say: Callable[[str], None]) -> tuple[str, str, subprocess.Popen] | None:
    """``rerun --serve-web`` bound to 127.0.0.1 (the gRPC proxy and the page on localhost only):
    (proxy URL, the page's address, the process: :func:`stop_group` it at the end), or None, said."""
    exe = rerun_executable()
    if exe is None:
        say("telemetry off: no 'rerun' executable found to serve the web viewer")
        return None
    port, web = free_port(), free_port()
    proc = subprocess.Popen([exe, "--serve-web", "--bind", "127.0.0.1", "--port", str(port),
                             "--web-viewer-port", str(web)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    if not (wait_listening(port, 10.0, proc) and wait_listening(web, 10.0, proc)):
        say("telemetry off: 'rerun --serve-web' did not start")
        stop_group(proc)
        return None
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    web_url = f"http://127.0.0.1:{web}/?url={url}"
    say(f"telemetry: the web viewer is at {web_url}")
    return url, web_url, proc


def background_thread_settings(*, holds_interpreter: bool = False, keep_cpu: bool = False) -> None:
    """The calling thread off the cycle thread's real-time policy and CPU, on every CPU of the
    machine. ``rt.setup_process`` gives SCHED_FIFO and one CPU to the process's first thread, and
    every thread inherits them: a telemetry thread (and rerun's encoder and sink threads, started
    by the thread that makes the recording stream) would run at the cycle thread's priority on its
    CPU, where a FIFO thread is never preempted by an equal one (a flush of a few ms then delays
    the SYNC, and a 100 ms stall loses the drives' heartbeat: seen in the real-time run).

    ``holds_interpreter``: a thread that runs Python (it holds the interpreter lock while it does)
    goes to SCHED_FIFO priority 1 when the process runs at a higher FIFO priority, not to
    SCHED_OTHER: at SCHED_OTHER any other process of the machine may preempt it while it holds the
    lock, and the cycle thread, at the top priority, then waits for the lock behind a thread that
    does not run (a priority inversion; SYNCs 10 ms late were seen). At FIFO 1 only the real-time
    threads preempt it, and the cycle thread takes the lock at its next release. Every other
    thread (rerun's, which work without the lock) goes to SCHED_OTHER.

    ``keep_cpu``: the thread stays on the CPUs it inherited (the cycle thread's, with ``--cpu``):
    a short lock holder there runs only while the cycle thread sleeps or waits for the lock, and
    no real-time process of another CPU (the emulated drives) preempts it while it holds the lock.
    Linux only; elsewhere nothing."""
    with contextlib.suppress(AttributeError, OSError, ValueError):
        policy = os.sched_getscheduler(0)
        if policy == os.SCHED_FIFO and holds_interpreter and os.sched_getparam(0).sched_priority > 1:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        elif policy != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    if not keep_cpu:
        with contextlib.suppress(AttributeError, OSError, ValueError):
            os.sched_setaffinity(0, range(os.cpu_count() or 1))


def in_background_thread(make: Callable[[], object]) -> object:
    """``make()`` run in a short-lived thread under :func:`background_thread_settings` (so that
    the threads rerun starts there inherit SCHED_OTHER and every CPU); its result, or its
    exception raised here."""
    import threading

    out: list[object] = []
    err: list[BaseException] = []

    def run() -> None:
        background_thread_settings()
        try:
            out.append(make())
        except BaseException as e:  # noqa: BLE001 - handed to the caller
            err.append(e)

    t = threading.Thread(target=run, name="rerun-setup", daemon=True)
    t.start()
    t.join()
    if err:
        raise err[0]
    return out[0]


_STATE_NAMES = {s: s.name.replace("_", " ").lower() for s in Cia402State}
_NMT_NAMES = {s: s.name.replace("_", "-").lower() for s in NmtState}


def state_name(state: Cia402State) -> str:
    """A CiA 402 state as the recordings name it (``operation enabled``)."""
    return _STATE_NAMES[state]


def nmt_name(state: int) -> str:
    """An NMT state (the heartbeat's byte) as the recordings name it (``pre-operational``)."""
    try:
        return _NMT_NAMES[NmtState(state)]
    except ValueError:
        return f"NMT 0x{state:02X}"


__all__ = ["MODES", "DEFAULT_FILE", "add_arguments", "parse_choice", "host_port", "listening",
           "free_port", "wait_listening", "rerun_executable", "stop_group", "spawn_viewer", "serve_web_viewer",
           "background_thread_settings", "in_background_thread", "state_name", "nmt_name"]
