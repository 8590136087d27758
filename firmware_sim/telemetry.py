"""``firmware-sim --rerun ...``: what the emulated drives see, in rerun, off the drives' threads.

The drive side of the telemetry (the controller's side is :mod:`hilbridge.telemetry`; the option,
the endpoints and the Arrow writer are shared through the core modules :mod:`hilbridge.rerunio` and
:mod:`hilbridge.rerunarrow`).
Entities (one recording, the prefix ``drives``)::

    drives/plant/<joint>/position   [q, theta]             rad, link side: the plant's true state
    drives/plant/<joint>/velocity   [v, w]                 rad/s, link side (link, motor)
    drives/plant/<joint>/torque     [tau, commanded, applied, limited]  N m (spring torque, the
                                                           drive's command taken at the SYNC before
                                                           its limit, its applied motor torque),
                                                           0/1 (0x6072 limited it)
    drives/sync/interval_us         [since the last SYNC]  µs, the host's clock: SYNC arrival
    drives/node/<node>/cia402       StateChange            the axis's state, where it changes
    drives/node/<node>/nmt          StateChange            the node's NMT state, where it changes
    drives/events                   TextLog                every EMCY a node sent, decoded

Timelines: ``cycle`` (the SYNCs the host has handled since it started) and ``time`` (cycle x
period, s), as on the controller's side.

Each SYNC, after the drives have handled it (the receive thread), :meth:`DriveRecorder.record`
stores one row into arrays allocated at the start (a ring of :data:`RING_ROWS` rows); a thread
sends the new rows every ``flush_s`` as one Arrow batch. The receive thread never calls rerun nor
waits for the thread; rows the thread could not take before the ring came round are counted and
said (``dropped``). A failure of the telemetry (a viewer gone, a full disk) turns it off with one
line; the drives go on.
"""

from __future__ import annotations

import sys
import threading
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from hilbridge import rerunarrow, rerunio
from hilbridge.errors import ProtocolError
from hilbridge.protocol import codec
from hilbridge.protocol.constants import Cia402State, EmcyCode, FunctionCode
from hilbridge.protocol.frames import Frame

PREFIX = "drives"
#: rows kept for the thread (about 16 s at 1 kHz; the thread takes them every 0.1 s)
RING_ROWS = 1 << 14
PLANT_SERIES = {"position": ("q", "theta"), "velocity": ("v", "w"), "torque": ("tau", "commanded", "applied", "limited")}


def say(text: str) -> None:
    print(f"firmware-sim: {text}", file=sys.stderr, flush=True)


class DriveRecorder:
    """Per SYNC, what the drives of a host see (``n`` joints, node ``node_ids[j]`` is joint j).

    Filled by the host's receive thread (:meth:`record`, :meth:`emcy`), read by the sender's
    (:meth:`take`); ``written`` only grows, and a row is complete before it counts it.
    """

    def __init__(self, node_ids: tuple[int, ...], rows: int = RING_ROWS):
        n = len(node_ids)
        self.node_ids = node_ids
        self.capacity = rows
        self.written = 0
        self.t_s = np.zeros(rows)
        self.q, self.v, self.theta, self.w = (np.zeros((rows, n)) for _ in range(4))
        self.tau, self.applied, self.limited = np.zeros((rows, n)), np.zeros((rows, n)), np.zeros((rows, n))
        self.commanded = np.zeros((rows, n))
        self.cia402 = np.zeros((rows, n), dtype=np.int16)
        self.nmt = np.zeros((rows, n), dtype=np.int16)
        self.events: list[tuple[int, str, str]] = []  # (cycle, level, text), appended whole
        self.dropped = 0

    def record(self, host: Any, now_s: float) -> None:
        """One row: the plant's state now, each node's state and torque (after the SYNC)."""
        k = self.written
        r = k % self.capacity
        state = host.plant.state
        self.t_s[r] = now_s
        self.q[r], self.v[r], self.theta[r], self.w[r] = state.q, state.v, state.theta, state.w
        self.tau[r] = host.plant.joint_torque()
        for j, n in enumerate(self.node_ids):
            node = host.nodes[n]
            self.commanded[r, j] = node.axis.commanded_torque_nm
            self.applied[r, j] = node.applied_torque_nm
            self.limited[r, j] = node.internal_limit
            self.cia402[r, j] = int(node.state)
            self.nmt[r, j] = int(node.nmt_state)
        self.written = k + 1

    def emcy(self, frames: list[Frame]) -> None:
        """The EMCY frames among ``frames`` (what a node sends), as events at the present cycle."""
        for f in frames:
            if f.cob_id & 0x780 != FunctionCode.EMCY or not 0x081 <= f.cob_id <= 0x0FF:
                continue
            try:
                e = codec.decode_emcy(f)
            except ProtocolError as err:
                self.events.append((self.written, "ERROR", f"malformed EMCY sent: {err}"))
                continue
            try:
                name = EmcyCode(e.code).name
            except ValueError:
                name = "unknown"
            self.events.append((self.written, "WARN" if e.code == 0 else "ERROR",
                                f"node {e.node_id} sent EMCY 0x{e.code:04X} ({name}), error register 0x{e.error_register:02X}"))


