"""The picture-based estimator's error as a noise model on exact geometric flow.

Agents train on geometric flow, but a real vehicle (and ``camera={"source": "image"}``) sees
flow estimated from pictures (DIS at 80x60), which is short on large flows, noisy, zeroes
textureless pixels and leaks flow into the sky next to wall tops. :class:`FlowNoise` adds that
error, fitted by ``benchmarks/flow_noise.py --write`` to the estimator's measured error over
replayed flights (``bee_sitl/camera/flow_noise.toml``), so training can see it at ~50 µs a
step instead of a picture and an estimate (~1 ms).

The model, per image cell (a grid of fractions of the image, so any H, W works) and per bin
of the true magnitude |g| / f (rad/s, so resolution does not matter either):

* with probability ``p_zero`` the pixel comes out zero (DIS's textureless rule);
* otherwise e = gain · g + σ_along · z₁ · ĝ + σ_across · z₂ · ĝ⊥ (σ in rad/s), z from the
  fitted heavy-tailed standardised shape ``tail`` (the error is far from Gaussian);
* a zero (sky) pixel next to a non-zero one gets, with ``sky.p_border``, the mean of its
  non-zero 4-neighbours' flow times ``sky.gain`` (the estimator's window sees the wall).

``scale`` s: gain → gain^s, σ → s·σ, p → 1 - (1 - p)^s, so 0 is exact, 1 the measurement
and larger values more error, monotone and always in range. The frame is the camera's linear
observation (``log_magnitude`` off, the default): channel 0 |flow|/f, channels 1, 2 the unit
direction; the noise goes into the flow vector and the channels are made again from it.
"""

from __future__ import annotations

import functools
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_PATH = Path(__file__).with_name("flow_noise.toml")
POOL_SEED = 0x5EED  # the standardised-tail pool: drawn once, a fixed stream
POOL_SIZE = 1 << 18


