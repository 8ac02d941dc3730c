"""The velocity step test: fly it, log it, measure it.

Shared by the tests (tests/test_vehicle_*.py), the benchmark (benchmarks/airframe.py) and
the figure of docs/airframe.md, so the numbers the docs quote are the numbers the tests check.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vehicle.airframe.quadrotor import Quadrotor


@dataclass(frozen=True)
class StepLog:
    """A flown step, sampled every control period (t = 0 is the step)."""

    t: np.ndarray  # (n,) s
    position: np.ndarray  # (n, 3) NED, m
    velocity: np.ndarray  # (n, 3) NED, m/s
    euler: np.ndarray  # (n, 3) rad
    motor_commands: np.ndarray  # (n, 4)
    target_ned: np.ndarray  # (2,) the horizontal velocity target in NED, m/s


@dataclass(frozen=True)
class StepMetrics:
    """Classic step-response figures along the target direction."""

    rise_time_90: float  # s from the step to first reaching 90 % of the target speed
    overshoot: float  # peak speed along the target over the target, minus 1 (fraction)
    height_change: float  # largest |height - height before the step|, m
    cross_track_speed: float  # largest |velocity across the target direction|, m/s


def fly_step(quad: Quadrotor, velocity: tuple[float, float], height: float = 1.5,
             frame: str = "heading", yaw: float = 0.0, duration: float = 4.0,
             settle: float = 1.0, sample: float | None = None) -> StepLog:
    """Hover at ``height`` with ``yaw`` for ``settle`` s, then step to ``velocity``.

    The default 4 s after the step is the window of the firmware's recorded step
    (benchmarks/reference: 2-6 s), so the overshoot compares with its own. Samples every
    ``sample`` s (default: the control period) from the step on, the way the Gymnasium env
    reads the vehicle.
    """
    sample = quad.control_period if sample is None else sample
    quad.reset(position=(0.0, 0.0, -height), yaw=yaw)
    quad.advance(settle)
    if not quad.set_velocity_target(velocity, height, frame=frame):
        raise RuntimeError("the vehicle refused the velocity target")
    vn = quad.get_property("ap/cmd/vn-mps")
    ve = quad.get_property("ap/cmd/ve-mps")
    rows = []
    n = round(duration / sample)
    s = quad.state
    rows.append((0.0, s.position, s.velocity, s.euler, s.motor_commands))
    t0 = s.t
    for _ in range(n):
        quad.advance(sample)
        s = quad.state
        rows.append((s.t - t0, s.position, s.velocity, s.euler, s.motor_commands))
    return StepLog(
        t=np.array([r[0] for r in rows]),
        position=np.array([r[1] for r in rows]),
        velocity=np.array([r[2] for r in rows]),
        euler=np.array([r[3] for r in rows]),
        motor_commands=np.array([r[4] for r in rows]),
        target_ned=np.array([vn, ve]),
    )


def step_metrics(log: StepLog) -> StepMetrics:
    """Rise time to 90 %, overshoot, height change and cross-track speed of a step."""
    speed = float(np.linalg.norm(log.target_ned))
    if speed == 0.0:
        raise ValueError("a step to zero velocity has no direction")
    u = log.target_ned / speed
    along = log.velocity[:, :2] @ u
    across = log.velocity[:, :2] @ np.array([-u[1], u[0]])
    reached = np.nonzero(along >= 0.9 * speed)[0]
    rise = float(log.t[reached[0]]) if reached.size else float("inf")
    return StepMetrics(
        rise_time_90=rise,
        overshoot=float(along.max() / speed - 1.0),
        height_change=float(np.abs(log.position[:, 2] - log.position[0, 2]).max()),
        cross_track_speed=float(np.abs(across).max()),
    )
