"""The camera's options, shared by the subcommands that build a camera (render, train, sim,
flow-node).

``--size WxH`` stands for two CameraConfig fields; the defaults are those of the job's config
dataclass's ``camera`` field (``camera_default``), so none is written twice. A camera node's
flow is always estimated, so it has no ``--flow-source``.
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any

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


def add_camera_options(parser: argparse.ArgumentParser, flow_source: bool = True,
                       default: CameraConfig | None = None) -> None:
    """--size, --log-magnitude, --flow-source, --flow-estimator, --estimator-scale,
    --dis-preset, --dis-stride, --dis-iterations, with ``default``'s values (the job's
    ``camera_default``; CameraConfig's if None); ``flow_source=False`` (a camera that always
    estimates): no --flow-source."""
    d = default if default is not None else CameraConfig()
    parser.add_argument("--size", default=f"{d.width}x{d.height}",
                        help=f"camera WIDTHxHEIGHT in pixels (default: {d.width}x{d.height})")
    parser.add_argument("--log-magnitude", action="store_true",
                        help="channel 0 as log(1+|flow|/f)")
    if flow_source:
        parser.add_argument("--flow-source", default=d.source, choices=SOURCES,
                            help="flow from the geometry (exact) or estimated from textured "
                            f"pictures (default: {d.source})")
    only = "with --flow-source image: " if flow_source else ""
    parser.add_argument("--flow-estimator", default=d.estimator.method, choices=METHODS,
                        help=f"{only}OpenCV's estimator (default: {d.estimator.method})")
    parser.add_argument("--estimator-scale", type=_whole("--estimator-scale", "scale"),
                        default=d.estimator.scale,
                        help=f"{only}estimate on pictures N× the camera's size, pooled down "
                        f"(default: {d.estimator.scale})")
    parser.add_argument("--dis-preset", default=d.estimator.preset, choices=DIS_PRESETS,
                        help=f"{only}DIS's preset (default: {d.estimator.preset})")
    parser.add_argument("--dis-stride", type=_whole("--dis-stride", "patch_stride"),
                        default=d.estimator.patch_stride,
                        help=f"{only}px between DIS's patches, 0: the preset's "
                        f"(default: {d.estimator.patch_stride})")
    parser.add_argument("--dis-iterations", type=_whole("--dis-iterations", "iterations"),
                        default=d.estimator.iterations,
                        help=f"{only}DIS's gradient-descent iterations a patch, 0: the "
                        f"preset's (default: {d.estimator.iterations})")


def _whole(flag: str, field: str) -> Any:
    """An argparse type: a whole number EstimatorConfig takes for ``field``; what it does not
    take, EstimatorConfig's own check says (the field's bounds), after the flag."""
    def parse(text: str) -> int:
        try:
            value: Any = int(text)
        except ValueError:
            value = text  # not a number: EstimatorConfig says what it wants
        try:
            return getattr(EstimatorConfig(**{field: value}), field)
        except ValueError as e:
            raise argparse.ArgumentTypeError(f"{flag} {text!r}: {e}") from None
    return parse


def camera_default(config_class: type) -> CameraConfig:
    """The CameraConfig a job's config dataclass gives its ``camera`` field by default."""
    f = next(f for f in dataclasses.fields(config_class) if f.name == "camera")
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()


def camera_from_args(args: argparse.Namespace, default: CameraConfig) -> CameraConfig:
    """The CameraConfig the camera options describe; the fields they do not set (the flow's
    source where there is no --flow-source) are ``default``'s (``camera_default``)."""
    w, h = parse_size(args.size)
    d = default.estimator
    return dataclasses.replace(
        default, width=w, height=h, log_magnitude=args.log_magnitude,
        source=getattr(args, "flow_source", default.source),
        estimator=dataclasses.replace(d, method=args.flow_estimator, scale=args.estimator_scale,
                                      preset=args.dis_preset, patch_stride=args.dis_stride,
                                      iterations=args.dis_iterations))
