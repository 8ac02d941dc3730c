"""Procedural textures for the tunnel's surfaces, and the shading of a ray-cast hit.

The texture (``tunnels.Texture``) is a periodic multi-octave value noise, built once per
texture as a mip-map pyramid of N×N texels; every hit looks it up in its surface's own
coordinates (so a picture moves with the world exactly as the geometry does), at the pyramid
level whose texels match the pixel's footprint on the surface (trilinear filtering: the
picture does not alias however far or oblique the wall). Each surface reads the pyramid at its
own seeded offset, so neighbouring walls and columns do not repeat each other.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numba as nb
import numpy as np

from tunnels import FLOOR, SKY, Texture

TEXELS = 1024  # a side of the finest level; 2 texels to the finest noise feature
AMBIENT = 0.35  # share of the light every surface gets whatever its orientation
LIGHT = np.array([0.35, -0.45, -0.82]) / np.linalg.norm([0.35, -0.45, -0.82])  # NED, from above


class TextureMap:
    """One texture's mip pyramid, flattened for the compiled shader."""

    def __init__(self, texture: Texture) -> None:
        self.texture = texture
        finest = texture.scale / 2.0 ** (texture.octaves - 1)
        self.texel = finest / 2.0  # m
        self.period = TEXELS * self.texel
        rng = np.random.default_rng([texture.seed, 0x7E7])
        noise = np.zeros((TEXELS, TEXELS))
        for o in range(texture.octaves):
            cells = max(1, TEXELS // (2 << (texture.octaves - 1 - o)))
            lattice = rng.uniform(-1.0, 1.0, (cells, cells))
            noise += texture.persistence ** o * _value_noise(lattice, TEXELS)
        noise = (noise - noise.mean()) / max(noise.std(), 1e-12)
        level = np.clip(texture.albedo + 0.5 * texture.contrast * noise, 0.02, 1.0)
        levels = [level.astype(np.float32)]
        while levels[-1].shape[0] > 1:
            a = levels[-1]
            levels.append(0.25 * (a[0::2, 0::2] + a[1::2, 0::2] + a[0::2, 1::2] + a[1::2, 1::2]))
        self.flat = np.concatenate([a.ravel() for a in levels]).astype(np.float32)
        sizes = np.array([a.shape[0] for a in levels], dtype=np.int64)
        self.sizes = sizes
        self.halves = 0.5 ** np.arange(len(sizes))  # a texel's scale at each level
        self.starts = np.concatenate([[0], np.cumsum(sizes * sizes)[:-1]]).astype(np.int64)
        # every surface its own offset in the period: a low-discrepancy sequence over the hit
        # codes (any number of them), started at a seeded phase
        self.phase = np.random.default_rng([texture.seed, 0x0FF]).uniform(0.0, 1.0, 2)


@lru_cache(maxsize=16)
def texture_map(texture: Texture) -> TextureMap:
    """The pyramid of a texture, built once a process (about 30 ms)."""
    return TextureMap(texture)


def _value_noise(lattice: np.ndarray, n: int) -> np.ndarray:
    """A periodic lattice of values, interpolated smoothly (smoothstep) onto n×n texels."""
    cells = lattice.shape[0]
    c = (np.arange(n) + 0.5) * cells / n
    i0 = np.floor(c).astype(int) % cells
    i1 = (i0 + 1) % cells
    t = c - np.floor(c)
    t = t * t * (3.0 - 2.0 * t)
    rows = lattice[i0] * (1.0 - t)[:, None] + lattice[i1] * t[:, None]
    return rows[:, i0] * (1.0 - t)[None, :] + rows[:, i1] * t[None, :]


@nb.njit(cache=True, error_model="numpy")
def _sample(flat, start, m, x, y):
    """Bilinear, periodic lookup at texel coordinates (x, y) of one level of size m (a power
    of two, so ``& (m - 1)`` wraps negative indices too)."""
    x -= 0.5
    y -= 0.5
    fx = math.floor(x)
    fy = math.floor(y)
    tx = x - fx
    ty = y - fy
    mask = m - 1
    x0 = int(fx) & mask
    y0 = int(fy) & mask
    x1 = (x0 + 1) & mask
    y1 = (y0 + 1) & mask
    a = flat[start + y0 * m + x0] * (1.0 - tx) + flat[start + y0 * m + x1] * tx
    b = flat[start + y1 * m + x0] * (1.0 - tx) + flat[start + y1 * m + x1] * tx
    return a * (1.0 - ty) + b * ty


@nb.njit(cache=True, error_model="numpy")
def shade(ox, oy, oz, dxs, dys, dzs, rng, hit, segments, ellipses, ell_top, flat, starts,
          sizes, halves, texel, period, phase, pixel_angle, light, sky, out, st, level):
    """Radiance of every ray's hit: albedo from the texture × (ambient + diffuse); sky flat.

    Two passes over the rays: the geometry first (surface coordinates, mip level, light, into
    ``out`` and the scratch ``st`` (2, n) and ``level`` (2, n)), then the texture lookups. Each
    pass's iterations are short and independent, so the processor overlaps them; one loop
    doing both waits on a long chain of dependent steps a pixel (slower, the same result).
    """
    nlev = sizes.shape[0]
    nseg = segments.shape[0]
    inv_texel = 1.0 / texel
    along = np.empty((nseg, 2))  # each wall's unit direction, once a picture
    for i in range(nseg):
        ex = segments[i, 2] - segments[i, 0]
        ey = segments[i, 3] - segments[i, 1]
        il = 1.0 / math.sqrt(ex * ex + ey * ey)
        along[i, 0] = ex * il
        along[i, 1] = ey * il
    for k in range(dxs.shape[0]):
        code = hit[k]
        if code == SKY:
            level[0, k] = -1.0
            continue
        r = rng[k]
        px = ox + r * dxs[k]
        py = oy + r * dys[k]
        pz = oz + r * dzs[k]
        if code == FLOOR:
            s, t, nx, ny, nz = px, py, 0.0, 0.0, -1.0
        elif code - 1 < nseg:
            i = code - 1
            ex = along[i, 0]
            ey = along[i, 1]
            s = (px - segments[i, 0]) * ex + (py - segments[i, 1]) * ey
            t = -pz
            nx, ny, nz = -ey, ex, 0.0
        else:
            j = code - 1 - nseg
            if pz <= ell_top[j] + 1e-7:  # the flat top
                s, t, nx, ny, nz = px, py, 0.0, 0.0, -1.0
            else:
                ax = ellipses[j, 2]
                ay = ellipses[j, 3]
                X = (px - ellipses[j, 0]) / ax
                Y = (py - ellipses[j, 1]) / ay
                s = math.atan2(Y, X) * 0.5 * (ax + ay)
                t = -pz
                nx = X / ax
                ny = Y / ay
                inn = 1.0 / math.sqrt(nx * nx + ny * ny)
                nx *= inn
                ny *= inn
                nz = 0.0
        q = code + 2.0
        a = phase[0] + q * 0.7548776662466927
        b = phase[1] + q * 0.5698402909980532
        s += period * (a - math.floor(a))
        t += period * (b - math.floor(b))
        cos_i = abs(dxs[k] * nx + dys[k] * ny + dzs[k] * nz)
        # the mip level: log2 of texels a pixel covers, piecewise linear between powers of
        # two (frexp: exact at them, continuous, no libm call). A pixel seen obliquely covers
        # r·α by r·α/cos i; the side of the same area, r·α/√cos i, blurs a wall seen at a
        # grazing angle (every near side wall) far less than the long side would.
        m, e = math.frexp(max(r * pixel_angle * inv_texel / math.sqrt(max(cos_i, 0.04)), 1.0))
        lam = e - 2.0 + 2.0 * m
        if lam > nlev - 1:
            lam = nlev - 1.0
        l0 = int(lam)
        sc = inv_texel * halves[l0]
        st[0, k] = s * sc
        st[1, k] = t * sc
        level[0, k] = l0
        level[1, k] = lam - l0
        out[k] = AMBIENT + (1.0 - AMBIENT) * abs(nx * light[0] + ny * light[1] + nz * light[2])
    top = nlev - 1
    for k in range(dxs.shape[0]):
        if level[0, k] < 0.0:
            out[k] = sky
            continue
        l0 = int(level[0, k])
        x = st[0, k]
        y = st[1, k]
        a = _sample(flat, starts[l0], sizes[l0], x, y)
        # the next level's texels are twice the size: halving the coordinates is exact
        b = _sample(flat, starts[l0 + 1], sizes[l0 + 1], 0.5 * x, 0.5 * y) if l0 < top else a
        w = level[1, k]
        out[k] = (a * (1.0 - w) + b * w) * out[k]
