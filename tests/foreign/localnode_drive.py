"""A CiA 402 joint drive that is not ours: the ``canopen`` package's ``LocalNode`` (2.4.1).

The master is held against someone else's SDO server (``canopen.sdo.SdoServer``), object store
(``LocalNode.get_data`` / ``set_data``, typed by the EDS), NMT slave and heartbeat producer
(``canopen.nmt.NmtSlave``) and PDO engine (``canopen.pdo.PdoMap``: the mappings are read from
the node's own dictionary with ``tpdo.read()`` / ``rpdo.read()``, the frames packed and unpacked
by its ``PdoVariable``), loaded from the project's EDS. What a ``LocalNode`` leaves to the
application is written here the way a user of canopen writes it, and no more:

- NMT: ``LocalNode`` takes the command and changes its state, nothing else. On reset node /
  reset communication this application sends the boot-up and enters pre-operational through
  ``NmtSlave.send_command`` (canopen's own boot-up and heartbeat start), and resets the
  dictionary to the EDS defaults (reset node: everything; reset communication: 0x1000-0x1FFF).
- PDOs: the mappings are taken from the dictionary when the node enters operational (and at
  boot), as canopen's ``PdoMap.read`` gives them; a remapping written while operational takes
  effect at the next start. TPDOs with transmission type 1-240 go out on every n-th SYNC (no
  other transmission types: no event timer, no inhibit time, no RTR); RPDOs of type 0-240 are
  applied at the next SYNC, 254/255 at once. A PDO is sent only in operational.
- CiA 402: an independent state machine (below, written from CiA 402-2, not the project's
  ``protocol.cia402``) on 0x6040 / 0x6041 (bits 4, 9, 11, 12 too), 0x605A quick stop options,
  cyclic synchronous torque only (0x6060 refuses other modes); the torque command is the last
  of 0x2000 (0.01 N m, link side) or 0x6071 (per mille of 0x6076) written, taken at the SYNC,
  clipped to 0x6072 at once, zero unless operation enabled; 0x6077 the torque applied. The
  0x6007 reaction to NMT stop, pre-operational and reset communication out of operation
  enabled. No fault source (nothing to inject one with).
- EMCY (canopen's ``EmcyProducer``, on 0x80 + node whatever 0x1014 says) only for an RPDO too
  short for its mapping (checked on reception): 0x8210, and 0000 with the next good one.
- No heartbeat consumer (0x1016 is stored, never acted on), no SYNC-loss watch, no
  SDO block transfer (canopen's server answers a block download with an abort, a block upload
  with a normal upload): that is canopen's ``LocalNode`` as it is.

The plant (``firmware_sim.physics``, the project's flexible-joint model, one joint per node)
advances one period per SYNC, after every node has sampled it and sent its TPDOs (lockstep): the
torque applied over period k..k+1 is the one received before SYNC k, so the command computed
from the measurements of SYNC k acts over k+1..k+2, as with the project's emulator. All of it
runs on canopen's notifier thread (one thread: no lock).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import can
import canopen
import numpy as np
from canopen.pdo.base import PdoMap

from firmware_sim.physics import build_plant
from hilbridge.config import HilConfig, load_config
from hilbridge.model import build_robot
from hilbridge.protocol import signal_table
from hilbridge.protocol.od import DEFAULT_EDS_PATH
from hilbridge.trajectory import make_trajectory

SYNC_ID = 0x80
NMT_ID = 0x000
# NMT command specifiers (CiA 301 table 'NMT commands')
NMT_START, NMT_STOP, NMT_PREOP, NMT_RESET_NODE, NMT_RESET_COMM = 0x01, 0x02, 0x80, 0x81, 0x82
NMT_OPERATIONAL = 5  # canopen's state code

MODE_CST = 10
#: 0x1018:02 of this drive (the EDS says 1, the emulator's): not the emulator, so the
#: conformance suite does not hold it to the emulator's vendor objects, and the master's
#: identity check is configured (``bus.product_code``), as for any other drive
FOREIGN_PRODUCT_CODE = 0x0000C402


# --- CiA 402 power state machine (CiA 402-2, written from the standard, not from our code) ------
class State(IntEnum):
    NOT_READY = 0
    SWITCH_ON_DISABLED = 1
    READY = 2
    SWITCHED_ON = 3
    ENABLED = 4
    QUICK_STOP = 5
    FAULT_REACTION = 6
    FAULT = 7


STATUS = {  # statusword bits 0-6 of each state (CiA 402-2 table 'state coding')
    State.NOT_READY: 0x0000, State.SWITCH_ON_DISABLED: 0x0040, State.READY: 0x0031,
    State.SWITCHED_ON: 0x0033, State.ENABLED: 0x0037, State.QUICK_STOP: 0x0017,
    State.FAULT_REACTION: 0x001F, State.FAULT: 0x0008,
}
SW_REMOTE, SW_INTERNAL_LIMIT, SW_FOLLOWS = 0x0200, 0x0800, 0x1000


def next_state(state: State, cw: int, last_cw: int, quick_stop_option: int = 2) -> State:
    """The state after controlword ``cw`` (bits 0-3 and 7), ``last_cw`` the one before it;
    ``quick_stop_option`` is 0x605A (0-4: after the stop, switch on disabled; 5-8: stay in quick
    stop active). A torque drive's stop is zero torque, done at once."""
    if state == State.FAULT:
        return State.SWITCH_ON_DISABLED if (cw & 0x80 and not last_cw & 0x80) else state
    if cw & 0x80:
        return state  # fault reset outside Fault: no command
    shutdown = cw & 0x87 == 0x06
    switch_on = cw & 0x8F == 0x07
    enable = cw & 0x8F == 0x0F
    disable_voltage = cw & 0x82 == 0x00
    quick_stop = cw & 0x86 == 0x02
    if state == State.SWITCH_ON_DISABLED:
        return State.READY if shutdown else state
    if state == State.READY:
        if switch_on:
            return State.SWITCHED_ON
        if enable:  # 'switch on' and 'enable operation' at once (transitions 3 + 4)
            return State.ENABLED
        return State.SWITCH_ON_DISABLED if (disable_voltage or quick_stop) else state
    if state == State.SWITCHED_ON:
        if enable:
            return State.ENABLED
        if shutdown:
            return State.READY
        return State.SWITCH_ON_DISABLED if (disable_voltage or quick_stop) else state
    if state == State.ENABLED:
        if switch_on:
            return State.SWITCHED_ON
        if shutdown:
            return State.READY
        if disable_voltage:
            return State.SWITCH_ON_DISABLED
        if quick_stop:
            return State.QUICK_STOP if 5 <= quick_stop_option <= 8 else State.SWITCH_ON_DISABLED
        return state
    if state == State.QUICK_STOP:
        if enable:
            return State.ENABLED  # transition 16
        return State.SWITCH_ON_DISABLED if disable_voltage else state
    return state


