"""Parameter ranges: out-of-range writes are refused over a real socket and the vehicle still
flies; a .parm file with an out-of-range value does not load; absurd setpoints are refused.

The ranges are vehicle/airframe/params/ranges.csv (ArduPilot's @Range / @Values, or ours) and
the RANGE column of vehicle/autopilot/autopilot.parm. Each write below was accepted before
and flipped, crashed or stranded the vehicle (docs/autopilot.md, "Parameter ranges").
"""

from __future__ import annotations

import math

import pytest
from pymavlink import mavutil
from test_autopilot_protocol import VEL_Z_MASK, Session, connect, take_off

from vehicle import Quadrotor, load_params
from vehicle.airframe.params import RANGES, SPECS, read_ranges
from vehicle.autopilot import Autopilot

pytestmark = pytest.mark.timeout(120)

M = mavutil.mavlink


@pytest.fixture
def session(monkeypatch):
    # each refusal's STATUSTEXT, not one a second (the flood limit, tested in test_fuzz.py)
    monkeypatch.setattr("vehicle.autopilot.core.TEXT_REPEAT_S", 0.0)
    ap = Autopilot(Quadrotor(), url="tcpin:127.0.0.1:0")
    s = connect(ap)
    yield s
    s.c.close()
    ap.close()


def refused(s: Session, name: str, value: float) -> None:
    """PARAM_SET ``name`` = ``value``: the old value comes back, a STATUSTEXT names the range,
    and nothing changed."""
    before = s.ap.parameters.get(name)
    s.clear()
    s.c.param_set_send(name, value)
    s.run(0.1)
    echoes = [(m.param_id, m.param_value) for m in s.log if m.get_type() == "PARAM_VALUE"]
    assert echoes == [(name, pytest.approx(before))]
    assert s.ap.parameters.get(name) == before
    assert [t for _, t in s.texts()] == [f"Param write denied: {name} not in {RANGE[name]}"]


# by hand from ranges.csv / autopilot.parm (not from the code that reads them)
RANGE = {"ATC_RAT_RLL_P": "0..0.5", "ATC_RAT_RLL_D": "0..0.05", "ATC_ANG_RLL_P": "3..12",
         "LAND_SPEED": "30..200", "BEE_LAND_DET_S": "0.5..10", "WPNAV_SPEED_UP": "10..3000",
         "BEE_TKOFF_TOL": "0.01..0.5", "SR0_EXTRA1": "0..50", "BATT_MONITOR": "0/3..32",
         "FLTMODE1": "0..7/9/11/13..28"}


@pytest.mark.parametrize("name, value", [
    ("ATC_RAT_RLL_P", -1.0),  # positive feedback: flips
    ("ATC_RAT_RLL_D", 1e9),  # D noise saturates the mix: crashes
    ("ATC_ANG_RLL_P", 3.4e38),  # the attitude loop overflows: flips
    ("LAND_SPEED", -50.0),  # LAND climbs for ever, and LAND refuses every mode change
    ("LAND_SPEED", 0.0),  # LAND hovers for ever
    ("BEE_LAND_DET_S", -1.0),  # touchdown "detected" at once: motors cut at 1.5 m
    ("WPNAV_SPEED_UP", -250.0),  # a climb demand drives into the floor
    ("BEE_TKOFF_TOL", -5.0),  # take-off never completes
])
def test_refused_write_keeps_the_vehicle_flying_and_landing(session, name, value):
    s = session
    refused(s, name, value)  # on the ground: the take-off must still finish
    take_off(s)
    assert s.ap.quad.state.phase == "flying"  # take-off complete (BEE_TKOFF_TOL)
    refused(s, name, value)  # and in the air
    s.run(2.0, setpoint={"vx": 1.0, "vz": -1.0})  # forward and up (WPNAV_SPEED_UP)
    st = s.ap.quad.state
    assert st.phase == "flying" and st.armed
    assert max(abs(st.euler[0]), abs(st.euler[1])) < math.radians(20)  # upright
    assert 2.0 < st.position[2] * -1 < 5.0  # 1.5 m + about 2 s x 1 m/s climb
    assert s.command(M.MAV_CMD_NAV_LAND).result == M.MAV_RESULT_ACCEPTED
    refused(s, name, value)  # during the descent (LAND_SPEED acts at once there)
    # about 4 m at LAND_SPEED 0.5 m/s plus the 1 s land detector: within 14 s
    hb = s.until(lambda m: m.get_type() == "HEARTBEAT"
                 and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 14.0)
    assert hb is not None
    assert s.ap.quad.state.position[2] == pytest.approx(-0.079, abs=0.01)  # on its gear


