"""The quadrotor as the rest of bee-sitl sees it: JSBSim physics plus the flight controller.

One object, one clock. :meth:`Quadrotor.advance` integrates the physics in steps of
1/SIM_RATE_HZ with the in-FCS control loops running every step, and runs the Python
supervisor every BEE_CTRL_PERIOD of simulated time, counted from the last reset, so the
trajectory does not depend on how the caller slices time into ``advance`` calls. Nothing is
random: the same calls give bit-identical trajectories.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vehicle.airframe.controller import FlightController, Phase
from vehicle.airframe.fdm import FDM, MODEL, ROOT_DIR
from vehicle.airframe.params import load_params
from vehicle.airframe.wind import Wind, WindModel


@dataclass(frozen=True, slots=True)
class State:
    """A snapshot of the vehicle, SI units, world frame NED (floor at z = 0), body FRD.

    Arrays are read-only. ``position`` is the CG; ``acceleration`` is the CG's acceleration
    in NED (specific force rotated to NED plus gravity), ``quaternion`` is (w, x, y, z) of
    the body-to-world rotation, ``motor_commands`` are the ESC commands in [0, 1] in
    ArduCopter order (front-right, back-left, front-left, back-right). ``specific_force`` is
    what an accelerometer at the CG measures, body FRD, m/s^2: the non-gravitational force
    over the mass, about (0, 0, -9.81) hovering level or resting on the floor, 0 in free fall.
    """

    t: float
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    euler: np.ndarray
    quaternion: np.ndarray
    body_rates: np.ndarray
    R_world_from_body: np.ndarray
    motor_commands: np.ndarray
    rotor_speeds: np.ndarray
    on_ground: bool
    armed: bool
    phase: Phase
    specific_force: np.ndarray


class Quadrotor:
    """A JSBSim quad450 flown by an ArduCopter-style velocity/height controller."""

    def __init__(self, params: dict[str, float] | str | Path | None = None,
                 model: str = MODEL, root: Path = ROOT_DIR) -> None:
        """Build the vehicle. ``params``: a dict of overrides, a ``.parm`` file, or None.

        Missing parameters take the values of ``vehicle/airframe/params/quad450.parm``. The
        vehicle starts on the floor at the origin, disarmed; call :meth:`reset` to place it.
        """
        if params is None or isinstance(params, (str, Path)):
            merged = load_params(params)
        else:
            merged = load_params()
            unknown = {k.upper() for k in params} - set(merged)
            if unknown:
                raise KeyError(f"unknown parameters {sorted(unknown)}")
            merged.update({k.upper(): float(v) for k, v in params.items()})
        rate = merged["SIM_RATE_HZ"]
        self._fdm = FDM(rate, model=model, root=root)
        self._fdm.contact_horizon = merged["BEE_CTRL_PERIOD"]
        self._ctl = FlightController(self._fdm, merged)
        self.dt = self._fdm.dt
        self._decim = round(merged["BEE_CTRL_PERIOD"] * rate)
        n = self._fdm.node
        self._rotor_readers = tuple(
            [n(f"rotor/m{i}/cmd").get_double_value for i in range(1, 5)]
            + [n(f"rotor/m{i}/omega-rad_sec").get_double_value for i in range(1, 5)])
        self._wind = WindModel(self._fdm)
        self._step = 0
        self._state: State | None = None
        self.reset(on_ground=True)

    # --- parameters -----------------------------------------------------------------------
    @property
    def params(self) -> dict[str, float]:
        """Current parameters, ArduPilot names and units (a copy)."""
        return dict(self._ctl.params)

    def set_param(self, name: str, value: float) -> None:
        """Set one parameter live (ArduPilot units); what MAVLink PARAM_SET will call."""
        self._ctl.set_param(name, value)

    @property
    def rate_hz(self) -> float:
        """Physics (and inner control loop) rate, Hz."""
        return self._fdm.rate_hz

    @property
    def radius(self) -> float:
        """Horizontal radius of the rotor disks around the CG, m, from the aircraft file: what
        collision tests measure clearance against (docs/airframe.md gives the value)."""
        return self._fdm.rotor_envelope

    @property
    def control_period(self) -> float:
        """Control period, s: the supervisor's rate and the expected rate of new targets."""
        return self._ctl.period

    # --- lifecycle ------------------------------------------------------------------------
    def reset(self, position: tuple[float, float, float] | np.ndarray = (0.0, 0.0, -1.5),
              velocity: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 0.0),
              yaw: float = 0.0, on_ground: bool = False) -> State:
        """Place the vehicle: NED position (m), NED velocity (m/s), yaw (rad); time restarts at 0.

        In the air it starts level, armed and trimmed, holding its height (-z), yaw and
        horizontal velocity. ``on_ground=True`` puts it on the floor below (x, y) at rest,
        disarmed; the given z and velocity are then ignored.
        """
        pos = np.array(position, dtype=float).reshape(3)
        vel = np.array(velocity, dtype=float).reshape(3)
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel)) and math.isfinite(yaw)):
            raise ValueError("position, velocity and yaw must be finite")
        if on_ground:
            pos[2] = -self._fdm.ground_height()
            vel[:] = 0.0
        elif -pos[2] < self._fdm.ground_height():
            raise ValueError(f"z={pos[2]} m is below the floor; use on_ground=True to land it")
        self._ctl.prepare_reset(on_ground, vel, -pos[2], yaw)
        self._fdm.reset(pos, vel, yaw, restore=self._restore)
        self._step = 0
        self._state = None
        return self.state

    def _restore(self) -> None:
        self._ctl.restore()
        self._wind.reset()

    def set_wind(self, wind: Wind | None, rng: np.random.Generator | None = None) -> None:
        """Steady wind and gusts (``vehicle.airframe.wind``) from the next :meth:`reset` on;
        ``rng`` draws the gusts' times and directions. None or a calm Wind: still air."""
        self._wind.set(wind, rng)

    @property
    def wind(self) -> Wind | None:
        """The wind set for this episode, or None in still air."""
        return self._wind.wind

    def air_velocity(self) -> np.ndarray:
        """The air's velocity at the vehicle now (steady wind + gust), NED m/s."""
        return self._wind.air_velocity()

    def advance(self, duration: float) -> None:
        """Integrate ``duration`` s (a multiple of the physics step), controller running."""
        steps = duration * self._fdm.rate_hz
        n = round(steps)
        if n < 0 or abs(steps - n) > 1e-6 * max(1.0, steps):
            raise ValueError(f"duration {duration} s is not a non-negative multiple of "
                             f"the physics step {self.dt:.6g} s")
        run, decim, k = self._fdm.run, self._decim, self._step
        while n > 0:
            m = min(n, decim - k % decim)
            for _ in range(m):
                run()
            k += m
            n -= m
            if k % decim == 0:
                self._step = k
                self._ctl.tick()
                self._fdm.update_contact_model()
                self._wind.tick(k * self.dt)
        self._step = k
        self._state = None

    # --- commands -------------------------------------------------------------------------
    def set_velocity_target(self, velocity: np.ndarray | tuple[float, ...], height: float,
                            frame: str = "heading", yaw: float | None = None) -> bool:
        """The one entry point: horizontal velocity (heading or NED frame) and height (m, up).

        See :meth:`vehicle.airframe.controller.FlightController.set_velocity_target`.
        """
        return self._ctl.set_velocity_target(velocity, height, frame, yaw)

    def takeoff(self, height: float, wait: bool = False, timeout: float = 30.0) -> bool:
        """Climb from the floor to ``height`` m; with ``wait`` advance until it is reached."""
        if not self._ctl.takeoff(height):
            return False
        return self._wait(Phase.TAKEOFF, timeout) if wait else True

    def land(self, wait: bool = False, timeout: float = 60.0) -> bool:
        """Descend and settle on the floor, motors idle; with ``wait`` advance until touchdown."""
        if not self._ctl.land():
            return False
        return self._wait(Phase.LANDING, timeout) if wait else True

    def _wait(self, phase: Phase, timeout: float) -> bool:
        period = self._ctl.period
        for _ in range(math.ceil(timeout / period)):
            if self._ctl.phase is not phase:
                break
            self.advance(period)
        return self._ctl.phase is not phase

    def arm(self) -> bool:
        """Arm on the floor (motors at ground idle)."""
        return self._ctl.arm()

    def disarm(self) -> None:
        """Stop the motors immediately (e.g. on a crash)."""
        self._ctl.disarm()

    @property
    def armed(self) -> bool:
        """True when the motors may spin."""
        return self._ctl.armed

    @property
    def phase(self) -> Phase:
        """Flight phase: landed, takeoff, flying or landing (a string enum)."""
        return self._ctl.phase

    @property
    def yaw_target(self) -> float:
        """Held yaw target, rad."""
        return self._ctl.yaw_target

    @property
    def height_target(self) -> float:
        """Held height target, m above the floor (the MAVLink autopilot adopts it on reset)."""
        return self._ctl.height_target

    # --- external motors (ArduPilot's SITL) -----------------------------------------------
    def set_motor_commands(self, commands: Sequence[float]) -> None:
        """Drive the four ESCs directly: commands in [0, 1], ArduCopter order (1 front-right,
        2 back-left, 3 front-left, 4 back-right); thrust is ``c * T_max`` in steady state.

        Turns external mode on: the flight controller's outputs, its armed and landed logic
        and the Python supervisor stand aside (physics and ground contacts still run) until
        :meth:`release_motors` or :meth:`reset`. The commands hold until the next call.
        NaN, out-of-range values or a length other than 4 raise ValueError.
        """
        self._ctl.set_external(commands)

    def release_motors(self) -> None:
        """Give the motors back to the flight controller (external mode off).

        It resumes its phase, armed state and held targets: flying, it recovers a hover at
        its height target; disarmed, the motors stop.
        """
        self._ctl.release_external()

    @property
    def external_motors(self) -> bool:
        """True while :meth:`set_motor_commands` drives the motors."""
        return self._ctl.external

    # --- state ----------------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Simulated time since the last reset, s."""
        return self._step * self.dt

    @property
    def state(self) -> State:
        """Snapshot of the vehicle now (built on first access after each advance)."""
        if self._state is None:
            self._state = self._build_state()
        return self._state

    def _build_state(self) -> State:
        # Everything is computed on Python floats and packed into one read-only buffer that
        # the fields view: building each array separately costs several times more (the
        # env reads this every step; docs/airframe.md has the cost).
        x, y, z, vn, ve, vd, roll, pitch, yaw, p, q, r, fx, fy, fz, g = self._fdm.snapshot()
        cr, sr = math.cos(roll), math.sin(roll)
        cp, sp = math.cos(pitch), math.sin(pitch)
        cy, sy = math.cos(yaw), math.sin(yaw)
        r11, r12, r13 = cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy
        r21, r22, r23 = cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy
        r31, r32, r33 = -sp, sr * cp, cr * cp
        ch, sh = math.cos(roll / 2), math.sin(roll / 2)
        cq, sq = math.cos(pitch / 2), math.sin(pitch / 2)
        cz, sz = math.cos(yaw / 2), math.sin(yaw / 2)
        qw = ch * cq * cz + sh * sq * sz
        sign = -1.0 if qw < 0 else 1.0
        buf = np.array([
            x, y, z, vn, ve, vd,
            r11 * fx + r12 * fy + r13 * fz, r21 * fx + r22 * fy + r23 * fz,
            r31 * fx + r32 * fy + r33 * fz + g,
            roll, pitch, yaw,
            sign * qw, sign * (sh * cq * cz - ch * sq * sz), sign * (ch * sq * cz + sh * cq * sz),
            sign * (ch * cq * sz - sh * sq * cz),
            p, q, r,
            r11, r12, r13, r21, r22, r23, r31, r32, r33,
            *[read() for read in self._rotor_readers],
            fx, fy, fz,
        ])
        buf.flags.writeable = False
        return State(
            t=self.t, position=buf[0:3], velocity=buf[3:6], acceleration=buf[6:9],
            euler=buf[9:12], quaternion=buf[12:16], body_rates=buf[16:19],
            R_world_from_body=buf[19:28].reshape(3, 3), motor_commands=buf[28:32],
            rotor_speeds=buf[32:36], on_ground=self._fdm.on_ground(), armed=self._ctl.armed,
            phase=self._ctl.phase, specific_force=buf[36:39],
        )

    def get_property(self, name: str) -> float:
        """Raw JSBSim property (JSBSim units) for diagnostics and plots, e.g. 'ap/z/throttle'."""
        return self._fdm[name]