# --- one joint ---------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class _Scaled:
    index: int
    resolution: float
    lo: int
    hi: int


_SENSED = {s.name: _Scaled(s.index, s.resolution, s.data_type.raw_min, s.data_type.raw_max)
           for s in signal_table.SIGNALS if s.name in ("link_position_rad", "motor_position_rad",
                                                       "joint_torque_nm", "joint_torque_rate_nm_per_s")}
_TORQUE_COMMAND = signal_table.get("motor_torque_nm")


class LocalNodeJoint:
    """One joint drive: a ``canopen.LocalNode`` from the EDS with the application around it."""

    def __init__(self, node_id: int, eds_path: str = str(DEFAULT_EDS_PATH)):
        self.node = canopen.LocalNode(node_id, eds_path)
        self.od = self.node.object_dictionary
        self.od[0x1018][2].default = FOREIGN_PRODUCT_CODE
        self.state = State.SWITCH_ON_DISABLED
        self.last_cw = 0
        self.sync_count = 0
        self.pending: list[PdoMap] = []  # RPDOs received since the last SYNC (synchronous ones)
        self.rpdos_applied = 0
        self.rpdos_refused = 0
        self.rpdo_error = False
        self.target_nm = 0.0  # the last torque command written (0x2000 or 0x6071), N m
        self.applied_nm = 0.0  # the torque applied now, N m
        self.limited = False
        self.node.add_write_callback(self._on_write)
        self._publish()
        #: how long the SDO server takes to answer (s): 0 answers at once, as canopen does; a
        #: real drive's SDO runs beside its cyclic work and answers in ms (the request is
        #: carried out at once, only the answer waits)
        self.sdo_delay_s = 0.0
        self._send_answer = self.node.sdo.send_response
        self.node.sdo.send_response = self._answer  # type: ignore[method-assign]

    def _answer(self, response: bytes | bytearray) -> None:
        if self.sdo_delay_s <= 0:
            self._send_answer(response)
            return
        t = threading.Timer(self.sdo_delay_s, self._send_answer, [bytes(response)])
        t.daemon = True
        t.start()

    # the dictionary, typed by the EDS (canopen's encode_raw)
    def _put(self, index: int, sub: int, value: int) -> None:
        obj = self.node._find_object(index, sub)
        self.node.data_store.setdefault(index, {})[sub] = obj.encode_raw(value)

    def get(self, index: int, sub: int = 0) -> Any:
        return self.node._find_object(index, sub).decode_raw(self.node.get_data(index, sub))

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        # canopen calls this before it stores the value; an SdoAbortedError here is the answer
        value = od.decode_raw(data)
        if index == 0x6040:
            self.state = next_state(self.state, value, self.last_cw, self.get(0x605A))
            self.last_cw = value
            if self.state != State.ENABLED:
                self._apply_torque(0.0)
        elif index == 0x6060:
            if value != MODE_CST:
                raise canopen.SdoAbortedError(0x06090030)  # value range exceeded: CST only
            self._put(0x6061, 0, value)
        elif index == _TORQUE_COMMAND.index:
            self.target_nm = value * _TORQUE_COMMAND.resolution  # taken at the next SYNC
        elif index == 0x6071:
            self.target_nm = value * self.get(0x6076) * 1e-6
        elif index == 0x6072:
            self._apply_torque(self.applied_nm, limit_nm=value * self.get(0x6076) * 1e-6)  # at once
        self._publish()

    def _apply_torque(self, tau_nm: float, *, limit_nm: float | None = None) -> None:
        if limit_nm is None:
            limit_nm = self.get(0x6072) * self.get(0x6076) * 1e-6  # per mille of mN m -> N m
        self.limited = abs(tau_nm) > limit_nm
        self.applied_nm = float(np.clip(tau_nm, -limit_nm, limit_nm))
        rated_mnm = self.get(0x6076)
        self._put(0x6077, 0, int(np.clip(round(self.applied_nm * 1e6 / rated_mnm), -32768, 32767)))

    def _publish(self) -> None:
        sw = STATUS[self.state] | SW_REMOTE
        if self.state == State.ENABLED and self.get(0x6061) == MODE_CST:
            sw |= SW_FOLLOWS
        if self.limited:
            sw |= SW_INTERNAL_LIMIT
        self._put(0x6041, 0, sw)

    def abort_connection(self) -> None:
        """The 0x6007 reaction (CiA 402) to a lost connection: here only the NMT ones (stopped,
        pre-operational or reset communication out of operational); no heartbeat consumer."""
        if self.state != State.ENABLED:
            return
        option = self.get(0x6007)
        if option == 1:
            self.state = State.FAULT
            self._put(0x603F, 0, 0x8100)  # communication, generic
        elif option == 2:
            self.state = State.SWITCH_ON_DISABLED
        elif option == 3:
            self.state = next_state(self.state, 0x02, self.last_cw, self.get(0x605A))
        self._apply_torque(0.0)
        self._publish()

    # NMT and PDO configuration
    @property
    def operational(self) -> bool:
        return self.node.nmt._state == NMT_OPERATIONAL

    def reset(self, communication_only: bool, bootup: bool = True) -> None:
        """Dictionary back to the EDS defaults, boot-up, pre-operational (canopen's NmtSlave)."""
        if communication_only:
            for index in [i for i in self.node.data_store if 0x1000 <= i <= 0x1FFF]:
                del self.node.data_store[index]
        else:
            self.node.data_store.clear()
            self.state, self.last_cw, self.target_nm, self.limited = State.SWITCH_ON_DISABLED, 0, 0.0, False
            self.rpdo_error = False
            self._apply_torque(0.0)
            self._publish()
        self.read_pdos()
        self.pending.clear()
        self.sync_count = 0
        if bootup:
            self.node.nmt.send_command(NMT_RESET_COMM if communication_only else NMT_RESET_NODE)  # boot-up
        self.node.nmt.send_command(NMT_PREOP)  # heartbeat producer from 0x1017

    def read_pdos(self) -> None:
        """The PDO mappings from the dictionary (canopen's ``PdoMap.read``), subscriptions renewed."""
        for pdo in (self.node.tpdo, self.node.rpdo):
            for m in pdo.map.values():
                self._unsubscribe(m)
                m.callbacks.clear()
            pdo.read()
        for m in self.node.rpdo.map.values():
            if m.enabled:
                m.add_callback(self._on_rpdo)
        for m in self.node.tpdo.map.values():  # canopen subscribes TPDOs too: a local node must not
            self._unsubscribe(m)

    def _unsubscribe(self, m: PdoMap) -> None:
        subscribers = self.node.network.subscribers
        if m.cob_id is not None and m.on_message in subscribers.get(m.cob_id, []):
            self.node.network.unsubscribe(m.cob_id, m.on_message)

    def _on_rpdo(self, m: PdoMap) -> None:
        if not self.operational:
            return
        if len(m.data) * 8 < sum(v.length for v in m.map):  # checked on reception, for every type
            self.rpdos_refused += 1
            self._rpdo_error(True)
            return
        if m.trans_type is not None and m.trans_type <= 240:
            self.pending.append(m)
        else:
            self._apply(m, bytes(m.data))

    def _apply(self, m: PdoMap, data: bytes) -> None:
        saved = m.data
        m.data = bytearray(data)
        try:
            for var in m.map:
                if var.length and var.index >= 0x1000:  # not a dummy entry
                    self.node.set_data(var.index, var.subindex, var.get_data())
        except canopen.SdoAbortedError:  # too short for its mapping, or a refused value: dropped
            self.rpdos_refused += 1
            self._rpdo_error(True)
            return
        finally:
            m.data = saved
        self.rpdos_applied += 1
        self._rpdo_error(False)

    def _rpdo_error(self, present: bool) -> None:
        """EMCY 0x8210 (PDO not processed due to length error) through canopen's EmcyProducer
        when the error comes, EMCY 0000 when it goes; 0x1001 bits 0 and 4 while it lasts."""
        if present == self.rpdo_error:
            return
        self.rpdo_error = present
        register = 0x11 if present else 0x00
        self._put(0x1001, 0, register)
        if present:
            self.node.emcy.send(0x8210, register)
        else:
            self.node.emcy.reset(register)

    # the cycle
    def on_sync(self, sample: dict[str, float]) -> None:
        """SYNC: the synchronous RPDOs received since the last SYNC applied (the last of each),
        the torque command taken, the sample stored, the TPDOs sent."""
        latest = {id(m): (m, bytes(m.data)) for m in self.pending}
        self.pending.clear()
        for m, data in latest.values():
            self._apply(m, data)
        enabled = self.state == State.ENABLED and self.get(0x6061) == MODE_CST
        self._apply_torque(self.target_nm if enabled else 0.0)
        self._publish()
        self.store_sample(sample)
        self.send_tpdos()

    def store_sample(self, values: dict[str, float]) -> None:
        for name, v in values.items():
            s = _SENSED[name]
            self._put(s.index, 0, int(min(max(round(v / s.resolution), s.lo), s.hi)))
        self._put(0x6064, 0, int(round(values["motor_position_rad"] / _SENSED["motor_position_rad"].resolution)))

    def send_tpdos(self) -> None:
        if not self.operational:
            return
        self.sync_count += 1
        for m in self.node.tpdo.map.values():
            if not m.enabled or m.trans_type is None or not 1 <= m.trans_type <= 240:
                continue
            if self.sync_count % m.trans_type:
                continue
            for var in m.map:
                if var.length:
                    var.set_data(self.node.get_data(var.index, var.subindex))
            m.transmit()

    def torque_nm(self) -> float:
        """The torque applied (N m, link side) over the next period."""
        return self.applied_nm


