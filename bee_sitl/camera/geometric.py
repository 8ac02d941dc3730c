"""The geometric optic flow: the paper's camera, exact.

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

from tunnels import SKY
from tunnels.raycast import cast_rays

# Body FRD -> camera (x right = body y, y down = body z, z forward = body x).
R_BODY_FROM_CAM = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


@dataclass
class Frame:
    """One rendered frame; flow in px/s, depth planar (m), obs the agent's (3, H, W) input.

    With an image camera, ``flow`` is the estimated flow the observation was made of and
    ``image`` the picture it was estimated on (uint8, the estimator's size); depth, range and
    hits stay the ray cast's, the truth beside the estimate."""

    depth: np.ndarray  # (H, W)
    range: np.ndarray  # (H, W) distance along each ray
    hit: np.ndarray  # (H, W) hit codes (tunnels.SKY, FLOOR, 1 + primitive)
    flow: np.ndarray  # (2, H, W) u̇, v̇ px/s
    obs: np.ndarray  # (3, H, W) float32
    image: np.ndarray | None = None  # (h, w) uint8


class Pinhole:
    """Pixel centres (principal point at the image centre), focal length and unit rays."""

    def __init__(self, width: int, height: int, fov_deg: float) -> None:
        self.f = width / (2.0 * math.tan(math.radians(fov_deg) / 2.0))
        u = np.arange(width) + 0.5 - width / 2.0
        v = np.arange(height) + 0.5 - height / 2.0
        uu, vv = np.meshgrid(u, v)
        self.u = uu.ravel()
        self.v = vv.ravel()
        rays = np.stack([self.u, self.v, np.full(width * height, self.f)], axis=1)
        self.rays = rays / np.linalg.norm(rays, axis=1, keepdims=True)
        self.shape = (height, width)

    def world_rays(self, R_world_from_body: np.ndarray,
                   out: tuple[np.ndarray, np.ndarray, np.ndarray]) -> None:
        """Unit ray directions in the world frame into ``out`` (one array per axis)."""
        _rotate(np.ascontiguousarray(R_world_from_body @ R_BODY_FROM_CAM), self.rays, *out)


@nb.njit(cache=True)
def _rotate(R, rays, dxs, dys, dzs):
    """Rays (N, 3) in the camera frame through R (world from camera), one array per axis."""
    for k in range(rays.shape[0]):
        cx = rays[k, 0]
        cy = rays[k, 1]
        cz = rays[k, 2]
        dxs[k] = R[0, 0] * cx + R[0, 1] * cy + R[0, 2] * cz
        dys[k] = R[1, 0] * cx + R[1, 1] * cy + R[1, 2] * cz
        dzs[k] = R[2, 0] * cx + R[2, 1] * cy + R[2, 2] * cz


@nb.njit(cache=True)
def _render(origin, R_wc, rays, us, vs, f, V, W, angular, log_mag, max_range,
            segments, seg_top, ellipses, ell_top, dxs, dys, dzs, depth, rng, hit, flow, obs):
    """Ray cast + planar depth + flow + observation, in preallocated arrays."""
    n = rays.shape[0]
    _rotate(R_wc, rays, dxs, dys, dzs)  # camera rays into the world frame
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
            ru, rv = _rotation(u, v, f, W)
            fu += ru
            fv += rv
        flow[0, k] = fu
        flow[1, k] = fv
        _channels(fu, fv, f, log_mag, obs, k)


@nb.njit(cache=True, inline="always")
def _rotation(u, v, f, W):
    """The flow at pixel (u, v) of a rotation at camera-frame rates W (rad/s)."""
    return (u * v / f * W[0] - (f + u * u / f) * W[1] + v * W[2],
            (f + v * v / f) * W[0] - u * v / f * W[1] - u * W[2])


@nb.njit(cache=True, inline="always")
def _channels(fu, fv, f, log_mag, obs, k):
    """The observation's rule for one pixel's flow: |flow|/f (or its log1p), unit direction."""
    m = math.sqrt(fu * fu + fv * fv)
    if m > 0.0:
        obs[1, k] = fu / m
        obs[2, k] = fv / m
    else:
        obs[1, k] = 0.0
        obs[2, k] = 0.0
    mag = m / f
    obs[0, k] = math.log1p(mag) if log_mag else mag


@nb.njit(cache=True)
def rotational_flow(us, vs, f, W, flow):
    """Subtract the flow a rotation at camera-frame rates W (rad/s) adds: derotation."""
    for k in range(us.shape[0]):
        ru, rv = _rotation(us[k], vs[k], f, W)
        flow[0, k] -= ru
        flow[1, k] -= rv


@nb.njit(cache=True)
def observation(flow, f, log_mag, obs):
    """The agent's three channels from a (2, N) flow, as the geometric kernel makes them."""
    for k in range(flow.shape[1]):
        _channels(flow[0, k], flow[1, k], f, log_mag, obs, k)


def yaw_matrix(yaw: float) -> np.ndarray:
    """R_world_from_body for a level vehicle with heading yaw (rad, NED: +yaw turns right)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
