"""Wind and gusts, through JSBSim's own atmosphere (FGWinds), never a force added in Python.

A steady wind is JSBSim's (set through its initial conditions); gusts are JSBSim's gust wind
(``atmosphere/gust-*-fps``), set each control period to a "1 - cos" profile (ramp up, hold,
ramp down) that starts at seeded random times in seeded random horizontal directions.
(JSBSim's own ``cosine-gust`` keeps the direction of a gust still running when an episode is
reset, so one episode's gust leaked into the next; this profile is stateless.)

The airframe's drag acts on the air-relative velocity (``velocities/*-aero-fps`` in
``aircraft/quad450``), so the wind pushes the vehicle and its velocity controller has to hold
against it, as a real one does.

The model is switched on the first time a wind is set; with no wind it stays off (still air,
bit-identical to a vehicle that never had one).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

FT = 0.3048


def gust_profile(t: float, duration: float) -> float:
    """0 -> 1 -> 0 over ``duration`` s: a third up and a third down as 1 - cos, a third held."""
    third = duration / 3.0
    if t <= 0.0 or t >= duration:
        return 0.0
    if t < third:
        return 0.5 * (1.0 - math.cos(math.pi * t / third))
    if t <= 2.0 * third:
        return 1.0
    return 0.5 * (1.0 + math.cos(math.pi * (t - 2.0 * third) / third))


@dataclass(frozen=True)
class Wind:
    """Steady horizontal wind (m/s, the velocity of the air, NED) and gusts (m/s peak).

    A tunnel runs along +x (north), so ``east`` is the crosswind. Gusts start on average
    every ``gust_interval`` s (exponential waits), each ``gust_duration`` s long (a third up,
    a third held, a third down) in a random horizontal direction.
    """

    north: float = 0.0
    east: float = 0.0
    gust: float = 0.0
    gust_interval: float = 4.0
    gust_duration: float = 1.5

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not math.isfinite(value):
                raise ValueError(f"wind {name} = {value}: must be a finite number")
        if self.gust < 0:
            raise ValueError(f"wind gust = {self.gust}: a peak speed, must be >= 0 m/s")
        if self.gust_interval <= 0 or self.gust_duration <= 0:
            raise ValueError("wind gust_interval and gust_duration: must be > 0 s")

    @property
    def calm(self) -> bool:
        return self.north == self.east == self.gust == 0.0

    def to_dict(self) -> dict[str, float]:
        return asdict(self)

    @classmethod
    def from_options(cls, north_east: tuple[float, float], gust: float) -> Wind | None:
        """``--wind N,E`` and ``--gust G`` as one Wind; None in still air."""
        w = cls(north=north_east[0], east=north_east[1], gust=gust)
        return None if w.calm else w

    @classmethod
    def parse(cls, value: Any) -> Wind | None:
        """None, a Wind, a crosswind in m/s (east), (north, east) or a dict of fields."""
        if value is None or isinstance(value, Wind):
            return value
        if isinstance(value, dict):
            return cls(**{k: float(v) for k, v in value.items()})
        if isinstance(value, (int, float)):
            return cls(east=float(value))
        n, e = (float(v) for v in value)
        return cls(north=n, east=e)


class WindModel:
    """Drives one JSBSim FGWinds: the steady wind at reset, gust starts at control ticks."""

    def __init__(self, fdm: Any) -> None:
        self._fdm = fdm
        self.wind: Wind | None = None
        self._rng = np.random.default_rng(0)
        self._next_gust = math.inf
        self._enabled = False
        # what velocity_wind reads once per physics frame: cached nodes, as fdm.py does
        self._total = [fdm.node(f"atmosphere/total-wind-{a}-fps").get_double_value
                       for a in ("north", "east", "down")]

    def set(self, wind: Wind | None, rng: np.random.Generator | None = None) -> None:
        """The wind from the next reset on; ``rng`` draws the gusts (seeded by the caller)."""
        self.wind = None if wind is None or wind.calm else wind
        if rng is not None:
            self._rng = rng

    def reset(self) -> None:
        """Set the steady wind and restart the gust schedule: called inside the FDM's reset,
        before its run_ic."""
        w = self.wind
        if w is None and not self._enabled:
            return
        f = self._fdm
        if not self._enabled:
            f["simulation/models/FGWinds/enabled"] = 1
            self._enabled = True
        w = w or Wind()
        # JSBSim's run_ic sets the wind from its initial conditions (speed and the direction
        # the air moves towards), so the steady wind goes there, before the FDM's run_ic.
        f["ic/vw-mag-fps"] = math.hypot(w.north, w.east) / FT
        f["ic/vw-dir-deg"] = math.degrees(math.atan2(w.east, w.north))
        f["atmosphere/gust-north-fps"] = 0.0
        f["atmosphere/gust-east-fps"] = 0.0
        self._gust_start, self._gust_heading = -math.inf, 0.0
        self._next_gust = self._wait(0.0)

    def _wait(self, t: float) -> float:
        w = self.wind
        if w is None or w.gust <= 0:
            return math.inf
        return t + float(self._rng.exponential(w.gust_interval))

    def tick(self, t: float) -> None:
        """At simulated time t (each control period): the gust wind JSBSim flies in next."""
        w = self.wind
        if w is None or w.gust <= 0:
            return
        if t >= self._next_gust:  # a new gust: its start and horizontal direction
            self._gust_start = t
            self._gust_heading = float(self._rng.uniform(0.0, 2.0 * math.pi))
            self._next_gust = self._wait(t + w.gust_duration)
        g = w.gust / FT * gust_profile(t - self._gust_start, w.gust_duration)
        self._fdm["atmosphere/gust-north-fps"] = g * math.cos(self._gust_heading)
        self._fdm["atmosphere/gust-east-fps"] = g * math.sin(self._gust_heading)

    def air_velocity(self) -> np.ndarray:
        """The air's velocity now (steady + gust), NED m/s: what SIM_JSON's velocity_wind
        reports."""
        if not self._enabled:
            return np.zeros(3)
        return np.array([read() for read in self._total]) * FT
