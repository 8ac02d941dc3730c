"""A real camera's OpenCV calibration, and the one remap that turns its frames into the
policy's pinhole picture.

Why: the policy was trained on a 120° pinhole whose principal point is the picture's centre; a
real lens has its own focal length, an off-centre principal point and distortion. Maps built
once from the calibration (``cv2.initUndistortRectifyMap``, or ``cv2.fisheye``'s) undistort and
resample every frame to that pinhole at the estimator's picture size in one ``cv2.remap``, so
flow estimated on the result is flow in the geometry the policy knows.

The file is what ``cv2.FileStorage`` writes (YAML or XML; JSON too), or a plain JSON object
with the same keys: ``camera_matrix`` (3×3), ``distortion_coefficients`` (pinhole: 4, 5, 8,
12 or 14; fisheye: 4), ``image_width``, ``image_height`` and optionally ``distortion_model``
(``pinhole``/``plumb_bob``/``rational_polynomial``, or ``fisheye``/``equidistant``).
Matrices may be FileStorage's ``{rows, cols, data}`` or nested or flat lists.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .config import CameraConfig
from .geometric import Pinhole

MODELS = {"pinhole": "pinhole", "plumb_bob": "pinhole", "rational_polynomial": "pinhole",
          "radtan": "pinhole", "fisheye": "fisheye", "equidistant": "fisheye"}
PINHOLE_COEFFS = (4, 5, 8, 12, 14)  # what cv2.undistort accepts
ASPECT_SLACK = 0.01  # frames of another resolution are the same lens if the aspect agrees
BORDER_SAMPLES = 720  # points along the camera's image border for its field of view


class CalibrationError(ValueError):
    """A calibration file that cannot be used; the message is one line naming file and field."""


@dataclass(frozen=True)
class Calibration:
    """Camera matrix K, distortion coefficients, the image size they hold for, the model."""

    K: np.ndarray
    dist: np.ndarray
    size: tuple[int, int]  # (width, height) of the calibrated images
    model: str = "pinhole"
    path: str = "<memory>"

    def scaled(self, size: tuple[int, int], strict: bool = True) -> Calibration:
        """The same lens for frames of ``size`` (same aspect ratio: the sensor binned or
        scaled evenly), K scaled about pixel centres; distortion is in normalised
        coordinates, so it stays. ``strict``: refuse another aspect ratio."""
        w, h = self.size
        if tuple(size) == (w, h):
            return self
        sx, sy = size[0] / w, size[1] / h
        if strict and abs(sx / sy - 1.0) > ASPECT_SLACK:
            raise CalibrationError(
                f"calibration {self.path}: made for {w}x{h} images, the frames are "
                f"{size[0]}x{size[1]} (another aspect ratio); calibrate at this resolution")
        K = self.K.copy()
        K[0, :2] *= sx
        K[1, 1] *= sy
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return Calibration(K, self.dist, (int(size[0]), int(size[1])), self.model, self.path)

    def angles(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(θ off the optical axis, φ around it) in rad of the rays through ``pixels`` (N, 2):
        where the camera looks, whatever its model (a fisheye may see past 90°)."""
        import cv2

        pts = np.ascontiguousarray(pixels, dtype=np.float64).reshape(-1, 1, 2)
        if self.model == "fisheye":
            a = np.linalg.solve(self.K, np.vstack([pts[:, 0].T, np.ones(len(pts))]))
            theta_d = np.hypot(a[0], a[1])
            k = self.dist.ravel()
            grid = np.linspace(0.0, math.pi, 4097)
            g2 = grid * grid
            td = grid * (1 + g2 * (k[0] + g2 * (k[1] + g2 * (k[2] + g2 * k[3]))))
            folds = np.flatnonzero(np.diff(td) <= 0.0)  # the model folds back past here
            end = int(folds[0]) + 1 if folds.size else grid.size
            theta = np.interp(theta_d, td[:end], grid[:end], right=grid[end - 1])
            return theta, np.arctan2(a[1], a[0])
        crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-10)
        n = cv2.undistortPoints(pts, self.K, self.dist, criteria=crit).reshape(-1, 2)
        return np.arctan(np.hypot(n[:, 0], n[:, 1])), np.arctan2(n[:, 1], n[:, 0])


