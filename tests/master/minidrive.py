"""A minimal drive node for the master's virtual-bus tests (not the project's emulator).

Just enough CiA 301/402 to exercise the master through a real python-can virtual bus with
threads: expedited SDO over a dict object dictionary, NMT with boot-up, the 402 state machine
of the protocol layer on controlword writes, TPDO1/TPDO2 of the default layout on SYNC from a
tiny integrator plant, RPDO torque applied at the next SYNC. Fault hooks: ``inject_fault``
(EMCY + Fault), ``drop_tpdos`` (skip the TPDOs of the next k SYNCs), ``silent`` (answer nothing).
The project's emulator is ``firmware_sim.drive``; the tests that need it import it.
"""

from __future__ import annotations

import threading

import can

from hilbridge.protocol import codec, pdo, scaling
from hilbridge.protocol.cia402 import next_state, statusword
from hilbridge.protocol.codec import SdoKind
from hilbridge.protocol.constants import Cia402State, FunctionCode, NmtCommand, NmtState, SdoAbort
from hilbridge.protocol.frames import Frame, from_message, to_message

VENDOR, PRODUCT = 0x00000A1B, 0x00020001


class MiniDrive:
    def __init__(self, channel: str, node_ids, *, period_s: float = 0.001):
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.node_ids = tuple(node_ids)
        self.period_s = period_s
        self.od = {n: self._default_od(n) for n in self.node_ids}
        self.nmt = {n: NmtState.PRE_OPERATIONAL for n in self.node_ids}
        self.state = {n: Cia402State.SWITCH_ON_DISABLED for n in self.node_ids}
        self.q = {n: 0.0 for n in self.node_ids}
        self.tau_pending = {n: 0.0 for n in self.node_ids}
        self.tau_applied = {n: 0.0 for n in self.node_ids}
        self.syncs = 0
        self.drop = 0
        self.silent: set[int] = set()
        self._fault: set[int] = set()
        self._lock = threading.Lock()
        self._notifier = can.Notifier(self.bus, [self._on_message], timeout=0.02)

    def close(self) -> None:
        self._notifier.stop()
        self.bus.shutdown()

    @staticmethod
    def _default_od(n: int) -> dict:
        od = {(0x1000, 0): (0x00020192, 4), (0x1018, 1): (VENDOR, 4), (0x1018, 2): (PRODUCT, 4),
              (0x6076, 0): (50_000, 4), (0x6041, 0): (0x0040, 2), (0x6040, 0): (0, 2)}
        for k in range(4):
            od[(0x1800 + k, 1)] = (0xC0000180 + 0x100 * k + n, 4)
            od[(0x1400 + k, 1)] = (0x80000200 + 0x100 * k + n, 4)
        return od

    def _send(self, frame: Frame) -> None:
        self.bus.send(to_message(frame))

    def inject_fault(self, node: int, code: int = 0x2000) -> None:
        with self._lock:
            self._fault.add(node)
            self.state[node] = Cia402State.FAULT
        self._send(codec.encode_emcy(node, code, 0x03))

    def _on_message(self, msg: can.Message) -> None:
        frame = from_message(msg)
        with self._lock:
            if frame.cob_id == 0x000:
                cmd, target = codec.decode_nmt(frame)
                for n in self.node_ids:
                    if target in (0, n) and n not in self.silent:
                        self._nmt(n, cmd)
            elif frame.cob_id == 0x080:
                self._sync()
            elif frame.cob_id & 0x780 == FunctionCode.SDO_RX and frame.cob_id & 0x7F in self.node_ids:
                n = frame.cob_id & 0x7F
                if n not in self.silent:
                    self._sdo(n, codec.decode_sdo(frame))
            elif frame.cob_id & 0x780 == FunctionCode.RPDO1:
                self._rpdo(frame)

    def _nmt(self, n: int, cmd: NmtCommand) -> None:
        if cmd in (NmtCommand.RESET_COMMUNICATION, NmtCommand.RESET_NODE):
            self.nmt[n] = NmtState.PRE_OPERATIONAL
            self._send(codec.encode_heartbeat(n, NmtState.BOOTUP))
        elif cmd == NmtCommand.START:
            self.nmt[n] = NmtState.OPERATIONAL
        elif cmd == NmtCommand.PRE_OPERATIONAL:
            self.nmt[n] = NmtState.PRE_OPERATIONAL
        elif cmd == NmtCommand.STOP:
            self.nmt[n] = NmtState.STOPPED

    def _sdo(self, n: int, m) -> None:
        od = self.od[n]
        if m.kind == SdoKind.UPLOAD_INITIATE:
            if (m.index, m.sub) == (0x6041, 0):
                od[(0x6041, 0)] = (statusword(self.state[n]), 2)
            if (m.index, m.sub) not in od:
                self._send(codec.sdo_abort(n, m.index, m.sub, SdoAbort.OBJECT_MISSING, from_server=True))
                return
            value, size = od[(m.index, m.sub)]
            self._send(codec.sdo_upload_response_expedited(n, m.index, m.sub, (value & ((1 << 8 * size) - 1)).to_bytes(size, "little")))
        elif m.kind == SdoKind.DOWNLOAD_INITIATE and m.expedited:
            od[(m.index, m.sub)] = (int.from_bytes(m.data, "little"), len(m.data))
            if (m.index, m.sub) == (0x6040, 0):
                prev = getattr(self, "_prev_cw", {}).get(n, 0)
                cw = int.from_bytes(m.data, "little")
                self.state[n] = next_state(self.state[n], cw, fault=False, previous_controlword=prev)
                self._prev_cw = {**getattr(self, "_prev_cw", {}), n: cw}
            self._send(codec.sdo_download_response(n, m.index, m.sub))
        elif m.kind != SdoKind.ABORT:
            self._send(codec.sdo_abort(n, m.index, m.sub, SdoAbort.COMMAND_SPECIFIER, from_server=True))

    def _rpdo(self, frame: Frame) -> None:
        layout = pdo.default_layout(self.node_ids)
        for n in self.node_ids:
            rp = layout[n].rpdos[0]
            if rp.cob_id == frame.cob_id and self.nmt[n] == NmtState.OPERATIONAL:
                tau_raw, cw = pdo.unpack(rp.mapping, frame.data)
                self.tau_pending[n] = scaling.MOTOR_TORQUE.decode(tau_raw)
                self.state[n] = next_state(self.state[n], cw, fault=n in self._fault)

    def _sync(self) -> None:
        self.syncs += 1
        drop = self.drop > 0
        self.drop -= 1 if drop else 0
        for n in self.node_ids:
            if self.nmt[n] != NmtState.OPERATIONAL or n in self.silent:
                continue
            q = self.q[n]
            tau_j = 0.5 * self.tau_applied[n]
            if not drop:
                p1 = pdo.pack(pdo.TPDO1_MAPPING, [scaling.LINK_POSITION.encode(q).raw,
                                                  scaling.MOTOR_POSITION.encode(q + 0.001).raw,
                                                  scaling.JOINT_TORQUE.encode(tau_j).raw])
                p2 = pdo.pack(pdo.TPDO2_MAPPING, [scaling.JOINT_TORQUE_RATE.encode(1.0).raw, statusword(self.state[n])])
                self._send(Frame(0x180 + n, p1))
                self._send(Frame(0x280 + n, p2))
            enabled = self.state[n] == Cia402State.OPERATION_ENABLED
            self.tau_applied[n] = self.tau_pending[n] if enabled else 0.0
            self.q[n] = q + self.tau_applied[n] * self.period_s  # a trivial plant: q' = tau
