"""The simulated autopilot over real sockets, stepped in the test's own thread.

Each test opens an autopilot on a free loopback port and connects a plain pymavlink client.
The test advances simulated time itself (``Session.run``), so nothing here depends on wall
clock speed: every flight is deterministic, and a 10 s flight costs ~0.1 s. Expectations come
from the airframe's documented numbers (docs/airframe.md) and ArduCopter's rules.
"""

from __future__ import annotations

import hashlib
import math
import time

import numpy as np
import pytest
from pymavlink import mavutil

from vehicle import Quadrotor
from vehicle.autopilot import DEFAULT_HOME, Autopilot, params
from vehicle.autopilot import telemetry as telem

pytestmark = pytest.mark.timeout(60)

M = mavutil.mavlink
PERIOD = 0.05
VEL_MASK = 0x0DC7  # velocity only, yaw and yaw rate ignored: the onboard client's mask
VEL_Z_MASK = 0x0DC3  # velocity + z position (x, y ignored)


class Session:
    """An autopilot and one pymavlink client, advanced together one control period at a time."""

    def __init__(self, ap: Autopilot, client: mavutil.mavfile) -> None:
        self.ap, self.c, self.log = ap, client, []
        self.cursor = 0  # until() consumes the log in order, from here

    def clear(self) -> None:
        self.log.clear()
        self.cursor = 0

    def drain(self) -> list:
        out = []
        while (m := self.c.recv_match(blocking=False)) is not None:
            if m.get_type() != "BAD_DATA":
                out.append(m)
        self.log.extend(out)
        return out

    def run(self, seconds: float, setpoint: dict | None = None) -> list:
        """Advance ``seconds`` of sim time; with ``setpoint``, send it before every period."""
        out = []
        for _ in range(round(seconds / PERIOD)):
            if setpoint is not None:
                self.setpoint(**setpoint)
            self.ap.step(PERIOD)
            out += self.drain()
        return out

    def until(self, pred, seconds: float = 5.0):
        """The next message (after the last one ``until`` returned) satisfying ``pred``,
        stepping the simulation up to ``seconds`` for it; None on timeout."""
        for _ in range(round(seconds / PERIOD) + 1):
            while self.cursor < len(self.log):
                m = self.log[self.cursor]
                self.cursor += 1
                if pred(m):
                    return m
            self.ap.step(PERIOD)
            self.drain()
        return None

    def command(self, command: int, *params: float, target: int | None = None):
        p = list(params) + [0.0] * (7 - len(params))
        tgt = self.c.target_system if target is None else target
        self.c.mav.command_long_send(tgt, self.c.target_component, command, 0, *p)
        return self.until(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command, 1.0)

    def setpoint(self, vx: float = 0.0, vy: float = 0.0, vz: float = 0.0, *, x: float = 0.0,
                 y: float = 0.0, z: float = 0.0, yaw: float = 0.0, yaw_rate: float = 0.0,
                 frame: int = M.MAV_FRAME_LOCAL_NED, mask: int = VEL_MASK,
                 target: int | None = None) -> None:
        tgt = self.c.target_system if target is None else target
        self.c.mav.set_position_target_local_ned_send(
            0, tgt, self.c.target_component, frame, mask, x, y, z, vx, vy, vz, 0, 0, 0, yaw,
            yaw_rate)

    def last(self, mtype: str):
        return next((m for m in reversed(self.log) if m.get_type() == mtype), None)

    def position(self):
        """Latest LOCAL_POSITION_NED after one more period (telemetry is what a client sees)."""
        self.run(PERIOD)
        m = self.last("LOCAL_POSITION_NED")
        return m.x, m.y, m.z, m.vx, m.vy, m.vz

    def texts(self) -> list[tuple[int, str]]:
        """STATUSTEXTs received, long ones reassembled from their MAVLink 2 chunks."""
        out, chunks = [], {}
        for m in self.log:
            if m.get_type() != "STATUSTEXT":
                continue
            if m.id == 0:
                out.append((m.severity, m.text))
            elif m.chunk_seq == 0:
                chunks[m.id] = len(out)
                out.append((m.severity, m.text))
            else:
                i = chunks[m.id]
                out[i] = (out[i][0], out[i][1] + m.text)
        return out

    def heartbeat(self):
        """The next HEARTBEAT sent from now on."""
        self.drain()
        self.cursor = len(self.log)
        return self.until(lambda m: m.get_type() == "HEARTBEAT", 1.5)


def port_of(ap: Autopilot, i: int = 0) -> int:
    return int(ap.urls[i].rsplit(":", 1)[1])


