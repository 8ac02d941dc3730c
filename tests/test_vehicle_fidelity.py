"""The airframe against the real ArduCopter firmware's GUIDED response, and the shaping's
kinematics against numbers derived from its parameters.

The reference (benchmarks/reference/arducopter-guided-velocity.csv) is ArduCopter 4.8's own
response to 20 Hz velocity setpoints; the targets are the issue's: 90 % time within 10 % of
the firmware's, overshoot within 2 points, RMS velocity difference <= 0.10 m/s.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from vehicle import Quadrotor, load_params
from vehicle.airframe.params import param_file
from vehicle.airframe.replay import Recording, fidelity, step_response

REFERENCE = Path(__file__).resolve().parents[1] / "benchmarks" / "reference" / \
    "arducopter-guided-velocity.csv"


@pytest.fixture(scope="module")
def reference() -> Recording:
    return Recording.read(REFERENCE)


def test_the_reference_step_is_what_its_readme_says(reference: Recording) -> None:
    rise, over = step_response(reference.t, reference.velocity[:, 0])
    assert rise == pytest.approx(1.25, abs=0.01) and over == pytest.approx(0.002, abs=0.001)
    schedule = reference.schedule()
    assert len(schedule) == 700  # 35 s at 20 Hz: ticks 0, 0.05, ..., 34.95 s
    np.testing.assert_array_equal(schedule[40:120], [[2.0, 0.0]] * 80)  # 2-6 s: (2, 0)
    assert np.abs(schedule[300:]).max() <= 2.0  # the policy-like part is clipped to 2 m/s


def test_the_shaped_airframe_responds_like_the_firmware(reference: Recording) -> None:
    f, _ = fidelity(Quadrotor(), reference)
    assert abs(f.rise_90 - f.reference_rise_90) <= 0.10 * f.reference_rise_90
    assert abs(f.overshoot - f.reference_overshoot) <= 0.02
    assert f.rms_all <= 0.10 and f.rms_policy_like <= 0.10


def test_the_unshaped_set_is_the_earlier_airframe(reference: Recording) -> None:
    # the response docs/airframe.md recorded before the shaping: 0.58 s, 3.3 %
    f, _ = fidelity(Quadrotor(load_params("quad450-unshaped")), reference)
    assert f.rise_90 == pytest.approx(0.58, abs=0.01) and f.overshoot == pytest.approx(0.033,
                                                                                      abs=0.002)
    assert f.rms_all > 0.3  # twice as nimble as the firmware: what the shaping fixes


def test_the_desired_acceleration_ramps_at_the_jerk_limit() -> None:
    # 0 -> 2 m/s: a_des = J t (J = PSC_JERK_XY = 5 m/s^3) until it reaches WPNAV_ACCEL
    # (2.5 m/s^2) at t = 0.5 s, where KPa |e| = 2 (2 - 5 0.5^2 / 2) = 2.75 still exceeds it
    q = Quadrotor()
    q.reset(position=(0.0, 0.0, -1.5))
    q.set_velocity_target((2.0, 0.0), 1.5, frame="ned")
    channel_dt = 3 * q.dt  # the position controller runs every 3rd physics step
    seen = []
    for _ in range(round(0.8 / q.dt)):
        q.advance(q.dt)
        seen.append((q.t, q.get_property("ap/shape/an"), q.get_property("ap/shape/vn")))
    t, a, v = np.array(seen).T
    ramp = t <= 0.45
    np.testing.assert_allclose(a[ramp], 5.0 * t[ramp], atol=5.0 * channel_dt + 1e-9)
    assert a.max() == pytest.approx(2.5, abs=1e-9)  # held at WPNAV_ACCEL, never above
    assert v.max() < 2.0  # the desired velocity never overshoots the target


def test_parameter_sets_by_name_and_a_clear_error() -> None:
    assert param_file("quad450-unshaped").name == "quad450-unshaped.parm"
    assert load_params("quad450-unshaped")["BEE_GUID_SHAPE"] == 0.0
    assert load_params()["BEE_GUID_SHAPE"] == 1.0
    with pytest.raises(ValueError, match="no such parameter set; choose one of quad450, "
                                         "quad450-unshaped"):
        load_params("quad451")
