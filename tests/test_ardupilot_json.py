"""ArduPilot's JSON SITL protocol against bee_sitl.flight.ardupilot, through a stand-in.

The stand-in (tests/ardupilot_standin.py) plays ArduPilot's side as the protocol describes
it; the real firmware is not needed. Expected numbers are derived by hand from the airframe
(docs/airframe.md): T_max = 6.537 N per rotor, m = 1.0 kg, motors at (+-0.159, +-0.159) m,
Ixx = 0.00759 kg m^2, a 30 ms motor lag; frames at 400 Hz.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from ardupilot_standin import ArduPilotStandIn

from bee_sitl.flight.ardupilot import JsonPhysics, esc_commands
from bee_sitl.flight.sim import SimConfig
from bee_sitl.frames import FlowFrame, zenoh_config

IDLE = [1000] * 4
HOVER = [1375] * 4  # ESC 0.375 = m g / (4 T_max): 4 x 0.375 x 6.537 N = 9.806 N, m g = 9.807 N
DT = 1.0 / 400


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def physics(opt: SimConfig | None = None, publish: bool = False
            ) -> Iterator[tuple[JsonPhysics, ArduPilotStandIn]]:
    """The physics serving in a thread and a stand-in talking to it; both closed after."""
    phys = JsonPhysics(opt or SimConfig(tunnel="basic", quiet=True), json_port=0,
                       publish=publish)
    thread = threading.Thread(target=phys.serve, daemon=True)
    thread.start()
    ap = ArduPilotStandIn(phys.port)
    try:
        yield phys, ap
    finally:
        phys.stopping = True
        thread.join(timeout=5)
        ap.close()
        phys.close()
        assert not thread.is_alive()


def test_pwm_to_esc_command_is_linear_and_clipped() -> None:
    assert esc_commands((1000, 1375, 2000, 2100, 0, 1500)) == [0.0, 0.375, 1.0, 1.0]


def test_at_rest_on_the_floor_the_imu_reads_gravity_and_no_rotation() -> None:
    with physics() as (phys, ap):
        replies = ap.fly(IDLE, 400)
        spawn = phys.spawn  # the vehicle sits on the floor below the spawn's (x, y)
    last = replies[-1]
    np.testing.assert_allclose(last["accel_body"], [0.0, 0.0, -9.81], atol=0.02)
    np.testing.assert_allclose(last["gyro"], [0.0, 0.0, 0.0], atol=1e-4)
    np.testing.assert_allclose(last["velocity"], [0.0, 0.0, 0.0], atol=1e-3)
    np.testing.assert_allclose(last["position"][:2], spawn[:2], atol=1e-3)
    assert -0.2 < last["position"][2] < 0.0  # CG just above the floor (NED: up is negative)
    np.testing.assert_allclose(last["quaternion"], [1.0, 0.0, 0.0, 0.0], atol=1e-3)


def test_hover_pwm_holds_the_height_from_an_airborne_start() -> None:
    with physics(SimConfig(tunnel="basic", start="air", quiet=True)) as (phys, ap):
        z0 = float(phys.quad.state.position[2])
        replies = ap.fly(HOVER, 400)  # 1 s
    z = np.array([r["position"][2] for r in replies])
    assert np.max(np.abs(z - z0)) < 0.02
    # 9.806 N against 9.807 N: a 1.5 mm/s^2 imbalance, far below the 2 cm bound
    np.testing.assert_allclose(replies[-1]["accel_body"], [0.0, 0.0, -9.81], atol=0.05)


# Each pair +0.05 above hover, the other pair -0.05 (PWM 1375 +- 50), after 0.1 s through the
# 30 ms motor lag (0.1 - 0.03 (1 - e^(-0.1/0.03)) = 0.0711 s of full moment):
# - 1 and 4 (right side): 4 x 0.05 x 6.537 N x 0.159 m = 0.208 N m about x, / Ixx 0.00759 =
#   27.4 rad/s^2, right side up = roll left: p = -27.4 x 0.0711 = -1.95 rad/s;
# - 1 and 3 (front): 0.208 N m about y, / Iyy 0.00884 = 23.5 rad/s^2, nose up: q = +1.67;
# - 1 and 2 (CCW): rotor torque kQ/kT = 0.0133 m per N, 4 x 0.327 N x 0.0133 m = 0.0174 N m
#   about body z (down), / Izz 0.01591 = 1.09 rad/s^2, nose right: r = +0.078.
# The two other axes stay still (< 5 % of it).
@pytest.mark.parametrize("pwm, axis, rate", [
    ([1425, 1325, 1325, 1425], 0, -1.95),
    ([1425, 1325, 1425, 1325], 1, 1.67),
    ([1425, 1425, 1325, 1325], 2, 0.078),
], ids=["right pair rolls left", "front pair pitches up", "ccw pair yaws right"])
def test_each_motor_pair_turns_the_body_as_arducopter_numbers_them(pwm: list[int], axis: int,
                                                                   rate: float) -> None:
    with physics(SimConfig(tunnel="basic", start="air", quiet=True)) as (_, ap):
        replies = ap.fly(pwm, 40)
    gyro = replies[-1]["gyro"]
    assert gyro[axis] == pytest.approx(rate, rel=0.15)
    assert all(abs(g) < 0.05 * abs(rate) for i, g in enumerate(gyro) if i != axis)


def test_timestamps_advance_one_frame_per_packet_and_repeats_do_not_advance() -> None:
    with physics() as (phys, ap):
        replies = ap.fly(IDLE, 50)
        assert [r["timestamp"] for r in replies] == [(k + 1) / 400 for k in range(50)]
        again = ap.frame(IDLE, frame_count=49)  # the last frame again: answered, not advanced
        assert again["timestamp"] == 50 / 400 and ap.raw[-1] == ap.raw[-2]
        assert phys.repeats == 1


def test_skipped_frames_advance_time_and_are_counted() -> None:
    with physics() as (phys, ap):
        ap.fly(IDLE, 5)  # frames 0..4: t = 5/400
        reply = ap.frame(IDLE, frame_count=10)  # 5..9 lost
        assert reply["timestamp"] == 11 / 400
        assert phys.lost == 5


def test_backwards_frame_count_is_a_restart_back_at_the_spawn() -> None:
    with physics() as (phys, ap):
        ap.fly([1700] * 4, 200)  # climbs off the floor
        up = ap.frame(IDLE)
        assert up["position"][2] < -0.5
        reply = ap.frame(IDLE, frame_count=0)
        assert reply["timestamp"] == DT
        assert phys.restarts == 1
        np.testing.assert_allclose(reply["position"][:2], phys.spawn[:2], atol=1e-6)
        assert -0.2 < reply["position"][2] < 0.0


def test_a_frame_rate_off_the_physics_step_is_refused_in_one_line(
        capsys: pytest.CaptureFixture[str]) -> None:
    with physics() as (phys, ap):
        ap.frame_rate = 1200  # ArduPilot's SITL before SIM_RATE_HZ 400 takes hold
        assert ap.frame(IDLE)["timestamp"] == DT
        assert ap.frame(IDLE)["timestamp"] == 2 * DT
        ap.frame_rate = 200  # two physics steps a frame
        assert ap.frame(IDLE)["timestamp"] == 4 * DT
    err = capsys.readouterr().err
    assert err.count("frame_rate 1200 Hz refused") == 1
    assert phys.refused_rates == {1200}


def test_two_identical_runs_give_bit_identical_replies() -> None:
    runs = []
    for _ in range(2):
        with physics(SimConfig(tunnel="basic", start="air", seed=3, quiet=True)) as (_, ap):
            ap.fly(HOVER, 30)
            ap.fly([1425, 1325, 1325, 1425], 30)
            ap.frame(IDLE, frame_count=100)
            runs.append(b"".join(ap.raw))
    assert runs[0] == runs[1]


def zenoh_frames(phys: Any, endpoint: str, vehicle: str, fly: Callable[[], object],
                 want: int = 10) -> tuple[list[FlowFrame], list[bytes]]:
    """The flow frames and states a firmware physics publishes while ``fly()`` drives it
    (``want`` frames at least, within 10 s), heard by a Zenoh subscriber at ``endpoint``
    that matched before the first: shared by the ArduPilot and PX4 physics' tests."""
    import zenoh

    flows: list[FlowFrame] = []
    states: list[bytes] = []
    session = zenoh.open(zenoh_config(connect=[endpoint]))
    try:
        subs = [session.declare_subscriber(f"bee/{vehicle}/flow", lambda s: flows.append(
            FlowFrame.decode(s.payload.to_bytes(), s.attachment.to_bytes()))),
                session.declare_subscriber(f"bee/{vehicle}/state",
                                           lambda s: states.append(s.payload.to_bytes()))]
        deadline = time.monotonic() + 20
        while not phys.out._flow.matching_status.matching:
            assert time.monotonic() < deadline, "no subscriber matched"
            time.sleep(0.05)
        fly()
        deadline = time.monotonic() + 10
        while len(flows) < want and time.monotonic() < deadline:
            time.sleep(0.05)
        for sub in subs:
            sub.undeclare()
    finally:
        session.close()
    return flows, states