def request_streams(s: Session) -> None:
    """Ask for telemetry as a ground station does: ArduCopter streams nothing but the
    HEARTBEAT until asked (SRn_ defaults 0), so every group at 10 Hz (MAVProxy's
    REQUEST_DATA_STREAM ALL), EXTENDED_SYS_STATE at 1 Hz (as QGC asks) and
    POSITION_TARGET_LOCAL_NED at 4 Hz (in no group in ArduCopter)."""
    s.c.mav.request_data_stream_send(s.ap.system_id, 0, M.MAV_DATA_STREAM_ALL, 10, 1)
    for msg_id, us in ((M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 1_000_000),
                       (M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED, 250_000)):
        s.c.mav.command_long_send(s.ap.system_id, 0, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                  msg_id, us, 0, 0, 0, 0, 0)
    deadline = time.monotonic() + 2.0  # answered by poll(): simulated time stands still
    while sum(m.get_type() == "COMMAND_ACK" for m in s.log) < 2 and time.monotonic() < deadline:
        s.ap.poll()
        s.drain()
    s.clear()


def connect(ap: Autopilot, streams: bool = True, **kw) -> Session:
    client = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port_of(ap)}", source_system=255, **kw)
    s = Session(ap, client)
    assert s.heartbeat() is not None  # also switches the client to MAVLink 2
    if streams:
        request_streams(s)
    return s


@pytest.fixture
def session():
    ap = Autopilot(Quadrotor(), url="tcpin:127.0.0.1:0")
    s = connect(ap)
    yield s
    s.c.close()
    ap.close()


def take_off(s: Session, height: float = 1.5) -> None:
    """GUIDED, arm, NAV_TAKEOFF and wait until airborne, as a ground station does it."""
    assert s.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4).result == 0
    assert s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    ack = s.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, height)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert s.until(lambda m: m.get_type() == "EXTENDED_SYS_STATE"
                   and m.landed_state == M.MAV_LANDED_STATE_IN_AIR, 6.0)
    s.run(1.0)


@pytest.fixture
def flying(session):
    take_off(session)
    return session


# --- handshake, arming, modes ---------------------------------------------------------------

def test_heartbeat_says_arducopter_quadrotor_in_stabilize(session):
    hb = session.heartbeat()
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == M.MAV_COMP_ID_AUTOPILOT1
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.custom_mode == 0  # STABILIZE, ArduCopter's boot mode
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert not hb.base_mode & M.MAV_MODE_FLAG_GUIDED_ENABLED
    assert hb.system_status == M.MAV_STATE_STANDBY
    assert hb.get_msgbuf()[0] == 253  # MAVLink 2
    assert session.c.flightmode == "STABILIZE"  # pymavlink decodes it as ArduCopter's
    assert session.c.target_system == 1


def test_mode_change_by_command_and_by_set_mode_message(session):
    ack = session.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
    assert ack.result == M.MAV_RESULT_ACCEPTED and ack.target_system == 255
    hb = session.heartbeat()
    assert hb.custom_mode == 4 and hb.base_mode & M.MAV_MODE_FLAG_GUIDED_ENABLED
    assert session.ap.mode == "GUIDED"
    # SET_MODE (message 11) is acked with COMMAND_ACK command=11, as ArduPilot does
    session.c.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 17)
    ack = session.until(lambda m: m.get_type() == "COMMAND_ACK")
    assert ack.command == 11 and ack.result == M.MAV_RESULT_ACCEPTED
    assert session.ap.mode == "BRAKE"
    # an unknown mode number fails; a base mode without the custom flag is denied
    ack = session.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 99)
    assert ack.result == M.MAV_RESULT_FAILED
    assert session.command(M.MAV_CMD_DO_SET_MODE, 0, 4).result == M.MAV_RESULT_DENIED
    assert session.ap.mode == "BRAKE"


def test_arm_and_disarm_on_the_ground(session):
    ack = session.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert session.heartbeat().base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert session.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0  # already: accepted
    assert session.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_ACCEPTED
    assert not session.heartbeat().base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert session.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 3).result == M.MAV_RESULT_UNSUPPORTED


def test_arming_refused_in_a_mode_that_is_not_armable(session):
    assert session.command(M.MAV_CMD_NAV_LAND).result == M.MAV_RESULT_ACCEPTED
    assert session.ap.mode == "LAND"
    assert session.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_FAILED
    assert (M.MAV_SEVERITY_CRITICAL, "Arm: LAND mode not armable") in session.texts()
    assert not session.ap.quad.armed


