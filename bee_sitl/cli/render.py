"""`bee-sitl render`: one camera frame from a given pose and velocity, as arrays and a picture.

With ``--flow-source image`` the frame's flow is estimated between two pictures, so the camera
first takes the previous one from the pose one period earlier on the same velocity (as an
episode's first frame does); the picture the flow was estimated on is written too."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import tunnels
from bee_sitl.camera import CameraConfig, FlowCamera, Frame, yaw_matrix
from bee_sitl.config import option, parse_numbers
from tunnels import Tunnel


def render_frame(tunnel: Tunnel, camera: FlowCamera, pose: np.ndarray,
                 velocity: np.ndarray) -> Frame:
    """pose = x, y, z (NED, m), yaw (degrees); level attitude; velocity NED m/s. An image
    camera's previous picture is taken one period earlier on ``velocity``, so a single frame
    has flow to estimate."""
    R = yaw_matrix(math.radians(pose[3]))
    camera.reset(tunnel, pose[:3], R, velocity)
    return camera.render(tunnel, pose[:3], R, velocity)


def write_npz(path: str | Path, frame: Frame, camera: FlowCamera, pose: np.ndarray,
              velocity: np.ndarray, tunnel: Tunnel) -> Path:
    """The frame's arrays (and an image camera's picture, ``image``) as one .npz."""
    path = Path(path)
    if path.suffix != ".npz":  # numpy would add it anyway: report the file actually written
        path = path.with_name(path.name + ".npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    extra = {"image": frame.image} if frame.image is not None else {}
    np.savez_compressed(
        path, depth=frame.depth, flow=frame.flow, obs=frame.obs, range=frame.range,
        hit=frame.hit, pose=pose, velocity=velocity, focal_px=camera.f,
        fov_deg=camera.config.fov_deg, tunnel=tunnel.name, source=camera.config.source,
        **extra,
    )
    return path


def write_png(path: str | Path, frame: Frame, camera: FlowCamera, pose: np.ndarray,
              velocity: np.ndarray, tunnel: Tunnel) -> Path:
    """Top view, flow heatmap and, for an image camera, the picture the flow came from."""
    from bee_sitl.viz import plots

    picture = frame.image is not None
    ratios = [1.6, 1, 1] if picture else [1.6, 1]
    fig, axes = plots.plt.subplots(1, len(ratios), figsize=(13 + 5 * picture, 4.2),
                                   gridspec_kw={"width_ratios": ratios})
    top, flow = axes[0], axes[1]
    plots.draw_tunnel(top, tunnel)
    plots.draw_camera(top, pose[:3], math.radians(pose[3]), camera.config.fov_deg)
    top.annotate("", xy=(pose[0] + velocity[0], pose[1] + velocity[1]), xytext=(pose[0], pose[1]),
                 arrowprops={"arrowstyle": "->", "color": "tab:red"})
    plots.draw_flow(flow, frame.flow, camera.f)
    if frame.image is not None:
        draw_picture(axes[2], frame.image)
    fig.suptitle(f"pose x={pose[0]:g} y={pose[1]:g} z={pose[2]:g} m, yaw {pose[3]:g}°; "
                 f"velocity {velocity[0]:g}, {velocity[1]:g}, {velocity[2]:g} m/s")
    return plots.save(fig, path)


def draw_picture(ax: Any, image: np.ndarray) -> None:
    """The grey picture as the sensor gave it (0..255, not stretched), so exposure shows."""
    h, w = image.shape
    ax.imshow(image, cmap="gray", vmin=0, vmax=255, origin="upper", extent=(0, w, h, 0))
    ax.set_title(f"picture the flow was estimated on ({w}x{h})")
    ax.set_xticks([])
    ax.set_yticks([])


@dataclass
class RenderConfig:
    """``bee-sitl render``: one frame from a pose and a velocity."""

    tunnel: str = field(default="basic", metadata=option("tunnel name (e.g. basic), index or path"))
    pose: str = field(default="", metadata=option(
        "X,Y,Z,YAW: NED metres (z=-1.5 is 1.5 m up), degrees", required=True))
    velocity: str = field(default="0,0,0", metadata=option("VX,VY,VZ in m/s, NED"))
    camera: CameraConfig = field(default_factory=CameraConfig)  # CLI: --size, --flow-source, ...
    out: str = field(default="", metadata=option(
        "output .npz (depth, flow, obs, ...; image: the picture, with --flow-source image)",
        required=True))
    png: str | None = field(default=None, metadata=option(
        "also write a figure: top view + flow heatmap with arrows (+ the camera's picture with "
        "--flow-source image)"))


def run(cfg: RenderConfig) -> str:
    """Render, write the .npz (and the picture); returns the line to print."""
    t = tunnels.load(cfg.tunnel)
    p = np.array(parse_numbers(cfg.pose, 4, "--pose",
                               "X,Y,Z,YAW in metres (NED, z down) and degrees"))
    v = np.array(parse_numbers(cfg.velocity, 3, "--velocity", "VX,VY,VZ in m/s (NED)"))
    cam = FlowCamera(cfg.camera)
    frame = render_frame(t, cam, p, v)
    paths = [write_npz(cfg.out, frame, cam, p, v, t)]
    if cfg.png:
        paths.append(write_png(cfg.png, frame, cam, p, v, t))
    return "wrote " + ", ".join(str(x) for x in paths)
