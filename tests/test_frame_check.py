"""FrameCheck: which flow frames a consumer may act on (forged, corrupt or wrong-size ones not).

Every case starts from a genuine stream at 20 Hz (period 0.05 s) flying 2 m/s along x.
"""

from __future__ import annotations

import numpy as np
import pytest

from bee_sitl.frames import FlowFrame, FrameCheck

SHAPE = (3, 6, 8)


def frame(seq: int, *, t: float | None = None, x: float | None = None, shape=SHAPE,
          speed: float = 2.0, obs_value: float = 0.1) -> FlowFrame:
    t = 0.05 * seq if t is None else t
    x = speed * 0.05 * seq if x is None else x
    return FlowFrame(seq=seq, t=t, position=np.array([x, 0.0, -1.5]),
                     velocity=np.array([speed, 0.0, 0.0]), euler=np.zeros(3),
                     obs=np.full(shape, obs_value, np.float32))


@pytest.fixture
def check() -> FrameCheck:
    c = FrameCheck(SHAPE, 0.05)
    for k in range(10):
        assert c.check(frame(k)) is None
    return c


def test_a_genuine_stream_with_a_gap_passes(check) -> None:
    assert check.check(frame(15)) is None  # 5 frames lost: 0.25 s, 0.5 m
    assert check.refused == 0


@pytest.mark.parametrize("bad, why", [
    (frame(10, t=999992.80), "sim time"),  # the review's forged frame
    (frame(999999999808), "sequence jump"),
    (frame(5), "sequence 5 after 9"),
    (frame(10, x=50.0), "a jump of"),  # 49 m in 0.05 s
    (frame(10, shape=(3, 6, 7)), "shape 3x6x7, expected 3x6x8"),
    (frame(10, obs_value=float("nan")), "not finite"),
    (frame(10, t=float("inf")), "not finite"),
    (frame(10, speed=1e6), "speed"),
    (frame(10, t=0.45), "sim time"),  # a new sequence number, time standing still
])
def test_a_bad_frame_is_refused_and_changes_nothing(check, bad, why) -> None:
    assert why in (check.check(bad) or "")
    assert check.refused == 1 and check.consecutive_refused == 1
    assert check.last.seq == 9
    assert check.check(frame(10)) is None  # the next genuine frame still passes
    assert check.consecutive_refused == 0


def test_a_repeat_is_not_an_error(check) -> None:
    assert check.check(frame(9)) is None  # lockstep re-sends the same frame
