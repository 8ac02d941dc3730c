"""`BeeTunnel-v0`: the paper's task as a Gymnasium environment.

It steps the same scene the SITL stack runs (``bee_sitl.scene``: a tunnel, the JSBSim airframe
with its flight controller, the optic-flow camera, the collision rule) in one process, and
hands the target velocity to the controller's one entry point
(``Quadrotor.set_velocity_target``) as a NED velocity, exactly as the simulated autopilot does
for a MAVLink setpoint. The task's rules (integration, frame, stacking, outcomes) are
``bee_sitl.task``'s, shared with the onboard process.

Action: Box([-1, 1]²), scaled by ``Task.a_max`` (3 m/s²) into an acceleration in the heading
frame projected on the horizontal plane (+x forward, +y starboard); it is integrated into a
target velocity clipped per axis to ``Task.v_max`` (2 m/s), reset to 0 each episode.
Reward: the increase of the furthest x reached (m₀ = spawn x, so progress is never negative);
a crash gives −1 and terminates; leaving bounds_x gives −0.5 and terminates; crossing the goal
line terminates with ``info["is_success"] = True``; the 30 s limit *truncates*.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import asdict
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

import tunnels as tunnels_
from bee_sitl.camera import CameraConfig
from bee_sitl.scene import Scene
from bee_sitl.sensing import Sensing, SensingEpisode
from bee_sitl.task import (
    HEADING,
    OBS_CHANNELS,
    TRAINING_TUNNELS,
    FrameStack,
    Outcome,
    Task,
    judge,
    velocity_ned,
)
from tunnels import Tunnel
from vehicle import DEFAULT_AIRFRAME, Wind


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
        airframe: str = DEFAULT_AIRFRAME,
        wind: Wind | dict | float | Sequence[float] | None = None,
        pool: Sequence[str | Tunnel] = (),
        pool_share: float = 0.5,
        pool_replay: float = 0.0,
        sensing: Sensing | dict | None = None,
    ) -> None:
        """``wind``: JSBSim's wind (``vehicle.Wind``): a crosswind in m/s, (north, east), or a
        dict of Wind's fields where any value may be [lo, hi], drawn per episode. ``pool``:
        tunnel files (generated ones, ``tunnels.pools``) an episode flies instead of one of
        ``tunnels`` with probability ``pool_share`` (loaded ``Tunnel``s too, so envs built
        together share one load); with ``pool_replay`` > 0 that share of the draws, among the
        pool tunnels and among ``tunnels`` alike, favours the ones this env has failed on most
        (prioritised level replay: weights are each tunnel's smoothed failure rate,
        (failures + 1) / (episodes + 2)). ``sensing``: latency, frame age, dropped frames and
        flow noise (``bee_sitl.sensing.Sensing`` or its dict), each fixed or drawn per episode;
        ``reset(options={"sensing": ...})`` replaces it for one episode.
        """
        if not 0.0 <= pool_share <= 1.0:
            raise ValueError(f"pool_share {pool_share}: a probability in [0, 1]")
        if spawn not in ("train", "test"):
            raise ValueError(f"spawn {spawn!r}: choose 'train' or 'test'")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode {render_mode!r}: only 'rgb_array' is supported")
        self.tunnel_names = tunnels_.parse_spec(tunnels)
        self._tunnels: dict[str, Tunnel] = {n: tunnels_.load(n) for n in self.tunnel_names}
        self.pool_share = float(pool_share)
        self._pool = [p if isinstance(p, Tunnel) else tunnels_.load(p) for p in pool]
        if not 0.0 <= pool_replay <= 1.0:
            raise ValueError(f"pool_replay {pool_replay}: a probability in [0, 1]")
        self.pool_replay = float(pool_replay)
        self._pool_runs = np.zeros((len(self._pool), 2))  # episodes, failures per pool tunnel
        self._named_runs = np.zeros((len(self.tunnel_names), 2))  # the same per named tunnel
        self._pool_index: int | None = None
        self._named_index: int | None = None
        self.spawn = spawn
        self.generated = generated
        self.generator_options = dict(generator_options or {})
        self.camera_config = CameraConfig.coerce(camera)
        self.frame_stack = frame_stack
        self.task = task if isinstance(task, Task) else Task(**(task or {}))
        self.render_mode = render_mode
        self.airframe = airframe
        self.wind = _wind_spec(wind)
        self.sensing = Sensing.coerce(sensing)
        self._sense: SensingEpisode | None = None  # this episode's draw, if any is active
        self._pending: deque[tuple[int, np.ndarray]] = deque()  # (due tick, target) late
        self._tick = 0  # physics ticks since reset, the clock the sensing counts in
        self.scene = Scene(self._tunnels[self.tunnel_names[0]], self.camera_config, self.task,
                           airframe, vehicle_params)
        self.quad = self.scene.quad
        self.camera = self.scene.camera

        H, W = self.camera.shape
        self._frames = FrameStack(frame_stack, H, W)
        low = np.tile(np.array([0.0, -1.0, -1.0], np.float32), frame_stack)[:, None, None]
        high = np.tile(np.array([np.inf, 1.0, 1.0], np.float32), frame_stack)[:, None, None]
        shape = (OBS_CHANNELS * frame_stack, H, W)
        self.observation_space = spaces.Box(low=np.broadcast_to(low, shape).copy(),
                                            high=np.broadcast_to(high, shape).copy(),
                                            dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.target = self.task.initial_target()
        self.steps = 0
        self.furthest = 0.0
        self.trajectory: list[np.ndarray] = []
        self.outcome: Outcome | None = None

    @property
    def tunnel(self) -> Tunnel:
        """The tunnel of the current episode."""
        return self.scene.tunnel

    # ---- Gymnasium API ---------------------------------------------------------------------
    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        options = options or {}
        self._pool_index = self._named_index = None  # which table this episode counts in
        if "tunnel" in options:
            name = options["tunnel"]
            if name not in self._tunnels:  # kept: evaluation resets on it again
                self._tunnels[name] = tunnels_.load(name)
            self.scene.tunnel = self._tunnels[name]
        elif self.generated:
            self.scene.tunnel = tunnels_.generate(self.np_random, **self.generator_options)
        elif self._pool and self.np_random.random() < self.pool_share:
            self._pool_index = self._draw(self._pool_runs)
            self.scene.tunnel = self._pool[self._pool_index]
        else:
            self._named_index = self._draw(self._named_runs)
            self.scene.tunnel = self._tunnels[self.tunnel_names[self._named_index]]
        start = options.get("position")
        p0 = np.asarray(start, dtype=np.float64) if start is not None \
            else self.tunnel.sample_spawn(self.np_random, options.get("spawn", self.spawn))
        wind = _wind_spec(options["wind"]) if "wind" in options else self.wind
        self.quad.set_wind(self._draw_wind(wind),
                           np.random.default_rng(int(self.np_random.integers(2**63))))
        self.quad.reset(position=p0, velocity=(0.0, 0.0, 0.0), yaw=HEADING, on_ground=False)
        self.target = self.task.initial_target()
        self.steps = 0
        self.furthest = float(p0[0])
        self.outcome = None
        self.trajectory = [self.quad.state.position.copy()]
        self._frames.clear()
        if self.camera.image:  # its own noise stream; geometric flow draws nothing here
            self.scene.reset_camera(np.random.default_rng(int(self.np_random.integers(2**63))))
        sensing = Sensing.coerce(options["sensing"]) if "sensing" in options else self.sensing
        self._sense, self._tick = None, 0
        self._pending.clear()
        if sensing.active:  # its own stream too: without it the draws above stay as they were
            rng = np.random.default_rng(int(self.np_random.integers(2**63)))
            tick_hz = self.quad.rate_hz
            self._sense = sensing.episode(rng, tick_hz, round(self.task.dt * tick_hz))
            frame = np.empty(self._frame_shape(), np.float32)
            self.scene.observe(frame)
            self._frames.push(self._sense.start(frame))
        else:
            self.scene.observe(self._frames.newest())
        return self._frames.array.copy(), self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        task = self.task
        self.target = task.integrate(self.target, action)
        seen = None
        if self._sense is None:
            self.quad.set_velocity_target(velocity_ned(self.target), self.tunnel.flight_height,
                                          frame="ned", yaw=HEADING)
            self.quad.advance(task.dt)
        else:
            seen = self._fly_sensed()
        self.steps += 1
        s = self.quad.state
        self.trajectory.append(s.position.copy())

        x = float(s.position[0])
        reward = max(x - self.furthest, 0.0)
        self.furthest = max(self.furthest, x)
        clearance, hit = self.scene.contact()
        reward -= task.clearance_penalty(clearance - self.quad.radius)
        self.outcome = judge(self.tunnel, s.position, self.steps, task, crashed=hit is not None)
        if self.outcome is Outcome.CRASH:
            reward = task.crash_reward
        elif self.outcome is Outcome.OUT_OF_BOUNDS:
            reward = task.out_of_bounds_reward
        truncated = self.outcome is Outcome.TIMEOUT
        terminated = self.outcome is not None and not truncated
        if self.outcome is not None:
            failed = (1.0, self.outcome is not Outcome.SUCCESS)
            if self._pool_index is not None:
                self._pool_runs[self._pool_index] += failed
            elif self._named_index is not None:
                self._named_runs[self._named_index] += failed
        if seen is None:
            self.scene.observe(self._frames.newest())
        else:
            self._frames.push(seen)
        return self._frames.array.copy(), float(reward), terminated, truncated, self._info()

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        from bee_sitl.viz.plots import top_view_rgb  # matplotlib only when asked to draw

        return top_view_rgb(self.tunnel, np.array(self.trajectory), self.camera_config.fov_deg,
                            self.quad.state.euler[2])

    # ---- helpers ---------------------------------------------------------------------------
    def _frame_shape(self) -> tuple[int, int, int]:
        return (OBS_CHANNELS, *self.camera.shape)

    def _fly_sensed(self) -> np.ndarray:
        """One control period with this episode's sensing: the target just chosen takes effect
        when it is due (earlier ones meanwhile), the camera renders ``render_offset`` ticks
        before the period's end; returns the frame the policy sees."""
        sense, quad, pending = self._sense, self.quad, self._pending
        assert sense is not None
        t0 = self._tick
        end = t0 + sense.period
        pending.append((sense.due(t0), self.target.copy()))
        render_at = end - sense.render_offset
        frame = None
        t = t0
        while True:
            while pending and pending[0][0] <= t:
                quad.set_velocity_target(velocity_ned(pending.popleft()[1]),
                                         self.tunnel.flight_height, frame="ned", yaw=HEADING)
            if t == render_at:
                frame = np.empty(self._frame_shape(), np.float32)
                self.scene.observe(frame)
            if t >= end:
                break
            nxt = min(end, render_at) if render_at > t else end
            if pending:
                nxt = min(nxt, pending[0][0])
            quad.advance((nxt - t) / quad.rate_hz)
            t = nxt
        self._tick = end
        assert frame is not None
        return sense.see(frame)

    def _draw(self, runs: np.ndarray) -> int:
        """A tunnel of a group (its rows of episodes, failures): uniformly, or with
        probability pool_replay in proportion to its smoothed failure rate."""
        n = len(runs)
        if self.pool_replay > 0.0 and self.np_random.random() < self.pool_replay:
            episodes, failures = runs.T
            w = (failures + 1.0) / (episodes + 2.0)
            return int(self.np_random.choice(n, p=w / w.sum()))
        return int(self.np_random.integers(n))

    def _draw_wind(self, spec: dict[str, Any] | None) -> Wind | None:
        """This episode's wind from a ``_wind_spec`` dict: each [lo, hi] drawn uniformly."""
        if spec is None:
            return None
        return Wind(**{k: float(self.np_random.uniform(*v)) if isinstance(v, list) else v
                       for k, v in spec.items()})

    def _info(self) -> dict[str, Any]:
        s = self.quad.state
        return {
            "position": s.position.copy(),
            "velocity": s.velocity.copy(),
            "target_velocity": self.target.copy(),
            "tunnel": self.tunnel.name,
            "outcome": self.outcome,
            "is_success": self.outcome is Outcome.SUCCESS,
            "t": self.steps * self.task.dt,
        }

    def options(self) -> dict[str, Any]:
        """What fixes the observation and task, stored with checkpoints."""
        return {
            "tunnels": list(self.tunnel_names), "spawn": self.spawn, "generated": self.generated,
            "camera": asdict(self.camera_config), "frame_stack": self.frame_stack,
            "task": self.task.to_dict(), "airframe": self.airframe, "wind": self.wind,
            "pool": len(self._pool), "pool_share": self.pool_share,
            "pool_replay": self.pool_replay, "sensing": self.sensing.to_dict(),
        }


def _wind_spec(wind: Any) -> dict[str, Any] | None:
    """The env's wind option as a JSON-able dict of Wind fields (values or [lo, hi])."""
    if wind is None:
        return None
    if isinstance(wind, Wind):
        return wind.to_dict()
    if not isinstance(wind, dict):
        return Wind.parse(wind).to_dict()  # type: ignore[union-attr]
    out: dict[str, Any] = {}
    for k, v in wind.items():
        if isinstance(v, (list, tuple)):
            lo, hi = (float(x) for x in v)
            if not lo <= hi:
                raise ValueError(f"wind {k}: range [{lo}, {hi}] must have lo <= hi")
            Wind(**{k: lo}), Wind(**{k: hi})  # each end must be a valid value
            out[k] = [lo, hi]
        else:
            out[k] = float(v)
    Wind(**{k: (v[0] if isinstance(v, list) else v) for k, v in out.items()})  # names
    return out

