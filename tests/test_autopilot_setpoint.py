"""The SET_POSITION_TARGET_LOCAL_NED parser on its own: a message and a few vehicle facts in,
a target, a rejection or nothing out. Every expectation is worked out by hand from
ArduCopter's rules (docs/autopilot.md), no autopilot or socket involved.
"""

from __future__ import annotations

import dataclasses
import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from vehicle.airframe.params import load_params, to_si
from vehicle.autopilot.setpoint import FORCE, Rejection, Setpoint, parse

M = mavlink
VEL = 0x0DC7  # velocity only (x, y, z, accelerations, yaw, yaw rate ignored)
VEL_Z = 0x0DC3  # velocity + z (x, y ignored; vz checked but not flown)
Z_ONLY_VZ_IGNORED = 0x0DE3  # vx, vy + z, vz ignored too
VEL_YAW = 0x09C7  # velocity + yaw
VEL_YAW_RATE = 0x05C7  # velocity + yaw rate
# The facts: yaw 0, yaw target 0, 1.5 m up, climb limits 2.5 m/s up and 1.5 m/s down
# (quad450.parm's WPNAV_SPEED_UP = 250 cm/s, WPNAV_SPEED_DN = 150 cm/s).
FACTS = {"yaw": 0.0, "yaw_target": 0.0, "height": 1.5, "speed_up": 2.5, "speed_down": 1.5}


def msg(vx: float = 0.0, vy: float = 0.0, vz: float = 0.0, *, z: float = 0.0,
        yaw: float = 0.0, yaw_rate: float = 0.0, mask: int = VEL,
        frame: int = M.MAV_FRAME_LOCAL_NED) -> M.MAVLink_set_position_target_local_ned_message:
    return M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, frame, mask, 0.0, 0.0, z, vx, vy, vz, 0.0, 0.0, 0.0, yaw, yaw_rate)


def sp(m: M.MAVLink_set_position_target_local_ned_message, **facts: float) -> Setpoint:
    out = parse(m, **{**FACTS, **facts})
    assert isinstance(out, Setpoint), out
    return out


def test_the_facts_match_the_parameter_file():
    p = load_params()
    assert to_si("WPNAV_SPEED_UP", p["WPNAV_SPEED_UP"]) == FACTS["speed_up"]
    assert to_si("WPNAV_SPEED_DN", p["WPNAV_SPEED_DN"]) == FACTS["speed_down"]


def test_local_ned_velocity_passes_through_and_keeps_height_and_yaw():
    assert sp(msg(1.0, -0.5)) == Setpoint((1.0, -0.5), 0.0, None, None, 0.0)


def test_body_frame_turns_by_the_current_yaw():
    # yaw 90 deg: the nose points east, so forward (vx = 1) is east: vn = cos 90 = 0, ve = 1
    for frame in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED):
        out = sp(msg(1.0, frame=frame), yaw=math.pi / 2)
        assert out.vel == pytest.approx((0.0, 1.0), abs=1e-15)
    # and starboard (vy = 1) is south
    assert sp(msg(0.0, 1.0, frame=M.MAV_FRAME_BODY_NED), yaw=math.pi / 2).vel == \
        pytest.approx((-1.0, 0.0), abs=1e-15)
    # LOCAL frames ignore the yaw
    assert sp(msg(1.0), yaw=math.pi / 2).vel == (1.0, 0.0)


def test_z_is_from_the_floor_in_local_ned_and_from_the_vehicle_in_offset_frames():
    assert sp(msg(z=-1.8, mask=VEL_Z)).height == pytest.approx(1.8)
    # 1.5 m up, z = -0.5 (0.5 m further up): 2.0 m
    for frame in (M.MAV_FRAME_LOCAL_OFFSET_NED, M.MAV_FRAME_BODY_OFFSET_NED):
        assert sp(msg(z=-0.5, mask=VEL_Z, frame=frame)).height == pytest.approx(2.0)
    assert sp(msg(z=0.25, mask=VEL_Z, frame=M.MAV_FRAME_LOCAL_OFFSET_NED)).height == \
        pytest.approx(1.25)


def test_a_height_below_the_floor_is_rejected():
    assert parse(msg(z=0.5, mask=VEL_Z), **FACTS) == Rejection("height -0.50 m below the floor")
    # offset: 1.5 m up, 2 m down
    assert parse(msg(z=2.0, mask=VEL_Z, frame=M.MAV_FRAME_LOCAL_OFFSET_NED), **FACTS) == \
        Rejection("height -0.50 m below the floor")


def test_vz_is_a_climb_rate_clipped_to_wpnav_speed_up_and_down():
    assert sp(msg(vz=-1.0)).climb == 1.0  # NED: vz = -1 is 1 m/s up
    assert sp(msg(vz=0.5)).climb == -0.5
    assert sp(msg(vz=-5.0)).climb == 2.5  # WPNAV_SPEED_UP
    assert sp(msg(vz=5.0)).climb == -1.5  # WPNAV_SPEED_DN
    assert sp(msg(vz=-5.0), speed_up=0.7).climb == 0.7
    # with z given, vz is ignored: height target, no climb
    out = sp(msg(vz=-5.0, z=-2.0, mask=VEL_Z))
    assert (out.climb, out.height) == (0.0, 2.0)


