"""Load and validate tunnel files (TOML).

Every problem raises :class:`TunnelError` with one line: the file, the field and what to do,
so a researcher editing a tunnel by hand sees at once what is wrong and where. Files may be
hostile: sizes and counts are checked against the limits in :mod:`tunnels.fields` before any
heavy work, and the geometric checks (:mod:`tunnels.checks`) are O(n log n), so a bad file
fails in milliseconds with one line, never a traceback or a hang.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from . import checks
from .fields import (
    MAX_BAFFLE_VERTICES,
    MAX_BAFFLES,
    MAX_COLUMNS,
    MAX_FILE_BYTES,
    MIN_DIAMETER,
    Fields,
    one_line,
)
from .model import Column, SpawnRegion, Texture, Tunnel, TunnelError

TUNNEL_DIR = Path(__file__).resolve().parent

_TOP = {"name", "index", "description", "geometry", "walls", "columns", "baffles", "spawn",
        "texture"}
_REQUIRED_TOP = ("name", "geometry", "walls", "spawn")
_GEOMETRY = {"wall_height", "flight_height", "goal_x", "bounds_x"}
_WALLS = {"port", "starboard"}
_COLUMN = {"x", "y", "dx", "dy", "height"}
_REQUIRED_COLUMN = ("x", "y", "dx", "dy")
_BAFFLE = {"vertices"}
_SPAWN = {"train", "test"}
_REGION = {"x", "y"}
# [texture] field: (least, most, integer?); see tunnels.model.Texture for what each does
_TEXTURE = {"seed": (0, 2**31 - 1, True), "contrast": (0.0, 1.0, False),
            "scale": (0.01, 10.0, False), "octaves": (1, 8, True), "persistence": (0.1, 1.0, False),
            "albedo": (0.05, 0.95, False)}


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
        if p.is_dir():
            raise TunnelError(one_line(f"{s}: is a directory, not a tunnel file; "
                                       "give a .toml file"))
        if not p.is_file():
            raise TunnelError(one_line(f"{s}: no such tunnel file; give a path to a .toml "
                                       "file or a name"))
        return p
    if (TUNNEL_DIR / f"{s}.toml").is_file():
        return TUNNEL_DIR / f"{s}.toml"
    shipped = _shipped()
    if s.isdigit():
        for index, name in shipped:
            if index == int(s):
                return TUNNEL_DIR / f"{name}.toml"
    names = ", ".join(name for _, name in shipped)
    raise TunnelError(one_line(f"{s}: unknown tunnel; choose one of {names} or give a path"))


def load(name_or_path: str | Path) -> Tunnel:
    """Load a tunnel by name ("basic"), paper index ("1") or path, validated."""
    path = resolve(name_or_path)
    return from_dict(_parse(path), source=path)


def _parse(path: Path) -> dict[str, Any]:
    """The file's TOML, size-checked and decoded, every failure of the parser as one line."""
    try:
        with path.open("rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise TunnelError(f"{path}: cannot read ({exc.strerror or exc}); check the path "
                          "and its permissions") from None
    if len(raw) > MAX_FILE_BYTES:
        raise TunnelError(f"{path}: larger than the limit of {MAX_FILE_BYTES} bytes; "
                          "a tunnel file should be far smaller") from None
    if not raw.strip():
        raise TunnelError(f"{path}: empty file; write a tunnel (see tunnels/basic.toml)")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise TunnelError(f"{path}: not UTF-8 (bad byte at offset {exc.start}); "
                          "save the file as UTF-8") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        problem = f"not valid TOML ({exc}); fix the syntax"
    except RecursionError:
        problem = "not valid TOML (arrays or tables nested too deeply); flatten them"
    except (ValueError, MemoryError) as exc:  # e.g. an integer with more than 4300 digits
        problem = f"not valid TOML ({str(exc)[:120]}); fix the value"
    raise TunnelError(one_line(f"{path}: {problem}"))


