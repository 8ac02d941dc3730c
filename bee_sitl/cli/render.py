"""`bee-sitl render`: one camera frame from a given pose and velocity, as arrays and a picture."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import tunnels
from bee_sitl.camera import CameraConfig, FlowCamera, Frame, yaw_matrix
from bee_sitl.config import option, parse_numbers
from tunnels import Tunnel


def render_frame(tunnel: Tunnel, camera: FlowCamera, pose: np.ndarray,
                 velocity: np.ndarray) -> Frame:
    """pose = x, y, z (NED, m), yaw (degrees); level attitude; velocity NED m/s."""
    return camera.render(tunnel, pose[:3], yaw_matrix(math.radians(pose[3])), velocity)


def write_npz(path: str | Path, frame: Frame, camera: FlowCamera, pose: np.ndarray,
              velocity: np.ndarray, tunnel: Tunnel) -> Path:
    path = Path(path)
    if path.suffix != ".npz":  # numpy would add it anyway: report the file actually written
        path = path.with_name(path.name + ".npz")
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(
        path, depth=frame.depth, flow=frame.flow, obs=frame.obs, range=frame.range,
        hit=frame.hit, pose=pose, velocity=velocity, focal_px=camera.f,
        fov_deg=camera.config.fov_deg, tunnel=tunnel.name,
    )
    return path


def write_png(path: str | Path, frame: Frame, camera: FlowCamera, pose: np.ndarray,
              velocity: np.ndarray, tunnel: Tunnel) -> Path:
    from bee_sitl.viz import plots

    fig, (top, flow) = plots.plt.subplots(1, 2, figsize=(13, 4.2),
                                          gridspec_kw={"width_ratios": [1.6, 1]})
    plots.draw_tunnel(top, tunnel)
    plots.draw_camera(top, pose[:3], math.radians(pose[3]), camera.config.fov_deg)
    top.annotate("", xy=(pose[0] + velocity[0], pose[1] + velocity[1]), xytext=(pose[0], pose[1]),
                 arrowprops={"arrowstyle": "->", "color": "tab:red"})
    plots.draw_flow(flow, frame.flow, camera.f)
    fig.suptitle(f"pose x={pose[0]:g} y={pose[1]:g} z={pose[2]:g} m, yaw {pose[3]:g}°; "
                 f"velocity {velocity[0]:g}, {velocity[1]:g}, {velocity[2]:g} m/s")
    return plots.save(fig, path)


@dataclass
class RenderConfig:
    """``bee-sitl render``: one frame from a pose and a velocity."""

    tunnel: str = field(default="basic", metadata=option("tunnel name (e.g. basic), index or path"))
    pose: str = field(default="", metadata=option(
        "X,Y,Z,YAW: NED metres (z=-1.5 is 1.5 m up), degrees", required=True))
    velocity: str = field(default="0,0,0", metadata=option("VX,VY,VZ in m/s, NED"))
    camera: CameraConfig = field(default_factory=CameraConfig)  # CLI: --size, --log-magnitude
    out: str = field(default="", metadata=option("output .npz (depth, flow, obs, ...)",
                                                 required=True))
    png: str | None = field(default=None, metadata=option(
        "also write a picture: top view + flow heatmap with arrows"))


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
