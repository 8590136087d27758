"""``python -m hilbridge.conformance.killrun``: either process of a run killed with SIGKILL, in
bring-up, in the cyclic phase or in the shutdown, and what the other side and the records show.

``firmware-sim`` and ``hilbridge run`` (one law, lockstep, telemetry saved to an .rrd) run as two
processes on a python-can bus that reaches between processes: ``udp_multicast`` (in a private
network namespace: ``tools/netns-run``) or ``socketcan`` (``vcan0``: ``tools/vcan-run``). The
victim is killed:

- ``bringup``: as soon as the master's log has its first line (bring-up flushes it after every
  frame; it takes a tenth of a second on a quiet machine);
- ``cyclic``: once the master's log has grown past 50 kB (it is written once a cycle: the cycles run);
- ``shutdown``: the master is sent SIGTERM at that point (which starts its shutdown: quick stop by
  RPDO and SDO, disable, pre-operational) and the victim is killed as soon as the first quick stop
  by SDO is seen on the bus (a listener of its own).

Where the kill landed is judged from the master's candump log, not assumed: no SYNC in it,
bring-up; SYNCs and none of the shutdown's frames (NMT pre-operational, 0x000 0x80), cyclic; some
of the shutdown's frames, shutdown. Then:

- master killed: the drives are asked by SDO every 50 ms from the kill on until they are all safe
  (not Operation enabled, 0x6077 = 0): how long it took (the heartbeat consumer time is 1 s,
  ``bus.heartbeat_timeout_s``), and their newest 0x1003 entry;
- drives killed: the master's exit status, its last stderr line, and ``summary.json``'s account of
  the run (``failed``);
- both: the master's candump log parsed line by line (python-can's reader: every line, no torn
  one but the last, which a SIGKILL may cut) and its cycles by the project's replay; the .rrd read
  back (``hilbridge.telemetry.readback``) and its last cycle against the log's.
"""

from __future__ import annotations

import argparse
import json
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import can

from hilbridge.benchmarks.processes import stop
from hilbridge.errors import HilbridgeError

NODES = (1, 2)
HEARTBEAT_TIMEOUT_S = 1.0  # the drives' consumer time for the master (bus.heartbeat_timeout_s default)
SAFE_WAIT_S = 5.0  # how long the drives are asked after a master's kill before giving up
PHASES = ("bringup", "cyclic", "shutdown")
VICTIMS = ("master", "drives")


@dataclass(frozen=True)
class Where:
    """The bus: ``udp_multicast`` (group ``channel``, ``port``) or ``socketcan`` (``channel``)."""

    interface: str
    channel: str
    port: int = 43998

    def args(self) -> list[str]:
        extra = ["--bus-kwargs", f"port={self.port}"] if self.interface == "udp_multicast" else []
        return ["--interface", self.interface, "--channel", self.channel, *extra]

    def open(self) -> can.BusABC:
        if self.interface == "udp_multicast":
            return can.Bus(interface="udp_multicast", channel=self.channel, port=self.port)
        return can.Bus(interface=self.interface, channel=self.channel)


@dataclass
class KillResult:
    victim: str
    phase: str  # asked for
    landed: str  # judged from the log
    master_exit: int | None = None
    master_last_line: str = ""
    summary_failed: dict | None = None
    drives_safe_after_s: float | None = None  # master killed: from the kill to all drives safe
    drives_state: str = ""
    log_lines: int = 0
    log_torn_last_line: bool = False
    log_cycles: int = 0
    rrd_readable: bool | None = None
    rrd_last_cycle: int | None = None
    rrd_part: bool = False  # read from the law's part (a master killed before it merged the parts)
    problems: list[str] = field(default_factory=list)
    newest_error: dict[int, int] = field(default_factory=dict)  # master killed: 0x1003:01 per node at the end

    def line(self) -> str:
        parts = [f"{self.victim} killed in {self.phase} (landed in {self.landed})"]
        if self.victim == "master":
            safe = ("drives safe %.2f s after the kill" % self.drives_safe_after_s
                    if self.drives_safe_after_s is not None else "drives NOT safe")
            parts.append(f"{safe} ({self.drives_state})")
        else:
            parts.append(f"master exit {self.master_exit}: {self.master_last_line[:160]}")
            if self.summary_failed is not None:
                parts.append(f"summary.json failed: {self.summary_failed}")
        parts.append(f"log {self.log_lines} lines{' (last torn)' if self.log_torn_last_line else ''}, "
                     f"{self.log_cycles} cycles")
        if self.rrd_readable is not None:
            where = " (its part: the merge never ran)" if self.rrd_part else ""
            parts.append(f"rrd{where} readable, last cycle {self.rrd_last_cycle}" if self.rrd_readable
                         else f"rrd{where} NOT readable")
        if self.problems:
            parts.append("PROBLEMS: " + "; ".join(self.problems))
        return "; ".join(parts)


