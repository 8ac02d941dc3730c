"""Field checks and size limits for tunnel files: each check reads one field or fails with one line.

Tunnel files come from anywhere (hand edits, generators, strangers), so every value is checked
for type before use (a bool is not a number, a string is never a coordinate), every number is
finite and of sane magnitude, and every list is counted against a limit before it is converted,
so a hostile file costs milliseconds and a one-line :class:`TunnelError`, never a traceback.
"""

from __future__ import annotations

import math
from typing import Any, NoReturn

import numpy as np

from .model import TunnelError

#: Largest tunnel file read, bytes; checked before parsing.
MAX_FILE_BYTES = 1_000_000
#: Most columns in one tunnel (a 1 MB file holds about 25,000; the cap is for ``from_dict``).
MAX_COLUMNS = 200_000
#: Most vertices in one wall polyline.
MAX_WALL_POINTS = 10_000
#: Most baffles in one tunnel, and most vertices over all baffles together.
MAX_BAFFLES = 200
MAX_BAFFLE_VERTICES = 2_000
#: Largest magnitude of any coordinate or size, m: a tunnel is at most a few km long.
MAX_COORD = 1.0e6
#: Smallest column diameter, m (1 mm): smaller is a typo, and halves of it must not underflow.
MIN_DIAMETER = 1.0e-3
#: Largest paper index a tunnel may carry.
MAX_INDEX = 9_999


class Fields:
    """Small helpers that each check one field and fail with file + field + fix."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, field: str, problem: str) -> NoReturn:
        raise TunnelError(one_line(f"{self.source}: {field}: {problem}"))

    def keys(self, table: dict, allowed: set[str], where: str, required: tuple[str, ...]) -> None:
        prefix = f"{where}." if where else ""
        for key in table:
            if key not in allowed:
                self.fail(f"{prefix}{_key(key)}",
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

    def array_of_tables(self, data: dict, key: str, limit: int) -> list[dict]:
        value = data.get(key, [])
        if not isinstance(value, list):
            self.fail(key, f"must be an array of tables ([[{key}]]), got {type(value).__name__}")
        if len(value) > limit:
            self.fail(key, f"{len(value)} entries is more than the limit of {limit}; "
                      "split the tunnel or use fewer")
        for k, v in enumerate(value):
            if not isinstance(v, dict):
                self.fail(f"{key}[{k}]", f"must be a table ([[{key}]]), got {type(v).__name__}")
        return value

    def string(self, data: dict, key: str, required: bool) -> str:
        value = data.get(key, None if required else "")
        if not isinstance(value, str) or (required and not value):
            self.fail(key, f"must be a non-empty string, got {_short(value)}")
        return value

    def index(self, data: dict) -> int | None:
        value = data.get("index")
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_INDEX:
            self.fail("index", f"must be an integer 0 .. {MAX_INDEX} (a paper index), "
                      f"got {_short(value)}")
        return value

    def value(self, value: Any, field: str) -> float:
        """One number: int or float, not bool, finite, |x| <= MAX_COORD."""
        if isinstance(value, bool) or not isinstance(value, int | float):
            self.fail(field, f"must be a number, got {_short(value)}")
        if isinstance(value, int):
            if not -MAX_COORD <= value <= MAX_COORD:
                self.fail(field, f"{_short(value)} is beyond ±{MAX_COORD:g} m; use metres")
            return float(value)
        if not math.isfinite(value):
            self.fail(field, f"must be finite, got {value!r}")
        if not -MAX_COORD <= value <= MAX_COORD:
            self.fail(field, f"{value:g} is beyond ±{MAX_COORD:g} m; use metres")
        return value

    def number(self, table: dict, key: str, where: str) -> float:
        if key not in table:
            self.fail(f"{where}.{key}", "missing field; add it")
        return self.value(table[key], f"{where}.{key}")

    def positive(self, table: dict, key: str, where: str, least: float = 0.0) -> float:
        value = self.number(table, key, where)
        if value <= 0:
            self.fail(f"{where}.{key}", f"must be positive, got {value:g}")
        if value < least:
            self.fail(f"{where}.{key}", f"{value:g} m is below the least {least:g} m")
        return value

    def interval(self, table: dict, key: str, where: str) -> tuple[float, float]:
        value = table.get(key)
        field = f"{where}.{key}"
        if not isinstance(value, list) or len(value) != 2:
            self.fail(field, f"must be [low, high], got {_short(value)}")
        lo, hi = self.value(value[0], f"{field}[0]"), self.value(value[1], f"{field}[1]")
        if not lo < hi:
            self.fail(field, f"low {lo:g} must be below high {hi:g}")
        return lo, hi

    def points(self, value: Any, field: str, minimum: int, limit: int) -> np.ndarray:
        """A list of [x, y] pairs, counted before it is read, every coordinate checked."""
        if not isinstance(value, list) or len(value) < minimum:
            self.fail(field, f"must be a list of at least {minimum} [x, y] points")
        if len(value) > limit:
            self.fail(field, f"{len(value)} points is more than the limit of {limit}; "
                      "simplify the outline")
        out = np.empty((len(value), 2))
        for k, p in enumerate(value):
            if not isinstance(p, list) or len(p) != 2:
                self.fail(f"{field}[{k}]", f"must be an [x, y] point, got {_short(p)}")
            out[k, 0] = self.value(p[0], f"{field}[{k}][0]")
            out[k, 1] = self.value(p[1], f"{field}[{k}][1]")
        return out

    def polyline(self, table: dict, key: str, where: str) -> np.ndarray:
        arr = self.points(table.get(key), f"{where}.{key}", 2, MAX_WALL_POINTS)
        if np.any(np.diff(arr[:, 0]) <= 0):
            self.fail(f"{where}.{key}", "x must increase strictly from one vertex to the next")
        return arr


def one_line(text: str) -> str:
    """Line breaks (of any kind splitlines knows) become spaces: every message is one line."""
    return " ".join(text.splitlines())


def _key(key: Any) -> str:
    """A table key for a message, cut short."""
    text = str(key).replace("\n", " ")
    return text if len(text) <= 40 else text[:37] + "..."


def _short(value: Any, limit: int = 40) -> str:
    """repr of a value for a message, cut short (a hostile value may be megabytes long)."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 100:
        return f"an integer of about {int(value.bit_length() * 0.30103)} digits"
    if isinstance(value, list | dict) and len(value) > 4:
        return f"a {type(value).__name__} of {len(value)} items"
    try:
        text = repr(value)
    except (ValueError, RecursionError):
        text = f"a {type(value).__name__}"
    return text if len(text) <= limit else text[: limit - 3] + "..."
