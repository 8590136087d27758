"""Table-driven test of every CiA 402 transition."""

from __future__ import annotations

import pytest

from hilbridge.errors import ProtocolError
from hilbridge.protocol import cia402
from hilbridge.protocol.cia402 import Command as C
from hilbridge.protocol.constants import Cia402State as S

# (number, from, controlword, fault, previous controlword, quick stop option, stopped, to)
TABLE = [
    (1, S.NOT_READY_TO_SWITCH_ON, 0x00, False, 0, 2, True, S.SWITCH_ON_DISABLED),
    (2, S.SWITCH_ON_DISABLED, C.SHUTDOWN, False, 0, 2, True, S.READY_TO_SWITCH_ON),
    (3, S.READY_TO_SWITCH_ON, C.SWITCH_ON, False, 0, 2, True, S.SWITCHED_ON),
    (3, S.READY_TO_SWITCH_ON, C.ENABLE_OPERATION, False, 0, 2, True, S.SWITCHED_ON),
    (4, S.SWITCHED_ON, C.ENABLE_OPERATION, False, 0, 2, True, S.OPERATION_ENABLED),
    (5, S.OPERATION_ENABLED, C.DISABLE_OPERATION, False, 0, 2, True, S.SWITCHED_ON),
    (6, S.SWITCHED_ON, C.SHUTDOWN, False, 0, 2, True, S.READY_TO_SWITCH_ON),
    (7, S.READY_TO_SWITCH_ON, C.DISABLE_VOLTAGE, False, 0, 2, True, S.SWITCH_ON_DISABLED),
    (7, S.READY_TO_SWITCH_ON, C.QUICK_STOP, False, 0, 2, True, S.SWITCH_ON_DISABLED),
    (8, S.OPERATION_ENABLED, C.SHUTDOWN, False, 0, 2, True, S.READY_TO_SWITCH_ON),
    (9, S.OPERATION_ENABLED, C.DISABLE_VOLTAGE, False, 0, 2, True, S.SWITCH_ON_DISABLED),
    (10, S.SWITCHED_ON, C.DISABLE_VOLTAGE, False, 0, 2, True, S.SWITCH_ON_DISABLED),
    (10, S.SWITCHED_ON, C.QUICK_STOP, False, 0, 2, True, S.SWITCH_ON_DISABLED),
    (11, S.OPERATION_ENABLED, C.QUICK_STOP, False, 0, 2, True, S.QUICK_STOP_ACTIVE),
    *[(12, S.QUICK_STOP_ACTIVE, C.QUICK_STOP, False, 0, opt, True, S.SWITCH_ON_DISABLED) for opt in (0, 1, 2, 3, 4)],
    *[(12, S.QUICK_STOP_ACTIVE, C.DISABLE_VOLTAGE, False, 0, opt, True, S.SWITCH_ON_DISABLED) for opt in range(9)],
    *[(13, s, C.ENABLE_OPERATION, True, 0, 2, True, S.FAULT_REACTION_ACTIVE)
      for s in S if s not in (S.FAULT, S.FAULT_REACTION_ACTIVE)],
    (14, S.FAULT_REACTION_ACTIVE, 0x00, True, 0, 2, True, S.FAULT),
    (14, S.FAULT_REACTION_ACTIVE, 0x00, False, 0, 2, True, S.FAULT),
    (15, S.FAULT, C.FAULT_RESET, False, 0x00, 2, True, S.SWITCH_ON_DISABLED),
    (15, S.FAULT, 0x86, False, 0x06, 2, True, S.SWITCH_ON_DISABLED),
    *[(16, S.QUICK_STOP_ACTIVE, C.ENABLE_OPERATION, False, 0, opt, True, S.OPERATION_ENABLED) for opt in (5, 6, 7, 8)],
]

