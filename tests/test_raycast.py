"""Analytic ray casting: hand-derived cases, then a brute-force ray march on random tunnels."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import corridor
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import tunnels
from tunnels import FLOOR, SKY


def unit(*v: float) -> np.ndarray:
    a = np.array(v, dtype=float)
    return a / np.linalg.norm(a)


def test_side_wall_range_is_d_over_sin_theta() -> None:
    t = corridor(starboard_y=2.0)
    o = np.array([0.0, 0.0, -1.5])
    for theta in np.radians([10, 30, 45, 60, 89]):
        r, h = tunnels.cast(t, o, unit(math.cos(theta), math.sin(theta), 0.0)[None])
        assert math.isclose(r[0], 2.0 / math.sin(theta), rel_tol=1e-12)
        assert tunnels.hit_name(t, int(h[0])) == "starboard wall"


def test_floor_sky_and_wall_top() -> None:
    t = corridor(starboard_y=2.0, height=3.0)
    o = np.array([0.0, 0.0, -1.5])
    r, h = tunnels.cast(t, o, np.array([unit(1, 0, 1), unit(0, 0, -1), unit(0, 1, -0.5),
                                        unit(0, 1, -0.9)]), max_range=50.0)
    assert math.isclose(r[0], 1.5 * math.sqrt(2)) and h[0] == FLOOR  # 45° down
    assert r[1] == 50.0 and h[1] == SKY  # straight up
    assert math.isclose(r[2], 2.0 * math.sqrt(1.25)) and h[2] == 2  # hits wall at z = -2.5
    assert h[3] == SKY  # would meet the wall plane at z = -3.3, above its 3 m top


def test_round_column_front_and_edge() -> None:
    t = corridor(columns=[{"x": 5.0, "y": 0.0, "dx": 1.0, "dy": 1.0}])
    o = np.array([0.0, 0.0, -1.5])
    r, h = tunnels.cast(t, o, unit(1, 0, 0)[None])
    assert math.isclose(r[0], 4.5) and tunnels.hit_name(t, int(h[0])) == "column 0"
    edge = math.asin(0.5 / 5.0)  # tangent azimuth of a 0.5 m radius column 5 m away
    r, h = tunnels.cast(t, o, np.array([unit(math.cos(edge - 1e-4), math.sin(edge - 1e-4), 0),
                                        unit(math.cos(edge + 1e-4), math.sin(edge + 1e-4), 0)]))
    assert tunnels.hit_name(t, int(h[0])) == "column 0"
    assert math.isclose(r[0], 5.0 * math.cos(edge), rel_tol=1e-2)
    assert tunnels.hit_name(t, int(h[1])) == "starboard wall"


def test_elliptic_column_semi_axes() -> None:
    t = corridor(columns=[{"x": 5.0, "y": 0.0, "dx": 1.0, "dy": 3.0}])
    o = np.array([5.0, -1.8, -1.0])
    r, _ = tunnels.cast(t, o, unit(0, 1, 0)[None])  # along y: meets y = -1.5
    assert math.isclose(r[0], 0.3)
    r, _ = tunnels.cast(t, np.array([3.0, 0.0, -1.0]), unit(1, 0, 0)[None])
    assert math.isclose(r[0], 1.5)


def test_column_top_cap_from_above() -> None:
    t = corridor(height=3.0, columns=[{"x": 5.0, "y": 0.0, "dx": 1.0, "dy": 1.0, "height": 1.0}])
    r, h = tunnels.cast(t, np.array([5.0, 0.0, -2.0]), unit(0, 0, 1)[None])
    assert math.isclose(r[0], 1.0) and tunnels.hit_name(t, int(h[0])) == "column 0"
    r, h = tunnels.cast(t, np.array([3.0, 0.0, -2.0]), unit(2, 0, 1.2)[None])
    # reaches x = 4.5 at z = -1.1 (above the 1 m top), meets the cap z = -1 at x ≈ 4.67
    assert tunnels.hit_name(t, int(h[0])) == "column 0"
    assert math.isclose(r[0], 1.0 / unit(2, 0, 1.2)[2])


def test_baffle_faces() -> None:
    t = tunnels.load("baffles")
    # from inside the tunnel, straight towards the y = 28 wall at x = 8: the baffle face first
    o = np.array([8.0, 33.0, -1.5])
    r, h = tunnels.cast(t, o, unit(0, -1, 0)[None])
    # hypotenuse from (4.39, 28) to (8.5, 31.88): y at x = 8
    y_face = 28 + (8 - 4.39) * (31.88 - 28) / (8.5 - 4.39)
    assert math.isclose(r[0], 33.0 - y_face) and tunnels.hit_name(t, int(h[0])) == "baffle 0"


# ---- property test against a brute-force ray march ------------------------------------------

STEP = 2e-3  # march step, m


def march(t: tunnels.Tunnel, o: np.ndarray, d: np.ndarray, max_range: float) -> float:
    """First sample along the ray that is inside a column, across a wall face, or below floor."""
    ts = np.arange(0.0, max_range, STEP)
    p = o[None, :] + ts[:, None] * d[None, :]
    hit = p[:, 2] >= 0.0
    for c in t.columns:
        inside = ((p[:, 0] - c.x) / (0.5 * c.dx)) ** 2 + ((p[:, 1] - c.y) / (0.5 * c.dy)) ** 2
        hit |= (inside <= 1.0) & (p[:, 2] >= -c.height) & (p[:, 2] <= 0)
    for x1, y1, x2, y2 in t.primitives.segments:
        side = (x2 - x1) * (p[:, 1] - y1) - (y2 - y1) * (p[:, 0] - x1)
        s = ((p[:, 0] - x1) * (x2 - x1) + (p[:, 1] - y1) * (y2 - y1)) / ((x2 - x1) ** 2
                                                                          + (y2 - y1) ** 2)
        crossed = np.zeros(len(ts), dtype=bool)
        crossed[1:] = (np.sign(side[1:]) != np.sign(side[:-1])) & (s[1:] >= 0) & (s[1:] <= 1)
        hit |= crossed & (p[:, 2] >= -t.wall_height) & (p[:, 2] <= 0)
    idx = np.flatnonzero(hit)
    return float(ts[idx[0]]) if len(idx) else max_range


@pytest.mark.slow
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31), az=st.floats(-math.pi, math.pi),
       el=st.floats(-1.2, 1.2), frac=st.floats(0.1, 0.9), h=st.floats(0.3, 2.8))
def test_analytic_matches_ray_march(seed: int, az: float, el: float, frac: float,
                                    h: float) -> None:
    rng = np.random.default_rng(seed)
    t = tunnels.generate(rng, length=20.0, n_columns=(1, 4), clearance=0.3)
    x = float(rng.uniform(-4.0, 14.0))
    py, sy = (float(v) for v in t.wall_y(x))
    o = np.array([x, py + frac * (sy - py), -h])
    assume(tunnels.nearest(t, o, floor=False)[0] > 0.01)  # not inside or touching a column
    d = unit(math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), -math.sin(el))
    r, code = tunnels.cast(t, o, d[None], max_range=30.0)
    m = march(t, o, d, 30.0)
    if abs(r[0] - m) > 2 * STEP:
        # The only legitimate disagreement is an ill-conditioned ray (grazing a column, or
        # passing within a step of an edge), where turning it by a few step-lengths of arc
        # flips what it hits. A wrong but stable answer still fails.
        assume(not _ill_conditioned(t, o, d, r[0]))
    assert abs(r[0] - m) <= 2 * STEP, (r[0], m, tunnels.hit_name(t, int(code[0])))


def _ill_conditioned(t: tunnels.Tunnel, o: np.ndarray, d: np.ndarray, r: float) -> bool:
    eps = 4 * STEP / max(r, 1.0)
    a, b = np.linalg.svd(d[None])[2][1:]  # two unit vectors normal to d
    turned = np.array([unit(*(d + s * eps * n)) for n in (a, b) for s in (-1, 1)])
    rs, _ = tunnels.cast(t, o, turned, max_range=30.0)
    return bool(np.any(np.abs(rs - r) > 10 * STEP))
