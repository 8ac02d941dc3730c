"""JSBSim wrapper: loads the quad450 model and speaks SI units in the local NED frame.

Feet, slugs and pounds stop here. The world frame is NED with the floor at z = 0, so a
vehicle 1.5 m up is at z = -1.5; positions are those of the centre of gravity.

JSBSim places the vehicle on a planet. The model defines its own (aircraft file,
``<planet>``): a non-rotating sphere of radius R = 6378137 m with standard gravity at the
surface, so that the local NED frame is inertial and the floor is flat to 0.07 mm over 30 m.
The local frame is anchored at latitude 0, longitude 0, sea level, and mapped by
x = R * latitude, y = R * longitude * cos(latitude), z = -height above the floor.

Speed matters here (a Gymnasium env steps it every 50 ms of flight), so property nodes are
looked up once and JSBSim models that the quadrotor does not use (atmosphere, winds,
propulsion, buoyancy, I/O) are switched off; docs/airframe.md has the measurements.
"""

from __future__ import annotations

import logging
import math
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import jsbsim
import numpy as np

ROOT_DIR = Path(__file__).resolve().parent  # JSBSim root: aircraft/, systems/ live here
MODEL = "quad450"

FT = 0.3048  # m per ft
LBF = 4.4482216152605  # N per lbf
SLUG = 14.5939029372  # kg per slug

# JSBSim models a quadrotor flying in still air does not need; each costs time every step.
_UNUSED_MODELS = ("FGInput", "FGOutput", "FGAtmosphere", "FGWinds", "FGPropulsion",
                  "FGBuoyantForces")

_log = logging.getLogger(__name__)


def wrap_pi(angle: float) -> float:
    """Angle wrapped to [-pi, pi): JSBSim's yaw runs over [0, 2 pi), ArduPilot's over +-pi."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class _JSBSimLog(jsbsim.FGLogger):
    """Send JSBSim's warnings and errors to Python logging; drop its console chatter."""

    def __init__(self) -> None:
        super().__init__()
        self._level = jsbsim.LogLevel.BULK
        self._parts: list[str] = []

    def set_level(self, level: jsbsim.LogLevel) -> None:
        self._level = level
        self._parts = []

    def message(self, message: str) -> None:
        if self._level >= jsbsim.LogLevel.WARN:
            self._parts.append(message)

    def flush(self) -> None:
        text = "".join(self._parts).strip()
        if text:
            _log.warning("JSBSim: %s", text)
        self._parts = []


@contextmanager
def quiet_jsbsim() -> Iterator[None]:
    """Route JSBSim logging through Python logging for the duration of the block.

    JSBSim's logger is per thread, so it is swapped in and out rather than set for good,
    leaving any other JSBSim user in the process untouched.
    """
    previous = jsbsim.get_logger()
    jsbsim.set_logger(_JSBSimLog())
    try:
        yield
    finally:
        jsbsim.set_logger(previous)


def _location_m(element: ET.Element) -> np.ndarray:
    scale = {"M": 1.0, "FT": FT, "IN": 0.0254}[element.get("unit", "IN")]
    return np.array([float(element.findtext(a)) for a in "xyz"]) * scale


def contact_geometry(model: str = MODEL, root: Path = ROOT_DIR) -> tuple[float, float, int, float]:
    """Landing feet: depth below the CG (m), spring rate (N/m), count; and the reach (m).

    Read from the aircraft file, the single source of these figures. The feet put a landed
    vehicle exactly at its static equilibrium on the floor, so it neither drops nor bounces;
    the reach (largest distance from the CG to any contact point) tells how high the CG must
    be for no contact to be possible in any attitude.
    """
    tree = ET.parse(root / "aircraft" / model / f"{model}.xml")
    cg = _location_m(tree.getroot().find("mass_balance/location[@name='CG']"))
    depths, springs, reach = [], [], 0.0
    for contact in tree.getroot().iter("contact"):
        offset = _location_m(contact.find("location")) - cg
        reach = max(reach, float(np.linalg.norm(offset)))
        if not contact.get("name", "").startswith("FOOT"):
            continue
        depths.append(-offset[2])  # structural z is up
        spring = contact.find("spring_coeff")
        scale = {"N/M": 1.0, "LBS/FT": LBF / FT}[spring.get("unit", "LBS/FT")]
        springs.append(float(spring.text) * scale)
    if not depths or len(set(depths)) != 1 or len(set(springs)) != 1:
        raise ValueError(f"{model}: expected identical FOOT* contacts, got {depths}, {springs}")
    return depths[0], springs[0], len(depths), reach