class _Lines:
    """A process's stderr, line by line, on a thread, with the time each came."""

    def __init__(self, stream):
        self.lines: list[tuple[float, str]] = []
        self._cv = threading.Condition()
        self._t = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._t.start()

    def _read(self, stream) -> None:
        for line in stream:
            with self._cv:
                self.lines.append((time.monotonic(), line.rstrip("\n")))
                self._cv.notify_all()

    def wait_for(self, text: str, timeout_s: float, proc: subprocess.Popen) -> float:
        """The time the first line with ``text`` came (waits for it)."""
        t_end = time.monotonic() + timeout_s
        with self._cv:
            while True:
                for t, line in self.lines:
                    if text in line:
                        return t
                if proc.poll() is not None or time.monotonic() > t_end:
                    raise HilbridgeError(f"no line with {text!r} from the master (exit {proc.poll()}): "
                                         + " | ".join(x for _, x in self.lines[-5:]))
                self._cv.wait(0.05)

    def join(self) -> None:
        self._t.join(timeout=10)


def _drives(where: Where, tmp: Path) -> subprocess.Popen:
    ready = tmp / "sim.ready"
    ready.unlink(missing_ok=True)
    proc = subprocess.Popen([sys.executable, "-m", "firmware_sim.cli", *where.args(), "--status-s", "0",
                             "--ready-file", str(ready)], stdout=subprocess.DEVNULL,
                            stderr=open(tmp / "sim.stderr", "w"))
    t0 = time.monotonic()
    while not ready.exists():
        if proc.poll() is not None or time.monotonic() - t0 > 60:
            proc.kill()
            raise HilbridgeError(f"firmware-sim did not start: {(tmp / 'sim.stderr').read_text()}")
        time.sleep(0.05)
    return proc


