"""The simulated ArduCopter: a MAVLink 2 endpoint flying a ``vehicle.airframe.Quadrotor``.

Split as ArduPilot splits it: ``endpoints`` and ``link`` (sockets; codecs and signing),
``telemetry`` (what is sent), ``streams`` (when: stream groups, SRn_ rates, message
intervals), ``battery`` (the pack model behind SYS_STATUS and BATTERY_STATUS), ``modes``
(flight modes, their rules, GUIDED's target), ``setpoint`` (SET_POSITION_TARGET_LOCAL_NED
parsing, pure), ``commands`` (COMMAND_LONG/INT), ``params`` (the parameter store and the
PARAM_* protocol; ``autopilot.parm`` holds the autopilot's own parameters), ``mission`` and
``plans`` (the MISSION_* protocol; stored missions, fences and rally points), ``ftp`` (MAVLink
FTP: ``@PARAM/param.pck``), ``core`` (the autopilot that ties them) and ``lockstep`` (waiting
for the setpoint that answers a frame).
"""

from vehicle.autopilot.core import DEFAULT_HOME, Autopilot, run
from vehicle.autopilot.link import DEFAULT_CLIENT_URL, DEFAULT_URL
from vehicle.autopilot.modes import Mode

__all__ = ["DEFAULT_CLIENT_URL", "DEFAULT_HOME", "DEFAULT_URL", "Autopilot", "Mode", "run"]
