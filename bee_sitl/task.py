"""The paper's task: the whole contract between the env and the onboard process.

Everything both front doors must agree on for a policy to fly over MAVLink the task it was
trained on lives here, once: the limits and timing (PAPER.md), how an action becomes a target
velocity and in which frame it is flown, how the observation is stacked, how the deterministic
action is taken, and how an episode ends. The env (``bee_sitl.env``) and the onboard process
(``bee_sitl.flight.onboard``) call these; neither restates them.
"""

from __future__ import annotations

import enum
import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from tunnels import Tunnel

TRAINING_TUNNELS = "1-6"  # the paper trains on tunnels 1-6 (a tunnels.parse_spec spec)
OBS_CHANNELS = 3  # |flow|/f, u̇/|flow|, v̇/|flow| (bee_sitl.camera)


class Outcome(enum.StrEnum):
    """How an episode ended; the strings are what results, recordings and figures carry."""

    SUCCESS = "success"  # crossed the goal line: terminated
    CRASH = "crash"  # touched a wall, column or baffle: terminated
    OUT_OF_BOUNDS = "out_of_bounds"  # left bounds_x: terminated
    TIMEOUT = "timeout"  # the time limit: truncated, not terminated


@dataclass(frozen=True)
class Task:
    a_max: float = 3.0  # m/s²: the action Box([-1, 1]²) is scaled by this, per axis
    v_max: float = 2.0  # m/s: the target velocity is clipped to this, per axis
    dt: float = 0.05  # s: control period (20 Hz); must equal the autopilot's
    time_limit: float = 30.0  # s: then the episode is truncated (not terminated)
    crash_reward: float = -1.0
    out_of_bounds_reward: float = -0.5
    gamma: float = 0.99
    # A cost for flying close to a surface, so that slowing down through a tight gap pays
    # (the progress reward alone never taught it): clearance_cost per step at contact,
    # falling linearly to 0 at clearance_margin (m) between the rotor disks and the surface.
    clearance_cost: float = 0.0
    clearance_margin: float = 0.0

    def clearance_penalty(self, gap: float) -> float:
        """The step's cost for a gap (m) between the rotor disks and the nearest surface."""
        if self.clearance_cost <= 0.0 or gap >= self.clearance_margin:
            return 0.0
        return self.clearance_cost * (1.0 - max(gap, 0.0) / self.clearance_margin)

    @property
    def max_steps(self) -> int:
        return round(self.time_limit / self.dt)

    def initial_target(self) -> np.ndarray:
        """The target velocity an episode starts from: rest, whatever the last one flew."""
        return np.zeros(2)

    def integrate(self, target: np.ndarray, action: np.ndarray) -> np.ndarray:
        """v ← clip(v + a·dt, −v_max, v_max) per axis, a = a_max·clip(action, −1, 1)."""
        # On Python floats, the same operations in the same order as numpy's: np.clip's
        # dispatch cost more than the rest of an env step's bookkeeping together.
        a_max, dt, v = self.a_max, self.dt, self.v_max
        out = np.empty(2)
        for i in range(2):
            a = a_max * min(max(float(action[i]), -1.0), 1.0)
            out[i] = min(max(float(target[i]) + a * dt, -v), v)
        return out

    def check_period(self, control_period: float) -> None:
        """The task's dt must be the vehicle's control period: one action per period.

        A mismatch would integrate the action over one period and fly it over another, so
        the policy would fly a different vehicle than it was trained on.
        """
        if not math.isclose(self.dt, control_period, rel_tol=0.0, abs_tol=1e-9):
            raise ValueError(f"task dt {self.dt:g} s differs from the vehicle's control period "
                             f"{control_period:g} s (BEE_CTRL_PERIOD); make them equal")

    def to_dict(self) -> dict:
        return asdict(self)


PAPER_TASK = Task()

# The frame rule. The paper's action is an acceleration in the heading frame; the task flies
# at a fixed heading of 0 (nose along +x), where the heading frame *is* local NED. So both
# front doors fly the target as a NED velocity at yaw HEADING: the env through
# ``Quadrotor.set_velocity_target(..., frame="ned", yaw=HEADING)``, the onboard process as a
# SET_POSITION_TARGET_LOCAL_NED velocity (the autopilot holds the yaw it took off with).
HEADING = 0.0  # rad


def velocity_ned(target: np.ndarray) -> tuple[float, float]:
    """The target velocity (heading frame, m/s) as the NED velocity both front doors send."""
    c, s = math.cos(HEADING), math.sin(HEADING)
    vx, vy = float(target[0]), float(target[1])
    return c * vx - s * vy, s * vx + c * vy


def judge(tunnel: Tunnel, position: np.ndarray, steps: int, task: Task,
          crashed: bool = False) -> Outcome | None:
    """The episode's outcome after ``steps`` control periods at ``position``, or None.

    In this order: a crash, leaving bounds, the goal line, then the time limit (the only
    truncation). ``crashed`` is the collision test's verdict (the env's scene, or the
    autopilot's crash report on the onboard side).
    """
    if crashed:
        return Outcome.CRASH
    if tunnel.out_of_bounds(position):
        return Outcome.OUT_OF_BOUNDS
    if tunnel.reached_goal(position):
        return Outcome.SUCCESS
    if steps >= task.max_steps:
        return Outcome.TIMEOUT
    return None


class FrameStack:
    """The observation: the last ``stack`` camera frames, newest first, (3·stack, H, W).

    ``newest()`` shifts the older frames back and returns the slot for the new frame, so a
    camera can render straight into it; ``push(obs)`` does the same with a finished frame.
    """

    def __init__(self, stack: int, height: int, width: int) -> None:
        if stack < 1:
            raise ValueError(f"frame_stack {stack}: must be at least 1")
        self.stack = stack
        self.array = np.zeros((OBS_CHANNELS * stack, height, width), np.float32)

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.array.shape  # type: ignore[return-value]

    def clear(self) -> None:
        self.array[:] = 0.0

    def newest(self) -> np.ndarray:
        if self.stack > 1:
            self.array[OBS_CHANNELS:] = self.array[:-OBS_CHANNELS].copy()
        return self.array[:OBS_CHANNELS]

    def push(self, obs: np.ndarray) -> np.ndarray:
        self.newest()[:] = obs
        return self.array


def deterministic_action(net: Any, obs: np.ndarray, target: np.ndarray | None = None
                         ) -> np.ndarray:
    """The policy's deterministic actions for a batch (B, C, H, W): the mean, clipped to [-1, 1].

    ``net`` is a ``bee_sitl.learning.policy.MeanAction`` (it sees the observation only) or a
    flow law (``bee_sitl.laws``: it also reads the target velocities (B, 2) it steers);
    evaluation, the onboard process and model selection all act through this one call.
    """
    import torch

    with torch.no_grad():
        x = torch.as_tensor(np.asarray(obs, np.float32))
        out = (net(x) if target is None
               else net(x, torch.as_tensor(np.asarray(target, np.float32)))).numpy()
    return np.clip(out, -1.0, 1.0)
