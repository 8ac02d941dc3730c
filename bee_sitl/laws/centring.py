"""Law (a): the honeybee's centring response and speed regulation (Srinivasan et al. 1991,
1996), from the balance of the flow seen on the left and on the right.

Flying past a wall at distance d with speed V, the wall's flow at azimuth α is V·sin²α/d,
so the side with more flow is the nearer one:

    c = (N_L − N_R) / (N_L + N_R)                  ∈ [−1, 1]
    v_y* = k_centre · v_max · c                    (more flow on the left → fly right)
    v_x* = v_x + k_speed · v_max · (F* − F) / F*   (F = (F_L + F_R)/2 held at F*)

where F_L, F_R are the mean flow magnitudes in the lateral regions (|azimuth| in
[az_lo, az_hi], within ±el_half of the horizon) and N_L, N_R the same of |flow| / sin θ, θ the
angle between the ray and the direction of travel (``flow.nearness``: without it a sideways
drift adds flow on the side it leaves, and the law steers further into the drift). The command
is the acceleration that takes the task's target velocity towards (v_x*, v_y*) in one control
period, clipped to [−1, 1] like the agents' (``bee_sitl.task``): the law needs the target it
commands, and the onboard process and the env both have it.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from bee_sitl.camera import CameraConfig
from bee_sitl.laws.flow import View, flow_field, mean_in, nearness
from bee_sitl.task import PAPER_TASK, Task

EPS = 1e-6


@dataclass(frozen=True)
class CentringParams:
    k_centre: float  # lateral speed per unit of flow imbalance, in v_max
    k_speed: float  # forward speed change per unit of relative flow error, in v_max
    set_flow: float  # rad/s: the lateral flow held (F*)
    v_min: float  # m/s: never slower (a stop would see no flow to steer by)
    az_lo: float  # deg: the lateral regions' azimuths
    az_hi: float
    el_half: float  # deg about the horizon


class CentringLaw(nn.Module):
    """(obs (B, C, H, W), target velocity (B, 2)) → action (B, 2), as an nn graph."""

    def __init__(self, params: CentringParams, camera: CameraConfig | None = None,
                 task: Task = PAPER_TASK) -> None:
        super().__init__()
        self.params = params
        self.camera = camera or CameraConfig()
        self.task = task
        view = View.of(self.camera)
        left, right = view.region(self.params.az_lo, self.params.az_hi, self.params.el_half)
        self.register_buffer("left", left)
        self.register_buffer("right", right)
        self.register_buffer("rays", view.rays)
        self.view = view

    def lateral_balance(self, m: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(c, F): the left-right imbalance and the mean lateral flow of magnitudes m."""
        fl, fr = mean_in(m, self.left), mean_in(m, self.right)
        return (fl - fr) / (fl + fr + EPS), 0.5 * (fl + fr)

    def desired(self, m: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The velocity (v_x*, v_y*) this law wants, each (B,), before its limits."""
        p, v_max = self.params, self.task.v_max
        c, _ = self.lateral_balance(nearness(m, self.rays, target))
        _, flow = self.lateral_balance(m)
        vy = p.k_centre * v_max * c
        vx = target[:, 0] + p.k_speed * v_max * (p.set_flow - flow) / p.set_flow
        return vx, vy

    def forward(self, obs: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        m, _, _ = flow_field(obs, self.camera.log_magnitude)
        vx, vy = self.desired(m, target)
        return self.command(vx, vy, target)

    def drive(self, obs: torch.Tensor) -> torch.Tensor:
        """The change of target velocity (B, 2) the frames ask for from rest, before limits
        and clipping: what the law's analytic weights (its gradient) are taken of."""
        m, _, _ = flow_field(obs, self.camera.log_magnitude)
        vx, vy = self.desired(m, torch.zeros(len(obs), 2, dtype=obs.dtype))
        return torch.stack([vx, vy], dim=1)

    def command(self, vx: torch.Tensor, vy: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """The action that moves the target towards (vx, vy), within [v_min, v_max] forward
        and ±v_max sideways, in one control period; clipped to [−1, 1]."""
        v_max = self.task.v_max
        vx, vy = vx.clamp(self.params.v_min, v_max), vy.clamp(-v_max, v_max)
        step = self.task.a_max * self.task.dt
        a = torch.stack([vx - target[:, 0], vy - target[:, 1]], dim=1) / step
        return a.clamp(-1.0, 1.0)
