"""What the autopilot tells its peers: ArduCopter's telemetry messages, built from a Report.

The messages carry ArduCopter's field conventions (ATTITUDE rates are body rates,
GLOBAL_POSITION_INT in 1e-7 degrees, millimetres and cm/s, SYS_STATUS's sensor bits as
``GCS::update_sensor_status_flags`` and ``GCS_Copter::update_vehicle_sensor_status_flags`` set
them, ...), built from a :class:`Report` the autopilot fills in once per control period when
something is due. When each is due is :mod:`vehicle.autopilot.streams` (ArduPilot's stream
groups and SRn_ rates, per peer, on simulation time: a run at 50x real time gets 50
heartbeats per wall second, each one simulated second apart, so every timestamp and rate a
client derives from the stream is true in the simulation's frame).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from vehicle.airframe.quadrotor import State
from vehicle.autopilot import params as parameters
from vehicle.autopilot.battery import Reading
from vehicle.autopilot.endpoints import Peer
from vehicle.autopilot.streams import KNOWN_MESSAGES, schedule_of

M = mavlink

WALL_HEARTBEAT_S = 1.0  # a peer never goes longer than this wall time without a HEARTBEAT

EARTH_RADIUS = 6378137.0  # m, WGS-84 equatorial radius (also the FDM's planet radius)

# AUTOPILOT_VERSION: the ArduCopter release whose GUIDED behaviour this mirrors, marked as a
# development build, with our name where ArduPilot puts its git hash.
ARDUCOPTER_VERSION = (4, 5, 0)
CUSTOM_VERSION = b"bee-sitl"
# ArduCopter's bits for what is implemented: mission, fence and rally upload/download
# (mission.py), MAVLink FTP (ftp.py); not SET_POSITION_TARGET_GLOBAL_INT, SET_ATTITUDE_TARGET,
# TERRAIN, FLIGHT_TERMINATION or COMPASS_CALIBRATION.
CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY | M.MAV_PROTOCOL_CAPABILITY_FTP)

# SYS_STATUS: the simulated sensors and controllers always there, working and healthy
# (ArduCopter: IMU, compass, baro, GPS with a 3-D fix, AHRS, rate/attitude/yaw control,
# propulsion). Motor outputs: present, enabled (no safety switch) and always healthy.
ALWAYS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
          | M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
          | M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_AHRS
          | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
          | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
          | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | M.MAV_SYS_STATUS_SENSOR_PROPULSION)
# Position controllers: present always, enabled and healthy while they run (in the air).
POS_CONTROL = (M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
               | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL)
# Healthy though absent: no logging (not failed), no proximity sensor (none failed), no fence
# breach; ArduPilot sets these health bits whenever the thing has not failed.
NOT_FAILED = (M.MAV_SYS_STATUS_LOGGING | M.MAV_SYS_STATUS_SENSOR_PROXIMITY
              | M.MAV_SYS_STATUS_GEOFENCE)
FENCE_PRESENT_TYPES = 1 | 2 | 8  # AC_Fence::present(): alt max, circle, alt min (no polygon)

# GPS_RAW_INT as ArduPilot SITL's simulated u-blox reports it.
GPS_SATELLITES = 10
GPS_HDOP = 121  # cm (1.21)
GPS_VDOP = 200
GPS_ACCURACY_MM = 300  # SIM_GPS_ACC 0.3 m, horizontal and vertical

# POSITION_TARGET_LOCAL_NED as we fly GUIDED: horizontal velocity, a height (z), a yaw.
TARGET_TYPE_MASK = (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
                    | M.POSITION_TARGET_TYPEMASK_AX_IGNORE | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
                    | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
                    | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)

DEFAULT_VALUES = MappingProxyType({n: s.default for n, s in parameters.SPECS.items()})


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
    throttle: float = 0.0  # collective throttle 0..1 (ArduCopter's motors->get_throttle())
    battery: Reading | None = None  # None: no battery monitor (BATT_MONITOR 0)
    params: Mapping[str, float] = field(default_factory=lambda: DEFAULT_VALUES)  # own values
    epoch: float = 0.0  # UNIX time of time 0 (SYSTEM_TIME's clock)
    mission_current: mavlink.MAVLink_message | None = None  # built by vehicle.autopilot.mission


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


def sensor_flags(r: Report) -> tuple[int, int, int]:
    """SYS_STATUS's (present, enabled, health) bits by ArduPilot's rules, for our sensors.

    Beyond the ALWAYS set: position controllers enabled and healthy in the air; the battery
    present always, enabled and healthy with a monitor (BATT_MONITOR); the pre-arm check
    present always, enabled when ARMING_CHECK is non-zero and then healthy (the simulated
    sensors pass every check; ArduPilot: "armed or checks passing"); the geofence present for
    FENCE_TYPE's altitude/circle bits, never enabled (nothing is enforced), healthy (never
    breached); terrain all three with TERRAIN_ENABLE (ArduCopter without terrain data).
    """
    p = r.params
    present, enabled, health = ALWAYS | POS_CONTROL, ALWAYS, ALWAYS | NOT_FAILED
    armed = r.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    if armed and r.landed_state != M.MAV_LANDED_STATE_ON_GROUND:
        enabled |= POS_CONTROL
        health |= POS_CONTROL
    present |= M.MAV_SYS_STATUS_SENSOR_BATTERY | M.MAV_SYS_STATUS_PREARM_CHECK
    health |= M.MAV_SYS_STATUS_SENSOR_BATTERY  # AP_BattMonitor::healthy(), true with no pack
    if r.battery is not None:
        enabled |= M.MAV_SYS_STATUS_SENSOR_BATTERY
    if p.get("ARMING_CHECK", 1) != 0:
        enabled |= M.MAV_SYS_STATUS_PREARM_CHECK
        health |= M.MAV_SYS_STATUS_PREARM_CHECK
    if int(p.get("FENCE_TYPE", 7)) & FENCE_PRESENT_TYPES:
        present |= M.MAV_SYS_STATUS_GEOFENCE
    if p.get("TERRAIN_ENABLE", 1) != 0:
        present |= M.MAV_SYS_STATUS_TERRAIN
        enabled |= M.MAV_SYS_STATUS_TERRAIN
        health |= M.MAV_SYS_STATUS_TERRAIN
    return present, enabled, health


def sys_status(r: Report) -> mavlink.MAVLink_message:
    """SYS_STATUS: sensor bits (:func:`sensor_flags`), battery voltage (mV), current (cA) and
    remaining (%) as ArduPilot's send_sys_status fills them (0 mV, -1, -1 without a monitor)."""
    present, enabled, health = sensor_flags(r)
    b = r.battery
    if b is None:
        mv, ca, pct = 0, -1, -1
    else:
        mv, ca, pct = min(int(b.voltage * 1000.0), 0xFFFF), _int(b.current * 100.0, 16), \
            b.remaining_pct
    return M.MAVLink_sys_status_message(present, enabled, health, 0, mv, ca, pct,
                                        0, 0, 0, 0, 0, 0)