def test_takeoff_to_1_5_m_only_when_guided_armed_and_landed(session):
    s = session
    takeoff = (M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.5)
    assert s.command(*takeoff).result == M.MAV_RESULT_FAILED  # STABILIZE
    s.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
    assert s.command(*takeoff).result == M.MAV_RESULT_FAILED  # disarmed
    s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert s.command(*takeoff).result == M.MAV_RESULT_ACCEPTED
    assert s.until(lambda m: m.get_type() == "EXTENDED_SYS_STATE"
                   and m.landed_state == M.MAV_LANDED_STATE_TAKEOFF)
    assert s.command(*takeoff).result == M.MAV_RESULT_FAILED  # already flying
    s.run(4.0)
    x, y, z, _, _, vz = s.position()
    assert z == pytest.approx(-1.5, abs=0.05) and abs(x) < 0.01 and abs(y) < 0.01
    assert abs(vz) < 0.05
    assert s.last("EXTENDED_SYS_STATE").landed_state == M.MAV_LANDED_STATE_IN_AIR
    hb = s.heartbeat()
    assert hb.system_status == M.MAV_STATE_ACTIVE and hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    gpi = s.last("GLOBAL_POSITION_INT")
    assert gpi.relative_alt == pytest.approx(1500, abs=50)  # mm above home (the floor)
    assert gpi.alt == pytest.approx(DEFAULT_HOME[2] * 1000 + 1500, abs=50)
    assert gpi.lat == round(DEFAULT_HOME[0] * 1e7) and gpi.lon == round(DEFAULT_HOME[1] * 1e7)


def test_takeoff_by_command_int_needs_a_relative_altitude_frame(session):
    s = session
    s.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
    s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def command_int(frame):
        s.c.mav.command_int_send(1, 0, frame, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, 0,
                                 1.5)
        return s.until(lambda m: m.get_type() == "COMMAND_ACK").result

    assert command_int(M.MAV_FRAME_GLOBAL) == M.MAV_RESULT_DENIED
    assert command_int(M.MAV_FRAME_GLOBAL_RELATIVE_ALT) == M.MAV_RESULT_ACCEPTED


def test_disarm_in_the_air_refused_unless_forced(flying):
    s = flying
    assert s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0).result == M.MAV_RESULT_FAILED
    assert s.ap.quad.armed
    assert s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196).result == M.MAV_RESULT_ACCEPTED
    assert not s.ap.quad.armed


def test_stabilize_refused_in_the_air(flying):
    ack = flying.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0)
    assert ack.result == M.MAV_RESULT_FAILED and flying.ap.mode == "GUIDED"


@pytest.mark.parametrize("command, mode", [((M.MAV_CMD_NAV_LAND,), "LAND"),
                                           ((M.MAV_CMD_NAV_RETURN_TO_LAUNCH,), "RTL"),
                                           ((M.MAV_CMD_DO_SET_MODE, 1, 6), "RTL")])
def test_land_and_rtl_descend_and_disarm_on_touchdown(flying, command, mode):
    s = flying
    assert s.command(*command).result == M.MAV_RESULT_ACCEPTED
    assert s.ap.mode == mode
    # no way out of a descent in progress (see docs/autopilot.md)
    assert s.command(M.MAV_CMD_DO_SET_MODE, 1, 4).result == M.MAV_RESULT_FAILED
    assert s.until(lambda m: m.get_type() == "EXTENDED_SYS_STATE"
                   and m.landed_state == M.MAV_LANDED_STATE_LANDING)
    # LAND_SPEED 0.5 m/s from 1.5 m, plus the 1 s land detector: well within 8 s
    hb = s.until(lambda m: m.get_type() == "HEARTBEAT"
                 and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 8.0)
    assert hb is not None and hb.system_status == M.MAV_STATE_STANDBY
    assert s.position()[2] == pytest.approx(-0.079, abs=0.01)  # CG height resting on the gear


def test_the_sim_side_mode_api(flying):
    ap = flying.ap
    assert ap.set_mode("brake") and ap.mode == "BRAKE"
    assert not ap.set_mode("STABILIZE") and ap.mode == "BRAKE"  # in the air
    assert ap.set_mode(4) and ap.following_setpoints
    with pytest.raises(ValueError, match="unknown flight mode 'ACRO'"):
        ap.set_mode("ACRO")
    t = ap.time
    with pytest.raises(ValueError, match="STABILIZE needs a pilot"):
        ap.reset(position=(5.0, 0.0, -1.5), mode="STABILIZE")
    assert ap.mode == "GUIDED" and ap.quad.state.position[0] < 1.0 and ap.time == t  # untouched


