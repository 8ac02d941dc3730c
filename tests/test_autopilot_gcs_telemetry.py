"""What a ground station sees: SYS_STATUS bits, GPS, HUD, battery, stream rates, parameters.

Real sockets, the simulation stepped in the test's thread (``Session`` of
test_autopilot_protocol.py), so every number is deterministic. Each expectation is derived by
hand from ArduPilot's rules (``GCS::update_sensor_status_flags``,
``GCS_Copter::update_vehicle_sensor_status_flags``, ``handle_request_data_stream``, the
stream tables of ``GCS_MAVLink_Parameters.cpp``) or from the battery model's stated numbers
(vehicle/autopilot/battery.py), not read back from the code under test.
"""

from __future__ import annotations

import math

import pytest
from pymavlink import mavutil
from test_autopilot_protocol import PERIOD, Session, connect, port_of, take_off

from vehicle import Quadrotor
from vehicle.autopilot import DEFAULT_HOME, Autopilot

pytestmark = pytest.mark.timeout(60)

M = mavutil.mavlink

# SYS_STATUS as ArduCopter sets it for this vehicle, bit by bit (the rule in brackets).
SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_AHRS)  # [present, enabled, healthy]
COPTER = (M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
          | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
          | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION | M.MAV_SYS_STATUS_SENSOR_PROPULSION
          | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)  # [always all three]
POS = M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
BATTERY, PREARM = M.MAV_SYS_STATUS_SENSOR_BATTERY, M.MAV_SYS_STATUS_PREARM_CHECK
FENCE, TERRAIN = M.MAV_SYS_STATUS_GEOFENCE, M.MAV_SYS_STATUS_TERRAIN
NOT_FAILED = M.MAV_SYS_STATUS_LOGGING | M.MAV_SYS_STATUS_SENSOR_PROXIMITY  # [health only]

HOVER_A = 0.5 + 4 * 12.0 * 0.375 ** 1.5  # battery.py: avionics + 4 motors at MOT_THST_HOVER


def streams(s: Session, *requests: tuple[int, int]) -> None:
    """REQUEST_DATA_STREAM (stream, Hz) from this client, then one period to handle it."""
    for stream, hz in requests:
        s.c.mav.request_data_stream_send(s.ap.system_id, 0, stream, hz, 1 if hz else 0)
    s.run(PERIOD)
    s.clear()


def count(s: Session, kind: str) -> int:
    return sum(m.get_type() == kind for m in s.log)


def param(s: Session, name: str):
    s.drain()
    s.cursor = len(s.log)  # the answer, not an earlier PARAM_VALUE
    s.c.mav.param_request_read_send(s.ap.system_id, 0, name.encode(), -1)
    return s.until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, 0.5)


def set_param(s: Session, name: str, value: float):
    s.drain()
    s.cursor = len(s.log)
    s.c.mav.param_set_send(s.ap.system_id, 0, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
    return s.until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, 0.5)


@pytest.fixture
def bare(ap):
    """A client of the ``ap`` fixture that has not asked for any stream."""
    s = connect(ap, streams=False)
    yield s
    s.c.close()


@pytest.fixture
def gcs(ap):
    """A client that asked for every group at 10 Hz (as MAVProxy does)."""
    s = connect(ap)
    yield s
    s.c.close()


# --- stream rates ------------------------------------------------------------------------

def test_a_new_peer_gets_only_the_heartbeat_as_from_arducopter(bare):
    s = bare  # ArduCopter's SR0_* default to 0: nothing is streamed until asked
    s.clear()
    s.run(3.0)
    assert {m.get_type() for m in s.log} == {"HEARTBEAT"} and 3 <= count(s, "HEARTBEAT") <= 4
    assert param(s, "SR0_EXTRA1").param_value == 0


