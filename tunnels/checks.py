"""Geometric checks of a tunnel, in O(n log n): columns apart, spawn regions free, a way through.

Pairwise tests go through a k-d tree of column centres (scipy.spatial.cKDTree), per size
class, so only columns near each other are compared; a hostile file that packs so many near
pairs that even that would be slow is refused with a limit, not ground through.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from .model import SpawnRegion

#: Horizontal radius of the vehicle the tunnels are built for, m: the quad450's rotor envelope
#: (0.339 m, docs/airframe.md; ``Quadrotor.radius``, what ``bee_sitl.scene`` measures collisions
#: against), rounded up. The loader's documented assumption: a gap must be wider than twice it.
VEHICLE_RADIUS = 0.34
#: Most near column pairs compared exactly before the file is refused as too densely packed.
MAX_NEAR_PAIRS = 5_000_000
#: Grid for the passage check: finest cell, coarsest cell, most cells.
PASSAGE_RESOLUTION = 0.05
PASSAGE_COARSEST = 0.1
MAX_PASSAGE_CELLS = 4_000_000

_SAMPLES = 720  # boundary points per ellipse for an overlap test (as the loader always did)


def columns_outside_walls(cols: np.ndarray, port: np.ndarray, stbd: np.ndarray) -> int | None:
    """Index of the first column (rows x, y, dx, dy) whose centre is not between the walls."""
    x, y = cols[:, 0], cols[:, 1]
    py = np.interp(x, port[:, 0], port[:, 1])
    sy = np.interp(x, stbd[:, 0], stbd[:, 1])
    bad = (x < port[0, 0]) | (x > port[-1, 0]) | (y <= py) | (y >= sy)
    return int(np.argmax(bad)) if bad.any() else None


def _overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise footprint intersection for rows (x, y, ax, ay) of a and b (semi-axes)."""
    th = np.linspace(0.0, 2 * np.pi, _SAMPLES, endpoint=False)
    cos, sin = np.cos(th)[None, :], np.sin(th)[None, :]
    hit = np.zeros(len(a), dtype=bool)
    for p, q in ((a, b), (b, a)):
        x = p[:, :1] + p[:, 2:3] * cos
        y = p[:, 1:2] + p[:, 3:4] * sin
        r = ((x - q[:, :1]) / q[:, 2:3]) ** 2 + ((y - q[:, 1:2]) / q[:, 3:4]) ** 2
        hit |= np.any(r <= 1.0, axis=1)
    # one inside the other without boundary contact
    return hit | (((a[:, 0] - b[:, 0]) / b[:, 2]) ** 2 + ((a[:, 1] - b[:, 1]) / b[:, 3]) ** 2 < 1.0)


def first_overlap(cols: np.ndarray) -> tuple[int, int] | None:
    """(later, earlier) indices of an overlapping column pair, or None; near pairs only.

    Columns are split into size classes (powers of two of the larger semi-axis) so one huge
    column does not make every pair "near"; within and across classes a k-d tree in the max
    norm finds the pairs whose bounding boxes can meet. Raises OverflowError past MAX_NEAR_PAIRS.
    """
    n = len(cols)
    if n < 2:
        return None
    ell = np.column_stack([cols[:, 0], cols[:, 1], 0.5 * cols[:, 2], 0.5 * cols[:, 3]])
    size = ell[:, 2:].max(axis=1)
    klass = np.floor(np.log2(size)).astype(np.int64)
    groups = [np.flatnonzero(klass == k) for k in np.unique(klass)]
    trees = [cKDTree(ell[g, :2]) for g in groups]
    reach = [float(size[g].max()) for g in groups]
    found: list[tuple[int, int]] = []
    budget = MAX_NEAR_PAIRS
    for bi, (gb, tree) in enumerate(zip(groups, trees, strict=True)):
        for ai in range(bi + 1):
            ga = groups[ai]
            for start in range(0, len(ga), 4096):
                ia = ga[start:start + 4096]
                near = tree.query_ball_point(ell[ia, :2], reach[ai] + reach[bi], p=np.inf)
                counts = np.fromiter((len(v) for v in near), np.int64, len(near))
                budget -= int(counts.sum())
                if budget < 0:
                    raise OverflowError
                if not counts.sum():
                    continue
                i = np.repeat(ia, counts)
                j = gb[np.concatenate([np.asarray(v, np.int64) for v in near if v])]
                keep = (i > j) if ai == bi else (i != j)
                i, j = i[keep], j[keep]
                d = np.abs(ell[i, :2] - ell[j, :2])
                box = (d[:, 0] < ell[i, 2] + ell[j, 2]) & (d[:, 1] < ell[i, 3] + ell[j, 3])
                i, j = i[box], j[box]
                for s in range(0, len(i), 2048):
                    ci, cj = i[s:s + 2048], j[s:s + 2048]
                    hit = _overlap(ell[ci], ell[cj])
                    if hit.any():
                        k = int(np.argmax(hit))
                        found.append((max(ci[k], cj[k]), min(ci[k], cj[k])))
                        break
    return min(found) if found else None


def spawn_hits_column(r: SpawnRegion, cols: np.ndarray) -> int | None:
    """Index of the first column whose footprint meets the rectangle (exact, vectorised)."""
    if not len(cols):
        return None
    ax, ay = 0.5 * cols[:, 2], 0.5 * cols[:, 3]
    nx = (np.clip(cols[:, 0], *r.x) - cols[:, 0]) / ax
    ny = (np.clip(cols[:, 1], *r.y) - cols[:, 1]) / ay
    hit = nx * nx + ny * ny <= 1.0
    return int(np.argmax(hit)) if hit.any() else None


