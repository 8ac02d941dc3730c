"""What the autopilot tells its peers: ArduCopter's telemetry messages and when each is due.

The messages carry ArduCopter's field conventions (ATTITUDE rates are body rates,
GLOBAL_POSITION_INT in 1e-7 degrees, millimetres and cm/s, ...), built from a
:class:`Report` the autopilot fills in once per control period when something is due.

Scheduling is per peer, as ArduPilot keeps message intervals per channel (a ground station's
MAV_CMD_SET_MESSAGE_INTERVAL does not change what the onboard client receives), and runs on
the autopilot's clock, which is simulation time: a run at 50x real time gets 50 heartbeats
per wall second, each one simulated second apart, so every timestamp and rate a client derives
from the stream is true in the simulation's frame.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from vehicle.airframe.quadrotor import State
from vehicle.autopilot.endpoints import Peer

M = mavlink

# Default intervals in seconds of simulation time (ArduCopter's stream groups at the rates a
# ground station usually asks for). Messages not listed are sent only on request.
DEFAULT_INTERVALS: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 0.1,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.1,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.1,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 0.25,
}
ON_REQUEST = (M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, M.MAVLINK_MSG_ID_HOME_POSITION)
KNOWN_MESSAGES = frozenset(DEFAULT_INTERVALS) | frozenset(ON_REQUEST)

WALL_HEARTBEAT_S = 1.0  # a peer never goes longer than this wall time without a HEARTBEAT

EARTH_RADIUS = 6378137.0  # m, WGS-84 equatorial radius (also the FDM's planet radius)

# AUTOPILOT_VERSION: the ArduCopter release whose GUIDED behaviour this mirrors, marked as a
# development build, with our name where ArduPilot puts its git hash.
ARDUCOPTER_VERSION = (4, 5, 0)
CUSTOM_VERSION = b"bee-sitl"
CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2)

# SYS_STATUS: the (perfect, simulated) sensors and the controllers that run.
SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
           | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
           | M.MAV_SYS_STATUS_AHRS)

# POSITION_TARGET_LOCAL_NED as we fly GUIDED: horizontal velocity, a height (z), a yaw.
TARGET_TYPE_MASK = (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
                    | M.POSITION_TARGET_TYPEMASK_AX_IGNORE | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
                    | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                    | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)


@dataclass(frozen=True, slots=True)
class Report:
    """What the telemetry needs to know about the autopilot at one instant."""

    time: float  # s on the autopilot's (simulation) clock, since it started
    state: State
    custom_mode: int  # ArduCopter mode number
    base_mode: int  # MAV_MODE_FLAG bits
    system_status: int  # MAV_STATE
    landed_state: int  # MAV_LANDED_STATE
    home: tuple[float, float, float]  # geodetic lat (deg), lon (deg), alt (m AMSL) of NED 0,0,0
    # GUIDED only: (vn, ve, vd, z, yaw) being flown: NED velocity m/s, z = -height m, yaw rad
    target: tuple[float, float, float, float, float] | None


def ned_to_geodetic(home: tuple[float, float, float], north: float, east: float,
                    down: float) -> tuple[float, float, float]:
    """Latitude, longitude (deg) and altitude (m AMSL) of a local NED point, flat-earth.

    The local frame spans a tunnel (~100 m), where the flat-earth error is far below a
    millimetre; the FDM uses the same tangent-plane mapping.
    """
    lat0 = math.radians(home[0])
    lat = home[0] + math.degrees(north / EARTH_RADIUS)
    lon = home[1] + math.degrees(east / (EARTH_RADIUS * math.cos(lat0)))
    return lat, lon, home[2] - down


def _int(x: float, bits: int = 32) -> int:
    """A signed integer field: rounded, clamped to its range, 0 for NaN (a diverged state must
    not stop the telemetry, let alone the simulation)."""
    if not math.isfinite(x):
        return 0
    top = (1 << (bits - 1)) - 1
    return max(-top - 1, min(top, round(x)))


def _ms(t: float) -> int:
    return int(t * 1000.0) & 0xFFFFFFFF


def heartbeat(r: Report) -> mavlink.MAVLink_message:
    """HEARTBEAT as ArduCopter sends it: quadrotor, ArduPilot, custom mode = mode number."""
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                       r.base_mode, r.custom_mode, r.system_status, 3)


def sys_status(r: Report) -> mavlink.MAVLink_message:
    """SYS_STATUS: all simulated sensors present and healthy; no battery model (values unknown)."""
    return M.MAVLink_sys_status_message(SENSORS, SENSORS, SENSORS, 0, 0xFFFF, -1, -1,
                                        0, 0, 0, 0, 0, 0)


def attitude(r: Report) -> mavlink.MAVLink_message:
    """ATTITUDE: Euler angles (rad) and body rates (rad/s, as ArduPilot sends its gyro)."""
    roll, pitch, yaw = r.state.euler
    p, q, rr = r.state.body_rates
    return M.MAVLink_attitude_message(_ms(r.time), roll, pitch, yaw, p, q, rr)


def local_position(r: Report) -> mavlink.MAVLink_message:
    """LOCAL_POSITION_NED: the simulation's NED frame (the tunnel's), CG position and velocity."""
    x, y, z = r.state.position
    vx, vy, vz = r.state.velocity
    return M.MAVLink_local_position_ned_message(_ms(r.time), x, y, z, vx, vy, vz)


def global_position(r: Report) -> mavlink.MAVLink_message:
    """GLOBAL_POSITION_INT: NED position mapped around ``home``; relative_alt above the floor."""
    x, y, z = r.state.position
    lat, lon, alt = ned_to_geodetic(r.home, x, y, z)
    vx, vy, vz = r.state.velocity
    hdg = _int(math.degrees(r.state.euler[2]) * 100.0) % 36000
    return M.MAVLink_global_position_int_message(
        _ms(r.time), _int(lat * 1e7), _int(lon * 1e7), _int(alt * 1000.0), _int(-z * 1000.0),
        _int(vx * 100.0, 16), _int(vy * 100.0, 16), _int(vz * 100.0, 16), hdg)


def position_target(r: Report) -> mavlink.MAVLink_message | None:
    """POSITION_TARGET_LOCAL_NED: what GUIDED is flying; ArduCopter sends it in GUIDED only."""
    if r.target is None:
        return None
    vn, ve, vd, z, yaw = r.target
    return M.MAVLink_position_target_local_ned_message(
        _ms(r.time), M.MAV_FRAME_LOCAL_NED, TARGET_TYPE_MASK, 0.0, 0.0, z, vn, ve, vd,
        0.0, 0.0, 0.0, yaw, 0.0)


def extended_sys_state(r: Report) -> mavlink.MAVLink_message:
    """EXTENDED_SYS_STATE: landed state (on ground, taking off, in air, landing)."""
    return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, r.landed_state)


def autopilot_version(r: Report) -> mavlink.MAVLink_message:
    """AUTOPILOT_VERSION: capabilities we implement, ArduCopter version we mirror."""
    major, minor, patch = ARDUCOPTER_VERSION
    version = (major << 24) | (minor << 16) | (patch << 8) | M.FIRMWARE_VERSION_TYPE_DEV
    custom = list(CUSTOM_VERSION.ljust(8, b"\0")[:8])
    return M.MAVLink_autopilot_version_message(CAPABILITIES, version, 0, 0, 0, custom,
                                               [0] * 8, [0] * 8, 0, 0, 0, [0] * 18)


def home_position(r: Report) -> mavlink.MAVLink_message:
    """HOME_POSITION: the NED origin on the floor; orientation unknown (NaN, as ArduPilot)."""
    lat, lon, alt = r.home
    nan = float("nan")
    return M.MAVLink_home_position_message(_int(lat * 1e7), _int(lon * 1e7),
                                           _int(alt * 1000.0), 0.0, 0.0, 0.0,
                                           [nan] * 4, 0.0, 0.0, 0.0, round(r.time * 1e6))


BUILDERS = {
    M.MAVLINK_MSG_ID_HEARTBEAT: heartbeat,
    M.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    M.MAVLINK_MSG_ID_ATTITUDE: attitude,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: position_target,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: autopilot_version,
    M.MAVLINK_MSG_ID_HOME_POSITION: home_position,
}
assert set(BUILDERS) == KNOWN_MESSAGES


STATUSTEXT_LEN = 50  # characters one STATUSTEXT holds


def statustext(severity: int, text: str, text_id: int) -> list[mavlink.MAVLink_message]:
    """STATUSTEXT: one message, or MAVLink 2 chunks (``id`` = ``text_id``, ``chunk_seq`` 0, 1,
    ...) for a longer text, as ArduPilot sends them; clients that ignore chunking show the
    first 50 characters."""
    data = text.encode("utf-8", "replace")
    if len(data) <= STATUSTEXT_LEN:
        return [M.MAVLink_statustext_message(severity, data, 0, 0)]
    parts = [data[i:i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)]
    return [M.MAVLink_statustext_message(severity, part, text_id, seq)
            for seq, part in enumerate(parts)]


class Schedule:
    """One peer's message intervals and due times, on the autopilot's clock."""

    def __init__(self, now: float) -> None:
        self.interval = dict(DEFAULT_INTERVALS)
        self.due = dict.fromkeys(self.interval, now)  # everything goes out at the first chance

    def pop_due(self, now: float) -> list[int]:
        """Message ids due at ``now``; each is rescheduled one interval later (no bursts after
        a long step: a message that fell behind is sent once and re-phased)."""
        out = []
        for msg_id, interval in self.interval.items():
            due = self.due.get(msg_id)
            if interval > 0.0 and due is not None and now >= due - 1e-9:
                out.append(msg_id)
                nxt = due + interval
                self.due[msg_id] = nxt if nxt > now + 1e-9 else now + interval
        return out

    def set_interval(self, msg_id: int, interval_us: float, now: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL with ArduPilot's rules; returns the MAV_RESULT.

        0 restores the default, -1 stops the message, intervals are kept within 1 ms..60 s.
        """
        if msg_id not in KNOWN_MESSAGES or not math.isfinite(interval_us):
            return M.MAV_RESULT_DENIED
        if interval_us == 0:
            seconds = DEFAULT_INTERVALS.get(msg_id, 0.0)
        elif interval_us < 0:
            seconds = 0.0
        else:
            seconds = min(max(interval_us * 1e-6, 0.001), 60.0)
        self.interval[msg_id] = seconds
        self.due[msg_id] = now
        return M.MAV_RESULT_ACCEPTED

    def interval_us(self, msg_id: int) -> int:
        """Current interval for MESSAGE_INTERVAL: microseconds, -1 when not streamed."""
        seconds = self.interval.get(msg_id, 0.0)
        return round(seconds * 1e6) if seconds > 0.0 else -1


