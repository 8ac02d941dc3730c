"""External motors: ESC commands from outside (ArduPilot's JSON SITL) drive the airframe.

Expected values are derived by hand from the figures of docs/airframe.md and the motor
positions in ``aircraft/quad450/quad450.xml`` (JSBSim structural frame: x aft, y right;
motor 1 at (-0.1591, +0.1591): front-right, 2 back-left, 3 front-left, 4 back-right), not
read back from the code under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from vehicle import Phase, Quadrotor

G0 = 9.80665
MASS = 1.0  # kg
CT, CP, D, RHO = 0.109919, 0.040164, 0.2286, 1.225  # UIUC GWS 9x5 static coefficients
OMEGA_MAX = 8000 * 2 * math.pi / 60  # rad/s
KT = CT * RHO * D**4 / (2 * math.pi) ** 2
KQ = CP * RHO * D**5 / (2 * math.pi) ** 3
T_MAX = KT * OMEGA_MAX**2  # N per rotor at command 1
ARM = 0.1591  # m, motor offset along x and along y
IXX, IYY, IZZ = 0.007589, 0.008840, 0.015907  # kg m^2
TAU = 0.030  # s, motor time constant
CDA_VERTICAL = 0.05  # m^2
HOVER = 0.375  # MOT_THST_HOVER: m g / (4 T_max)
DC = 0.02  # differential command in the sign tests


@pytest.fixture(scope="module")
def quad() -> Quadrotor:
    return Quadrotor()


def _rate_after(accel: float, t: float) -> float:
    """Body rate after t s of a step in angular acceleration seen through the motor lag."""
    return accel * (t - TAU * (1.0 - math.exp(-t / TAU)))


def test_on_the_floor_with_motors_off_the_floor_carries_the_weight(quad):
    quad.reset(on_ground=True)
    quad.set_motor_commands([0.0, 0.0, 0.0, 0.0])
    assert quad.external_motors
    z0 = quad.state.position[2]
    quad.advance(1.0)
    s = quad.state
    assert s.on_ground
    np.testing.assert_allclose(s.specific_force, (0.0, 0.0, -G0), atol=1e-3)
    np.testing.assert_allclose(s.acceleration, 0.0, atol=1e-3)
    assert abs(s.position[2] - z0) < 1e-4
    np.testing.assert_array_equal(s.motor_commands, 0.0)


def test_state_specific_force_is_a_read_only_body_vector(quad):
    s = quad.reset(position=(0.0, 0.0, -1.5))
    assert s.specific_force.shape == (3,)
    assert not s.specific_force.flags.writeable
    # in trimmed hover, too: thrust over mass along body -z
    np.testing.assert_allclose(s.specific_force, (0.0, 0.0, -G0), atol=1e-3)


def test_hover_command_hovers(quad):
    quad.reset(position=(0.0, 0.0, -1.5))
    quad.set_motor_commands([HOVER] * 4)
    z0 = quad.state.position[2]
    heights = []
    for _ in range(20):
        quad.advance(0.05)
        heights.append(quad.state.position[2])
    s = quad.state
    # 4 x 0.375 x 6.5375 N = 9.8063 N against 9.8066 N: |a_z| < 1e-3 m/s^2
    assert max(abs(z - z0) for z in heights) < 0.02
    assert abs(s.acceleration[2]) < 5e-3
    np.testing.assert_allclose(s.specific_force, (0.0, 0.0, -4 * HOVER * T_MAX / MASS),
                               atol=1e-3)
    np.testing.assert_allclose(s.specific_force, (0.0, 0.0, -G0), atol=0.01)
    np.testing.assert_allclose(s.motor_commands, HOVER)
    np.testing.assert_allclose(s.rotor_speeds, OMEGA_MAX * math.sqrt(HOVER), rtol=1e-6)
    np.testing.assert_allclose(s.body_rates, 0.0, atol=1e-9)


# ArduCopter order: 1 front-right CCW, 2 back-left CCW, 3 front-left CW, 4 back-right CW.
# Roll (p > 0 right side down): more thrust on the right (1, 4) rolls to port, p < 0.
# Pitch (q > 0 nose up): more thrust in front (1, 3) pitches nose up, q > 0.
# Yaw (r > 0 nose right, clockwise seen from above): the CCW rotors' drag torque turns the
# body clockwise, so more speed on 1, 2 gives r > 0 (the XML's moment kQ(w1^2+w2^2-w3^2-w4^2)
# along body +z, i.e. down: FRD +yaw).
_DM = 4 * DC * T_MAX * ARM  # roll/pitch moment of the four +-DC changes, N m
_DN = 4 * KQ * DC * OMEGA_MAX**2  # yaw moment, N m


@pytest.mark.parametrize(("signs", "axis", "accel"), [
    ((+1, -1, -1, +1), 0, -_DM / IXX),  # right side up: roll to port
    ((-1, +1, +1, -1), 0, +_DM / IXX),  # left side up: roll to starboard
    ((+1, -1, +1, -1), 1, +_DM / IYY),  # front up: nose up
    ((-1, +1, -1, +1), 1, -_DM / IYY),  # back up: nose down
    ((+1, +1, -1, -1), 2, +_DN / IZZ),  # CCW rotors up: nose right
    ((-1, -1, +1, +1), 2, -_DN / IZZ),  # CW rotors up: nose left
], ids=["roll-port", "roll-starboard", "pitch-up", "pitch-down", "yaw-right", "yaw-left"])
def test_differential_thrust_turns_the_body_the_way_the_geometry_says(quad, signs, axis, accel):
    quad.reset(position=(0.0, 0.0, -3.0))
    quad.set_motor_commands([HOVER + DC * s for s in signs])
    quad.advance(0.2)
    rates = quad.state.body_rates
    expected = _rate_after(accel, 0.2)
    assert rates[axis] == pytest.approx(expected, rel=0.03)
    others = [rates[i] for i in range(3) if i != axis]
    assert max(abs(r) for r in others) < 1e-6
    # no collective change: the vehicle neither climbs nor sinks noticeably in 0.2 s
    assert abs(quad.state.velocity[2]) < 0.01


def test_motors_off_in_the_air_is_free_fall(quad):
    quad.reset(position=(0.0, 0.0, -5.0))
    quad.set_motor_commands([0.0] * 4)
    quad.advance(0.2)  # rotors down to exp(-0.2/0.03) = 0.13 % of their hover speed
    s = quad.state
    # thrust ~ w^2 decays as exp(-2 t / tau): the fall starts tau / 2 late (drag: -0.4 %)
    assert s.velocity[2] == pytest.approx(G0 * (0.2 - TAU / 2), rel=0.01)
    # only the body drag is left: 0.5 rho CdA v^2 / m upward, i.e. along body -z
    drag = 0.5 * RHO * CDA_VERTICAL * s.velocity[2] ** 2 / MASS
    np.testing.assert_allclose(s.specific_force, (0.0, 0.0, -drag), atol=2e-3)
    assert np.linalg.norm(s.specific_force) < 0.15
    assert s.acceleration[2] == pytest.approx(G0 - drag, abs=2e-3)


def test_external_motors_ignore_armed_landed_and_the_supervisor(quad):
    quad.reset(on_ground=True)
    assert not quad.armed
    quad.set_motor_commands([0.5] * 4)  # thrust/weight 4 x 0.5 x 6.54 / 9.81 = 1.33
    quad.advance(1.0)
    s = quad.state
    np.testing.assert_allclose(s.motor_commands, 0.5)
    assert -s.position[2] > 0.5 and not s.on_ground
    assert not quad.armed and quad.phase is Phase.LANDED  # the supervisor did not act

    # flying and tumbling for 3 s: the crash check (30 deg for 2 s) would disarm
    quad.reset(position=(0.0, 0.0, -20.0))
    quad.set_motor_commands([HOVER + 0.05, HOVER - 0.05, HOVER - 0.05, HOVER + 0.05])
    quad.advance(3.0)
    assert abs(quad.state.euler[0]) > math.radians(30.0) or quad.state.body_rates[0] < -5.0
    assert quad.armed and quad.phase is Phase.FLYING


def test_release_gives_the_controller_back_and_it_recovers_a_hover(quad):
    quad.reset(position=(0.0, 0.0, -5.0))
    quad.set_motor_commands([0.0] * 4)
    quad.advance(0.2)
    assert quad.state.velocity[2] > 1.5
    quad.release_motors()
    assert not quad.external_motors
    quad.advance(6.0)
    s = quad.state
    assert quad.armed and quad.phase is Phase.FLYING
    assert -s.position[2] == pytest.approx(5.0, abs=0.05)  # back at its height target
    assert np.linalg.norm(s.velocity) < 0.05
    np.testing.assert_allclose(s.euler[:2], 0.0, atol=0.01)
    quad.release_motors()  # a no-op when not external
    assert not quad.external_motors


def test_reset_leaves_external_mode_off(quad):
    quad.reset(position=(0.0, 0.0, -1.5))
    quad.set_motor_commands([1.0] * 4)
    quad.reset(position=(0.0, 0.0, -1.5))
    assert not quad.external_motors
    assert quad.get_property("ap/ext/enable") == 0.0
    quad.advance(1.0)  # the controller holds the hover, motors near MOT_THST_HOVER
    assert abs(quad.state.position[2] + 1.5) < 0.01
    np.testing.assert_allclose(quad.state.motor_commands, HOVER, atol=0.01)


@pytest.mark.parametrize("bad", [
    [math.nan, 0.3, 0.3, 0.3], [0.3, 0.3, 0.3, 1.01], [-0.01, 0.3, 0.3, 0.3],
    [0.3, 0.3, 0.3], [0.3] * 5, [math.inf] * 4, ["a", 0.3, 0.3, 0.3], None, 0.3,
])
def test_bad_commands_raise_and_change_nothing(quad, bad):
    quad.reset(position=(0.0, 0.0, -1.5))
    with pytest.raises(ValueError, match=r"four numbers in \[0, 1\]"):
        quad.set_motor_commands(bad)
    assert not quad.external_motors
    assert quad.get_property("ap/ext/enable") == 0.0


def test_commands_accept_any_sequence_and_the_bounds(quad):
    quad.reset(position=(0.0, 0.0, -1.5))
    quad.set_motor_commands(np.array([0.0, 1.0, 0.0, 1.0]))
    quad.advance(quad.dt)
    np.testing.assert_array_equal(quad.state.motor_commands, (0.0, 1.0, 0.0, 1.0))
    quad.set_motor_commands((0.2, 0.3, 0.4, 0.5))
    quad.advance(quad.dt)
    np.testing.assert_allclose(quad.state.motor_commands, (0.2, 0.3, 0.4, 0.5))
