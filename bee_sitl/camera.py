"""The optic-flow camera: the only thing the agent sees.

A pinhole camera fixed to the body (so the airframe's attitude tilts the view) ray-casts the
tunnel, turns range into **planar depth** Z (the original code used range as if it were Z,
wrong by 1/cos up to 2× at the edge of a 120° view), and computes the geometric optic flow of
Li et al. 2016 from the camera's own velocity expressed in the **camera frame** (OpenCV:
x right, y down, z forward). With u, v pixel offsets from the principal point:

    u̇ = (u·Vz − f·Vx)/Z,   v̇ = (v·Vz − f·Vy)/Z         (translation)
    u̇ += u·v/f·ωx − (f + u²/f)·ωy + v·ωz                   (rotation, off by default, as the
    v̇ += (f + v²/f)·ωx − u·v/f·ωy − u·ωz                   paper)

The observation has 3 channels: ‖flow‖/f (≈ rad/s, so it does not depend on image size;
log(1 + ·) optionally), u̇/‖flow‖ and v̇/‖flow‖. Sky has depth = max range and no
translational flow (zero flow with the default, rotation-free camera, as in the paper).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from tunnels import SKY, Tunnel
from tunnels.raycast import cast_rays

# Body FRD -> camera (x right = body y, y down = body z, z forward = body x).
R_BODY_FROM_CAM = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


MAX_SIDE = 4096  # px: the largest camera side anything builds or a checkpoint may claim
MAX_PIXELS = 4096 * 1024  # about 4 Mpx: a few hundred MB of per-pixel arrays


@dataclass(frozen=True)
class CameraConfig:
    """What fixes the camera; stored in checkpoints so later tools can check they match."""

    width: int = 80
    height: int = 60
    fov_deg: float = 120.0  # horizontal
    max_range: float = 100.0  # m; depth reported for sky
    angular: bool = False  # include the rotational flow term
    log_magnitude: bool = False  # channel 0 = log(1 + |flow|/f) instead of |flow|/f

    def __post_init__(self) -> None:
        if self.width < 2 or self.height < 2:
            raise ValueError(f"camera size {self.width}x{self.height}: need at least 2x2 pixels")
        if max(self.width, self.height) > MAX_SIDE or self.width * self.height > MAX_PIXELS:
            raise ValueError(f"camera size {self.width}x{self.height}: at most {MAX_SIDE} px a "
                             f"side and {MAX_PIXELS:,} pixels (each pixel's rays and flow are "
                             "held in memory)")
        if not 0.0 < self.fov_deg < 180.0:
            raise ValueError(f"camera fov {self.fov_deg}°: must be between 0 and 180 degrees")


@dataclass
class Frame:
    """One rendered frame; flow in px/s, depth planar (m), obs the agent's (3, H, W) input."""

    depth: np.ndarray  # (H, W)
    range: np.ndarray  # (H, W) distance along each ray
    hit: np.ndarray  # (H, W) hit codes (tunnels.SKY, FLOOR, 1 + primitive)
    flow: np.ndarray  # (2, H, W) u̇, v̇ px/s
    obs: np.ndarray  # (3, H, W) float32


@nb.njit(cache=True)
def _render(origin, R_wc, rays, us, vs, f, V, W, angular, log_mag, max_range,
            segments, seg_top, ellipses, ell_top, dxs, dys, dzs, depth, rng, hit, flow, obs):
    """Ray cast + planar depth + flow + observation, in preallocated arrays."""
    n = rays.shape[0]
    for k in range(n):  # camera rays into the world frame
        cx = rays[k, 0]
        cy = rays[k, 1]
        cz = rays[k, 2]
        dxs[k] = R_wc[0, 0] * cx + R_wc[0, 1] * cy + R_wc[0, 2] * cz
        dys[k] = R_wc[1, 0] * cx + R_wc[1, 1] * cy + R_wc[1, 2] * cz
        dzs[k] = R_wc[2, 0] * cx + R_wc[2, 1] * cy + R_wc[2, 2] * cz
    cast_rays(origin[0], origin[1], origin[2], dxs, dys, dzs,
              segments, seg_top, ellipses, ell_top, max_range, rng, hit)
    for k in range(n):
        u = us[k]
        v = vs[k]
        sky = hit[k] == SKY
        Z = max_range if sky else rng[k] * rays[k, 2]
        depth[k] = Z
        if sky:  # infinitely far: no translational flow (rotation still sweeps the sky)
            fu = 0.0
            fv = 0.0
        elif Z > 1e-6:
            iz = 1.0 / Z
            fu = (u * V[2] - f * V[0]) * iz
            fv = (v * V[2] - f * V[1]) * iz
        else:
            fu = 0.0
            fv = 0.0
        if angular:
            fu += u * v / f * W[0] - (f + u * u / f) * W[1] + v * W[2]
            fv += (f + v * v / f) * W[0] - u * v / f * W[1] - u * W[2]
        flow[0, k] = fu
        flow[1, k] = fv
        m = math.sqrt(fu * fu + fv * fv)
        if m > 0.0:
            obs[1, k] = fu / m
            obs[2, k] = fv / m
        else:
            obs[1, k] = 0.0
            obs[2, k] = 0.0
        mag = m / f
        obs[0, k] = math.log1p(mag) if log_mag else mag