def gps_raw_int(r: Report) -> mavlink.MAVLink_message:
    """GPS_RAW_INT: a 3-D fix at the vehicle, mapped around ``home`` like GLOBAL_POSITION_INT;
    ground speed and course from the NED velocity; SITL's satellites, DOPs and accuracies."""
    x, y, z = r.state.position
    lat, lon, alt = ned_to_geodetic(r.home, x, y, z)
    vn, ve, _ = r.state.velocity
    speed = math.hypot(vn, ve)
    cog = round(math.degrees(math.atan2(ve, vn)) % 360.0 * 100.0) % 36000
    return M.MAVLink_gps_raw_int_message(
        round(r.time * 1e6), M.GPS_FIX_TYPE_3D_FIX, _int(lat * 1e7), _int(lon * 1e7),
        _int(alt * 1000.0), GPS_HDOP, GPS_VDOP, min(_int(speed * 100.0), 0xFFFE), cog,
        GPS_SATELLITES, 0, GPS_ACCURACY_MM, GPS_ACCURACY_MM, 0, 0, 0)


def vfr_hud(r: Report) -> mavlink.MAVLink_message:
    """VFR_HUD as ArduCopter: airspeed = ground speed (no airspeed sensor), heading whole
    degrees 0..359, throttle % of the collective, alt m AMSL, climb m/s up."""
    vn, ve, vd = r.state.velocity
    speed = math.hypot(vn, ve)
    heading = int(math.degrees(r.state.euler[2]) % 360.0)
    alt = r.home[2] - float(r.state.position[2])
    throttle = abs(int(r.throttle * 100.0)) if math.isfinite(r.throttle) else 0  # truncated
    return M.MAVLink_vfr_hud_message(speed, speed, heading, min(throttle, 0x7FFF), alt, -vd)