def test_request_data_stream_changes_one_group_of_one_peer(bare):
    a = bare
    b = connect(a.ap, streams=False)
    try:
        streams(a, (M.MAV_DATA_STREAM_EXTRA1, 5))  # ATTITUDE every 1000 // 5 = 200 ms
        b.clear()
        a.run(4.0)
        b.drain()
        assert 20 <= count(a, "ATTITUDE") <= 21
        assert count(a, "VFR_HUD") == count(a, "SYS_STATUS") == 0  # other groups untouched
        assert count(b, "ATTITUDE") == 0  # the other peer is not affected
        a.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE)
        assert a.last("MESSAGE_INTERVAL").interval_us == 200_000
        streams(b, (M.MAV_DATA_STREAM_EXTRA3, 3))  # 1000 // 3 = 333 ms, whole ms as ArduPilot
        b.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_BATTERY_STATUS)
        assert b.last("MESSAGE_INTERVAL").interval_us == 333_000
        # interval 0 restores the peer's group rate; below -1 is DENIED (ArduPilot)
        b.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_SYSTEM_TIME, 1_000_000)
        b.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_SYSTEM_TIME, 0)
        b.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_SYSTEM_TIME)
        assert b.last("MESSAGE_INTERVAL").interval_us == 333_000
        ack = b.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_SYSTEM_TIME, -2)
        assert ack.result == M.MAV_RESULT_DENIED
        streams(a, (M.MAV_DATA_STREAM_EXTRA1, 0))  # start_stop 0 stops the group
        a.run(1.0)
        assert count(a, "ATTITUDE") == 0
        assert param(a, "SR0_EXTRA1").param_value == 0  # the channel default is unchanged
    finally:
        b.c.close()


def test_srn_parameters_rate_every_peer_of_their_channel_only():
    ap = Autopilot(Quadrotor(), url=["tcpin:127.0.0.1:0", "tcpin:127.0.0.1:0"])
    s0 = connect(ap, streams=False)
    c1 = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port_of(ap, 1)}", source_system=254)
    s1 = Session(ap, c1)
    try:
        assert s1.heartbeat() is not None
        assert param(s1, "SR1_POSITION").param_type == M.MAV_PARAM_TYPE_INT16  # one set per url
        set_param(s0, "SR1_POSITION", 2)  # GLOBAL_POSITION_INT, LOCAL_POSITION_NED at 2 Hz
        s0.clear()
        s1.clear()
        s1.run(5.0)
        s0.drain()
        assert 10 <= count(s1, "GLOBAL_POSITION_INT") <= 11
        assert 10 <= count(s1, "LOCAL_POSITION_NED") <= 11
        assert count(s0, "GLOBAL_POSITION_INT") == 0  # channel 0 keeps SR0_POSITION = 0
        late = Session(ap, mavutil.mavlink_connection(f"tcp:127.0.0.1:{port_of(ap, 1)}"))
        try:  # a peer joining channel 1 later starts from SR1_'s rates
            assert late.heartbeat() is not None
            late.clear()
            late.run(2.0)
            assert 4 <= count(late, "GLOBAL_POSITION_INT") <= 5
        finally:
            late.c.close()
    finally:
        s0.c.close()
        c1.close()
        ap.close()


def test_home_position_on_arming_and_at_the_interval_qgc_asks_for(bare):
    s = bare
    s.clear()
    s.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
    s.run(1.0)
    assert count(s, "HOME_POSITION") == 0  # not streamed by default, as ArduCopter
    s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    s.run(1.0)
    assert count(s, "HOME_POSITION") == 1  # ArduCopter sets home on arming and sends it
    for msg_id in (M.MAVLINK_MSG_ID_HOME_POSITION, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE):
        ack = s.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1_000_000)  # QGC's requests
        assert ack.result == M.MAV_RESULT_ACCEPTED
    s.clear()
    s.run(10.0)
    assert 10 <= count(s, "HOME_POSITION") <= 11  # QGC's watchdog wants one within 10 s
    assert 10 <= count(s, "EXTENDED_SYS_STATE") <= 11


# --- SYS_STATUS --------------------------------------------------------------------------------

