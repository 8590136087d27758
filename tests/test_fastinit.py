"""hilbridge.fastinit: the cheaper __init__ of the per-cycle frozen dataclasses changes nothing else."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest

from hilbridge.control.laws import ControllerState, Desired
from hilbridge.errors import ProtocolError
from hilbridge.fastinit import fast_init
from hilbridge.master.cycle import CycleSample
from hilbridge.master.layout import DecodedCycle
from hilbridge.protocol.frames import Frame
from hilbridge.signals import DriveCommands, DriveMeasurements


@dataclasses.dataclass(frozen=True, slots=True)
class _Slots:
    a: int
    b: str = "x"


@dataclasses.dataclass(frozen=True)
class _Dict:
    a: int
    b: tuple = ()

    def __post_init__(self) -> None:
        if self.a < 0:
            raise ValueError("a < 0")


@pytest.mark.parametrize("cls", [_Slots, _Dict])
def test_same_values_defaults_equality_hash_replace_pickle_and_still_frozen(cls):
    before = cls(3), cls(4, cls.__dataclass_fields__["b"].default)
    fast = fast_init(cls)
    assert fast is cls and cls.__init__.__qualname__.endswith("__init__")
    x = cls(3)
    assert x == before[0] and hash(x) == hash(before[0]) and x != before[1]
    assert cls(a=4) == before[1]
    assert dataclasses.replace(x, a=5) == cls(5)
    assert pickle.loads(pickle.dumps(x)) == x
    with pytest.raises(dataclasses.FrozenInstanceError):
        x.a = 9  # type: ignore[misc]
    with pytest.raises(TypeError):
        cls()  # a required field missing is the same TypeError
    with pytest.raises(TypeError):
        cls(1, "y", 3)


def test_post_init_still_runs():
    fast_init(_Dict)
    with pytest.raises(ValueError, match="a < 0"):
        _Dict(-1)


def test_classes_it_does_not_cover_keep_their_init():
    @dataclasses.dataclass(frozen=True)
    class WithFactory:
        a: list = dataclasses.field(default_factory=list)

    @dataclasses.dataclass
    class NotFrozen:
        a: int

    for cls in (WithFactory, NotFrozen):
        init = cls.__init__
        assert fast_init(cls).__init__ is init


def test_the_per_cycle_classes_have_it_and_behave_as_before():
    a = np.zeros(2)
    for cls in (DriveMeasurements, DriveCommands, ControllerState, Desired, CycleSample, DecodedCycle, Frame):
        assert cls.__init__.__code__.co_filename.startswith("<fast_init"), cls
    m = DriveMeasurements(link_position_rad=a, motor_position_rad=a, joint_torque_nm=a, joint_torque_rate_nm_per_s=a)
    assert m.statusword is None and m.link_position_rad is a
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.statusword = a  # type: ignore[misc]
    assert ControllerState(p_hat=a, q_fine_prev=None, v_est=a).prev_age == 1
    # Frame's own checks (__post_init__) still run, and still make the data immutable
    assert Frame(0x181, bytearray(b"\x01")).data == b"\x01"
    assert isinstance(Frame(0x181, bytearray(b"\x01")).data, bytes)
    with pytest.raises(ProtocolError):
        Frame(0x800)
    with pytest.raises(ProtocolError):
        Frame(0x181, bytes(9))
