"""The flight phase as a string enum, and the one angle wrap the airframe uses."""

from __future__ import annotations

import enum
import json
import math

import pytest

from vehicle import Phase, Quadrotor
from vehicle.airframe.fdm import wrap_pi


def test_phase_is_a_string_enum_with_arducopter_like_names():
    assert issubclass(Phase, enum.StrEnum)
    assert [p.value for p in Phase] == ["landed", "takeoff", "flying", "landing"]


def test_the_vehicle_reports_phase_members_that_read_as_text():
    q = Quadrotor()
    assert q.phase is Phase.LANDED and q.state.phase is Phase.LANDED
    s = q.reset(position=(0.0, 0.0, -1.5))
    assert q.phase is Phase.FLYING and s.phase is Phase.FLYING
    assert s.phase == "flying" and f"{s.phase}" == "flying" and str(s.phase) == "flying"
    assert json.dumps({"phase": s.phase}) == '{"phase": "flying"}'
    assert q.takeoff(2.0) is False  # only from the floor
    assert q.land() and q.phase is Phase.LANDING


@pytest.mark.parametrize(("angle", "wrapped"), [
    (0.0, 0.0), (1.0, 1.0), (-1.0, -1.0),
    (math.pi, -math.pi),  # [-pi, pi): +pi maps to -pi
    (-math.pi, -math.pi),
    (1.5 * math.pi, -0.5 * math.pi),
    (-1.5 * math.pi, 0.5 * math.pi),
    (2.0 * math.pi + 0.25, 0.25),
    (-7.0 * math.pi, -math.pi),
])
def test_wrap_pi(angle, wrapped):
    assert wrap_pi(angle) == pytest.approx(wrapped, abs=1e-12)
    assert -math.pi <= wrap_pi(angle) < math.pi


def test_yaw_comes_back_wrapped():
    q = Quadrotor()
    s = q.reset(position=(0.0, 0.0, -1.5), yaw=3.5)  # past +pi: 3.5 - 2 pi
    assert s.euler[2] == pytest.approx(3.5 - 2.0 * math.pi, abs=1e-9)
    assert q.yaw_target == pytest.approx(3.5 - 2.0 * math.pi, abs=1e-12)
