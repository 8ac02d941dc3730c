"""Closed-loop flight: the issue's numbers, checked against hand-derivable expectations.

Every flight here is real JSBSim physics under the ArduCopter-style controller. The whole
file flies a few minutes of simulated time in a few seconds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vehicle import Quadrotor
from vehicle.airframe.steptest import fly_step, step_metrics

HEIGHT = 1.5


@pytest.fixture(scope="module")
def quad() -> Quadrotor:
    return Quadrotor()


def hover_log(q: Quadrotor, seconds: float) -> np.ndarray:
    rows = []
    for _ in range(round(seconds / q.control_period)):
        q.advance(q.control_period)
        rows.append(q.state.position)
    return np.array(rows)


# --- frames and state ---------------------------------------------------------------------

def test_reset_places_the_vehicle_in_local_ned(quad):
    s = quad.reset(position=(3.0, -2.0, -HEIGHT), velocity=(0.5, 0.0, 0.0), yaw=0.4)
    assert s.t == 0.0
    np.testing.assert_allclose(s.position, (3.0, -2.0, -HEIGHT), atol=1e-9)
    np.testing.assert_allclose(s.velocity, (0.5, 0.0, 0.0), atol=1e-9)
    np.testing.assert_allclose(s.euler, (0.0, 0.0, 0.4), atol=1e-12)
    assert s.armed and not s.on_ground and s.phase == "flying"
    assert quad.yaw_target == pytest.approx(0.4)


def test_state_rotation_quaternion_and_acceleration_are_consistent(quad):
    quad.reset(position=(0.0, 0.0, -HEIGHT), yaw=2.0)
    quad.set_velocity_target((2.0, -1.0), HEIGHT, frame="ned")
    quad.advance(0.3)
    s = quad.state
    pitch = s.euler[1]
    R = s.R_world_from_body
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert R[2, 0] == pytest.approx(-math.sin(pitch))  # ZYX convention, body FRD
    w, x, y, z = s.quaternion
    Rq = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
    np.testing.assert_allclose(Rq, R, atol=1e-12)
    # the reported acceleration is the derivative of the reported velocity
    v0 = s.velocity.copy()
    quad.advance(quad.dt)
    finite_difference = (quad.state.velocity - v0) / quad.dt
    np.testing.assert_allclose(finite_difference, s.acceleration, atol=0.05)
    with pytest.raises(ValueError):
        s.position[0] = 1.0  # snapshots are read-only


# --- hover ----------------------------------------------------------------------------------

def test_hover_holds_height_and_position_for_30_s(quad):
    quad.reset(position=(0.0, 0.0, -HEIGHT))
    pos = hover_log(quad, 30.0)
    assert np.abs(pos[:, 2] + HEIGHT).max() < 0.05
    assert np.linalg.norm(pos[-1, :2] - pos[0, :2]) < 0.05


@pytest.mark.parametrize("hover_throttle", [0.34, 0.41])
def test_hover_holds_height_when_the_hover_throttle_is_9_percent_wrong(hover_throttle):
    """A trimmed hover is easy in still air; a thrust error stepped in mid-air tests the loop.

    The true hover throttle is m g / (4 T_max) = 0.375; changing MOT_THST_HOVER in flight
    steps the collective by ~0.035 (0.9 m/s^2) and the accel-z integrator must take it up.
    """
    q = Quadrotor()
    q.reset(position=(0.0, 0.0, -HEIGHT))
    q.set_param("MOT_THST_HOVER", hover_throttle)
    pos = hover_log(q, 30.0)
    assert np.abs(pos[:, 2] + HEIGHT).max() < 0.05
    assert abs(pos[-1, 2] + HEIGHT) < 0.005
    assert np.linalg.norm(pos[-1, :2] - pos[0, :2]) < 0.05


def test_hover_after_takeoff_holds_height_and_drifts_less_than_5_cm(quad):
    quad.reset(position=(1.0, 2.0, 0.0), on_ground=True)
    assert quad.takeoff(HEIGHT, wait=True, timeout=15.0)
    quad.advance(5.0)  # let the climb settle
    pos = hover_log(quad, 30.0)
    assert np.abs(pos[:, 2] + HEIGHT).max() < 0.05
    assert np.linalg.norm(pos[:, :2] - pos[0, :2], axis=1).max() < 0.05


# --- velocity steps -------------------------------------------------------------------------

@pytest.mark.parametrize("velocity, name", [((2.0, 0.0), "forward"), ((0.0, 2.0), "sideways"),
                                            ((-2.0, 0.0), "backward"), ((0.0, -2.0), "port")])
def test_2_mps_step_response(quad, velocity, name):
    # the ArduCopter firmware's GUIDED step (benchmarks/reference): 90 % at 1.24 s, 0.2 %
    # overshoot; within the fidelity targets: +-10 % and 2 points
    log = fly_step(quad, velocity, height=HEIGHT, sample=quad.dt, duration=4.0)  # as recorded
    m = step_metrics(log)
    assert 1.24 * 0.9 <= m.rise_time_90 <= 1.24 * 1.1, name
    assert m.overshoot < 0.002 + 0.02, name
    assert m.height_change < 0.05, name
    assert m.cross_track_speed < 0.05, name
    # and it settles on the target
    np.testing.assert_allclose(log.velocity[-1, :2], velocity, atol=0.05)


def test_heading_frame_step_with_yaw_30_moves_along_the_rotated_axis(quad):
    yaw = math.radians(30.0)
    log = fly_step(quad, (2.0, 0.0), height=HEIGHT, frame="heading", yaw=yaw, duration=4.0)
    d = log.position[-1, :2] - log.position[0, :2]
    # 2 m/s along x rotated by +30 deg about down: north cos30, east sin30
    assert math.degrees(math.atan2(d[1], d[0])) == pytest.approx(30.0, abs=2.0)
    np.testing.assert_allclose(log.velocity[-1, :2], 2.0 * np.array([math.cos(yaw),
                                                                     math.sin(yaw)]), atol=0.05)
    assert np.abs(log.euler[:, 2] - yaw).max() < math.radians(2.0)  # yaw held
    m = step_metrics(log)
    assert 1.24 * 0.9 <= m.rise_time_90 <= 1.24 * 1.1
    assert m.overshoot < 0.022 and m.height_change < 0.05


@settings(max_examples=25, deadline=None)
@given(yaw=st.floats(-math.pi, math.pi), vx=st.floats(-2, 2), vy=st.floats(-2, 2))
def test_heading_frame_is_the_yaw_target_rotated(yaw, vx, vy):
    q = _shared()
    q.reset(position=(0.0, 0.0, -HEIGHT), yaw=yaw)
    assert q.set_velocity_target((vx, vy, 0.7), HEIGHT)  # vz is ignored
    vn, ve = q.get_property("ap/cmd/vn-mps"), q.get_property("ap/cmd/ve-mps")
    assert vn == pytest.approx(math.cos(yaw) * vx - math.sin(yaw) * vy, abs=1e-12)
    assert ve == pytest.approx(math.sin(yaw) * vx + math.cos(yaw) * vy, abs=1e-12)
    assert q.get_property("ap/cmd/height-m") == HEIGHT


@pytest.mark.parametrize("kwargs", [
    {"velocity": (1.0,)}, {"velocity": (1.0, 2.0, 3.0, 4.0)}, {"velocity": (math.nan, 0.0)},
    {"velocity": "ab"}, {"velocity": (1.0, 0.0), "height": math.inf},
    {"velocity": (1.0, 0.0), "frame": "body"}, {"velocity": (1.0, 0.0), "yaw": math.nan},
])
def test_bad_targets_are_rejected_with_a_clear_error(quad, kwargs):
    quad.reset(position=(0.0, 0.0, -HEIGHT))
    args = {"height": HEIGHT, **kwargs}
    with pytest.raises(ValueError):
        quad.set_velocity_target(**args)


_SHARED: list[Quadrotor] = []


def _shared() -> Quadrotor:
    if not _SHARED:
        _SHARED.append(Quadrotor())
    return _SHARED[0]


def test_yaw_step_is_held_and_settles(quad):
    quad.reset(position=(0.0, 0.0, -HEIGHT))
    quad.set_velocity_target((0.0, 0.0), HEIGHT, yaw=math.radians(90))
    yaws = []
    for _ in range(80):
        quad.advance(0.05)
        yaws.append(quad.state.euler[2])
    yaws = np.degrees(yaws)
    assert yaws.max() < 95.0  # < 5 deg overshoot
    assert yaws[-1] == pytest.approx(90.0, abs=1.0)
    assert np.abs(quad.state.position[:2]).max() < 0.05


# --- saturation -----------------------------------------------------------------------------

def test_full_motor_command_does_not_diverge():
    """Climb far above the thrust the rotors have, lean and yaw at once: nothing diverges."""
    q = Quadrotor({"WPNAV_SPEED_UP": 3000, "ANGLE_MAX": 4500})
    q.reset(position=(0.0, 0.0, -HEIGHT))
    q.set_velocity_target((0.0, 0.0), 100.0, yaw=math.radians(90))
    saturated = 0
    for i in range(40):
        q.advance(0.05)
        s = q.state
        if i == 10:
            q.set_velocity_target((5.0, 0.0), 100.0, frame="ned")
        assert np.all(np.isfinite(s.position)) and np.all(np.isfinite(s.body_rates))
        assert np.all((s.motor_commands >= 0.0) & (s.motor_commands <= 1.0))
        saturated += int(s.motor_commands.max() >= 1.0)
        assert np.abs(s.euler[:2]).max() < math.radians(45 + 10)
        assert np.abs(s.body_rates).max() < 5.0
    assert saturated >= 20  # really at full command for most of the 2 s
    # let go: it stops the climb (ballistically at most), holds the new height and levels
    top = -q.state.position[2]
    q.set_velocity_target((0.0, 0.0), top, frame="ned")
    q.advance(20.0)
    s = q.state
    assert -s.position[2] == pytest.approx(top, abs=0.2)
    assert np.linalg.norm(s.velocity) < 0.1
    assert np.abs(s.euler[:2]).max() < math.radians(1.0)
    assert abs(s.euler[2] - math.radians(90)) < math.radians(2.0)


# --- ground, takeoff, landing -------------------------------------------------------------

def test_sits_on_the_floor_without_bouncing_or_sinking(quad):
    s = quad.reset(position=(1.0, 2.0, -5.0), on_ground=True)
    assert s.on_ground and not s.armed and s.phase == "landed"
    assert -s.position[2] == pytest.approx(0.08, abs=0.005)  # feet 8 cm below the CG
    start = s.position.copy()
    for _ in range(100):  # 5 s
        quad.advance(0.05)
        assert np.abs(quad.state.position - start).max() < 1e-4
    assert quad.arm() and quad.armed
    quad.advance(2.0)  # idling rotors take a little weight off the feet, nothing more
    assert np.abs(quad.state.position - start).max() < 1e-3
    np.testing.assert_allclose(quad.state.motor_commands, 0.10)  # MOT_SPIN_ARM


def test_takeoff_climbs_to_height_without_overshoot(quad):
    quad.reset(position=(0.0, 0.0, 0.0), on_ground=True)
    assert quad.takeoff(HEIGHT)
    assert quad.phase == "takeoff"
    heights, t_reached = [], None
    for _ in range(200):
        quad.advance(0.05)
        heights.append(-quad.state.position[2])
        if t_reached is None and quad.phase == "flying":
            t_reached = quad.t
    assert t_reached is not None and t_reached < 5.0
    assert max(heights) < HEIGHT + 0.05
    assert heights[-1] == pytest.approx(HEIGHT, abs=0.02)
    assert np.abs(quad.state.position[:2]).max() < 0.02
    assert not quad.takeoff(3.0)  # only from the ground


def test_land_descends_settles_and_idles_then_disarms(quad):
    quad.reset(position=(0.0, 0.0, -HEIGHT))
    assert quad.land()
    assert not quad.set_velocity_target((1.0, 0.0), HEIGHT)  # LAND ignores GUIDED targets
    rows = []
    for _ in range(round(12.0 / 0.05)):
        quad.advance(0.05)
        s = quad.state
        rows.append((s.t, -s.position[2], s.velocity[2], s.on_ground, s.phase))
    touchdown = next(r for r in rows if r[3])
    assert touchdown[0] < HEIGHT / 0.5 + 1.5  # LAND_SPEED 50 cm/s
    assert max(r[2] for r in rows) < 0.6  # never faster than ~LAND_SPEED
    after = [r for r in rows if r[0] > touchdown[0] + 0.2]
    rest = after[-1][1]
    assert max(r[1] for r in after) - rest < 0.005  # no bounce
    assert rest == pytest.approx(0.08, abs=0.005)
    s = quad.state
    assert s.phase == "landed" and s.armed and s.on_ground
    np.testing.assert_allclose(s.motor_commands, 0.10)  # ground idle
    quad.advance(quad.params["DISARM_DELAY"])
    assert not quad.armed
    np.testing.assert_allclose(quad.state.motor_commands, 0.0)
    assert -quad.state.position[2] == pytest.approx(rest, abs=0.002)


def test_land_then_takeoff_again(quad):
    quad.reset(position=(0.0, 0.0, -HEIGHT))
    assert quad.land(wait=True)
    assert quad.takeoff(1.0, wait=True)
    quad.advance(5.0)
    assert -quad.state.position[2] == pytest.approx(1.0, abs=0.03)


def test_disarm_in_flight_drops_to_the_floor(quad):
    quad.reset(position=(0.0, 0.0, -HEIGHT))
    quad.disarm()
    assert not quad.armed and quad.phase == "landed"
    assert not quad.set_velocity_target((1.0, 0.0), HEIGHT)
    quad.advance(3.0)
    s = quad.state
    assert s.on_ground and np.all(s.motor_commands == 0.0)
    assert -s.position[2] == pytest.approx(0.08, abs=0.01)
    assert np.abs(s.euler[:2]).max() < math.radians(2.0)


def test_crash_check_disarms_when_attitude_cannot_follow():
    q = Quadrotor({"ATC_RAT_RLL_P": 0, "ATC_RAT_RLL_I": 0, "ATC_RAT_RLL_D": 0,
                   "ANGLE_MAX": 4500})
    q.reset(position=(0.0, 0.0, -10.0))
    q.set_velocity_target((0.0, 5.0), 10.0)  # wants 45 deg of roll, cannot roll at all
    q.advance(1.5)
    assert q.armed
    q.advance(1.5)
    assert not q.armed


# --- determinism ----------------------------------------------------------------------------

def _mission(q: Quadrotor, chunk: float) -> np.ndarray:
    q.reset(position=(0.0, 0.0, 0.0), on_ground=True)
    q.takeoff(HEIGHT)
    rows = []

    def fly(seconds: float) -> None:
        for _ in range(round(seconds / chunk)):
            q.advance(chunk)
            s = q.state
            rows.append(np.concatenate([s.position, s.velocity, s.euler, s.motor_commands]))

    fly(4.0)
    q.set_velocity_target((2.0, 0.5), HEIGHT, yaw=0.3)
    fly(3.0)
    q.land()
    fly(5.0)
    return np.array(rows)


def test_same_inputs_give_bit_identical_trajectories():
    a, b = Quadrotor(), Quadrotor()
    first = _mission(a, 0.05)
    assert np.array_equal(first, _mission(b, 0.05))  # another instance
    assert np.array_equal(first, _mission(a, 0.05))  # the same one after a reset
    # slicing time differently changes nothing (samples every 0.05 s taken from single
    # physics steps; commands are issued at the same instants)
    fine = _mission(b, b.dt)
    per = round(b.control_period / b.dt)
    assert np.array_equal(first, fine[per - 1::per])