# --- velocity setpoints ---------------------------------------------------------------------

def test_local_ned_setpoint_moves_east(flying):
    s = flying
    x0, y0, z0, *_ = s.position()
    n0 = s.ap.setpoints_received
    s.run(2.0, setpoint={"vy": 1.0})
    x, y, z, _, vy, _ = s.position()
    # GUIDED shaping (jerk 5 m/s^3, KPa = 5 / 2.5 = 2 /s): the desired velocity ramps as
    # 5 t^2 / 2 until 5 t = 2 (1 - 2.5 t^2), t = 0.31 s, then closes the rest,
    # 0.77 m/s, as e^(-2 t); its integral over 2 s, which the vehicle tracks, is 1.35 m
    assert 1.25 <= y - y0 <= 1.45 and abs(x - x0) < 0.1 and abs(z - z0) < 0.05
    assert vy == pytest.approx(1.0, abs=0.1)
    assert s.ap.setpoints_received - n0 == 40
    target = s.last("POSITION_TARGET_LOCAL_NED")
    assert target.vy == pytest.approx(1.0) and target.z == pytest.approx(-1.5, abs=1e-6)


def yaw_to_east(s: Session) -> None:
    ack = s.command(M.MAV_CMD_CONDITION_YAW, 90, 0, 1, 0)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    s.run(2.5)
    assert math.degrees(s.last("ATTITUDE").yaw) == pytest.approx(90.0, abs=1.0)


def test_body_ned_forward_is_east_when_facing_east(flying):
    s = flying
    yaw_to_east(s)
    x0, y0, *_ = s.position()
    s.run(2.0, setpoint={"vx": 1.0, "frame": M.MAV_FRAME_BODY_NED})
    x, y, *_ = s.position()
    assert 1.25 <= y - y0 <= 1.45 and abs(x - x0) < 0.1  # 1.35 m: see the LOCAL_NED test


def test_body_offset_ned_starboard_is_south_when_facing_east(flying):
    s = flying
    yaw_to_east(s)
    x0, y0, *_ = s.position()
    s.run(2.0, setpoint={"vy": 1.0, "frame": M.MAV_FRAME_BODY_OFFSET_NED})
    x, y, *_ = s.position()
    assert 1.25 <= x0 - x <= 1.45 and abs(y - y0) < 0.1  # 1.35 m: see the LOCAL_NED test


def test_vz_integrates_the_height_target_and_zero_holds_it(flying):
    s = flying
    s.run(2.0, setpoint={"vz": -0.5})  # climb at 0.5 m/s for 2 s: target 1.5 + 1.0 m
    s.run(4.0, setpoint={})  # vz = 0: hold it (PSC_POSZ_P = 1/s: settled in ~4 s)
    assert s.last("POSITION_TARGET_LOCAL_NED").z == pytest.approx(-2.5, abs=1e-6)
    z = s.position()[2]
    assert z == pytest.approx(-2.5, abs=0.03)
    s.run(2.0, setpoint={})
    assert s.position()[2] == pytest.approx(z, abs=0.02)


def test_velocity_plus_z_position_sets_the_height(flying):
    s = flying
    s.run(4.0, setpoint={"vx": 0.5, "z": -2.0, "mask": VEL_Z_MASK})
    _, _, z, vx, *_ = s.position()
    assert z == pytest.approx(-2.0, abs=0.05) and vx == pytest.approx(0.5, abs=0.05)
    # the same in an offset frame is relative to where the vehicle is: 0.5 m down
    s.setpoint(z=0.5, mask=VEL_Z_MASK, frame=M.MAV_FRAME_LOCAL_OFFSET_NED)
    s.run(4.0)
    assert s.position()[2] == pytest.approx(-1.5, abs=0.05)


def test_setpoint_yaw_is_absolute_in_local_and_relative_in_body_frames(flying):
    s = flying
    s.setpoint(yaw=math.pi / 2, mask=0x09C7)
    s.run(2.5)
    assert math.degrees(s.last("ATTITUDE").yaw) == pytest.approx(90.0, abs=1.0)
    s.setpoint(yaw=math.pi / 4, mask=0x09C7, frame=M.MAV_FRAME_BODY_NED)
    s.run(2.5)
    assert math.degrees(s.last("ATTITUDE").yaw) == pytest.approx(135.0, abs=1.0)
    s.run(3.0, setpoint={"yaw_rate": -math.radians(20), "mask": 0x05C7})  # 60 deg back
    assert math.degrees(s.last("POSITION_TARGET_LOCAL_NED").yaw) == pytest.approx(75.0, abs=0.1)
    # the attitude lags a ramp by rate / ATC_ANG_YAW_P = 20 / 4.5 = 4.4 deg
    assert math.degrees(s.last("ATTITUDE").yaw) == pytest.approx(79.4, abs=1.5)


