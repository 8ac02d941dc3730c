"""What Foxglove shows of a recording, drawn with matplotlib (docs/recording.md's figure).

The file is decoded as a Foxglove viewer decodes it, from what the file itself carries:
protobuf channels with mcap-protobuf-support's ``DecoderFactory`` (the FileDescriptorSets in
the file, not our classes), JSON channels with ``json``. Drawn like the layout
``docs/foxglove-layout.json``: the 3D panel seen from above in the ``world`` frame (the
``bee/<v>/tunnel`` entities, the ``bee/<v>/pose`` track, the camera's field of view from its
calibration), the flow images, and plots of speed, height and action over simulation time.

    python -m bee_sitl.recording.preview runs/run.mcap figures/foxglove-view.png
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from bee_sitl.frames import DEFAULT_VEHICLE

BACKGROUND, PANEL, TEXT = "#15151a", "#1f1f26", "#d6d6dc"


def decode(path: str | Path) -> dict[str, list[tuple[float, Any]]]:
    """topic -> [(sim time s, decoded message)], in log-time order."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    protobuf = DecoderFactory()
    out: dict[str, list[tuple[float, Any]]] = {}
    with Path(path).open("rb") as fh:
        for schema, channel, m in make_reader(fh).iter_messages():
            if channel.message_encoding == "protobuf":
                msg = protobuf.decoder_for("protobuf", schema)(m.data)
            elif channel.message_encoding == "json":
                msg = json.loads(m.data)
            else:
                continue
            out.setdefault(channel.topic, []).append((m.log_time / 1e9, msg))
    return out


def _world(x: float, y: float) -> tuple[float, float]:
    """A point of the ``ned`` frame in ``world`` (the fixed 180° about x): y flips."""
    return x, -y


def _rgba(c) -> tuple[float, float, float, float]:
    return c.r, c.g, c.b, c.a


def _draw_scene(ax, scene) -> None:
    from matplotlib.patches import Ellipse, Polygon

    for e in scene.entities:
        for cube in e.cubes:
            p, q, s = cube.pose.position, cube.pose.orientation, cube.size
            yaw = 2 * math.atan2(q.z, q.w)
            c, n = math.cos(yaw), math.sin(yaw)
            corners = [(p.x + c * a - n * b, p.y + n * a + c * b)
                       for a, b in ((-s.x / 2, -s.y / 2), (s.x / 2, -s.y / 2),
                                    (s.x / 2, s.y / 2), (-s.x / 2, s.y / 2))]
            ax.add_patch(Polygon([_world(*xy) for xy in corners], closed=True,
                                 fc=_rgba(cube.color), ec="none",
                                 zorder=0 if e.id == "floor" else 2))
        for cyl in e.cylinders:
            p = cyl.pose.position
            ax.add_patch(Ellipse(_world(p.x, p.y), cyl.size.x, cyl.size.y,
                                 fc=_rgba(cyl.color), ec="none", zorder=2))
        for tri in e.triangles:
            pts = [_world(v.x, v.y) for v in tri.points]
            for i in range(0, len(pts), 3):
                ax.add_patch(Polygon(pts[i:i + 3], closed=True, fc=_rgba(tri.color),
                                     ec="none", zorder=2))
        for line in e.lines:
            xy = np.array([_world(v.x, v.y) for v in line.points])
            ax.plot(xy[:, 0], xy[:, 1], color=_rgba(line.color), lw=2, zorder=3)


def _style(ax, title: str) -> None:
    ax.set_facecolor(PANEL)
    ax.set_title(title, color=TEXT, fontsize=8, loc="left")
    ax.tick_params(colors=TEXT, labelsize=7)
    for s in ax.spines.values():
        s.set_color("#3a3a44")


