"""vehicle/airframe/px4-quad450.params against the airframe's own data files.

Every derived number in the PX4 file is recomputed here from quad450.xml (mass, rotor force
locations, the drag-torque moment's signs) and quad450-rotors.xml (kT, kQ, w_max) by the
arithmetic its comments state, so an edit of the airframe that forgets PX4 fails here.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from bee_sitl.flight import px4_params
from vehicle.airframe import ROOT_DIR

AIRCRAFT = ROOT_DIR / "aircraft" / "quad450" / "quad450.xml"
ROTORS = ROOT_DIR / "systems" / "quad450-rotors.xml"
G0 = 9.80665


def rotor_property(name: str) -> float:
    for prop in ET.parse(ROTORS).getroot().iter("property"):
        if prop.text and prop.text.strip() == name:
            return float(prop.attrib["value"])
    raise KeyError(name)


@pytest.fixture(scope="module")
def params() -> dict[str, float]:
    return {k: float(v) for k, v in px4_params.load().items()}


def test_hover_thrust_is_weight_over_four_rotors_full_thrust(params: dict[str, float]) -> None:
    root = ET.parse(AIRCRAFT).getroot()
    mass = float(root.find("mass_balance/emptywt").text)  # kg (unit="KG")
    t_max = rotor_property("rotor/param/kt-N_per_rad2ps2") \
        * rotor_property("rotor/param/omega-max-rad_sec") ** 2  # 9.3144e-6 x 837.76^2
    assert t_max == pytest.approx(6.537, abs=5e-4)
    assert params["MPC_THR_HOVER"] == pytest.approx(mass * G0 / (4 * t_max), abs=5e-4)  # 0.375
    for i in range(4):
        assert params[f"CA_ROTOR{i}_CT"] == pytest.approx(t_max, abs=5e-4)
    assert params["THR_MDL_FAC"] == 0  # a thrust-linearised ESC


def test_rotor_positions_are_the_aircraft_files_in_body_frd(params: dict[str, float]) -> None:
    """JSBSim's structural frame is x aft, y right, z up: FRD is (-x, y, -z)."""
    root = ET.parse(AIRCRAFT).getroot()
    forces = {f.attrib["name"]: f for f in root.iter("force")}
    assert params["CA_ROTOR_COUNT"] == 4 and params["CA_AIRFRAME"] == 0
    for i in range(4):
        loc = forces[f"rotor{i + 1}"].find("location")
        x, y, z = (float(loc.find(a).text) for a in "xyz")
        assert (params[f"CA_ROTOR{i}_PX"], params[f"CA_ROTOR{i}_PY"],
                params[f"CA_ROTOR{i}_PZ"]) == pytest.approx((-x, y, -z), abs=1e-4)
    # PX4's quad-x: motor 1 front-right, 2 back-left, 3 front-left, 4 back-right
    quadrants = [(params[f"CA_ROTOR{i}_PX"] > 0, params[f"CA_ROTOR{i}_PY"] > 0) for i in range(4)]
    assert quadrants == [(True, True), (False, False), (True, False), (False, True)]


def test_moment_coefficients_are_kq_over_kt_signed_by_spin(params: dict[str, float]) -> None:
    """quad450.xml's drag-torque moment is kQ (w1^2 + w2^2 - w3^2 - w4^2) about body z: rotors
    1 and 2 (CCW) turn the body nose-right, which PX4 writes as a positive KM."""
    km = rotor_property("rotor/param/kq-Nm_per_rad2ps2") \
        / rotor_property("rotor/param/kt-N_per_rad2ps2")  # 1.2383e-7 / 9.3144e-6 = 0.01329 m
    moment = next(m for m in ET.parse(AIRCRAFT).getroot().iter("moment"))
    plus, minus = moment.find("function/product/difference").findall("sum")
    ccw = {p.text for p in plus.iter("property")}
    assert ccw == {"rotor/m1/omega-rad_sec", "rotor/m2/omega-rad_sec"}
    for i, sign in enumerate((1, 1, -1, -1)):
        assert params[f"CA_ROTOR{i}_KM"] == pytest.approx(sign * km, abs=5e-5)
    assert "rotor/m3/omega-rad_sec" in {p.text for p in minus.iter("property")}


def test_outputs_are_motors_1_to_4_and_the_gps_has_no_delay(params: dict[str, float]) -> None:
    assert [params[f"PWM_MAIN_FUNC{n}"] for n in range(1, 5)] == [101, 102, 103, 104]
    assert params["SENS_GPS0_DELAY"] == 0  # HIL_GPS is the true position of its instant


def test_the_environment_starts_none_iris_with_every_parameter() -> None:
    env = px4_params.environment()
    assert env["PX4_SYS_AUTOSTART"] == "10016"
    params = px4_params.load()
    assert {k.removeprefix("PX4_PARAM_") for k in env if k.startswith("PX4_PARAM_")} \
        == set(params)
    assert env["PX4_PARAM_MPC_THR_HOVER"] == params["MPC_THR_HOVER"]


def test_a_malformed_line_is_refused_with_its_number(tmp_path: Path) -> None:
    bad = tmp_path / "bad.params"
    bad.write_text("# fine\nMPC_THR_HOVER 0.375\nCA_ROTOR_COUNT four\n")
    with pytest.raises(ValueError, match=r"bad.params:3: CA_ROTOR_COUNT's value"):
        px4_params.load(bad)
    bad.write_text("MPC_THR_HOVER 0.375 0.4\n")
    with pytest.raises(ValueError, match=r":1: expected 'NAME VALUE'"):
        px4_params.load(bad)
    bad.write_text("A 1\nA 2\n")
    with pytest.raises(ValueError, match="A set twice"):
        px4_params.load(bad)
