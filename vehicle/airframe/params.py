"""Flight-controller parameters: read ArduPilot ``.parm`` files and convert them to SI.

The parameter *values* are data (``vehicle/airframe/params/quad450.parm``), and so are their
allowed *ranges* (``vehicle/airframe/params/ranges.csv``, each line citing the ArduPilot file
it comes from, or why we chose it). This module holds what code needs to use them: for every
known name its ArduPilot unit, the factor that turns it into SI, and the JSBSim property of
the flight-control system that receives the SI value (``None`` for parameters the Python
supervisor uses itself). A value outside its range is refused, whether it comes from a file
or a ground station: an unbounded gain or speed can flip, crash or strand the vehicle.
Keeping ArduPilot's names and units at the boundary means a ground station, or an
ArduCopter ``.parm`` file, means the same thing here as on a real autopilot; converting once
here means the controller only sees SI.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

PARAMS_DIR = Path(__file__).resolve().parent / "params"
DEFAULT_PARAM_FILE = PARAMS_DIR / "quad450.parm"
RANGES_FILE = PARAMS_DIR / "ranges.csv"
DEFAULT_AIRFRAME = DEFAULT_PARAM_FILE.stem  # the parameter set a vehicle is built with


@dataclass(frozen=True, slots=True)
class ParamSpec:
    """How one parameter is interpreted: unit as written, factor to SI, FCS property."""

    unit: str
    to_si: float
    prop: str | None
    live: bool = True  # False: only read when the vehicle is built


_CDEG = math.pi / 18000.0  # centidegrees -> rad
_AP = "ap/param/"

SPECS: dict[str, ParamSpec] = {
    "SIM_RATE_HZ": ParamSpec("Hz", 1.0, None, live=False),
    "BEE_CTRL_PERIOD": ParamSpec("s", 1.0, None, live=False),
    "PSC_VELXY_P": ParamSpec("1/s", 1.0, _AP + "psc_velxy_p"),
    "PSC_VELXY_I": ParamSpec("1/s^2", 1.0, _AP + "psc_velxy_i"),
    "PSC_VELXY_IMAX": ParamSpec("cm/s^2", 0.01, _AP + "psc_velxy_imax"),
    "PSC_VELXY_D": ParamSpec("s", 1.0, _AP + "psc_velxy_d"),
    "PSC_VELXY_FLTE": ParamSpec("Hz", 1.0, _AP + "psc_velxy_flte"),
    "PSC_VELXY_FLTD": ParamSpec("Hz", 1.0, _AP + "psc_velxy_fltd"),
    "PSC_POSXY_P": ParamSpec("1/s", 1.0, _AP + "psc_posxy_p"),
    "PSC_JERK_XY": ParamSpec("m/s^3", 1.0, _AP + "psc_jerk_xy"),
    "WPNAV_ACCEL": ParamSpec("cm/s^2", 0.01, _AP + "wpnav_accel"),
    "WPNAV_SPEED": ParamSpec("cm/s", 0.01, _AP + "wpnav_speed"),
    "ATC_INPUT_TC": ParamSpec("s", 1.0, _AP + "atc_input_tc"),
    "ATC_ACCEL_R_MAX": ParamSpec("cdeg/s^2", _CDEG, _AP + "atc_accel_r_max"),
    "ATC_ACCEL_P_MAX": ParamSpec("cdeg/s^2", _CDEG, _AP + "atc_accel_p_max"),
    "BEE_GUID_SHAPE": ParamSpec("bool", 1.0, _AP + "bee_guid_shape"),
    "ANGLE_MAX": ParamSpec("cdeg", _CDEG, _AP + "angle_max"),
    "PSC_POSZ_P": ParamSpec("1/s", 1.0, _AP + "psc_posz_p"),
    "PSC_VELZ_P": ParamSpec("1/s", 1.0, _AP + "psc_velz_p"),
    # ArduPilot's accel-z PID takes cm/s^2 and its output is scaled by 1/1000 to throttle.
    "PSC_ACCZ_P": ParamSpec("throttle/(1000 cm/s^2)", 0.1, _AP + "psc_accz_p"),
    "PSC_ACCZ_I": ParamSpec("throttle/(1000 cm/s)", 0.1, _AP + "psc_accz_i"),
    "PSC_ACCZ_IMAX": ParamSpec("throttle x 1000", 0.001, _AP + "psc_accz_imax"),
    "WPNAV_SPEED_UP": ParamSpec("cm/s", 0.01, _AP + "wpnav_speed_up"),
    "WPNAV_SPEED_DN": ParamSpec("cm/s", 0.01, _AP + "wpnav_speed_dn"),
    "LAND_SPEED": ParamSpec("cm/s", 0.01, None),
    "MOT_THST_HOVER": ParamSpec("throttle", 1.0, _AP + "mot_thst_hover"),
    "MOT_SPIN_ARM": ParamSpec("throttle", 1.0, _AP + "mot_spin_arm"),
    "MOT_SPIN_MIN": ParamSpec("throttle", 1.0, _AP + "mot_spin_min"),
    "ATC_ANG_RLL_P": ParamSpec("1/s", 1.0, _AP + "atc_ang_rll_p"),
    "ATC_ANG_PIT_P": ParamSpec("1/s", 1.0, _AP + "atc_ang_pit_p"),
    "ATC_ANG_YAW_P": ParamSpec("1/s", 1.0, _AP + "atc_ang_yaw_p"),
    "ATC_SLEW_YAW": ParamSpec("cdeg/s", _CDEG, _AP + "atc_slew_yaw"),
    "ATC_RAT_RLL_P": ParamSpec("1/(rad/s)", 1.0, _AP + "atc_rat_rll_p"),
    "ATC_RAT_RLL_I": ParamSpec("1/rad", 1.0, _AP + "atc_rat_rll_i"),
    "ATC_RAT_RLL_D": ParamSpec("1/(rad/s^2)", 1.0, _AP + "atc_rat_rll_d"),
    "ATC_RAT_PIT_P": ParamSpec("1/(rad/s)", 1.0, _AP + "atc_rat_pit_p"),
    "ATC_RAT_PIT_I": ParamSpec("1/rad", 1.0, _AP + "atc_rat_pit_i"),
    "ATC_RAT_PIT_D": ParamSpec("1/(rad/s^2)", 1.0, _AP + "atc_rat_pit_d"),
    "ATC_RAT_YAW_P": ParamSpec("1/(rad/s)", 1.0, _AP + "atc_rat_yaw_p"),
    "ATC_RAT_YAW_I": ParamSpec("1/rad", 1.0, _AP + "atc_rat_yaw_i"),
    "ATC_RAT_YAW_D": ParamSpec("1/(rad/s^2)", 1.0, _AP + "atc_rat_yaw_d"),
    "DISARM_DELAY": ParamSpec("s", 1.0, None),
    "FS_CRASH_CHECK": ParamSpec("bool", 1.0, None),
    "BEE_LAND_DET_S": ParamSpec("s", 1.0, None),
    "BEE_TKOFF_TOL": ParamSpec("m", 1.0, None),
    # Read by the MAVLink autopilot (vehicle/autopilot/), not by the controller.
    "GUID_TIMEOUT": ParamSpec("s", 1.0, None),
}


@dataclass(frozen=True, slots=True)
class Range:
    """The values one parameter may take: ``lo <= v <= hi`` and, if ``values`` is not empty,
    one of them (ArduPilot's @Values). ``source`` says where the bounds come from."""

    lo: float
    hi: float
    values: tuple[float, ...] = ()
    source: str = ""

    def admits(self, value: float) -> bool:
        """True for a value inside the range (never for NaN)."""
        return self.lo <= value <= self.hi and (not self.values or value in self.values)

    def describe(self) -> str:
        """Short, for a 50-character STATUSTEXT: ``0.01..0.5`` or ``0/1``."""
        if not self.values:
            return f"{self.lo:g}..{self.hi:g}"
        runs: list[list[float]] = []  # consecutive integers as "a..b": "0/3..32"
        for v in sorted(self.values):
            if runs and v == runs[-1][1] + 1 and v.is_integer():
                runs[-1][1] = v
            else:
                runs.append([v, v])
        return "/".join(f"{a:g}" if a == b else f"{a:g}{'/' if b == a + 1 else '..'}{b:g}"
                        for a, b in runs)


def read_ranges(path: Path, known: Iterable[str]) -> dict[str, Range]:
    """Read a ranges table (``name,min,max,values,source``; ``#`` lines are comments).

    Every name in ``known`` must have a line and every line a known name: a parameter without
    a range is exactly the hole the table closes, so a gap is an error, not a default.
    """
    known = set(known)
    rows = [line for line in path.read_text().splitlines() if not line.startswith("#")]
    ranges: dict[str, Range] = {}
    for row in csv.DictReader(rows):
        name = row["name"].strip().upper()
        where = f"{path}: {name}"
        if name not in known or name in ranges:
            raise ValueError(f"{where}: unknown or repeated parameter")
        rng = Range(float(row["min"]), float(row["max"]),
                    tuple(float(v) for v in (row["values"] or "").split()),
                    (row["source"] or "").strip())
        if not (rng.lo <= rng.hi and rng.source) or any(not rng.admits(v) for v in rng.values):
            raise ValueError(f"{where}: needs min <= max, values inside them, and a source")
        ranges[name] = rng
    missing = known - set(ranges)
    if missing:
        raise ValueError(f"{path}: no range for {sorted(missing)}")
    return ranges


RANGES: dict[str, Range] = read_ranges(RANGES_FILE, SPECS)


def check_range(name: str, value: float) -> None:
    """Raise ValueError if ``value`` is outside ``name``'s range; the message starts with the
    name and fits a STATUSTEXT after "Param write denied: "."""
    rng = RANGES[name]
    if not rng.admits(value):
        raise ValueError(f"{name} not in {rng.describe()}")


def _parm_lines(text: str, source: str) -> Iterator[tuple[int, str, float]]:
    """``(line number, NAME, value)`` of each setting in ``.parm`` text, syntax checked."""
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        fields = line.replace(",", " ").split()
        if len(fields) != 2:
            raise ValueError(f"{source}:{lineno}: expected 'NAME VALUE', got {raw.strip()!r}")
        name, value = fields[0].upper(), fields[1]
        if name not in SPECS:
            raise ValueError(f"{source}:{lineno}: unknown parameter {name!r}")
        try:
            number = float(value)
        except ValueError:
            raise ValueError(f"{source}:{lineno}: {name} value {value!r} is not a number") from None
        yield lineno, name, number


def parse_parm(text: str, source: str = "<string>") -> dict[str, float]:
    """Parse ArduPilot ``.parm`` text: ``NAME VALUE`` or ``NAME,VALUE`` per line, ``#`` comments.

    Unknown names are an error rather than ignored: a misspelt gain would otherwise silently
    leave the default in place. Syntax only: :func:`load_params` also checks the ranges.
    """
    return {name: value for _, name, value in _parm_lines(text, source)}


def _read_checked(path: Path) -> dict[str, float]:
    """A ``.parm`` file's settings, each inside its range; an error names the line."""
    values: dict[str, float] = {}
    for lineno, name, value in _parm_lines(path.read_text(), str(path)):
        rng = RANGES[name]
        if not rng.admits(value):
            raise ValueError(f"{path}:{lineno}: {name} {value:g} outside {rng.describe()} "
                             f"({rng.source})")
        values[name] = value
    return values


def param_file(name_or_path: str | Path) -> Path:
    """A parameter set by name (``"quad450-unshaped"``: a ``.parm`` beside the default) or path.

    Names let a checkpoint say which airframe it was trained on without a machine path.
    """
    p = Path(name_or_path)
    if p.suffix != ".parm" and (PARAMS_DIR / f"{p.name}.parm").is_file() and p.name == str(p):
        return PARAMS_DIR / f"{p.name}.parm"
    if not p.is_file():
        names = ", ".join(sorted(f.stem for f in PARAMS_DIR.glob("*.parm")))
        raise ValueError(f"{name_or_path}: no such parameter set; choose one of {names} or "
                         "give a path to a .parm file")
    return p


def load_params(path: str | Path | None = None) -> dict[str, float]:
    """Load a parameter set (a name or a file; default: the quad450 file) over the defaults.

    The default file defines every parameter; a user file only needs the ones it changes.
    Values are in ArduPilot units, as written; use :func:`to_si` to convert.
    """
    params = _read_checked(DEFAULT_PARAM_FILE)
    missing = set(SPECS) - set(params)
    if missing:
        raise ValueError(f"{DEFAULT_PARAM_FILE}: missing parameters {sorted(missing)}")
    path = None if path is None else param_file(path)
    if path is not None and Path(path).resolve() != DEFAULT_PARAM_FILE:
        params.update(_read_checked(Path(path)))
    return params


def to_si(name: str, value: float) -> float:
    """Value of parameter ``name`` in SI units."""
    return value * SPECS[name].to_si


def validate(params: dict[str, float]) -> None:
    """Reject values that cannot fly, with a message that names the parameter: each outside
    its range (ranges.csv), then the combinations no single range can express."""
    for name, value in params.items():
        check_range(name, value)
    rate = params["SIM_RATE_HZ"]
    ratio = params["BEE_CTRL_PERIOD"] * rate
    if ratio < 1 or abs(ratio - round(ratio)) > 1e-6:
        raise ValueError(
            f"BEE_CTRL_PERIOD={params['BEE_CTRL_PERIOD']} s is not a multiple of the physics "
            f"step 1/SIM_RATE_HZ={1.0 / rate:.6g} s"
        )
    if not 0.0 <= params["MOT_SPIN_ARM"] <= params["MOT_SPIN_MIN"] < params["MOT_THST_HOVER"] < 1:
        raise ValueError("need 0 <= MOT_SPIN_ARM <= MOT_SPIN_MIN < MOT_THST_HOVER < 1")
