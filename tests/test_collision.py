"""Sphere collision and clearance against hand-placed primitives."""

from __future__ import annotations

import math

import numpy as np
from conftest import corridor

import tunnels


def test_distance_to_wall_column_and_floor() -> None:
    t = corridor(starboard_y=2.0, height=3.0,
                 columns=[{"x": 5.0, "y": 0.0, "dx": 1.0, "dy": 1.0}])
    d, code = tunnels.nearest(t, np.array([0.0, 1.4, -1.5]), floor=False)
    assert math.isclose(d, 0.6) and tunnels.hit_name(t, code) == "starboard wall"
    d, code = tunnels.nearest(t, np.array([7.0, 0.0, -1.5]), floor=False)
    assert math.isclose(d, 1.5) and tunnels.hit_name(t, code) == "column 0"
    d, code = tunnels.nearest(t, np.array([7.0, 0.0, -0.2]), floor=True)
    assert math.isclose(d, 0.2) and code == tunnels.FLOOR
    # above the wall top: distance is to the top edge, sqrt(0.6² + 0.8²) = 1
    assert math.isclose(tunnels.nearest(t, np.array([0.0, 1.4, -3.8]), False)[0], 1.0)


def test_elliptic_column_distance() -> None:
    t = corridor(columns=[{"x": 5.0, "y": 0.0, "dx": 1.0, "dy": 3.0}])
    assert math.isclose(tunnels.nearest(t, np.array([5.0, -2.5, -1.0]), False)[0], 1.0)
    assert math.isclose(tunnels.nearest(t, np.array([3.5, 0.0, -1.0]), False)[0], 1.0)
    assert tunnels.nearest(t, np.array([5.0, 1.0, -1.0]), False)[0] == 0.0  # inside


def test_ellipse_distance_against_dense_boundary_samples(rng: np.random.Generator) -> None:
    t = corridor(port_y=-50.0, starboard_y=50.0,
                 columns=[{"x": 5.0, "y": 0.0, "dx": 1.2, "dy": 3.0}])
    th = np.linspace(0, 2 * np.pi, 200_000)
    bx, by = 5.0 + 0.6 * np.cos(th), 1.5 * np.sin(th)
    for _ in range(20):
        p = np.array([rng.uniform(2, 8), rng.uniform(-4, 4), -1.0])
        if ((p[0] - 5) / 0.6) ** 2 + (p[1] / 1.5) ** 2 <= 1:
            continue
        brute = np.min(np.hypot(bx - p[0], by - p[1]))
        assert abs(tunnels.nearest(t, p, False)[0] - brute) < 1e-4


def test_collides_by_radius_and_floor_flag() -> None:
    t = corridor(starboard_y=2.0)
    p = np.array([0.0, 1.75, -1.5])
    assert tunnels.collides(t, p, 0.3) == 2
    assert tunnels.collides(t, p, 0.2) is None
    low = np.array([0.0, 0.0, -0.1])
    assert tunnels.collides(t, low, 0.2) == tunnels.FLOOR
    assert tunnels.collides(t, low, 0.2, floor=False) is None


def test_out_of_bounds_and_goal() -> None:
    t = tunnels.load("basic")
    assert t.out_of_bounds(np.array([-7.0, 0, -1.5]))
    assert not t.out_of_bounds(np.array([-6.9, 0, -1.5]))
    assert t.out_of_bounds(np.array([27.0, 0, -1.5]))
    assert t.reached_goal(np.array([20.01, 0, -1.5])) and not t.reached_goal(np.array([20, 0, 0]))
