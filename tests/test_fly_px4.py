"""fly against PX4's OFFBOARD rules, on the PX4 stand-in (tests/px4_standin.py) over UDP.

What must hold (PX4's offboard.md and commander, docs/px4.md): OFFBOARD is refused to an armed
vehicle without a setpoint stream, and fly's sequence (stream, OFFBOARD, arm, climb) is taken;
fly never lets the stream pause while it lives (waiting for frames, commands, the landing);
when fly dies, PX4 leaves OFFBOARD one COM_OF_LOSS_T later; fly lands in AUTO.LAND at the end
and on any error; it reads which autopilot it talks to from the HEARTBEAT; signing works as
with ArduPilot. The in-process ones drive fly's own Link and PX4 protocol; the slow ones run
``bee-sitl fly`` with flow frames on Zenoh made from the stand-in's position.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from px4_standin import LAND, LOITER, NAMES, OFFBOARD, RTL, PX4StandIn
from pymavlink import mavutil

import tunnels
from bee_sitl.flight.autopilots import (
    PX4,
    Z_POSITION_XY_VELOCITY,
    ArduPilot,
    attach,
    px4_mode,
)
from bee_sitl.flight.client import EXIT_CONNECT, FlyError, Link
from bee_sitl.flight.launch import free_port

pytestmark = pytest.mark.timeout(120)
M = mavutil.mavlink
QUICK = {"COM_DISARM_LAND": 0.5, "MPC_LAND_SPEED": 1.5}  # a landing in 1.5 s, for time
KEY = bytes(range(1, 33))
PY = [sys.executable, "-m", "bee_sitl.cli"]


def free_udp_port() -> int:
    """A UDP port nobody holds now, for fly's udpin (PX4 SITL's offboard link is 14540)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def standin(**kw) -> tuple[PX4StandIn, int]:
    """A started stand-in sending to a free port, and that port (fly's udpin)."""
    port = free_udp_port()
    return PX4StandIn(remote_port=port, **kw).start(), port


def wait_until(cond, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.02)


def test_offboard_is_refused_without_a_setpoint_stream_and_taken_with_one() -> None:
    px4, port = standin()
    try:
        c = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=245,
                                       source_component=190)
    except BaseException:
        px4.close()
        raise
    try:
        assert c.wait_heartbeat(timeout=10).autopilot == M.MAV_AUTOPILOT_PX4

        def command(cmd: int, *p: float) -> int:
            c.mav.command_long_send(1, 1, cmd, 0, *[*p, 0, 0, 0, 0, 0, 0, 0][:7])
            ack = c.recv_match(type="COMMAND_ACK", condition=f"COMMAND_ACK.command=={cmd}",
                               blocking=True, timeout=5)
            assert ack is not None
            return ack.result

        offboard = (M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6)
        assert command(*offboard, 0, 1) == M.MAV_RESULT_DENIED  # params 4-7 must be 0
        assert command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert command(*offboard) == M.MAV_RESULT_TEMPORARILY_REJECTED  # armed, no stream
        for _ in range(10):  # 0.5 s of hold setpoints, then the same switch is taken
            c.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED,
                                                     Z_POSITION_XY_VELOCITY, 0, 0, -1.0,
                                                     0, 0, 0, 0, 0, 0, 0, 0)
            time.sleep(0.05)
        assert command(*offboard) == M.MAV_RESULT_ACCEPTED
        wait_until(lambda: px4.nav == OFFBOARD, 2, "OFFBOARD")
        wait_until(lambda: px4.nav == RTL, 3, "the failsafe once the stream stops")
    finally:
        c.close()
        px4.close()


def test_fly_takes_off_holds_its_stream_while_waiting_and_lands_px4() -> None:
    px4, port = standin(ground_z=0.4, params=QUICK)  # the local origin: not on the ground
    link = Link(f"udpin:127.0.0.1:{port}", timeout=10)
    try:
        pilot = attach(link)
        assert isinstance(pilot, PX4)
        pilot.prepare(1.5)
        assert px4.armed and px4.nav == OFFBOARD and px4.pos[2] < 0.4 - 1.3
        first = px4.setpoints[0][0]
        assert px4.happened("OFFBOARD") - first >= 0.4  # streamed before the switch
        assert px4.happened("armed") > px4.happened("OFFBOARD")  # armed in OFFBOARD
        pilot.velocity(1.0, 0.0, 0.0)
        link.pause(3.0)  # no frame for 3 s: fly streams its hold, PX4 stays in OFFBOARD
        assert px4.nav == OFFBOARD and abs(px4.vel[0]) < 1e-9  # the hold, after 0.25 s
        assert px4.pos[0] < 0.5
        pilot.finish()
        wait_until(lambda: px4.nav == LOITER, 3, "AUTO.LOITER after the landing")
    finally:
        link.close()
        px4.close()
    times = np.array([t for t, *_ in px4.setpoints])
    assert np.diff(times).max() < 0.15  # never near COM_OF_LOSS_T while fly lived
    assert {mask for _, mask, *_ in px4.setpoints} == {Z_POSITION_XY_VELOCITY}
    assert {round(z, 3) for _, _, z, *_ in px4.setpoints} == {-1.1}  # ground z - 1.5 m
    assert px4.happened(NAMES[LAND]) is not None and px4.happened("disarmed by landing")
    assert px4.happened(NAMES[RTL]) is None and px4.invalid == 0