def test_setpoints_time_out_after_guid_timeout_and_the_vehicle_stops(flying):
    s = flying
    s.setpoint(vy=1.0)
    s.run(2.5)
    assert s.position()[4] == pytest.approx(1.0, abs=0.1)  # still flying the 1 m/s
    s.run(1.0)  # passes 3 s after the setpoint
    assert (M.MAV_SEVERITY_INFO, "Guided: setpoint timeout, stopping") in s.texts()
    s.run(2.0)
    _, y, z, _, vy, _ = s.position()
    assert abs(vy) < 0.1 and z == pytest.approx(-1.5, abs=0.05)
    s.run(2.0)
    assert s.position()[1] == pytest.approx(y, abs=0.1)
    assert s.ap.following_setpoints  # still GUIDED: the next setpoint resumes


def test_guid_timeout_is_a_live_parameter(flying):
    s = flying
    s.c.param_set_send("GUID_TIMEOUT", 1.0)
    s.run(0.1)
    s.setpoint(vy=1.0)
    s.run(1.5)
    assert (M.MAV_SEVERITY_INFO, "Guided: setpoint timeout, stopping") in s.texts()


def test_setpoints_ignored_while_disarmed_or_not_guided(session):
    s = session
    s.setpoint(vx=1.0)  # STABILIZE
    s.run(0.2)
    s.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
    for _ in range(10):  # a burst: one STATUSTEXT, not ten
        s.setpoint(vx=1.0)
    s.run(1.0)
    assert s.ap.setpoints_received == 0
    texts = [t for _, t in s.texts()]
    assert texts.count("Setpoint ignored: disarmed") == 1
    assert "Setpoint ignored: mode STABILIZE, not GUIDED" in texts
    assert abs(s.position()[0]) < 1e-3


def test_setpoints_ignored_in_brake_which_stops_and_holds(flying):
    s = flying
    s.run(2.0, setpoint={"vx": 1.0})
    ack = s.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 17)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    n = s.ap.setpoints_received
    s.run(3.0, setpoint={"vx": 1.0})
    assert s.ap.setpoints_received == n
    assert "Setpoint ignored: mode BRAKE, not GUIDED" in [t for _, t in s.texts()]
    _, _, z, vx, *_ = s.position()
    assert abs(vx) < 0.05 and z == pytest.approx(-1.5, abs=0.05)
    assert s.last("HEARTBEAT").custom_mode == 17
    s.clear()
    s.run(1.5)
    assert s.last("POSITION_TARGET_LOCAL_NED") is None  # only sent in GUIDED, as ArduCopter


@pytest.mark.parametrize("bad, reason", [
    ({"vx": float("nan")}, "not a finite number"),
    ({"vy": float("inf")}, "not a finite number"),
    ({"vx": 2000.0}, "speed above 1000 m/s"),
    ({"z": 1.0, "mask": VEL_Z_MASK}, "height -1.00 m below the floor"),
    ({"vx": 1.0, "frame": M.MAV_FRAME_GLOBAL}, "frame 0 unsupported"),
    ({"x": 5.0, "mask": 0x0DF8}, "type_mask 0x0DF8 unsupported"),  # position target
    ({"vx": 1.0, "mask": 0x0DE7}, "type_mask 0x0DE7 unsupported"),  # vz ignored, no z
])
def test_bad_setpoints_are_rejected_and_stop_the_vehicle(flying, bad, reason):
    s = flying
    s.run(2.0, setpoint={"vy": 1.0})
    s.setpoint(**bad)
    s.run(3.0)  # the shaped stop from 1 m/s: e^(-2 t) of it is left after the jerk ramp
    assert (M.MAV_SEVERITY_WARNING, f"Setpoint rejected: {reason}") in s.texts()
    assert s.ap.setpoints_rejected == 1
    _, _, z, vx, vy, _ = s.position()
    assert abs(vx) < 0.05 and abs(vy) < 0.05 and z == pytest.approx(-1.5, abs=0.05)


# --- addressing, unknown commands ---------------------------------------------------------

