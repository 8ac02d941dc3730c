"""PX4's start-up environment for our airframe: vehicle/airframe/px4-quad450.params as
PX4_PARAM_<NAME>=<VALUE> over airframe 10016 (none_iris).

Why an environment and not a parameter file PX4 loads: PX4's SITL start script (rcS) applies
every PX4_PARAM_* variable with ``param set`` right after the airframe's defaults, on every
boot, whatever its working directory holds from earlier runs; nothing of PX4's is changed or
copied. The parameter file stays data (``NAME VALUE`` lines with comments); this is the one
reader of it, used by the docs' commands and the benchmarks.

    env $(python -m bee_sitl.flight.px4_params) px4 -d -w RUN_DIR BUILD/etc
"""

from __future__ import annotations

import sys
from pathlib import Path

from vehicle.airframe import ROOT_DIR

PARAM_FILE = ROOT_DIR / "px4-quad450.params"
AUTOSTART = 10016  # none_iris: a quad X waiting for an external simulator on TCP 4560


def load(path: str | Path = PARAM_FILE) -> dict[str, str]:
    """NAME -> VALUE (as written) of a PX4 parameter file; ValueError naming the line on
    anything but a name and one number."""
    out: dict[str, str] = {}
    for n, raw in enumerate(Path(path).read_text().splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) != 2 or not parts[0].replace("_", "").isalnum():
            raise ValueError(f"{path}:{n}: expected 'NAME VALUE', got {raw.strip()!r}")
        try:
            float(parts[1])
        except ValueError:
            raise ValueError(f"{path}:{n}: {parts[0]}'s value {parts[1]!r} is not a number"
                             ) from None
        if parts[0] in out:
            raise ValueError(f"{path}:{n}: {parts[0]} set twice")
        out[parts[0]] = parts[1]
    return out


def environment(path: str | Path = PARAM_FILE, autostart: int = AUTOSTART) -> dict[str, str]:
    """The variables to start PX4's SITL with: PX4_SYS_AUTOSTART and one PX4_PARAM_<NAME>
    per parameter of ``path``."""
    return {"PX4_SYS_AUTOSTART": str(autostart),
            **{f"PX4_PARAM_{k}": v for k, v in load(path).items()}}


def main(argv: list[str] | None = None) -> int:
    """Print the environment, one NAME=VALUE a line (for ``env $(...)``); an argument names
    another parameter file."""
    args = sys.argv[1:] if argv is None else argv
    for k, v in environment(*args[:1]).items():
        print(f"{k}={v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
