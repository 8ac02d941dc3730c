"""fly keeps the vehicle safe: checks on the ground, forged frames skipped, SIGTERM lands.

Real processes (sim + fly) on loopback, as in tests/test_sitl.py. What a review found: a wrong
camera size made fly exit 2 in the air; one forged frame made fly report "success after
999992.80 s" and land at x = 0.8 m; SIGTERM killed fly and left the vehicle on its last
setpoint.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from test_sitl import Stack, wait_for
from test_sitl import stderr_so_far as _peek

from bee_sitl.frames import FlowFrame, key, zenoh_config
from bee_sitl.learning.checkpoint import shipped_agents

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]


@pytest.fixture
def agent() -> Path:
    return shipped_agents()[0]


def gcs_of(stack: Stack) -> mavutil.mavfile:
    c = mavutil.mavlink_connection(f"tcp:127.0.0.1:{stack.mav}", source_system=254,
                                   retries=60)
    assert c.wait_heartbeat(timeout=60)
    return c


def armed(c: mavutil.mavfile) -> bool:
    """Armed now: the HEARTBEATs queued so far are old news; the next one says."""
    while c.recv_match(blocking=False) is not None:
        pass
    hb = c.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
    assert hb is not None
    return bool(hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def test_a_camera_of_the_wrong_size_is_refused_on_the_ground(tmp_path: Path, agent) -> None:
    stack = Stack(tmp_path, "--speedup", "2", "--size", "40x30")
    try:
        fly = stack.fly(agent)
        code = fly.wait(120)
        err = fly.stderr.read()
        c = gcs_of(stack)
        try:
            assert not armed(c)  # never took off
        finally:
            c.close()
    finally:
        stack.stop()
    assert code == 2, err
    assert "flow frames have shape 3x30x40, expected 3x60x80" in err


def test_a_forged_frame_is_skipped_and_the_flight_goes_on(tmp_path: Path, agent) -> None:
    import zenoh

    stack = Stack(tmp_path, "--speedup", "2", "--start", "air")
    session = None
    try:
        fly = stack.fly(agent)
        session = zenoh.open(zenoh_config(connect=[stack.endpoint]))
        pub = session.declare_publisher(key("1", "flow"))
        wait_for(lambda: "flying from" in _peek(fly), 120, "the flight to start")
        forged = FlowFrame(seq=10**9, t=999999.0, position=np.array([80.0, 0.0, -1.5]),
                           velocity=np.zeros(3), euler=np.zeros(3),
                           obs=np.zeros((3, 60, 80), np.float32))
        payload, attachment = forged.encode()
        for _ in range(3):
            pub.put(payload, attachment=attachment)
            time.sleep(0.1)
        code = fly.wait(120)
        out, err = fly.stdout.read(), _peek(fly) + fly.stderr.read()
    finally:
        if session is not None:
            session.close()
        stack.stop()
    assert "refused: sequence jump" in err, err
    assert code in (0, 1), err  # the flight's own outcome, whatever it is
    seconds = float(out.split(" after ")[1].split(" s")[0])
    assert seconds < 60  # sim time of the real frames, not the forged 999999 s


def test_sigterm_in_the_air_brakes_and_lands(tmp_path: Path, agent) -> None:
    stack = Stack(tmp_path, "--speedup", "2", "--start", "air")
    c = None
    try:
        fly = stack.fly(agent)
        wait_for(lambda: "flying from" in _peek(fly), 120, "the flight to start")
        c = gcs_of(stack)
        fly.send_signal(signal.SIGTERM)
        code = fly.wait(90)
        err = _peek(fly) + fly.stderr.read()
        assert not armed(c)  # landed and disarmed before fly ended
    finally:
        if c is not None:
            c.close()
        stack.stop()
    assert code == 130, err
    assert "interrupted; braking and landing" in err