def test_flow_frames_and_state_arrive_on_zenoh() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    opt = replace(SimConfig(tunnel="basic", start="air", quiet=True), vehicle="apj",
                  listen=(endpoint,))
    with physics(opt, publish=True) as (phys, ap):
        flows, states = zenoh_frames(phys, endpoint, "apj", lambda: ap.fly(HOVER, 200))  # 0.5 s
    assert len(flows) >= 10
    shape = phys.scene.render().obs.shape
    assert all(f.obs.shape == shape for f in flows)
    ts = [f.t for f in flows if f.seq > 0]
    np.testing.assert_allclose(np.diff(ts), 0.05, atol=1e-9)
    assert b'"source":"ardupilot"' in states[-1].replace(b" ", b"")
    assert b'"crashed":null' in states[-1].replace(b" ", b"")


def test_touching_a_wall_is_reported_and_the_physics_flies_on(
        capsys: pytest.CaptureFixture[str]) -> None:
    """A wall 0.30 m beside the CG (wall at y = 0.6, CG at 0.3) is inside the rotor disks'
    radius (docs/airframe.md)."""
    from conftest import corridor

    with physics(SimConfig(tunnel="basic", start="air", quiet=True)) as (phys, ap):
        phys.scene.tunnel = corridor(starboard_y=0.60)
        phys.spawn = np.array([-3.5, 0.30, -1.5])
        assert phys.quad.radius > 0.30
        phys.reset()
        ap.fly(HOVER, 20)  # one control period: the collision check runs
        assert phys.crashed is not None
        ap.fly(HOVER, 20)  # ArduPilot's to handle: the frames keep coming
    assert "crashed into the" in capsys.readouterr().err


