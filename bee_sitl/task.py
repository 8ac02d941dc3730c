"""The paper's task in numbers: action and velocity limits, timing, rewards (PAPER.md).

One place for these constants: the env, the onboard client and the evaluator all read them
from here, so a trained policy flies the same task in-process and over MAVLink.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class Task:
    a_max: float = 3.0  # m/s²: the action Box([-1, 1]²) is scaled by this, per axis
    v_max: float = 2.0  # m/s: the target velocity is clipped to this, per axis
    dt: float = 0.05  # s: control period (20 Hz)
    time_limit: float = 30.0  # s: then the episode is truncated (not terminated)
    crash_reward: float = -1.0
    out_of_bounds_reward: float = -0.5
    gamma: float = 0.99

    @property
    def max_steps(self) -> int:
        return round(self.time_limit / self.dt)

    def integrate(self, target: np.ndarray, action: np.ndarray) -> np.ndarray:
        """v ← clip(v + a·dt, −v_max, v_max) per axis, a = a_max·clip(action, −1, 1)."""
        a = self.a_max * np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        return np.clip(target + a * self.dt, -self.v_max, self.v_max)

    def to_dict(self) -> dict:
        return asdict(self)


PAPER_TASK = Task()
