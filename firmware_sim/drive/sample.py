"""The plant's sample at a SYNC into a drive's object dictionary (the sensor side of the drive).

A sample is one joint's sensed values by signal name (SI, link side), the sensor signals of the
signal table (:mod:`hilbridge.protocol.signal_table`, origin ``SENSOR``). Each value goes into
its object in the object's resolution, so whatever a TPDO maps of them is what the plant sensed;
a signal scaled per mille of a rated value (0x6078 current of 0x6075 rated current) uses the
value in this drive's dictionary. Derived CiA 402 values are written too: 0x6064 position actual
value and 0x60E4:01 additional position actual value (motor side), in counts of
``POSITION_RAD_PER_COUNT``, and 0x606C velocity actual value in counts/s, the backward difference
of 0x6064 over one period.

Which object holds which signal, and its scale, is the drive's profile
(:mod:`hilbridge.protocol.profile`): :func:`sample_plan` of the node's binding; without one, the
signal table's objects (the ``ours`` profile). A profile that maps 0x6064 or 0x60E4:01 itself (the
generic CiA 402 drive: motor increments in 0x6064, the output encoder in 0x60E4:01) gets its
values there and no derived ones; a scale by drive objects (0x608F, 0x6091, 0x6076) uses this
drive's values of them at each sample, so a drive reconfigured by SDO reports in its new units.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from hilbridge.errors import NonFiniteSignalError, ProtocolError
from hilbridge.protocol.constants import OD_ADDITIONAL_POSITION, OD_POSITION_ACTUAL, OD_VELOCITY_ACTUAL
from hilbridge.protocol.profile import DriveBinding
from hilbridge.protocol.signal_table import MEASURED, POSITION_RAD_PER_COUNT, Origin
from hilbridge.signals import DriveMeasurements

from .counters import NodeCounters
from .objects import ObjectStore

#: One joint's sensed values at a SYNC instant: signal name -> SI value (link side).
JointSample = Mapping[str, float]

SENSED = tuple(s for s in MEASURED if s.origin is Origin.SENSOR)
Key = tuple[int, int]
#: name -> (object key, factor, keys it is multiplied by, keys it is divided by, low, high)
SamplePlan = Mapping[str, tuple[Key, float, tuple[Key, ...], tuple[Key, ...], int, int]]
_PLAN: SamplePlan = {s.name: (s.key, s.resolution, (s.rated_by,) if s.rated_by else (), (),
                              s.data_type.raw_min, s.data_type.raw_max) for s in SENSED}


def sample_plan(binding: DriveBinding | None) -> SamplePlan:
    """Where the drive of ``binding`` stores each sensed signal, and its scale (None: the table's)."""
    if binding is None:
        return _PLAN
    out = {}
    for s in binding.measured:
        if s.origin is not Origin.SENSOR:
            continue
        sc = binding.scales[s.name]
        out[s.name] = (s.key, sc.factor, sc.times, sc.per, s.data_type.raw_min, s.data_type.raw_max)
    return _PLAN if out == _PLAN else out  # the table's drive keeps its derived 0x6064/0x60E4
_I32_MIN, _I32_MAX = -(1 << 31), (1 << 31) - 1
_POS_ACT, _ADD_POS, _VEL_ACT = (OD_POSITION_ACTUAL, 0), (OD_ADDITIONAL_POSITION, 1), (OD_VELOCITY_ACTUAL, 0)


def joint_samples(meas: DriveMeasurements, n_joints: int) -> list[dict[str, float]]:
    """Per joint, the sensed signals present in ``meas`` (None fields are not measured)."""
    present = [(s.name, np.asarray(v, dtype=float).tolist()) for s in SENSED
               if (v := getattr(meas, s.name)) is not None]
    return [{name: values[j] for name, values in present} for j in range(n_joints)]


def store_sample(store: ObjectStore, sample: JointSample, counters: NodeCounters, *,
                 period_s: float, previous_link_counts: int | None, plan: SamplePlan = _PLAN) -> int | None:
    """Write ``sample`` into ``store`` and return 0x6064 in counts (pass it back next period).

    Each value is rounded to its object's resolution and saturated to its range (each saturation
    counted in ``counters.saturated``); a NaN or infinite value raises ``NonFiniteSignalError``
    and a name that is not a sensor signal of the table ``ProtocolError`` (the values before it
    are already stored). 0x606C is written only when ``previous_link_counts`` (0x6064 one period
    of ``period_s`` seconds ago) is known. Returns None when the sample has no link position.
    ``plan``: where this drive keeps each signal (:func:`sample_plan`); a sensed signal its
    drive does not have (a joint torque on a drive without the sensor) is not stored.
    """
    values = store.values
    for name, value in sample.items():
        try:
            key, resolution, times, per, lo, hi = plan[name]
        except KeyError:
            if plan is not _PLAN and name in _PLAN:
                continue  # the plant senses it, this drive has no such sensor
            raise ProtocolError(f"sample has {name!r}, not a sensor signal of the table: {sorted(_PLAN)}") from None
        if times or per:  # scaled by drive objects (0x6075, 0x608F, ...): most signals are not
            for k in times:
                resolution *= int(values[k])
            for k in per:
                resolution /= int(values[k])
        try:  # scaling.to_raw: round to nearest, saturate with a count, NaN/inf raise
            r = round(value / resolution)
        except (ValueError, OverflowError):
            raise NonFiniteSignalError(name, value) from None
        if r > hi:
            r = hi
            counters.saturated += 1
        elif r < lo:
            r = lo
            counters.saturated += 1
        values[key] = r
    q = sample.get("link_position_rad")
    if q is None:
        return None
    # counts of POSITION_RAD_PER_COUNT, saturated to int32, written out: every joint, every SYNC
    if plan is _PLAN:
        link = round(q / POSITION_RAD_PER_COUNT)
        link = _I32_MAX if link > _I32_MAX else _I32_MIN if link < _I32_MIN else link
        values[_POS_ACT] = link
        theta = sample.get("motor_position_rad")
        if theta is not None:
            c = round(theta / POSITION_RAD_PER_COUNT)
            values[_ADD_POS] = _I32_MAX if c > _I32_MAX else _I32_MIN if c < _I32_MIN else c
    else:  # the profile's own objects hold the positions (see sample_plan); 0x606C follows 0x6064
        link = int(values[_POS_ACT])
    if previous_link_counts is not None and period_s > 0:
        v = round((link - previous_link_counts) / period_s)
        values[_VEL_ACT] = _I32_MAX if v > _I32_MAX else _I32_MIN if v < _I32_MIN else v
    return link


__all__ = ["JointSample", "SENSED", "SamplePlan", "joint_samples", "sample_plan", "store_sample"]

