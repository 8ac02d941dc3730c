"""What a real vehicle puts between a picture and its action: latency, lost frames, noisy flow.

On a real drone the camera's exposure, the flow estimate, Zenoh, a serial MAVLink link and the
autopilot's loop add 40-120 ms between a picture and the vehicle acting on it; frames get lost;
and the flow is an estimate (``bee_sitl.camera.noise``: the picture-based estimator's error,
measured and fitted). ``Sensing`` says how much of each, fixed or drawn per episode; the env
(``bee_sitl.env``) and the sim (``bee_sitl.flight.sim``) both fly it through one
``SensingEpisode``, so a SITL flight and an env episode drawn from the same seed agree.

Time is counted in physics ticks (the airframe's 260 Hz steps): an action applied L ms late
takes effect at the tick nearest L ms after the frame it answers; a frame A ms old was rendered
A ms before the instant the policy sees it. Both split a control period where they fall, so a
50 ms period carries latencies of any length, not only whole periods.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from typing import Any

import numpy as np

Range = float | tuple[float, float]

# each option's upper limit (all start at 0): the one definition, Sensing's and its flags'
LIMITS = {"latency_ms": 2000.0, "jitter_ms": 1000.0, "observation_age_ms": 2000.0, "drop": 0.95,
          "flow_noise": 10.0}
RANGED = ("latency_ms", "observation_age_ms", "drop", "flow_noise")  # jitter: one number
UNITS = {"latency_ms": "milliseconds", "jitter_ms": "milliseconds",
         "observation_age_ms": "milliseconds", "drop": "a probability", "flow_noise": "a scale"}


def _range(value: Any, name: str, lo: float, hi: float = math.inf) -> Range:
    """A value or a [lo, hi] pair within [lo, hi], or one clear line."""
    if isinstance(value, (list, tuple)):
        if len(value) != 2:
            raise ValueError(f"sensing {name} {value!r}: a number or a [lo, hi] pair")
        a, b = (float(v) for v in value)
        if not (lo <= a <= b <= hi):
            raise ValueError(f"sensing {name} [{a:g}, {b:g}]: need {lo:g} <= lo <= hi <= {hi:g}")
        return (a, b) if a != b else a
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"sensing {name} {value!r}: a number or a [lo, hi] pair") from None
    if not (lo <= v <= hi) or math.isnan(v):
        raise ValueError(f"sensing {name} {v:g}: must be within [{lo:g}, {hi:g}]")
    return v


@dataclass(frozen=True)
class Sensing:
    """Each field a value or a (lo, hi) range drawn uniformly per episode. All zero: none."""

    latency_ms: Range = 0.0  # actions applied this late (after the frame they answer)
    jitter_ms: float = 0.0  # each action's latency varies by up to this, uniformly, either way
    observation_age_ms: Range = 0.0  # the frame the policy sees was rendered this long before
    drop: Range = 0.0  # probability that a frame is lost: the policy sees the last one again
    flow_noise: Range = 0.0  # scale of the estimator's fitted error (1: as measured)

    def __post_init__(self) -> None:
        for f in RANGED:
            object.__setattr__(self, f, _range(getattr(self, f), f, 0.0, LIMITS[f]))
        if isinstance(self.jitter_ms, (list, tuple)):  # drawn per action already, not per episode
            raise ValueError(f"sensing jitter_ms {self.jitter_ms!r}: one number of ms (each "
                             "action draws its own jitter within it)")
        object.__setattr__(self, "jitter_ms", float(_range(self.jitter_ms, "jitter_ms", 0.0,
                                                            LIMITS["jitter_ms"])))

    @property
    def active(self) -> bool:
        """Whether any of it is non-zero (else the env and the sim run their plain path)."""
        return any(v != 0.0 for v in asdict(self).values())

    def to_dict(self) -> dict[str, Any]:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    @classmethod
    def coerce(cls, value: Sensing | dict | None) -> Sensing:
        if isinstance(value, Sensing):
            return value
        if value is not None and not isinstance(value, dict):
            raise ValueError(f"sensing {value!r}: a Sensing or a dict of its options")
        value = dict(value or {})
        unknown = set(value) - {f.name for f in fields(cls)}
        if unknown:
            raise ValueError(f"sensing: unknown option(s) {', '.join(sorted(unknown))}; known: "
                             + ", ".join(f.name for f in fields(cls)))
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in value.items()})

    def episode(self, rng: np.random.Generator, tick_hz: float, period_ticks: int
                ) -> SensingEpisode:
        """This episode's draw: each range drawn once, then per-step draws from ``rng``."""
        def draw(v: Range) -> float:
            return float(rng.uniform(*v)) if isinstance(v, tuple) else float(v)

        latency, age = draw(self.latency_ms), draw(self.observation_age_ms)
        drop, noise = draw(self.drop), draw(self.flow_noise)
        return SensingEpisode(
            latency=round(latency * 1e-3 * tick_hz), jitter=round(self.jitter_ms * 1e-3 * tick_hz),
            age=round(age * 1e-3 * tick_hz), drop=drop, noise=noise, rng=rng,
            period=period_ticks, tick_hz=tick_hz)



