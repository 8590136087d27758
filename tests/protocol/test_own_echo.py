"""OwnEcho: the copies of a bus object's own frames recognised, in order, one per frame sent."""

from __future__ import annotations

import pytest

from hilbridge.errors import ConfigError
from hilbridge.protocol.own_echo import OwnEcho


def test_copy_of_a_sent_frame_is_taken_once():
    e = OwnEcho()
    e.sent(0x80, b"")
    assert e.take(0x80, b"")
    assert not e.take(0x80, b""), "a second copy is someone else's frame"
    assert (e.dropped, e.lost, len(e)) == (1, 0, 0)


def test_frames_of_others_pass_while_ours_are_pending():
    e = OwnEcho()
    e.sent(0x201, b"\x01\x02")
    assert not e.take(0x181, b"\x01\x02")  # another COB-ID
    assert not e.take(0x201, b"\x01\x03")  # same COB-ID, other data
    assert e.take(0x201, b"\x01\x02")
    assert len(e) == 0


def test_equal_frames_sent_twice_come_back_twice():
    e = OwnEcho()
    for _ in range(2):
        e.sent(0x77F, b"\x05")
    assert e.take(0x77F, b"\x05") and e.take(0x77F, b"\x05")
    assert not e.take(0x77F, b"\x05")


def test_lost_copies_are_forgotten_when_a_later_one_comes():
    e = OwnEcho()
    e.sent(0x181, b"\x01")
    e.sent(0x281, b"\x02")
    e.sent(0x182, b"\x03")
    assert e.take(0x182, b"\x03")  # the first two were lost on the way: ours come back in order
    assert (e.dropped, e.lost, len(e)) == (1, 2, 0)
    assert not e.take(0x181, b"\x01"), "forgotten: a late equal frame is someone else's"


def test_pending_frames_are_bounded():
    e = OwnEcho(max_pending=3)
    for i in range(5):
        e.sent(0x100 + i, b"")
    assert len(e) == 3
    assert not e.take(0x100, b""), "the oldest were forgotten"
    assert e.take(0x102, b"")


def test_nothing_pending_takes_nothing():
    assert not OwnEcho().take(0x80, b"")


def test_max_pending_must_be_positive():
    with pytest.raises(ConfigError, match="max_pending"):
        OwnEcho(max_pending=0)


def test_a_frame_sent_outside_the_order_is_recognised_wherever_its_copy_comes():
    # the master's heartbeat: registered by python-can's periodic task, sent after a SYNC that
    # was registered later, so its copy comes second
    e = OwnEcho()
    e.sent_unordered(0x77F, b"\x05")
    e.sent(0x80, b"")
    assert len(e) == 2
    assert e.take(0x80, b"") and e.take(0x77F, bytearray(b"\x05"))
    assert (e.dropped, e.lost, len(e)) == (2, 0, 0), "the SYNC's copy did not make the heartbeat lost"
    assert not e.take(0x77F, b"\x05"), "one copy per frame sent"


def test_unordered_copies_expected_are_bounded():
    e = OwnEcho()
    for _ in range(100):
        e.sent_unordered(0x77F, b"\x05")
    assert len(e) == 8
