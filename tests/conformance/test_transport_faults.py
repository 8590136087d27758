"""Transport faults (hilbridge.conformance.faultbus) and a drive that stops answering, between
the master and the emulated drives on the virtual bus, lockstep.

The master detects a joint whose TPDOs stop within ``max_consecutive_misses`` cycles (3),
raises ``BusTimeoutError`` naming the node, and its shutdown leaves every drive in a safe state
(not Operation enabled, no torque). Random drops, duplicates, delays and reorderings at 3 % of
the received frames are either ridden out (a stale cycle holds the last command, counted) or end
the run the same way; nothing else happens: no other exception, no torque on a drive after the end.
"""

from __future__ import annotations

import uuid

import numpy as np
import pytest
from can.interfaces.virtual import VirtualBus

from firmware_sim.drive import DriveHost
from hilbridge.conformance.faultbus import FaultyBus, TransportFaults
from hilbridge.errors import BusTimeoutError, ConfigError, DriveFaultError, HilbridgeError
from hilbridge.master import BringUpConfig, ClockMode, Master, MasterConfig
from hilbridge.protocol.constants import Cia402State
from hilbridge.protocol.od import load_dictionary
from hilbridge.signals import DriveCommands

from .conftest import RestPlant

NODES = (1, 2)
PERIOD_S = 0.001
#: the TPDO wait after SYNC: the emulator answers within a millisecond; a lost TPDO costs this
DEADLINE_S = 0.1


def _config() -> MasterConfig:
    d = load_dictionary(1).defaults()
    return MasterConfig(BringUpConfig(NODES, int(d[(0x1018, 1)]), int(d[(0x1018, 2)]), torque_limit_nm=20.0,
                                      bootup_timeout_s=1.0), period_s=PERIOD_S, mode=ClockMode.LOCKSTEP,
                        deadline_s=DEADLINE_S)


class Switch:
    """Faults only once switched on (bring-up by SDO is not what these tests are about)."""

    def __init__(self, match=lambda m: True):
        self.on = False
        self.match = match

    def __call__(self, msg) -> bool:
        return self.on and self.match(msg)


@pytest.fixture
def pair():
    channel = f"faults-{uuid.uuid4().hex[:8]}"
    drive_bus = VirtualBus(channel=channel, receive_own_messages=False)
    master_bus = VirtualBus(channel=channel, receive_own_messages=False)
    host = DriveHost(drive_bus, RestPlant(len(NODES)), NODES, PERIOD_S, clock="lockstep")
    try:
        with host:
            yield host, master_bus
    finally:
        master_bus.shutdown()
        drive_bus.shutdown()


def _run(host, bus, cycles: int) -> tuple[int, HilbridgeError | None, int]:
    """Bring up, then ``cycles`` exchanges (the switch on after bring-up); (cycles done, the
    error, stale cycles)."""
    done, err = 0, None
    with bus, Master(bus, _config()) as m:
        m.bring_up()
        bus.faults.match.on = True
        cmd = DriveCommands(np.full(len(NODES), 1.0))
        try:
            for _ in range(cycles):
                m.exchange(cmd)
                done += 1
        except (BusTimeoutError, DriveFaultError) as e:
            err = e
        stale = m.cycle.counters.stale_cycles if hasattr(m.cycle.counters, "stale_cycles") else -1
    return done, err, stale


def _safe(host) -> None:
    for n, node in host.nodes.items():
        assert node.state is not Cia402State.OPERATION_ENABLED, (n, node.state)
        assert node.applied_torque_nm == 0.0, (n, node.applied_torque_nm)


def test_faultybus_rates_are_exact_at_0_and_1():
    channel = f"fb-{uuid.uuid4().hex[:8]}"
    a, b = VirtualBus(channel=channel), VirtualBus(channel=channel)
    import can

    try:
        for faults, want in ((TransportFaults(drop=1.0), []), (TransportFaults(duplicate=1.0), [0, 0, 1, 1, 2, 2]),
                             (TransportFaults(reorder=1.0), [1, 0, 2]), (TransportFaults(), [0, 1, 2]),
                             (TransportFaults(delay=1.0, delay_s=0.05), [0, 1, 2])):
            fb = FaultyBus(VirtualBus(channel=channel), faults)
            for k in range(3):
                a.send(can.Message(arbitration_id=0x100 + k, is_extended_id=False))
            got = []
            while (m := fb.recv(0.2)) is not None:
                got.append(m.arbitration_id - 0x100)
            fb.shutdown()
            assert got == want, (faults, got)
    finally:
        a.shutdown()
        b.shutdown()
    with pytest.raises(ConfigError, match="drop rate must be in 0..1"):
        TransportFaults(drop=1.5)


