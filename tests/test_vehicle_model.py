"""The JSBSim model on its own: a real JSBSim aircraft, with the figures docs/airframe.md claims.

Expected values are derived by hand from the public figures (mass, rotor coefficients, ...),
not read back from the code under test.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET

import jsbsim
import numpy as np
import pytest

import vehicle.airframe
from vehicle.airframe.fdm import FT, LBF, quiet_jsbsim
from vehicle.airframe.params import SPECS, load_params, to_si

G0 = 9.80665
MASS = 1.0  # kg, all-up
CT, CP, D, RHO = 0.109919, 0.040164, 0.2286, 1.225  # UIUC GWS 9x5 static coefficients
OMEGA_MAX = 8000 * 2 * math.pi / 60  # rad/s
KT = CT * RHO * D**4 / (2 * math.pi) ** 2
KQ = CP * RHO * D**5 / (2 * math.pi) ** 3
T_MAX = KT * OMEGA_MAX**2  # N per rotor


def bare_fdm(dt: float = 1 / 300) -> jsbsim.FGFDMExec:
    """JSBSim with only vehicle/airframe/ as root and none of our Python."""
    with quiet_jsbsim():
        fdm = jsbsim.FGFDMExec(root_dir=str(vehicle.airframe.ROOT_DIR))
        fdm.set_debug_level(0)
        fdm.set_dt(dt)  # before loading: the FCS PIDs take their time step at load
        assert fdm.load_model("quad450")
    return fdm


def test_jsbsim_directory_layout():
    root = vehicle.airframe.ROOT_DIR
    assert (root / "aircraft" / "quad450" / "quad450.xml").is_file()
    assert (root / "systems" / "quad450-autopilot.xml").is_file()
    assert (root / "systems" / "quad450-rotors.xml").is_file()
    doc = ET.parse(root / "aircraft" / "quad450" / "quad450.xml").getroot()
    assert doc.tag == "fdm_config" and doc.get("name") == "quad450"
    assert [s.get("file") for s in doc.findall("system")] == ["quad450-autopilot",
                                                               "quad450-rotors"]


def test_bare_jsbsim_loads_and_hovers_on_xml_defaults():
    """The model is self-contained: armed in the air, its own FCS holds 1.5 m in bare JSBSim."""
    fdm = bare_fdm()
    fdm["ic/terrain-elevation-ft"] = 0.0
    fdm["ic/h-agl-ft"] = 1.5 / FT
    fdm.run_ic()
    assert fdm.get_model_name() == "quad450"
    assert fdm["inertia/mass-slugs"] * 14.5939029372 == pytest.approx(MASS)
    assert fdm["accelerations/gravity-ft_sec2"] * FT == pytest.approx(G0, rel=1e-6)
    fdm["ap/armed"] = 1
    fdm["ap/landed"] = 0
    for i in range(1, 5):
        fdm[f"rotor/m{i}/omega-rad_sec"] = math.sqrt(MASS * G0 / (4 * KT))
    for _ in range(5 * 300):
        fdm.run()
    assert fdm["position/h-agl-ft"] * FT == pytest.approx(1.5, abs=0.01)
    assert abs(fdm["attitude/phi-rad"]) < 1e-6 and abs(fdm["attitude/theta-rad"]) < 1e-6


def _xml_defaults() -> dict[str, float]:
    text = (vehicle.airframe.ROOT_DIR / "systems" / "quad450-autopilot.xml").read_text()
    pattern = r'<property value="([^"]+)">\s*(ap/param/\S+)\s*</property>'
    return {m.group(2): float(m.group(1)) for m in re.finditer(pattern, text)}


def test_xml_defaults_equal_the_parameter_file():
    """The FCS defaults (for standalone JSBSim) and the .parm file must not drift apart."""
    defaults = _xml_defaults()
    params = load_params()
    bound = {spec.prop: name for name, spec in SPECS.items() if spec.prop}
    assert set(defaults) == set(bound)
    for prop, name in bound.items():
        assert defaults[prop] == pytest.approx(to_si(name, params[name]), rel=1e-9), name


def test_rotor_figures_match_the_public_coefficients():
    fdm = bare_fdm()
    fdm.run_ic()
    assert fdm["rotor/param/kt-N_per_rad2ps2"] == pytest.approx(KT, rel=1e-8)
    assert fdm["rotor/param/kq-Nm_per_rad2ps2"] == pytest.approx(KQ, rel=1e-8)
    assert fdm["rotor/param/omega-max-rad_sec"] == pytest.approx(OMEGA_MAX, rel=1e-8)
    assert pytest.approx(6.54, abs=0.01) == T_MAX  # 667 gf, 2.67:1 thrust to weight
    # the hover throttle in the parameter file is m g / (4 T_max)
    assert load_params()["MOT_THST_HOVER"] == pytest.approx(MASS * G0 / (4 * T_MAX), abs=1e-3)


def test_collision_radius_is_the_rotor_disk_envelope():
    # motor axes 0.225 m from the centre plus a 9" (0.2286 m) propeller's radius
    assert vehicle.airframe.Quadrotor().radius == pytest.approx(0.225 + 0.2286 / 2, abs=1e-3)


def test_thrust_and_drag_torque_act_where_they_should():
    """One rotor at speed w: force kT w^2 up, torque kQ w^2 with the ArduCopter spin sense."""
    fdm = bare_fdm()
    fdm["ic/h-agl-ft"] = 10.0 / FT
    fdm.run_ic()
    w = 600.0
    signs = {1: +1, 2: +1, 3: -1, 4: -1}  # CCW rotors push the body to +yaw (nose right)
    arm = 0.225 / math.sqrt(2)
    pos = {1: (arm, arm), 2: (-arm, -arm), 3: (arm, -arm), 4: (-arm, arm)}  # body x fwd, y right
    for motor in range(1, 5):
        for i in range(1, 5):
            fdm[f"rotor/m{i}/omega-rad_sec"] = w if i == motor else 0.0
        fdm["simulation/models/FGFCS/enabled"] = 0  # keep the rotor speeds as set
        fdm.run()
        thrust = KT * w * w
        assert -fdm["forces/fbz-external-lbs"] * LBF == pytest.approx(thrust, rel=1e-7)
        x, y = pos[motor]
        # moment of a force (0, 0, -T) at (x, y, -0.025): L = -y T, M = x T
        assert fdm["moments/l-external-lbsft"] * LBF * FT == pytest.approx(-y * thrust, rel=1e-3)
        assert fdm["moments/m-external-lbsft"] * LBF * FT == pytest.approx(x * thrust, rel=1e-3)
        assert fdm["moments/n-external-lbsft"] * LBF * FT == pytest.approx(
            signs[motor] * KQ * w * w, rel=1e-7)


def test_motor_lag_is_first_order_with_30_ms():
    fdm = bare_fdm(dt=1 / 300)
    fdm["ic/h-agl-ft"] = 10.0 / FT
    fdm.run_ic()
    fdm["ap/armed"] = 1
    fdm["ap/landed"] = 1  # mixer holds the motors at MOT_SPIN_ARM = 0.1
    target = OMEGA_MAX * math.sqrt(0.1)
    samples = []
    for _ in range(30):  # 0.1 s
        fdm.run()
        samples.append(fdm["rotor/m1/omega-rad_sec"])
    # w(t) = target (1 - exp(-t/tau)), sampled at t = k dt
    t = np.arange(1, 31) / 300
    expected = target * (1 - np.exp(-t / 0.030))
    np.testing.assert_allclose(samples, expected, rtol=1e-9)


def test_reset_after_a_flight_is_bit_identical() -> None:
    """JSBSim's IC setters convert through the IC location left before: one pass of them
    landed within an ulp of the spawn, not on the same bits, after a flight elsewhere."""
    from vehicle import Quadrotor

    q = Quadrotor()

    def first_step(p: tuple[float, float, float]) -> np.ndarray:
        q.reset(position=p, yaw=0.0)
        q.set_velocity_target((0.075, 0.03), 1.5, frame="ned", yaw=0.0)
        q.advance(0.05)
        return q.state.position.copy()

    a = first_step((-4.78, -0.56, -1.5))
    q.set_velocity_target((2.0, 1.0), 1.5, frame="ned", yaw=0.0)
    for _ in range(40):
        q.advance(0.05)
    first_step((3.3, 22.1, -1.5))
    assert np.array_equal(first_step((-4.78, -0.56, -1.5)), a)
