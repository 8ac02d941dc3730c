"""Dense optic flow from two consecutive pictures, with OpenCV, derotated with the gyro.

The estimate is what a real drone's camera gives: the displacement of every pixel of the
newer picture back to the older one (so the flow sits on the newer picture's pixels, where
the geometric flow of the same instant is), over the period between them, in px/s. Then:

- **pooling**: with ``estimator.scale`` s the pictures are s× the camera's size and the flow
  is averaged over s×s blocks (and divided by s) onto the camera's pixels;
- **derotation**: the rotational flow of the body rates (the gyro's, averaged over the
  period) is subtracted, leaving the translational flow the paper's agents see (W = 0);
- **textureless pixels** (the sky, a blank wall): where the newer picture's local contrast
  (std over 5×5 camera pixels, of all the picture's pixels in them whatever the scale) is
  below ``estimator.min_texture`` grey levels nothing can be measured, and the flow is set
  to 0: the value the geometric camera gives the sky.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from .config import CameraConfig
from .geometric import R_BODY_FROM_CAM, Pinhole, _rotation

_PRESETS = {"ultrafast": 0, "fast": 1, "medium": 2}  # cv2.DISOPTICAL_FLOW_PRESET_*
TEXTURE_WINDOW = 5  # camera px: the local-contrast window of the textureless rule


class FlowEstimator:
    """Flow in px/s on the camera's (H, W) pixels from two pictures of ``picture_size``."""

    def __init__(self, config: CameraConfig) -> None:
        import cv2  # only cameras that estimate need OpenCV loaded

        # One thread: at these sizes OpenCV's threads cost more than they give, and training
        # runs one env process a core.
        cv2.setNumThreads(1)
        self._cv2 = cv2
        self.config = config
        est = config.estimator
        self.scale = est.scale
        self.pinhole = Pinhole(config.width, config.height, config.fov_deg)
        if est.method == "dis":
            self._dis = cv2.DISOpticalFlow_create(_PRESETS[est.preset])
            if est.patch_stride:
                self._dis.setPatchStride(est.patch_stride)
            if est.iterations:
                self._dis.setGradientDescentIterations(est.iterations)
        else:
            self._dis = None
        self._no_rates = np.zeros(3)

    def displacement(self, prev: np.ndarray, cur: np.ndarray) -> np.ndarray:
        """(h, w, 2) float32: where each pixel of ``cur`` was in ``prev`` (px, picture size)."""
        if self._dis is not None:
            return self._dis.calc(cur, prev, None)
        return self._cv2.calcOpticalFlowFarneback(cur, prev, None, 0.5, 3, 9, 3, 5, 1.1, 0)

    def flow(self, prev: np.ndarray, cur: np.ndarray, dt: float,
             body_rates: np.ndarray | None) -> np.ndarray:
        """(2, H·W) px/s on the camera's pixels. ``body_rates``: FRD rad/s over the period
        (None: no derotation, the rotation stays in the flow)."""
        d = self.displacement(prev, cur)
        derotate = body_rates is not None and self.config.estimator.derotate
        w_cam = (R_BODY_FROM_CAM.T @ np.asarray(body_rates, dtype=np.float64) if derotate
                 else self._no_rates)
        flow = np.empty((2, self.pinhole.u.size))
        pin = self.pinhole
        _finish(d, self.scale, pin.shape[1], -1.0 / dt, derotate, pin.u, pin.v, pin.f, w_cam,
                self.textureless(cur), flow)
        return flow

    def textureless(self, picture: np.ndarray) -> np.ndarray:
        """(H·W,) bool: camera pixels whose picture has too little contrast to measure.

        In exact integers: the sums of grey levels and of their squares over the window, from
        integral images of the picture (each camera pixel's s×s block summed first), padded
        by reflection at the edges as OpenCV's BORDER_REFLECT does."""
        cv2 = self._cv2
        H, W = self.pinhole.shape
        s, r = self.scale, TEXTURE_WINDOW // 2
        if s == 1:
            padded = cv2.copyMakeBorder(picture, r, r, r, r, cv2.BORDER_REFLECT)
            total, squares = cv2.integral2(padded, sdepth=cv2.CV_32S, sqdepth=cv2.CV_64F)
        else:
            g = picture.astype(np.int64).reshape(H, s, W, s)
            total, squares = (_integral(np.pad(b.sum(axis=(1, 3)), r, mode="symmetric"))
                              for b in (g, g * g))
        n = TEXTURE_WINDOW ** 2 * s * s
        dark = np.empty(H * W, dtype=np.bool_)
        _below(total, squares, H, W, TEXTURE_WINDOW, n,
               (n * self.config.estimator.min_texture) ** 2, dark)
        return dark


def _integral(a: np.ndarray) -> np.ndarray:
    """cv2.integral's layout: a row and a column of zeros, then the running 2-D sums."""
    out = np.zeros((a.shape[0] + 1, a.shape[1] + 1), dtype=a.dtype)
    out[1:, 1:] = a.cumsum(axis=0).cumsum(axis=1)
    return out


@nb.njit(cache=True)
def _below(total, squares, H, W, d, n, limit, dark):
    """Each d×d window's n²·variance (n·Σx² − (Σx)², from integral images) below ``limit``."""
    for y in range(H):
        for x in range(W):
            a1 = np.int64(total[y + d, x + d] - total[y, x + d] - total[y + d, x] + total[y, x])
            a2 = (squares[y + d, x + d] - squares[y, x + d] - squares[y + d, x]
                  + squares[y, x])
            dark[y * W + x] = n * a2 - a1 * a1 < limit


@nb.njit(cache=True)
def _finish(d, s, w, gain, derotate, us, vs, f, w_cam, dark, flow):
    """Displacements (picture px, newer → older) to flow on the (·, w) camera pixels (px/s):
    pooled over s×s blocks, times ``gain`` (−1/dt), derotated, 0 where textureless."""
    for y in range(us.shape[0] // w):
        for x in range(w):
            k = y * w + x
            if dark[k]:
                flow[0, k] = 0.0
                flow[1, k] = 0.0
                continue
            if s == 1:
                du = np.float64(d[y, x, 0])
                dv = np.float64(d[y, x, 1])
            else:
                du = 0.0
                dv = 0.0
                for j in range(y * s, y * s + s):
                    for i in range(x * s, x * s + s):
                        du += d[j, i, 0]
                        dv += d[j, i, 1]
                du /= s * s * s
                dv /= s * s * s
            fu = du * gain
            fv = dv * gain
            if derotate:
                ru, rv = _rotation(us[k], vs[k], f, w_cam)
                fu -= ru
                fv -= rv
            flow[0, k] = fu
            flow[1, k] = fv
