"""The plant's sample at a SYNC into a drive's object dictionary (the sensor side of the drive).

A sample is one joint's sensed values by signal name (SI, link side), the sensor signals of the
signal table (:mod:`hilbridge.protocol.signal_table`, origin ``SENSOR``). Each value goes into
its object in the object's resolution, so whatever a TPDO maps of them is what the plant sensed;
a signal scaled per mille of a rated value (0x6078 current of 0x6075 rated current) uses the
value in this drive's dictionary. Derived CiA 402 values are written too: 0x6064 position actual
value and 0x60E4:01 additional position actual value (motor side), in counts of
``POSITION_RAD_PER_COUNT``, and 0x606C velocity actual value in counts/s, the backward difference
of 0x6064 over one period.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from hilbridge.errors import NonFiniteSignalError, ProtocolError
from hilbridge.protocol.constants import OD_ADDITIONAL_POSITION, OD_POSITION_ACTUAL, OD_VELOCITY_ACTUAL
from hilbridge.protocol.signal_table import MEASURED, POSITION_RAD_PER_COUNT, Origin
from hilbridge.signals import DriveMeasurements

from .counters import NodeCounters
from .objects import ObjectStore

#: One joint's sensed values at a SYNC instant: signal name -> SI value (link side).
JointSample = Mapping[str, float]

SENSED = tuple(s for s in MEASURED if s.origin is Origin.SENSOR)
#: name -> (object key, resolution (per unit of the rated object if rated), rated key or None, low, high)
_PLAN = {s.name: (s.key, s.resolution, s.rated_by, s.data_type.raw_min, s.data_type.raw_max) for s in SENSED}
_I32_MIN, _I32_MAX = -(1 << 31), (1 << 31) - 1
_POS_ACT, _ADD_POS, _VEL_ACT = (OD_POSITION_ACTUAL, 0), (OD_ADDITIONAL_POSITION, 1), (OD_VELOCITY_ACTUAL, 0)


def joint_samples(meas: DriveMeasurements, n_joints: int) -> list[dict[str, float]]:
    """Per joint, the sensed signals present in ``meas`` (None fields are not measured)."""
    present = [(s.name, np.asarray(v, dtype=float).tolist()) for s in SENSED
               if (v := getattr(meas, s.name)) is not None]
    return [{name: values[j] for name, values in present} for j in range(n_joints)]


def _counts(x_rad: float) -> int:
    return max(_I32_MIN, min(_I32_MAX, round(x_rad / POSITION_RAD_PER_COUNT)))


def store_sample(store: ObjectStore, sample: JointSample, counters: NodeCounters, *,
                 period_s: float, previous_link_counts: int | None) -> int | None:
    """Write ``sample`` into ``store`` and return 0x6064 in counts (pass it back next period).

    Each value is rounded to its object's resolution and saturated to its range (each saturation
    counted in ``counters.saturated``); a NaN or infinite value raises ``NonFiniteSignalError``
    and a name that is not a sensor signal of the table ``ProtocolError`` (the values before it
    are already stored). 0x606C is written only when ``previous_link_counts`` (0x6064 one period
    of ``period_s`` seconds ago) is known. Returns None when the sample has no link position.
    """
    values = store.values
    for name, value in sample.items():
        try:
            key, resolution, rated, lo, hi = _PLAN[name]
        except KeyError:
            raise ProtocolError(f"sample has {name!r}, not a sensor signal of the table: {sorted(_PLAN)}") from None
        if rated is not None:
            resolution *= int(values[rated])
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
    link = _counts(q)
    values[_POS_ACT] = link
    theta = sample.get("motor_position_rad")
    if theta is not None:
        values[_ADD_POS] = _counts(theta)
    if previous_link_counts is not None and period_s > 0:
        v = round((link - previous_link_counts) / period_s)
        values[_VEL_ACT] = max(_I32_MIN, min(_I32_MAX, v))
    return link


__all__ = ["JointSample", "SENSED", "joint_samples", "store_sample"]