def from_dict(data: dict[str, Any], source: Path | str | None = None) -> Tunnel:
    """Build a validated :class:`Tunnel` from the TOML structure (also used by the generator)."""
    if not isinstance(data, dict):
        raise TunnelError(f"{source or 'tunnel'}: must be a table of fields, "
                          f"got {type(data).__name__}")
    name = data.get("name")
    label = name if isinstance(name, str) and len(name) <= 80 else "?"
    v = Fields(str(source) if source is not None else f"tunnel {label!r}")
    v.keys(data, _TOP, "", _REQUIRED_TOP)
    name = v.string(data, "name", required=True)
    description = v.string(data, "description", required=False)
    index = v.index(data)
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

    columns, cols = _columns(v, data, port, stbd, wall_height)
    baffles = _baffles(v, data)

    spawn_t = v.table(data, "spawn")
    v.keys(spawn_t, _SPAWN, "spawn", ("train", "test"))
    spawn = {}
    for which in ("train", "test"):
        where = f"spawn.{which}"
        r = v.table(spawn_t, which, "spawn")
        v.keys(r, _REGION, where, ("x", "y"))
        region = SpawnRegion(x=v.interval(r, "x", where), y=v.interval(r, "y", where))
        problem = checks.spawn_problem(region, port, stbd, cols, baffles)
        if problem:
            v.fail(where, f"{problem}; move the spawn region into free space")
        spawn[which] = region
    if baffles:
        problem = checks.passage_problem(port, stbd, baffles, spawn, goal_x)
        if problem:
            v.fail("baffles", f"{problem}; shrink or move the baffles to leave a gap")
    return Tunnel(
        name=name, index=index, description=description,
        wall_height=wall_height, flight_height=flight_height, goal_x=goal_x,
        bounds_x=bounds, port=port, starboard=stbd, columns=tuple(columns),
        baffles=tuple(baffles), spawn=spawn,
        source=Path(source) if isinstance(source, Path | str) else None,
        texture=_texture(v, data),
    )


def _texture(v: Fields, data: dict) -> Texture:
    """The optional [texture] table; every field has Texture's default."""
    if "texture" not in data:
        return Texture()
    table = v.table(data, "texture")
    v.keys(table, set(_TEXTURE), "texture", ())
    values: dict[str, Any] = {}
    for name, value in table.items():
        lo, hi, integer = _TEXTURE[name]
        where = f"texture.{name}"
        if integer and (isinstance(value, bool) or not isinstance(value, int)):
            v.fail(where, f"must be an integer {lo} .. {hi}, got {value!r}")
        x = v.value(value, where) if not integer else value
        if not lo <= x <= hi:  # integers in full (a seed's bound is 2147483647, not 2.1e9)
            n = str if integer else "{:g}".format
            v.fail(where, f"{n(x)} is outside [{n(lo)}, {n(hi)}]")
        values[name] = x
    return Texture(**values)


def _columns(v: Fields, data: dict, port: np.ndarray, stbd: np.ndarray,
             wall_height: float) -> tuple[list[Column], np.ndarray]:
    """The columns, each field checked, then between the walls and apart (k-d tree)."""
    columns = []
    for k, c in enumerate(v.array_of_tables(data, "columns", MAX_COLUMNS)):
        where = f"columns[{k}]"
        v.keys(c, _COLUMN, where, _REQUIRED_COLUMN)
        columns.append(Column(
            x=v.number(c, "x", where), y=v.number(c, "y", where),
            dx=v.positive(c, "dx", where, MIN_DIAMETER),
            dy=v.positive(c, "dy", where, MIN_DIAMETER),
            height=v.positive(c, "height", where) if "height" in c else wall_height,
        ))
    cols = np.array([(c.x, c.y, c.dx, c.dy) for c in columns], dtype=np.float64).reshape(-1, 4)
    k = checks.columns_outside_walls(cols, port, stbd)
    if k is not None:
        col = columns[k]
        py, sy = (float(np.interp(col.x, w[:, 0], w[:, 1])) for w in (port, stbd))
        v.fail(f"columns[{k}]", f"column centre ({col.x:g}, {col.y:g}) is outside the walls "
               f"(y {py:g} .. {sy:g} at x = {col.x:g}); move it between the walls")
    try:
        pair = checks.first_overlap(cols)
    except OverflowError:
        v.fail("columns", f"more than {checks.MAX_NEAR_PAIRS} pairs of columns close to each "
               "other; use fewer or less elongated columns")
    if pair is not None:
        k, j = pair
        v.fail(f"columns[{k}]", f"column at ({columns[k].x:g}, {columns[k].y:g}) overlaps "
               f"columns[{j}] at ({columns[j].x:g}, {columns[j].y:g}); move them apart or "
               "merge them")
    return columns, cols


def _baffles(v: Fields, data: dict) -> list[np.ndarray]:
    """The baffles' polygons, counted against the limits before they are read."""
    tables = v.array_of_tables(data, "baffles", MAX_BAFFLES)
    baffles: list[np.ndarray] = []
    left = MAX_BAFFLE_VERTICES
    for k, b in enumerate(tables):
        where = f"baffles[{k}]"
        v.keys(b, _BAFFLE, where, ("vertices",))
        poly = v.points(b.get("vertices"), f"{where}.vertices", 3, max(left, 3))
        left -= len(poly)
        if left < 0:
            v.fail("baffles", f"more than {MAX_BAFFLE_VERTICES} vertices over all baffles; "
                   "simplify them")
        baffles.append(poly)
    return baffles