def test_sys_status_bits_as_arducopter_sets_them(gcs):
    s = gcs
    s.run(0.2)
    st = s.last("SYS_STATUS")
    # position controllers present but idle on the ground; battery monitor (BATT_MONITOR 4),
    # pre-arm (ARMING_CHECK 1, checks pass), fence present (FENCE_TYPE 7 has alt and circle)
    # but not enabled, terrain (TERRAIN_ENABLE 1)
    present = SENSORS | COPTER | POS | BATTERY | PREARM | FENCE | TERRAIN
    enabled = SENSORS | COPTER | BATTERY | PREARM | TERRAIN
    assert st.onboard_control_sensors_present == present
    assert st.onboard_control_sensors_enabled == enabled
    assert st.onboard_control_sensors_health == enabled | FENCE | NOT_FAILED
    assert st.onboard_control_sensors_health & FENCE  # MAVProxy: no "fence breach"
    assert st.onboard_control_sensors_enabled & st.onboard_control_sensors_health & PREARM
    take_off(s)
    st = s.last("SYS_STATUS")  # in the air the position controllers run
    assert st.onboard_control_sensors_enabled == enabled | POS
    assert st.onboard_control_sensors_health == enabled | POS | FENCE | NOT_FAILED


def test_sys_status_follows_arming_check_fence_type_and_batt_monitor(gcs):
    s = gcs
    for name, value in (("ARMING_CHECK", 0), ("FENCE_TYPE", 4), ("BATT_MONITOR", 0)):
        assert set_param(s, name, value).param_value == value
    s.clear()
    s.run(0.5)
    st = s.last("SYS_STATUS")
    # no checks: pre-arm present only; a polygon fence with no points is not present (but
    # healthy); no monitor: the battery present, not enabled, healthy (AP_BattMonitor::healthy()
    # is true with no pack), and no readings
    assert st.onboard_control_sensors_present == SENSORS | COPTER | POS | BATTERY | PREARM \
        | TERRAIN
    assert st.onboard_control_sensors_enabled == SENSORS | COPTER | TERRAIN
    assert st.onboard_control_sensors_health == SENSORS | COPTER | TERRAIN | FENCE | NOT_FAILED \
        | BATTERY
    assert (st.voltage_battery, st.current_battery, st.battery_remaining) == (0, -1, -1)
    assert count(s, "BATTERY_STATUS") == 0


# --- position, HUD ------------------------------------------------------------------------------

def test_gps_raw_int_maps_the_position_around_the_configured_home():
    ap = Autopilot(Quadrotor(), url="tcpin:127.0.0.1:0", home=(47.0, 8.0, 500.0))
    s = connect(ap)
    try:
        ap.reset(position=(100.0, 50.0, -2.0))  # 100 m north, 50 m east, 2 m up: hovering
        s.clear()
        s.run(1.0)
        gps = s.last("GPS_RAW_INT")
        # lat = 47 + deg(100 / 6378137) = 47.00089832; lon = 8 + deg(50 / (6378137 cos 47))
        # = 8.00065859 (flat earth, WGS-84 radius); alt = 500 + 2 m
        assert (gps.lat, gps.lon) == (470008983, 80006586)
        assert gps.alt == pytest.approx(502_000, abs=5)
        assert gps.fix_type == M.GPS_FIX_TYPE_3D_FIX and gps.satellites_visible == 10
        assert (gps.eph, gps.epv) == (121, 200)  # ArduPilot SITL's simulated u-blox
        gpi = s.last("GLOBAL_POSITION_INT")
        assert (gpi.lat, gpi.lon) == (gps.lat, gps.lon)
    finally:
        s.c.close()
        ap.close()


def test_vfr_hud_in_a_steady_climb(gcs):
    s = gcs
    s.ap.reset(position=(0.0, 0.0, -2.0))  # airborne in GUIDED
    # 1.5 m/s north, 2 m/s east, 1 m/s up: ground speed hypot(1.5, 2) = 2.5 m/s
    s.run(10.0, setpoint={"vx": 1.5, "vy": 2.0, "vz": -1.0})  # settled within 10 s
    hud, pos = s.last("VFR_HUD"), s.last("LOCAL_POSITION_NED")
    assert hud.groundspeed == pytest.approx(2.5, abs=0.03)
    assert hud.airspeed == hud.groundspeed  # no airspeed sensor: ArduCopter sends ground speed
    assert hud.climb == pytest.approx(1.0, abs=0.03)
    assert hud.alt == pytest.approx(DEFAULT_HOME[2] - pos.z, abs=0.01)  # m AMSL
    assert min(hud.heading, 360 - hud.heading) <= 1  # holding yaw 0
    # steady velocity, no acceleration: thrust = weight, collective MOT_THST_HOVER 0.375
    assert hud.throttle in (36, 37, 38)