def rotor_reach(model: str = MODEL, root: Path = ROOT_DIR) -> float:
    """Largest horizontal distance from the CG to a rotor axis (m), from the aircraft file."""
    tree = ET.parse(root / "aircraft" / model / f"{model}.xml")
    cg = _location_m(tree.getroot().find("mass_balance/location[@name='CG']"))
    reach = [float(np.hypot(*(_location_m(f.find("location")) - cg)[:2]))
             for f in tree.getroot().iter("force") if f.get("name", "").startswith("rotor")]
    if not reach:
        raise ValueError(f"{model}: no rotor forces in <external_reactions>")
    return max(reach)


class FDM:
    """The JSBSim quad450 model behind an SI, local-NED interface."""

    def __init__(self, rate_hz: float, model: str = MODEL, root: Path = ROOT_DIR) -> None:
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / self.rate_hz
        with quiet_jsbsim():
            fdm = jsbsim.FGFDMExec(str(root), None)
            fdm.set_debug_level(0)
            # before loading: FCS components (the rate PIDs) take their time step at load
            fdm.set_dt(self.dt)
            if not fdm.load_model(model):
                raise RuntimeError(f"JSBSim could not load {model!r} from {root}")
        self._fdm = fdm
        for name in _UNUSED_MODELS:
            fdm[f"simulation/models/{name}/enabled"] = 0
        self._pm = fdm.get_property_manager()
        self.run = fdm.run  # bound once: called SIM_RATE_HZ times per simulated second
        self.foot_depth, spring, n_feet, self._reach = contact_geometry(model, root)
        self._feet_stiffness = spring * n_feet
        self._ground_model = self.node("simulation/models/FGGroundReactions/enabled")
        self._ground_on = True
        self.contact_horizon = 0.05  # s between calls of update_contact_model()
        g = self.node
        self._pos = [g("position/lat-gc-rad").get_double_value,
                     g("position/long-gc-rad").get_double_value,
                     g("position/h-agl-ft").get_double_value]
        self._vel = [g(f"velocities/v-{a}-fps").get_double_value
                     for a in ("north", "east", "down")]
        self._att = [g(f"attitude/{a}-rad").get_double_value for a in ("phi", "theta", "psi")]
        self._rates = [g(f"velocities/{a}-rad_sec").get_double_value for a in "pqr"]
        self._force = [g(f"forces/fb{a}-total-lbs").get_double_value for a in "xyz"]
        self._gear_fz = g("forces/fbz-gear-lbs").get_double_value
        self._mass = g("inertia/mass-slugs").get_double_value
        self._gravity = g("accelerations/gravity-ft_sec2").get_double_value
        self._snapshot_readers = (*self._pos, *self._vel, *self._att, *self._rates,
                                  *self._force, self._mass, self._gravity)
        # Initialise once at the origin, on the floor: JSBSim needs one run_ic before its
        # reset works, and the gravity there sets where a landed vehicle rests.
        for name, value in (("ic/terrain-elevation-ft", 0.0), ("ic/lat-gc-rad", 0.0),
                            ("ic/long-gc-rad", 0.0), ("ic/h-agl-ft", 0.0)):
            fdm[name] = value
        with quiet_jsbsim():
            fdm.run_ic()
        self.floor_gravity = self.gravity
        self.radius = fdm["inertial/sea-level-radius_ft"] * FT  # of the model's planet, m
        self.rotor_envelope = rotor_reach(model, root) + 0.5 * fdm["rotor/param/diameter-m"]

    # --- properties -----------------------------------------------------------------------
    def node(self, name: str) -> jsbsim.FGPropertyNode:
        """The property node ``name``, to keep: a cached node skips the name lookup that
        ``fdm[name]`` does on every access (docs/airframe.md has the cost)."""
        node = self._pm.get_node(name)
        if node is None:
            raise KeyError(f"JSBSim property {name!r} does not exist in the model")
        return node

    def __getitem__(self, name: str) -> float:
        return self._fdm[name]

    def __setitem__(self, name: str, value: float) -> None:
        self._fdm[name] = value

    @property
    def mass(self) -> float:
        """Vehicle mass, kg."""
        return self._mass() * SLUG

    @property
    def gravity(self) -> float:
        """Local gravitational acceleration, m/s^2."""
        return self._gravity() * FT

    # --- initial conditions ---------------------------------------------------------------
    def ground_height(self) -> float:
        """Height of the CG above the floor when the feet rest on it at static equilibrium."""
        return self.foot_depth - self.mass * self.floor_gravity / self._feet_stiffness

    def reset(self, position: np.ndarray, velocity: np.ndarray, yaw: float,
              restore: Callable[[], None] | None = None) -> None:
        """Re-initialise the physics at a NED position (m), NED velocity (m/s) and yaw (rad).

        Level attitude and zero body rates. JSBSim's reset re-initialises every model (the
        FCS components' memories, the gear, the integrators' histories) - which is what makes
        repeated runs bit-identical - but it also puts every property declared in the model
        files back to its declared value. ``restore`` is called after that to write the
        caller's properties (parameters, commands, rotor speeds) again; the initial
        conditions are then applied once more so the first derivatives JSBSim computes at
        t = 0 already see them.
        """
        x, y, z = (float(v) for v in position)
        vn, ve, vd = (float(v) for v in velocity)
        f = self._fdm
        lat = x / self.radius
        # JSBSim converts each IC position setter through the IC location left by the last
        # one (and the last episode), so one pass lands within an ulp of the target but not
        # on the same bits each time; a second pass starts from there and does.
        for _ in range(2):
            f["ic/terrain-elevation-ft"] = 0.0
            f["ic/lat-gc-rad"] = lat
            f["ic/long-gc-rad"] = y / (self.radius * math.cos(lat))
            f["ic/h-agl-ft"] = -z / FT
        f["ic/psi-true-rad"] = float(yaw)
        f["ic/phi-rad"] = 0.0
        f["ic/theta-rad"] = 0.0
        f["ic/vn-fps"] = vn / FT
        f["ic/ve-fps"] = ve / FT
        f["ic/vd-fps"] = vd / FT
        f["ic/p-rad_sec"] = 0.0
        f["ic/q-rad_sec"] = 0.0
        f["ic/r-rad_sec"] = 0.0
        self._set_ground_model(True)
        with quiet_jsbsim():
            f.reset_to_initial_conditions(0)
            if restore is not None:
                restore()
                f.run_ic()
        self.update_contact_model()

    # --- ground contact -------------------------------------------------------------------
    def _set_ground_model(self, on: bool) -> None:
        if on != self._ground_on:
            self._ground_model.set_double_value(1.0 if on else 0.0)
            self._ground_on = on

    def update_contact_model(self) -> None:
        """Run JSBSim's ground reactions only when a contact could touch the floor soon.

        Checking the 8 contact points every step costs time even in the air (more than the
        whole flight controller, docs/airframe.md). Far from the floor the reactions are exactly
        zero, so the
        model is switched off while the CG is higher than the contact reach plus the drop
        possible before the next check (``contact_horizon`` s at the current descent rate
        plus free fall, plus 0.1 m). Called at reset and once per control period.
        """
        horizon = self.contact_horizon
        descent = max(0.0, self._vel[2]() * FT)
        margin = 0.1 + descent * horizon + 0.5 * self.gravity * horizon * horizon
        self._set_ground_model(self.height() - self._reach < margin)

    # --- state in SI ----------------------------------------------------------------------
    def height(self) -> float:
        """CG height above the floor, m."""
        return self._pos[2]() * FT

    def euler(self) -> np.ndarray:
        """Roll, pitch, yaw (ZYX Euler angles of the body in NED), rad; yaw in [-pi, pi)."""
        roll, pitch, yaw = (g() for g in self._att)
        return np.array([roll, pitch, wrap_pi(yaw)])

    def snapshot(self) -> list[float]:
        """Kinematic state in SI, flat and fast (one call per control period in training).

        [x, y, z, vn, ve, vd, roll, pitch, yaw, p, q, r, fx, fy, fz, g]: NED position (m),
        NED velocity (m/s), Euler angles (rad, yaw in [-pi, pi)), body rates (rad/s), the
        specific force in the body frame (m/s^2, what an IMU measures) and gravity (m/s^2).
        """
        (lat, lon, h, vn, ve, vd, roll, pitch, yaw, p, q, r, fx, fy, fz, mass,
         g) = [read() for read in self._snapshot_readers]
        k = FT / mass
        rad = self.radius
        return [lat * rad, lon * rad * math.cos(lat), -h * FT, vn * FT, ve * FT, vd * FT,
                roll, pitch, wrap_pi(yaw), p, q, r,
                fx * k, fy * k, fz * k, g * FT]

    def on_ground(self) -> bool:
        """True while the floor pushes on any contact point."""
        return self._ground_on and self._gear_fz() < -1e-9

