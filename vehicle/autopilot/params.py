"""The MAVLink parameter protocol over the vehicle's ArduPilot-named parameters.

PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET as ArduPilot answers them (REAL32
values, indices in name order, a refused write said in a STATUSTEXT and answered with the
value that stays), so a ground station's parameter screen works unchanged. The parameters
themselves, their units and limits, belong to the airframe (``vehicle.airframe.params``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from vehicle.airframe.quadrotor import Quadrotor
from vehicle.autopilot.endpoints import Peer

log = logging.getLogger(__name__)

M = mavlink

MESSAGES = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"})


def entries(quad: Quadrotor) -> list[tuple[str, float, int]]:
    """Every parameter as (name, value, MAV_PARAM_TYPE), in index order: the one listing the
    PARAM_* protocol and MAVLink FTP's ``@PARAM/param.pck`` both serve."""
    values = quad.params
    return [(name, values[name], M.MAV_PARAM_TYPE_REAL32) for name in sorted(values)]


def _value(quad: Quadrotor, name: str, names: list[str]) -> mavlink.MAVLink_message:
    return M.MAVLink_param_value_message(name.encode("ascii"), quad.params[name],
                                         M.MAV_PARAM_TYPE_REAL32, len(names), names.index(name))


def handle(msg: mavlink.MAVLink_message, peer: Peer, quad: Quadrotor,
           say: Callable[[int, str], None],
           broadcast: Callable[[mavlink.MAVLink_message], None]) -> None:
    """One PARAM_* message (already known to be for us), answered as ArduPilot does.

    ``say(severity, text)`` sends a STATUSTEXT; ``broadcast`` sends to every peer (a value
    that changed is news to every ground station, not just the one that wrote it).
    """
    names = sorted(quad.params)
    kind = msg.get_type()
    if kind == "PARAM_REQUEST_LIST":
        for name in names:
            peer.send(_value(quad, name, names))
        return
    if kind == "PARAM_REQUEST_READ":
        if msg.param_index >= 0:
            if msg.param_index >= len(names):
                say(M.MAV_SEVERITY_WARNING, f"Unknown parameter index {msg.param_index}")
                return
            name = names[msg.param_index]
        else:
            name = msg.param_id.upper()
            if name not in names:
                say(M.MAV_SEVERITY_WARNING, f"Unknown parameter {name}")
                return
        peer.send(_value(quad, name, names))
        return
    name = msg.param_id.upper()  # PARAM_SET
    if name not in names:
        say(M.MAV_SEVERITY_WARNING, f"Param write failed: unknown {name}")
        return
    try:
        quad.set_param(name, float(msg.param_value))
    except (ValueError, KeyError) as e:
        # ArduPilot: refuse, say why, and send the value that stays
        say(M.MAV_SEVERITY_WARNING, f"Param write denied: {e}")
        peer.send(_value(quad, name, names))
        return
    log.info("parameter %s = %g", name, quad.params[name])
    broadcast(_value(quad, name, names))
