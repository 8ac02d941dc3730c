"""The tunnel world as plain data: walls, columns, baffles, floor, goal and spawn regions.

Everything is in metres in the tunnel's NED frame (x along the tunnel, y starboard, z down,
floor at z = 0). The ray caster and the collision test only see the flat primitive arrays of
:class:`Primitives`, so the dataclasses can stay readable while the hot loops stay compiled.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# Hit codes shared by the ray caster, the collision test and anyone naming what a ray hit.
SKY = -1
FLOOR = 0


class TunnelError(ValueError):
    """A tunnel file or tunnel description is wrong; the message names file, field and fix."""


@dataclass(frozen=True)
class Column:
    """A vertical elliptic column standing on the floor; dx, dy are its diameters."""

    x: float
    y: float
    dx: float
    dy: float
    height: float


@dataclass(frozen=True)
class SpawnRegion:
    """Axis-aligned rectangle where episodes start; x and y drawn uniformly."""

    x: tuple[float, float]
    y: tuple[float, float]

    def sample(self, rng: np.random.Generator) -> tuple[float, float]:
        return float(rng.uniform(*self.x)), float(rng.uniform(*self.y))


@dataclass(frozen=True)
class Texture:
    """How the tunnel's surfaces look to a camera that takes pictures (``[texture]``).

    A seeded, periodic multi-octave value noise painted in each surface's own coordinates
    (along and up a wall, around and up a column, x and y on the floor), so a picture moves
    with the world exactly as the geometry does. ``scale`` is the largest feature (m); each
    of ``octaves`` halves it, at ``persistence`` × the amplitude of the one before (near 1:
    rough at every scale, so a wall close to the camera still has contrast from pixel to
    pixel); ``contrast`` is the albedo's spread around ``albedo`` (0: blank surfaces, no flow
    to see). The sky is never textured.
    """

    seed: int = 0
    contrast: float = 0.5
    scale: float = 0.4
    octaves: int = 6
    persistence: float = 0.75
    albedo: float = 0.5


@dataclass(frozen=True)
class Primitives:
    """Flat arrays the compiled kernels read.

    segments: (S, 4) x1, y1, x2, y2 of vertical wall pieces; seg_top: (S,) z of their tops
    (negative, NED). ellipses: (E, 4) cx, cy, semi-axis x, semi-axis y; ell_top: (E,).
    Hit code 1 + i is segment i, 1 + S + j is ellipse j (see :data:`SKY`, :data:`FLOOR`).
    """

    segments: np.ndarray
    seg_top: np.ndarray
    ellipses: np.ndarray
    ell_top: np.ndarray
    names: tuple[str, ...]  # one per hit code >= 1, e.g. "port wall", "column 0"


@dataclass(frozen=True)
class Tunnel:
    """One tunnel: geometry plus what an episode needs (goal line, bounds, spawn regions)."""

    name: str
    index: int | None
    description: str
    wall_height: float
    flight_height: float
    goal_x: float
    bounds_x: tuple[float, float]
    port: np.ndarray  # (n, 2) polyline, the -y wall
    starboard: np.ndarray  # (m, 2) polyline, the +y wall
    columns: tuple[Column, ...]
    baffles: tuple[np.ndarray, ...]  # each (k, 3+) polygon vertices (x, y), closed implicitly
    spawn: dict[str, SpawnRegion]
    source: Path | None = None
    texture: Texture = field(default_factory=Texture)
    primitives: Primitives = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "primitives", _build_primitives(self))

    @property
    def x_range(self) -> tuple[float, float]:
        """Where the walls start and end."""
        return float(self.port[0, 0]), float(self.port[-1, 0])

    def wall_y(self, x: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Port and starboard wall y at x (linear along each polyline, clamped at the ends)."""
        return (
            np.interp(x, self.port[:, 0], self.port[:, 1]),
            np.interp(x, self.starboard[:, 0], self.starboard[:, 1]),
        )

    def centre_y(self, x: float | np.ndarray) -> np.ndarray:
        """The lateral centre between the walls at x, the bees' centring reference."""
        p, s = self.wall_y(x)
        return 0.5 * (p + s)

    def out_of_bounds(self, position: np.ndarray) -> bool:
        """True outside the open interval bounds_x along the tunnel."""
        x = float(position[0])
        return not (self.bounds_x[0] < x < self.bounds_x[1])

    def reached_goal(self, position: np.ndarray) -> bool:
        return float(position[0]) > self.goal_x

    def sample_spawn(
        self, rng: np.random.Generator, which: str = "train"
    ) -> np.ndarray:
        """A start position (x, y, z) at flight height in the named spawn region."""
        if which not in self.spawn:
            raise TunnelError(
                f"tunnel {self.name!r}: no spawn region {which!r}; "
                f"choose one of {sorted(self.spawn)}"
            )
        x, y = self.spawn[which].sample(rng)
        return np.array([x, y, -self.flight_height])


def _build_primitives(t: Tunnel) -> Primitives:
    segs: list[tuple[float, float, float, float]] = []
    names: list[str] = []
    for side, line in (("port", t.port), ("starboard", t.starboard)):
        for a, b in itertools.pairwise(line):
            segs.append((a[0], a[1], b[0], b[1]))
            names.append(f"{side} wall")
    for k, poly in enumerate(t.baffles):
        closed = np.vstack([poly, poly[:1]])
        for a, b in itertools.pairwise(closed):
            segs.append((a[0], a[1], b[0], b[1]))
            names.append(f"baffle {k}")
    ells = [(c.x, c.y, 0.5 * c.dx, 0.5 * c.dy) for c in t.columns]
    names += [f"column {k}" for k in range(len(t.columns))]
    top = -float(t.wall_height)
    return Primitives(
        segments=np.array(segs, dtype=np.float64).reshape(-1, 4),
        seg_top=np.full(len(segs), top),
        ellipses=np.array(ells, dtype=np.float64).reshape(-1, 4),
        ell_top=np.array([-c.height for c in t.columns], dtype=np.float64),
        names=tuple(names),
    )


def hit_name(tunnel: Tunnel, code: int) -> str:
    """Human name of a ray-cast hit code."""
    if code == SKY:
        return "sky"
    if code == FLOOR:
        return "floor"
    return tunnel.primitives.names[code - 1]
