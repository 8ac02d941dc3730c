"""The airframe: a JSBSim quadrotor model and an ArduCopter-style flight controller.

``Quadrotor`` is the vehicle (physics + controller) in SI units and the local NED frame;
``load_params`` reads the ArduPilot-format parameter file. The JSBSim model itself lives in
``aircraft/quad450`` and ``systems/`` below this package, in JSBSim's own layout, so
``jsbsim.FGFDMExec(root_dir=vehicle.ROOT_DIR)`` loads it without any of this code.
"""

from vehicle.controller import FlightController, Phase
from vehicle.fdm import FDM, MODEL, ROOT_DIR
from vehicle.params import DEFAULT_PARAM_FILE, load_params, to_si
from vehicle.quadrotor import Quadrotor, State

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
