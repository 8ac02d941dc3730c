"""A pymavlink script written the way users write them, against the autopilot in real time.

Here the simulation runs on its own in a background thread (``vehicle.autopilot.run`` at 8x
real time) and the client blocks on pymavlink's helpers (``wait_heartbeat``,
``motors_armed_wait``, ...) exactly as it would against ArduCopter SITL. Durations are read
from the vehicle's own clock (``time_boot_ms``), never from the wall clock, so the checks hold
however loaded the machine is.
"""

from __future__ import annotations

import math
import threading
import time

import pytest
from pymavlink import mavutil

from vehicle import Quadrotor
from vehicle.autopilot import Autopilot, run

SPEEDUP = 8.0


@pytest.fixture
def sim():
    """An autopilot on a free port, flown in real time x SPEEDUP by a runner thread."""
    ap = Autopilot(Quadrotor(), url="tcpin:127.0.0.1:0")
    stop = threading.Event()
    runner = threading.Thread(target=run, args=(ap,), kwargs={"speedup": SPEEDUP, "stop": stop},
                              name="autopilot-runner", daemon=True)
    runner.start()
    yield ap
    stop.set()
    runner.join(timeout=5.0)
    ap.close()
    assert not runner.is_alive()


def wait_sim_time(master, seconds: float):
    """Block until the vehicle's clock has advanced ``seconds``; return the last position."""
    first = master.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
    m = first
    while m.time_boot_ms - first.time_boot_ms < seconds * 1000:
        m = master.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
    return m


@pytest.mark.timeout(60)
def test_a_pymavlink_script_flies_it_like_arducopter(sim):
    port = sim.urls[0].rsplit(":", 1)[1]

    # --- the user's script, as it would be written for ArduCopter SITL -------------------
    master = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}")
    try:
        master.wait_heartbeat(timeout=10)
        assert (master.target_system, master.flightmode) == (1, "STABILIZE")
        # ArduCopter streams nothing but the HEARTBEAT until asked (SRn_ defaults 0): ask for
        # every group at 10 Hz, as MAVProxy does on connect
        master.mav.request_data_stream_send(master.target_system, master.target_component,
                                            mavutil.mavlink.MAV_DATA_STREAM_ALL, 10, 1)

        master.set_mode("GUIDED")
        ack = master.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        assert ack.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE
        assert ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
        master.set_mode_apm("GUIDED")  # the explicit form: same command, already there

        master.arducopter_arm()
        master.motors_armed_wait()

        master.mav.command_long_send(master.target_system, master.target_component,
                                     mavutil.mavlink.MAV_CMD_NAV_TAKEOFF, 0,
                                     0, 0, 0, 0, 0, 0, 1.5)
        ack = master.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        assert ack.command == mavutil.mavlink.MAV_CMD_NAV_TAKEOFF
        assert ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
        while True:
            pos = master.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
            if pos.z < -1.45:
                break
        assert master.flightmode == "GUIDED" and master.motors_armed()

        # fly east at 1 m/s for 2 s of vehicle time, streaming setpoints
        start = master.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
        while True:
            master.mav.set_position_target_local_ned_send(
                0, master.target_system, master.target_component,
                mavutil.mavlink.MAV_FRAME_LOCAL_NED, 0x0DC7,
                0, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0)
            pos = master.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
            if pos.time_boot_ms - start.time_boot_ms >= 2000:
                break
            time.sleep(0.01)
        # the first setpoint lands up to a telemetry period late: 1.5-2.1 m less that slack
        assert 1.3 <= pos.y - start.y <= 2.1
        assert abs(pos.x - start.x) < 0.1 and abs(pos.z + 1.5) < 0.05

        # stop streaming: ArduCopter's GUID_TIMEOUT (3 s) stops the vehicle
        text = master.recv_match(type="STATUSTEXT", blocking=True, timeout=5)
        assert "timeout" in text.text
        pos = wait_sim_time(master, 1.5)
        assert math.hypot(pos.vx, pos.vy) < 0.1

        master.set_mode("LAND")
        master.motors_disarmed_wait()
        pos = master.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
        assert pos.z > -0.1  # on the floor
    finally:
        master.close()
    assert sim.setpoints_received > 0


@pytest.mark.timeout(30)
def test_runner_paces_sim_time_to_speedup_times_wall_time():
    ap = Autopilot(Quadrotor(), url="tcpin:127.0.0.1:0")
    stop = threading.Event()
    runner = threading.Thread(target=run, args=(ap,), kwargs={"speedup": 10.0, "stop": stop},
                              daemon=True)
    try:
        t0 = time.monotonic()
        runner.start()
        time.sleep(1.0)
        stop.set()
        runner.join(timeout=5.0)
        wall = time.monotonic() - t0
        # never ahead of 10x; behind only if this machine is starved
        assert 0.5 * 10.0 * wall <= ap.time <= 10.0 * wall + ap.control_period
    finally:
        stop.set()
        ap.close()
    assert not runner.is_alive()


@pytest.mark.timeout(30)
def test_runner_duration_and_unpaced_mode():
    with Autopilot(Quadrotor(), url="tcpin:127.0.0.1:0") as ap:
        run(ap, speedup=math.inf, duration=2.0)
        assert ap.time == pytest.approx(2.0)
        with pytest.raises(ValueError, match="speedup"):
            run(ap, speedup=0.0)