def test_messages_for_another_system_are_ignored(session):
    s = session
    s.c.mav.command_long_send(2, 0, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    s.c.mav.set_mode_send(7, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
    s.c.mav.param_set_send(3, 0, b"GUID_TIMEOUT", 1.0, M.MAV_PARAM_TYPE_REAL32)
    s.run(0.5)
    assert not [m for m in s.log if m.get_type() in ("COMMAND_ACK", "PARAM_VALUE")]
    assert not s.ap.quad.armed and s.ap.mode == "STABILIZE"
    assert s.ap.quad.params["GUID_TIMEOUT"] == 3.0
    # broadcast (target_system 0) is for everyone
    ack = s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=0)
    assert ack.result == M.MAV_RESULT_ACCEPTED


def test_setpoints_for_another_system_are_ignored(flying):
    s = flying
    n = s.ap.setpoints_received
    s.run(1.0, setpoint={"vx": 1.0, "target": 9})
    assert s.ap.setpoints_received == n and abs(s.position()[3]) < 0.01


def test_unknown_commands_are_unsupported_never_silent(session):
    assert session.command(31999, 1, 2, 3).result == M.MAV_RESULT_UNSUPPORTED
    assert session.command(M.MAV_CMD_DO_SET_SERVO, 5, 1500).result == M.MAV_RESULT_UNSUPPORTED
    session.c.mav.command_int_send(1, 0, 0, 31999, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    ack = session.until(lambda m: m.get_type() == "COMMAND_ACK")
    assert ack.command == 31999 and ack.result == M.MAV_RESULT_UNSUPPORTED


# --- requested messages and intervals -----------------------------------------------------

def test_request_message_autopilot_version_and_home(session):
    s = session
    assert s.command(M.MAV_CMD_REQUEST_MESSAGE, 148).result == M.MAV_RESULT_ACCEPTED
    v = s.until(lambda m: m.get_type() == "AUTOPILOT_VERSION", 0.1)
    assert v.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert v.capabilities & M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    assert v.flight_sw_version >> 24 == 4
    assert s.command(M.MAV_CMD_REQUEST_MESSAGE, 242).result == M.MAV_RESULT_ACCEPTED
    home = s.until(lambda m: m.get_type() == "HOME_POSITION", 0.1)
    assert (home.latitude, home.longitude) == (round(DEFAULT_HOME[0] * 1e7),
                                               round(DEFAULT_HOME[1] * 1e7))
    assert home.altitude == round(DEFAULT_HOME[2] * 1000)
    assert s.command(M.MAV_CMD_REQUEST_MESSAGE, 30000).result == M.MAV_RESULT_FAILED


def test_set_message_interval_per_link_on_sim_time(session):
    s = session
    ack = s.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 500_000)  # ATTITUDE at 2 Hz
    assert ack.result == M.MAV_RESULT_ACCEPTED
    s.clear()
    s.run(5.0)
    assert 9 <= sum(m.get_type() == "ATTITUDE" for m in s.log) <= 11
    assert s.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 30, -1).result == 0  # stop it
    s.clear()
    s.run(2.0)
    assert not [m for m in s.log if m.get_type() == "ATTITUDE"]
    s.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, 30)
    assert s.last("MESSAGE_INTERVAL").interval_us == -1
    s.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 0)  # back to the default, 10 Hz
    s.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, 30)
    assert s.last("MESSAGE_INTERVAL").interval_us == 100_000
    assert s.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 27, 100_000).result == M.MAV_RESULT_DENIED


def test_heartbeat_is_1_hz_of_sim_time_however_fast_the_sim_runs(session):
    s = session
    s.clear()
    s.run(10.0)  # ~0.1 s of wall time
    hbs = [m for m in s.log if m.get_type() == "HEARTBEAT"]
    assert 10 <= len(hbs) <= 11
    t = [m.time_boot_ms for m in s.log if m.get_type() == "ATTITUDE"]
    assert t[-1] - t[0] == pytest.approx(9900, abs=100)  # 10 Hz, stamped in sim time


def test_heartbeat_keeps_coming_on_wall_time_while_sim_time_stands_still(monkeypatch):
    monkeypatch.setattr(telem, "WALL_HEARTBEAT_S", 0.2)  # the rule, sped up for the test
    ap = Autopilot(Quadrotor(), url="tcpin:127.0.0.1:0")
    client = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port_of(ap)}")
    try:
        msgs = []
        end = time.monotonic() + 0.9
        while time.monotonic() < end:
            ap.keepalive()
            ap.wait(0.02)
            while (m := client.recv_match(blocking=False)) is not None:
                msgs.append(m)
        hbs = [m for m in msgs if m.get_type() == "HEARTBEAT"]
        assert 4 <= len(hbs) <= 6  # at connect, then every 0.2 s of wall time
        assert ap.time == 0.0 and not [m for m in msgs if m.get_type() == "ATTITUDE"]
    finally:
        client.close()
        ap.close()


