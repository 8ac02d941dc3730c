"""The camera room: what the agent sees, and how a picture becomes it.

``config`` (what fixes a camera), ``geometric`` (the paper's exact flow from planar depth),
``texture`` + ``picture`` (a textured grey picture from the same ray cast), ``estimate``
(OpenCV dense flow between two pictures, derotated with the gyro), ``flow_camera`` (the
camera on the body, either source behind one call), ``calibration`` (a real camera's OpenCV
calibration remapped to the policy's pinhole).
"""

from .config import (
    MAX_PIXELS,
    MAX_SIDE,
    SOURCES,
    CameraConfig,
    EstimatorConfig,
    PictureConfig,
)
from .flow_camera import FlowCamera
from .geometric import R_BODY_FROM_CAM, Frame, Pinhole, observation, rotational_flow, yaw_matrix

__all__ = [
    "MAX_PIXELS",
    "MAX_SIDE",
    "R_BODY_FROM_CAM",
    "SOURCES",
    "CameraConfig",
    "EstimatorConfig",
    "FlowCamera",
    "Frame",
    "PictureConfig",
    "Pinhole",
    "observation",
    "rotational_flow",
    "yaw_matrix",
]
