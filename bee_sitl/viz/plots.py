"""Figures shared by every command: the tunnel's top view and the optic-flow panel.

matplotlib is imported with the Agg backend so figures render on machines without a screen.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Ellipse, Polygon, Wedge

from bee_sitl.task import Outcome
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


def top_view_rgb(tunnel: Tunnel, trajectory: np.ndarray, fov_deg: float, yaw: float,
                 size: tuple[float, float] = (8.0, 2.6)) -> np.ndarray:
    """An (H, W, 3) uint8 top view with the flown trajectory and the camera, for videos."""
    fig, ax = plt.subplots(figsize=size, dpi=80)
    draw_tunnel(ax, tunnel)
    if len(trajectory):
        ax.plot(trajectory[:, 0], trajectory[:, 1], color="tab:red", lw=1.2)
        draw_camera(ax, trajectory[-1], yaw, fov_deg, reach=2.0)
    fig.tight_layout()
    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return rgb


OUTCOME_COLOURS = {Outcome.SUCCESS: "tab:green", Outcome.CRASH: "tab:red",
                   Outcome.OUT_OF_BOUNDS: "tab:purple", Outcome.TIMEOUT: "tab:orange"}


def trajectories_figure(tunnel: Tunnel, flights: Sequence[tuple[np.ndarray, str]],
                        title: str) -> plt.Figure:
    """Trajectories (T, 3) over the tunnel's top view, coloured by outcome (paper Fig. 4a/b)."""
    fig, ax = plt.subplots(figsize=(11, 3.6))
    draw_tunnel(ax, tunnel)
    seen = set()
    for trajectory, outcome in flights:
        c = OUTCOME_COLOURS.get(outcome, "k")
        ax.plot(trajectory[:, 0], trajectory[:, 1], color=c, lw=1, alpha=0.8,
                label=str(outcome) if outcome not in seen else None)
        ax.plot(trajectory[-1, 0], trajectory[-1, 1], "o" if outcome == Outcome.SUCCESS
                else "x", color=c, ms=4)
        seen.add(outcome)
    ax.legend(loc="upper right", fontsize=8, ncols=len(seen))
    ax.set_title(title)
    return fig


def success_curves_figure(curves: dict[str, list[np.ndarray]], epochs: np.ndarray,
                          agents: list[str], ylabel: str = "validation success rate"
                          ) -> plt.Figure:
    """Success rate vs epoch per tunnel: one line per agent and their mean (paper Fig. 4c/d)."""
    fig, axes = plt.subplots(1, len(curves), figsize=(5.5 * len(curves), 3.6), squeeze=False)
    for ax, (name, per_agent) in zip(axes[0], curves.items(), strict=True):
        for label, y in zip(agents, per_agent, strict=True):
            ax.plot(epochs[:len(y)], y, lw=0.8, alpha=0.6, label=label)
        n = min(len(y) for y in per_agent)
        mean = np.mean([y[:n] for y in per_agent], axis=0)
        ax.plot(epochs[:n], mean, color="k", lw=2, label="mean")
        ax.set_ylim(-0.03, 1.03)
        ax.set_xlabel("epoch")
        ax.set_ylabel(ylabel)
        ax.set_title(name if " " in name else "all training tunnels" if name == "all"
                     else f"tunnel {name}")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    return fig


def wind_figure(speeds: Sequence[float], rates: dict[str, Sequence[float]],
                title: str) -> plt.Figure:
    """Success rate against steady crosswind speed, one line per agent (set)."""
    fig, ax = plt.subplots(figsize=(6.0, 3.8))
    for label, y in rates.items():
        ax.plot(speeds, y, marker="o", lw=1.2, label=label)
    ax.set_ylim(-0.03, 1.03)
    ax.set_xlabel("steady crosswind, m/s (JSBSim atmosphere)")
    ax.set_ylabel("success rate, tunnels 1-6")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def weight_maps_figure(maps: dict[str, np.ndarray], magnitude: np.ndarray) -> plt.Figure:
    """Image-plane maps side by side (each normalised to its own maximum), the mean flow
    magnitude first: what drives each policy, over the same frames."""
    panels = {"mean flow magnitude (|flow|/f)": magnitude, **maps}
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 2.8))
    for ax, (title, m) in zip(np.atleast_1d(axes), panels.items(), strict=True):
        top = float(np.max(m)) or 1.0
        ax.imshow(m / top, cmap="magma", vmin=0.0, vmax=1.0)
        ax.set_title(title, fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
    fig.tight_layout()
    return fig