# --- parameters ------------------------------------------------------------------------------

def test_parameter_list_read_and_set_round_trip(session):
    s = session
    quad = s.ap.quad
    s.c.mav.param_request_list_send(1, 0)
    s.run(0.1)
    values = {m.param_id: m for m in s.log if m.get_type() == "PARAM_VALUE"}
    # the airframe's parameters and, since the GCS parameters, the autopilot's own
    # (vehicle/autopilot/autopilot.parm: SYSID_*, FRAME_*, SR0_*, BATT_*, ...) in one list
    expected = set(quad.params) | set(params.SPECS)
    assert set(values) == expected
    assert {m.param_count for m in values.values()} == {len(expected)}
    assert sorted(m.param_index for m in values.values()) == list(range(len(expected)))
    assert values["ATC_RAT_RLL_D"].param_value == pytest.approx(0.0036)
    assert values["GUID_TIMEOUT"].param_value == 3.0
    s.clear()
    s.c.param_fetch_one("ANGLE_MAX")
    s.c.mav.param_request_read_send(1, 0, b"", values["LAND_SPEED"].param_index)
    s.run(0.1)
    got = [(m.param_id, m.param_value) for m in s.log if m.get_type() == "PARAM_VALUE"]
    assert got == [("ANGLE_MAX", 3000.0), ("LAND_SPEED", 50.0)]
    s.clear()
    s.c.param_set_send("atc_rat_yaw_p", 0.5)
    s.run(0.1)
    echo = s.last("PARAM_VALUE")
    assert echo.param_id == "ATC_RAT_YAW_P" and echo.param_value == pytest.approx(0.5)
    assert quad.params["ATC_RAT_YAW_P"] == pytest.approx(0.5)


def test_parameter_set_refusals_keep_the_old_value(session):
    s = session
    quad = s.ap.quad
    for name, value in [("ANGLE_MAX", 9000.0), ("SIM_RATE_HZ", 400.0),
                        ("GUID_TIMEOUT", 0.0), ("NO_SUCH_PARAM", 1.0)]:
        before = dict(quad.params)
        s.clear()
        s.c.param_set_send(name, value)
        s.run(0.1)
        assert quad.params == before
        texts = [t for _, t in s.texts()]
        assert len(texts) == 1 and texts[0].startswith(("Param write denied: " + name,
                                                         "Param write failed: unknown " + name))
        echoes = [m for m in s.log if m.get_type() == "PARAM_VALUE"]
        if name in before:  # ArduPilot answers a refused write with the value that stays
            assert [(m.param_id, m.param_value) for m in echoes] == [(name, before[name])]
        else:
            assert not echoes


# --- signing --------------------------------------------------------------------------------

def test_signing_refuses_unsigned_and_accepts_signed():
    key = hashlib.sha256(b"bee passphrase").digest()
    ap = Autopilot(Quadrotor(), url="tcpin:127.0.0.1:0", signing_key="bee passphrase")
    s = connect(ap)
    try:
        assert s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) is None  # unsigned: no answer
        assert not ap.quad.armed and ap.signing_rejected >= 1
        s.c.setup_signing(b"\x01" * 32, sign_outgoing=True)  # the wrong key
        assert s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) is None and not ap.quad.armed
        s.c.setup_signing(key, sign_outgoing=True)
        assert s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        assert ap.quad.armed
        assert s.heartbeat().get_signed() is True  # the client checks our signature now
    finally:
        s.c.close()
        ap.close()


def test_signing_key_must_be_32_bytes():
    with pytest.raises(ValueError, match="32 bytes"):
        Autopilot(Quadrotor(), url="tcpin:127.0.0.1:0", signing_key=b"short")


# --- crash ------------------------------------------------------------------------------------

def test_crash_report_sends_critical_statustext_and_disarms(flying):
    s = flying
    s.ap.report_crash("column 0")
    s.run(0.2)
    assert (M.MAV_SEVERITY_CRITICAL, "Crash: column 0") in s.texts()
    hb = s.heartbeat()
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == M.MAV_STATE_CRITICAL
    assert not s.ap.quad.armed and not s.ap.following_setpoints


