"""The vehicle's parameters, and the MAVLink parameter protocol over them, as ArduPilot has them.

Two sets make one list, sorted by name so indices are stable:

* the airframe's (``vehicle/airframe/params/quad450.parm``: gains, speeds, LAND_SPEED,
  GUID_TIMEOUT, ...), read and written through ``quad.params`` / ``quad.set_param`` exactly
  as before, which checks and applies them;
* the autopilot's own (``vehicle/autopilot/autopilot.parm``: SYSID_*, FRAME_*, FLTMODE*,
  ARMING_CHECK, FENCE_*, BATT_*, SRn_*, ... what a ground station reads on connect), held by
  the :class:`Store` of each :class:`~vehicle.autopilot.core.Autopilot`. The file says of
  each whether it acts here or is only stored.

Each parameter carries the MAV_PARAM_TYPE ArduPilot declares it with (QGroundControl shows and
edits a parameter by its type); values travel as floats, as ArduPilot sends them, and a write
to an integer parameter is converted as ArduPilot's ``AP_Param::set_float`` converts it.
PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET are answered as ArduPilot answers them (a
refused write said in a STATUSTEXT and answered with the value that stays). Unlike ArduPilot,
which documents @Range but does not enforce it, a write outside a parameter's range (the
airframe's ``params/ranges.csv``, the autopilot file's RANGE column) is refused that way too.
"""

from __future__ import annotations

import logging
import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from vehicle.airframe.params import Range
from vehicle.airframe.quadrotor import Quadrotor
from vehicle.autopilot import streams
from vehicle.autopilot.endpoints import Peer

log = logging.getLogger(__name__)

M = mavlink

MESSAGES = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"})
AUTOPILOT_FILE = Path(__file__).resolve().parent / "autopilot.parm"

TYPES = {"int8": M.MAV_PARAM_TYPE_INT8, "int16": M.MAV_PARAM_TYPE_INT16,
         "int32": M.MAV_PARAM_TYPE_INT32, "float": M.MAV_PARAM_TYPE_REAL32}
_RANGE = {M.MAV_PARAM_TYPE_INT8: (-128, 127), M.MAV_PARAM_TYPE_INT16: (-32768, 32767),
          M.MAV_PARAM_TYPE_INT32: (-2147483648, 2147483647)}
# Airframe parameters ArduCopter declares as integers (AP_Int8/AP_Int16); the rest are REAL32.
AIRFRAME_TYPES = {"ANGLE_MAX": M.MAV_PARAM_TYPE_INT16, "LAND_SPEED": M.MAV_PARAM_TYPE_INT16,
                  "DISARM_DELAY": M.MAV_PARAM_TYPE_INT8, "FS_CRASH_CHECK": M.MAV_PARAM_TYPE_INT8,
                  "SIM_RATE_HZ": M.MAV_PARAM_TYPE_INT16}


@dataclass(frozen=True, slots=True)
class Spec:
    """One autopilot parameter as its data file declares it."""

    default: float
    type: int  # MAV_PARAM_TYPE
    acts: bool  # False: inert, stored and reported only
    meaning: str
    range: Range | None = None  # None: only the type's bounds


_NOTE = re.compile(r"\s*(int8|int16|int32|float)\s+(acts|inert)"
                   r"(?:\s+(\S+)\s+\(([^)]+)\))?:?\s*(.*)$")


def parse_range(token: str, source: str) -> Range:
    """``lo..hi`` (a plain range) or ``/``-separated values and integer runs (``0/3..32``)."""
    items = token.split("/")
    if len(items) == 1 and ".." in token:
        lo, hi = (float(x) for x in token.split(".."))
        return Range(lo, hi, (), source)
    values: list[float] = []
    for item in items:
        lo, _, hi = item.partition("..")
        values += [float(v) for v in range(int(lo), int(hi) + 1)] if hi else [float(lo)]
    return Range(min(values), max(values), tuple(values), source)


def load(path: Path = AUTOPILOT_FILE) -> dict[str, Spec]:
    """Parse the autopilot's .parm: ``NAME VALUE  # TYPE ROLE [RANGE (SOURCE)]: meaning``."""
    specs: dict[str, Spec] = {}
    for lineno, raw in enumerate(path.read_text().splitlines(), start=1):
        line, _, comment = raw.partition("#")
        if not line.strip():
            continue
        where = f"{path}:{lineno}"
        fields, note = line.split(), _NOTE.match(comment)
        if len(fields) != 2 or note is None:
            raise ValueError(f"{where}: expected 'NAME VALUE  # TYPE acts|inert: meaning'")
        name = fields[0].upper()
        if name in specs:
            raise ValueError(f"{where}: {name} given twice")
        kind, role, token, source, meaning = note.groups()
        try:
            rng = parse_range(token, source) if token else None
        except ValueError:
            raise ValueError(f"{where}: range {token!r} is not 'lo..hi' or 'a/b..c'") from None
        spec = Spec(float(fields[1]), TYPES[kind], role == "acts", meaning, rng)
        if rng is not None and not rng.admits(spec.default):
            raise ValueError(f"{where}: {name} {spec.default:g} outside {rng.describe()}")
        specs[name] = spec
    return specs


SPECS = load()


def as_type(value: float, param_type: int) -> float:
    """``value`` stored as ``param_type``: integers as ArduPilot's set_float makes them (nudged
    0.01 away from zero, clamped to the type, truncated)."""
    if param_type not in _RANGE:
        return float(value)
    lo, hi = _RANGE[param_type]
    nudged = value + (0.01 if value >= 0 else -0.01)
    return float(int(min(max(nudged, lo), hi)))