def test_tpdos_of_one_joint_lost_stops_in_3_cycles_naming_it(pair):
    host, inner = pair
    bus = FaultyBus(inner, TransportFaults(drop=1.0, match=Switch(lambda m: m.arbitration_id in (0x182, 0x282))))
    done, err, _ = _run(host, bus, 200)
    assert err is not None and "nodes [2]" in str(err) and "3 consecutive cycles" in str(err)
    assert done == 2  # the 3rd cycle without node 2's TPDOs raises
    _safe(host)


def test_a_drive_that_stops_answering(pair):
    host, bus = pair
    wrapped = FaultyBus(bus, TransportFaults(match=Switch()))
    with wrapped, Master(wrapped, _config()) as m:
        m.bring_up()
        cmd = DriveCommands(np.full(len(NODES), 1.0))
        for _ in range(20):
            m.exchange(cmd)
        host.faults.silence(1)  # unplugged: hears and sends nothing
        with pytest.raises(BusTimeoutError, match=r"nodes \[1\]"):
            for _ in range(10):
                m.exchange(cmd)
    host.faults.unsilence(1)
    node2 = host.nodes[2]
    assert node2.state is not Cia402State.OPERATION_ENABLED and node2.applied_torque_nm == 0.0


@pytest.mark.parametrize("kind", ["drop", "all"])  # each kind alone: python -m hilbridge.conformance.robustness
def test_random_faults_are_ridden_out_or_stop_cleanly(pair, kind):
    host, inner = pair
    rate = 0.03
    faults = (TransportFaults(drop=rate, duplicate=rate, delay=rate, reorder=rate, delay_s=0.02, seed=7,
                              match=Switch()) if kind == "all"
              else TransportFaults(**{kind: rate}, delay_s=0.02, seed=7, match=Switch()))
    bus = FaultyBus(inner, faults)
    done, err, _ = _run(host, bus, 200)
    assert bus.counters.frames > 0
    # ridden out, or stopped by the miss policy naming the nodes; a host stalled long enough for the
    # drives to miss the master's heartbeat (0.2 s) stops it by their EMCY, naming the node, too
    assert done == 200 or (err is not None and ("consecutive cycles" in str(err) or "EMCY 0x8130" in str(err))), \
        (done, err)
    _safe(host)


@pytest.mark.parametrize("fault", ["jump", "stuck"])
def test_a_link_encoder_fault_stops_the_run_naming_the_joint(fault):
    """The drive's plausibility check (0x2040 speed, 0x2041 deflection, set by SDO after bring-up)
    faults with EMCY 0x7305; the master stops in that cycle naming node and code."""
    channel = f"enc-{uuid.uuid4().hex[:8]}"
    drive_bus = VirtualBus(channel=channel, receive_own_messages=False)
    bus = VirtualBus(channel=channel, receive_own_messages=False)
    plant = MovingPlant(len(NODES))
    try:
        with DriveHost(drive_bus, plant, NODES, PERIOD_S, clock="lockstep") as host, Master(bus, _config()) as m:
            m.bring_up()
            for n in NODES:
                m.sdos[n].write(0x2040, 0, 20)  # rad/s
                m.sdos[n].write(0x2041, 0, 10)  # mrad
            cmd = DriveCommands(np.zeros(len(NODES)))
            for _ in range(20):
                m.exchange(cmd)
            faults = host.nodes[2].sensor_faults
            faults.jump_link(0.2) if fault == "jump" else faults.stick_link()
            cycles = 0
            with pytest.raises(DriveFaultError, match=r"node 2: EMCY 0x7305 \(LINK_ENCODER\)"):
                for _ in range(100):
                    cycles += 1
                    m.exchange(cmd)
        # jump: reported in the cycle that samples it; stuck: 2 mrad more deflection per cycle from the
        # stuck sample on, beyond 10 mrad at the 6th (10.000... in floating point) or 7th
        assert cycles == 1 if fault == "jump" else cycles in (6, 7), cycles
        _safe(host)
    finally:
        bus.shutdown()
        drive_bus.shutdown()


