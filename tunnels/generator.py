"""Seeded procedural tunnels, guaranteed passable, for training and testing on tunnels never seen.

Passable means: a sphere of radius ``clearance`` at flight height can move from the spawn
region to beyond the goal line, checked by a flood fill over a 5 cm grid of exact clearances.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage

from .collision import clearance_map
from .loader import from_dict
from .model import Texture, Tunnel, TunnelError


def _draw(rng: np.random.Generator, value: float | tuple[float, float]) -> float:
    return float(rng.uniform(*value)) if isinstance(value, tuple) else float(value)


def generate(
    rng: np.random.Generator,
    *,
    width: float | tuple[float, float] = (3.0, 7.0),
    length: float = 30.0,
    n_columns: int | tuple[int, int] = (2, 4),
    diameter: tuple[float, float] = (0.5, 1.6),
    elliptic: bool = True,
    ellipticity: float = 1.5,
    n_baffles: int | tuple[int, int] = 0,
    baffle_depth: tuple[float, float] = (0.25, 0.45),
    baffle_base: tuple[float, float] = (2.0, 4.5),
    placement: tuple[float, float] = (0.0, 1.0),
    clearance: float = 0.45,
    check_resolution: float = 0.05,
    wall_height: float = 3.0,
    flight_height: float = 1.5,
    name: str = "generated",
    max_tries: int = 200,
) -> Tunnel:
    """A random straight tunnel with columns and baffles, laid out like the paper's.

    Walls from x = -5, the goal line 5 m before they end, centred on y = 0. Columns have
    both axes drawn from ``diameter`` (``elliptic``; else round), their ratio at most
    ``ellipticity``. Their x is drawn in the ``placement`` fraction of
    [0, goal). Baffles are triangles on a random wall, ``baffle_depth`` of the width deep,
    ``baffle_base`` m wide at the wall, as the paper's tunnel 6. The passage is checked on a
    grid of ``check_resolution`` m (a coarser one is faster and, with the 0.45 m clearance,
    still leaves more than the vehicle's 0.34 m radius at its half-diagonal).
    """
    x0, x1 = -5.0, -5.0 + length
    goal = x1 - 5.0
    for _ in range(max_tries):
        w = _draw(rng, width)
        half = 0.5 * w
        n = _count(rng, n_columns)
        spawn_half = max(min(1.0, half - clearance - 0.1), 0.05)
        data: dict[str, Any] = {
            "name": name,
            "description": "procedurally generated",
            "geometry": {"wall_height": wall_height, "flight_height": flight_height,
                         "goal_x": goal, "bounds_x": [x0 - 2.0, x1 + 2.0]},
            "walls": {"port": [[x0, -half], [x1, -half]],
                      "starboard": [[x0, half], [x1, half]]},
            "columns": [],
            "spawn": {"train": {"x": [-5.0, -1.0], "y": [-spawn_half, spawn_half]},
                      "test": {"x": [-4.0, -3.0], "y": [-0.5 * spawn_half, 0.5 * spawn_half]}},
        }
        xa, xb = placement[0] * goal, placement[1] * goal
        for _ in range(n):
            dx = _draw(rng, diameter)
            dy = dx
            if elliptic:  # the other axis from the same range, at most `ellipticity` times off
                dy = min(max(_draw(rng, diameter), dx / ellipticity), dx * ellipticity)
            data["columns"].append({
                "x": float(rng.uniform(xa, xb)),
                "y": float(rng.uniform(-half + 0.1, half - 0.1)),
                "dx": round(dx, 3), "dy": round(dy, 3),
            })
        baffles = []
        for _ in range(_count(rng, n_baffles)):
            base = _draw(rng, baffle_base)
            xc = float(rng.uniform(max(xa, 1.0 + 0.5 * base), max(xb, 1.0 + 0.5 * base)))
            side = half if rng.random() < 0.5 else -half
            tip = side - np.sign(side) * _draw(rng, baffle_depth) * w
            baffles.append({"vertices": [[xc - 0.5 * base, side], [xc, tip],
                                         [xc + 0.5 * base, side]]})
        if baffles:
            data["baffles"] = baffles
        try:
            tunnel = from_dict(data, source=f"generated tunnel {name!r}")
        except TunnelError:
            continue  # overlapping columns or a column in the spawn region: draw again
        if passable(tunnel, clearance, check_resolution):
            return tunnel
    raise TunnelError(
        f"generator: no passable tunnel in {max_tries} tries with width {width}, "
        f"{n_columns} columns and {n_baffles} baffles; widen the tunnel, use fewer or "
        "smaller obstacles"
    )


def _count(rng: np.random.Generator, value: int | tuple[int, int]) -> int:
    return int(rng.integers(value[0], value[1] + 1)) if isinstance(value, tuple) else int(value)


def passable(tunnel: Tunnel, clearance: float, resolution: float = 0.05) -> bool:
    """Can a sphere of radius clearance get from the training spawn region past the goal?"""
    xa, xb = tunnel.x_range
    ys = np.concatenate([tunnel.port[:, 1], tunnel.starboard[:, 1]])
    gx = np.arange(xa, xb + resolution, resolution)
    gy = np.arange(ys.min(), ys.max() + resolution, resolution)
    py, sy = tunnel.wall_y(gx)
    inside = (gy[None, :] > py[:, None]) & (gy[None, :] < sy[:, None])
    free = inside & (clearance_map(tunnel, gx, gy, -tunnel.flight_height) > clearance)
    labels, _ = ndimage.label(free)
    sp = tunnel.spawn["train"]
    in_spawn = (gx[:, None] >= sp.x[0]) & (gx[:, None] <= sp.x[1]) \
        & (gy[None, :] >= sp.y[0]) & (gy[None, :] <= sp.y[1])
    start = set(np.unique(labels[in_spawn & free]))
    past_goal = (gx[:, None] > tunnel.goal_x) & free
    return bool(start & set(np.unique(labels[past_goal])))


def dumps(tunnel: Tunnel) -> str:
    """TOML text of a tunnel, so a generated one can be saved and loaded like the paper's."""

    def n(x: float) -> str:  # shortest text that reads back to the same float
        return repr(float(x))

    def pts(a: np.ndarray) -> str:
        return "[" + ", ".join(f"[{n(x)}, {n(y)}]" for x, y in a) + "]"

    g = f"""name = "{tunnel.name}"
description = "{tunnel.description}"
"""
    if tunnel.index is not None:
        g += f"index = {tunnel.index}\n"
    g += f"""
[geometry]
wall_height = {n(tunnel.wall_height)}
flight_height = {n(tunnel.flight_height)}
goal_x = {n(tunnel.goal_x)}
bounds_x = [{n(tunnel.bounds_x[0])}, {n(tunnel.bounds_x[1])}]

[walls]
port = {pts(tunnel.port)}
starboard = {pts(tunnel.starboard)}
"""
    for c in tunnel.columns:
        g += f"\n[[columns]]\nx = {n(c.x)}\ny = {n(c.y)}\ndx = {n(c.dx)}\ndy = {n(c.dy)}\n"
        if c.height != tunnel.wall_height:
            g += f"height = {n(c.height)}\n"
    for b in tunnel.baffles:
        g += f"\n[[baffles]]\nvertices = {pts(b)}\n"
    for which, r in tunnel.spawn.items():
        g += f"\n[spawn.{which}]\nx = [{n(r.x[0])}, {n(r.x[1])}]\ny = [{n(r.y[0])}, {n(r.y[1])}]\n"
    changed = {k: v for k, v in asdict(tunnel.texture).items()
               if v != getattr(Texture(), k)}  # only what differs from the defaults
    if changed:
        g += "\n[texture]\n" + "".join(
            f"{k} = {v if isinstance(v, int) else n(v)}\n" for k, v in changed.items())
    return g


def save(tunnel: Tunnel, path: str | Path) -> Path:
    path = Path(path)
    path.write_text(dumps(tunnel))
    return path
