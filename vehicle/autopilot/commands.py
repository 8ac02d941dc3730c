"""COMMAND_LONG / COMMAND_INT (and SET_MODE) handled with ArduCopter's results and rules.

One table, :data:`COMMANDS`, maps each MAV_CMD implemented to its handler, as ArduCopter's
``GCS_MAVLINK_Copter::handle_command_long_packet`` switches on the command; every other
command is answered MAV_RESULT_UNSUPPORTED. A handler acts on the autopilot's
:class:`~vehicle.autopilot.modes.Flight` and returns the MAV_RESULT the COMMAND_ACK carries;
what must follow the ACK (a requested message) is queued on the call.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from vehicle.airframe.controller import Phase
from vehicle.autopilot import telemetry as telem
from vehicle.autopilot.endpoints import Peer
from vehicle.autopilot.modes import ARMABLE, USER_TAKEOFF, Flight, Mode

M = mavlink

MESSAGES = frozenset({"COMMAND_LONG", "COMMAND_INT", "SET_MODE"})  # what :func:`handle` takes

FORCE_DISARM = 21196.0  # ArduPilot's magic param2 of MAV_CMD_COMPONENT_ARM_DISARM
_RELATIVE_ALT_FRAMES = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)


@dataclass(slots=True)
class Call:
    """One command being handled: the flight it acts on, who sent it, the autopilot's clock
    and telemetry report, its seven parameters (COMMAND_INT's x, y as floats), its frame
    (COMMAND_INT only) and what to send once the ACK is out."""

    flight: Flight
    peer: Peer
    now: float
    report: Callable[[], telem.Report]
    params: tuple[float, ...] = ()
    frame: int | None = None
    after_ack: list[Callable[[], None]] = field(default_factory=list)


def _set_mode(call: Call) -> int:
    base_mode, custom_mode = call.params[:2]
    if not (math.isfinite(base_mode) and math.isfinite(custom_mode)):
        return M.MAV_RESULT_DENIED
    if not int(base_mode) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return M.MAV_RESULT_DENIED  # ArduPilot only takes custom (vehicle-specific) modes
    return _switch(call.flight, int(custom_mode))


def _switch(flight: Flight, number: int) -> int:
    return M.MAV_RESULT_ACCEPTED if flight.switch(number) else M.MAV_RESULT_FAILED


def _land(call: Call) -> int:
    return _switch(call.flight, Mode.LAND)  # ArduCopter: NAV_LAND = switch to LAND


def _rtl(call: Call) -> int:
    return _switch(call.flight, Mode.RTL)


def _loiter(call: Call) -> int:
    return _switch(call.flight, Mode.LOITER)


def _arm_disarm(call: Call) -> int:
    flight, p = call.flight, call.params
    quad = flight.quad
    if p[0] == 1.0:
        if quad.armed:
            return M.MAV_RESULT_ACCEPTED
        if flight.mode not in ARMABLE:
            flight.say(M.MAV_SEVERITY_CRITICAL, f"Arm: {flight.mode.name} mode not armable")
            return M.MAV_RESULT_FAILED
        if not quad.arm():
            flight.say(M.MAV_SEVERITY_CRITICAL, "Arm: vehicle not ready")
            return M.MAV_RESULT_FAILED
        flight.crashed = False
        return M.MAV_RESULT_ACCEPTED
    if p[0] == 0.0:
        if not quad.armed:
            return M.MAV_RESULT_ACCEPTED
        if quad.phase is not Phase.LANDED and p[1] != FORCE_DISARM:
            # ArduCopter refuses a GCS disarm in the air unless forced (param2 = 21196)
            flight.say(M.MAV_SEVERITY_WARNING, "Disarm: not landed (force: param2=21196)")
            return M.MAV_RESULT_FAILED
        quad.disarm()
        return M.MAV_RESULT_ACCEPTED
    return M.MAV_RESULT_UNSUPPORTED


def _takeoff(call: Call) -> int:
    if call.frame is not None and call.frame not in _RELATIVE_ALT_FRAMES:
        return M.MAV_RESULT_DENIED  # ArduCopter 4.5: COMMAND_INT takeoff needs a relative alt
    height = call.params[6]
    if not math.isfinite(height):
        return M.MAV_RESULT_DENIED
    flight = call.flight
    quad = flight.quad
    current = float(-quad.state.position[2])
    why = None
    if flight.mode not in USER_TAKEOFF:
        why = f"not in {flight.mode.name}"
    elif not quad.armed:
        why = "not armed"
    elif quad.phase is not Phase.LANDED:
        why = "already flying"
    elif height <= current:
        why = f"{height:.2f} m is not above {current:.2f} m"
    if why is not None:
        flight.say(M.MAV_SEVERITY_WARNING, f"Takeoff refused: {why}")
        return M.MAV_RESULT_FAILED  # ArduCopter: do_user_takeoff() false -> FAILED
    quad.takeoff(height)
    flight.guided.stop(height)
    return M.MAV_RESULT_ACCEPTED


def _condition_yaw(call: Call) -> int:
    angle, _rate, direction, relative = call.params[:4]
    if not (0.0 <= angle <= 360.0 and relative in (0.0, 1.0)):
        return M.MAV_RESULT_FAILED  # ArduCopter's parameter check
    flight = call.flight
    if not flight.following:
        flight.say(M.MAV_SEVERITY_WARNING, "CONDITION_YAW needs GUIDED in flight")
        return M.MAV_RESULT_FAILED
    if relative:
        sign = -1.0 if direction < 0 else 1.0
        yaw = flight.quad.yaw_target + sign * math.radians(angle)
    else:
        yaw = math.radians(angle)
    target = flight.guided
    flight.quad.set_velocity_target(target.vel, target.height, frame="ned", yaw=yaw)
    return M.MAV_RESULT_ACCEPTED


def _msg_id(value: float) -> int:
    return int(value) if math.isfinite(value) else -1


def _origin(report: telem.Report) -> mavlink.MAVLink_message:
    """GPS_GLOBAL_ORIGIN: the EKF origin, which is home here (the NED frame's origin)."""
    lat, lon, alt = report.home
    return M.MAVLink_gps_global_origin_message(round(lat * 1e7), round(lon * 1e7),
                                               round(alt * 1000.0), round(report.time * 1e6))


def _send(peer: Peer, msg_id: int, report: telem.Report) -> None:
    """One message now: from the telemetry, or GPS_GLOBAL_ORIGIN if the telemetry lacks it."""
    if msg_id in telem.KNOWN_MESSAGES:
        telem.send(peer, msg_id, report)
    else:
        peer.send(_origin(report))


def _send_after_ack(call: Call, msg_id: int) -> int:
    """Queue one message for after the ACK, built from the state at that moment."""
    if msg_id not in telem.KNOWN_MESSAGES and msg_id != M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
        return M.MAV_RESULT_FAILED
    peer, report = call.peer, call.report
    call.after_ack.append(lambda: _send(peer, msg_id, report()))
    return M.MAV_RESULT_ACCEPTED


def _request_message(call: Call) -> int:
    msg_id = _msg_id(call.params[0])
    if msg_id == M.MAVLINK_MSG_ID_MESSAGE_INTERVAL:  # ArduPilot: GET_MESSAGE_INTERVAL of param2
        return _get_message_interval(Call(call.flight, call.peer, call.now, call.report,
                                          call.params[1:]))
    return _send_after_ack(call, msg_id)


def _get_home_position(call: Call) -> int:
    """ArduPilot sends HOME_POSITION and GPS_GLOBAL_ORIGIN at once, then the ACK. Home is
    always set here (fixed at construction), so never FAILED."""
    report = call.report()
    _send(call.peer, M.MAVLINK_MSG_ID_HOME_POSITION, report)
    _send(call.peer, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, report)
    return M.MAV_RESULT_ACCEPTED


def _autopilot_capabilities(call: Call) -> int:
    if call.params[0] != 1.0:
        return M.MAV_RESULT_FAILED
    return _send_after_ack(call, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)


def _set_message_interval(call: Call) -> int:
    msg_id = _msg_id(call.params[0])
    result = telem.schedule_of(call.peer).set_interval(msg_id, call.params[1], call.now)
    if result == M.MAV_RESULT_DENIED:
        call.flight.say(M.MAV_SEVERITY_INFO, f"No ap_message for mavlink id ({msg_id})")
    return result


def _get_message_interval(call: Call) -> int:
    msg_id = _msg_id(call.params[0])
    if msg_id not in telem.KNOWN_MESSAGES:
        call.peer.send(M.MAVLink_message_interval_message(max(0, min(msg_id, 65535)), 0))
        return M.MAV_RESULT_FAILED
    interval = telem.schedule_of(call.peer).interval_us(msg_id)
    call.peer.send(M.MAVLink_message_interval_message(msg_id, interval))
    return M.MAV_RESULT_ACCEPTED


COMMANDS: dict[int, Callable[[Call], int]] = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: _arm_disarm,
    M.MAV_CMD_DO_SET_MODE: _set_mode,
    M.MAV_CMD_NAV_TAKEOFF: _takeoff,
    M.MAV_CMD_NAV_LAND: _land,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: _rtl,
    M.MAV_CMD_NAV_LOITER_UNLIM: _loiter,
    M.MAV_CMD_CONDITION_YAW: _condition_yaw,
    M.MAV_CMD_REQUEST_MESSAGE: _request_message,
    M.MAV_CMD_GET_HOME_POSITION: _get_home_position,
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _autopilot_capabilities,
    M.MAV_CMD_SET_MESSAGE_INTERVAL: _set_message_interval,
    M.MAV_CMD_GET_MESSAGE_INTERVAL: _get_message_interval,
}


def handle(msg: mavlink.MAVLink_message, peer: Peer, flight: Flight, now: float,
           report: Callable[[], telem.Report]) -> None:
    """One COMMAND_LONG, COMMAND_INT or SET_MODE (already known to be for us): act, ACK."""
    call = Call(flight, peer, now, report)
    kind = msg.get_type()
    if kind == "SET_MODE":  # as DO_SET_MODE; ArduPilot acks the *message*: command = its id, 11
        call.params = (float(msg.base_mode), float(msg.custom_mode))
        command, handler = M.MAVLINK_MSG_ID_SET_MODE, _set_mode
    else:
        if kind == "COMMAND_LONG":
            call.params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5,
                           msg.param6, msg.param7)
        else:  # COMMAND_INT: x and y are params 5 and 6, and it has a frame
            call.params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x),
                           float(msg.y), msg.z)
            call.frame = msg.frame
        command, handler = msg.command, COMMANDS.get(msg.command)
    result = M.MAV_RESULT_UNSUPPORTED if handler is None else handler(call)
    peer.send(M.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(),
                                            msg.get_srcComponent()))
    for send in call.after_ack:
        send()
