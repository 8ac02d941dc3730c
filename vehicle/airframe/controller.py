"""The Python half of the flight controller: targets, flight phases, parameters.

The control loops themselves (velocity -> acceleration -> attitude -> body rate -> mixer,
and height -> climb rate -> acceleration -> throttle) run inside JSBSim's flight-control
system (``systems/quad450-autopilot.xml``), in C++: attitude, rate and mixer every physics
step, velocity and altitude every third. In C++ they cost a fraction of the same loops in
Python, and the inner loops could not run in Python every physics step without costing more
than the physics itself (docs/airframe.md has the measurements). What stays here is what
changes at most once per control period and needs Python anyway:

* the one entry point, :meth:`FlightController.set_velocity_target`, which turns a velocity
  in the heading or NED frame and a height into FCS commands;
* the ArduCopter-like flight phases (landed, takeoff, flying, landing), the land detector,
  auto-disarm and the crash check, run by :meth:`FlightController.tick` every control period;
* writing parameters, converted to SI, into the FCS properties;
* external motors (:meth:`FlightController.set_external`): ESC commands from outside (ArduPilot's
  SITL) drive the rotors directly, and the supervisor stands aside until released.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence

import numpy as np

from vehicle.airframe.fdm import FDM, FT, wrap_pi
from vehicle.airframe.params import SPECS, to_si, validate

# ArduCopter crash check: attitude error above 30 deg for 2 s while flying -> disarm.
_CRASH_ANGLE = math.radians(30.0)
_CRASH_TIME = 2.0
# Land detector: collective below this fraction of hover throttle with almost no vertical
# motion means the floor carries the weight (ArduCopter: throttle at its lower limit).
_LAND_THROTTLE_FRACTION = 0.5
_LAND_MAX_CLIMB = 0.2  # m/s


class Phase(enum.StrEnum):
    """What the autopilot believes it is doing (ArduCopter's land_complete and modes).

    A string enum, so a phase reads as its value in JSON, logs and comparisons with text.
    """

    LANDED = "landed"  # on the floor or disarmed; motors off or at ground idle
    TAKEOFF = "takeoff"  # climbing to the takeoff height
    FLYING = "flying"  # following velocity and height targets
    LANDING = "landing"  # descending at LAND_SPEED until touchdown is detected


class FlightController:
    """Commands the in-FCS cascade and runs the supervisor logic at the control period."""

    def __init__(self, fdm: FDM, params: dict[str, float]) -> None:
        validate(params)
        self._fdm = fdm
        self.params = dict(params)
        self.period = float(params["BEE_CTRL_PERIOD"])
        n = fdm.node
        self._armed = n("ap/armed")
        self._landed = n("ap/landed")
        self._zmode = n("ap/zmode")
        self._vn = n("ap/cmd/vn-mps")
        self._ve = n("ap/cmd/ve-mps")
        self._height = n("ap/cmd/height-m")
        self._climb = n("ap/cmd/climb-mps")
        self._yaw = n("ap/cmd/yaw-rad")
        self._throttle = n("ap/z/throttle").get_double_value
        # the attitude target the rate loop flies (the shaped one, as ArduCopter's crash check)
        self._roll_cmd = n("ap/att/roll-tgt-rad").get_double_value
        self._pitch_cmd = n("ap/att/pitch-tgt-rad").get_double_value
        self._vd = n("velocities/v-down-fps").get_double_value
        self._roll = n("attitude/phi-rad").get_double_value
        self._pitch = n("attitude/theta-rad").get_double_value
        self._kt = n("rotor/param/kt-N_per_rad2ps2").get_double_value
        self._omega_max = n("rotor/param/omega-max-rad_sec").get_double_value
        self._omega = [n(f"rotor/m{i}/omega-rad_sec") for i in range(1, 5)]
        self._states = {s: n(f"ap/state/{s}") for s in ("i-vn", "i-ve", "i-accz", "acc-scale")}
        self._shaped_vel = (n("ap/shape/vn"), n("ap/shape/ve"))  # the shaping's desired velocity
        # what a release re-initialises (as ArduCopter's mode entry): desired position error
        # and acceleration of the shaping, the velocity error filters
        self._shaping = [n(f"ap/{name}") for name in (
            "shape/perr-n", "shape/perr-e", "shape/an", "shape/ae",
            "pid/ef-n", "pid/ef-e", "pid/df-n", "pid/df-e")]
        self._vel_ne = (n("velocities/v-north-fps").get_double_value,
                        n("velocities/v-east-fps").get_double_value)
        self._ext_enable = n("ap/ext/enable")
        self._ext_motors = tuple(n(f"ap/ext/m{i}") for i in range(1, 5))
        self._ext_cmd = tuple(m.set_double_value for m in self._ext_motors)
        self.external = False  # motors driven by set_external, supervisor idle
        self._reset_values: list[tuple[object, float]] = []
        self.phase = Phase.LANDED
        self.restore()
        self.yaw_target = 0.0
        self.height_target = 0.0
        self._timer = 0.0  # land detector / disarm delay / takeoff timer, s
        self._crash_timer = 0.0

    # --- parameters -----------------------------------------------------------------------
    def _write_param(self, name: str, value: float) -> None:
        prop = SPECS[name].prop
        if prop is not None:
            self._fdm.node(prop).set_double_value(to_si(name, value))

    def set_param(self, name: str, value: float) -> None:
        """Change a parameter in flight (ArduPilot units), as PARAM_SET does."""
        name = name.upper()
        if name not in SPECS:
            raise KeyError(f"unknown parameter {name!r}")
        if not SPECS[name].live:
            raise ValueError(f"{name} is fixed when the vehicle is built; pass it to Quadrotor()")
        value = float(value)
        if not math.isfinite(value):
            raise ValueError(f"{name}={value} is not finite")
        trial = dict(self.params, **{name: value})
        validate(trial)
        self.params = trial
        self._write_param(name, value)
        if name == "LAND_SPEED" and self.phase is Phase.LANDING:
            self._climb.set_double_value(-to_si("LAND_SPEED", value))

    # --- state of the autopilot -----------------------------------------------------------
    @property
    def armed(self) -> bool:
        """True when the motors may spin."""
        return self._armed.get_double_value() > 0.5

    def hover_omega(self) -> float:
        """Rotor speed at which four rotors carry the vehicle's weight, rad/s."""
        return math.sqrt(self._fdm.mass * self._fdm.gravity / (4.0 * self._kt()))

    def prepare_reset(self, on_ground: bool, velocity: np.ndarray, height: float,
                      yaw: float) -> None:
        """Choose commands and loop states for a reset; :meth:`restore` writes them.

        In the air the vehicle starts in trimmed hover: rotors at hover speed, the vertical
        integrator holding exactly the throttle that hovers, targets equal to the initial
        height, yaw and horizontal velocity, so nothing moves until a new target arrives.
        On the ground it starts disarmed with the rotors stopped.
        """
        self.yaw_target = wrap_pi(float(yaw))
        self.height_target = float(height)
        self._timer = self._crash_timer = 0.0
        self.phase = Phase.LANDED if on_ground else Phase.FLYING
        vn, ve = (0.0, 0.0) if on_ground else (float(velocity[0]), float(velocity[1]))
        self._reset_values = [
            (self._yaw, self.yaw_target), (self._height, self.height_target),
            (self._zmode, 0.0), (self._climb, 0.0), (self._vn, vn), (self._ve, ve),
            (self._armed, 0.0 if on_ground else 1.0), (self._landed, 1.0 if on_ground else 0.0),
            (self._states["i-vn"], 0.0), (self._states["i-ve"], 0.0),
            (self._states["acc-scale"], 1.0),
            # the shaping starts where the vehicle is: flying at its velocity, not from rest
            (self._shaped_vel[0], vn), (self._shaped_vel[1], ve),
            (self._ext_enable, 0.0), *((m, 0.0) for m in self._ext_motors),
        ]
        self.external = False

    def _hover_trim(self) -> float:
        """The vertical integrator that makes the throttle exactly hover the vehicle."""
        hover = (self.hover_omega() / self._omega_max()) ** 2
        return hover - to_si("MOT_THST_HOVER", self.params["MOT_THST_HOVER"])

    def restore(self) -> None:
        """Write parameters and the chosen reset values into the FCS (after JSBSim's reset).

        Runs with JSBSim already at the new initial position, so the hover trim uses the
        gravity there and nothing left over from the previous flight.
        """
        for name, value in self.params.items():
            self._write_param(name, value)
        for node, value in self._reset_values:
            node.set_double_value(value)
        omega, i_accz = 0.0, 0.0
        if self.phase is Phase.FLYING:
            omega = self.hover_omega()
            i_accz = self._hover_trim()
        self._states["i-accz"].set_double_value(i_accz)
        for node in self._omega:
            node.set_double_value(omega)

    # --- commands -------------------------------------------------------------------------
    def set_velocity_target(self, velocity: np.ndarray | tuple[float, ...], height: float,
                            frame: str = "heading", yaw: float | None = None) -> bool:
        """Fly at a horizontal velocity and hold a height; the one entry point for all callers.

        ``velocity`` is (vx, vy) or (vx, vy, vz) in m/s; vz is ignored (altitude hold).
        ``frame="heading"``: x forward and y to starboard of the yaw target, on the horizontal
        plane (the paper's action frame, MAVLink's BODY_NED-style frames);
        ``frame="ned"``: north/east. ``height`` is the CG height above the floor in metres
        (positive up). ``yaw`` (rad) replaces the yaw target first when given; otherwise the
        yaw target is held. Returns False (and changes nothing) unless the vehicle is flying
        or taking off, as ArduCopter ignores GUIDED targets when landed or landing.
        """
        # Called every env step: plain floats and math, no array round trip (docs/airframe.md).
        try:
            if len(velocity) not in (2, 3):
                raise ValueError
            vx, vy = float(velocity[0]), float(velocity[1])
        except (TypeError, ValueError):
            raise ValueError(f"velocity must be 2 or 3 numbers, got {velocity!r}") from None
        height = float(height)
        if not (math.isfinite(vx) and math.isfinite(vy) and math.isfinite(height)):
            raise ValueError(f"velocity and height must be finite, got {velocity!r}, {height!r}")
        if frame not in ("heading", "ned"):
            raise ValueError(f"frame must be 'heading' or 'ned', got {frame!r}")
        if yaw is not None and not math.isfinite(float(yaw)):
            raise ValueError(f"yaw must be finite, got {yaw!r}")
        if self.phase not in (Phase.FLYING, Phase.TAKEOFF) or not self.armed:
            return False
        if yaw is not None:
            self.yaw_target = wrap_pi(float(yaw))
            self._yaw.set_double_value(self.yaw_target)
        vn, ve = vx, vy
        if frame == "heading":
            c, s = math.cos(self.yaw_target), math.sin(self.yaw_target)
            vn, ve = c * vx - s * vy, s * vx + c * vy
        self._vn.set_double_value(vn)
        self._ve.set_double_value(ve)
        self.height_target = height
        self._height.set_double_value(height)
        self._zmode.set_double_value(0.0)
        self.phase = Phase.FLYING
        return True

    def arm(self) -> bool:
        """Arm on the ground (motors to MOT_SPIN_ARM). False if already flying."""
        if self.phase is not Phase.LANDED:
            return self.armed
        self._armed.set_double_value(1.0)
        self._landed.set_double_value(1.0)
        self._timer = 0.0
        return True

    def disarm(self) -> None:
        """Stop the motors now, wherever the vehicle is (a crash, or the user)."""
        self._armed.set_double_value(0.0)
        self._landed.set_double_value(1.0)
        self._zmode.set_double_value(0.0)
        self.phase = Phase.LANDED
        self._timer = self._crash_timer = 0.0

    def takeoff(self, height: float) -> bool:
        """Arm if needed and climb (at up to WPNAV_SPEED_UP) to ``height`` m above the floor.

        Only from the ground, as ArduCopter's NAV_TAKEOFF; returns False otherwise.
        """
        height = float(height)
        if not math.isfinite(height) or height <= 0.0:
            raise ValueError(f"takeoff height must be a positive number of metres, got {height}")
        if self.phase is not Phase.LANDED:
            return False
        self.arm()
        self.yaw_target = wrap_pi(self._fdm.euler()[2])
        self._yaw.set_double_value(self.yaw_target)
        self._vn.set_double_value(0.0)
        self._ve.set_double_value(0.0)
        self.height_target = height
        self._height.set_double_value(height)
        self._zmode.set_double_value(0.0)
        self._landed.set_double_value(0.0)
        self.phase = Phase.TAKEOFF
        self._timer = self._crash_timer = 0.0
        return True

    def land(self) -> bool:
        """Stop, descend at LAND_SPEED and, once touchdown is detected, idle the motors.

        They stay at ground idle (MOT_SPIN_ARM) and the vehicle disarms DISARM_DELAY s
        later (0 = stay armed). Returns False if not flying.
        """
        if self.phase not in (Phase.FLYING, Phase.TAKEOFF):
            return False
        self._vn.set_double_value(0.0)
        self._ve.set_double_value(0.0)
        self._climb.set_double_value(-to_si("LAND_SPEED", self.params["LAND_SPEED"]))
        self._zmode.set_double_value(1.0)
        self.phase = Phase.LANDING
        self._timer = 0.0
        return True

    # --- external motors ------------------------------------------------------------------
    def set_external(self, commands: Sequence[float]) -> None:
        """Drive the four ESCs directly (ArduCopter order, each in [0, 1]); supervisor off.

        The FCS then outputs these commands whatever ``ap/armed`` and ``ap/landed`` say, and
        :meth:`tick` does nothing, until :meth:`release_external`. Raises ValueError (and
        changes nothing) unless ``commands`` is four finite numbers in [0, 1].
        """
        try:
            if len(commands) != 4:
                raise ValueError
            c1, c2, c3, c4 = (float(c) for c in commands)
        except (TypeError, ValueError):
            c1 = c2 = c3 = c4 = math.nan
        if not (0.0 <= c1 <= 1.0 and 0.0 <= c2 <= 1.0 and 0.0 <= c3 <= 1.0 and 0.0 <= c4 <= 1.0):
            raise ValueError("motor commands must be four numbers in [0, 1] (ArduCopter order: "
                             f"front-right, back-left, front-left, back-right), got {commands!r}")
        w1, w2, w3, w4 = self._ext_cmd
        w1(c1)
        w2(c2)
        w3(c3)
        w4(c4)
        if not self.external:
            self._ext_enable.set_double_value(1.0)
            self.external = True

    def release_external(self) -> None:
        """Give the motors back to the flight controller, which carries on where it was.

        Its phase, armed state and targets are the ones held before; its position and
        velocity loops start afresh from the vehicle's current velocity (integrators
        cleared, the vertical one at the hover trim), as ArduCopter's do on a mode change.
        """
        if not self.external:
            return
        self._ext_enable.set_double_value(0.0)
        self.external = False
        self._timer = self._crash_timer = 0.0
        for node in self._shaping:
            node.set_double_value(0.0)
        self._states["i-vn"].set_double_value(0.0)
        self._states["i-ve"].set_double_value(0.0)
        self._states["acc-scale"].set_double_value(1.0)
        self._states["i-accz"].set_double_value(
            self._hover_trim() if self.armed and self.phase is not Phase.LANDED else 0.0)
        for node, read in zip(self._shaped_vel, self._vel_ne, strict=True):
            node.set_double_value(read() * FT)

    # --- supervisor -----------------------------------------------------------------------
    def tick(self) -> None:
        """Run once per control period: phase transitions, land detector, disarm, crash check.

        Does nothing while the motors are external (:meth:`set_external`).
        """
        if self.external:
            return
        p = self.params
        if self.phase is Phase.TAKEOFF:
            if self._fdm.height() >= self.height_target - p["BEE_TKOFF_TOL"]:
                self.phase = Phase.FLYING
        elif self.phase is Phase.LANDING:
            hover = p["MOT_THST_HOVER"]
            climb = -self._vd() * FT
            if self._throttle() < _LAND_THROTTLE_FRACTION * hover and abs(climb) < _LAND_MAX_CLIMB:
                self._timer += self.period
            else:
                self._timer = 0.0
            if self._timer >= p["BEE_LAND_DET_S"] - 1e-9:
                self._landed.set_double_value(1.0)
                self._zmode.set_double_value(0.0)
                self.phase = Phase.LANDED
                self._timer = 0.0
        elif self.phase is Phase.LANDED and self.armed and p["DISARM_DELAY"] > 0:
            self._timer += self.period
            if self._timer >= p["DISARM_DELAY"] - 1e-9:
                self.disarm()
        if p["FS_CRASH_CHECK"] and self.armed and self.phase is not Phase.LANDED:
            error = max(abs(self._roll_cmd() - self._roll()),
                        abs(self._pitch_cmd() - self._pitch()))
            self._crash_timer = self._crash_timer + self.period if error > _CRASH_ANGLE else 0.0
            if self._crash_timer >= _CRASH_TIME - 1e-9:
                self.disarm()
