"""Asking an autopilot for a message at a rate: MAV_CMD_SET_MESSAGE_INTERVAL, written once.

Why: the camera node (``gyro``) and the virtual tunnel (``pose_from``) both ask for
ATTITUDE and LOCAL_POSITION_NED streams. param1 is the message id, param2 the interval in µs,
and every other parameter stays 0: PX4 denies the command when an unused one is not, and
ArduPilot ignores them.
"""

from __future__ import annotations

from typing import Any

MAV_CMD_SET_MESSAGE_INTERVAL = 511  # common.xml; the same in every dialect


def set_message_interval(mav: Any, target_system: int, target_component: int, msg_id: int,
                         interval_us: int) -> None:
    """Send the request on ``mav`` (a pymavlink ``MAVLink``, e.g. ``conn.mav``); no answer is
    waited for: the stream's arrival is what the caller watches."""
    mav.command_long_send(target_system, target_component, MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                          float(msg_id), float(interval_us), 0.0, 0.0, 0.0, 0.0, 0.0)