class LocalNodeRig:
    """The drives of one arm, one ``LocalNodeJoint`` per joint, on one canopen ``Network``.

    Args:
        bus: the drives' python-can bus (not shut down here).
        make_plant: a fresh plant at rest (at power on and on NMT reset node, as the emulator's
            plant restarts): sense() -> DriveMeasurements of all joints; advance(tau_nm, period_s).
        node_ids: the node of each joint, in joint order.
        period_s: the plant's step per SYNC (s).
        send_bootup: False: after a reset the nodes stay silent in pre-operational (the bare
            ``LocalNode``, whose NMT slave sends no boot-up on a reset command).
    """

    def __init__(self, bus: can.BusABC, make_plant: Callable[[], Any], node_ids: Sequence[int], period_s: float, *,
                 eds_path: str = str(DEFAULT_EDS_PATH), send_bootup: bool = True):
        self.make_plant, self.period_s = make_plant, period_s
        self.plant = make_plant()
        self.network = canopen.Network(bus)
        self.network.NOTIFIER_CYCLE = 0.05  # its receive timeout: the stop at the end waits for it
        self.send_bootup = send_bootup
        self.joints = [LocalNodeJoint(n, eds_path) for n in node_ids]
        for j in self.joints:
            self.network.add_node(j.node)
        self.syncs = 0
        self.errors: list[BaseException] = []

    def __enter__(self) -> "LocalNodeRig":
        self.network.subscribe(NMT_ID, self._on_nmt)  # after the LocalNodes' own NMT slaves
        self.network.subscribe(SYNC_ID, self._on_sync)
        self.network.connect()
        for j in self.joints:  # power on
            j.reset(communication_only=False, bootup=self.send_bootup)
        return self

    def __exit__(self, *exc: object) -> None:
        for j in self.joints:
            j.node.nmt.stop_heartbeat()
        if self.network.notifier is not None:
            self.network.notifier.stop(self.network.NOTIFIER_SHUTDOWN_TIMEOUT)
        self.network.bus = None  # the bus belongs to the caller

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        cmd, target = data[0], data[1]
        hit = [j for j in self.joints if target in (0, j.node.id)]
        if cmd == NMT_RESET_NODE and hit:
            self.plant = self.make_plant()
        for j in hit:
            if cmd in (NMT_STOP, NMT_PREOP, NMT_RESET_COMM):
                j.abort_connection()
            if cmd in (NMT_RESET_NODE, NMT_RESET_COMM):
                j.reset(communication_only=cmd == NMT_RESET_COMM, bootup=self.send_bootup)
            elif cmd == NMT_START:
                j.read_pdos()

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) > 1:  # not a SYNC (CiA 301: DLC 0, or 1 with the counter); no EMCY 0x8240 here
            return
        try:
            self.syncs += 1
            m = self.plant.sense()
            for i, j in enumerate(self.joints):
                j.on_sync({name: float(np.asarray(getattr(m, name))[i]) for name in _SENSED})
            tau = np.array([j.torque_nm() for j in self.joints])
            self.plant.advance(tau, self.period_s)
        except Exception as exc:  # the notifier thread would swallow it: kept for the test
            self.errors.append(exc)
            raise


