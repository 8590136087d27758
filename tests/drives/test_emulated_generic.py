"""The emulated generic CiA 402 drive: its own EDS, the plant's sample where its profile says, torque
from 0x6071 per mille of 0x6076, PDO mapping only in pre-operational (exact, no bus, no clock)."""

from __future__ import annotations

import math

import pytest

from firmware_sim.drive.counters import NodeCounters
from firmware_sim.drive.node import DriveNode
from firmware_sim.drive.objects import ObjectStore
from firmware_sim.drive.sample import sample_plan, store_sample
from hilbridge.errors import SdoAbortError
from hilbridge.protocol import profile
from hilbridge.protocol.constants import NmtState
from hilbridge.protocol.frames import Frame

B = profile.binding("generic_cia402", 4)
SAMPLE = {"link_position_rad": 0.5, "motor_position_rad": 0.5003, "joint_torque_nm": 3.0,
          "joint_torque_rate_nm_per_s": 1.0}


def test_sample_goes_to_the_profiles_objects_in_its_scale():
    store = ObjectStore(4, B.dictionary)
    counters = NodeCounters()
    link = store_sample(store, SAMPLE, counters, period_s=1e-3, previous_link_counts=None, plan=sample_plan(B))
    assert store.get(0x60E4, 1) == round(0.5 / (2 * math.pi / 2**20))
    assert store.get(0x6064, 0) == link == round(0.5003 / (2 * math.pi / (65536 * 160)))
    assert (0x2022, 0) not in store.values  # no torque sensor: the plant's torque is not stored anywhere
    # the drive's own scaling objects, changed by SDO: the next sample is in the new units
    store.set(0x608F, 1, 4096)
    store_sample(store, SAMPLE, counters, period_s=1e-3, previous_link_counts=link, plan=sample_plan(B))
    assert store.get(0x6064, 0) == round(0.5003 / (2 * math.pi / (4096 * 160)))
    assert store.get(0x606C, 0) == round((store.get(0x6064, 0) - link) / 1e-3)  # 0x606C follows 0x6064
    assert counters.saturated == 0


def test_ours_plan_is_the_table():
    assert sample_plan(profile.binding("ours", 1)) is sample_plan(None)


def test_torque_from_0x6071_per_mille_of_the_rated_torque():
    node = DriveNode(4, od_path=B.eds, profile=B)
    node.boot(0.0)
    node.store.write(0x6071, 0, (57).to_bytes(2, "little", signed=True))
    assert node.axis._torque_source == 0x6071 and (0x2000, 0) not in node.store.values
    for cw in (0x06, 0x07, 0x0F):
        node.store.write(0x6040, 0, cw.to_bytes(2, "little"))
    node.on_sync(SAMPLE, 0.001)
    assert node.applied_torque_nm == pytest.approx(57 * 0.176)  # 57 per mille of 176 N m


def test_mapping_only_in_pre_operational():
    node = DriveNode(4, od_path=B.eds, profile=B)
    node.boot(0.0)
    assert node.nmt_state is NmtState.PRE_OPERATIONAL
    node.store.write(0x1801, 1, (0xC0000284).to_bytes(4, "little"))
    node.store.write(0x1A01, 0, bytes([0]))  # allowed in pre-operational
    node.handle(Frame(0x000, bytes([0x01, 4])), 0.001)  # NMT start node 4
    assert node.nmt_state is NmtState.OPERATIONAL
    with pytest.raises(SdoAbortError) as info:
        node.store.write(0x1A01, 1, (0x60E40120).to_bytes(4, "little"))
    assert info.value.code == 0x08000022
    with pytest.raises(SdoAbortError) as info:  # and the fixed TPDO1 refuses in any state
        node.store.write(0x1A00, 0, bytes([0]))
    assert info.value.code == 0x06010002


def test_firmware_sim_runs_the_configs_profile(monkeypatch):
    """``firmware-sim --config lwr2_generic.yaml`` runs generic drives: node 1 answers 0x1018:02 with
    the generic EDS's product code and has no 0x2020."""
    import threading

    import can

    from firmware_sim import cli

    import signal
    handlers = {}  # its handlers are installed for a main thread; here the test calls them
    monkeypatch.setattr(signal, "signal", lambda signum, handler: handlers.setdefault(signum, handler))
    channel = "t-fwsim-generic"
    with can.Bus(interface="virtual", channel=channel) as bus:
        t = threading.Thread(target=cli.main, args=(["--config", "configs/lwr2_generic.yaml", "--duration-s", "20",
                                                     "--status-s", "0", "--interface", "virtual",
                                                     "--channel", channel],), daemon=True)
        t.start()

        def ask(index, sub):
            import time
            deadline = time.monotonic() + 30  # until the drives are up (the config, the model, the plant first)
            while time.monotonic() < deadline:
                bus.send(can.Message(arbitration_id=0x601, data=bytes([0x40, index & 0xFF, index >> 8, sub, 0, 0, 0, 0]),
                                     is_extended_id=False))
                msg = bus.recv(0.02)
                while msg is not None and (msg.arbitration_id != 0x581 or msg.data[1:4] != bytes([index & 0xFF, index >> 8, sub])):
                    msg = bus.recv(0.02)
                if msg is not None:
                    return bytes(msg.data)
            raise AssertionError("no SDO answer from node 1")

        answer = ask(0x1018, 2)
        assert answer[0] == 0x43 and int.from_bytes(answer[4:], "little") == 0x402
        assert ask(0x2020, 0)[0] == 0x80  # abort: no such object on this drive
        handlers[signal.SIGTERM](signal.SIGTERM, None)  # as a SIGTERM: the drives stop, the bus closes
        t.join(10)
        assert not t.is_alive()
