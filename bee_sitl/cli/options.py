"""The camera's options, shared by the subcommands that build a camera (render, train, sim,
flow-node).

``--size WxH`` stands for two CameraConfig fields; the defaults are CameraConfig's. A camera
node's flow is always estimated, so it has no ``--flow-source`` but the estimator's scale and
preset instead.
"""

from __future__ import annotations

import argparse

from bee_sitl.camera import SOURCES, CameraConfig, EstimatorConfig
from bee_sitl.camera.config import DIS_PRESETS, METHODS


def parse_size(text: str) -> tuple[int, int]:
    """'80x60' -> (80, 60) as width, height."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--size {text!r}: expected WIDTHxHEIGHT, e.g. 80x60") from None
    if w < 2 or h < 2:
        raise ValueError(f"--size {text!r}: need at least 2x2 pixels")
    return w, h


def add_camera_options(parser: argparse.ArgumentParser, flow_source: bool = True) -> None:
    """--size, --log-magnitude, --flow-source, --flow-estimator, with CameraConfig's defaults;
    ``flow_source=False`` (an estimating camera): --estimator-scale, --dis-preset instead of
    --flow-source."""
    d = CameraConfig()
    parser.add_argument("--size", default=f"{d.width}x{d.height}",
                        help=f"camera WIDTHxHEIGHT in pixels (default: {d.width}x{d.height})")
    parser.add_argument("--log-magnitude", action="store_true",
                        help="channel 0 as log(1+|flow|/f)")
    if flow_source:
        parser.add_argument("--flow-source", default=d.source, choices=SOURCES,
                            help="flow from the geometry (exact) or estimated from textured "
                            f"pictures (default: {d.source})")
    else:
        parser.add_argument("--estimator-scale", type=_scale, default=d.estimator.scale,
                            help="estimate on pictures N× the camera's size, pooled down "
                            f"(default: {d.estimator.scale})")
        parser.add_argument("--dis-preset", default=d.estimator.preset, choices=DIS_PRESETS,
                            help=f"DIS's preset (default: {d.estimator.preset})")
    parser.add_argument("--flow-estimator", default=d.estimator.method, choices=METHODS,
                        help=("with --flow-source image: " if flow_source else "") +
                        f"OpenCV's estimator (default: {d.estimator.method})")


def _scale(text: str) -> int:
    try:
        return EstimatorConfig(scale=int(text)).scale
    except ValueError:
        raise argparse.ArgumentTypeError(f"--estimator-scale {text!r}: a whole number in "
                                         "[1, 8]") from None


def camera_from_args(args: argparse.Namespace) -> CameraConfig:
    """The CameraConfig the camera options describe (other fields: defaults; without
    --flow-source the flow is estimated)."""
    w, h = parse_size(args.size)
    d = EstimatorConfig()
    return CameraConfig(width=w, height=h, log_magnitude=args.log_magnitude,
                        source=getattr(args, "flow_source", "image"),
                        estimator=EstimatorConfig(
                            method=args.flow_estimator,
                            scale=getattr(args, "estimator_scale", d.scale),
                            preset=getattr(args, "dis_preset", d.preset)))
