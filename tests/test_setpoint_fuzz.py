"""The setpoint parser under random input: never raises, and whatever it accepts is finite and
within its documented bounds (hypothesis; CI runs a seeded 300 examples,
``BEE_FUZZ_EXAMPLES=20000`` a long run).

Every field of SET_POSITION_TARGET_LOCAL_NED is drawn from all floats (NaN, infinities, 1e30
included), every type mask and frame, as a hostile client may send them.
"""

from __future__ import annotations

import math
import os

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as v20

from vehicle.autopilot import setpoint

EXAMPLES = int(os.environ.get("BEE_FUZZ_EXAMPLES", "300"))
anything = st.floats(allow_nan=True, allow_infinity=True, width=32)


@settings(max_examples=EXAMPLES, derandomize=True, deadline=None)
@given(mask=st.integers(0, 0xFFFF), frame=st.integers(0, 255),
       fields=st.lists(anything, min_size=11, max_size=11),
       yaw=st.floats(-math.pi, math.pi), height=st.floats(0.0, 50.0))
def test_parse_never_raises_and_accepts_only_bounded_targets(mask, frame, fields, yaw,
                                                             height) -> None:
    msg = v20.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, mask, *fields)
    out = setpoint.parse(msg, yaw=yaw, yaw_target=yaw, height=height, speed_up=2.5,
                         speed_down=1.5)
    assert out is None or isinstance(out, setpoint.Rejection | setpoint.Setpoint)
    if isinstance(out, setpoint.Setpoint):
        values = [*out.vel, out.climb, out.yaw_rate]
        values += [out.height] if out.height is not None else []
        values += [out.yaw] if out.yaw is not None else []
        assert all(math.isfinite(v) for v in values)
        assert max(abs(out.vel[0]), abs(out.vel[1])) <= setpoint.MAX_SPEED * math.sqrt(2)
        assert -1.5 - 1e-9 <= out.climb <= 2.5 + 1e-9  # speed_down, speed_up
        assert out.height is None or out.height <= setpoint.MAX_HEIGHT
        assert abs(out.yaw_rate) <= setpoint.MAX_YAW_RATE
