"""Figures of the SHAP analysis, as the paper's: scene, optic flow, mean |SHAP|; agents side by
side; an animation over a whole flight.

Observations are the agent's own (C, H, W) input; the flow shown is rebuilt from it as
channel 0 × (channel 1, channel 2) = (u̇, v̇)/f, so `plots.draw_flow` with f = 1 labels it
correctly in rad/s. Flow edges (`finding.flow_edges`) are overlaid faintly on the attention
maps so one can see whether attention sits on them. Image left is the vehicle's port side.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.quiver import Quiver

from bee_sitl.attention.finding import flow_edges
from bee_sitl.viz import plots
from tunnels import Tunnel

ATTENTION_CMAP = "viridis"
ATTENTION_LABEL = "|SHAP| (sum over actions, channels)"


def obs_flow(obs: np.ndarray, log_magnitude: bool = False) -> np.ndarray:
    """(2, H, W) flow/f in rad/s from an observation: magnitude × unit direction."""
    mag = np.expm1(obs[0]) if log_magnitude else obs[0]
    return mag[None] * obs[1:3]


def _edges_rgba(obs: np.ndarray, alpha: float = 0.35) -> np.ndarray:
    edge = flow_edges(obs[None])[0]
    rgba = np.zeros((*edge.shape, 4), np.float32)
    rgba[edge] = (1.0, 1.0, 1.0, alpha)
    return rgba


def _image_axes(ax: plt.Axes, W: int, H: int) -> None:
    ax.set_xlim(0, W)
    ax.set_ylim(H, 0)
    ax.set_xticks([])
    ax.set_yticks([])


def _attention_panel(ax: plt.Axes, amap: np.ndarray, obs: np.ndarray,
                     vmax: float | None = None, title: str = "mean |SHAP| over agents",
                     colorbar: bool = True) -> tuple:
    H, W = amap.shape
    im = ax.imshow(amap, cmap=ATTENTION_CMAP, origin="upper", extent=(0, W, H, 0), vmin=0,
                   vmax=vmax if vmax is not None else _vmax([amap]))
    ov = ax.imshow(_edges_rgba(obs), origin="upper", extent=(0, W, H, 0))
    if colorbar:
        plt.colorbar(im, ax=ax, fraction=0.035, label=ATTENTION_LABEL)
    ax.set_title(title)
    _image_axes(ax, W, H)
    return im, ov


def _vmax(maps: list[np.ndarray]) -> float:
    v = max(float(np.percentile(m, 99.5)) for m in maps)
    return v if v > 0 else 1.0


def _figure_axes(size: tuple[float, float]) -> tuple[plt.Figure, plt.Axes, plt.Axes, plt.Axes]:
    fig = plt.figure(figsize=size)
    gs = fig.add_gridspec(2, 2, height_ratios=(1.0, 1.15))
    return fig, fig.add_subplot(gs[0, :]), fig.add_subplot(gs[1, 0]), fig.add_subplot(gs[1, 1])


def paper_figure(tunnel: Tunnel, frame_pose: np.ndarray, obs: np.ndarray, mean_map: np.ndarray,
                 fov_deg: float, *, trajectory: np.ndarray | None = None,
                 log_magnitude: bool = False) -> plt.Figure:
    """(a) the scene: top view with the camera and its field of view (and the path flown so
    far, if given, (T, ≥2) x, y), (b) the optic flow the agent saw, (c) mean |SHAP|.

    frame_pose: x, y, z (NED, m) and yaw (rad).
    """
    fig, ax_a, ax_b, ax_c = _figure_axes((12, 7.5))
    plots.draw_tunnel(ax_a, tunnel)
    if trajectory is not None and len(trajectory):
        ax_a.plot(trajectory[:, 0], trajectory[:, 1], color="tab:red", lw=1)
    plots.draw_camera(ax_a, np.asarray(frame_pose[:3]), float(frame_pose[3]), fov_deg)
    ax_a.set_title(f"(a) scene: tunnel {tunnel.name}, x = {frame_pose[0]:.2f} m, "
                   f"y = {frame_pose[1]:.2f} m")
    flow = obs_flow(obs, log_magnitude)
    plots.draw_flow(ax_b, flow, f=1.0)
    ax_b.images[-1].set_clim(0, max(float(np.hypot(flow[0], flow[1]).max()), 1e-3))
    ax_b.set_title("(b) optic flow seen by the agent")
    _attention_panel(ax_c, mean_map, obs, title="(c) mean |SHAP| over agents (flow edges white)")
    fig.tight_layout()
    return fig


def agents_figure(maps_for_one_frame: np.ndarray, obs: np.ndarray, *,
                  labels: list[str] | None = None) -> plt.Figure:
    """Each agent's |SHAP| map of one frame side by side, then their mean; one colour scale,
    so differences in strength show as well as differences in place."""
    maps = np.asarray(maps_for_one_frame)
    A = len(maps)
    panels = [*maps, maps.mean(axis=0)]
    names = [*(labels or [f"agent {a}" for a in range(A)]), "mean"]
    vmax = _vmax(panels)
    fig, axes = plt.subplots(1, A + 1, figsize=(3.2 * (A + 1) + 1, 2.9), squeeze=False)
    im = None
    for ax, m, name in zip(axes[0], panels, names, strict=True):
        im, _ = _attention_panel(ax, m, obs, vmax=vmax, title=name, colorbar=False)
    fig.colorbar(im, ax=list(axes[0]), fraction=0.02, label=ATTENTION_LABEL)
    return fig


def _frame_indices(n: int, every: int, max_frames: int) -> np.ndarray:
    idx = np.arange(0, n, max(1, every))
    if len(idx) > max_frames:
        idx = np.unique(np.linspace(0, n - 1, max_frames).round().astype(int))
    return idx


def animation(path: str | Path, tunnel: Tunnel, poses: np.ndarray, obs: np.ndarray,
              mean: np.ndarray, every: int = 2, fps: int = 10, *, fov_deg: float = 120.0,
              max_frames: int = 150, dpi: int = 72, log_magnitude: bool = False) -> Path:
    """A GIF over a whole flight: the scene, the flow and the mean |SHAP| map, every `every`-th
    frame (at most max_frames of them, spread evenly, so long flights stay quick to write).

    poses (N, 4): x, y, z, yaw (rad). One colour scale for the whole flight. The static parts
    (tunnel, axes, colour bars) are drawn once and only the moving artists are redrawn on top
    (blitting), much faster than matplotlib.animation redrawing every tick label per frame;
    Pillow writes the GIF, as matplotlib's PillowWriter would.
    """
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    idx = _frame_indices(len(obs), every, max_frames)
    flows = np.stack([obs_flow(obs[i], log_magnitude) for i in idx])
    mags = np.hypot(flows[:, 0], flows[:, 1])
    fig, ax_a, ax_b, ax_c = _figure_axes((10, 6.2))
    fig.set_dpi(dpi)
    plots.draw_tunnel(ax_a, tunnel)
    ax_a.set_title(f"tunnel {tunnel.name}")
    (path_line,) = ax_a.plot([], [], color="tab:red", lw=1)
    plots.draw_flow(ax_b, flows[0], f=1.0)
    flow_im = ax_b.images[-1]
    flow_im.set_clim(0, max(float(np.percentile(mags, 99)), 1e-6))
    quiver = next(c for c in ax_b.collections if isinstance(c, Quiver))
    W = obs.shape[-1]
    step = max(1, W // 16)  # the arrow grid of draw_flow
    grid = (slice(None), slice(step // 2, None, step), slice(step // 2, None, step))
    quiver.scale = max(float(np.percentile(mags[grid], 95)), 1e-9) / step
    att_im, edge_im = _attention_panel(ax_c, mean[idx[0]], obs[idx[0]],
                                       vmax=_vmax([mean[i] for i in idx]),
                                       title="mean |SHAP| over agents (flow edges white)")
    label = ax_a.text(0.01, 0.97, "", transform=ax_a.transAxes, va="top", fontsize=9)
    fig.tight_layout()
    moving = [path_line, flow_im, quiver, att_im, edge_im, label]
    for artist in moving:
        artist.set_animated(True)
    fig.canvas.draw()
    static = fig.canvas.copy_from_bbox(fig.bbox)
    images = []
    for k, i in enumerate(idx):
        path_line.set_data(poses[: i + 1, 0], poses[: i + 1, 1])
        n_patches, n_lines = len(ax_a.patches), len(ax_a.lines)
        plots.draw_camera(ax_a, poses[i, :3], float(poses[i, 3]), fov_deg, reach=2.0)
        camera = [*ax_a.patches[n_patches:], *ax_a.lines[n_lines:]]
        label.set_text(f"frame {i + 1}/{len(obs)}")
        flow_im.set_data(mags[k])
        quiver.set_UVC(flows[k, 0][grid[1:]], flows[k, 1][grid[1:]])
        att_im.set_data(mean[i])
        edge_im.set_data(_edges_rgba(obs[i]))
        fig.canvas.restore_region(static)
        for artist in [*moving, *camera]:
            artist.axes.draw_artist(artist)
        images.append(Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()))
        for artist in camera:
            artist.remove()
    plt.close(fig)
    images[0].save(path, save_all=True, append_images=images[1:], loop=0,
                   duration=round(1000 / fps))
    return path
