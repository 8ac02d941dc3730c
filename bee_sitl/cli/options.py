"""The camera's options, shared by the subcommands that build a camera (render, train, sim).

``--size WxH`` stands for two CameraConfig fields; the defaults are CameraConfig's.
"""

from __future__ import annotations

import argparse

from bee_sitl.camera import SOURCES, CameraConfig, EstimatorConfig
from bee_sitl.camera.config import METHODS


def parse_size(text: str) -> tuple[int, int]:
    """'80x60' -> (80, 60) as width, height."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--size {text!r}: expected WIDTHxHEIGHT, e.g. 80x60") from None
    if w < 2 or h < 2:
        raise ValueError(f"--size {text!r}: need at least 2x2 pixels")
    return w, h


def add_camera_options(parser: argparse.ArgumentParser) -> None:
    """--size, --log-magnitude, --flow-source, --flow-estimator, with CameraConfig's defaults."""
    d = CameraConfig()
    parser.add_argument("--size", default=f"{d.width}x{d.height}",
                        help=f"camera WIDTHxHEIGHT in pixels (default: {d.width}x{d.height})")
    parser.add_argument("--log-magnitude", action="store_true",
                        help="channel 0 as log(1+|flow|/f)")
    parser.add_argument("--flow-source", default=d.source, choices=SOURCES,
                        help="flow from the geometry (exact) or estimated from textured "
                        f"pictures (default: {d.source})")
    parser.add_argument("--flow-estimator", default=d.estimator.method, choices=METHODS,
                        help=f"with --flow-source image: OpenCV's estimator "
                        f"(default: {d.estimator.method})")


def camera_from_args(args: argparse.Namespace) -> CameraConfig:
    """The CameraConfig the camera options describe (other fields: defaults)."""
    w, h = parse_size(args.size)
    return CameraConfig(width=w, height=h, log_magnitude=args.log_magnitude,
                        source=args.flow_source,
                        estimator=EstimatorConfig(method=args.flow_estimator))