# --- battery --------------------------------------------------------------------------------

def test_battery_drains_at_the_models_rate(gcs):
    s = gcs
    s.run(1.0)
    b = s.last("BATTERY_STATUS")
    assert b.current_battery == 50  # disarmed: avionics only, 0.5 A = 50 cA
    s.ap.reset(position=(0.0, 0.0, -1.5))  # a fresh pack, hovering
    s.run(1.0)
    first = s.last("BATTERY_STATUS")
    s.run(30.0)
    last = s.last("BATTERY_STATUS")
    # 11.52 A for 30 s: 11.5227 * 30 / 3.6 = 96.0 mAh (integer mAh, so +-1)
    assert last.current_battery == pytest.approx(HOVER_A * 100, abs=2)
    assert last.current_consumed - first.current_consumed == pytest.approx(
        HOVER_A * 30 / 3.6, abs=1.0)
    used = last.current_consumed  # truncated: the pack has used between used and used + 1
    # remaining = 100 (3300 - used) / 3300, truncated; resting voltage on the 80-100 % stretch
    # of the cell curve (3.99 V at 80 %, 4.20 V at 100 %), less the 0.03 ohm sag
    assert last.battery_remaining in {int(100 * (3300 - u) / 3300) for u in (used, used + 1)}
    soc = 100 * (3300 - used) / 3300
    volts = 3 * (3.99 + (soc - 80) / 20 * 0.21) - HOVER_A * 0.03
    assert last.voltages[0] == pytest.approx(volts * 1000, abs=3)
    assert last.voltages[1:] == [0xFFFF] * 9
    st = s.last("SYS_STATUS")
    assert (st.current_battery, st.battery_remaining) == (last.current_battery,
                                                          last.battery_remaining)
    set_param(s, "BATT_CAPACITY", 1000)  # acts: a smaller pack is further down
    s.clear()
    s.run(0.5)
    b = s.last("BATTERY_STATUS")
    assert b.battery_remaining in {int(100 * (1000 - u) / 1000)
                                   for u in (b.current_consumed, b.current_consumed + 1)}


# --- parameters -----------------------------------------------------------------------------

def test_param_list_has_the_gcs_parameters_with_arducopters_types():
    ap = Autopilot(Quadrotor(), url="tcpin:127.0.0.1:0", system_id=7)
    s = connect(ap)
    try:
        s.c.mav.param_request_list_send(7, 0)
        s.run(0.1)
        got = {m.param_id: (m.param_value, m.param_type) for m in s.log
               if m.get_type() == "PARAM_VALUE"}
        i8, i16, i32, f = (M.MAV_PARAM_TYPE_INT8, M.MAV_PARAM_TYPE_INT16,
                           M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_REAL32)
        expected = {
            "SYSID_THISMAV": (7, i16), "SYSID_MYGCS": (255, i16), "FRAME_CLASS": (1, i8),
            "FRAME_TYPE": (1, i8), "FLTMODE_CH": (5, i8), "ARMING_CHECK": (1, i32),
            "FENCE_ENABLE": (0, i8), "FENCE_TYPE": (7, i8), "FENCE_ACTION": (1, i8),
            "FENCE_RADIUS": (300, f), "RTL_ALT": (1500, i32), "WP_YAW_BEHAVIOR": (2, i8),
            "BATT_MONITOR": (4, i8), "BATT_CAPACITY": (3300, i32),
            "BATT_LOW_VOLT": (pytest.approx(10.5), f), "FS_THR_ENABLE": (1, i8),
            "FS_GCS_ENABLE": (0, i8), "SR0_EXTRA1": (0, i16), "SR0_EXT_STAT": (0, i16),
            "COMPASS_USE": (1, i8), "RCMAP_THROTTLE": (3, i8), "RC3_MIN": (1000, i16),
            # the airframe's, as before, with ArduPilot's types
            "WPNAV_SPEED": (1000, f), "LAND_SPEED": (50, i16), "ANGLE_MAX": (3000, i16),
            "GUID_TIMEOUT": (3, f),
        } | {f"FLTMODE{n}": (0, i8) for n in range(1, 7)}
        assert {name: got[name] for name in expected} == expected
        assert "SR1_EXTRA1" not in got  # one endpoint, one channel
        # an integer parameter takes ArduPilot's conversion (5.7 -> 5); inert ones are stored
        assert set_param(s, "FLTMODE1", 5.7).param_value == 5
        assert set_param(s, "FENCE_ENABLE", 1).param_value == 1
        assert set_param(s, "SYSID_THISMAV", 9).param_value == 9  # stored: next boot
        assert s.heartbeat().get_srcSystem() == 7
        s.run(0.2)
        assert not s.last("SYS_STATUS").onboard_control_sensors_enabled & FENCE  # not enforced
        assert set_param(s, "LAND_SPEED", 60).param_value == 60  # the airframe applies it
        assert ap.quad.params["LAND_SPEED"] == 60
    finally:
        s.c.close()
        ap.close()