def _master(where: Where, out: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "hilbridge.cli", "run", *where.args(), "--out", str(out),
                             "--periods", "1", "--laws", "adaptive", "--trajectory-period-s", "30", "--no-figures",
                             "--rerun", "save", str(out / "telemetry.rrd")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _into_shutdown(where: Where, master: subprocess.Popen, delay_s: float, timeout_s: float = 30) -> None:
    """SIGTERM to the master, then wait until its shutdown is on the bus: its SDO write of quick
    stop to a drive's controlword (0x6040 = 0x0002, after the quick-stop RPDO and SYNC), and
    ``delay_s`` more. The master handles SIGTERM at the end of a cycle, which takes from a few ms
    to tens of ms (User-Mode Linux): a fixed delay from the signal lands in the cycles as often as
    not."""
    spy = where.open()
    try:
        master.send_signal(signal.SIGTERM)
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            m = spy.recv(0.2)
            if (m is not None and not m.is_extended_id and 0x601 <= m.arbitration_id <= 0x67F
                    and bytes(m.data[:6]) == b"\x2b\x40\x60\x00\x02\x00"):
                break
            if master.poll() is not None:
                raise HilbridgeError(f"the master exited (status {master.returncode}) before its shutdown was seen")
        else:
            raise HilbridgeError(f"no quick stop by SDO from the master within {timeout_s} s of SIGTERM")
    finally:
        spy.shutdown()
    time.sleep(delay_s)


def _wait_log_started(log: Path, proc: subprocess.Popen, timeout_s: float = 120) -> None:
    """Until the master's log has a line: its bring-up has put frames on the bus (and the log is
    flushed after every frame of it)."""
    t_end = time.monotonic() + timeout_s
    while not (log.exists() and log.stat().st_size > 0):
        if proc.poll() is not None or time.monotonic() > t_end:
            raise HilbridgeError(f"no line in the master's log within {timeout_s} s (exit {proc.poll()})")
        time.sleep(0.001)


def _wait_cycling(log: Path, proc: subprocess.Popen, min_bytes: int = 50_000, timeout_s: float = 120) -> None:
    """Until the master's log has grown past bring-up (it is written once a cycle: cycles run)."""
    t_end = time.monotonic() + timeout_s
    while not (log.exists() and log.stat().st_size > min_bytes):
        if proc.poll() is not None or time.monotonic() > t_end:
            raise HilbridgeError(f"the master's cycles did not start within {timeout_s} s (exit {proc.poll()})")
        time.sleep(0.02)


def drive_states(where: Where, newest: dict[int, int] | None = None) -> tuple[bool, str]:
    """(every drive answers and is safe, what each reported): 0x6041, 0x6077, 0x1003:01 (the
    newest error code of each node also into ``newest``)."""
    from .probe import Probe

    bus = where.open()
    ok, seen = True, []
    try:
        for n in NODES:
            p = Probe(bus, n, timeout_s=0.3)
            sw, tq, last = p.read(0x6041), p.read(0x6077), p.read(0x1003, 1)
            if not (sw.ok and tq.ok):
                ok = False
                seen.append(f"node {n}: no answer")
                continue
            enabled = sw.uint() & 0x6F == 0x27
            ok = ok and not enabled and tq.int() == 0
            code = last.uint() & 0xFFFF if last.ok and last.data else 0
            if newest is not None:
                newest[n] = code
            hist = f"0x{code:04X}" if code else "empty"
            seen.append(f"node {n}: statusword 0x{sw.uint():04X}, 0x6077 {tq.int()}, 0x1003:01 {hist}")
    finally:
        bus.shutdown()
    return ok, "; ".join(seen)


def _judge_log(log: Path, res: KillResult, t_kill_wall: float) -> None:
    from hilbridge.master import make_layout, replay

    if not log.exists():
        res.landed = "before the log was opened"
        return
    text = log.read_text(errors="replace")
    lines = text.splitlines()
    res.log_torn_last_line = bool(text) and not text.endswith("\n")
    if res.log_torn_last_line:
        lines = lines[:-1]  # the line the kill cut: not a frame, whatever is left of it
    good = 0
    syncs = shutdown = False
    for k, line in enumerate(lines):
        try:
            stamp, _, frame = line.split()[:3]
            t = float(stamp.strip("()"))
            cob, data = frame.split("#")
            int(cob, 16)
            bytes.fromhex(data)
        except (IndexError, ValueError):
            res.problems.append(f"{log.name}: line {k + 1} unreadable: {line[:80]!r}")
            continue
        good += 1
        if t > t_kill_wall:
            continue  # after the kill (the master's shutdown when the drives were killed)
        syncs = syncs or cob == "080"
        shutdown = shutdown or (syncs and (cob == "000" and data.upper().startswith("80")
                                           or cob.startswith("6") and data.upper().startswith("2B4060")))
    res.log_lines = good
    res.landed = "shutdown" if shutdown else "cyclic" if syncs else "bringup"
    if syncs:
        if res.log_torn_last_line:  # the replay reads whole lines
            clean = log.with_suffix(".whole.log")
            clean.write_text("\n".join(lines) + "\n")
            log = clean
        try:
            res.log_cycles = len(replay(log, make_layout(NODES)).cycles)
        except (ValueError, HilbridgeError) as exc:  # a line python-can's reader refuses
            res.problems.append(f"{log.name}: the replay fails: {exc}")


#: the .rrd is read once its size has not changed for this long (s), at most RRD_SETTLE_TIMEOUT_S
#: after the run: the telemetry's sender process outlives a killed master, sends every row the
#: loop wrote and only then ends (it polls the rows every 0.1 s)
RRD_QUIET_S = 1.0
RRD_SETTLE_TIMEOUT_S = 20.0


def _wait_settled(path: Path) -> None:
    deadline = time.monotonic() + RRD_SETTLE_TIMEOUT_S
    size, since = -1, time.monotonic()
    while time.monotonic() < deadline:
        now_size = path.stat().st_size if path.exists() else -1
        if now_size != size:
            size, since = now_size, time.monotonic()
        elif time.monotonic() - since >= RRD_QUIET_S:
            return
        time.sleep(0.1)


def _judge_rrd(rrd: Path, res: KillResult) -> None:
    from hilbridge.telemetry import readback

    part = rrd.parent / f".{rrd.name}.parts" / "adaptive.rrd"
    _wait_settled(rrd if rrd.exists() or not part.exists() else part)
    if not rrd.exists():  # a master killed before it merged its parts: the part of the law
        rrd = part
        if not rrd.exists():
            res.rrd_readable = None
            return
        res.rrd_part = True
    try:
        rec = readback.read(rrd)
    except Exception as exc:  # noqa: BLE001 - what the reader says is the finding
        res.rrd_readable = False
        res.problems.append(f"{rrd.name}: {type(exc).__name__}: {exc}")
        return
    res.rrd_readable = True
    last = [int(c[-1]) for c in rec.cycles.values() if len(c)]
    res.rrd_last_cycle = max(last) if last else None


def kill_run(where: Where, victim: str, phase: str, tmp: Path, *, shutdown_delay_s: float = 0.0) -> KillResult:
    """One run, one kill (see the module docstring)."""
    if victim not in VICTIMS or phase not in PHASES:
        raise HilbridgeError(f"victim is one of {VICTIMS} and phase one of {PHASES}, got {victim!r}, {phase!r}")
    tmp.mkdir(parents=True, exist_ok=True)
    out = tmp / "run"
    if out.exists():  # an earlier run's records would be judged as this one's
        shutil.rmtree(out)
    res = KillResult(victim, phase, "")
    drives = _drives(where, tmp)
    master = _master(where, out)
    lines = _Lines(master.stderr)
    t_kill, t_kill_wall = 0.0, float("inf")
    try:
        if phase == "bringup":
            lines.wait_for("bringing up nodes", 120, master)
            _wait_log_started(out / "adaptive.log", master)
        else:
            lines.wait_for("drives up in", 120, master)
            _wait_cycling(out / "adaptive.log", master)
            if phase == "shutdown":
                _into_shutdown(where, master, shutdown_delay_s)
        (master if victim == "master" else drives).send_signal(signal.SIGKILL)
        t_kill, t_kill_wall = time.monotonic(), time.time()
        if victim == "master":
            master.wait(timeout=20)
            while True:
                ok, state = drive_states(where, res.newest_error)
                if ok or time.monotonic() - t_kill > SAFE_WAIT_S:
                    break
                time.sleep(0.05)
            res.drives_state = state
            res.drives_safe_after_s = round(time.monotonic() - t_kill, 2) if ok else None
        else:
            drives.wait(timeout=20)
            try:
                master.wait(timeout=120)
            except subprocess.TimeoutExpired:
                res.problems.append("the master did not exit within 120 s of the drives' kill")
                master.kill()
                master.wait()
            res.master_exit = master.returncode
            lines.join()
            res.master_last_line = lines.lines[-1][1] if lines.lines else ""
            summary = out / "summary.json"
            if summary.exists():
                res.summary_failed = json.loads(summary.read_text()).get("failed")
            elif master.returncode != 2 or phase != "bringup":
                res.problems.append("no summary.json")
    finally:
        for p in (master, drives):
            stop(p)
    _judge_log(out / "adaptive.log", res, t_kill_wall)
    if victim == "master" and res.landed == "cyclic" and any(c != 0x8130 for c in res.newest_error.values()):
        # the log of the shutdown is written at its end; the drives say the shutdown had begun: its
        # quick stop reached them before they missed the master's heartbeat (which 0x1003 would show)
        res.landed = "shutdown (the drives had its quick stop)"
    _judge_rrd(out / "telemetry.rrd", res)
    return res


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hilbridge.conformance.killrun", description=__doc__.split("\n\n")[0])
    p.add_argument("--interface", choices=["udp_multicast", "socketcan"], required=True)
    p.add_argument("--channel", required=True, help="the IPv4 group (udp_multicast) or the device (vcan0)")
    p.add_argument("--port", type=int, default=43998, help="udp_multicast: the port (default 43998)")
    p.add_argument("--victim", choices=[*VICTIMS, "both"], default="both")
    p.add_argument("--phase", choices=[*PHASES, "all"], default="all")
    p.add_argument("--out", default="out/killrun", help="folder of the runs (default out/killrun)")
    p.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    args = p.parse_args(argv)
    if args.interface == "udp_multicast":
        import socket

        names = [name for _, name in socket.if_nameindex()]
        if names != ["lo"]:
            print(f"{p.prog}: error: udp_multicast needs a private network namespace with lo alone (interfaces "
                  f"here: {names}): run it through tools/netns-run", file=sys.stderr)
            return 2
    where = Where(args.interface, args.channel, args.port)
    results = []
    try:
        for victim in VICTIMS if args.victim == "both" else (args.victim,):
            for phase in PHASES if args.phase == "all" else (args.phase,):
                r = kill_run(where, victim, phase, Path(args.out) / f"{victim}-{phase}")
                print(r.line(), flush=True)
                results.append(r)
    except HilbridgeError as err:
        print(f"{p.prog}: error: {err}", file=sys.stderr)
        return 2
    if args.json:
        Path(args.json).write_text(json.dumps([asdict(r) for r in results], indent=1))
    return 0 if all(not r.problems and (r.victim != "master" or r.drives_safe_after_s is not None)
                    for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