class FlowCamera:
    """Front camera on the body; render() gives depth, flow and the observation."""

    def __init__(self, config: CameraConfig | None = None, **overrides: object) -> None:
        if config is None:
            config = CameraConfig(**overrides)  # type: ignore[arg-type]
        self.config = config
        W, H = config.width, config.height
        self.f = W / (2.0 * math.tan(math.radians(config.fov_deg) / 2.0))
        # Pixel centres, principal point at the image centre.
        u = np.arange(W) + 0.5 - W / 2.0
        v = np.arange(H) + 0.5 - H / 2.0
        uu, vv = np.meshgrid(u, v)
        self.u = uu.ravel()
        self.v = vv.ravel()
        rays = np.stack([self.u, self.v, np.full(W * H, self.f)], axis=1)
        self.rays = rays / np.linalg.norm(rays, axis=1, keepdims=True)
        self.shape = (H, W)
        self._dx, self._dy, self._dz = (np.empty(W * H) for _ in range(3))  # scratch
        self._scratch: tuple[np.ndarray, ...] | None = None  # observe()'s, made on first use
        self._no_rates = np.zeros(3)

    @property
    def obs_shape(self) -> tuple[int, int, int]:
        return (3, *self.shape)

    def render(
        self,
        tunnel: Tunnel,
        position: np.ndarray,
        R_world_from_body: np.ndarray,
        velocity: np.ndarray,
        body_rates: np.ndarray | None = None,
        obs_out: np.ndarray | None = None,
    ) -> Frame:
        """Render from the vehicle's pose and true velocity (NED world frame).

        body_rates (FRD, rad/s) only matter with config.angular. obs_out, if given, receives
        the observation (a (3, H, W) float32 array) so a tight loop can avoid allocating.
        """
        H, W = self.shape
        n = H * W
        depth, rng = np.empty(n), np.empty(n)
        hit, flow = np.empty(n, dtype=np.int32), np.empty((2, n))
        obs = obs_out.reshape(3, n) if obs_out is not None else np.empty((3, n), np.float32)
        self._cast(tunnel, position, R_world_from_body, velocity, body_rates,
                   depth, rng, hit, flow, obs)
        return Frame(depth=depth.reshape(H, W), range=rng.reshape(H, W), hit=hit.reshape(H, W),
                     flow=flow.reshape(2, H, W), obs=obs.reshape(3, H, W))

    def observe(self, tunnel: Tunnel, position: np.ndarray, R_world_from_body: np.ndarray,
                velocity: np.ndarray, body_rates: np.ndarray | None,
                obs_out: np.ndarray) -> None:
        """Only the observation, into ``obs_out`` ((3, H, W) float32): what a training or
        evaluation step needs. Depth, range, hits and flow go to scratch arrays reused from
        frame to frame instead of a new Frame's."""
        if self._scratch is None:
            n = self.shape[0] * self.shape[1]
            self._scratch = (np.empty(n), np.empty(n), np.empty(n, dtype=np.int32),
                             np.empty((2, n)))
        self._cast(tunnel, position, R_world_from_body, velocity, body_rates, *self._scratch,
                   obs_out.reshape(3, -1))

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


def yaw_matrix(yaw: float) -> np.ndarray:
    """R_world_from_body for a level vehicle with heading yaw (rad, NED: +yaw turns right)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
