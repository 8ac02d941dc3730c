"""The airframe: the JSBSim quadrotor model and its ArduCopter-style flight controller.

``Quadrotor`` is the vehicle (physics + controller) in SI units and the local NED frame;
``load_params`` reads the ArduPilot-format parameter file. The JSBSim model lives beside this
file in JSBSim's own layout (``aircraft/quad450``, ``systems/``), so
``jsbsim.FGFDMExec(root_dir=str(vehicle.airframe.ROOT_DIR))`` loads it without any of this
code. Never imports ``vehicle.autopilot``: the airframe flies without MAVLink.
"""

from vehicle.airframe.controller import FlightController, Phase
from vehicle.airframe.fdm import FDM, MODEL, ROOT_DIR
from vehicle.airframe.params import DEFAULT_AIRFRAME, DEFAULT_PARAM_FILE, load_params, to_si
from vehicle.airframe.quadrotor import Quadrotor, State
from vehicle.airframe.wind import Wind

__all__ = [
    "DEFAULT_AIRFRAME",
    "DEFAULT_PARAM_FILE",
    "FDM",
    "MODEL",
    "ROOT_DIR",
    "FlightController",
    "Phase",
    "Quadrotor",
    "State",
    "Wind",
    "load_params",
    "to_si",
]
