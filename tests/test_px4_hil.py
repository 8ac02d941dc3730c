"""PX4's HIL simulator interface against bee_sitl.flight.px4, through a stand-in.

The stand-in (tests/px4_hil_standin.py) plays PX4's side as the protocol describes it; the
real firmware is not needed. Expected numbers are derived by hand from the airframe
(docs/airframe.md: m = 1.0 kg, T_max = 6.537 N per rotor, motors at (+-0.1591, +-0.1591) m,
Ixx, Iyy, Izz = 0.007589, 0.008840, 0.015907 kg m^2, kQ/kT = 0.0133 m, a 30 ms motor lag,
CG 0.0788 m above the floor at rest), the home (CMAC, 584 m AMSL) and the field listed for it
in bee_sitl/flight/magnetic_field.toml. Sensors carry noise (PX4's own SITL levels), so
readings are averaged over many samples; HIL_STATE_QUATERNION is the noise-free truth.
"""

from __future__ import annotations

import math
import signal
import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from px4_hil_standin import PX4HilStandIn
from test_ardupilot_json import zenoh_frames

from bee_sitl.flight.config import SimConfig
from bee_sitl.flight.hil_sensors import EARTH_RADIUS, GPS_UTC_EPOCH_US, magnetic_field
from bee_sitl.flight.px4 import HilPhysics, esc_commands

HOME = (-35.363261, 149.165230, 584.0)  # vehicle.autopilot.DEFAULT_HOME, the sim's default
G0 = 9.80665
IDLE, HOVER = [0.0] * 4, [0.375] * 4  # 4 x 0.375 x 6.537 N = 9.806 N = m g
PERIOD_US = 4000  # 250 Hz


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def hil(opt: SimConfig | None = None, publish: bool = False, air: bool = False
        ) -> Iterator[tuple[HilPhysics, PX4HilStandIn]]:
    """The simulator serving in a thread (as fast as lockstep allows) and a stand-in
    connected to it, answering from its first HIL_SENSOR on; both closed after. ``air``:
    the vehicle hovering 1.5 m above the spawn instead (our test's own start: PX4 has none)."""
    opt = opt or SimConfig(tunnel="basic", quiet=True)
    phys = HilPhysics(replace(opt, speedup=1000.0), hil_port=0, publish=publish)
    if air:
        phys.quad.reset(position=(phys.spawn[0], phys.spawn[1], -1.5), on_ground=False)
        phys.quad.set_motor_commands(HOVER)
    thread = threading.Thread(target=phys.serve, daemon=True)
    thread.start()
    px = PX4HilStandIn(phys.port)
    try:
        yield phys, px
    finally:
        phys.stopping = True
        px.close()
        thread.join(timeout=5)
        phys.close()
        assert not thread.is_alive()


# warm_up: until "PX4" answers once, the sim sends sensors unanswered, paced; on a loaded
# machine two may wait in the socket when the second step reads, and the stand-in answers the
# newer, skipping one. From the sensor the second step answers on, every sensor waits for its
# answer, so tests that count sensors start counting after two steps.


def test_controls_become_the_esc_commands_in_order_and_clipped() -> None:
    assert esc_commands([0.5, 0.0, 1.2, -0.1, 0.9, 0.9]) == [0.5, 0.0, 1.0, 0.0]
    assert esc_commands([math.nan, 0.25, 0.5, 0.75]) == [0.0, 0.25, 0.5, 0.75]