class SensingEpisode:
    """One episode's latency, age, drop rate and noise, and the queues they need.

    The caller (env or sim) owns the clock: ``due(tick)`` says when the action the policy just
    chose takes effect; ``render_offset`` is where in each period the camera renders (ticks
    before the period's end); ``see(frame)`` turns the frame just rendered into the one the
    policy sees (noise, age, drop), in that order, from the same stream of draws everywhere.
    """

    def __init__(self, latency: int, jitter: int, age: int, drop: float, noise: float,
                 rng: np.random.Generator, period: int, tick_hz: float) -> None:
        self.latency, self.jitter, self.age = latency, jitter, age
        self.drop, self.noise, self.rng = drop, noise, rng
        self.period, self.tick_hz = period, tick_hz
        self.render_offset = age % period  # ticks before the period's end
        self._lag = age // period  # whole periods between rendering and being seen
        self._frames: deque[np.ndarray] = deque(maxlen=self._lag + 1)
        self._seen: np.ndarray | None = None
        self._last_due = -1
        self._model: Any = None
        if noise > 0.0:
            from bee_sitl.camera.noise import FlowNoise

            self._model = FlowNoise.load()

    def describe(self) -> dict[str, float]:
        """The drawn values, in the options' units (for results and recordings)."""
        ms = 1e3 / self.tick_hz
        return {"latency_ms": self.latency * ms, "jitter_ms": self.jitter * ms,
                "observation_age_ms": self.age * ms, "drop": self.drop, "flow_noise": self.noise}

    def due(self, tick: int) -> int:
        """The tick at which the action chosen at ``tick`` takes effect (never before an
        earlier action's: a late one cannot overtake it)."""
        d = self.latency
        if self.jitter:
            d += int(self.rng.integers(-self.jitter, self.jitter + 1))
        self._last_due = max(tick + max(d, 0), self._last_due)
        return self._last_due

    def start(self, frame: np.ndarray) -> np.ndarray:
        """The episode's first frame (rendered at reset): it fills the age queue."""
        frame = self._noisy(frame)
        self._frames.clear()
        self._frames.extend(frame.copy() for _ in range(self._lag + 1))
        self._seen = frame.copy()
        return self._seen

    def see(self, frame: np.ndarray) -> np.ndarray:
        """The frame the policy sees now, given the one rendered this period."""
        self._frames.append(self._noisy(frame).copy())
        oldest = self._frames[0]
        if self.drop > 0.0 and self.rng.random() < self.drop and self._seen is not None:
            return self._seen
        self._seen = oldest
        return oldest

    def _noisy(self, frame: np.ndarray) -> np.ndarray:
        if self._model is None:
            return frame
        return self._model.apply(frame, self.rng, self.noise)


def takes(field: str, ranges: bool = False) -> str:
    """What a flag for ``field`` takes, for its error: 'a probability within [0, 0.95]' (with
    ``ranges``, where the field has them: ', or LO:HI with LO <= HI')."""
    ranged = ", or LO:HI with LO <= HI" if ranges and field in RANGED else ""
    return f"{UNITS[field]} within [0, {LIMITS[field]:g}]{ranged}"


def sensing_value(text: str, field: str, ranges: bool = False) -> Range:
    """``text`` ('0.1', or with ``ranges`` 'LO:HI') as ``Sensing`` takes it for ``field``,
    checked by ``Sensing`` itself (``LIMITS``); ValueError otherwise, for the caller to name
    its flag (``flag_parser``)."""
    parts = text.split(":") if ranges and field in RANGED else [text]
    if len(parts) not in (1, 2):
        raise ValueError(f"{text!r}: one number or LO:HI")
    values = [float(p) for p in parts]  # ValueError on a non-number
    value = values[0] if len(values) == 1 else (values[0], values[1])
    return getattr(Sensing(**{field: value}), field)


def flag_parser(field: str, flag: str, ranges: bool = False) -> Callable[[str], Range]:
    """The command-line parser of ``flag``, ``Sensing``'s ``field``: a number (with
    ``ranges``, or LO:HI drawn per episode, where the field has them), within ``Sensing``'s
    limits; otherwise one clear line naming the flag, the text and what it takes."""
    def parse(text: str) -> Range:
        try:
            return sensing_value(text, field, ranges)
        except ValueError:
            raise ValueError(f"{flag} {text!r}: {takes(field, ranges)}") from None

    parse.__name__ = flag.lstrip("-").replace("-", "_")
    return parse
