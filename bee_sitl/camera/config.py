"""What fixes a camera: its pinhole, where its flow comes from, its sensor, its estimator.

Stored in checkpoints (``dataclasses.asdict``) so later tools can check an agent flies the
camera it was trained on; a checkpoint written before a field existed reads that field's
default, so old agents keep loading.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any

MAX_SIDE = 4096  # px: the largest camera side anything builds or a checkpoint may claim
MAX_PIXELS = 4096 * 1024  # about 4 Mpx: a few hundred MB of per-pixel arrays
SOURCES = ("geometric", "image")
METHODS = ("dis", "farneback")
DIS_PRESETS = ("ultrafast", "fast", "medium")


@dataclass(frozen=True)
class PictureConfig:
    """The grey picture a textured render gives (``source="image"``); all noise is seeded.

    Grey level = 255 · exposure · radiance · vignetting, radiance = albedo · shading (sky: a
    flat ``sky``); then shot noise (variance ``shot`` × level) and read noise (std ``read``
    levels), rounded to uint8. ``supersample`` k casts k×k rays a pixel and averages them.
    """

    supersample: int = 1
    exposure: float = 1.0
    vignetting: float = 0.3  # share of the cos⁴ fall-off applied at the edge of the view
    shot: float = 0.02  # grey levels² per grey level
    read: float = 1.0  # grey levels
    sky: float = 0.85  # radiance of the textureless sky

    def __post_init__(self) -> None:
        _check_range("picture.supersample", self.supersample, 1, 4, integer=True)
        _check_range("picture.exposure", self.exposure, 0.01, 10.0)
        _check_range("picture.vignetting", self.vignetting, 0.0, 1.0)
        _check_range("picture.shot", self.shot, 0.0, 10.0)
        _check_range("picture.read", self.read, 0.0, 50.0)
        _check_range("picture.sky", self.sky, 0.0, 1.0)


@dataclass(frozen=True)
class EstimatorConfig:
    """Dense flow from two consecutive pictures (OpenCV), as a real drone's camera gives it.

    ``scale`` s estimates on pictures s× the camera's size and pools the flow down to it.
    ``derotate`` subtracts the rotational flow of the gyro's body rates. Pixels whose local
    contrast (the picture's std over 5×5 px) is below ``min_texture`` grey levels carry no
    flow information (the sky): their flow is 0, as the geometric camera gives the sky.

    DIS: OpenCV's ``preset`` sets the pyramid and the refinement; ``patch_stride`` and
    ``iterations`` (gradient-descent steps a patch) override the preset's (0 keeps it:
    ultrafast 4 and 12, fast 4 and 16, medium 3 and 25). The defaults, stride 5 with 16
    iterations on ultrafast, are about as accurate as ultrafast's own at 80×60 and cheaper:
    what lets image flow train at a useful rate (docs/image-flow.md,
    ``benchmarks/flow_estimation.py``).
    """

    method: str = "dis"
    preset: str = "ultrafast"  # DIS preset (benchmarks/flow_estimation.py compares them)
    scale: int = 1
    derotate: bool = True
    min_texture: float = 5.0
    patch_stride: int = 5  # px between DIS patches (8 px wide); 0: the preset's
    iterations: int = 16  # DIS gradient-descent iterations a patch; 0: the preset's

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"flow estimator {self.method!r}: choose one of {METHODS}")
        if self.preset not in DIS_PRESETS:
            raise ValueError(f"DIS preset {self.preset!r}: choose one of {DIS_PRESETS}")
        _check_range("estimator.scale", self.scale, 1, 8, integer=True)
        _check_range("estimator.min_texture", self.min_texture, 0.0, 255.0)
        _check_range("estimator.patch_stride", self.patch_stride, 0, 8, integer=True)
        _check_range("estimator.iterations", self.iterations, 0, 200, integer=True)


@dataclass(frozen=True)
class CameraConfig:
    """The pinhole and its flow. ``source="geometric"``: exact flow from planar depth and the
    true velocity (the paper's); ``"image"``: flow estimated from textured pictures."""

    width: int = 80
    height: int = 60
    fov_deg: float = 120.0  # horizontal
    max_range: float = 100.0  # m; depth reported for sky
    angular: bool = False  # include the rotational flow term
    log_magnitude: bool = False  # channel 0 = log(1 + |flow|/f) instead of |flow|/f
    source: str = "geometric"
    picture: PictureConfig = field(default_factory=PictureConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)

    def __post_init__(self) -> None:
        if self.width < 2 or self.height < 2:
            raise ValueError(f"camera size {self.width}x{self.height}: need at least 2x2 pixels")
        if max(self.width, self.height) > MAX_SIDE or self.width * self.height > MAX_PIXELS:
            raise ValueError(f"camera size {self.width}x{self.height}: at most {MAX_SIDE} px a "
                             f"side and {MAX_PIXELS:,} pixels (each pixel's rays and flow are "
                             "held in memory)")
        if not 0.0 < self.fov_deg < 180.0:
            raise ValueError(f"camera fov {self.fov_deg}°: must be between 0 and 180 degrees")
        if self.source not in SOURCES:
            raise ValueError(f"flow source {self.source!r}: choose one of {SOURCES}")
        for name, kind in (("picture", PictureConfig), ("estimator", EstimatorConfig)):
            value = getattr(self, name)
            if isinstance(value, dict):
                object.__setattr__(self, name, _build(kind, value, f"camera.{name}"))
            elif not isinstance(value, kind):
                raise ValueError(f"camera.{name}: a table of {kind.__name__} fields, "
                                 f"got {type(value).__name__}")
        if self.source == "image":
            w, h = self.picture_size
            if max(w, h) > MAX_SIDE or w * h * self.picture.supersample ** 2 > MAX_PIXELS:
                raise ValueError(f"camera pictures of {w}x{h} px × supersample "
                                 f"{self.picture.supersample}: too large; lower "
                                 "estimator.scale or picture.supersample")
        if self.angular and self.source == "image" and self.estimator.derotate:
            raise ValueError("camera: angular flow with derotated image flow contradict; "
                             "set estimator.derotate = false to keep the rotation")

    @property
    def picture_size(self) -> tuple[int, int]:
        """(width, height) of the pictures flow is estimated on."""
        s = self.estimator.scale
        return self.width * s, self.height * s

    @classmethod
    def coerce(cls, value: CameraConfig | dict[str, Any] | None) -> CameraConfig:
        """A camera given as a config, as stored (a checkpoint's dict, a ``gym.make`` option)
        or None (the default camera)."""
        return value if isinstance(value, CameraConfig) else cls(**(value or {}))

    def with_source(self, source: str) -> CameraConfig:
        """The same camera with its flow from ``source``."""
        return replace(self, source=source)


def _build(kind: type, values: dict[str, Any], where: str) -> Any:
    names = {f.name for f in fields(kind)}
    unknown = sorted(set(values) - names)
    if unknown:
        raise ValueError(f"{where}: unknown field {unknown[0]!r}; expected one of "
                         f"{', '.join(sorted(names))}")
    return kind(**values)


def _check_range(name: str, value: Any, lo: float, hi: float, integer: bool = False) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float) or \
            (integer and not isinstance(value, int)):
        kind = f"an integer in [{lo:g}, {hi:g}]" if integer else "a number"
        raise ValueError(f"camera {name}: must be {kind}, got {value!r}")
    if not lo <= value <= hi:
        raise ValueError(f"camera {name} = {value}: must be in [{lo:g}, {hi:g}]")
