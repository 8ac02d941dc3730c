"""The camera node's frame rate and latency: `bee-sitl flow-node` on rendered videos, one core.

Run: python benchmarks/flow_node.py [--frames N]. Each case renders a lossless FFV1 video of
textured pictures (``PictureCamera``) along a straight flight through tunnel 1 at 20 frames/s,
then runs the node's loop in-process on it as fast as it goes (``--video`` without
``--realtime``) with a Zenoh subscriber connected, as ``fly`` would be. Reported:

- frames/s: published frames over the loop's wall time (video decoding included);
- capture -> publish: from the frame read to its put on Zenoh (grey, remap or resize, DIS,
  pooling, observation, publish), the node's own latency, per frame (median, p99);
- -> subscriber: the same frame's arrival in the subscriber's callback (same process, same
  clock), i.e. what ``fly`` would see on this machine.

The cases: 80x60 input flown at 80x60; 320x240 input resized to 80x60; 320x240 input estimated
at scale 4 (pooled to 80x60); a 640x480 camera remapped by a calibration (a pinhole lens, no
distortion, 120° across) to 320x240 at scale 4. The policy needs 20 Hz.
"""

from __future__ import annotations

import argparse
import math
import os
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import cv2
import numpy as np

import tunnels
from bee_sitl.camera import CameraConfig, EstimatorConfig, yaw_matrix
from bee_sitl.camera.picture import PictureCamera
from bee_sitl.flight.config import FlowNodeConfig
from bee_sitl.flight.flow_node import FlowNode
from bee_sitl.flight.launch import free_port
from bee_sitl.frames import key, zenoh_config

FPS = 20.0


def render_video(path: Path, size: tuple[int, int], frames: int) -> None:
    """A straight flight at 1.5 m/s, 1.5 m up, textured and noisy, as an FFV1 .avi."""
    world = tunnels.load("basic")
    w, h = size
    cam = PictureCamera(CameraConfig(width=w, height=h, source="image"))
    rng = np.random.default_rng(0)
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), FPS, size, False)
    if not out.isOpened():
        raise SystemExit("OpenCV cannot write FFV1 video here")
    for k in range(frames):
        x = -4.5 + 1.5 * (k % 300) / FPS  # back to the start every 15 s: stay in the tunnel
        out.write(cam.picture(world, np.array([x, 0.2, -1.5]), yaw_matrix(0.0), rng))
    out.release()


def write_calibration(path: Path, size: tuple[int, int]) -> None:
    """A distortion-free 120° pinhole lens of ``size``, as cv2.FileStorage writes it."""
    w, h = size
    f = w / (2.0 * math.tan(math.radians(60.0)))
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", w)
    fs.write("image_height", h)
    fs.write("camera_matrix", np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.zeros((1, 5)))
    fs.release()


def bench(video: Path, scale: int, calibration: Path | None) -> dict[str, float]:
    import zenoh

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = FlowNodeConfig(video=str(video), calibration=str(calibration) if calibration else None,
                         camera=CameraConfig(source="image",
                                             estimator=EstimatorConfig(scale=scale)),
                         vehicle="bench", listen=(endpoint,), wait=20.0, quiet=True,
                         fps=math.inf)
    node = FlowNode(cfg, keep_times=True)  # every frame's latency and capture time
    arrived: dict[int, float] = {}
    session = zenoh.open(zenoh_config(connect=[endpoint]))
    sub = session.declare_subscriber(key("bench", "flow"), lambda s: arrived.setdefault(
        int.from_bytes(s.attachment.to_bytes()[16:24], "little"), time.monotonic()))
    try:
        done = threading.Event()
        node_wall: list[float] = []

        def work() -> None:
            node._wait_for_subscriber(20.0)
            start = time.monotonic()
            node.run()
            node_wall.append(time.monotonic() - start)
            done.set()

        threading.Thread(target=work, daemon=True).start()
        done.wait(600)
        time.sleep(0.2)
    finally:
        sub.undeclare()
        session.close()
        node.close()
    lat = np.array(node.latencies)
    captured = node.captured_at
    assert captured is not None
    e2e = np.array([arrived[s] - captured[s] for s in captured if s in arrived])
    return {"fps": node.counts["published"] / node_wall[0], "median": float(np.median(lat)),
            "p99": float(np.percentile(lat, 99)), "sub": float(np.median(e2e)),
            "sub_p99": float(np.percentile(e2e, 99)), "lost": len(captured) - len(e2e),
            "frames": node.counts["published"], "dropped": node.dropped,
            "late": node.counts["late"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=400, help="frames of each video")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    cases = [("80x60", (80, 60), 1, False), ("320x240", (320, 240), 1, False),
             ("320x240", (320, 240), 4, False), ("640x480 + calibration", (640, 480), 4, True)]
    print(f"{'input':<22} {'picture':>8} {'flow':>6} {'frames/s':>9} "
          f"{'capture->publish ms':>20} {'->subscriber ms':>16}  dropped late lost")
    print(f"{'':<22} {'':>8} {'':>6} {'':>9} {'median':>10} {'p99':>9} {'median':>8} "
          f"{'p99':>7}")
    with tempfile.TemporaryDirectory() as tmp:
        for label, size, scale, calibrated in cases:
            video = Path(tmp) / f"{size[0]}x{size[1]}.avi"
            if not video.exists():
                render_video(video, size, args.frames)
            cal = None
            if calibrated:
                cal = Path(tmp) / "lens.yaml"
                write_calibration(cal, size)
            r = bench(video, scale, cal)
            picture = f"{80 * scale}x{60 * scale}"
            print(f"{label:<22} {picture:>8} {'80x60':>6} {r['fps']:9.0f} "
                  f"{1e3 * r['median']:10.2f} {1e3 * r['p99']:9.2f} {1e3 * r['sub']:8.2f} "
                  f"{1e3 * r['sub_p99']:7.2f}  {r['dropped']:7d} {r['late']:4d} {r['lost']:4d}")


if __name__ == "__main__":
    main()