def load_calibration(path: str | Path) -> Calibration:
    """The calibration in ``path`` (FileStorage YAML/XML/JSON, or plain JSON), checked; every
    failure is one :class:`CalibrationError` line naming the file and the field."""
    where = f"calibration {path}"
    p = Path(path)
    if not p.is_file():
        raise CalibrationError(f"{where}: no such file")
    if p.stat().st_size == 0:
        raise CalibrationError(f"{where}: the file is empty")
    values = _read_json(p, where) if p.suffix.lower() == ".json" else _read_filestorage(p, where)
    if not isinstance(values, dict):
        raise CalibrationError(f"{where}: not a calibration (expected a map of fields)")
    model_name = values.get("distortion_model", "pinhole")
    if not isinstance(model_name, str) or model_name.lower() not in MODELS:
        raise CalibrationError(f"{where}: distortion_model {model_name!r}: expected one of "
                               f"{', '.join(MODELS)}")
    model = MODELS[model_name.lower()]
    size = tuple(_integer(values, name, where) for name in ("image_width", "image_height"))
    K = _matrix(values, "camera_matrix", where)
    if K.shape != (3, 3):
        raise CalibrationError(f"{where}: camera_matrix is {K.shape[0]}x{K.shape[1]}, "
                               "expected 3x3")
    if not (K[0, 0] > 0 and K[1, 1] > 0) or K[1, 0] or K[2, 0] or K[2, 1] or K[2, 2] != 1:
        raise CalibrationError(f"{where}: camera_matrix must be [[fx, s, cx], [0, fy, cy], "
                               "[0, 0, 1]] with fx, fy > 0")
    if not (-0.5 <= K[0, 2] <= size[0] - 0.5 and -0.5 <= K[1, 2] <= size[1] - 0.5):
        raise CalibrationError(f"{where}: camera_matrix's principal point ({K[0, 2]:g}, "
                               f"{K[1, 2]:g}) lies outside the {size[0]}x{size[1]} image")
    dist = _matrix(values, "distortion_coefficients", where, default=np.zeros(0)).ravel()
    allowed = (4,) if model == "fisheye" else (0, *PINHOLE_COEFFS)
    if dist.size not in allowed:
        raise CalibrationError(f"{where}: distortion_coefficients has {dist.size} values; "
                               f"the {model} model takes "
                               f"{' or '.join(str(n) for n in allowed if n)}")
    return Calibration(K, dist.reshape(1, -1) if dist.size else np.zeros((1, 5)),
                       (size[0], size[1]), model, str(path))


