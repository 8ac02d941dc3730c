"""Camera throughput: ray cast + planar depth + flow + observation, frames per second, one core.

Run: python benchmarks/camera.py [--seconds S]. Poses are drawn along tunnel 1 ("basic") with a
small attitude tilt and a forward velocity, as in flight. Targets (issue): >= 5,000 frames/s at
80x60 and >= 400 frames/s at 320x240.
"""

from __future__ import annotations

import argparse
import math
import os
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np

import tunnels
from bee_sitl.camera import CameraConfig, FlowCamera


def tilt(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (f(a) for a in (roll, pitch, yaw) for f in (math.cos, math.sin))
    return np.array([
        [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
        [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
        [-sp, sr * cp, cr * cp],
    ])


def bench(width: int, height: int, seconds: float) -> float:
    t = tunnels.load("basic")
    cam = FlowCamera(CameraConfig(width=width, height=height))
    rng = np.random.default_rng(0)
    poses = [(np.array([rng.uniform(-4, 19), rng.uniform(-1, 1), -1.5]),
              tilt(rng.normal(0, 0.05), rng.normal(0, 0.05), rng.normal(0, 0.1)),
              np.array([rng.uniform(0.5, 2), rng.uniform(-1, 1), 0.0])) for _ in range(64)]
    obs = np.empty(cam.obs_shape, np.float32)
    cam.render(t, *poses[0], obs_out=obs)  # compile / load the cached kernel
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        for p, R, v in poses:
            cam.render(t, p, R, v, obs_out=obs)
        n += len(poses)
    return n / (time.perf_counter() - start)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=3.0)
    args = ap.parse_args()
    for (w, h), target in (((80, 60), 5000), ((320, 240), 400)):
        fps = bench(w, h, args.seconds)
        verdict = "ok" if fps >= target else "BELOW TARGET"
        print(f"camera {w}x{h}: {fps:8.0f} frames/s  ({1e6 / fps:7.1f} us/frame)  "
              f"target >= {target}: {verdict}")


if __name__ == "__main__":
    main()
