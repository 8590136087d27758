"""The emulator's physics: plant + sensors per control period with each engine, and MuJoCo as a peer.

``measure(quick=False)`` returns (µs unless the key says otherwise; ``_p99`` the 99th percentile),
as top-level keys of tools/bench's JSON:

- ``plant_step_us`` / ``plant_step_us_p99``: one control period of the default config's plant with
  its sensors, default engine (``physics.engine`` of configs/lwr2.yaml): ``sense()`` then
  ``advance()``, 2 joints, 1 ms, 2 RK4 sub-steps;
- ``plant_step_us_pinocchio``, ``plant_step_us_mujoco`` (each with ``_p99``): the same per engine;
- ``emulator_rtf``: real-time factor of the default engine, control period / ``plant_step_us``;
- ``peer_mujoco``: ``ours_us`` (the pinocchio engine: our RK4 around pinocchio's ABA) and
  ``theirs_us`` (MuJoCo's RK4 on the same model) per period with the sensors, ``ratio`` =
  theirs / ours (above 1: ours is faster), and ``max_dq_rad``, the largest difference of the
  link angles q between the engines over one trajectory period (10 s) in closed loop under the
  non-adaptive law, directly coupled (2 s in quick mode);
- ``physics``: ``engine`` (the default), ``aba_us`` (one pinocchio ABA call from Python on the
  same arm, the physics floor: 8 per period; timed in the same rounds), ``plant_step_over_aba``
  (the default engine's step in ABA calls), ``advance_us_<engine>`` and ``sense_us`` (the parts),
  ``agreement_s`` (the closed-loop run's length), ``n_joints``, ``period_s``, ``substeps``;
- quick mode only, ``physics_checks``: ``agreement_pass`` (max_dq_rad <= 1e-3 rad),
  ``step_to_aba_pass`` (plant_step_over_aba <= 33: the issue's 30 µs at its 0.9 µs ABA) and
  ``peer_ratio_pass`` (ratio >= 0.5: our engine within twice MuJoCo's time; the former plant
  was at 0.3).

Timing: each step is timed alone (``perf_counter``), the engines and the ABA interleaved in rounds
so that a load change on the shared machine hits all alike; medians and p99 over all rounds.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import numpy as np
import pinocchio as pin

from firmware_sim.physics import FlexibleJointPlant, build_plant
from hilbridge.config import PHYSICS_ENGINES, HilConfig, load_config
from hilbridge.control import Desired, initial_state, make_params, step
from hilbridge.experiment.runner import DirectLink
from hilbridge.model.robot import RobotModel, build_robot
from hilbridge.trajectory import make_trajectory

AGREEMENT_RAD = 1e-3
MAX_STEP_OVER_ABA = 33.0
MIN_PEER_RATIO = 0.5


def closed_loop_q(cfg: HilConfig, robot: RobotModel, engine: str, cycles: int, *, law: str = "nonadaptive") -> np.ndarray:
    """The plant's true link angles q (cycles x n, rad) of ``cycles`` control cycles of ``law``
    on the config's trajectory, the plant of ``engine`` coupled directly (the demo's coupling)."""
    traj = make_trajectory(cfg.trajectory, robot, source=cfg.source_path)
    params = make_params(cfg, robot, law)  # type: ignore[arg-type]
    plant = build_plant(cfg, robot=robot, engine=engine)
    plant.reset_at_rest(traj(0.0)[0])
    link = DirectLink(plant, cfg.control.period_s)
    state = initial_state(params)
    q = np.empty((cycles, robot.n))
    times = np.arange(cycles) * cfg.control.period_s
    q_d, v_d, a_d = traj.sample(times)
    for k in range(cycles):
        q[k] = plant.engine.state()[:robot.n]
        cmd, state, _ = step(params, state, link.sample(), Desired(q_d[k], v_d[k], a_d[k]))
        link.command(cmd)
    return q


def max_dq_rad(cfg: HilConfig, robot: RobotModel, cycles: int) -> float:
    """max |q_pinocchio - q_mujoco| over ``cycles`` closed-loop cycles (see ``closed_loop_q``)."""
    a, b = (closed_loop_q(cfg, robot, e, cycles) for e in ("pinocchio", "mujoco"))
    return float(np.max(np.abs(a - b)))


def _time_steps(plants: dict[str, FlexibleJointPlant], robot: RobotModel, inputs: list[np.ndarray],
                period_s: float, rounds: int) -> dict[str, dict[str, list[float]]]:
    """Per engine, the times (s) of sense+advance, advance alone and sense alone, and of one
    pinocchio ABA call on the same arm (key ``aba``), interleaved round by round."""
    out: dict[str, dict[str, list[float]]] = {e: {"step": [], "advance": [], "sense": []} for e in plants}
    out["aba"] = {"call": []}
    model, data = robot.true, robot.true.createData()
    q, v, tau = np.full(robot.n, 0.5), np.full(robot.n, 0.1), np.ones(robot.n)
    aba, clock = pin.aba, time.perf_counter
    for _ in range(rounds):
        for name, plant in plants.items():
            times = out[name]
            for u in inputs:
                t0 = clock()
                plant.sense()
                t1 = clock()
                plant.advance(u, period_s)
                t2 = clock()
                times["step"].append(t2 - t0)
                times["sense"].append(t1 - t0)
            for u in inputs[:len(inputs) // 4]:
                t0 = clock()
                plant.advance(u, period_s)
                times["advance"].append(clock() - t0)
        calls = out["aba"]["call"]
        for _ in inputs:
            t0 = clock()
            aba(model, data, q, v, tau)
            calls.append(clock() - t0)
    return out


def _us(samples: list[float]) -> tuple[float, float]:
    a = np.asarray(samples) * 1e6
    return float(np.median(a)), float(np.percentile(a, 99))


def measure(quick: bool = False) -> dict[str, Any]:
    """The figures of the module docstring; quick mode: fewer steps, a 2 s agreement run, checks."""
    cfg = load_config()
    robot = build_robot(cfg)
    period = cfg.control.period_s
    traj = make_trajectory(cfg.trajectory, robot, source=cfg.source_path)
    plants = {}
    for engine in PHYSICS_ENGINES:
        plants[engine] = build_plant(cfg, robot=robot, engine=engine)
        plants[engine].reset_at_rest(traj(0.0)[0])
    # a torque that holds the arm against gravity, with a wobble: the plant moves, stays bounded
    hold = plants["pinocchio"].joint_torque()
    steps, rounds = (500, 4) if quick else (2000, 10)
    inputs = [hold + 5.0 * np.sin(2 * np.pi * 1.5 * k * period + np.arange(robot.n)) for k in range(steps)]
    _time_steps(plants, robot, inputs[:200], period, 1)  # warm-up
    times = _time_steps(plants, robot, inputs, period, rounds)
    aba = _us(times["aba"]["call"])[0]

    engine = cfg.physics.engine
    detail: dict[str, Any] = {"engine": engine, "n_joints": robot.n, "period_s": period,
                              "substeps": cfg.physics.substeps, "aba_us": aba}
    out: dict[str, Any] = {}
    for name in PHYSICS_ENGINES:
        med, p99 = _us(times[name]["step"])
        out[f"plant_step_us_{name}"], out[f"plant_step_us_{name}_p99"] = med, p99
        detail[f"advance_us_{name}"] = _us(times[name]["advance"])[0]
    detail["sense_us"] = _us(times[engine]["sense"])[0]
    out["plant_step_us"] = out[f"plant_step_us_{engine}"]
    out["plant_step_us_p99"] = out[f"plant_step_us_{engine}_p99"]
    detail["plant_step_over_aba"] = out["plant_step_us"] / aba
    out["emulator_rtf"] = period * 1e6 / out["plant_step_us"]
    cycles = int(round((2.0 if quick else traj.period_s) / period))
    ours, theirs = out["plant_step_us_pinocchio"], out["plant_step_us_mujoco"]
    dq = max_dq_rad(cfg, robot, cycles)
    out["peer_mujoco"] = {"ours_us": ours, "theirs_us": theirs, "ratio": theirs / ours, "max_dq_rad": dq}
    detail["agreement_s"] = cycles * period
    out["physics"] = detail
    if quick:
        out["physics_checks"] = {
            "agreement_pass": bool(dq <= AGREEMENT_RAD),
            "step_to_aba_pass": bool(detail["plant_step_over_aba"] <= MAX_STEP_OVER_ABA),
            "peer_ratio_pass": bool(out["peer_mujoco"]["ratio"] >= MIN_PEER_RATIO),
        }
    return out


def main() -> None:
    """``python -m hilbridge.benchmarks.physics [--quick]``: the figures as JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    print(json.dumps(measure(quick=parser.parse_args().quick), indent=2))


if __name__ == "__main__":
    main()
