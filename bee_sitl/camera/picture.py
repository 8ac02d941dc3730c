"""The grey picture a real camera would take from the vehicle's pose: the same ray cast as
the geometric flow, each hit shaded with its surface's texture, then a sensor (vignetting,
exposure, shot and read noise, 8 bits). Seeded: the same pose and generator give the same
picture."""

from __future__ import annotations

import math
from functools import lru_cache

import numba as nb
import numpy as np

from tunnels import Tunnel
from tunnels.raycast import cast_rays

from .config import CameraConfig
from .geometric import Pinhole
from .texture import LIGHT, shade, texture_map


class PictureCamera:
    """Pictures at ``config.picture_size``, cast at ``picture.supersample``² rays a pixel."""

    def __init__(self, config: CameraConfig) -> None:
        self.config = config
        w, h = config.picture_size
        self.ss = ss = config.picture.supersample
        self.shape = (h, w)
        self.pinhole = Pinhole(w * ss, h * ss, config.fov_deg)
        out = Pinhole(w, h, config.fov_deg)  # the picture's own pixels, for the fall-off
        cos4 = out.rays[:, 2] ** 4
        v = config.picture.vignetting
        gain = 255.0 * config.picture.exposure * ((1.0 - v) + v * cos4)
        self._gain = gain.reshape(h, w)
        self._gain_flat = self._gain.ravel()
        self._texture, self._map = None, None  # the last tunnel's texture and its pyramid
        n = w * h * ss * ss
        self._dirs = (np.empty(n), np.empty(n), np.empty(n))
        self._rng = np.empty(n)
        self._hit = np.empty(n, dtype=np.int32)
        self._radiance = np.empty(n)
        self._st = np.empty((2, n))  # shade()'s scratch: texel coordinates, mip level
        self._level = np.empty((2, n))

    def picture(self, tunnel: Tunnel, position: np.ndarray, R_world_from_body: np.ndarray,
                rng: np.random.Generator | None) -> np.ndarray:
        """The (h, w) uint8 picture; ``rng`` draws the sensor noise (None: noise-free)."""
        c, p = self.config, tunnel.primitives
        o = np.asarray(position, dtype=np.float64)
        dx, dy, dz = self._dirs
        self.pinhole.world_rays(np.asarray(R_world_from_body, dtype=np.float64), self._dirs)
        cast_rays(o[0], o[1], o[2], dx, dy, dz, p.segments, p.seg_top, p.ellipses, p.ell_top,
                  c.max_range, self._rng, self._hit)
        if tunnel.texture is not self._texture:  # hashing the texture a frame costs µs
            self._texture, self._map = tunnel.texture, texture_map(tunnel.texture)
        tex = self._map
        shade(o[0], o[1], o[2], dx, dy, dz, self._rng, self._hit, p.segments, p.ellipses,
              p.ell_top, tex.flat, tex.starts, tex.sizes, tex.halves, tex.texel, tex.period,
              tex.phase, 1.0 / self.pinhole.f, LIGHT, c.picture.sky, self._radiance, self._st,
              self._level)
        h, w = self.shape
        out = np.empty((h, w), dtype=np.uint8)
        pic = c.picture
        noisy = rng is not None and (pic.shot > 0.0 or pic.read > 0.0)
        start = int(rng.integers(NOISE_BANK)) if noisy else 0
        _sensor(self._radiance, self.ss, w, self._gain_flat, noise_bank() if noisy else
                _NO_NOISE, start, pic.shot, pic.read, out.ravel())
        return out


NOISE_BANK = 1 << 20  # standard normal deviates, drawn once; a picture reads a random window
_NO_NOISE = np.zeros(1, dtype=np.float32)


@lru_cache(maxsize=1)
def noise_bank() -> np.ndarray:
    """A fixed bank of N(0, 1) deviates (seeded): a picture's noise is a window of it starting
    at a seeded random place, 5× cheaper than drawing every pixel's afresh, and two million
    deviates long, so pictures of an episode rarely share their noise (a window running past
    the end wraps round to the start)."""
    return np.random.default_rng(0x5E45).standard_normal(2 * NOISE_BANK).astype(np.float32)


@nb.njit(cache=True)
def _sensor(radiance, ss, w, gain, bank, start, shot, read, out):
    """Average ss×ss rays a pixel, apply gain (exposure, vignetting), noise, round to uint8."""
    n = out.shape[0]
    h = n // w
    wide = w * ss
    inv = 1.0 / (ss * ss)
    nbank = bank.shape[0]
    noisy = nbank > 1
    r2 = read * read
    i = start
    for y in range(h):
        for x in range(w):
            k = y * w + x
            if ss == 1:
                acc = radiance[k]
            else:
                acc = 0.0
                for j in range(ss):
                    row = (y * ss + j) * wide + x * ss
                    for m in range(ss):
                        acc += radiance[row + m]
            level = acc * inv * gain[k]
            if noisy:  # the window wraps: a picture may have more pixels than the bank left
                if i >= nbank:
                    i -= nbank
                level += bank[i] * math.sqrt(shot * level + r2)
                i += 1
            level = math.floor(level + 0.5)
            out[k] = 0 if level < 0.0 else (255 if level > 255.0 else int(level))
