"""The scene: a tunnel, the airframe flying in it, its front camera, and the collision rule.

Built once, here, for both front doors: the Gymnasium env steps it in-process, the sim process
steps it under the autopilot. Both therefore see the same frames and judge collisions by the
same rule, so a crash in training is a crash over MAVLink.
"""

from __future__ import annotations

import numpy as np

import tunnels
from bee_sitl.camera import CameraConfig, FlowCamera, Frame
from bee_sitl.task import PAPER_TASK, Task
from tunnels import Tunnel
from vehicle import DEFAULT_AIRFRAME, Quadrotor, Wind, load_params


class Scene:
    """Tunnel + quadrotor + camera. ``tunnel`` may be swapped between episodes."""

    def __init__(self, tunnel: Tunnel, camera: CameraConfig | None = None,
                 task: Task = PAPER_TASK, airframe: str = DEFAULT_AIRFRAME,
                 vehicle_params: dict | None = None, wind: Wind | None = None,
                 seed: int = 0) -> None:
        """``airframe``: a parameter set by name or path (``vehicle.airframe.params``), with
        ``vehicle_params`` (ArduPilot names and units) over it; ``wind`` (JSBSim's, gusts
        drawn from ``seed``) from the vehicle's next reset on."""
        self.tunnel = tunnel
        params = load_params(airframe)
        params.update({k.upper(): float(v) for k, v in (vehicle_params or {}).items()})
        self.quad = Quadrotor(params)
        self.quad.set_wind(wind, np.random.default_rng(seed))
        task.check_period(self.quad.control_period)
        self.camera = FlowCamera(camera or CameraConfig(), period=task.dt, seed=seed)

    def render(self, obs_out: np.ndarray | None = None) -> Frame:
        """The camera's frame from the vehicle's pose and true velocity now."""
        s = self.quad.state
        return self.camera.render(self.tunnel, s.position, s.R_world_from_body, s.velocity,
                                  s.body_rates, obs_out=obs_out)

    def reset_camera(self, noise: np.random.Generator | None = None) -> None:
        """A new episode for the camera: with image flow, its previous picture from the pose one
        period ago (``noise``: the sensor noise's generator from here on)."""
        s = self.quad.state
        self.camera.reset(self.tunnel, s.position, s.R_world_from_body, s.velocity,
                          s.body_rates, noise)

    def observe(self, obs_out: np.ndarray) -> None:
        """Only the camera's observation now, into ``obs_out`` (the env's every step)."""
        s = self.quad.state
        self.camera.observe(self.tunnel, s.position, s.R_world_from_body, s.velocity,
                            s.body_rates, obs_out)

    def clearance(self) -> tuple[float, int]:
        """Distance from the vehicle's CG to the nearest wall, column or baffle, and its code.

        The floor does not count: the vehicle takes off from it and lands on it, and the
        airframe's ground contact and crash check deal with hitting it.
        """
        return tunnels.nearest(self.tunnel, self.quad.state.position, floor=False)

    def contact(self) -> tuple[float, str | None]:
        """The clearance now, and what the rotor disks touch (``tunnels.hit_name``) or None."""
        return self.contact_at(self.quad.state.position)

    def contact_at(self, position: np.ndarray) -> tuple[float, str | None]:
        """The same rule for a vehicle of this airframe at ``position`` (a pose that comes from
        elsewhere, e.g. a real vehicle's telemetry)."""
        d, code = tunnels.nearest(self.tunnel, position, floor=False)
        return d, (tunnels.hit_name(self.tunnel, code) if d < self.quad.radius else None)

    def collision(self) -> str | None:
        """What the rotor disks touch, or None while clear."""
        return self.contact()[1]


def min_clearance(tunnel: Tunnel, trajectory: np.ndarray) -> float:
    """Closest approach of a trajectory (T, 3) to a wall, column or baffle (the same rule)."""
    return float(min(tunnels.nearest(tunnel, p, floor=False)[0] for p in trajectory))
