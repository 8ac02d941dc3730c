"""fly's MAVLink side says each link event once: one line while it waits for the autopilot,
one when the autopilot goes away — not pymavlink's line per retry or per read (a review counted
28 "Connection refused" and 90 "EOF" lines)."""

from __future__ import annotations

import threading
import time

import pytest

from bee_sitl.flight.client import EXIT_CONNECT, FlyError, Link
from bee_sitl.flight.launch import free_port
from vehicle import Quadrotor
from vehicle.autopilot import Autopilot, run

pytestmark = pytest.mark.timeout(60)


def test_waiting_for_an_absent_autopilot_is_one_line(capsys) -> None:
    port = free_port()  # nothing listens there
    with pytest.raises(FlyError) as err:
        Link(f"tcp:127.0.0.1:{port}", timeout=2.0)
    out = capsys.readouterr()
    assert err.value.code == EXIT_CONNECT
    assert out.err.count("fly: waiting for the autopilot") == 1
    assert "sleeping" not in out.out + out.err


def test_an_autopilot_that_goes_away_is_one_line(capsys) -> None:
    ap = Autopilot(Quadrotor(), url="tcpin:127.0.0.1:0")
    stop = threading.Event()
    runner = threading.Thread(target=run, args=(ap,), kwargs={"stop": stop}, daemon=True)
    runner.start()
    port = int(ap.urls[0].rsplit(":", 1)[1])
    link = Link(f"tcp:127.0.0.1:{port}", timeout=10.0)
    try:
        stop.set()
        runner.join(5)
        ap.close()  # the autopilot's end of the socket closes
        for _ in range(50):  # fly keeps pumping, as its loop does
            link.pump()
            link.velocity(0.0, 0.0, 0.0)
            time.sleep(0.01)
        assert not link.alive(5.0) and link.closed == "the autopilot closed the link"
    finally:
        link.close()
    out = capsys.readouterr()
    assert out.err.count("fly: the autopilot closed the link") == 1
    assert "EOF" not in out.out + out.err


def test_guided_is_asked_again_when_the_autopilot_leaves_it_while_arming(realtime_ap,
                                                                          capsys) -> None:
    """ArduCopter still initialising accepts GUIDED, then puts STABILIZE back when its init
    ends, while arming is refused: fly, which took GUIDED for granted, armed in STABILIZE and
    had its NAV_TAKEOFF refused (MAV_RESULT 4). Here the init's reset comes right after fly's
    arming, on our simulated ArduCopter."""
    from bee_sitl.flight.autopilots import ArduPilot
    from vehicle.autopilot import Mode

    link = Link(realtime_ap.urls[0].replace("tcpin:", "tcp:"), timeout=10.0)
    arm = link.arm

    def arm_then_init_resets_the_mode() -> None:
        arm()
        realtime_ap._flight.mode = Mode.STABILIZE  # ArduCopter's init: ModeReason INITIALISED

    link.arm = arm_then_init_resets_the_mode
    try:
        ArduPilot(link).prepare(1.5)
        assert link.mode == int(Mode.GUIDED) and link.armed
        assert realtime_ap.mode == "GUIDED"
    finally:
        link.close()
    err = capsys.readouterr().err
    assert err.count("fly: the autopilot left GUIDED for mode 0 while arming") == 1