def test_at_rest_on_the_floor_the_sensors_read_gravity_the_home_field_and_isa() -> None:
    with hil() as (phys, px):
        px.fly(IDLE, 2)  # into lockstep (see warm_up)
        start = len(px.received)
        sensors = px.fly(IDLE, 250)  # 1 s
        spawn = phys.spawn
        gps = px.since(start, "HIL_GPS")
        truth = px.since(start, "HIL_STATE_QUATERNION")
    # accelerometer: the floor holds the vehicle up: specific force (0, 0, -g), FRD
    acc = np.mean([[s.xacc, s.yacc, s.zacc] for s in sensors], axis=0)
    np.testing.assert_allclose(acc, [0.0, 0.0, -G0], atol=0.03)  # noise 0.1 / sqrt(250)
    gyro = np.mean([[s.xgyro, s.ygyro, s.zgyro] for s in sensors], axis=0)
    np.testing.assert_allclose(gyro, 0.0, atol=0.003)
    # magnetometer, level and facing north (yaw 0): the field in NED. 0.580124 G, inclination
    # -65.8114 deg, declination 12.8931 deg: horizontal 0.580124 cos 65.8114 = 0.23778 G,
    # north 0.23778 cos 12.8931 = 0.23179, east 0.23778 sin 12.8931 = 0.05306,
    # down 0.580124 sin(-65.8114) = -0.52919
    # Sensor n (time (n + 1) x 4 ms) carries the field when n is even (125 Hz) and the
    # pressure when n is a multiple of 5 (50 Hz): read by the time each carries, as how many
    # of 250 carry which depends on where the count starts (125 or 126, 50 or 51).
    n = [s.time_usec // PERIOD_US - 1 for s in sensors]
    assert n == list(range(n[0], n[0] + 250))
    assert [bool(s.fields_updated & 0b111000000) for s in sensors] == [k % 2 == 0 for k in n]
    assert [bool(s.fields_updated & (1 << 9)) for s in sensors] == [k % 5 == 0 for k in n]
    mags = [[s.xmag, s.ymag, s.zmag] for s in sensors if s.fields_updated & 0b111000000]
    np.testing.assert_allclose(np.mean(mags, axis=0), [0.23179, 0.05306, -0.52919], atol=0.01)
    # barometer: ISA at the CG, 584.079 m: 1013.25 (1 - 0.0065 x 584.079 / 288.15)^5.2559
    # = 945.02 hPa, 15 - 0.0065 x 584.079 = 11.20 degC
    baro = [s for s in sensors if s.fields_updated & (1 << 9)]
    assert np.mean([s.abs_pressure for s in baro]) == pytest.approx(945.02, abs=0.01)
    assert baro[-1].temperature == pytest.approx(11.20, abs=0.01)
    assert baro[-1].pressure_alt == pytest.approx(584.079, abs=0.002)
    # GPS: the spawn's offset from home, a 3D fix, standing still
    lat = HOME[0] + math.degrees(spawn[0] / EARTH_RADIUS)
    lon = HOME[1] + math.degrees(spawn[1] / (EARTH_RADIUS * math.cos(math.radians(HOME[0]))))
    g = gps[-1]
    assert abs(g.lat - lat * 1e7) <= 1 and abs(g.lon - lon * 1e7) <= 1
    assert g.alt == pytest.approx(584079, abs=2)
    assert (g.fix_type, g.eph, g.epv, g.vn, g.ve, g.vd, g.cog) == (3, 30, 40, 0, 0, 0, 65535)
    assert g.satellites_visible >= 6  # EKF2_REQ_NSATS
    # ground truth: level, still, at the same place
    np.testing.assert_allclose(truth[-1].attitude_quaternion, [1, 0, 0, 0], atol=1e-6)
    assert (truth[-1].lat, truth[-1].lon, truth[-1].alt) == (g.lat, g.lon, g.alt)


def test_lockstep_time_moves_one_sensor_period_per_answer_and_never_without_one() -> None:
    with hil() as (phys, px):
        px.step(IDLE)  # into lockstep (see warm_up)
        first = px.step(IDLE)
        times = [s.time_usec for s in px.fly(IDLE, 50)]
        assert times == [first.time_usec + PERIOD_US * (k + 1) for k in range(50)]
        sensor = px.next()  # not answered yet
        steps, late = phys.steps, phys.late
        with pytest.raises(TimeoutError):
            px.next(timeout=0.5)  # nothing moves without the answer
        px.answer(SimpleNamespace(time_usec=sensor.time_usec - PERIOD_US), IDLE)  # stale
        with pytest.raises(TimeoutError):
            px.next(timeout=0.5)  # drives the motors, but is not the answer
        assert phys.steps == steps
        px.answer(sensor, IDLE)
        assert px.next(timeout=5.0).time_usec == sensor.time_usec + PERIOD_US
        assert phys.late == late + 1


def test_before_the_first_answer_the_sensors_flow_unanswered_from_4_ms() -> None:
    opt = SimConfig(tunnel="basic", quiet=True)
    phys = HilPhysics(replace(opt, speedup=50.0), hil_port=0, publish=False)
    thread = threading.Thread(target=phys.serve, daemon=True)
    thread.start()
    px = PX4HilStandIn(phys.port)
    try:
        times = [px.next().time_usec for _ in range(18)]  # ~72 ms: PX4 still booting
        assert times == [PERIOD_US * (k + 1) for k in range(18)]
        assert phys.replies == 0
    finally:
        phys.stopping = True
        px.close()
        thread.join(timeout=5)
        phys.close()


def test_each_message_at_its_rate() -> None:
    with hil() as (_, px):
        px.fly(IDLE, 3)
        start = len(px.received)
        sensors = px.fly(IDLE, 250)  # exactly 1 s of sensor periods
        assert [s.time_usec for s in sensors] == list(range(sensors[0].time_usec,
                                                           sensors[0].time_usec + 250 * PERIOD_US,
                                                           PERIOD_US))
        t0, t1 = sensors[0].time_usec, sensors[-1].time_usec
        gps = [m.time_usec - GPS_UTC_EPOCH_US for m in px.since(start, "HIL_GPS")]
        truth = [m.time_usec for m in px.since(start, "HIL_STATE_QUATERNION")]
    assert all(s.fields_updated & 0b111111 == 0b111111 for s in sensors)  # accel, gyro: 250 Hz
    assert sum(bool(s.fields_updated & 0b111000000) for s in sensors) == 125  # mag
    assert sum(s.fields_updated & 0b1101000000000 == 0b1101000000000 for s in sensors) == 50
    assert all(s.id == 0 for s in sensors)  # the IMU PX4 takes its clock from
    assert sum(t0 <= t <= t1 for t in gps) == 10  # 10 Hz
    assert sum(t0 <= t <= t1 for t in truth) == 50  # 50 Hz
    assert gps == sorted(gps) and np.all(np.diff(gps) == 25 * PERIOD_US)


def test_a_command_on_controls_0_spins_motor_1_only() -> None:
    with hil() as (phys, px):
        px.fly([0.5, 0.0, 0.0, 0.0], 50)  # 0.2 s
        s = phys.quad.state
        np.testing.assert_array_equal(s.motor_commands, [0.5, 0.0, 0.0, 0.0])
        assert s.rotor_speeds[0] > 400 and np.all(s.rotor_speeds[1:] == 0.0)
        assert phys.armed


# Motor i alone 0.1 above hover from the first of 25 answers on: 0.1 x 6.537 N = 0.654 N more
# at its corner. A thrust -T z at FRD (x, y) makes the moment (-y T, x T): roll 0.654 x 0.1591
# / 0.007589 = 13.70 rad/s^2, pitch / 0.008840 = 11.77 rad/s^2; a CCW rotor's drag turns the
# body nose-right: 0.0133 x 0.654 / 0.015907 = 0.547 rad/s^2. Through the 30 ms motor lag a
# step held for d seconds gives d - 0.03 (1 - e^(-d/0.03)) seconds of full moment.
# PX4's motor 1 front-right CCW, 2 back-left CCW, 3 front-left CW, 4 back-right CW:
@pytest.mark.parametrize("motor, signs", [
    (0, (-1, 1, 1)), (1, (1, -1, 1)), (2, (1, 1, -1)), (3, (-1, -1, -1)),
], ids=["1 front-right ccw", "2 back-left ccw", "3 front-left cw", "4 back-right cw"])
def test_each_motor_turns_the_body_as_px4_numbers_them(motor: int,
                                                       signs: tuple[int, int, int]) -> None:
    with hil(air=True) as (_, px):
        px.fly(HOVER, 5)
        start = len(px.received)
        up = list(HOVER)
        up[motor] += 0.1
        sensors = px.fly(up, 25)
        truth = px.since(start, "HIL_STATE_QUATERNION")[-1]  # the noise-free body rates
    d = (truth.time_usec - sensors[0].time_usec) / 1e6  # s since the step was applied
    assert 0.08 <= d <= 0.096
    full = d - 0.03 * (1 - math.exp(-d / 0.03))
    expected = np.array(signs) * np.array([13.70, 11.77, 0.547]) * full
    rates = np.array([truth.rollspeed, truth.pitchspeed, truth.yawspeed])
    np.testing.assert_allclose(rates, expected, rtol=0.06)  # measured: 1-4 % low


def test_closing_the_connection_restarts_at_the_spawn_and_at_4_ms() -> None:
    with hil() as (phys, px):
        px.fly([0.7] * 4, 150)  # climbs off the floor
        assert phys.quad.state.position[2] < -0.2
        px.close()
        px2 = PX4HilStandIn(phys.port)
        try:
            first = px2.next(timeout=5.0)
            assert first.time_usec == PERIOD_US
            assert phys.connections == 2
            np.testing.assert_allclose(phys.quad.state.position[:2], phys.spawn[:2], atol=1e-9)
            assert -0.1 < phys.quad.state.position[2] < 0.0
        finally:
            px2.close()


def test_the_same_seed_and_answers_give_bit_identical_sensors() -> None:
    """The physics and the sensors, stepped as the loop steps them (no socket: how many
    HIL_SENSOR go out before PX4's first answer depends on the wall clock)."""
    script = [IDLE] * 10 + [[0.6] * 4] * 60 + [[0.55, 0.5, 0.5, 0.55]] * 30
    runs = []
    for _ in range(2):
        phys = HilPhysics(SimConfig(tunnel="basic", seed=3, quiet=True), hil_port=0,
                          publish=False)
        try:
            out = b""
            for motors in script:
                phys.quad.set_motor_commands(motors)
                phys.advance(phys.per_sensor)
                out += phys.messages()
                phys.sent += 1
            runs.append(out)
        finally:
            phys.close()
    assert len(runs[0]) > 100 * 60 and runs[0] == runs[1]


def test_the_noise_is_px4s_own_sitl_level() -> None:
    with hil() as (_, px):
        sensors = px.fly(IDLE, 500)
    acc = np.array([[s.xacc, s.yacc, s.zacc] for s in sensors])
    gyro = np.array([[s.xgyro, s.ygyro, s.zgyro] for s in sensors])
    np.testing.assert_allclose(acc.std(axis=0), 0.1, rtol=0.2)
    np.testing.assert_allclose(gyro.std(axis=0), 0.01, rtol=0.2)


def test_a_home_without_a_listed_field_is_refused() -> None:
    assert magnetic_field(HOME).name == "CMAC"
    with pytest.raises(ValueError, match="no magnetic field"):
        magnetic_field((51.5, -0.12, 20.0))
    with pytest.raises(ValueError, match="no magnetic field"):
        HilPhysics(SimConfig(home=(51.5, -0.12, 20.0), quiet=True), hil_port=0, publish=False)


def test_an_airborne_start_is_refused() -> None:
    with pytest.raises(ValueError, match="--start air"):
        HilPhysics(SimConfig(start="air", quiet=True), hil_port=0, publish=False)


def test_touching_a_wall_is_reported_and_px4_flies_on(capsys: pytest.CaptureFixture[str]
                                                       ) -> None:
    """A wall 0.30 m beside the CG (wall at y = 0.6, CG at 0.3) is inside the rotor disks'
    radius (docs/airframe.md)."""
    from conftest import corridor

    with hil() as (phys, px):
        phys.scene.tunnel = corridor(starboard_y=0.60)
        phys.spawn = np.array([-3.5, 0.30, -1.5])
        px.close()  # a new connection: the vehicle back at the (new) spawn
        px2 = PX4HilStandIn(phys.port)
        try:
            px2.fly(IDLE, 20)  # past a control period: the contact check runs
            assert phys.crashed == "starboard wall"
            px2.fly(IDLE, 20)  # PX4's to handle: the sensors keep coming
        finally:
            px2.close()
    assert "px4: crashed into the starboard wall" in capsys.readouterr().err


def test_flow_frames_and_state_arrive_on_zenoh_every_50_ms() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    opt = replace(SimConfig(tunnel="basic", quiet=True), vehicle="px4hil", listen=(endpoint,))
    with hil(opt, publish=True) as (phys, px):
        flows, states = zenoh_frames(phys, endpoint, "px4hil", lambda: px.fly(IDLE, 125))
    assert len(flows) >= 10
    ts = [f.t for f in flows if f.seq > 0]
    np.testing.assert_allclose(np.diff(ts), 0.05, atol=1e-9)
    np.testing.assert_allclose(np.array(ts) / 0.05, np.round(np.array(ts) / 0.05), atol=1e-9)
    last = states[-1].replace(b" ", b"")
    assert b'"source":"px4"' in last and b'"crashed":null' in last and b'"armed":true' in last


def test_sim_physics_for_px4_serves_its_port_and_ends_cleanly_on_sigterm() -> None:
    """`bee-sitl sim --physics-for px4 --hil-port P`, as a user starts it."""
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "bee_sitl.cli", "sim", "--physics-for", "px4", "--hil-port",
         str(port), "--tunnel", "basic", "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}"],
        stderr=subprocess.PIPE, text=True)
    px = None
    try:
        px = PX4HilStandIn(port, connect_for=60.0)
        px.fly(IDLE, 30)
        assert px.step(IDLE).time_usec % PERIOD_US == 0
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
        assert proc.returncode == 0, err
        assert "PX4 connected" in err and "1 connections" in err and "crashed: None" in err
    finally:
        if px is not None:
            px.close()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
