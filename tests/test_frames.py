"""The flow-frame wire format and gap counting."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from bee_sitl.frames import FLOW_HEADER, FlowFrame, GapCounter


def test_round_trip_is_bit_identical() -> None:
    rng = np.random.default_rng(0)
    f = FlowFrame(seq=41, t=2.05, position=np.array([1.0, -2.0, -1.5]),
                  velocity=np.array([0.5, 0.1, 0.0]), euler=np.array([0.01, -0.02, 0.3]),
                  obs=rng.standard_normal((3, 60, 80)).astype(np.float32))
    payload, att = f.encode()
    assert len(payload) == 3 * 60 * 80 * 4 and len(att) == FLOW_HEADER.size == 104
    g = FlowFrame.decode(payload, att)
    assert g.seq == 41 and g.t == 2.05
    np.testing.assert_array_equal(g.obs, f.obs)
    np.testing.assert_array_equal(g.position, f.position)
    # documented layout: seq at byte 16, time at 24, position at 32 (docs/frames.md)
    assert struct.unpack_from("<Q", att, 16)[0] == 41
    assert struct.unpack_from("<d", att, 24)[0] == 2.05
    assert struct.unpack_from("<3d", att, 32) == (1.0, -2.0, -1.5)


def test_bad_frames_are_refused() -> None:
    f = FlowFrame(0, 0.0, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros((3, 4, 5), np.float32))
    payload, att = f.encode()
    with pytest.raises(ValueError, match="attachment of 3 bytes"):
        FlowFrame.decode(payload, b"abc")
    with pytest.raises(ValueError, match="not a bee-sitl v1 frame"):
        FlowFrame.decode(payload, b"XXXX" + att[4:])
    with pytest.raises(ValueError, match="header says 3x4x5"):
        FlowFrame.decode(payload[:-4], att)


def test_gap_counter() -> None:
    g = GapCounter()
    assert [g.see(s) for s in (0, 1, 2, 2, 5, 6, 4)] == [0, 0, 0, 0, 2, 0, 0]
    assert g.lost == 2 and g.received == 7 and g.last == 6