def test_the_controllers_own_crash_check_is_reported(flying):
    s = flying
    for name, value in [("ANGLE_MAX", 8000), ("ATC_RAT_RLL_P", 0), ("ATC_RAT_RLL_I", 0),
                        ("ATC_RAT_RLL_D", 0)]:  # lean demands of up to 80 deg, no roll control
        s.c.param_set_send(name, value)
    s.run(4.0, setpoint={"vy": 5.0})  # roll error > 30 deg for 2 s: FS_CRASH_CHECK disarms
    assert (M.MAV_SEVERITY_CRITICAL, "Crash: Disarming") in s.texts()
    assert not s.ap.quad.armed


# --- links ------------------------------------------------------------------------------------

def test_tcp_clients_come_and_go_and_several_are_served(session):
    s = session
    second = connect(s.ap)
    s.c.close()
    s.ap.step(PERIOD)  # the server notices the first client leaving
    third = connect(s.ap)
    try:
        assert len(s.ap._links.peers) == 2
        for other in (second, third):
            other.clear()
        third.run(1.0)
        second.drain()
        for other in (second, third):
            assert sum(m.get_type() == "HEARTBEAT" for m in other.log) >= 1
    finally:
        second.c.close()
        third.c.close()


def test_udp_in_and_out():
    ap = Autopilot(Quadrotor(), url="udpin:127.0.0.1:0")
    listener = mavutil.mavlink_connection("udpin:127.0.0.1:0")
    out_port = listener.port.getsockname()[1]
    ap2 = Autopilot(Quadrotor(), url=f"udpout:127.0.0.1:{out_port}", system_id=2)
    client = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port_of(ap)}")
    try:
        client.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        s = Session(ap, client)
        assert s.heartbeat() is not None  # udpin answers whoever wrote to it
        assert s.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
        s2 = Session(ap2, listener)
        hb = s2.heartbeat()  # udpout sends to a ground station listening on udpin
        assert hb is not None and hb.get_srcSystem() == 2
    finally:
        for c in (client, listener):
            c.close()
        ap.close()
        ap2.close()


def test_bad_connection_strings_fail_with_one_clear_line():
    with pytest.raises(ValueError, match="tcpin:HOST:PORT"):
        Autopilot(Quadrotor(), url="serial:/dev/ttyUSB0")
    ap = Autopilot(Quadrotor(), url="tcpin:127.0.0.1:0")
    try:
        with pytest.raises(OSError, match="cannot open MAVLink endpoint"):
            Autopilot(Quadrotor(), url=ap.urls[0])  # port taken
    finally:
        ap.close()


# --- the sim process's side: reset and lockstep -------------------------------------------

def test_reset_airborne_starts_in_guided_and_its_velocity_times_out(session):
    s = session
    state = s.ap.reset(position=(2.0, 0.0, -1.5), velocity=(1.0, 0.0, 0.0))
    assert state.phase == "flying" and s.ap.mode == "GUIDED" and s.ap.following_setpoints
    s.run(2.0)
    assert s.position()[3] == pytest.approx(1.0, abs=0.05)  # still flying the reset velocity
    s.run(2.0)
    assert "Guided: setpoint timeout, stopping" in [t for _, t in s.texts()]
    s.ap.reset(on_ground=True)
    assert s.ap.mode == "STABILIZE" and not s.ap.following_setpoints
    assert s.ap.time == pytest.approx(4.1)  # the autopilot's clock carries on across resets


def test_lockstep_over_mavlink_reproduces_the_in_process_trajectory(session):
    """The design's promise: one code path, two front doors. The same velocities, once via
    MAVLink one setpoint per control period (the sim waiting for each) and once by calling
    the vehicle directly, give the same trajectory, bit for bit."""
    s = session
    ap = s.ap
    ap.reset(position=(0.0, 0.0, -1.5))
    twin = Quadrotor()
    twin.reset(position=(0.0, 0.0, -1.5))
    # values exact in float32, so the MAVLink encoding is lossless
    plan = [(0.25 * (k % 9) - 1.0, 0.5 * ((k // 7) % 3) - 0.5) for k in range(60)]
    for vx, vy in plan:
        n = ap.setpoints_received
        s.setpoint(vx, vy)
        while ap.setpoints_received == n:  # the lockstep loop: wait, keep the link alive
            ap.wait(0.05)
            ap.keepalive()
        ap.step(PERIOD)
        twin.set_velocity_target((vx, vy), 1.5, frame="ned")
        twin.advance(PERIOD)
        s.drain()
    np.testing.assert_array_equal(ap.quad.state.position, twin.state.position)
    np.testing.assert_array_equal(ap.quad.state.velocity, twin.state.velocity)
