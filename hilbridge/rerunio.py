"""rerun for both sides of the bus: the ``--rerun`` option, the viewer endpoints, blocks of rows as Arrow.

Shared by the controller's telemetry (:mod:`hilbridge.telemetry`, orchestration) and the emulated
drives' (``firmware-sim --rerun``, :mod:`firmware_sim.telemetry`), which may import only the core:

- :func:`add_arguments`, :func:`parse_choice`: ``--rerun spawn | connect URL | save FILE | serve | off``,
  a bad choice the parser's one-line error;
- :func:`listening`, :func:`spawn_viewer`, :func:`serve_web_viewer`, :func:`stop_group`: the
  endpoints (a native viewer on a free port, ``rerun --serve-web`` bound to 127.0.0.1 only);
- :func:`background_thread_settings`: a sending thread (and the rerun threads it starts) off the
  real-time policy and CPU that :func:`hilbridge.rt.setup_process` gave the whole process;
- :class:`Block`, :func:`index_columns`: the scalars (and 3D transforms) of many entities over
  the same cycles as one Arrow record batch, on the ``cycle`` and ``time`` timelines.

rerun and pyarrow are imported here at module level: import this module before the cyclic phase
(the first ``import rerun`` holds the interpreter for a second or more on a loaded machine).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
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

import numpy as np
import pyarrow as pa
import rerun as rr

from hilbridge.errors import ConfigError

MODES = ("off", "save", "connect", "spawn", "serve")
DEFAULT_FILE = "telemetry.rrd"
#: the timelines: the SYNC number (one row per control cycle) and the run's time (cycle x period, s)
CYCLE = "cycle"
TIME = "time"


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


def background_thread_settings() -> None:
    """The calling thread at SCHED_OTHER on every CPU of the machine. ``rt.setup_process`` gives
    SCHED_FIFO and one CPU to the process's first thread, and every thread inherits them: a
    telemetry thread (and rerun's encoder and sink threads, started by the thread that makes the
    recording stream) would run at the cycle thread's priority on its CPU, where a FIFO thread is
    never preempted by an equal one (a flush of a few ms then delays the SYNC, and a 100 ms stall
    loses the drives' heartbeat: seen in the real-time run). Linux only; elsewhere nothing."""
    with contextlib.suppress(AttributeError, OSError, ValueError):
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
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


def index_columns(cycles: np.ndarray, period_s: float) -> list[rr.TimeColumn]:
    """The ``cycle`` and ``time`` (cycle x period, s) timelines of a block, for ``send_columns``."""
    cycles = np.asarray(cycles, dtype=np.int64)
    return [rr.TimeColumn(CYCLE, sequence=cycles), rr.TimeColumn(TIME, duration=_nanos(cycles, period_s))]


def _nanos(cycles: np.ndarray, period_s: float) -> np.ndarray:
    return np.round(cycles * (period_s * 1e9)).astype("timedelta64[ns]")


_INDEX_FIELDS = [pa.field(CYCLE, pa.int64(), metadata={b"rerun:kind": b"index", b"rerun:index_name": b"cycle"}),
                 pa.field(TIME, pa.duration("ns"), metadata={b"rerun:kind": b"index", b"rerun:index_name": b"time"})]


@functools.lru_cache(maxsize=4096)
def _scalar_field(path: str) -> pa.Field:
    # the metadata rr.Scalars.columns gives its column (read back from an .rrd of send_columns)
    return pa.field(f"/{path}:Scalars:scalars", pa.list_(pa.float64()), metadata={
        b"rerun:entity_path": f"/{path}".encode(), b"rerun:kind": b"data", b"rerun:archetype": b"rerun.archetypes.Scalars",
        b"rerun:component": b"Scalars:scalars", b"rerun:component_type": b"rerun.components.Scalar"})


# rerun's types for them: fixed-size lists of non-null float32
_VEC3 = pa.list_(pa.field("item", pa.float32(), nullable=False), 3)
_QUAT = pa.list_(pa.field("item", pa.float32(), nullable=False), 4)


@functools.lru_cache(maxsize=4096)
def _transform_field(path: str, name: str, kind: str, value_type: pa.DataType) -> pa.Field:
    return pa.field(f"/{path}:Transform3D:{name}", pa.list_(value_type), metadata={
        b"rerun:entity_path": f"/{path}".encode(), b"rerun:kind": b"data", b"rerun:archetype": b"rerun.archetypes.Transform3D",
        b"rerun:component": f"Transform3D:{name}".encode(), b"rerun:component_type": f"rerun.components.{kind}".encode()})


@functools.lru_cache(maxsize=256)
def _transform_constants(path: str, rows: int, translation: tuple[float, ...], parent: str,
                         child: str) -> tuple[list[pa.Field], pa.Array, tuple[pa.Array, pa.Array, pa.Array]]:
    """The fields of a Transform3D block, its list offsets (one value a row) and its columns that are
    the same every row (translation, parent and child frame), for ``rows`` rows: made once, not each
    flush (a dozen Arrow arrays a transform cost more than the quaternions that change; the 3D view's
    blocks have the same few row counts)."""
    one = pa.array(np.arange(rows + 1, dtype=np.int32))
    t = pa.FixedSizeListArray.from_arrays(pa.array(np.tile(np.asarray(translation, dtype=np.float32), rows)),
                                          type=_VEC3)
    columns = tuple(pa.ListArray.from_arrays(one, v) for v in (t, pa.array([parent] * rows), pa.array([child] * rows)))
    fields = [_transform_field(path, name, kind, value_type) for name, kind, value_type in (
        ("translation", "Translation3D", _VEC3), ("quaternion", "RotationQuat", _QUAT),
        ("parent_frame", "TransformFrameId", pa.string()), ("child_frame", "TransformFrameId", pa.string()))]
    return fields, one, columns


class Block:
    """The scalars of many entities over the same cycles, sent as one Arrow record batch.

    One ``send_record_batch`` for the whole block (rerun splits it into one chunk per entity)
    instead of one ``send_columns`` per entity: the fixed cost of a call into rerun, about
    0.3 ms, is paid once per flush instead of once per entity (docs/telemetry.md).
    """

    def __init__(self, cycles: np.ndarray, period_s: float):
        self.cycles = np.asarray(cycles, dtype=np.int64)
        self.period_s = period_s
        self._fields: list[pa.Field] = []
        self._arrays: list[pa.Array] = []
        self._offsets: dict[int, pa.Array] = {}  # per width: the list offsets of this block's rows

    def __len__(self) -> int:
        return len(self.cycles)

    def scalars(self, path: str, values: np.ndarray) -> None:
        """``values`` (rows,) or (rows, width): the series of ``path``, one row per cycle."""
        v = np.ascontiguousarray(values, dtype=np.float64)
        rows = len(self.cycles)
        width = 1 if v.ndim == 1 else v.shape[1]
        if v.shape[0] != rows:
            raise ValueError(f"{path}: {v.shape[0]} rows for {rows} cycles")
        offsets = self._offsets.get(width)
        if offsets is None:
            offsets = self._offsets[width] = pa.array(np.arange(0, rows * width + 1, width, dtype=np.int32))
        self._fields.append(_scalar_field(path))
        self._arrays.append(pa.ListArray.from_arrays(offsets, pa.array(v.reshape(-1))))

    def transforms(self, path: str, translation: np.ndarray, quaternion: np.ndarray, parent: str, child: str) -> None:
        """A ``Transform3D`` per cycle: translation (3,) (m, the same every row), quaternions
        (rows, 4) (x, y, z, w), from frame ``parent`` to ``child`` (the columns rr.Transform3D.columns makes)."""
        rows = len(self.cycles)
        if quaternion.shape != (rows, 4):
            raise ValueError(f"{path}: quaternions {quaternion.shape} for {rows} cycles")
        fields, one, constants = _transform_constants(path, rows, tuple(float(x) for x in translation), parent, child)
        q = pa.FixedSizeListArray.from_arrays(pa.array(np.ascontiguousarray(quaternion, dtype=np.float32).reshape(-1)),
                                              type=_QUAT)
        self._fields.extend(fields)
        self._arrays.extend((constants[0], pa.ListArray.from_arrays(one, q), constants[1], constants[2]))

    def send(self, rec: rr.RecordingStream) -> None:
        if not self._arrays or not len(self.cycles):
            return
        index = [pa.array(self.cycles), pa.array(_nanos(self.cycles, self.period_s))]
        batch = pa.RecordBatch.from_arrays(index + self._arrays, schema=pa.schema(_INDEX_FIELDS + self._fields))
        rec.send_record_batch(batch)
        self._fields, self._arrays = [], []


__all__ = ["MODES", "DEFAULT_FILE", "CYCLE", "TIME", "add_arguments", "parse_choice", "host_port", "listening",
           "free_port", "wait_listening", "rerun_executable", "stop_group", "spawn_viewer", "serve_web_viewer",
           "background_thread_settings", "in_background_thread", "index_columns", "Block"]