def test_system_time_runs_on_simulated_time(gcs):
    s = gcs
    s.run(1.0)
    a = s.last("SYSTEM_TIME")
    s.run(5.0)
    b = s.last("SYSTEM_TIME")
    assert b.time_boot_ms - a.time_boot_ms == pytest.approx(5000, abs=100)
    assert (b.time_unix_usec - a.time_unix_usec) / 1000 == pytest.approx(
        b.time_boot_ms - a.time_boot_ms, abs=1)
    assert math.isclose(a.time_unix_usec / 1e6, 1.7e9, rel_tol=0.5)  # a plausible UNIX time


def test_mission_current_streams_with_sys_status_and_counts_the_uploaded_items(bare):
    """ArduPilot's EXTENDED_STATUS group carries MISSION_CURRENT beside SYS_STATUS: at 2 Hz for
    2 s, 4 of each; total = items without home, NO_MISSION with home only, NOT_STARTED after
    an upload of home + 2 waypoints."""
    s = bare
    streams(s, (M.MAV_DATA_STREAM_EXTENDED_STATUS, 2))
    s.run(2.0)
    assert count(s, "MISSION_CURRENT") == count(s, "SYS_STATUS") == 4
    first = next(m for m in s.log if m.get_type() == "MISSION_CURRENT")
    assert (first.seq, first.total, first.mission_state) == (0, 0, M.MISSION_STATE_NO_MISSION)
    s.c.mav.mission_count_send(s.ap.system_id, 0, 3, M.MAV_MISSION_TYPE_MISSION)
    for seq in range(3):
        req = s.until(lambda m: m.get_type() in ("MISSION_REQUEST", "MISSION_REQUEST_INT"), 1.0)
        assert req.seq == seq
        s.c.mav.mission_item_int_send(
            s.ap.system_id, 0, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT,
            0, 1, 0, 0, 0, 0, -353632610 + 100 * seq, 1491652300, 10.0,
            M.MAV_MISSION_TYPE_MISSION)
    assert s.until(lambda m: m.get_type() == "MISSION_ACK", 1.0).type == \
        M.MAV_MISSION_ACCEPTED
    s.clear()
    s.run(1.0)
    last = [m for m in s.log if m.get_type() == "MISSION_CURRENT"][-1]
    assert (last.seq, last.total, last.mission_state) == (0, 2, M.MISSION_STATE_NOT_STARTED)


def test_request_message_of_message_interval_is_get_message_interval(gcs):
    """ArduPilot answers REQUEST_MESSAGE(MESSAGE_INTERVAL, id) as GET_MESSAGE_INTERVAL(id): the
    fixture's 10 Hz EXTRA1 gives ATTITUDE every 1000 // 10 = 100 ms."""
    s = gcs
    ack = s.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_MESSAGE_INTERVAL,
                    M.MAVLINK_MSG_ID_ATTITUDE)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    m = s.last("MESSAGE_INTERVAL")
    assert (m.message_id, m.interval_us) == (M.MAVLINK_MSG_ID_ATTITUDE, 100_000)
