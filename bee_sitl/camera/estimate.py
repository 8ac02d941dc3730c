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

import numpy as np

from .config import CameraConfig
from .geometric import R_BODY_FROM_CAM, Pinhole, rotational_flow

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
        else:
            self._dis = None

    def displacement(self, prev: np.ndarray, cur: np.ndarray) -> np.ndarray:
        """(h, w, 2) float32: where each pixel of ``cur`` was in ``prev`` (px, picture size)."""
        if self._dis is not None:
            return self._dis.calc(cur, prev, None)
        return self._cv2.calcOpticalFlowFarneback(cur, prev, None, 0.5, 3, 9, 3, 5, 1.1, 0)

    def flow(self, prev: np.ndarray, cur: np.ndarray, dt: float,
             body_rates: np.ndarray | None) -> np.ndarray:
        """(2, H·W) px/s on the camera's pixels. ``body_rates``: FRD rad/s over the period
        (None: no derotation, the rotation stays in the flow)."""
        H, W = self.pinhole.shape
        s = self.scale
        d = self.displacement(prev, cur)
        if s > 1:
            d = d.reshape(H, s, W, s, 2).mean(axis=(1, 3)) / s
        flow = np.empty((2, H * W))
        flow[0] = d[..., 0].ravel()
        flow[1] = d[..., 1].ravel()
        flow *= -1.0 / dt  # the motion is from where a pixel was to where it is
        if body_rates is not None and self.config.estimator.derotate:
            w_cam = R_BODY_FROM_CAM.T @ np.asarray(body_rates, dtype=np.float64)
            rotational_flow(self.pinhole.u, self.pinhole.v, self.pinhole.f, w_cam, flow)
        flow[:, self.textureless(cur)] = 0.0
        return flow

    def textureless(self, picture: np.ndarray) -> np.ndarray:
        """(H·W,) bool: camera pixels whose picture has too little contrast to measure."""
        cv2 = self._cv2
        H, W = self.pinhole.shape
        s = self.scale
        img = picture.astype(np.float32)
        sq = img * img
        if s > 1:  # the window is the camera's pixels: a picture's s×s blocks' moments
            img = img.reshape(H, s, W, s).mean(axis=(1, 3))
            sq = sq.reshape(H, s, W, s).mean(axis=(1, 3))
        k = (TEXTURE_WINDOW, TEXTURE_WINDOW)
        mean = cv2.blur(img, k, borderType=cv2.BORDER_REFLECT)
        var = cv2.blur(sq, k, borderType=cv2.BORDER_REFLECT) - mean * mean
        return (var < self.config.estimator.min_texture ** 2).ravel()
