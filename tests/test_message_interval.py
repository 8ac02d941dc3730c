"""MAV_CMD_SET_MESSAGE_INTERVAL as gyro and pose_from send it (bee_sitl/flight/intervals.py).

The bytes are decoded by pymavlink's own parser: param1 the message id, param2 the interval in
µs, params 3 to 7 zero (PX4 denies the command otherwise), confirmation 0.
"""

from __future__ import annotations

import pytest
from pymavlink import mavutil

from bee_sitl.flight.intervals import MAV_CMD_SET_MESSAGE_INTERVAL, set_message_interval

M = mavutil.mavlink


class Wire:
    def __init__(self) -> None:
        self.data = b""

    def write(self, data: bytes) -> None:
        self.data += data


@pytest.mark.parametrize("msg_id, us", [(M.MAVLINK_MSG_ID_ATTITUDE, 20_000),
                                        (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50_000)])
def test_the_command_long_fields(msg_id: int, us: int) -> None:
    wire = Wire()
    sender = M.MAVLink(wire, srcSystem=255, srcComponent=193)
    set_message_interval(sender, 1, 1, msg_id, us)
    msgs = M.MAVLink(None).parse_buffer(wire.data)
    assert msgs is not None and len(msgs) == 1
    cmd = msgs[0]
    assert cmd.get_type() == "COMMAND_LONG"
    assert MAV_CMD_SET_MESSAGE_INTERVAL == M.MAV_CMD_SET_MESSAGE_INTERVAL == 511
    assert (cmd.target_system, cmd.target_component, cmd.command, cmd.confirmation) \
        == (1, 1, 511, 0)
    assert (cmd.param1, cmd.param2) == (msg_id, us)  # 30 or 32, and µs: exact in a float32
    assert (cmd.param3, cmd.param4, cmd.param5, cmd.param6, cmd.param7) == (0, 0, 0, 0, 0)
    assert (cmd.get_srcSystem(), cmd.get_srcComponent()) == (255, 193)
