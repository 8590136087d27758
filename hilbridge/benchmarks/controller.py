"""The cost of one control step (``hilbridge.control.step``) against pinocchio's own floor.

``measure(quick=False)`` returns, for the 2-DOF arm (configs/lwr2.yaml, 1 kHz) and the 7-DOF arm
(configs/lwr7.yaml, 2 kHz), keys ``2dof`` and ``7dof`` of each dict:

- ``controller_step_us``, ``controller_step_us_p99``: one step of the adaptive law (the costliest:
  it adapts in every measured cycle), median and 99th percentile of single calls, µs;
- ``controller_step_us_laws``: the median of each law (full mode only);
- ``pinocchio_aba_us``, ``pinocchio_regressor_us``: pinocchio's articulated-body algorithm and its
  joint-torque regressor on the same model, per call (median of blocks of calls), µs: the floor,
  what one call into pinocchio's C++ costs on this machine now;
- ``controller_step_to_aba``, ``controller_step_to_regressor``: the step's median over those;
- ``controller_checks``: ``step_to_aba_<arm>_pass``, the ratio against ``RATIO_LIMIT`` (quick mode).

Everything is measured in one run, the step and the floor interleaved round by round so that the
load of a shared machine falls on both alike: the ratios are the figures to compare between
machines and runs, the absolute times only within one run. The inputs are fixed (``step`` is a pure
function, its cost does not depend on the values) and chosen so that the clamps stay idle and the
adaptation runs.
"""

from __future__ import annotations

import functools
import gc
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin

from hilbridge.config import load_config
from hilbridge.control import Desired, initial_state, make_params, step
from hilbridge.model.robot import RobotModel, build_robot
from hilbridge.signals import DriveMeasurements

ARMS = {"2dof": "lwr2.yaml", "7dof": "lwr7.yaml"}
#: Quick-mode limit of step / ABA for both arms, generous: the issue's targets are 25 µs over
#: 0.9 µs (2-DOF, about 28) and 60 µs over the 7-DOF ABA (about 30); the straightforward step
#: (before issue 8) measured about 110 (2-DOF) and 50 (7-DOF), this one about 15 and 10.
RATIO_LIMIT = 40.0
_BLOCK = 100  # calls per timed block of the floor (a single ABA call is near the clock's resolution)


def _inputs(robot: RobotModel) -> tuple[DriveMeasurements, Desired]:
    n = robot.n
    rng = np.random.default_rng(0)
    lo, hi = robot.position_limit_rad[:, 0], robot.position_limit_rad[:, 1]
    q = 0.5 * (lo + hi) + rng.uniform(-0.3, 0.3, n)
    tau = rng.uniform(-0.1, 0.1, n) * robot.torque_limit_nm
    meas = DriveMeasurements(link_position_rad=q, motor_position_rad=q + tau / robot.stiffness_nm_per_rad,
                             joint_torque_nm=tau, joint_torque_rate_nm_per_s=rng.uniform(-1.0, 1.0, n))
    return meas, Desired(q + 0.01, rng.uniform(-0.1, 0.1, n), rng.uniform(-0.1, 0.1, n))


def _measure_arm(config: str, samples: int, laws: tuple[str, ...]) -> dict[str, Any]:
    cfg = load_config(config)
    robot = build_robot(cfg)
    meas, desired = _inputs(robot)
    steps: dict[str, Callable[[], object]] = {}
    for law in laws:
        params = make_params(cfg, robot, law)  # type: ignore[arg-type]
        _, state, _ = step(params, initial_state(params), meas, desired)  # a previous sample: the full path
        _, _, info = step(params, state, meas, desired)
        if law == "adaptive" and not info.adapting:
            raise AssertionError("benchmark inputs do not make the adaptive law adapt")
        steps[law] = functools.partial(step, params, state, meas, desired)
    model = robot.known
    data = model.createData()
    q, v, a = (np.asarray(meas.link_position_rad), np.full(robot.n, 0.1), np.full(robot.n, 0.2))

    def aba() -> None:
        for _ in range(_BLOCK):
            pin.aba(model, data, q, v, a)

    def regressor() -> None:
        for _ in range(_BLOCK):
            pin.computeJointTorqueRegressor(model, data, q, v, a)

    floor = {"aba": aba, "regressor": regressor}
    step_us: dict[str, list[float]] = {law: [] for law in laws}
    floor_us: dict[str, list[float]] = {k: [] for k in floor}
    per_round = 20
    clock = time.perf_counter
    for fn in (*steps.values(), *floor.values()):  # warm-up
        for _ in range(50):
            fn()
    gc.collect()
    for _ in range(max(1, samples // per_round)):
        for law, fn in steps.items():
            times = step_us[law]
            for _ in range(per_round):
                t0 = clock()
                fn()
                times.append((clock() - t0) * 1e6)
        for name, fn in floor.items():
            t0 = clock()
            fn()
            floor_us[name].append((clock() - t0) * 1e6 / _BLOCK)
    med = {law: float(np.median(t)) for law, t in step_us.items()}
    out = {
        "step_us": med["adaptive"],
        "step_us_p99": float(np.percentile(step_us["adaptive"], 99)),
        "laws": med,
        "aba_us": float(np.median(floor_us["aba"])),
        "regressor_us": float(np.median(floor_us["regressor"])),
    }
    return out


def measure(quick: bool = False) -> dict[str, Any]:
    """The figures of the module docstring; quick mode: fewer samples (a few seconds) and the checks."""
    samples = 2000 if quick else 20000
    laws = ("adaptive",) if quick else ("baseline", "nonadaptive", "adaptive")
    arms = {arm: _measure_arm(config, samples, laws) for arm, config in ARMS.items()}
    out: dict[str, Any] = {
        "controller_step_us": {arm: r["step_us"] for arm, r in arms.items()},
        "controller_step_us_p99": {arm: r["step_us_p99"] for arm, r in arms.items()},
        "pinocchio_aba_us": {arm: r["aba_us"] for arm, r in arms.items()},
        "pinocchio_regressor_us": {arm: r["regressor_us"] for arm, r in arms.items()},
        "controller_step_to_aba": {arm: r["step_us"] / r["aba_us"] for arm, r in arms.items()},
        "controller_step_to_regressor": {arm: r["step_us"] / r["regressor_us"] for arm, r in arms.items()},
    }
    if not quick:
        out["controller_step_us_laws"] = {arm: r["laws"] for arm, r in arms.items()}
    else:
        out["controller_checks"] = {f"step_to_aba_{arm}_pass": bool(ratio <= RATIO_LIMIT)
                                    for arm, ratio in out["controller_step_to_aba"].items()}
    return out


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(measure(quick="--quick" in sys.argv[1:]), indent=2))