# no transition
HOLD = [
    (S.FAULT, C.FAULT_RESET, False, C.FAULT_RESET, 2, True),  # bit 7 held high: no rising edge
    (S.FAULT, 0x00, False, 0x80, 2, True),  # falling edge
    (S.FAULT, C.FAULT_RESET, True, 0x00, 2, True),  # fault still present
    (S.FAULT, C.ENABLE_OPERATION, False, 0, 2, True),
    (S.FAULT_REACTION_ACTIVE, 0x00, True, 0, 2, False),  # reaction not done
    (S.QUICK_STOP_ACTIVE, C.QUICK_STOP, False, 0, 6, True),  # option 6 stays
    (S.QUICK_STOP_ACTIVE, C.QUICK_STOP, False, 0, 2, False),  # not yet stopped
    (S.QUICK_STOP_ACTIVE, C.ENABLE_OPERATION, False, 0, 2, False),  # 16 not allowed for 0..4
    (S.SWITCH_ON_DISABLED, C.ENABLE_OPERATION, False, 0, 2, True),
    (S.SWITCH_ON_DISABLED, C.SWITCH_ON, False, 0, 2, True),
    (S.READY_TO_SWITCH_ON, C.SHUTDOWN, False, 0, 2, True),
    (S.OPERATION_ENABLED, C.ENABLE_OPERATION, False, 0, 2, True),
    (S.OPERATION_ENABLED, 0x8F, False, 0x8F, 2, True),  # bit 7 set: no command
    (S.SWITCH_ON_DISABLED, 0x86, False, 0, 2, True),
]


@pytest.mark.parametrize("num,frm,cw,fault,prev,qso,stopped,to", TABLE)
def test_transition(num, frm, cw, fault, prev, qso, stopped, to):
    assert cia402.step(frm, cw, fault=fault, previous_controlword=prev, quick_stop_option=qso, stopped=stopped) == (to, num)
    assert cia402.next_state(frm, cw, fault=fault, previous_controlword=prev, quick_stop_option=qso, stopped=stopped) is to


@pytest.mark.parametrize("frm,cw,fault,prev,qso,stopped", HOLD)
def test_no_transition(frm, cw, fault, prev, qso, stopped):
    assert cia402.step(frm, cw, fault=fault, previous_controlword=prev, quick_stop_option=qso, stopped=stopped) == (frm, None)


def test_every_numbered_transition_is_covered():
    assert {row[0] for row in TABLE} == set(range(1, 17))


@pytest.mark.parametrize("state,sw", [
    (S.NOT_READY_TO_SWITCH_ON, 0x0200),
    (S.SWITCH_ON_DISABLED, 0x0240),
    (S.READY_TO_SWITCH_ON, 0x0231),
    (S.SWITCHED_ON, 0x0233),
    (S.OPERATION_ENABLED, 0x0237),
    (S.QUICK_STOP_ACTIVE, 0x0217),
    (S.FAULT_REACTION_ACTIVE, 0x021F),
    (S.FAULT, 0x0208),
])
def test_statusword(state, sw):
    assert cia402.statusword(state) == sw
    assert cia402.state_from_statusword(sw) is state
    assert cia402.state_from_statusword(cia402.statusword(state, internal_limit=True, warning=True)) is state


def test_statusword_flags():
    assert cia402.statusword(S.OPERATION_ENABLED, internal_limit=True) & 0x0800
    assert cia402.statusword(S.OPERATION_ENABLED, target_reached=True) & 0x0400
    assert not cia402.statusword(S.OPERATION_ENABLED, remote=False) & 0x0200
    with pytest.raises(ProtocolError):
        cia402.state_from_statusword(0x0001)


def test_commands_decode():
    assert cia402.decode_command(0x0E) is C.SHUTDOWN  # bit 3 is don't-care for shutdown
    assert cia402.decode_command(0x0D) is C.DISABLE_VOLTAGE
    assert cia402.decode_command(0x0B) is C.QUICK_STOP
    assert cia402.decode_command(0x87) is None
    assert cia402.torque_allowed(S.OPERATION_ENABLED) and not cia402.torque_allowed(S.QUICK_STOP_ACTIVE)
