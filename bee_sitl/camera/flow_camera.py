"""The optic-flow camera on the body: the only thing the agent sees.

``source="geometric"`` (the paper's): exact flow from planar depth and the true velocity.
``source="image"``: a picture every period (``picture``), flow estimated between it and the
previous one (``estimate``), derotated with the gyro; the camera then keeps the previous
picture, so an episode starts with :meth:`FlowCamera.reset`, which takes that picture from the
pose one period earlier (on the current velocity), never a blank. Either way the observation
is made by the same rule (``geometric.observation``).
"""

from __future__ import annotations

import numpy as np

from tunnels import Tunnel

from .config import CameraConfig
from .geometric import R_BODY_FROM_CAM, Frame, Pinhole, _render, observation

DEFAULT_PERIOD = 0.05  # s: the paper's control period (bee_sitl.task.Task.dt)


class FlowCamera:
    """Front camera on the body; render() gives depth, flow and the observation."""

    def __init__(self, config: CameraConfig | None = None, period: float = DEFAULT_PERIOD,
                 seed: int = 0, **overrides: object) -> None:
        """``period``: the time between pictures (image flow). ``seed``: the sensor noise's
        generator until a reset brings another."""
        if config is None:
            config = CameraConfig(**overrides)  # type: ignore[arg-type]
        self.config = config
        pin = Pinhole(config.width, config.height, config.fov_deg)
        self.f, self.u, self.v, self.rays, self.shape = pin.f, pin.u, pin.v, pin.rays, pin.shape
        n = pin.u.size
        self._dx, self._dy, self._dz = (np.empty(n) for _ in range(3))  # scratch
        self._scratch: tuple[np.ndarray, ...] | None = None  # observe()'s, made on first use
        self._no_rates = np.zeros(3)
        self.period = float(period)
        self.image = config.source == "image"
        if self.image:
            from .estimate import FlowEstimator
            from .picture import PictureCamera

            self.pictures = PictureCamera(config)
            self.estimator = FlowEstimator(config)
            self.noise = np.random.default_rng(seed)
        self.last_picture: np.ndarray | None = None
        self._last_rates = np.zeros(3)

    @property
    def obs_shape(self) -> tuple[int, int, int]:
        return (3, *self.shape)

    def reset(self, tunnel: Tunnel, position: np.ndarray, R_world_from_body: np.ndarray,
              velocity: np.ndarray, body_rates: np.ndarray | None = None,
              noise: np.random.Generator | None = None) -> None:
        """Start an episode: the previous picture from one period before, on ``velocity``
        (image flow; nothing to do for geometric flow). ``noise``: the sensor noise's
        generator from here on."""
        if not self.image:
            return
        if noise is not None:
            self.noise = noise
        before = np.asarray(position, dtype=np.float64) - self.period * np.asarray(velocity)
        self.last_picture = self.pictures.picture(tunnel, before, R_world_from_body, self.noise)
        self._last_rates = self._rates(body_rates)

    def render(self, tunnel: Tunnel, position: np.ndarray, R_world_from_body: np.ndarray,
               velocity: np.ndarray, body_rates: np.ndarray | None = None,
               obs_out: np.ndarray | None = None) -> Frame:
        """Render from the vehicle's pose and true velocity (NED world frame).

        body_rates (FRD, rad/s) matter with config.angular, and to derotate image flow.
        obs_out, if given, receives the observation (a (3, H, W) float32 array) so a tight
        loop can avoid allocating. With image flow this takes the next picture.
        """
        H, W = self.shape
        n = H * W
        depth, rng = np.empty(n), np.empty(n)
        hit, flow = np.empty(n, dtype=np.int32), np.empty((2, n))
        obs = obs_out.reshape(3, n) if obs_out is not None else np.empty((3, n), np.float32)
        self._cast(tunnel, position, R_world_from_body, velocity, body_rates,
                   depth, rng, hit, flow, obs)
        image = None
        if self.image:
            flow = self._estimate(tunnel, position, R_world_from_body, velocity, body_rates, obs)
            image = self.last_picture
        return Frame(depth=depth.reshape(H, W), range=rng.reshape(H, W), hit=hit.reshape(H, W),
                     flow=flow.reshape(2, H, W), obs=obs.reshape(3, H, W), image=image)

    def observe(self, tunnel: Tunnel, position: np.ndarray, R_world_from_body: np.ndarray,
                velocity: np.ndarray, body_rates: np.ndarray | None,
                obs_out: np.ndarray) -> None:
        """Only the observation, into ``obs_out`` ((3, H, W) float32): what a training or
        evaluation step needs. Depth, range, hits and flow go to scratch arrays reused from
        frame to frame instead of a new Frame's."""
        if self.image:
            self._estimate(tunnel, position, R_world_from_body, velocity, body_rates,
                           obs_out.reshape(3, -1))
            return
        if self._scratch is None:
            n = self.shape[0] * self.shape[1]
            self._scratch = (np.empty(n), np.empty(n), np.empty(n, dtype=np.int32),
                             np.empty((2, n)))
        self._cast(tunnel, position, R_world_from_body, velocity, body_rates, *self._scratch,
                   obs_out.reshape(3, -1))

    def _estimate(self, tunnel: Tunnel, position: np.ndarray, R_world_from_body: np.ndarray,
                  velocity: np.ndarray, body_rates: np.ndarray | None,
                  obs: np.ndarray) -> np.ndarray:
        """The next picture, the flow from the last one to it, its observation into obs."""
        if self.last_picture is None:
            self.reset(tunnel, position, R_world_from_body, velocity, body_rates)
        cur = self.pictures.picture(tunnel, position, R_world_from_body, self.noise)
        rates = self._rates(body_rates)
        flow = self.estimator.flow(self.last_picture, cur, self.period,
                                   0.5 * (rates + self._last_rates))
        self.last_picture, self._last_rates = cur, rates
        observation(flow, self.f, self.config.log_magnitude, obs)
        return flow

    def _rates(self, body_rates: np.ndarray | None) -> np.ndarray:
        return (np.asarray(body_rates, dtype=np.float64).copy() if body_rates is not None
                else self._no_rates.copy())

    def _cast(self, tunnel: Tunnel, position: np.ndarray, R_world_from_body: np.ndarray,
              velocity: np.ndarray, body_rates: np.ndarray | None, depth: np.ndarray,
              rng: np.ndarray, hit: np.ndarray, flow: np.ndarray, obs: np.ndarray) -> None:
        R_wc = np.ascontiguousarray(R_world_from_body @ R_BODY_FROM_CAM)
        V_cam = R_wc.T @ np.asarray(velocity, dtype=np.float64)
        W_cam = (R_BODY_FROM_CAM.T @ np.asarray(body_rates, dtype=np.float64)
                 if body_rates is not None else self._no_rates)
        p = tunnel.primitives
        _render(np.asarray(position, dtype=np.float64), R_wc, self.rays, self.u, self.v,
                self.f, V_cam, W_cam, self.config.angular, self.config.log_magnitude,
                self.config.max_range, p.segments, p.seg_top, p.ellipses, p.ell_top,
                self._dx, self._dy, self._dz, depth, rng, hit, flow, obs)