def arm_plant_maker(cfg: HilConfig) -> Callable[[], Any]:
    """A fresh plant at rest at the trajectory's start (what the emulator does on reset node)."""
    robot = build_robot(cfg)
    start = make_trajectory(cfg.trajectory, robot, source=cfg.source_path)(0.0)[0]

    def make() -> Any:
        plant = build_plant(cfg, robot=robot)
        plant.reset_at_rest(start)
        return plant
    return make


def main(argv: list[str] | None = None) -> int:
    """The arm's LocalNode drives in this process on a python-can bus, until SIGTERM / SIGINT."""
    ap = argparse.ArgumentParser(description="The arm's drives as canopen LocalNodes (the default config's "
                                 "nodes and plant), lockstep: the plant advances one period per SYNC.")
    ap.add_argument("--interface", default="udp_multicast", help="python-can interface (default udp_multicast)")
    ap.add_argument("--channel", required=True, help="python-can channel (a multicast group for udp_multicast)")
    ap.add_argument("--port", type=int, default=None, help="udp_multicast port")
    ap.add_argument("--ready-file", type=Path, default=None, help="touched once the drives are on the bus")
    args = ap.parse_args(argv)
    cfg = load_config()
    kwargs: dict[str, Any] = {} if args.port is None else {"port": args.port}
    bus = can.Bus(interface=args.interface, channel=args.channel, **kwargs)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    try:
        with LocalNodeRig(bus, arm_plant_maker(cfg), cfg.node_ids, cfg.control.period_s) as rig:
            if args.ready_file is not None:
                args.ready_file.touch()
            stop.wait()
        applied = sum(j.rpdos_applied for j in rig.joints)
        print(f"localnode drives final: syncs {rig.syncs}, rpdos applied {applied}, errors {len(rig.errors)}",
              file=sys.stderr, flush=True)
        return 1 if rig.errors else 0
    finally:
        bus.shutdown()


if __name__ == "__main__":
    raise SystemExit(main())