def blueprint(joint_names: tuple[str, ...]) -> Any:
    """The default layout: per joint its position, velocity and torque plots; the SYNC arrival,
    the nodes' states and the events beside them."""
    import rerun.blueprint as rrb

    joints = [rrb.Vertical(*(rrb.TimeSeriesView(origin=f"{PREFIX}/plant/{j}/{leaf}", name=f"{j} {leaf}")
                             for leaf in PLANT_SERIES), name=j) for j in joint_names]
    side = rrb.Vertical(rrb.TimeSeriesView(origin=f"{PREFIX}/sync", name="SYNC interval µs"),
                        rrb.StateTimelineView(origin=f"{PREFIX}/node", name="node states"),
                        rrb.TextLogView(origin=f"{PREFIX}/events", name="events"), name="bus and nodes")
    return rrb.Blueprint(rrb.Horizontal(side, *joints, column_shares=[1.0] + [1.5] * len(joints)),
                         collapse_panels=True)


def recording_host(base: type) -> type:
    """``base`` (a ``DriveHost`` class) with a :class:`DriveRecorder` fed at each SYNC and with
    every EMCY sent; ``recorder`` None: nothing is recorded."""

    class RecordingHost(base):
        recorder: DriveRecorder | None = None

        def _sync(self, now: float, counter: int | None = None) -> None:
            super()._sync(now, counter)
            if self.recorder is not None:
                self.recorder.record(self, now)

        def _send(self, frames: list[Frame], now_s: float | None = None) -> None:
            if self.recorder is not None and frames:
                self.recorder.emcy(frames)
            super()._send(frames, now_s)

    return RecordingHost


