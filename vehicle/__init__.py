"""The vehicle: ``airframe/`` (JSBSim physics + flight controller) and ``autopilot/`` (the
simulated ArduCopter that flies it over MAVLink), separated as ArduPilot separates its
``SIM_*`` physics from its ``AC_*`` control and ``GCS_*`` protocol.

The airframe's names are re-exported here (``from vehicle import Quadrotor``); the autopilot
is imported on its own (``from vehicle.autopilot import Autopilot``), so code that only flies
the airframe never loads pymavlink.
"""

from vehicle.airframe import (
    DEFAULT_PARAM_FILE,
    FDM,
    MODEL,
    ROOT_DIR,
    FlightController,
    Phase,
    Quadrotor,
    State,
    load_params,
    to_si,
)

__all__ = [
    "DEFAULT_PARAM_FILE",
    "FDM",
    "MODEL",
    "ROOT_DIR",
    "FlightController",
    "Phase",
    "Quadrotor",
    "State",
    "load_params",
    "to_si",
]