class MovingPlant(RestPlant):
    """Joints moving at 2 rad/s (link = motor), one period per advance."""

    def __init__(self, n: int):
        super().__init__(n)
        self.q = np.zeros(n)

    def sense(self):
        m = super().sense()
        return type(m)(link_position_rad=self.q.copy(), motor_position_rad=self.q.copy(),
                       joint_torque_nm=m.joint_torque_nm, joint_torque_rate_nm_per_s=m.joint_torque_rate_nm_per_s)

    def advance(self, motor_torque_nm, period_s):
        self.q += 2.0 * period_s


def test_faults_after_the_first_sync_leave_bring_up_alone():
    channel = f"fs-{uuid.uuid4().hex[:8]}"
    a = VirtualBus(channel=channel)
    fb = FaultyBus(VirtualBus(channel=channel), TransportFaults(drop=1.0, after_first_sync=True))
    import can

    try:
        for cob in (0x601, 0x602, 0x080, 0x603, 0x080):
            a.send(can.Message(arbitration_id=cob, data=b"\x00", is_extended_id=False))
        got = []
        while (m := fb.recv(0.2)) is not None:
            got.append(m.arbitration_id)
        assert got == [0x601, 0x602]  # from the first SYNC on, everything is dropped (that SYNC too)
        assert fb.counters.frames == 3 and fb.counters.dropped == 3
    finally:
        fb.shutdown()
        a.shutdown()


def test_faulty_sim_options():
    from hilbridge.conformance.faulty_sim import parse_faults

    f = parse_faults("drop=0.05, delay=0.02,delay_s=0.002,directions=rx+tx,seed=3")
    assert (f.drop, f.delay, f.delay_s, f.directions, f.seed, f.after_first_sync) == (
        0.05, 0.02, 0.002, ("rx", "tx"), 3, True)
    for bad, why in (("drop", "is not KEY=VALUE"), ("lose=0.1", "unknown key 'lose'"), ("drop=x", "'drop=x'"),
                     ("drop=2", "drop rate must be in 0..1"), ("directions=up", "directions are 'rx' and 'tx'")):
        with pytest.raises(ConfigError, match=why):
            parse_faults(bad)


@pytest.mark.parametrize("direction", ["tx", "rx"])
def test_the_drives_side_losing_one_joints_frames_stops_the_run_naming_it(direction):
    """FaultyBus around the drive host's bus: node 2's TPDOs lost as it sends them (tx), or the
    SYNC lost as the drives receive it (rx: no drive answers that SYNC): the 3rd cycle stops the run
    naming the nodes, and the master's shutdown leaves both drives safe."""
    channel = f"drv-{uuid.uuid4().hex[:8]}"
    match = (lambda m: m.arbitration_id in (0x182, 0x282)) if direction == "tx" else (lambda m: m.arbitration_id == 0x80)
    sw = Switch(match)
    drive_bus = FaultyBus(VirtualBus(channel=channel, receive_own_messages=False),
                          TransportFaults(drop=1.0, directions=(direction,), match=sw))
    bus = VirtualBus(channel=channel, receive_own_messages=False)
    try:
        with DriveHost(drive_bus, RestPlant(len(NODES)), NODES, PERIOD_S, clock="lockstep") as host:
            with Master(bus, _config()) as m:
                m.bring_up()
                sw.on = True
                done = 0
                with pytest.raises(BusTimeoutError, match=r"nodes \[2\]" if direction == "tx" else r"nodes \[1, 2\]"):
                    for _ in range(50):
                        m.exchange(DriveCommands(np.full(len(NODES), 1.0)))
                        done += 1
            assert done == 2, done
            assert drive_bus.counters.dropped >= 3
            _safe(host)
    finally:
        bus.shutdown()
        drive_bus.shutdown()
