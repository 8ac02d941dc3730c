"""Collision test: the vehicle as a sphere against the tunnel's primitives.

Distances are exact (point to vertical rectangle, point to elliptic cylinder), so the same
function also gives the clearance a run reports.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .model import FLOOR, SKY, Tunnel


@nb.njit(cache=True)
def _ellipse_distance(px, py, a, b):
    """Distance from (px, py) to the filled axis-aligned ellipse centred at the origin."""
    y0 = abs(px)
    y1 = abs(py)
    if (y0 / a) ** 2 + (y1 / b) ** 2 <= 1.0:
        return 0.0
    # Closest boundary point x = a² y0 / (t + a²), y = b² y1 / (t + b²) where
    # F(t) = (a y0 / (t + a²))² + (b y1 / (t + b²))² - 1 = 0, t in [0, hi]; F decreases.
    lo = 0.0
    hi = math.sqrt(a * a * y0 * y0 + b * b * y1 * y1)
    for _ in range(80):
        t = 0.5 * (lo + hi)
        f = (a * y0 / (t + a * a)) ** 2 + (b * y1 / (t + b * b)) ** 2 - 1.0
        if f > 0.0:
            lo = t
        else:
            hi = t
    t = 0.5 * (lo + hi)
    x = a * a * y0 / (t + a * a)
    y = b * b * y1 / (t + b * b)
    return math.hypot(y0 - x, y1 - y)


@nb.njit(cache=True)
def _vertical_gap(z, top):
    """How far z lies outside the span [top, 0] (NED, top negative)."""
    if z < top:
        return top - z
    if z > 0.0:
        return z
    return 0.0


@nb.njit(cache=True)
def _nearest(px, py, pz, segments, seg_top, ellipses, ell_top, with_floor):
    best = math.inf
    code = SKY
    if with_floor:
        best = max(-pz, 0.0)
        code = FLOOR
    for i in range(segments.shape[0]):
        x1 = segments[i, 0]
        y1 = segments[i, 1]
        ex = segments[i, 2] - x1
        ey = segments[i, 3] - y1
        s = ((px - x1) * ex + (py - y1) * ey) / (ex * ex + ey * ey)
        s = min(max(s, 0.0), 1.0)
        h = math.hypot(px - (x1 + s * ex), py - (y1 + s * ey))
        d = math.hypot(h, _vertical_gap(pz, seg_top[i]))
        if d < best:
            best = d
            code = 1 + i
    nseg = segments.shape[0]
    for j in range(ellipses.shape[0]):
        h = _ellipse_distance(px - ellipses[j, 0], py - ellipses[j, 1],
                              ellipses[j, 2], ellipses[j, 3])
        d = math.hypot(h, _vertical_gap(pz, ell_top[j]))
        if d < best:
            best = d
            code = 1 + nseg + j
    return best, code


def nearest(tunnel: Tunnel, position: np.ndarray, floor: bool = True) -> tuple[float, int]:
    """Distance from a point to the nearest primitive and that primitive's hit code."""
    p = tunnel.primitives
    d, code = _nearest(float(position[0]), float(position[1]), float(position[2]),
                       p.segments, p.seg_top, p.ellipses, p.ell_top, floor)
    return float(d), int(code)


def collides(
    tunnel: Tunnel, position: np.ndarray, radius: float, floor: bool = True
) -> int | None:
    """Hit code of what a sphere of this radius at position touches, or None if free.

    floor=False ignores the floor, for take-off and landing where touching it is the point.
    """
    d, code = nearest(tunnel, position, floor)
    return code if d < radius else None


@nb.njit(cache=True)
def _grid(xs, ys, z, segments, seg_top, ellipses, ell_top, out):
    for i in range(xs.shape[0]):
        for j in range(ys.shape[0]):
            out[i, j], _ = _nearest(xs[i], ys[j], z, segments, seg_top, ellipses, ell_top, False)


def clearance_map(tunnel: Tunnel, xs: np.ndarray, ys: np.ndarray, z: float) -> np.ndarray:
    """Distance to the nearest wall, baffle or column on the grid xs × ys at height z."""
    p = tunnel.primitives
    out = np.empty((len(xs), len(ys)))
    _grid(np.asarray(xs, np.float64), np.asarray(ys, np.float64), float(z),
          p.segments, p.seg_top, p.ellipses, p.ell_top, out)
    return out
