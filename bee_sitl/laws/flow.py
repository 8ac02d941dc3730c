"""What a flow law reads from the agent's observation: the angular flow field and where in the
view each pixel looks.

The observation (``bee_sitl.camera``) carries ‖flow‖/f (≈ rad/s; log(1 + ·) when the camera
logs it) and the flow's unit direction; a law needs the flow itself, so it is rebuilt here,
in torch so that the law's command has gradients with respect to every pixel (its analytic
weight map, drawn beside the agents' SHAP maps).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from bee_sitl.camera import CameraConfig


def flow_field(obs: torch.Tensor, log_magnitude: bool = False) -> tuple[torch.Tensor, ...]:
    """(magnitude, u̇/f, v̇/f) of the newest frame of a (B, 3·stack, H, W) observation."""
    m = obs[:, 0]
    if log_magnitude:
        m = torch.expm1(m)
    return m, m * obs[:, 1], m * obs[:, 2]


@dataclass(frozen=True)
class View:
    """Each pixel column's azimuth and each row's elevation (rad), for a camera config."""

    azimuth: torch.Tensor  # (W,) positive to starboard
    elevation: torch.Tensor  # (H,) positive downwards
    rays: torch.Tensor  # (3, H, W) unit rays, camera frame (x right, y down, z forward)

    @classmethod
    def of(cls, camera: CameraConfig) -> View:
        f = camera.width / (2.0 * math.tan(math.radians(camera.fov_deg) / 2.0))
        u = torch.arange(camera.width, dtype=torch.float32) + 0.5 - camera.width / 2.0
        v = torch.arange(camera.height, dtype=torch.float32) + 0.5 - camera.height / 2.0
        vv, uu = torch.meshgrid(v, u, indexing="ij")
        rays = torch.stack([uu, vv, torch.full_like(uu, f)])
        return cls(torch.atan(u / f), torch.atan(v / f), rays / rays.norm(dim=0, keepdim=True))

    def region(self, az_lo: float, az_hi: float, el_half: float) -> tuple[torch.Tensor, ...]:
        """Masks (H, W) of the left and right regions |azimuth| in [az_lo, az_hi] degrees
        within ±el_half degrees of the horizon: the pair a law compares."""
        a = torch.rad2deg(self.azimuth)[None, :]
        e = torch.rad2deg(self.elevation)[:, None].abs() <= el_half
        side = (a.abs() >= az_lo) & (a.abs() <= az_hi) & e
        return (side & (a < 0)).float(), (side & (a > 0)).float()


def mean_in(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of (B, H, W) over a (H, W) mask, per batch row."""
    return (x * mask).sum(dim=(1, 2)) / mask.sum().clamp(min=1.0)


MIN_SIN = 0.2  # rays closer than ~11.5° to the direction of travel: their flow says little


def nearness(m: torch.Tensor, rays: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """|flow| / sin θ, θ the angle between each ray and the direction of travel (taken from the
    target velocity, heading frame; forward when at rest): the translational flow is
    V·sin θ / distance, so this is V / distance, the same for a wall whichever way the vehicle
    moves. On raw |flow|, a vehicle drifting sideways sees more flow on the side it leaves and
    steers further that way; the direction of travel undoes that."""
    d = torch.stack([target[:, 1], torch.zeros_like(target[:, 0]), target[:, 0]], dim=1)
    n = d.norm(dim=1, keepdim=True)
    fwd = torch.tensor([0.0, 0.0, 1.0], dtype=target.dtype).expand_as(d)
    d = torch.where(n > 0.1, d / n.clamp(min=1e-9), fwd)  # (B, 3)
    cos = torch.einsum("bc,chw->bhw", d, rays)
    sin = (1.0 - cos * cos).clamp(min=MIN_SIN * MIN_SIN).sqrt()
    return m / sin