# --- per peer: its schedule and its wall-clock heartbeat ----------------------------------
def greet(peer: Peer, now: float) -> None:
    """A new peer: the default schedule from ``now``, and a HEARTBEAT at the first chance."""
    peer.data["schedule"] = Schedule(now)
    peer.data["heartbeat_wall"] = -math.inf  # first keepalive or step greets it at once


def schedule_of(peer: Peer) -> Schedule:
    """The peer's message intervals (MAV_CMD_SET/GET_MESSAGE_INTERVAL act on these)."""
    return peer.data["schedule"]


def _put(peer: Peer, msg_id: int, msg: mavlink.MAVLink_message | None,
         now_wall: float | None = None) -> None:
    if msg is not None:
        peer.send(msg)
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
            peer.data["heartbeat_wall"] = time.monotonic() if now_wall is None else now_wall


def send(peer: Peer, msg_id: int, report: Report) -> None:
    """Send one message now (MAV_CMD_REQUEST_MESSAGE), whatever its schedule."""
    _put(peer, msg_id, BUILDERS[msg_id](report))


def send_due(peers: list[Peer], now: float, report: Callable[[], Report]) -> None:
    """Send each peer what its schedule has due at ``now``; ``report`` is asked at most once
    and each message built once for all peers."""
    made: Report | None = None
    built: dict[int, mavlink.MAVLink_message | None] = {}
    now_wall = time.monotonic()
    for peer in peers:
        for msg_id in schedule_of(peer).pop_due(now):
            if msg_id not in built:
                made = made or report()
                built[msg_id] = BUILDERS[msg_id](made)
            _put(peer, msg_id, built[msg_id], now_wall)


def send_wall_heartbeats(peers: list[Peer], report: Callable[[], Report]) -> None:
    """A HEARTBEAT to each peer that has had none for WALL_HEARTBEAT_S of wall time, so a
    client finds a live vehicle while simulated time stands still."""
    now_wall = time.monotonic()
    msg = None
    for peer in peers:
        if now_wall - peer.data["heartbeat_wall"] >= WALL_HEARTBEAT_S:
            msg = msg or heartbeat(report())
            _put(peer, M.MAVLINK_MSG_ID_HEARTBEAT, msg, now_wall)
