"""Load and validate tunnel files (TOML).

Every problem raises :class:`TunnelError` with one line: the file, the field and what to do,
so a researcher editing a tunnel by hand sees at once what is wrong and where.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from .model import Column, SpawnRegion, Tunnel, TunnelError

TUNNEL_DIR = Path(__file__).resolve().parent

_TOP = {"name", "index", "description", "geometry", "walls", "columns", "baffles", "spawn"}
_REQUIRED_TOP = ("name", "geometry", "walls", "spawn")
_GEOMETRY = {"wall_height", "flight_height", "goal_x", "bounds_x"}
_WALLS = {"port", "starboard"}
_COLUMN = {"x", "y", "dx", "dy", "height"}
_REQUIRED_COLUMN = ("x", "y", "dx", "dy")
_BAFFLE = {"vertices"}
_SPAWN = {"train", "test"}
_REGION = {"x", "y"}


def _shipped() -> list[tuple[int | None, str]]:
    """(paper index, name) of every shipped tunnel file, in the paper's order."""
    found = []
    for p in TUNNEL_DIR.glob("*.toml"):
        with p.open("rb") as fh:
            found.append((tomllib.load(fh).get("index"), p.stem))
    return sorted(found, key=lambda f: (99 if f[0] is None else f[0], f[1]))


def available() -> list[str]:
    """Names of the tunnels shipped with the package, in the paper's order."""
    return [name for _, name in _shipped()]


def resolve(name_or_path: str | Path) -> Path:
    """A shipped tunnel's file by name or paper index, or any path to a TOML file."""
    s = str(name_or_path)
    p = Path(s)
    if p.suffix == ".toml" or p.exists() or "/" in s:
        if not p.is_file():
            raise TunnelError(f"{s}: no such tunnel file; give a path to a .toml file or a name")
        return p
    if (TUNNEL_DIR / f"{s}.toml").is_file():
        return TUNNEL_DIR / f"{s}.toml"
    shipped = _shipped()
    if s.isdigit():
        for index, name in shipped:
            if index == int(s):
                return TUNNEL_DIR / f"{name}.toml"
    names = ", ".join(name for _, name in shipped)
    raise TunnelError(f"{s}: unknown tunnel; choose one of {names} or give a path")