def battery_status(r: Report) -> mavlink.MAVLink_message | None:
    """BATTERY_STATUS of the pack (ArduPilot's layout without cell voltages: the pack voltage
    in the first cell, the others UINT16_MAX); none without a monitor."""
    b = r.battery
    if b is None:
        return None
    cells = [min(int(b.voltage * 1000.0), 0xFFFE)] + [0xFFFF] * 9
    return M.MAVLink_battery_status_message(
        0, M.MAV_BATTERY_FUNCTION_UNKNOWN, M.MAV_BATTERY_TYPE_UNKNOWN, 0x7FFF, cells,
        _int(b.current * 100.0, 16), int(b.consumed_mah), int(b.consumed_wh * 36.0),
        b.remaining_pct, 0, M.MAV_BATTERY_CHARGE_STATE_OK, [0] * 4, 0, 0)


def system_time(r: Report) -> mavlink.MAVLink_message:
    """SYSTEM_TIME: UNIX time on the simulation's clock (the wall time at the start plus
    simulated time) and time since boot."""
    return M.MAVLink_system_time_message(round((r.epoch + r.time) * 1e6), _ms(r.time))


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
    M.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int,
    M.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: system_time,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: lambda r: r.mission_current,
}
assert set(BUILDERS) == KNOWN_MESSAGES  # streams.py lists each one in its group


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


# --- sending: what is due per peer, the wall-clock heartbeat, home on arming ----------------
def _put(peer: Peer, msg_id: int, msg: mavlink.MAVLink_message | None,
         now_wall: float | None = None) -> None:
    if msg is not None:
        peer.send(msg)
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
            peer.data["heartbeat_wall"] = time.monotonic() if now_wall is None else now_wall


def send(peer: Peer, msg_id: int, report: Report) -> None:
    """Send one message now (MAV_CMD_REQUEST_MESSAGE), whatever its schedule."""
    _put(peer, msg_id, BUILDERS[msg_id](report))


def send_due(peers: list[Peer], now: float, report: Callable[[], Report],
             armed: bool = False) -> None:
    """Send each peer what its schedule has due at ``now``; ``report`` is asked at most once
    and each message built once for all peers. ``armed``: the vehicle is armed; on arming a
    peer also gets HOME_POSITION (ArduCopter sets home when it arms and sends it to all)."""
    made: Report | None = None
    built: dict[int, mavlink.MAVLink_message | None] = {}
    now_wall = time.monotonic()
    for peer in peers:
        due = schedule_of(peer).pop_due(now)
        was = peer.data.setdefault("armed", armed)  # a new peer: no arming seen yet
        if armed != was:
            peer.data["armed"] = armed
            if armed and M.MAVLINK_MSG_ID_HOME_POSITION not in due:
                due.append(M.MAVLINK_MSG_ID_HOME_POSITION)
        for msg_id in due:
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
        if now_wall - peer.data.get("heartbeat_wall", -math.inf) >= WALL_HEARTBEAT_S:
            msg = msg or heartbeat(report())
            _put(peer, M.MAVLINK_MSG_ID_HEARTBEAT, msg, now_wall)