@pytest.mark.parametrize("name, value", [("SR0_EXTRA1", 1000.0), ("BATT_MONITOR", 2.0),
                                         ("FLTMODE1", 8.0), ("LAND_SPEED", math.inf)])
def test_autopilot_parameters_are_range_checked_too(session, name, value):
    if math.isinf(value):  # NaN/inf: refused before any range, as ArduPilot refuses them
        before = session.ap.parameters.get(name)
        session.clear()
        session.c.param_set_send(name, value)
        session.run(0.1)
        assert session.ap.parameters.get(name) == before
        assert [(m.param_id, m.param_value) for m in session.log
                if m.get_type() == "PARAM_VALUE"] == [(name, before)]
        return
    refused(session, name, value)


def test_in_range_writes_still_apply(session):
    s = session
    s.c.param_set_send("LAND_SPEED", 30)  # the bottom of ArduPilot's range
    s.c.param_set_send("BATT_MONITOR", 3)
    s.run(0.1)
    assert s.ap.parameters.get("LAND_SPEED") == 30 and s.ap.parameters.get("BATT_MONITOR") == 3
    assert not s.texts()


def test_a_parm_file_with_an_out_of_range_value_names_the_line_and_range(tmp_path):
    path = tmp_path / "mine.parm"
    path.write_text("# tuned by hand\nATC_RAT_RLL_P -1\n")
    for load in (load_params, Quadrotor):
        with pytest.raises(ValueError) as err:
            load(path)
        text = str(err.value)
        assert "\n" not in text
        assert text.startswith(f"{path}:2: ATC_RAT_RLL_P -1 outside 0..0.5 (")
        assert "AC_AttitudeControl_Multi.cpp" in text


def test_python_overrides_and_live_sets_are_checked():
    with pytest.raises(ValueError, match=r"LAND_SPEED not in 30\.\.200"):
        Quadrotor({"LAND_SPEED": -50})
    q = Quadrotor()
    with pytest.raises(ValueError, match=r"ATC_ANG_RLL_P not in 3\.\.12"):
        q.set_param("ATC_ANG_RLL_P", 3.4e38)
    assert q.params["ATC_ANG_RLL_P"] == 6.0


def test_every_shipped_parameter_set_is_in_range():
    for name in ("quad450", "quad450-unshaped"):
        params = load_params(name)
        assert all(RANGES[n].admits(v) for n, v in params.items())


def test_the_table_covers_every_parameter_and_cites_a_source(tmp_path):
    assert set(RANGES) == set(SPECS)
    assert all(r.source.startswith("ours: ") or ".cpp @ " in r.source for r in RANGES.values())
    short = tmp_path / "ranges.csv"
    short.write_text("name,min,max,values,source\nLAND_SPEED,30,200,,x.cpp @ HEAD\n")
    with pytest.raises(ValueError, match="no range for"):
        read_ranges(short, ["LAND_SPEED", "ANGLE_MAX"])


def test_absurd_setpoint_height_or_yaw_rate_is_rejected_and_the_vehicle_stops(session):
    s = session
    take_off(s)
    z0 = s.ap.quad.state.position[2]
    for fields in ({"z": -1e30, "mask": VEL_Z_MASK},  # 1e30 m up
                   {"yaw_rate": 1e30, "mask": 0x05C7}):  # velocity + yaw rate
        s.clear()
        rejected = s.ap.setpoints_rejected
        s.run(1.0, setpoint={"vx": 1.0, **fields})
        assert s.ap.setpoints_rejected > rejected
        assert any(t.startswith("Setpoint rejected: ") for _, t in s.texts())
        st = s.ap.quad.state
        assert abs(st.position[2] - z0) < 0.2 and abs(st.body_rates[2]) < 0.5
        assert math.hypot(*st.velocity[:2]) < 0.5  # stopped, as for a NaN
