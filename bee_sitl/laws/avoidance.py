"""Law (b): law (a) plus avoidance steered by what the attention found the agents look at —
flow discontinuities (edges) and looming ahead.

A column ahead stands out of the farther wall as an edge in the flow-magnitude image, and it
looms: its flow grows as it nears. Over the frontal regions (|azimuth| ≤ az_front, either
side of the centre line):

    s = (E_L − E_R) / (E_L + E_R)     E: mean |∂m/∂u| + |∂m/∂v| (edges), per side
    n = (M_L − M_R) / (M_L + M_R)     M: mean nearness |flow| / sin θ (``flow.nearness``), per side
    v_y* = law (a)'s + k_edge · v_max · s + k_near · v_max · n   (away from the edges)
    v_x* = law (a)'s − k_loom · v_max · (M_front / loom_flow − 1)⁺   (slow when it looms)
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from bee_sitl.camera import CameraConfig
from bee_sitl.laws.centring import EPS, CentringLaw, CentringParams
from bee_sitl.laws.flow import mean_in, nearness
from bee_sitl.task import PAPER_TASK, Task


@dataclass(frozen=True)
class AvoidanceParams(CentringParams):
    k_edge: float  # lateral speed per unit of edge imbalance ahead, in v_max
    k_near: float  # lateral speed per unit of nearness imbalance ahead, in v_max
    k_loom: float  # forward speed cut per unit of frontal flow over loom_flow, in v_max
    loom_flow: float  # rad/s: frontal flow above which the law slows
    az_front: float  # deg: the frontal regions reach this far either side


def edges(m: torch.Tensor) -> torch.Tensor:
    """|∂m/∂u| + |∂m/∂v| by central differences, (B, H, W); zero on the border pixels. Central,
    so a mirrored image has mirrored edges (a forward difference would shift them a pixel)."""
    du = torch.zeros_like(m)
    dv = torch.zeros_like(m)
    du[:, :, 1:-1] = 0.5 * (m[:, :, 2:] - m[:, :, :-2]).abs()
    dv[:, 1:-1, :] = 0.5 * (m[:, 2:, :] - m[:, :-2, :]).abs()
    return du + dv


class AvoidanceLaw(CentringLaw):
    def __init__(self, params: AvoidanceParams, camera: CameraConfig | None = None,
                 task: Task = PAPER_TASK) -> None:
        super().__init__(params, camera, task)
        p = self.params
        fl, fr = self.view.region(0.0, p.az_front, p.el_half)
        self.register_buffer("front_left", fl)
        self.register_buffer("front_right", fr)

    def desired(self, m: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        p, v_max = self.params, self.task.v_max
        vx, vy = super().desired(m, target)
        e = edges(m)
        el, er = mean_in(e, self.front_left), mean_in(e, self.front_right)
        near = nearness(m, self.rays, target)
        ml, mr = mean_in(near, self.front_left), mean_in(near, self.front_right)
        s = (el - er) / (el + er + EPS)
        n = (ml - mr) / (ml + mr + EPS)
        vy = vy + v_max * (p.k_edge * s + p.k_near * n)
        front = 0.5 * (ml + mr)
        vx = vx - p.k_loom * v_max * torch.relu(front / p.loom_flow - 1.0)
        return vx, vy