def test_px4_leaves_offboard_one_com_of_loss_t_after_the_stream_stops() -> None:
    px4, port = standin(params={"COM_OF_LOSS_T": 0.5})
    link = Link(f"udpin:127.0.0.1:{port}", timeout=10)
    try:
        attach(link).prepare(1.0)
        time.sleep(2.0)  # fly frozen: nothing pumps, nothing streams
        gone = px4.happened(NAMES[RTL])
        assert gone is not None, px4.events
        last = max(t for t, *_ in px4.setpoints if t < gone)
        assert 0.5 <= gone - last < 0.65
    finally:
        link.close()
        px4.close()


def test_the_autopilot_is_read_from_its_heartbeat(realtime_ap, capsys) -> None:
    px4, port = standin()
    try:
        with_px4 = Link(f"udpin:127.0.0.1:{port}", timeout=10)
        try:
            assert isinstance(attach(with_px4, "auto"), PX4)
            assert isinstance(attach(with_px4, "ardupilot"), ArduPilot)  # as told, noted
        finally:
            with_px4.close()
    finally:
        px4.close()
    ours = Link(realtime_ap.urls[0].replace("tcpin:", "tcp:"), timeout=10)
    try:
        assert isinstance(attach(ours), ArduPilot)  # our simulated ArduCopter says ArduPilot
    finally:
        ours.close()
    err = capsys.readouterr().err
    assert "fly: autopilot PX4 (HEARTBEAT autopilot 12)" in err
    assert "--autopilot ardupilot, but the HEARTBEAT says MAV_AUTOPILOT 12" in err
    assert "fly: autopilot ArduPilot (HEARTBEAT autopilot 3)" in err


def test_an_autopilot_fly_does_not_speak_is_refused_in_one_line() -> None:
    server = socket.create_server(("127.0.0.1", 0))
    codec = M.MAVLink(None, srcSystem=1, srcComponent=1)
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_GENERIC, 0, 0, 3, 3)

    def serve() -> None:
        conn, _ = server.accept()
        conn.sendall(bytes(hb.pack(codec)))
        time.sleep(2)
        conn.close()

    threading.Thread(target=serve, daemon=True).start()
    link = Link(f"tcp:127.0.0.1:{server.getsockname()[1]}", timeout=5)
    try:
        with pytest.raises(FlyError, match=r"says MAV_AUTOPILOT 0; fly speaks ArduPilot \(3\) "
                                           r"and PX4 \(12\)") as err:
            attach(link)
        assert err.value.code == EXIT_CONNECT
    finally:
        link.close()
        server.close()


def test_signing_with_px4_as_with_ardupilot() -> None:
    px4, port = standin(key=KEY, params=QUICK)
    link = Link(f"udpin:127.0.0.1:{port}", timeout=10)  # no key: PX4 drops its commands
    try:
        with pytest.raises(FlyError, match="give --signing-key") as err:
            attach(link).prepare(1.0)
        assert err.value.code == EXIT_CONNECT and not px4.armed
    finally:
        link.close()
    assert px4.dropped_unsigned > 0
    px4.partner = None  # PX4 takes the next sender (a restarted fly); the stand-in likewise
    link = Link(f"udpin:127.0.0.1:{port}", timeout=10, signing_key=KEY)
    try:
        pilot = attach(link)
        pilot.prepare(1.0)
        assert px4.nav == OFFBOARD and px4.armed
        pilot.finish()
        assert not px4.armed
    finally:
        link.close()
        px4.close()


# -- bee-sitl fly as a process, frames on Zenoh --------------------------------------------


class Frames:
    """Flow frames at 20 Hz made from the stand-in's position, as a sim would publish them:
    tunnel x, y from the spawn point plus the local north, east; z above the ground."""

    def __init__(self, px4: PX4StandIn, endpoint: str, spawn: tuple[float, float]) -> None:
        from bee_sitl.flight.publisher import FramePublisher

        self.px4, self.spawn = px4, spawn
        self.wrong_size = False  # True: frames of a camera the policy was not trained on
        self.pub = FramePublisher("1", [endpoint])
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self) -> None:
        k, due = 0, time.monotonic()
        while not self.stop.is_set():
            x, y, z = self.px4.pos
            shape = (3, 30, 40) if self.wrong_size else (3, 60, 80)
            self.pub.publish(k * 0.05, np.array([self.spawn[0] + x, self.spawn[1] + y,
                                                 z - self.px4.ground_z]),
                             np.array(self.px4.vel), np.zeros(3), np.zeros(shape, np.float32),
                             {})
            k += 1
            due += 0.05
            time.sleep(max(0.0, due - time.monotonic()))

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        self.pub.close()