class DriveTelemetry:
    """The sender: a recording stream to the ``--rerun`` choice and the thread that fills it.

    Use as a context manager around the drives' life: it opens the endpoint (a dead one: off,
    said once), starts the thread on :meth:`start`, and at the end sends the last rows, flushes
    (at most 10 s) and stops a web viewer it served.
    """

    def __init__(self, mode: str, arg: str | None, *, node_ids: tuple[int, ...], joint_names: tuple[str, ...],
                 period_s: float, flush_s: float = 0.1):
        self.mode, self.arg = mode, arg
        self.node_ids, self.joint_names, self.period_s, self.flush_s = node_ids, joint_names, period_s, flush_s
        self.recorder = DriveRecorder(node_ids)
        self.rec: Any = None
        self.failed: str | None = None
        self.sent = 0
        self._server: Any = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_states: dict[str, str] = {}
        self._events_sent = 0

    # --- life cycle -------------------------------------------------------------------------------
    def __enter__(self) -> DriveTelemetry:
        url = None
        if self.mode == "connect":
            assert self.arg is not None
            host, port = rerunio.host_port(self.arg)
            if not rerunio.listening(host, port):
                say(f"telemetry off: nobody listens at {self.arg} (start a viewer: 'rerun', or use --rerun spawn)")
                return self
            url = self.arg
        elif self.mode == "spawn":
            url = rerunio.spawn_viewer(say)
        elif self.mode == "serve":
            served = rerunio.serve_web_viewer(say)
            if served is not None:
                url, _, self._server = served
        if self.mode != "save" and url is None:
            return self
        import rerun as rr

        def make() -> Any:  # rerun's threads inherit the policy of the thread that makes the stream
            rec = rr.RecordingStream("hilbridge", recording_id=str(uuid.uuid4()), send_properties=False)
            if self.mode == "save":
                assert self.arg is not None
                Path(self.arg).parent.mkdir(parents=True, exist_ok=True)
                rec.save(self.arg, default_blueprint=blueprint(self.joint_names))
            else:
                rec.connect_grpc(url, default_blueprint=blueprint(self.joint_names))
            for j in self.joint_names:
                for leaf, names in PLANT_SERIES.items():
                    rec.log(f"{PREFIX}/plant/{j}/{leaf}", rr.SeriesLines(names=list(names)), static=True)
            rec.log(f"{PREFIX}/sync/interval_us", rr.SeriesLines(names=["since the last SYNC"]), static=True)
            return rec

        try:
            self.rec = rerunio.in_background_thread(make)
        except Exception as err:  # noqa: BLE001 - telemetry never stops the drives
            self._fail(err)
        return self

    def start(self) -> None:
        """The sending thread (the drives are up)."""
        if self.rec is None or self.failed is not None:
            return
        self._thread = threading.Thread(target=self._loop, name="drive-telemetry", daemon=True)
        self._thread.start()

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(30.0)
        if self.rec is not None and self.failed is None:
            try:
                self.rec.flush(timeout_sec=10.0)
            except Exception as err:  # noqa: BLE001
                self._fail(err)
            self.rec.disconnect()
        if self.rec is not None and self.failed is None:
            lost = f", {self.recorder.dropped} SYNCs dropped (the sender fell behind)" if self.recorder.dropped else ""
            where = f"wrote {self.arg}" if self.mode == "save" else "sent"
            say(f"telemetry: {where} ({self.sent} SYNCs{lost})")
        if self._server is not None:
            rerunio.stop_group(self._server)

    # --- the thread -------------------------------------------------------------------------------
    def _loop(self) -> None:
        rerunio.background_thread_settings(holds_interpreter=True)  # never at the drives' priority, on their CPU
        while True:
            stopping = self._stop.wait(self.flush_s)
            try:
                self._send()
            except Exception as err:  # noqa: BLE001 - telemetry never stops the drives
                self._fail(err)
                return
            if stopping:
                return

    def _fail(self, err: BaseException) -> None:
        if self.failed is None:
            self.failed = f"{type(err).__name__}: {err}"
            say(f"telemetry off: {self.failed}")

    def _send(self) -> None:
        import rerun as rr

        r = self.recorder
        a, b = self.sent, r.written
        if b - a > r.capacity:  # the ring came round: the oldest rows are gone
            r.dropped += b - a - r.capacity
            a = b - r.capacity
        if b > a:
            cycles = np.arange(a, b, dtype=np.int64)
            rows = cycles % r.capacity
            block = rerunarrow.Block(cycles, self.period_s)
            for j, name in enumerate(self.joint_names):
                path = f"{PREFIX}/plant/{name}"
                block.scalars(f"{path}/position", np.stack([r.q[rows, j], r.theta[rows, j]], axis=1))
                block.scalars(f"{path}/velocity", np.stack([r.v[rows, j], r.w[rows, j]], axis=1))
                block.scalars(f"{path}/torque", np.stack([r.tau[rows, j], r.commanded[rows, j], r.applied[rows, j],
                                                                   r.limited[rows, j]], axis=1))
            t = r.t_s[rows]
            # the first row's interval needs the row before it (the previous block's last)
            before = r.t_s[(a - 1) % r.capacity] if a > 0 else np.nan
            block.scalars(f"{PREFIX}/sync/interval_us", np.diff(t, prepend=before) * 1e6)
            block.send(self.rec)
            self._send_states(cycles, rows)
            self.sent = b
        events = r.events[self._events_sent:]
        self._events_sent += len(events)
        for cycle, level, text in events:
            self.rec.send_columns(f"{PREFIX}/events", indexes=rerunarrow.index_columns(np.array([cycle]), self.period_s),
                                  columns=rr.TextLog.columns(text=[text], level=[level]))

    def _send_states(self, cycles: np.ndarray, rows: np.ndarray) -> None:
        """A StateChange per node where its CiA 402 or NMT state changed."""
        import rerun as rr

        r = self.recorder
        for kind, values, name_of in (("cia402", r.cia402, lambda v: rerunio.state_name(Cia402State(v))),
                                      ("nmt", r.nmt, rerunio.nmt_name)):
            for j, node in enumerate(self.node_ids):
                path = f"{PREFIX}/node/{node}/{kind}"
                col = values[rows, j]
                at: list[int] = []
                names: list[str] = []
                for i in [0, *(np.flatnonzero(np.diff(col) != 0) + 1).tolist()]:
                    name = name_of(int(col[i]))
                    if name != self._last_states.get(path):
                        at.append(int(cycles[i]))
                        names.append(name)
                        self._last_states[path] = name
                if at:
                    self.rec.send_columns(path, indexes=rerunarrow.index_columns(np.array(at), self.period_s),
                                          columns=rr.StateChange.columns(state=names))


__all__ = ["DriveRecorder", "DriveTelemetry", "recording_host", "blueprint", "PREFIX", "PLANT_SERIES"]
