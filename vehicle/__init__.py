"""The vehicle: a JSBSim quadrotor (``airframe``) and the ArduCopter that flies it (``autopilot``).

The two are separated as ArduPilot separates its ``SIM_*`` physics and ``AC_*`` control from
its ``GCS_*`` protocol: ``airframe`` never imports ``autopilot``, and nothing here imports
``bee_sitl`` or ``tunnels``.

The airframe's names are re-exported here (``from vehicle import Quadrotor``); the autopilot
is imported on its own (``from vehicle.autopilot import Autopilot``), so code that only flies
the airframe never loads pymavlink.
"""

from vehicle import airframe as _airframe
from vehicle.airframe import *  # noqa: F403  (the airframe's names, listed once: its __all__)

__all__ = [*_airframe.__all__]  # a list literal: griffe (the API reference) reads it
