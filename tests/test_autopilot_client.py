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

        # fly east at 1 m/s for 2 s of vehicle time, streaming setpoints, counted from the first
        # position after GUIDED took the setpoint, on the vehicle's clock (its
        # POSITION_TARGET_LOCAL_NED, on request as in ArduCopter, says when): counted from when
        # the script sent it, the few ms a loaded machine puts between two of its lines are a
        # telemetry period at 8x
        master.mav.command_long_send(master.target_system, master.target_component,
                                     mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                     mavutil.mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
                                     100_000, 0, 0, 0, 0, 0)
        taken = start = None
        while True:
            master.mav.set_position_target_local_ned_send(
                0, master.target_system, master.target_component,
                mavutil.mavlink.MAV_FRAME_LOCAL_NED, 0x0DC7,
                0, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0)
            m = master.recv_match(type=["LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED"],
                                  blocking=True, timeout=5)
            if m.get_type() == "POSITION_TARGET_LOCAL_NED":
                if taken is None and m.vy > 0.99:
                    taken = m.time_boot_ms
            elif taken is not None and start is None and m.time_boot_ms >= taken:
                start = m
            elif start is not None and m.time_boot_ms - start.time_boot_ms >= 2000:
                pos = m
                break
            time.sleep(0.01)
        # 2 m at 1 m/s less the speed-up to it (1.40 m measured), and at most the 0.1 m of a
        # target period more: from the script's own first send it was 1.31 m, 1.26 m when loaded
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
