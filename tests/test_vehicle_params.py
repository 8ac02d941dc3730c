"""Parameters: the ArduPilot .parm format, unit conversion, live tuning."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vehicle import DEFAULT_PARAM_FILE, Quadrotor, load_params, to_si
from vehicle.airframe.params import SPECS, parse_parm


def test_default_file_defines_every_parameter_once():
    names = [line.split()[0] for line in DEFAULT_PARAM_FILE.read_text().splitlines()
             if line.split("#", 1)[0].strip()]
    assert sorted(names) == sorted(SPECS)
    params = load_params()
    assert params["SIM_RATE_HZ"] >= 250
    assert params["BEE_CTRL_PERIOD"] == 0.05  # the paper's dt


def test_ardupilot_units_convert_to_si():
    assert to_si("ANGLE_MAX", 3000) == pytest.approx(math.radians(30))
    assert to_si("WPNAV_SPEED_UP", 250) == pytest.approx(2.5)
    assert to_si("PSC_VELXY_IMAX", 200) == pytest.approx(2.0)
    assert to_si("ATC_SLEW_YAW", 6000) == pytest.approx(math.radians(60))
    # ArduPilot's accel-z PID: cm/s^2 in, output / 1000 = throttle -> 0.05 throttle per m/s^2
    assert to_si("PSC_ACCZ_P", 0.5) == pytest.approx(0.05)
    assert to_si("PSC_ACCZ_IMAX", 800) == pytest.approx(0.8)


def test_parse_accepts_comments_commas_and_case():
    text = "# header\nangle_max 2500   # lean\nPSC_VELXY_P,2.5\n\n"
    assert parse_parm(text) == {"ANGLE_MAX": 2500.0, "PSC_VELXY_P": 2.5}


@pytest.mark.parametrize("text, message", [
    ("NOT_A_PARAM 1", "unknown parameter"),
    ("ANGLE_MAX", "expected 'NAME VALUE'"),
    ("ANGLE_MAX abc", "not a number"),
])
def test_parse_errors_name_the_line(text, message):
    with pytest.raises(ValueError, match=message) as err:
        parse_parm(text, "x.parm")
    assert "x.parm:1" in str(err.value)


@settings(max_examples=50, deadline=None)
@given(st.dictionaries(st.sampled_from(sorted(SPECS)),
                       st.floats(-1e6, 1e6, allow_nan=False), min_size=1))
def test_parse_round_trips_what_a_ground_station_would_save(values):
    text = "\n".join(f"{name} {value!r}  # saved" for name, value in values.items())
    assert parse_parm(text) == values


def test_user_file_overrides_defaults(tmp_path):
    path = tmp_path / "mine.parm"
    path.write_text("ANGLE_MAX 2000\n")
    params = load_params(path)
    assert params["ANGLE_MAX"] == 2000
    assert params["PSC_VELXY_P"] == load_params()["PSC_VELXY_P"]
    assert Quadrotor(path).params["ANGLE_MAX"] == 2000


def test_invalid_values_are_rejected():
    with pytest.raises(ValueError, match="BEE_CTRL_PERIOD"):
        Quadrotor({"BEE_CTRL_PERIOD": 0.051})
    with pytest.raises(ValueError, match="SIM_RATE_HZ"):
        Quadrotor({"SIM_RATE_HZ": 100})
    with pytest.raises(KeyError):
        Quadrotor({"NOPE": 1})
    q = Quadrotor()
    with pytest.raises(KeyError):
        q.set_param("NOPE", 1)
    with pytest.raises(ValueError, match="fixed"):
        q.set_param("SIM_RATE_HZ", 400)
    with pytest.raises(ValueError):
        q.set_param("ANGLE_MAX", -5)
    with pytest.raises(ValueError):
        q.set_param("PSC_VELXY_P", float("nan"))


def max_tilt_in_step(q: Quadrotor) -> float:
    q.reset(position=(0.0, 0.0, -1.5))
    q.set_velocity_target((2.0, 0.0), 1.5)
    tilt = 0.0
    for _ in range(40):
        q.advance(0.05)
        tilt = max(tilt, float(np.abs(q.state.euler[:2]).max()))
    return tilt


def test_set_param_takes_effect_live_and_survives_reset():
    q = Quadrotor()
    # the shaped 2 m/s step peaks near 3 m/s^2 (WPNAV_ACCEL plus the position correction):
    # atan(3 / 9.81) = 17 degrees
    assert max_tilt_in_step(q) > math.radians(15)
    q.set_param("ANGLE_MAX", 1000)  # 10 degrees
    assert q.params["ANGLE_MAX"] == 1000
    # reset re-applies the current parameters (JSBSim's own reset would restore its defaults)
    assert max_tilt_in_step(q) < math.radians(10.5)


def test_physics_rate_is_a_parameter():
    q = Quadrotor({"SIM_RATE_HZ": 400, "BEE_CTRL_PERIOD": 0.05})
    assert q.rate_hz == 400 and q.dt == pytest.approx(1 / 400)
    assert q.control_period == 0.05
    q.reset(position=(0.0, 0.0, -1.5))
    q.advance(1.0)
    assert q.state.t == pytest.approx(1.0)
    assert q.state.position[2] == pytest.approx(-1.5, abs=1e-3)
    with pytest.raises(ValueError, match="multiple"):
        q.advance(0.0041)