def test_run_serves_the_port_and_ends_cleanly_on_sigterm() -> None:
    """``ardupilot.run`` as ``bee-sitl sim --physics-for ardupilot`` will call it."""
    import signal
    import subprocess
    import sys

    port = free_port(socket.SOCK_DGRAM)
    code = ("import dataclasses, sys\n"
            "from bee_sitl.flight import ardupilot\n"
            "from bee_sitl.flight.sim import SimConfig\n"
            "opt = dataclasses.replace(SimConfig(tunnel='basic'),\n"
            f"    listen=('tcp/127.0.0.1:{free_port()}',))\n"
            f"opt.json_port = {port}\n"
            "sys.exit(ardupilot.run(opt))\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE, text=True)
    ap = ArduPilotStandIn(port, timeout=1.0)
    try:
        deadline = time.monotonic() + 60
        while True:  # as ArduPilot does: re-send until the physics answers
            ap.send(IDLE)
            try:
                assert ap.receive() is not None
                break
            except (TimeoutError, ConnectionRefusedError):
                assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.3)  # answers to re-sent copies of frame 0 (same bytes): drop them
        ap.sock.setblocking(False)
        while True:
            try:
                ap.sock.recv(65000)
            except BlockingIOError:
                break
        ap.sock.settimeout(10.0)
        ap.buffer = b""
        ap.frame_count = 1
        assert ap.fly(IDLE, 10)[-1]["timestamp"] == 11 / 400
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
        assert proc.returncode == 0
        assert "0 frames lost" in err and "0 restarts" in err
    finally:
        ap.close()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
