"""SET_POSITION_TARGET_LOCAL_NED read as ArduCopter's GUIDED reads it, as a pure function.

Parsing is kept apart from flying so each of ArduCopter's rules (which type_masks and frames
it takes, what it rejects, how body frames rotate, how vz limits) can be checked by hand on a
message and a few facts about the vehicle, with no autopilot or socket in the way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink

M = mavlink

MAX_SPEED = 1000.0  # m/s, ArduCopter's sane_vel_or_acc_vector limit
# Bounds ArduCopter's GUIDED does not check but we do, so a finite absurdity (1e30) is refused
# like a NaN rather than flown: ATC_RATE_Y_MAX's top (AC_AttitudeControl.cpp @Range 0 1080
# deg/s), and a height no tunnel or flight here comes near (the floats stay exact to mm).
MAX_YAW_RATE = math.radians(1080.0)  # rad/s
MAX_HEIGHT = 1000.0  # m above the floor

# type_mask bits (MAVLink POSITION_TARGET_TYPEMASK): a set bit means "ignore this field".
POS = 0x007
XY = 0x003
VEL = 0x038
VZ = 0x020
ACC = 0x1C0
FORCE = 0x200
YAW = 0x400
YAW_RATE = 0x800
LOCAL_FRAMES = (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED)
BODY_FRAMES = (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)


@dataclass(frozen=True, slots=True)
class Setpoint:
    """A GUIDED target in NED/SI: horizontal velocity, climb rate (m/s up, moving the height
    target), height (m above the floor; None: keep the height target), yaw (rad; None: keep
    the yaw target) and yaw rate (rad/s)."""

    vel: tuple[float, float]
    climb: float
    height: float | None
    yaw: float | None
    yaw_rate: float


@dataclass(frozen=True, slots=True)
class Rejection:
    """A setpoint ArduCopter refuses (and stops for); ``reason`` is said in a STATUSTEXT."""

    reason: str


def parse(msg: mavlink.MAVLink_set_position_target_local_ned_message, yaw: float,
          yaw_target: float, height: float, speed_up: float,
          speed_down: float) -> Setpoint | Rejection | None:
    """The target ``msg`` asks for, a :class:`Rejection`, or None for a force/acceleration
    target (ArduCopter drops those without a word).

    The vehicle facts: ``yaw``, its current yaw (rad; body frames rotate by it),
    ``yaw_target`` (rad; body-frame yaws are relative to it), ``height``, its current height
    (m; offset frames are relative to it), and ``speed_up`` / ``speed_down``, the climb and
    descent limits (m/s, WPNAV_SPEED_UP / WPNAV_SPEED_DN) a vz is clipped to.
    """
    mask, frame = msg.type_mask, msg.coordinate_frame
    if frame not in LOCAL_FRAMES + BODY_FRAMES:
        return Rejection(f"frame {frame} unsupported")
    if mask & FORCE and (mask & ACC) != ACC:
        return None
    pos_bits, vel_bits = mask & POS, mask & VEL
    velocity_only = vel_bits == 0 and pos_bits == POS
    velocity_and_z = vel_bits in (0, VZ) and pos_bits == XY
    if not (velocity_only or velocity_and_z):
        return Rejection(f"type_mask 0x{mask:04X} unsupported")
    use_z = pos_bits == XY
    use_vz = vel_bits == 0
    use_yaw = not mask & YAW
    use_rate = not mask & YAW_RATE
    values = [msg.vx, msg.vy] + ([msg.vz] if use_vz else []) + ([msg.z] if use_z else [])
    values += ([msg.yaw] if use_yaw else []) + ([msg.yaw_rate] if use_rate else [])
    if not all(math.isfinite(v) for v in values):
        return Rejection("not a finite number")
    if max(abs(msg.vx), abs(msg.vy), abs(msg.vz) if use_vz else 0.0) > MAX_SPEED:
        return Rejection(f"speed above {MAX_SPEED:g} m/s")
    if use_rate and abs(msg.yaw_rate) > MAX_YAW_RATE:
        return Rejection(f"yaw rate above {math.degrees(MAX_YAW_RATE):g} deg/s")
    vx, vy = float(msg.vx), float(msg.vy)
    body = frame in BODY_FRAMES
    if body:  # ArduCopter rotates body-frame targets by the vehicle's current yaw
        c, s = math.cos(yaw), math.sin(yaw)
        vx, vy = c * vx - s * vy, s * vx + c * vy
    target_height = None
    climb = 0.0
    if use_z:
        # LOCAL_NED: z from the floor; the offset frames: z relative to where the vehicle is
        local = frame == M.MAV_FRAME_LOCAL_NED
        target_height = -float(msg.z) if local else height - float(msg.z)
        if target_height < 0.0:
            return Rejection(f"height {target_height:.2f} m below the floor")
        if target_height > MAX_HEIGHT:
            return Rejection(f"height {target_height:.3g} m above {MAX_HEIGHT:g} m")
    elif use_vz:
        climb = min(max(-float(msg.vz), -speed_down), speed_up)
    target_yaw = None
    yaw_rate = 0.0
    if use_yaw:
        # BODY frames: relative to the current yaw target (ArduCopter's yaw_relative)
        target_yaw = float(msg.yaw) + (yaw_target if body else 0.0)
    elif use_rate:
        yaw_rate = float(msg.yaw_rate)
    return Setpoint((vx, vy), climb, target_height, target_yaw, yaw_rate)