def point_in_polygon(x: np.ndarray, y: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd rule, vectorised over the points."""
    inside = np.zeros(np.shape(x), dtype=bool)
    n = len(poly)
    for i in range(n):
        (x1, y1), (x2, y2) = poly[i], poly[(i + 1) % n]
        crosses = (y1 > y) != (y2 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
        inside ^= crosses & (x < xc)
    return inside


def spawn_problem(r: SpawnRegion, port: np.ndarray, stbd: np.ndarray, cols: np.ndarray,
                  baffles: list[np.ndarray]) -> str | None:
    """Why a spawn region is not free space (walls, columns, baffles), or None."""
    gx, gy = np.meshgrid(np.linspace(*r.x, 41), np.linspace(*r.y, 41))
    py = np.interp(gx, port[:, 0], port[:, 1])
    sy = np.interp(gx, stbd[:, 0], stbd[:, 1])
    if np.any(gy <= py) or np.any(gy >= sy) or r.x[0] < port[0, 0] or r.x[1] > port[-1, 0]:
        return f"region x {r.x}, y {r.y} reaches outside the walls"
    k = spawn_hits_column(r, cols)
    if k is not None:
        return f"region x {r.x}, y {r.y} lies inside columns[{k}]"
    for k, poly in enumerate(baffles):
        corners_in = np.any(point_in_polygon(gx, gy, poly))
        verts_in = np.any((poly[:, 0] >= r.x[0]) & (poly[:, 0] <= r.x[1])
                          & (poly[:, 1] >= r.y[0]) & (poly[:, 1] <= r.y[1]))
        if corners_in or verts_in:
            return f"region x {r.x}, y {r.y} lies inside baffles[{k}]"
    return None


def _winding_raster(baffles: list[np.ndarray], x0: float, y0: float, res: float,
                    nx: int, ny: int) -> np.ndarray:
    """(ny, nx) True inside any baffle, by signed crossings per row: O(edges x rows + cells)."""
    diff = np.zeros((ny, nx + 1), dtype=np.int32)
    for poly in baffles:
        area = np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
        p = poly if area >= 0 else poly[::-1]
        for (x1, y1), (x2, y2) in zip(p, np.roll(p, -1, axis=0), strict=True):
            if y1 == y2:
                continue
            lo = int(np.ceil((min(y1, y2) - y0) / res - 0.5))
            hi = int(np.ceil((max(y1, y2) - y0) / res - 0.5))  # rows lo .. hi-1
            rows = np.arange(max(lo, 0), min(hi, ny))
            if not len(rows):
                continue
            yc = y0 + (rows + 0.5) * res
            xc = x1 + (yc - y1) * (x2 - x1) / (y2 - y1)
            col = np.clip(np.ceil((xc - x0) / res - 0.5), 0, nx).astype(np.int64)
            diff[rows, col] += 1 if y2 > y1 else -1
    return np.cumsum(diff[:, :nx], axis=1) != 0


def passage_problem(port: np.ndarray, stbd: np.ndarray, baffles: list[np.ndarray],
                    spawn: dict[str, SpawnRegion], goal_x: float) -> str | None:
    """Why no vehicle of VEHICLE_RADIUS gets from a spawn region past the goal, or None.

    The rule: at flight height, with walls and baffles grown by VEHICLE_RADIUS, some free cell
    of each spawn region must connect to the free space beyond goal_x (a grid of at most
    PASSAGE_COARSEST m, distances by a Euclidean distance transform). Columns are not part of
    it: they are only kept apart (``generator.passable`` checks them for generated tunnels).
    """
    lo_x = max(min(r.x[0] for r in spawn.values()) - 1.0, float(port[0, 0]))
    hi_x = min(goal_x + 1.0, float(port[-1, 0]))
    y0 = float(min(port[:, 1].min(), stbd[:, 1].min())) - PASSAGE_RESOLUTION
    y1 = float(max(port[:, 1].max(), stbd[:, 1].max())) + PASSAGE_RESOLUTION
    area = (hi_x - lo_x) * (y1 - y0)
    res = max(PASSAGE_RESOLUTION, float(np.sqrt(area / MAX_PASSAGE_CELLS)))
    if res > PASSAGE_COARSEST:
        return (f"the {area:.3g} m² between spawn and goal is too large to check for a way past "
                f"the baffles (limit {MAX_PASSAGE_CELLS * PASSAGE_COARSEST ** 2:.3g} m²)")
    nx, ny = int(np.ceil((hi_x - lo_x) / res)), int(np.ceil((y1 - y0) / res))
    xs = lo_x + (np.arange(nx) + 0.5) * res
    ys = y0 + (np.arange(ny) + 0.5) * res
    py = np.interp(xs, port[:, 0], port[:, 1])
    sy = np.interp(xs, stbd[:, 0], stbd[:, 1])
    free = (ys[:, None] > py[None, :]) & (ys[:, None] < sy[None, :])
    free &= ~_winding_raster(baffles, lo_x, y0, res, nx, ny)
    free &= ndimage.distance_transform_edt(free, sampling=res) > VEHICLE_RADIUS
    labels, _ = ndimage.label(free)
    past_goal = set(np.unique(labels[:, xs > goal_x])) - {0}
    for which, r in spawn.items():
        if r.x[0] > goal_x:
            continue
        i0, i1 = (int(np.clip((v - lo_x) / res, 0, nx - 1)) for v in r.x)  # cells it touches
        j0, j1 = (int(np.clip((v - y0) / res, 0, ny - 1)) for v in r.y)
        cells = labels[j0:j1 + 1, i0:i1 + 1]
        if not set(np.unique(cells)) & past_goal:
            return (f"no gap wider than the vehicle's {2 * VEHICLE_RADIUS:g} m from spawn.{which} "
                    f"past goal_x = {goal_x:g}")
    return None