def _read_json(p: Path, where: str) -> Any:
    def no_constant(name: str) -> None:
        raise ValueError(f"{name} is not a number")

    try:
        return json.loads(p.read_text(), parse_constant=no_constant)
    except (ValueError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{where}: not JSON ({exc})") from None


def _read_filestorage(p: Path, where: str) -> Any:
    """The file as Python values through cv2.FileStorage (no cv2.Mat: a map that is not a
    matrix would raise deep inside OpenCV)."""
    import cv2

    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:
        why = " ".join(str(exc.__cause__ or exc).split())
        why = why.split(" error: ")[-1] if " error: " in why else why
        raise CalibrationError(f"{where}: not an OpenCV YAML/XML/JSON file ({why})") from None
    try:
        if not fs.isOpened():
            raise CalibrationError(f"{where}: OpenCV cannot read it as YAML, XML or JSON")
        return _node(fs.root())
    finally:
        fs.release()


def _node(node: Any) -> Any:
    if node.isInt():
        return int(node.real())
    if node.isReal():
        return float(node.real())
    if node.isString():
        return node.string()
    if node.isSeq():
        return [_node(node.at(i)) for i in range(node.size())]
    if node.isMap():
        names = node.keys()  # a FileNode, not a dict: iterating it gives nodes, not names
        return {k: _node(node.getNode(k)) for k in names}
    return None


def _integer(values: dict[str, Any], name: str, where: str) -> int:
    v = values.get(name)
    if v is None:
        raise CalibrationError(f"{where}: no field {name}")
    if isinstance(v, bool) or not isinstance(v, int | float) or v != int(v) or not \
            2 <= v <= 65535:
        raise CalibrationError(f"{where}: {name} {v!r}: expected a whole number of pixels "
                               "(2-65535)")
    return int(v)


def _matrix(values: dict[str, Any], name: str, where: str,
            default: np.ndarray | None = None) -> np.ndarray:
    """A field as a 2-D float array: FileStorage's {rows, cols, data}, nested or flat lists."""
    v = values.get(name)
    if v is None:
        if default is not None:
            return default
        raise CalibrationError(f"{where}: no field {name}")
    rows = cols = None
    if isinstance(v, dict):
        rows, cols, v = v.get("rows"), v.get("cols"), v.get("data")
    try:
        a = np.array(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise CalibrationError(f"{where}: {name} is not a matrix of numbers") from None
    if a.ndim == 0 or a.ndim > 2 or a.size == 0:
        raise CalibrationError(f"{where}: {name} is not a matrix of numbers")
    if rows is not None and cols is not None:
        if not (isinstance(rows, int) and isinstance(cols, int)) or rows * cols != a.size:
            raise CalibrationError(f"{where}: {name} says {rows}x{cols} but holds "
                                   f"{a.size} values")
        a = a.reshape(rows, cols)
    elif a.ndim == 1:
        a = a.reshape(3, 3) if a.size == 9 and name == "camera_matrix" else a.reshape(1, -1)
    if not np.isfinite(a).all():
        raise CalibrationError(f"{where}: {name} holds a value that is not finite")
    return a


def policy_matrix(config: CameraConfig) -> np.ndarray:
    """K of the policy's pinhole at the estimator's picture size, in OpenCV's pixel
    convention (pixel centres at integers, so the centre is ((w-1)/2, (h-1)/2))."""
    w, h = config.picture_size
    f = Pinhole(w, h, config.fov_deg).f
    return np.array([[f, 0.0, (w - 1) / 2.0], [0.0, f, (h - 1) / 2.0], [0.0, 0.0, 1.0]])


class Rectifier:
    """A camera's frame (grey, its own size) -> the policy's pinhole picture (uint8, the
    estimator's picture size). Without a calibration the frame is taken as already that
    pinhole and only resized."""

    def __init__(self, config: CameraConfig, frame_size: tuple[int, int],
                 calibration: Calibration | None = None) -> None:
        import cv2

        self._cv2 = cv2
        self.size = config.picture_size
        self.frame_size = (int(frame_size[0]), int(frame_size[1]))
        self.calibration = calibration
        self.reduce: tuple[int, int] | None = None  # area-average to this size first
        self.maps: tuple[np.ndarray, np.ndarray] | None = None
        self.coverage = 1.0  # share of the policy's picture the camera sees
        self.fov = (config.fov_deg, _vertical_fov(config))  # the camera's, degrees
        self.warning: str | None = None
        w, h = self.size
        if calibration is None:
            fw, fh = self.frame_size
            if abs((fw / fh) / (w / h) - 1.0) > ASPECT_SLACK:
                self.warning = (f"frames of {fw}x{fh} resized to {w}x{h} without --calibration "
                                "change the aspect ratio: the flow's geometry will be wrong")
            return
        cal = calibration.scaled(self.frame_size)
        K_new = policy_matrix(config)
        ratio = min(cal.K[0, 0], cal.K[1, 1]) / K_new[0, 0]  # camera px per picture px
        k = int(ratio) if ratio >= 2.0 else 1
        if k > 1:  # a bilinear remap of a k× finer frame would sample 1 pixel in k² and alias
            self.reduce = (max(2, round(cal.size[0] / k)), max(2, round(cal.size[1] / k)))
            cal = cal.scaled(self.reduce, strict=False)
        if cal.model == "fisheye":
            m1, m2 = cv2.fisheye.initUndistortRectifyMap(
                cal.K, cal.dist.reshape(4, 1), np.eye(3), K_new, (w, h), cv2.CV_32FC1)
        else:
            m1, m2 = cv2.initUndistortRectifyMap(cal.K, cal.dist, None, K_new, (w, h),
                                                 cv2.CV_32FC1)
        seen = self._seen(cal, config)
        m1[~seen] = -1.0  # outside the camera's view: black (no texture, so no flow), never
        m2[~seen] = -1.0  # a distortion polynomial folded back into the image
        self.coverage = float(seen.mean())
        self.maps = cv2.convertMaps(m1, m2, cv2.CV_16SC2)
        if self.coverage < 0.999:
            self.warning = (
                f"calibration {calibration.path}: the camera sees {self.fov[0]:.0f}°x"
                f"{self.fov[1]:.0f}°, the policy's pinhole {config.fov_deg:.0f}°x"
                f"{_vertical_fov(config):.0f}°: {100 * (1 - self.coverage):.0f}% of its "
                "picture lies outside the camera's view (black there, no flow)")

    def _seen(self, cal: Calibration, config: CameraConfig) -> np.ndarray:
        """(h, w) bool: the policy's pixels whose ray falls inside the camera's image. The
        image border, undistorted, gives the camera's reach θ_max(φ) in every direction φ."""
        cw, ch = cal.size
        t = np.linspace(0.0, 1.0, BORDER_SAMPLES // 4, endpoint=False)
        x0, x1, y0, y1 = -0.5, cw - 0.5, -0.5, ch - 0.5
        border = np.concatenate([
            np.stack([x0 + t * (x1 - x0), np.full_like(t, y0)], 1),
            np.stack([np.full_like(t, x1), y0 + t * (y1 - y0)], 1),
            np.stack([x1 - t * (x1 - x0), np.full_like(t, y1)], 1),
            np.stack([np.full_like(t, x0), y1 - t * (y1 - y0)], 1)])
        theta, phi = cal.angles(border)
        order = np.argsort(phi)
        phi, theta = phi[order], theta[order]
        reach = lambda a: np.interp(a, phi, theta, period=2 * math.pi)  # noqa: E731
        self.fov = (math.degrees(reach(0.0) + reach(math.pi)),
                    math.degrees(reach(math.pi / 2) + reach(-math.pi / 2)))
        w, h = self.size
        pin = Pinhole(w, h, config.fov_deg)
        ray_theta = np.arctan(np.hypot(pin.u, pin.v) / pin.f)
        return (ray_theta <= reach(np.arctan2(pin.v, pin.u))).reshape(h, w)

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        """The policy's picture of one frame (grey uint8 (h, w) or (h, w, 1), or BGR/BGRA:
        made grey first)."""
        cv2 = self._cv2
        if frame.ndim == 3 and frame.shape[2] == 1:
            frame = frame[:, :, 0]  # a grey frame with a channel axis (some drivers give one)
        if frame.ndim == 3:
            frame = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY if frame.shape[2] == 3
                                 else cv2.COLOR_BGRA2GRAY)
        if frame.shape[1::-1] != self.frame_size:
            raise ValueError(f"a frame of {frame.shape[1]}x{frame.shape[0]} px from a camera "
                             f"that gave {self.frame_size[0]}x{self.frame_size[1]}")
        if self.maps is None:
            if frame.shape[1::-1] == self.size:
                return np.ascontiguousarray(frame)
            shrink = frame.shape[1] > self.size[0]
            return cv2.resize(frame, self.size,
                              interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
        if self.reduce is not None:
            frame = cv2.resize(frame, self.reduce, interpolation=cv2.INTER_AREA)
        return cv2.remap(frame, self.maps[0], self.maps[1], cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def _vertical_fov(config: CameraConfig) -> float:
    w, h = config.picture_size
    return math.degrees(2.0 * math.atan(h / 2.0 / Pinhole(w, h, config.fov_deg).f))