def _channel_specs(channels: int) -> dict[str, Spec]:
    """SR0_'s declarations repeated for every further channel (SR1_, SR2_, ...)."""
    out = dict(SPECS)
    for n in range(1, channels):
        for group in streams.GROUPS:
            out[streams.rate_param(n, group)] = SPECS[streams.rate_param(0, group)]
    return out


class Store:
    """One autopilot's own parameter values, with the airframe's behind them.

    ``values`` is the live name -> value mapping the telemetry and the battery read;
    ``listeners`` are told ``(name, value)`` after each write (the autopilot re-rates streams).
    :meth:`entries` is the one listing the PARAM_* protocol and MAVLink FTP's
    ``@PARAM/param.pck`` both serve.
    """

    def __init__(self, quad: Quadrotor, system_id: int = 1, channels: int = 1) -> None:
        self.quad = quad
        self.specs = _channel_specs(max(1, channels))
        clash = set(self.specs) & set(quad.params)
        if clash:
            raise ValueError(f"autopilot and airframe both define {sorted(clash)}")
        self.values = {name: s.default for name, s in self.specs.items()}
        self.values["SYSID_THISMAV"] = float(system_id)
        self.listeners: list[Callable[[str, float], None]] = []

    def type_of(self, name: str) -> int:
        """MAV_PARAM_TYPE of any parameter, airframe or autopilot."""
        spec = self.specs.get(name)
        return spec.type if spec else AIRFRAME_TYPES.get(name, M.MAV_PARAM_TYPE_REAL32)

    def entries(self) -> list[tuple[str, float, int]]:
        """Every parameter as (name, value, MAV_PARAM_TYPE), sorted by name."""
        merged = {**self.quad.params, **self.values}
        return [(n, merged[n], self.type_of(n)) for n in sorted(merged)]

    def set(self, name: str, value: float) -> float:
        """Write one parameter (ArduPilot's type conversion); returns the value now held.
        Raises KeyError for an unknown name, ValueError for a refused value."""
        if not math.isfinite(value):
            raise ValueError(f"{name} value {value} is not a number")
        value = as_type(value, self.type_of(name))
        if name in self.values:
            rng = self.specs[name].range
            if rng is not None and not rng.admits(value):
                raise ValueError(f"{name} not in {rng.describe()}")
            self.values[name] = value
        elif name in self.quad.params:
            self.quad.set_param(name, value)  # the airframe checks and applies its own
        else:
            raise KeyError(name)
        for listener in self.listeners:
            listener(name, value)
        return self.get(name)

    def get(self, name: str) -> float:
        """Current value of any parameter."""
        return self.values[name] if name in self.values else self.quad.params[name]


def _value(name: str, value: float, param_type: int, index: int,
           count: int) -> mavlink.MAVLink_message:
    return M.MAVLink_param_value_message(name.encode("ascii"), value, param_type, count, index)


LIST_REPEAT_S = 1.0  # wall s: a peer's PARAM_REQUEST_LIST within this of its last is dropped


def handle(msg: mavlink.MAVLink_message, peer: Peer, store: Store,
           say: Callable[..., None],
           broadcast: Callable[[mavlink.MAVLink_message], None]) -> None:
    """One PARAM_* message (already known to be for us), answered as ArduPilot does.

    ``say(severity, text, key=...)`` sends a STATUSTEXT, at most once a second per key, so a
    flood of bad writes cannot flood the other peers with its warnings; ``broadcast`` sends to
    every peer (a value that changed is news to every ground station, not just the writer).
    A list request answers with every parameter at once, so repeats are bounded: ArduPilot
    restarts a list in progress rather than sending one more per request.
    """
    kind = msg.get_type()
    if kind == "PARAM_REQUEST_LIST":  # the repeat check first: it is what a flood hits
        now = time.monotonic()
        if now - float(peer.data.get("param_list_wall", -math.inf)) < LIST_REPEAT_S:
            return
        peer.data["param_list_wall"] = now
    listing = store.entries()
    index = {name: i for i, (name, _, _) in enumerate(listing)}
    count = len(listing)

    def value_of(name: str) -> mavlink.MAVLink_message:
        i = index[name]
        return _value(name, store.get(name), listing[i][2], i, count)

    if kind == "PARAM_REQUEST_LIST":
        for i, (name, value, param_type) in enumerate(listing):
            peer.send(_value(name, value, param_type, i, count))
        return
    if kind == "PARAM_REQUEST_READ":
        if msg.param_index >= 0:
            if msg.param_index >= count:
                say(M.MAV_SEVERITY_WARNING, f"Unknown parameter index {msg.param_index}",
                    key="param-unknown")
                return
            name = listing[msg.param_index][0]
        else:
            name = msg.param_id.upper()
            if name not in index:
                say(M.MAV_SEVERITY_WARNING, f"Unknown parameter {name}", key="param-unknown")
                return
        peer.send(value_of(name))
        return
    name = msg.param_id.upper()  # PARAM_SET
    if name not in index:
        say(M.MAV_SEVERITY_WARNING, f"Param write failed: unknown {name}",
            key="param-unknown")
        return
    try:
        store.set(name, float(msg.param_value))
    except (ValueError, KeyError) as e:
        # ArduPilot: refuse, say why, and send the value that stays
        say(M.MAV_SEVERITY_WARNING, f"Param write denied: {e}", key="param-denied:" + name)
        peer.send(value_of(name))
        return
    log.info("parameter %s = %g", name, store.get(name))
    broadcast(value_of(name))