def hall(tmp: Path, goal_x: float) -> str:
    """20 m wide and empty, the start at x = -4, the goal at ``goal_x``."""
    return str(tunnels.save(tunnels.from_dict({
        "name": "hall", "geometry": {"wall_height": 3.0, "flight_height": 1.5,
                                     "goal_x": goal_x, "bounds_x": [-7.0, 97.0]},
        "walls": {"port": [[-5.0, -10.0], [95.0, -10.0]],
                  "starboard": [[-5.0, 10.0], [95.0, 10.0]]},
        "spawn": {"train": {"x": [-4.5, -3.5], "y": [-0.5, 0.5]},
                  "test": {"x": [-4.5, -3.5], "y": [-0.5, 0.5]}}}), tmp / "hall.toml"))


class Flight:
    """The stand-in, a frame source and ``bee-sitl fly`` on free ports; ended by stop()."""

    def __init__(self, tmp: Path, goal_x: float, **px4: object) -> None:
        tunnel = hall(tmp, goal_x)
        self.px4, port = standin(**px4)
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        try:
            self.frames = Frames(self.px4, endpoint, (-4.0, 0.0))
        except BaseException:
            self.px4.close()
            raise
        self.result = tmp / "fly.json"
        self.fly = subprocess.Popen(
            [*PY, "fly", "--mavlink", f"udpin:127.0.0.1:{port}", "--tunnel", tunnel,
             "--zenoh-connect", endpoint, "--result", str(self.result)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def wait_flying(self, timeout: float = 90) -> None:
        wait_until(lambda: self.fly.poll() is not None or (
            self.px4.nav == OFFBOARD and self.px4.pos[0] > 0.5), timeout, "the flight")
        assert self.fly.poll() is None, self.fly.stderr.read()

    def stop(self) -> tuple[int, str, str]:
        if self.fly.poll() is None:
            self.fly.terminate()
        try:
            out, err = self.fly.communicate(timeout=90)
        except subprocess.TimeoutExpired:
            self.fly.kill()
            out, err = self.fly.communicate()
        self.frames.close()
        self.px4.close()
        return self.fly.returncode, out, err


@pytest.mark.slow
def test_fly_flies_px4_to_the_goal_and_lands(tmp_path: Path) -> None:
    f = Flight(tmp_path, goal_x=1.0)
    try:
        f.fly.wait(120)
    finally:
        code, out, err = f.stop()
    px4 = f.px4
    assert code == 0 and "fly: success after" in out, err
    res = json.loads(f.result.read_text())
    assert res["outcome"] == "success" and res["frames"] > 10, err
    assert "fly: autopilot PX4 (HEARTBEAT autopilot 12)" in err
    assert "PX4 switches to Position mode (COM_OBL_RC_ACT 0), or without RC Return mode" in err
    assert [e for _, e in px4.events if e in NAMES.values()] == [
        "OFFBOARD", "AUTO.LAND", "OFFBOARD", "AUTO.LOITER"]  # landed, left in HOLD
    assert px4.happened("disarmed by landing") and not px4.armed
    times = np.array([t for t, *_ in px4.setpoints])
    assert np.diff(times).max() < 0.2
    assert {round(z, 3) for _, _, z, *_ in px4.setpoints} == {-1.5}


@pytest.mark.slow
def test_killing_fly_mid_flight_makes_px4_leave_offboard(tmp_path: Path) -> None:
    f = Flight(tmp_path, goal_x=90.0)
    try:
        f.wait_flying()
        f.fly.send_signal(signal.SIGKILL)
        f.fly.wait(10)
        killed = time.monotonic()
        wait_until(lambda: f.px4.nav != OFFBOARD, 5, "PX4 to leave OFFBOARD")
    finally:
        f.stop()
    px4 = f.px4
    last = px4.setpoints[-1][0]
    gone = px4.happened(NAMES[RTL])
    assert gone is not None and px4.nav == RTL  # COM_OBL_RC_ACT 0 without RC: NAV_RCL_ACT 2
    assert last < killed and 1.0 <= gone - last < 1.2


@pytest.mark.slow
@pytest.mark.parametrize("how", ["an error", "SIGTERM"])
def test_fly_lands_px4_on_an_error_or_a_signal(tmp_path: Path, how: str) -> None:
    f = Flight(tmp_path, goal_x=90.0)
    try:
        f.wait_flying()
        if how == "SIGTERM":
            f.fly.send_signal(signal.SIGTERM)
        else:  # mid-flight the camera's size changes: every frame is refused from now on
            f.frames.wrong_size = True
        f.fly.wait(90)
    finally:
        code, _, err = f.stop()
    px4 = f.px4
    if how == "an error":
        assert code == 4 and "bee-sitl fly: error: no acceptable flow frame for 5 s" in err, err
        assert "no acceptable flow frame for 5 s; braking and landing" in err
    else:
        assert code == 130 and "interrupted; braking and landing" in err, err
    assert px4.happened(NAMES[LAND]) and px4.happened("disarmed by landing"), px4.events
    assert px4.happened(NAMES[RTL]) is None  # landed by fly, not by PX4's failsafe
    assert px4.user_mode == LOITER and not px4.armed
    assert px4.nav == px4_mode(4, 3)
