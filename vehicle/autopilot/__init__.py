"""The simulated ArduCopter: a MAVLink 2 endpoint flying a ``vehicle.airframe.Quadrotor``.

Split as ArduPilot splits it: ``link`` (transport and signing), ``telemetry`` (what is sent
and when), ``modes`` (flight modes and their rules), ``setpoint`` (SET_POSITION_TARGET_*
parsing), ``commands`` (COMMAND_LONG/INT), ``params`` (the PARAM_* protocol), ``lockstep``
(waiting for the setpoint that answers a frame) and ``core`` (the autopilot that ties them).
"""

from vehicle.autopilot.core import DEFAULT_HOME, DEFAULT_URL, Autopilot, Mode, run

__all__ = ["DEFAULT_HOME", "DEFAULT_URL", "Autopilot", "Mode", "run"]