def load(name_or_path: str | Path) -> Tunnel:
    """Load a tunnel by name ("basic"), paper index ("1") or path, validated."""
    path = resolve(name_or_path)
    try:
        with path.open("rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise TunnelError(f"{path}: not valid TOML ({exc}); fix the syntax") from None
    return from_dict(data, source=path)


def from_dict(data: dict[str, Any], source: Path | str | None = None) -> Tunnel:
    """Build a validated :class:`Tunnel` from the TOML structure (also used by the generator)."""
    v = _Validator(str(source) if source is not None else f"tunnel {data.get('name', '?')!r}")
    v.keys(data, _TOP, "", _REQUIRED_TOP)
    geo = v.table(data, "geometry")
    v.keys(geo, _GEOMETRY, "geometry", tuple(sorted(_GEOMETRY)))
    wall_height = v.positive(geo, "wall_height", "geometry")
    flight_height = v.positive(geo, "flight_height", "geometry")
    if flight_height >= wall_height:
        v.fail("geometry.flight_height", f"{flight_height} m is not below the walls' "
               f"{wall_height} m; fly lower or raise wall_height")
    goal_x = v.number(geo, "goal_x", "geometry")
    bounds = v.interval(geo, "bounds_x", "geometry")

    walls = v.table(data, "walls")
    v.keys(walls, _WALLS, "walls", ("port", "starboard"))
    port = v.polyline(walls, "port", "walls")
    stbd = v.polyline(walls, "starboard", "walls")
    if port[0, 0] != stbd[0, 0] or port[-1, 0] != stbd[-1, 0]:
        v.fail("walls", "port and starboard walls must start and end at the same x")
    xs = np.union1d(port[:, 0], stbd[:, 0])
    width = np.interp(xs, stbd[:, 0], stbd[:, 1]) - np.interp(xs, port[:, 0], port[:, 1])
    if np.any(width <= 0):
        bad = xs[np.argmin(width)]
        v.fail("walls", f"negative width {width.min():.3g} m at x = {bad:g}; "
               "the port (-y) wall must lie at smaller y than the starboard wall")
    if not port[0, 0] < goal_x < port[-1, 0]:
        v.fail("geometry.goal_x", f"{goal_x} is not between the walls' ends "
               f"{port[0, 0]:g} and {port[-1, 0]:g}")

    columns = []
    for k, c in enumerate(v.array_of_tables(data, "columns")):
        where = f"columns[{k}]"
        v.keys(c, _COLUMN, where, _REQUIRED_COLUMN)
        col = Column(
            x=v.number(c, "x", where), y=v.number(c, "y", where),
            dx=v.positive(c, "dx", where), dy=v.positive(c, "dy", where),
            height=v.positive(c, "height", where) if "height" in c else wall_height,
        )
        py, sy = (float(w) for w in _wall_y(port, stbd, col.x))
        if not (port[0, 0] <= col.x <= port[-1, 0] and py < col.y < sy):
            v.fail(where, f"column centre ({col.x:g}, {col.y:g}) is outside the walls "
                   f"(y {py:g} .. {sy:g} at x = {col.x:g}); move it between the walls")
        for j, other in enumerate(columns):
            if _ellipses_overlap(col, other):
                v.fail(where, f"column at ({col.x:g}, {col.y:g}) overlaps columns[{j}] at "
                       f"({other.x:g}, {other.y:g}); move them apart or merge them")
        columns.append(col)

    baffles = []
    for k, b in enumerate(v.array_of_tables(data, "baffles")):
        where = f"baffles[{k}]"
        v.keys(b, _BAFFLE, where, ("vertices",))
        poly = v.points(b, "vertices", where, minimum=3)
        baffles.append(poly)

    spawn_t = v.table(data, "spawn")
    v.keys(spawn_t, _SPAWN, "spawn", ("train", "test"))
    spawn = {}
    for which in ("train", "test"):
        where = f"spawn.{which}"
        r = v.table(spawn_t, which, "spawn")
        v.keys(r, _REGION, where, ("x", "y"))
        region = SpawnRegion(x=v.interval(r, "x", where), y=v.interval(r, "y", where))
        problem = _spawn_problem(region, port, stbd, columns, baffles)
        if problem:
            v.fail(where, f"{problem}; move the spawn region into free space")
        spawn[which] = region

    name = data["name"]
    if not isinstance(name, str) or not name:
        v.fail("name", "must be a non-empty string")
    index = data.get("index")
    if index is not None and not isinstance(index, int):
        v.fail("index", f"must be an integer, got {index!r}")
    return Tunnel(
        name=name, index=index, description=str(data.get("description", "")),
        wall_height=wall_height, flight_height=flight_height, goal_x=goal_x,
        bounds_x=bounds, port=port, starboard=stbd, columns=tuple(columns),
        baffles=tuple(baffles), spawn=spawn,
        source=Path(source) if isinstance(source, Path | str) else None,
    )


def _wall_y(port: np.ndarray, stbd: np.ndarray, x: float) -> tuple[float, float]:
    return np.interp(x, port[:, 0], port[:, 1]), np.interp(x, stbd[:, 0], stbd[:, 1])


def _ellipses_overlap(a: Column, b: Column, samples: int = 720) -> bool:
    """True if the two columns' footprints intersect (boundary sampled both ways)."""
    th = np.linspace(0.0, 2 * np.pi, samples, endpoint=False)
    for p, q in ((a, b), (b, a)):
        x = p.x + 0.5 * p.dx * np.cos(th)
        y = p.y + 0.5 * p.dy * np.sin(th)
        if np.any(((x - q.x) / (0.5 * q.dx)) ** 2 + ((y - q.y) / (0.5 * q.dy)) ** 2 <= 1.0):
            return True
    # one inside the other without boundary contact
    return ((a.x - b.x) / (0.5 * b.dx)) ** 2 + ((a.y - b.y) / (0.5 * b.dy)) ** 2 < 1.0


def _rect_hits_ellipse(r: SpawnRegion, c: Column) -> bool:
    """Exact: scale so the ellipse is the unit circle, then nearest point of the rectangle."""
    ax, ay = 0.5 * c.dx, 0.5 * c.dy
    nx = (np.clip(c.x, *r.x) - c.x) / ax
    ny = (np.clip(c.y, *r.y) - c.y) / ay
    return nx * nx + ny * ny <= 1.0


def _point_in_polygon(x: np.ndarray, y: np.ndarray, poly: np.ndarray) -> np.ndarray:
    inside = np.zeros(np.shape(x), dtype=bool)
    n = len(poly)
    for i in range(n):
        (x1, y1), (x2, y2) = poly[i], poly[(i + 1) % n]
        crosses = (y1 > y) != (y2 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
        inside ^= crosses & (x < xc)
    return inside


def _spawn_problem(r: SpawnRegion, port, stbd, columns, baffles) -> str | None:
    gx, gy = np.meshgrid(np.linspace(*r.x, 41), np.linspace(*r.y, 41))
    py, sy = _wall_y(port, stbd, gx)
    if np.any(gy <= py) or np.any(gy >= sy) or r.x[0] < port[0, 0] or r.x[1] > port[-1, 0]:
        return f"region x {r.x}, y {r.y} reaches outside the walls"
    for k, c in enumerate(columns):
        if _rect_hits_ellipse(r, c):
            return f"region x {r.x}, y {r.y} lies inside columns[{k}]"
    for k, poly in enumerate(baffles):
        corners_in = np.any(_point_in_polygon(gx, gy, poly))
        verts_in = np.any((poly[:, 0] >= r.x[0]) & (poly[:, 0] <= r.x[1])
                          & (poly[:, 1] >= r.y[0]) & (poly[:, 1] <= r.y[1]))
        if corners_in or verts_in:
            return f"region x {r.x}, y {r.y} lies inside baffles[{k}]"
    return None


class _Validator:
    """Small helpers that each check one field and fail with file + field + fix."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, field: str, problem: str) -> None:
        raise TunnelError(f"{self.source}: {field}: {problem}")

    def keys(self, table: dict, allowed: set[str], where: str, required: tuple[str, ...]) -> None:
        prefix = f"{where}." if where else ""
        for key in table:
            if key not in allowed:
                self.fail(f"{prefix}{key}",
                          f"unknown key; expected one of {', '.join(sorted(allowed))}")
        for key in required:
            if key not in table:
                self.fail(f"{prefix}{key}", "missing field; add it")

    def table(self, data: dict, key: str, where: str = "") -> dict:
        value = data.get(key)
        field = f"{where}.{key}" if where else key
        if value is None:
            self.fail(field, "missing field; add it")
        if not isinstance(value, dict):
            self.fail(field, f"must be a table, got {type(value).__name__}")
        return value

    def array_of_tables(self, data: dict, key: str) -> list[dict]:
        value = data.get(key, [])
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            self.fail(key, f"must be an array of tables ([[{key}]])")
        return value

    def number(self, table: dict, key: str, where: str) -> float:
        value = table.get(key)
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.fail(f"{where}.{key}", f"must be a number, got {value!r}")
        if not np.isfinite(value):
            self.fail(f"{where}.{key}", f"must be finite, got {value!r}")
        return float(value)

    def positive(self, table: dict, key: str, where: str) -> float:
        value = self.number(table, key, where)
        if value <= 0:
            self.fail(f"{where}.{key}", f"must be positive, got {value:g}")
        return value

    def interval(self, table: dict, key: str, where: str) -> tuple[float, float]:
        value = table.get(key)
        field = f"{where}.{key}"
        if (not isinstance(value, list) or len(value) != 2
                or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)):
            self.fail(field, f"must be [low, high], got {value!r}")
        lo, hi = float(value[0]), float(value[1])
        if not lo < hi:
            self.fail(field, f"low {lo:g} must be below high {hi:g}")
        return lo, hi

    def points(self, table: dict, key: str, where: str, minimum: int) -> np.ndarray:
        value = table.get(key)
        field = f"{where}.{key}"
        try:
            arr = np.array(value, dtype=np.float64)
        except (TypeError, ValueError):
            arr = np.empty((0,))
        if arr.ndim != 2 or arr.shape[1] != 2 or len(arr) < minimum:
            self.fail(field, f"must be a list of at least {minimum} [x, y] points")
        if not np.all(np.isfinite(arr)):
            self.fail(field, "points must be finite")
        return arr

    def polyline(self, table: dict, key: str, where: str) -> np.ndarray:
        arr = self.points(table, key, where, minimum=2)
        if np.any(np.diff(arr[:, 0]) <= 0):
            self.fail(f"{where}.{key}", "x must increase strictly from one vertex to the next")
        return arr
