"""`BeeTunnel-v0`: the paper's task as a Gymnasium environment.

It composes the same pieces the SITL stack runs — a tunnel, the JSBSim airframe with its
flight controller, the optic-flow camera — in one process, and hands the target velocity to the
controller's one entry point (``Quadrotor.set_velocity_target``), exactly as the simulated
autopilot does for a MAVLink setpoint.

Action: Box([-1, 1]²), scaled by ``Task.a_max`` (3 m/s²) into an acceleration in the heading
frame projected on the horizontal plane (+x forward, +y starboard); it is integrated into a
target velocity clipped per axis to ``Task.v_max`` (2 m/s), reset to 0 each episode.
Reward: the increase of the furthest x reached (m₀ = spawn x, so progress is never negative);
a crash gives −1 and terminates; leaving bounds_x gives −0.5 and terminates; crossing the goal
line terminates with ``info["is_success"] = True``; the 30 s limit *truncates*.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

import tunnels
from bee_sitl.camera import CameraConfig, FlowCamera
from bee_sitl.task import Task
from tunnels import Tunnel
from vehicle import Quadrotor

TRAINING_TUNNELS = ("basic", "three", "narrow", "four", "wide", "baffles")  # paper: tunnels 1-6


def parse_tunnels(spec: str | Sequence[str]) -> tuple[str, ...]:
    """'1-6', '1,2', 'basic,three', 'all' or a list -> tunnel names (validated)."""
    if not isinstance(spec, str):
        return tuple(tunnels.load(s).name if not str(s).endswith(".toml") else str(s)
                     for s in spec)
    names = tunnels.available()
    if spec == "all":
        return tuple(names)
    out: list[str] = []
    for part in spec.split(","):
        part = part.strip()
        if "-" in part and all(p.isdigit() for p in part.split("-", 1)):
            lo, hi = (int(p) for p in part.split("-", 1))
            out += [tunnels.load(str(i)).name for i in range(lo, hi + 1)]
        elif part.endswith(".toml"):
            tunnels.load(part)
            out.append(part)
        else:
            out.append(tunnels.load(part).name)
    return tuple(out)


class BeeTunnelEnv(gym.Env):
    """Fly a quadrotor through a tunnel seeing only optic flow."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        tunnels: str | Sequence[str] = TRAINING_TUNNELS,
        spawn: str = "train",
        generated: bool = False,
        camera: CameraConfig | dict | None = None,
        frame_stack: int = 1,
        task: Task | dict | None = None,
        render_mode: str | None = None,
        vehicle_params: dict | None = None,
        generator_options: dict | None = None,
    ) -> None:
        if spawn not in ("train", "test"):
            raise ValueError(f"spawn {spawn!r}: choose 'train' or 'test'")
        if frame_stack < 1:
            raise ValueError(f"frame_stack {frame_stack}: must be at least 1")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r}: only 'rgb_array' is supported")
        self.tunnel_names = parse_tunnels(tunnels)
        self._tunnels: dict[str, Tunnel] = {n: _load(n) for n in self.tunnel_names}
        self.spawn = spawn
        self.generated = generated
        self.generator_options = dict(generator_options or {})
        self.camera_config = camera if isinstance(camera, CameraConfig) \
            else CameraConfig(**(camera or {}))
        self.camera = FlowCamera(self.camera_config)
        self.frame_stack = frame_stack
        self.task = task if isinstance(task, Task) else Task(**(task or {}))
        self.render_mode = render_mode
        self.quad = Quadrotor(vehicle_params)

        H, W = self.camera.shape
        low = np.tile(np.array([0.0, -1.0, -1.0], np.float32), frame_stack)[:, None, None]
        high = np.tile(np.array([np.inf, 1.0, 1.0], np.float32), frame_stack)[:, None, None]
        self.observation_space = spaces.Box(
            low=np.broadcast_to(low, (3 * frame_stack, H, W)).copy(),
            high=np.broadcast_to(high, (3 * frame_stack, H, W)).copy(), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

        self.tunnel: Tunnel = self._tunnels[self.tunnel_names[0]]
        self._frames: np.ndarray = np.zeros(self.observation_space.shape, np.float32)
        self.target = np.zeros(2)
        self.steps = 0
        self.furthest = 0.0
        self.trajectory: list[np.ndarray] = []
        self.outcome: str | None = None

    # ---- Gymnasium API ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        options = options or {}
        if "tunnel" in options:
            name = options["tunnel"]
            self.tunnel = self._tunnels.get(name) or _load(name)
        elif self.generated:
            self.tunnel = tunnels.generate(self.np_random, **self.generator_options)
        else:
            self.tunnel = self._tunnels[self.tunnel_names[
                int(self.np_random.integers(len(self.tunnel_names)))]]
        start = options.get("position")
        p0 = np.asarray(start, dtype=np.float64) if start is not None \
            else self.tunnel.sample_spawn(self.np_random, options.get("spawn", self.spawn))
        self.quad.reset(position=p0, velocity=(0.0, 0.0, 0.0), yaw=0.0, on_ground=False)
        self.target = np.zeros(2)
        self.steps = 0
        self.furthest = float(p0[0])
        self.outcome = None
        self.trajectory = [self.quad.state.position.copy()]
        self._frames[:] = 0.0
        self._push_frame()
        return self._frames.copy(), self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        task = self.task
        self.target = task.integrate(self.target, action)
        self.quad.set_velocity_target(self.target, self.tunnel.flight_height, frame="heading",
                                      yaw=0.0)
        self.quad.advance(task.dt)
        self.steps += 1
        s = self.quad.state
        self.trajectory.append(s.position.copy())

        x = float(s.position[0])
        reward = max(x - self.furthest, 0.0)
        self.furthest = max(self.furthest, x)
        terminated = False
        if tunnels.collides(self.tunnel, s.position, self.quad.radius) is not None:
            reward, terminated, self.outcome = task.crash_reward, True, "crash"
        elif self.tunnel.out_of_bounds(s.position):
            reward, terminated, self.outcome = task.out_of_bounds_reward, True, "out_of_bounds"
        elif self.tunnel.reached_goal(s.position):
            terminated, self.outcome = True, "success"
        truncated = not terminated and self.steps >= task.max_steps
        if truncated:
            self.outcome = "timeout"
        self._push_frame()
        return self._frames.copy(), float(reward), terminated, truncated, self._info()

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        from bee_sitl.viz.plots import top_view_rgb

        return top_view_rgb(self.tunnel, np.array(self.trajectory), self.camera_config.fov_deg,
                            self.quad.state.euler[2])

    # ---- helpers ---------------------------------------------------------------------------
    def _push_frame(self) -> None:
        s = self.quad.state
        if self.frame_stack > 1:
            self._frames[3:] = self._frames[:-3].copy()
        self.camera.render(self.tunnel, s.position, s.R_world_from_body, s.velocity,
                           s.body_rates, obs_out=self._frames[:3])

    def _info(self) -> dict[str, Any]:
        s = self.quad.state
        return {
            "position": s.position.copy(),
            "velocity": s.velocity.copy(),
            "target_velocity": self.target.copy(),
            "tunnel": self.tunnel.name,
            "outcome": self.outcome,
            "is_success": self.outcome == "success",
            "t": self.steps * self.task.dt,
        }

    def options(self) -> dict[str, Any]:
        """What fixes the observation and task, stored with checkpoints."""
        return {
            "tunnels": list(self.tunnel_names), "spawn": self.spawn, "generated": self.generated,
            "camera": asdict(self.camera_config), "frame_stack": self.frame_stack,
            "task": self.task.to_dict(),
        }


def _load(name: str) -> Tunnel:
    return tunnels.load(name)
