"""Figures shared by every command: the tunnel's top view and the optic-flow panel.

matplotlib is imported with the Agg backend so figures render on machines without a screen.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Ellipse, Polygon, Wedge

from tunnels import Tunnel

WALL = "#444444"
OBSTACLE = "#8c6d46"


def draw_tunnel(ax: plt.Axes, tunnel: Tunnel) -> None:
    """Top view: x along the tunnel to the right, y (starboard) downwards as seen from above."""
    for line in (tunnel.port, tunnel.starboard):
        ax.plot(line[:, 0], line[:, 1], color=WALL, lw=2.5, solid_capstyle="butt")
    for c in tunnel.columns:
        ax.add_patch(Ellipse((c.x, c.y), c.dx, c.dy, color=OBSTACLE))
    for b in tunnel.baffles:
        ax.add_patch(Polygon(b, closed=True, color=OBSTACLE))
    ys = np.concatenate([tunnel.port[:, 1], tunnel.starboard[:, 1]])
    ax.axvline(tunnel.goal_x, color="tab:green", ls="--", lw=1)
    ax.text(tunnel.goal_x, ys.min() - 0.3, "goal", color="tab:green", ha="center", va="bottom")
    for which, color in (("train", "tab:blue"), ("test", "tab:orange")):
        r = tunnel.spawn[which]
        ax.add_patch(plt.Rectangle((r.x[0], r.y[0]), r.x[1] - r.x[0], r.y[1] - r.y[0],
                                   fill=False, ec=color, ls=":", lw=1))
    ax.set_aspect("equal")
    ax.set_xlim(tunnel.x_range[0] - 1, tunnel.x_range[1] + 1)
    ax.set_ylim(ys.max() + 1, ys.min() - 1)  # NED y is starboard: draw it downwards
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m] (starboard)")
    ax.set_title(f"tunnel {tunnel.name}")


def draw_camera(ax: plt.Axes, position: np.ndarray, yaw: float, fov_deg: float,
                reach: float = 3.0) -> None:
    """The camera's position and horizontal field of view, on a top view."""
    x, y = float(position[0]), float(position[1])
    # Angles are in data coordinates, so NED yaw is the wedge's angle; the flipped y axis
    # only changes how it is drawn.
    heading = math.degrees(yaw)
    ax.add_patch(Wedge((x, y), reach, heading - fov_deg / 2, heading + fov_deg / 2,
                       color="tab:red", alpha=0.2))
    ax.plot([x], [y], "o", color="tab:red", ms=5)


def draw_flow(ax: plt.Axes, flow: np.ndarray, f: float, arrows: int = 16) -> None:
    """Flow magnitude (|flow|/f, rad/s) as a heatmap with the flow vectors as arrows."""
    _, H, W = flow.shape
    mag = np.hypot(flow[0], flow[1]) / f
    im = ax.imshow(mag, cmap="inferno", origin="upper", extent=(0, W, H, 0))
    plt.colorbar(im, ax=ax, fraction=0.035, label="|flow| / f  [rad/s]")
    step = max(1, W // arrows)
    vv, uu = np.mgrid[step // 2:H:step, step // 2:W:step]
    fu = flow[0][vv, uu]
    fv = flow[1][vv, uu]
    ax.quiver(uu + 0.5, vv + 0.5, fu, fv, color="white", angles="xy",
              scale_units="xy", scale=np.percentile(np.hypot(fu, fv), 95) / step + 1e-9,
              width=0.004)
    ax.set_xlim(0, W)
    ax.set_ylim(H, 0)
    ax.set_title("optic flow seen by the agent")
    ax.set_xticks([])
    ax.set_yticks([])


def save(fig: plt.Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path
