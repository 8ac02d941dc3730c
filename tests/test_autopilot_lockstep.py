"""Lockstep's wait over a real autopilot on a loopback port and a plain pymavlink client.

Simulated time never moves here (nobody steps the autopilot), so every number is wall time
set by the test: a stall returns after ``stall_after`` s, then after one control period
(50 ms); re-sends come one per ``resend_period``.
"""

from __future__ import annotations

import math
import time

import pytest
from pymavlink import mavutil

from vehicle import Quadrotor
from vehicle.autopilot import Autopilot
from vehicle.autopilot.lockstep import RESEND_PERIOD, STALL_AFTER, Lockstep

pytestmark = pytest.mark.timeout(60)

M = mavutil.mavlink
SLACK = 0.5  # s: how late a loaded 2-core machine may wake a 1 ms poll loop


@pytest.fixture(scope="module")
def quad() -> Quadrotor:
    return Quadrotor()


@pytest.fixture
def link(quad):
    """An autopilot hovering in GUIDED (following setpoints) and a client it has greeted."""
    ap = Autopilot(quad, url="tcpin:127.0.0.1:0")
    ap.reset()
    port = int(ap.urls[0].rsplit(":", 1)[1])
    client = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255)
    deadline = time.monotonic() + 5.0
    while client.recv_match(type="HEARTBEAT", blocking=False) is None:  # also MAVLink 2 now
        assert time.monotonic() < deadline, "no HEARTBEAT from the autopilot"
        ap.keepalive()
        time.sleep(0.005)
    assert ap.following_setpoints
    yield ap, client
    client.close()
    ap.close()


def send_setpoint(client, vx: float = 0.5) -> None:
    client.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x0DC7,
                                                  0, 0, 0, vx, 0, 0, 0, 0, 0, 0, 0)


def timed(lock: Lockstep, answered: int, stopping=lambda: False) -> tuple[bool, float]:
    t0 = time.monotonic()
    result = lock.wait(answered, stopping)
    return result, time.monotonic() - t0


def test_defaults_are_the_documented_ones():
    assert (RESEND_PERIOD, STALL_AFTER) == (0.2, 3.0)  # docs/design-notes.md


def test_a_setpoint_answers_the_frame(link):
    ap, client = link
    lock = Lockstep(ap)
    send_setpoint(client)
    ok, _ = timed(lock, 0)
    assert ok and lock.setpoints == 1 and not lock.stalled
    assert ap.setpoints_received == 1


def test_an_invalid_setpoint_answers_it_too(link):
    ap, client = link
    lock = Lockstep(ap)
    send_setpoint(client, vx=math.nan)
    ok, _ = timed(lock, 0)
    assert ok and lock.setpoints == 1
    assert (ap.setpoints_received, ap.setpoints_rejected) == (0, 1)


def test_before_the_first_setpoint_it_waits_past_stall_after_and_resends(link):
    ap, _ = link
    sent = []
    lock = Lockstep(ap, resend=lambda: sent.append(time.monotonic()), resend_period=0.05,
                    stall_after=0.1)
    t0 = time.monotonic()
    ok, elapsed = timed(lock, 0, stopping=lambda: time.monotonic() - t0 > 0.6)
    assert not ok  # it was still waiting at 0.6 s, six times stall_after: only stopping ended it
    assert 0.6 <= elapsed < 0.6 + SLACK and not lock.stalled
    # one re-send each time 50 ms have passed since the last: 12 in 0.6 s at most
    assert len(sent) <= elapsed / 0.05
    assert len(sent) >= 6
    assert all(b - a >= 0.05 for a, b in zip([t0, *sent], sent, strict=False))


def test_silence_after_setpoints_stalls_then_each_wait_is_one_control_period(link):
    ap, client = link
    lock = Lockstep(ap, stall_after=0.3)
    send_setpoint(client)
    assert lock.wait(0) and lock.setpoints == 1
    ok, elapsed = timed(lock, 1)  # nobody answers: give up after stall_after
    assert ok and lock.stalled
    assert 0.3 <= elapsed < 0.3 + SLACK
    ok, elapsed = timed(lock, 1)  # still silent: one control period per wait, time runs on
    assert ok and lock.stalled
    assert ap.control_period == 0.05
    assert 0.05 <= elapsed < 0.05 + SLACK
    send_setpoint(client)  # the client is back: lockstep again
    ok, elapsed = timed(lock, 1)
    assert ok and not lock.stalled and lock.setpoints == 2


def test_it_returns_at_once_when_the_autopilot_stops_following(link):
    ap, _ = link
    lock = Lockstep(ap)
    assert ap.set_mode("LOITER") and not ap.following_setpoints
    ok, elapsed = timed(lock, 0)
    assert ok and elapsed < SLACK and lock.setpoints == 0 and not lock.stalled


def test_stopping_ends_the_wait_with_false(link):
    ap, _ = link
    ok, elapsed = timed(Lockstep(ap), 0, stopping=lambda: True)
    assert not ok and elapsed < SLACK


def test_the_vehicle_stays_alive_while_time_stands_still(link):
    ap, client = link
    while client.recv_match(blocking=False) is not None:  # what was sent so far
        pass
    t0 = ap.time
    lock = Lockstep(ap, stall_after=1.2)
    send_setpoint(client)
    assert lock.wait(0)
    assert lock.wait(1) and lock.stalled  # 1.2 s wall of waiting: one wall-clock HEARTBEAT
    assert ap.time == t0  # no simulated time passed
    assert client.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0) is not None
