"""Replay a recorded GUIDED setpoint schedule through the airframe and compare the responses.

The yardstick for the airframe's fidelity is the real ArduCopter firmware, not our own
expectations: a recording of its response to 20 Hz velocity setpoints
(``benchmarks/reference/``) is replayed here, setpoint for setpoint, and the horizontal
velocities are compared where the firmware measured them. Shared by the fidelity benchmark,
its test and the figure of docs/airframe.md, so the numbers quoted are the numbers checked.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vehicle.airframe.quadrotor import Quadrotor

SETPOINT_PERIOD = 0.05  # s: the recording's setpoints were sent at 20 Hz from t = 0
STEP = (2.0, 6.0, 2.0)  # the forward step: from t = 2 s to 6 s, 0 -> 2 m/s
POLICY_LIKE_FROM = 15.0  # s: from here on the schedule is a policy-like random target


@dataclass(frozen=True)
class Recording:
    """A recorded response: row times (s), setpoint in force and measured velocity (n, 2)."""

    t: np.ndarray
    setpoint: np.ndarray
    velocity: np.ndarray

    @classmethod
    def read(cls, path: str | Path) -> Recording:
        """The reference CSV (columns t_s, sp_vx, sp_vy, vx, vy, ...)."""
        d = np.genfromtxt(path, delimiter=",", names=True)
        return cls(d["t_s"], np.c_[d["sp_vx"], d["sp_vy"]], np.c_[d["vx"], d["vy"]])

    def schedule(self) -> np.ndarray:
        """The setpoint sent at each 20 Hz tick k·SETPOINT_PERIOD, (K, 2).

        A row shows a new setpoint only once it is in force, a little after its tick, so the
        setpoint of tick k is the one shown on the first row after it.
        """
        ticks = np.arange(int(self.t[-1] / SETPOINT_PERIOD) + 1) * SETPOINT_PERIOD
        rows = np.minimum(np.searchsorted(self.t, ticks + 1e-9), len(self.t) - 1)
        return self.setpoint[rows]


@dataclass(frozen=True)
class Response:
    """Our airframe's response, sampled every physics step: times (s), velocity (n, 2)."""

    t: np.ndarray
    velocity: np.ndarray


def replay(quad: Quadrotor, schedule: np.ndarray, height: float = 1.5) -> Response:
    """Hover at ``height``, then fly each setpoint for one period, through the one entry point
    both front doors use (``set_velocity_target``, NED)."""
    if abs(quad.control_period - SETPOINT_PERIOD) > 1e-9:
        raise ValueError(f"the vehicle's control period {quad.control_period} s is not the "
                         f"recording's setpoint period {SETPOINT_PERIOD} s")
    quad.reset(position=(0.0, 0.0, -height))
    steps = round(SETPOINT_PERIOD / quad.dt)
    t, v = [0.0], [quad.state.velocity[:2].copy()]
    for sp in schedule:
        if not quad.set_velocity_target((float(sp[0]), float(sp[1])), height, frame="ned"):
            raise RuntimeError("the vehicle refused a velocity target (not flying?)")
        for _ in range(steps):
            quad.advance(quad.dt)
            t.append(quad.t)
            v.append(quad.state.velocity[:2].copy())
    return Response(np.array(t), np.array(v))


def step_response(t: np.ndarray, speed: np.ndarray, step: tuple[float, float, float] = STEP
                  ) -> tuple[float, float]:
    """(90 % time after the step, overshoot) of ``speed`` along the step, linear between
    samples so the two sample rates compare fairly."""
    start, end, target = step
    m = (t >= start) & (t < end)
    tt, vv = t[m], speed[m]
    above = np.nonzero(vv >= 0.9 * target)[0]
    if not above.size:
        return float("inf"), float(vv.max() / target - 1.0)
    k = above[0]
    crossing = tt[k]
    if k > 0:
        frac = (0.9 * target - vv[k - 1]) / (vv[k] - vv[k - 1])
        crossing = tt[k - 1] + frac * (tt[k] - tt[k - 1])
    return float(crossing - start), float(vv.max() / target - 1.0)


def rms_difference(ours: Response, theirs: Recording, t_from: float = 0.0) -> float:
    """RMS of the horizontal-velocity difference at the recording's rows from ``t_from`` on."""
    m = theirs.t >= t_from
    vx = np.interp(theirs.t[m], ours.t, ours.velocity[:, 0])
    vy = np.interp(theirs.t[m], ours.t, ours.velocity[:, 1])
    d2 = (vx - theirs.velocity[m, 0]) ** 2 + (vy - theirs.velocity[m, 1]) ** 2
    return float(np.sqrt(d2.mean()))


@dataclass(frozen=True)
class Fidelity:
    rise_90: float  # s, ours
    overshoot: float  # fraction, ours
    reference_rise_90: float
    reference_overshoot: float
    rms_all: float  # m/s over the whole schedule
    rms_policy_like: float  # m/s from POLICY_LIKE_FROM on


def fidelity(quad: Quadrotor, reference: Recording) -> tuple[Fidelity, Response]:
    """Replay the reference's schedule through ``quad`` and measure both responses."""
    ours = replay(quad, reference.schedule())
    rise, over = step_response(ours.t, ours.velocity[:, 0])
    ref_rise, ref_over = step_response(reference.t, reference.velocity[:, 0])
    return Fidelity(rise, over, ref_rise, ref_over, rms_difference(ours, reference),
                    rms_difference(ours, reference, POLICY_LIKE_FROM)), ours