def test_nan_in_a_used_field_is_rejected_in_an_ignored_one_not():
    nan = math.nan
    for m in (msg(nan), msg(0.0, nan), msg(vz=nan), msg(z=nan, mask=VEL_Z),
              msg(yaw=nan, mask=VEL_YAW), msg(yaw_rate=math.inf, mask=VEL_YAW_RATE)):
        assert parse(m, **FACTS) == Rejection("not a finite number")
    assert sp(msg(1.0, z=nan, yaw=nan, yaw_rate=nan)).vel == (1.0, 0.0)
    assert sp(msg(1.0, vz=nan, z=-1.0, mask=Z_ONLY_VZ_IGNORED)).height == 1.0
    # with z, an unignored vz is still checked (ArduCopter's sanity check), though not flown
    assert parse(msg(1.0, vz=nan, z=-1.0, mask=VEL_Z), **FACTS) == \
        Rejection("not a finite number")


def test_a_speed_above_1000_m_s_is_rejected():
    assert parse(msg(1000.5), **FACTS) == Rejection("speed above 1000 m/s")
    assert parse(msg(0.0, -2000.0), **FACTS) == Rejection("speed above 1000 m/s")
    assert parse(msg(vz=1001.0), **FACTS) == Rejection("speed above 1000 m/s")
    assert sp(msg(1000.0)).vel == (1000.0, 0.0)  # the limit itself passes
    assert sp(msg(1.0, vz=5000.0, z=-1.0, mask=Z_ONLY_VZ_IGNORED)).vel == (1.0, 0.0)


def test_a_height_above_1000_m_is_rejected():
    # LOCAL_NED z = -1e30: 1e30 m up (finite, and a float32 on the wire)
    assert parse(msg(z=-1e30, mask=VEL_Z), **FACTS) == Rejection("height 1e+30 m above 1000 m")
    # offset: 1.5 m up, 998.6 m further up = 1000.1 m
    assert parse(msg(z=-998.6, mask=VEL_Z, frame=M.MAV_FRAME_LOCAL_OFFSET_NED), **FACTS) == \
        Rejection("height 1e+03 m above 1000 m")
    assert sp(msg(z=-1000.0, mask=VEL_Z)).height == 1000.0  # the limit itself passes
    assert sp(msg(1.0, z=-1e30)).vel == (1.0, 0.0)  # z ignored: not checked


def test_a_yaw_rate_above_1080_deg_s_is_rejected():
    # 1080 deg/s = 6 pi rad/s = 18.85 rad/s, ATC_RATE_Y_MAX's top
    for rate in (1e30, -1e30, 18.9, -18.9):
        assert parse(msg(yaw_rate=rate, mask=VEL_YAW_RATE), **FACTS) == \
            Rejection("yaw rate above 1080 deg/s")
    assert sp(msg(yaw_rate=18.8, mask=VEL_YAW_RATE)).yaw_rate == 18.8
    assert sp(msg(1.0, yaw_rate=1e30)).vel == (1.0, 0.0)  # yaw rate ignored: not checked


def test_force_targets_are_dropped_without_a_word():
    force = (VEL & ~0x1C0) | FORCE  # accelerations used, as forces
    assert parse(msg(1.0, mask=force), **FACTS) is None
    # the force bit with every acceleration ignored changes nothing
    assert sp(msg(1.0, mask=VEL | FORCE)).vel == (1.0, 0.0)


def test_unsupported_frames_and_masks_are_rejected():
    assert parse(msg(1.0, frame=M.MAV_FRAME_GLOBAL), **FACTS) == \
        Rejection("frame 0 unsupported")
    assert parse(msg(1.0, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT), **FACTS) == \
        Rejection(f"frame {M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT} unsupported")
    # position control (x, y used) is not implemented
    assert parse(msg(mask=0x0DC0), **FACTS) == Rejection("type_mask 0x0DC0 unsupported")
    # velocity ignored entirely, z only
    assert parse(msg(mask=0x0DFB), **FACTS) == Rejection("type_mask 0x0DFB unsupported")


def test_yaw_is_absolute_in_local_frames_relative_to_the_target_in_body_frames():
    assert sp(msg(yaw=0.3, mask=VEL_YAW), yaw_target=1.0).yaw == 0.3
    assert sp(msg(yaw=0.3, mask=VEL_YAW, frame=M.MAV_FRAME_BODY_NED), yaw_target=1.0).yaw == \
        pytest.approx(1.3)
    out = sp(msg(yaw_rate=0.4, mask=VEL_YAW_RATE))
    assert (out.yaw, out.yaw_rate) == (None, 0.4)
    # both given: yaw wins, as in ArduCopter
    out = sp(msg(yaw=0.3, yaw_rate=0.4, mask=0x01C7))
    assert (out.yaw, out.yaw_rate) == (0.3, 0.0)


def test_results_are_frozen():
    out = sp(msg(1.0))
    with pytest.raises(dataclasses.FrozenInstanceError):
        out.climb = 1.0  # type: ignore[misc]