class FlowNoise:
    """Fitted parameters (arrays [bin, cell]) and the scratch that makes apply() cheap."""

    def __init__(self, params: dict[str, Any]) -> None:
        self.params = params
        self.rows, self.cols = (int(x) for x in params["grid"])
        self.edges = np.asarray(params["magnitude_edges"], np.float32)  # bins' lower edges
        table = [np.asarray(params[k], np.float32) for k in
                 ("gain", "sigma_along", "sigma_across", "p_zero")]
        nb, nc = len(self.edges), self.rows * self.cols
        for t in table:
            if t.shape != (nb, nc):
                raise ValueError(f"flow noise table of shape {t.shape}: want ({nb}, {nc})")
        self.table = np.stack(table, axis=-1).reshape(nb * nc, 4)
        sky = params.get("sky", {})
        self.sky_p, self.sky_gain = float(sky.get("p_border", 0.0)), float(sky.get("gain", 1.0))
        # The tail's inverse CDF sampled once: normal draws cost 70 µs a frame, a slice is free.
        q = np.asarray(params["tail"]["quantiles"], np.float64)  # of |z| at probs
        p = np.asarray(params["tail"]["probs"], np.float64)
        u = np.random.default_rng(POOL_SEED).random(POOL_SIZE)
        z = np.interp(np.abs(2.0 * u - 1.0), p, q)
        self.pool = (np.where(u < 0.5, -z, z)).astype(np.float32)
        self._cells: dict[tuple[int, int], np.ndarray] = {}
        self._nbrs: dict[tuple[int, int], np.ndarray] = {}
        self._scaled: tuple[float, np.ndarray] | None = None

    @classmethod
    def load(cls, path: str | Path | None = None) -> FlowNoise:
        """The model in ``path`` (default: the packaged fit, loaded once and shared)."""
        if path is None:
            return _default()
        with open(path, "rb") as fh:
            return cls(tomllib.load(fh))

    def _cell_of(self, H: int, W: int) -> np.ndarray:
        """Each pixel's grid cell (row-major, fractions of the image): (H*W,) int."""
        c = self._cells.get((H, W))
        if c is None:
            r = np.minimum(np.arange(H) * self.rows // H, self.rows - 1)
            q = np.minimum(np.arange(W) * self.cols // W, self.cols - 1)
            c = (r[:, None] * self.cols + q[None, :]).ravel().astype(np.intp)
            self._cells[(H, W)] = c
        return c

    def _neighbours(self, H: int, W: int) -> np.ndarray:
        """(4, H*W) flat indices of each pixel's 4-neighbours, the pixel itself off the image
        (a zero pixel adds nothing to its own sum)."""
        nb = self._nbrs.get((H, W))
        if nb is None:
            k = np.arange(H * W)
            r, c = np.divmod(k, W)
            nb = np.stack([np.where(r > 0, k - W, k), np.where(r < H - 1, k + W, k),
                           np.where(c > 0, k - 1, k), np.where(c < W - 1, k + 1, k)])
            self._nbrs[(H, W)] = nb
        return nb

    def _tables(self, scale: float) -> tuple[np.ndarray, ...]:
        """gain^s, s·σ_along, s·σ_across, 1 - (1 - p_zero)^s: contiguous 1-D tables at
        ``scale`` (cached: the scale is drawn once an episode)."""
        if self._scaled is None or self._scaled[0] != scale:
            t = self.table.astype(np.float64)
            cols = (np.maximum(t[:, 0], 1e-3) ** scale, scale * t[:, 1], scale * t[:, 2],
                    1.0 - (1.0 - np.clip(t[:, 3], 0.0, 1.0)) ** scale)
            self._scaled = (scale, tuple(np.ascontiguousarray(c, np.float32) for c in cols))
        return self._scaled[1]

    def apply(self, frame: np.ndarray, rng: np.random.Generator, scale: float) -> np.ndarray:
        """A new (3, H, W) float32 observation: ``frame`` (not modified) with the estimator's
        error at ``scale`` (0: an unchanged copy, 1: as measured)."""
        if scale <= 0.0:
            return np.array(frame, dtype=np.float32, copy=True)
        _, H, W = frame.shape
        n = H * W
        src = np.asarray(frame, np.float32).reshape(3, n)  # read only: never written
        m, du, dv = src[0], src[1], src[2]
        idx = np.searchsorted(self.edges, m, side="right")
        idx -= 1
        idx *= self.rows * self.cols
        idx += self._cell_of(H, W)
        gain, s_al, s_ac, p_zero = (t.take(idx) for t in self._tables(scale))
        if self.pool.size < 4 * n:  # a frame larger than the pool was made for
            self.pool = np.resize(self.pool, 4 * n)
        k = int(rng.integers(0, self.pool.size - 2 * n + 1))
        z = self.pool[k:k + 2 * n]
        u = rng.random(n, dtype=np.float32)
        along, across = gain, s_ac  # fresh arrays from take(): reused in place
        along *= m
        s_al *= z[:n]
        along += s_al
        across *= z[n:]
        keep = u >= p_zero  # zero truth has du = dv = 0: it stays zero by itself
        along *= keep
        across *= keep
        flow = np.empty((2, n), np.float32)
        np.multiply(along, du, out=flow[0])
        flow[0] -= across * dv
        np.multiply(along, dv, out=flow[1])
        flow[1] += across * du
        if self.sky_p > 0.0:
            self._sky(flow.reshape(2, H, W), m.reshape(H, W), u.reshape(H, W), scale)
        fu, fv = flow[0], flow[1]
        out = np.empty((3, n), np.float32)
        mag = out[0]
        np.multiply(fu, fu, out=mag)
        mag += fv * fv
        np.sqrt(mag, out=mag)
        inv = np.maximum(mag, 1e-30)
        np.reciprocal(inv, out=inv)  # where mag is 0 so are fu, fv: the directions are 0
        np.multiply(fu, inv, out=out[1])
        np.multiply(fv, inv, out=out[2])
        return out.reshape(3, H, W)

    def _sky(self, flow: np.ndarray, m: np.ndarray, u: np.ndarray, scale: float) -> None:
        """A zero pixel next to flow takes its non-zero 4-neighbours' mean flow times the
        fitted gain, with the fitted probability (in place on ``flow`` (2, H, W)); ``u``: the
        pixels' uniform draws, unused so far where the truth is zero. Only the few border
        pixels are gathered: whole-frame neighbour sums cost 30 µs."""
        zero = m == 0.0
        if not zero.any():
            return
        H, W = m.shape
        nz = ~zero
        b = np.zeros_like(zero)
        b[1:] |= nz[:-1]
        b[:-1] |= nz[1:]
        b[:, 1:] |= nz[:, :-1]
        b[:, :-1] |= nz[:, 1:]
        b &= zero
        b &= u < 1.0 - (1.0 - self.sky_p) ** scale
        k = np.flatnonzero(b)
        if k.size == 0:
            return
        nb = self._neighbours(H, W)[:, k]  # (4, K); off the image: the pixel itself
        cnt = nz.reshape(-1)[nb].sum(axis=0)
        # its size is the wall's: more error (scale) is more of it, not a larger one
        w = self.sky_gain / np.maximum(cnt, 1)
        f = flow.reshape(2, -1)
        f[:, k] = f[:, nb].sum(axis=1) * w  # zero-truth neighbours' flow is zero


@functools.cache
def _default() -> FlowNoise:
    return FlowNoise.load(DEFAULT_PATH)
