"""Analytic ray casting against the tunnel's primitives.

Every primitive is vertical (wall pieces, baffle faces, elliptic columns with a flat top)
except the floor, so each test is a 2-D intersection in the horizontal plane followed by a
height check. The kernels are compiled with numba: the camera casts one ray per pixel at
thousands of frames per second, which numpy temporaries cannot reach (see docs/design-notes.md).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .model import FLOOR, SKY, Primitives, Tunnel

_EPS = 1e-9


@nb.njit(cache=True)
def cast_rays(ox, oy, oz, dxs, dys, dzs, segments, seg_top, ellipses, ell_top, max_range,
              best, code):
    """Nearest hit of every ray (unit directions dxs, dys, dzs) from one origin.

    Primitive-outer, ray-inner: what depends only on the origin and the primitive is computed
    once per frame, and the inner loops are short and branch-light.
    """
    n = dxs.shape[0]
    for k in range(n):  # floor z = 0 (NED, down positive)
        best[k] = max_range
        code[k] = SKY
        dz = dzs[k]
        if dz > _EPS:
            t = max(-oz / dz, 0.0)
            if t < max_range:
                best[k] = t
                code[k] = FLOOR
    nseg = segments.shape[0]
    for i in range(nseg):
        # ray o + t·d meets segment a + s·e where t·den = w×e and s·den = w×d, den = d×e
        ex = segments[i, 2] - segments[i, 0]
        ey = segments[i, 3] - segments[i, 1]
        wx = segments[i, 0] - ox
        wy = segments[i, 1] - oy
        tn = wx * ey - wy * ex
        top = seg_top[i]
        for k in range(n):
            dx = dxs[k]
            dy = dys[k]
            den = dx * ey - dy * ex
            sn = wx * dy - wy * dx
            if den > 0.0:
                if tn <= 0.0 or sn < 0.0 or sn > den:
                    continue
            elif den < 0.0:
                if tn >= 0.0 or sn > 0.0 or sn < den:
                    continue
            else:
                continue
            t = tn / den
            if t < best[k]:
                z = oz + t * dzs[k]
                if top <= z <= 0.0:
                    best[k] = t
                    code[k] = 1 + i
    for j in range(ellipses.shape[0]):
        iax = 1.0 / ellipses[j, 2]
        iay = 1.0 / ellipses[j, 3]
        X = (ox - ellipses[j, 0]) * iax
        Y = (oy - ellipses[j, 1]) * iay
        C = X * X + Y * Y - 1.0  # > 0: origin outside the footprint
        top = ell_top[j]
        above = oz < top
        c = 1 + nseg + j
        for k in range(n):
            DX = dxs[k] * iax
            DY = dys[k] * iay
            A = DX * DX + DY * DY
            Bh = X * DX + Y * DY
            if C > 0.0 and Bh >= 0.0:
                continue  # outside and heading away
            dz = dzs[k]
            if A < _EPS:  # vertical ray: only the top cap, from above
                if C <= 0.0 and above and dz > 0.0:
                    t = (top - oz) / dz
                    if t < best[k]:
                        best[k] = t
                        code[k] = c
                continue
            disc = Bh * Bh - A * C
            if disc < 0.0:
                continue
            sq = math.sqrt(disc)
            t2 = (-Bh + sq) / A
            if t2 <= 0.0:
                continue
            if C > 0.0:  # side first, else the cap from above
                t = (-Bh - sq) / A
                if t >= best[k]:
                    continue
                z1 = oz + t * dz
                if z1 > 0.0:
                    continue
                if z1 < top:
                    if dz <= 0.0:
                        continue
                    t = (top - oz) / dz
                    if t > t2:
                        continue
            elif above:  # over the footprint: the cap, if reached before leaving it
                if dz <= 0.0:
                    continue
                t = (top - oz) / dz
                if t > t2:
                    continue
            else:  # inside the solid column
                t = 0.0
            if t < best[k]:
                best[k] = t
                code[k] = c


def cast(
    tunnel: Tunnel | Primitives,
    origin: np.ndarray,
    directions: np.ndarray,
    max_range: float = 100.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Cast rays from one origin.

    directions: (N, 3) unit vectors in the tunnel's NED frame. Returns the range along each
    ray (max_range where nothing is hit) and the hit code (:data:`SKY`, :data:`FLOOR`, or
    1 + primitive index, see :func:`tunnels.model.hit_name`).
    """
    prim = tunnel.primitives if isinstance(tunnel, Tunnel) else tunnel
    d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    o = np.asarray(origin, dtype=np.float64).reshape(3)
    ranges = np.empty(len(d))
    hits = np.empty(len(d), dtype=np.int32)
    cast_rays(o[0], o[1], o[2], np.ascontiguousarray(d[:, 0]), np.ascontiguousarray(d[:, 1]),
              np.ascontiguousarray(d[:, 2]), prim.segments, prim.seg_top, prim.ellipses,
              prim.ell_top, float(max_range), ranges, hits)
    return ranges, hits