def draw(path: str | Path, out: str | Path, vehicle: str = DEFAULT_VEHICLE) -> Path:
    """The figure of recording ``path``, at the frame midway along the flown track."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    v = f"bee/{vehicle}"
    d = decode(path)
    poses = np.array([[t, m.pose.position.x, m.pose.position.y, m.pose.position.z]
                      for t, m in d[f"{v}/pose"]])
    flying = poses[-poses[:, 3] > 1.0] if np.any(-poses[:, 3] > 1.0) else poses
    mid = 0.5 * (flying[:, 1].min() + flying[:, 1].max())
    now = float(flying[np.argmin(np.abs(flying[:, 1] - mid)), 0])  # the playback cursor
    t0 = float(poses[0, 0])

    def at(topic: str) -> Any:
        return min(d[topic], key=lambda tm: abs(tm[0] - now))[1]

    fig = plt.figure(figsize=(12, 7.6), dpi=80, facecolor=BACKGROUND)
    gs = fig.add_gridspec(3, 4, height_ratios=[1.05, 1.0, 0.85], hspace=0.42, wspace=0.18,
                          left=0.05, right=0.99, top=0.95, bottom=0.07)
    ax = fig.add_subplot(gs[0, :])
    _style(ax, f"3D (top view, frame world; follows {v}/body)   {v}/tunnel · {v}/pose · "
               f"{v}/camera/calibration")
    _draw_scene(ax, d[f"{v}/tunnel"][-1][1])
    track = np.array([_world(x, y) for _, x, y, _ in poses])
    ax.plot(track[:, 0], track[:, 1], color="#ffd24a", lw=1.5, zorder=4)
    pose = at(f"{v}/pose").pose
    q = pose.orientation
    yaw = -math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y ** 2 + q.z ** 2))  # world
    cal = at(f"{v}/camera/calibration")
    half = math.atan((cal.width / 2) / cal.K[0])  # the image's edge, from the calibration
    here = _world(pose.position.x, pose.position.y)
    for a in (yaw - half, yaw + half):
        ax.plot([here[0], here[0] + 2.5 * math.cos(a)], [here[1], here[1] + 2.5 * math.sin(a)],
                color="#7fd3ff", lw=1, zorder=5)
    ax.plot(*here, "o", color="#ff5a5a", ms=6, zorder=6)
    ax.set_aspect("equal")
    ax.set_xlim(track[:, 0].min() - 2.5, track[:, 0].max() + 2.5)
    ys = [p[1] for e in d[f"{v}/tunnel"][-1][1].entities if e.id.startswith("wall/")
          for p in (_world(c.pose.position.x, c.pose.position.y) for c in e.cubes)]
    ax.set_ylim(min(ys) - 0.6, max(ys) + 0.6)
    ax.set_xlabel("world x (m, along the tunnel)", color=TEXT, fontsize=7)

    images = [("colour", None, None, "rgb8: hue = direction, brightness = |flow|"),
              ("magnitude", 0.0, 3.0, "32FC1, 0 to 3 rad/s"),
              ("direction_right", -1.0, 1.0, "32FC1, -1 to 1"),
              ("direction_down", -1.0, 1.0, "32FC1, -1 to 1")]
    for k, (name, lo, hi, what) in enumerate(images):
        img = at(f"{v}/flow/{name}")
        a = fig.add_subplot(gs[1, k])
        _style(a, f"Image  {v}/flow/{name}\n{what}")
        if img.encoding == "rgb8":
            a.imshow(np.frombuffer(img.data, np.uint8).reshape(img.height, img.width, 3),
                     interpolation="nearest")
        else:
            a.imshow(np.frombuffer(img.data, "<f4").reshape(img.height, img.width),
                     cmap="gray", vmin=lo, vmax=hi, interpolation="nearest")
        a.set_xticks([])
        a.set_yticks([])

    kin = d[f"{v}/kinematics"]
    cmd = d.get(f"{v}/command", [])
    plots = [(gs[2, 0], f"Plot  {v}/kinematics.speed (m/s)",
              [([t for t, _ in kin], [m["speed"] for _, m in kin], "speed")]),
             (gs[2, 1], f"Plot  {v}/kinematics.height (m)",
              [([t for t, _ in kin], [m["height"] for _, m in kin], "height")]),
             (gs[2, 2:], f"Plot  {v}/command.action[0], action[1]",
              [([t for t, _ in cmd], [m["action"][i] for _, m in cmd], f"action[{i}]")
               for i in (0, 1)])]
    first = None
    for spec, title, series in plots:
        a = fig.add_subplot(spec, sharex=first)
        first = first or a
        _style(a, title)
        for (ts, ys, label), colour in zip(series, ("#4ab3ff", "#ff8c4a"), strict=False):
            a.plot(np.array(ts) - t0, ys, color=colour, lw=1.2, label=label)
        a.axvline(now - t0, color="#aaaaaa", lw=0.8)
        a.set_xlabel("sim time (s)", color=TEXT, fontsize=7)
        if len(series) > 1:
            a.legend(fontsize=7, facecolor=PANEL, labelcolor=TEXT, edgecolor="none")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, facecolor=BACKGROUND)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bee_sitl.recording.preview",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("recording")
    ap.add_argument("out", nargs="?", default="figures/foxglove-view.png")
    ap.add_argument("--vehicle", default=DEFAULT_VEHICLE)
    args = ap.parse_args(argv)
    print(f"wrote {draw(args.recording, args.out, args.vehicle)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
