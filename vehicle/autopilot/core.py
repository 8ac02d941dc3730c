"""The simulated autopilot: a MAVLink 2 endpoint that flies a Quadrotor the way ArduCopter does.

Any MAVLink client (pymavlink, MAVProxy, MAVSDK, a ground station, the onboard policy client)
talks to it as it would to ArduCopter in GUIDED mode: same heartbeat, mode numbers, command
results, velocity-setpoint semantics, 3 s setpoint timeout and parameter protocol. Whatever a
client does here that works must also work on a real ArduCopter; where we do less, we say so
(STATUSTEXT, a non-ACCEPTED result) rather than pretend. docs/autopilot.md lists every
mapping and every difference.

The velocity setpoints end in the vehicle's one entry point,
``Quadrotor.set_velocity_target(..., frame="ned")``, the same call the in-process training env
makes, so both front doors fly the same controller.

Time belongs to the simulation. The process that owns the world calls :meth:`Autopilot.step`
to advance it; telemetry is scheduled on that clock. While simulated time stands still
(lockstep waiting for the next setpoint) it calls :meth:`Autopilot.keepalive`, which keeps
answering and sends a HEARTBEAT every wall second, so a client connecting to a paused
simulation still finds a live vehicle. :func:`run` is a small real-time driver for tests and
examples.

Every public method takes the autopilot's lock, so a runner thread may step it while another
thread reports a crash or changes the mode.
"""

from __future__ import annotations

import enum
import logging
import math
import threading
import time
from collections.abc import Callable, Iterable

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from vehicle.airframe.params import to_si
from vehicle.airframe.quadrotor import Quadrotor, State
from vehicle.autopilot import telemetry as telem
from vehicle.autopilot.link import Links, Peer

log = logging.getLogger(__name__)

M = mavlink


class Mode(enum.IntEnum):
    """The ArduCopter flight modes implemented, with ArduCopter's numbers (custom_mode)."""

    STABILIZE = 0  # the boot mode; on the ground only (it needs a pilot on the sticks)
    GUIDED = 4  # follow MAVLink velocity setpoints
    LOITER = 5  # hold position and height (nobody on the sticks)
    RTL = 6  # land where it is (see docs/autopilot.md)
    LAND = 9  # descend at LAND_SPEED, disarm on touchdown
    BRAKE = 17  # stop and hold


_ARMABLE = frozenset({Mode.STABILIZE, Mode.GUIDED, Mode.LOITER})  # Mode::allows_arming
_USER_TAKEOFF = frozenset({Mode.GUIDED, Mode.LOITER})  # Mode::has_user_takeoff
_GUIDED_FLAG = frozenset({Mode.GUIDED, Mode.LOITER, Mode.RTL, Mode.BRAKE})  # base_mode bit
_DESCENDING = frozenset({Mode.LAND, Mode.RTL})
_HOLDING = frozenset({Mode.GUIDED, Mode.LOITER, Mode.BRAKE})

COMPONENT_ID = M.MAV_COMP_ID_AUTOPILOT1
DEFAULT_URL = "tcpin:127.0.0.1:5760"  # ArduPilot SITL's first serial port
DEFAULT_HOME = (-35.363261, 149.165230, 584.0)  # ArduPilot SITL's default home (CMAC), deg, m
FORCE_ARM = 2989.0  # ArduPilot's magic param2 of MAV_CMD_COMPONENT_ARM_DISARM
FORCE_DISARM = 21196.0
MAX_SETPOINT_SPEED = 1000.0  # m/s, ArduCopter's sane_vel_or_acc_vector limit
TEXT_REPEAT_S = 1.0  # wall s before the same warning STATUSTEXT is sent again

# SET_POSITION_TARGET_LOCAL_NED type_mask bits (MAVLink POSITION_TARGET_TYPEMASK).
_POS = 0x007
_XY = 0x003
_VEL = 0x038
_VZ = 0x020
_ACC = 0x1C0
_FORCE = 0x200
_YAW = 0x400
_YAW_RATE = 0x800
_LOCAL_FRAMES = (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_OFFSET_NED)
_BODY_FRAMES = (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)

_LANDED_STATE = {"landed": M.MAV_LANDED_STATE_ON_GROUND, "takeoff": M.MAV_LANDED_STATE_TAKEOFF,
                 "flying": M.MAV_LANDED_STATE_IN_AIR, "landing": M.MAV_LANDED_STATE_LANDING}

_CRITICAL, _WARNING, _INFO = M.MAV_SEVERITY_CRITICAL, M.MAV_SEVERITY_WARNING, M.MAV_SEVERITY_INFO


_STABILIZE_AIRBORNE = ("STABILIZE needs a pilot: start an airborne vehicle in GUIDED, LOITER "
                       "or BRAKE")


def _mode_of(mode: str | int) -> Mode:
    """A mode from its ArduCopter name or number; ValueError naming the choices otherwise."""
    try:
        return Mode[mode.upper()] if isinstance(mode, str) else Mode(int(mode))
    except (KeyError, ValueError):
        choices = ", ".join(f"{m.name} ({m.value})" for m in Mode)
        raise ValueError(f"unknown flight mode {mode!r}; implemented: {choices}") from None


class Autopilot:
    """An ArduCopter-compatible MAVLink endpoint flying ``quad``; see the module docstring."""

    def __init__(self, quad: Quadrotor, url: str | Iterable[str] = DEFAULT_URL,
                 system_id: int = 1, home: tuple[float, float, float] = DEFAULT_HOME,
                 signing_key: bytes | str | None = None, mode: str | int | None = None) -> None:
        """Open the MAVLink endpoint(s) and take charge of ``quad``.

        ``url``: one pymavlink-style connection string or several (``tcpin:HOST:PORT``,
        ``udpin:HOST:PORT``, ``udpout:HOST:PORT``; port 0 picks a free one, see :attr:`urls`).
        ``home``: latitude, longitude (deg) and altitude (m AMSL) of the local NED origin, the
        floor below x = y = 0. ``signing_key``: 32 bytes, or a passphrase hashed with SHA-256
        (MAVProxy's convention); with it, unsigned packets are refused. ``mode``: the initial
        mode; by default STABILIZE on the ground (ArduCopter's boot mode) and GUIDED when the
        vehicle was reset airborne, so an airborne start is already following setpoints.
        """
        if not 1 <= int(system_id) <= 255:
            raise ValueError(f"system_id must be 1..255, got {system_id}")
        lat, lon, alt = (float(v) for v in home)
        if not (abs(lat) <= 90.0 and abs(lon) <= 180.0 and math.isfinite(alt)):
            raise ValueError(f"home must be (lat deg, lon deg, alt m), got {home!r}")
        self.quad = quad
        self.system_id = int(system_id)
        self.home = (lat, lon, alt)
        self._lock = threading.RLock()
        self._rate = quad.rate_hz
        self._ticks = 0  # physics steps advanced through this autopilot: its clock
        self._setpoints = 0
        self._rejected = 0
        self._crashed = False
        self._last_text: dict[str, float] = {}
        self._text_id = 0  # STATUSTEXT id of the last chunked text
        self._after_ack: list[Callable[[], None]] = []
        self._resync(mode)
        self._links = Links(url, self.system_id, COMPONENT_ID, signing_key, self._on_peer)
        log.info("autopilot sysid %d on %s", self.system_id, ", ".join(self._links.urls))

    # --- public API -----------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulated seconds this autopilot has advanced (its time_boot; survives resets)."""
        return self._ticks / self._rate

    @property
    def control_period(self) -> float:
        """The vehicle's control period, s: what :func:`run` steps by, what lockstep waits on."""
        return self.quad.control_period

    @property
    def urls(self) -> list[str]:
        """The endpoints as bound, e.g. ``['tcpin:127.0.0.1:5760']``."""
        return self._links.urls

    @property
    def mode(self) -> str:
        """Current flight mode name, e.g. ``'GUIDED'``."""
        return self._mode.name

    @property
    def setpoints_received(self) -> int:
        """Velocity setpoints accepted and handed to the vehicle since the start."""
        return self._setpoints

    @property
    def setpoints_rejected(self) -> int:
        """Setpoints refused as invalid (NaN, out of range, unsupported); each stopped the
        vehicle, as ArduCopter does. A lockstep loop waiting for "the next setpoint" should
        count these too, or an invalid setpoint stalls it."""
        return self._rejected

    @property
    def signing_rejected(self) -> int:
        """Packets refused because signing is on and they were unsigned or wrongly signed."""
        return self._links.rejected

    @property
    def following_setpoints(self) -> bool:
        """True in GUIDED, armed and airborne, not taking off or landing: the phase in which a
        lockstep simulation waits for one setpoint per control period."""
        return self._mode is Mode.GUIDED and self.quad.armed and self.quad.phase == "flying"

    def poll(self) -> int:
        """Handle every message already received (never blocks); returns how many."""
        with self._lock:
            n = self._poll()
            self._links.flush()
            return n

    def step(self, dt: float) -> None:
        """Poll, then advance the vehicle ``dt`` s (a multiple of its physics step) in slices of
        at most one control period, applying timeouts and sending telemetry due at each."""
        with self._lock:
            steps = dt * self._rate
            n = round(steps)
            if not math.isfinite(steps) or n < 0 or abs(steps - n) > 1e-6 * max(1.0, steps):
                raise ValueError(f"dt={dt} s is not a non-negative multiple of the physics "
                                 f"step {1.0 / self._rate:.6g} s")
            self._poll()
            per = round(self.quad.control_period * self._rate)
            while n > 0:
                k = min(per, n)
                h = k / self._rate
                self._guide(h)
                self.quad.advance(h)
                self._ticks += k
                n -= k
                self._supervise()
                self._telemetry()
            self._wall_heartbeats()
            self._links.flush()

    def keepalive(self) -> None:
        """While simulated time stands still: poll, and send each peer a HEARTBEAT every wall s."""
        with self._lock:
            self._poll()
            self._wall_heartbeats()
            self._links.flush()

    def wait(self, timeout: float) -> bool:
        """Sleep up to ``timeout`` s until a message arrives (True) — for lockstep and runners.

        Does not take the lock, so other threads keep access while one waits.
        """
        return self._links.wait(timeout)

    def report_crash(self, what: str) -> None:
        """The simulation saw a collision: say so (STATUSTEXT CRITICAL) and disarm."""
        with self._lock:
            self._text(_CRITICAL, f"Crash: {what}")
            if self.quad.armed:
                self.quad.disarm()
            self._crashed = True
            self._note_vehicle()
            self._links.flush()

    def set_mode(self, mode: str | int) -> bool:
        """Change mode as a MAVLink DO_SET_MODE would (same rules); True if now in ``mode``."""
        with self._lock:
            ok, why = self._change_mode(_mode_of(mode))
            if not ok:
                self._text(_WARNING, f"Mode change failed: {why}")
            self._links.flush()
            return ok

    def reset(self, position: tuple[float, float, float] | np.ndarray = (0.0, 0.0, -1.5),
              velocity: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 0.0),
              yaw: float = 0.0, on_ground: bool = False, mode: str | int | None = None) -> State:
        """Reset the vehicle (``Quadrotor.reset`` arguments) and start the autopilot afresh on
        it: setpoints, timers and mode (default as in the constructor). The clock and the
        links carry on, as a real autopilot's would across a new flight."""
        with self._lock:
            if mode is not None and _mode_of(mode) is Mode.STABILIZE and not on_ground:
                raise ValueError(_STABILIZE_AIRBORNE)  # before anything changed
            state = self.quad.reset(position=position, velocity=velocity, yaw=yaw,
                                    on_ground=on_ground)
            self._resync(mode)
            return state

    def close(self) -> None:
        """Close every socket; the autopilot cannot be used afterwards. Safe to call twice."""
        with self._lock:
            self._links.close()

    def __enter__(self) -> Autopilot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- state ----------------------------------------------------------------------------
    def _resync(self, mode: str | int | None) -> None:
        """Adopt the vehicle as it is now: targets from its state, mode by the default rule."""
        s = self.quad.state
        airborne = self.quad.phase != "landed"
        mode = (Mode.GUIDED if airborne else Mode.STABILIZE) if mode is None else _mode_of(mode)
        if mode is Mode.STABILIZE and airborne:
            raise ValueError(_STABILIZE_AIRBORNE)
        self._mode = mode
        # GUIDED targets, all NED/SI: horizontal velocity, climb rate (up), height, yaw rate.
        self._vel = (float(s.velocity[0]), float(s.velocity[1])) if airborne else (0.0, 0.0)
        self._climb = 0.0
        # the vehicle's own target, not the measured height: the two differ by the FDM's
        # unit round trip (~1e-9 m), and lockstep must reproduce in-process runs bit for bit
        self._height = self.quad.height_target if airborne else float(-s.position[2])
        self._yaw_rate = 0.0
        # An airborne reset flies a velocity as if it had just been commanded: it times out.
        self._last_setpoint = self.time if airborne and any(self._vel) else None
        self._crashed = False
        self._note_vehicle()

    def _note_vehicle(self) -> None:
        """Remember arm state and phase, to tell later what the vehicle did on its own."""
        self._was_armed = self.quad.armed
        self._was_phase = self.quad.phase

    def _param(self, name: str) -> float:
        return to_si(name, self.quad.params[name])

    def _report(self) -> telem.Report:
        armed = self.quad.armed
        phase = self.quad.phase
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self._mode in _GUIDED_FLAG:
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        if self._crashed:
            status = M.MAV_STATE_CRITICAL
        elif phase == "landed":
            status = M.MAV_STATE_STANDBY
        else:
            status = M.MAV_STATE_ACTIVE
        target = None
        if self._mode is Mode.GUIDED:
            target = (self._vel[0], self._vel[1], -self._climb, -self._height,
                      self.quad.yaw_target)
        return telem.Report(self.time, self.quad.state, int(self._mode), base, status,
                            _LANDED_STATE[phase], self.home, target)

    # --- the control period ---------------------------------------------------------------
    def _guide(self, h: float) -> None:
        """GUIDED before each slice of ``h`` s: setpoint timeout, climb and yaw-rate integration."""
        if not self.following_setpoints:
            return
        changed = False
        if (self._last_setpoint is not None
                and self.time - self._last_setpoint >= self._param("GUID_TIMEOUT") - 1e-9):
            # ArduCopter: velocity (and yaw rate) targets older than GUID_TIMEOUT are zeroed.
            self._last_setpoint = None
            self._vel, self._climb, self._yaw_rate = (0.0, 0.0), 0.0, 0.0
            self._text(_INFO, "Guided: setpoint timeout, stopping")
            changed = True
        if self._climb:
            self._height = max(0.0, self._height + self._climb * h)
            changed = True
        yaw = None
        if self._yaw_rate:
            yaw = self.quad.yaw_target + self._yaw_rate * h
            changed = True
        if changed:
            self.quad.set_velocity_target(self._vel, self._height, frame="ned", yaw=yaw)

    def _supervise(self) -> None:
        """After each slice: what the vehicle did on its own, and LAND's disarm on touchdown."""
        armed, phase = self.quad.armed, self.quad.phase
        if self._was_armed and not armed and self._was_phase != "landed":
            # The controller's crash check (FS_CRASH_CHECK) disarmed it in the air.
            self._text(_CRITICAL, "Crash: Disarming")
            self._crashed = True
        if self._mode in _DESCENDING and armed and phase == "landed":
            self.quad.disarm()  # ArduCopter's LAND disarms as soon as it has landed
        self._note_vehicle()

    def _hold(self) -> None:
        """Stop and hold the current height (entering GUIDED/LOITER/BRAKE in the air, or a
        rejected setpoint), as ArduCopter's mode init holds at the stopping point."""
        self._vel, self._climb, self._yaw_rate = (0.0, 0.0), 0.0, 0.0
        self._height = float(-self.quad.state.position[2])
        self._last_setpoint = None
        if self.quad.phase in ("flying", "takeoff"):
            self.quad.set_velocity_target(self._vel, self._height, frame="ned")

    def _change_mode(self, number: int) -> tuple[bool, str]:
        """ArduCopter's set_mode: (accepted, why not)."""
        try:
            new = Mode(number)
        except ValueError:
            return False, f"mode {number} not available"
        if new is self._mode:
            return True, ""
        phase = self.quad.phase
        if phase == "landing":
            return False, "landing in progress"
        if new is Mode.STABILIZE and phase != "landed":
            return False, "STABILIZE needs a pilot"
        self._mode = new
        if new in _HOLDING and phase in ("flying", "takeoff"):
            self._hold()
        elif new in _DESCENDING:
            if phase in ("flying", "takeoff"):
                self.quad.land()
            elif self.quad.armed:
                self.quad.disarm()
        self._note_vehicle()
        return True, ""

    # --- telemetry ------------------------------------------------------------------------
    def _on_peer(self, peer: Peer) -> None:
        peer.data["schedule"] = telem.Schedule(self.time)
        peer.data["heartbeat_wall"] = -math.inf  # first keepalive or step greets it at once

    def _telemetry(self) -> None:
        peers = self._links.peers
        if not peers:
            return
        report = None
        built: dict[int, mavlink.MAVLink_message | None] = {}
        now_wall = time.monotonic()
        for peer in peers:
            for msg_id in peer.data["schedule"].pop_due(self.time):
                if msg_id not in built:
                    report = report or self._report()
                    built[msg_id] = telem.BUILDERS[msg_id](report)
                msg = built[msg_id]
                if msg is not None:
                    peer.send(msg)
                    if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
                        peer.data["heartbeat_wall"] = now_wall

    def _wall_heartbeats(self) -> None:
        now_wall = time.monotonic()
        msg = None
        for peer in self._links.peers:
            if now_wall - peer.data["heartbeat_wall"] >= telem.WALL_HEARTBEAT_S:
                msg = msg or telem.heartbeat(self._report())
                peer.send(msg)
                peer.data["heartbeat_wall"] = now_wall

    def _text(self, severity: int, text: str, key: str | None = None) -> None:
        """STATUSTEXT to every peer; with ``key``, at most once per TEXT_REPEAT_S wall s."""
        if key is not None:
            now = time.monotonic()
            if now - self._last_text.get(key, -math.inf) < TEXT_REPEAT_S:
                return
            self._last_text[key] = now
        log.log(logging.WARNING if severity <= _WARNING else logging.INFO, "%s", text)
        self._text_id = self._text_id % 65535 + 1
        for msg in telem.statustext(severity, text, self._text_id):
            self._links.broadcast(msg)

    # --- incoming messages ----------------------------------------------------------------
    def _poll(self) -> int:
        received = self._links.poll()
        for peer, msg in received:
            handler = _HANDLERS.get(msg.get_type())
            if handler is not None:
                handler(self, peer, msg)
        if received:
            self._note_vehicle()
        return len(received)

    def _for_us(self, msg: mavlink.MAVLink_message) -> bool:
        """Addressed to this vehicle (or broadcast), as ArduPilot's routing decides."""
        return (msg.target_system in (0, self.system_id)
                and getattr(msg, "target_component", 0) in (0, COMPONENT_ID))

    def _ack(self, peer: Peer, msg: mavlink.MAVLink_message, command: int, result: int) -> None:
        peer.send(M.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(),
                                                msg.get_srcComponent()))
        after, self._after_ack = self._after_ack, []
        for send in after:
            send()

    def _on_command_long(self, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        if not self._for_us(msg):
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                  msg.param7)
        result = self._command(peer, msg.command, params, None)
        self._ack(peer, msg, msg.command, result)

    def _on_command_int(self, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        if not self._for_us(msg):
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y),
                  msg.z)
        result = self._command(peer, msg.command, params, msg.frame)
        self._ack(peer, msg, msg.command, result)

    def _on_set_mode(self, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        if msg.target_system not in (0, self.system_id):
            return
        # ArduPilot acks the SET_MODE *message* with a COMMAND_ACK whose command is its id, 11.
        result = self._do_set_mode(float(msg.base_mode), float(msg.custom_mode))
        self._ack(peer, msg, M.MAVLINK_MSG_ID_SET_MODE, result)

    def _command(self, peer: Peer, command: int, p: tuple[float, ...], frame: int | None) -> int:
        """One COMMAND_LONG / COMMAND_INT; returns the MAV_RESULT ArduCopter would."""
        handler = _COMMANDS.get(command)
        if handler is None:
            return M.MAV_RESULT_UNSUPPORTED
        return handler(self, peer, p, frame)

    def _do_set_mode(self, base_mode: float, custom_mode: float) -> int:
        if not (math.isfinite(base_mode) and math.isfinite(custom_mode)):
            return M.MAV_RESULT_DENIED
        if not int(base_mode) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_DENIED  # ArduPilot only takes custom (vehicle-specific) modes
        ok, why = self._change_mode(int(custom_mode))
        if not ok:
            self._text(_WARNING, f"Mode change failed: {why}")
            return M.MAV_RESULT_FAILED
        return M.MAV_RESULT_ACCEPTED

    def _cmd_set_mode(self, peer: Peer, p: tuple[float, ...], frame: int | None) -> int:
        return self._do_set_mode(p[0], p[1])

    def _mode_command(self, mode: Mode) -> int:
        ok, why = self._change_mode(mode)
        if not ok:
            self._text(_WARNING, f"Mode change failed: {why}")
            return M.MAV_RESULT_FAILED
        return M.MAV_RESULT_ACCEPTED

    def _cmd_land(self, peer: Peer, p: tuple[float, ...], frame: int | None) -> int:
        return self._mode_command(Mode.LAND)  # ArduCopter: NAV_LAND = switch to LAND

    def _cmd_rtl(self, peer: Peer, p: tuple[float, ...], frame: int | None) -> int:
        return self._mode_command(Mode.RTL)

    def _cmd_loiter(self, peer: Peer, p: tuple[float, ...], frame: int | None) -> int:
        return self._mode_command(Mode.LOITER)

    def _cmd_arm_disarm(self, peer: Peer, p: tuple[float, ...], frame: int | None) -> int:
        quad = self.quad
        if p[0] == 1.0:
            if quad.armed:
                return M.MAV_RESULT_ACCEPTED
            if self._mode not in _ARMABLE:
                self._text(_CRITICAL, f"Arm: {self._mode.name} mode not armable")
                return M.MAV_RESULT_FAILED
            if not quad.arm():
                self._text(_CRITICAL, "Arm: vehicle not ready")
                return M.MAV_RESULT_FAILED
            self._crashed = False
            return M.MAV_RESULT_ACCEPTED
        if p[0] == 0.0:
            if not quad.armed:
                return M.MAV_RESULT_ACCEPTED
            if quad.phase != "landed" and p[1] != FORCE_DISARM:
                # ArduCopter refuses a GCS disarm in the air unless forced (param2 = 21196)
                self._text(_WARNING, "Disarm: not landed (force: param2=21196)")
                return M.MAV_RESULT_FAILED
            quad.disarm()
            return M.MAV_RESULT_ACCEPTED
        return M.MAV_RESULT_UNSUPPORTED

    def _cmd_takeoff(self, peer: Peer, p: tuple[float, ...], frame: int | None) -> int:
        if frame is not None and frame not in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                               M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            return M.MAV_RESULT_DENIED  # ArduCopter 4.5: COMMAND_INT takeoff needs a relative alt
        height = p[6]
        if not math.isfinite(height):
            return M.MAV_RESULT_DENIED
        quad = self.quad
        current = float(-quad.state.position[2])
        why = None
        if self._mode not in _USER_TAKEOFF:
            why = f"not in {self._mode.name}"
        elif not quad.armed:
            why = "not armed"
        elif quad.phase != "landed":
            why = "already flying"
        elif height <= current:
            why = f"{height:.2f} m is not above {current:.2f} m"
        if why is not None:
            self._text(_WARNING, f"Takeoff refused: {why}")
            return M.MAV_RESULT_FAILED  # ArduCopter: do_user_takeoff() false -> FAILED
        quad.takeoff(height)
        self._vel, self._climb, self._yaw_rate = (0.0, 0.0), 0.0, 0.0
        self._height = height
        self._last_setpoint = None
        return M.MAV_RESULT_ACCEPTED

    def _cmd_condition_yaw(self, peer: Peer, p: tuple[float, ...], frame: int | None) -> int:
        angle, _rate, direction, relative = p[:4]
        if not (0.0 <= angle <= 360.0 and relative in (0.0, 1.0)):
            return M.MAV_RESULT_FAILED  # ArduCopter's parameter check
        if not self.following_setpoints:
            self._text(_WARNING, "CONDITION_YAW needs GUIDED in flight")
            return M.MAV_RESULT_FAILED
        if relative:
            sign = -1.0 if direction < 0 else 1.0
            yaw = self.quad.yaw_target + sign * math.radians(angle)
        else:
            yaw = math.radians(angle)
        self.quad.set_velocity_target(self._vel, self._height, frame="ned", yaw=yaw)
        return M.MAV_RESULT_ACCEPTED

    def _cmd_request_message(self, peer: Peer, p: tuple[float, ...], frame: int | None) -> int:
        msg_id = int(p[0]) if math.isfinite(p[0]) else -1
        if msg_id not in telem.KNOWN_MESSAGES:
            return M.MAV_RESULT_FAILED

        def send() -> None:
            msg = telem.BUILDERS[msg_id](self._report())
            if msg is not None:
                peer.send(msg)
                if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
                    peer.data["heartbeat_wall"] = time.monotonic()

        self._after_ack.append(send)
        return M.MAV_RESULT_ACCEPTED

    def _cmd_autopilot_capabilities(self, peer: Peer, p: tuple[float, ...],
                                    frame: int | None) -> int:
        if p[0] != 1.0:
            return M.MAV_RESULT_FAILED
        return self._cmd_request_message(peer, (float(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION),) * 7,
                                         frame)

    def _cmd_set_message_interval(self, peer: Peer, p: tuple[float, ...],
                                  frame: int | None) -> int:
        msg_id = int(p[0]) if math.isfinite(p[0]) else -1
        result = peer.data["schedule"].set_interval(msg_id, p[1], self.time)
        if result == M.MAV_RESULT_DENIED:
            self._text(_INFO, f"No ap_message for mavlink id ({msg_id})")
        return result

    def _cmd_get_message_interval(self, peer: Peer, p: tuple[float, ...],
                                  frame: int | None) -> int:
        msg_id = int(p[0]) if math.isfinite(p[0]) else -1
        if msg_id not in telem.KNOWN_MESSAGES:
            peer.send(M.MAVLink_message_interval_message(max(0, min(msg_id, 65535)), 0))
            return M.MAV_RESULT_FAILED
        interval = peer.data["schedule"].interval_us(msg_id)
        peer.send(M.MAVLink_message_interval_message(msg_id, interval))
        return M.MAV_RESULT_ACCEPTED

    # --- velocity setpoints ---------------------------------------------------------------
    def _on_position_target(self, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        if not self._for_us(msg):
            return
        quad = self.quad
        if self._mode is not Mode.GUIDED:
            self._text(_WARNING, f"Setpoint ignored: mode {self._mode.name}, not GUIDED",
                       key="sp-mode")
            return
        if not quad.armed:
            self._text(_WARNING, "Setpoint ignored: disarmed", key="sp-disarmed")
            return
        if quad.phase not in ("flying", "takeoff"):
            self._text(_WARNING, f"Setpoint ignored: {quad.phase} (NAV_TAKEOFF first)",
                       key="sp-landed")
            return
        target = self._parse_setpoint(msg)
        if isinstance(target, str):
            self._rejected += 1
            self._hold()  # ArduCopter: "input is not valid so stop"
            self._text(_WARNING, f"Setpoint rejected: {target}",
                       key="sp-bad:" + target.split()[0])
            return
        if target is None:  # force/acceleration target: ArduCopter drops it without a word
            self._text(_WARNING, "Setpoint ignored: force targets unsupported", key="sp-force")
            return
        vel, climb, height, yaw, yaw_rate = target
        if height is None:
            # vz is a climb rate that moves the height target; entering velocity control
            # from a takeoff or a hold starts from where the vehicle is, as ArduCopter does
            if self._last_setpoint is None and quad.phase == "takeoff":
                self._height = float(-quad.state.position[2])
            height = self._height
        self._vel, self._climb, self._height, self._yaw_rate = vel, climb, height, yaw_rate
        self._last_setpoint = self.time
        quad.set_velocity_target(vel, height, frame="ned", yaw=yaw)
        self._setpoints += 1

    def _parse_setpoint(self, msg: mavlink.MAVLink_message):
        """SET_POSITION_TARGET_LOCAL_NED -> (vel NED, climb m/s up, height or None, yaw or None,
        yaw rate), a reason string to reject it, or None to drop it silently."""
        mask, frame = msg.type_mask, msg.coordinate_frame
        if frame not in _LOCAL_FRAMES + _BODY_FRAMES:
            return f"frame {frame} unsupported"
        if mask & _FORCE and (mask & _ACC) != _ACC:
            return None
        pos_bits, vel_bits = mask & _POS, mask & _VEL
        velocity_only = vel_bits == 0 and pos_bits == _POS
        velocity_and_z = vel_bits in (0, _VZ) and pos_bits == _XY
        if not (velocity_only or velocity_and_z):
            return f"type_mask 0x{mask:04X} unsupported"
        use_z = pos_bits == _XY
        use_yaw = not mask & _YAW
        use_rate = not mask & _YAW_RATE
        values = [msg.vx, msg.vy] + ([msg.vz] if vel_bits == 0 else []) + ([msg.z] if use_z
                                                                           else [])
        values += ([msg.yaw] if use_yaw else []) + ([msg.yaw_rate] if use_rate else [])
        if not all(math.isfinite(v) for v in values):
            return "not a finite number"
        if max(abs(msg.vx), abs(msg.vy), abs(msg.vz) if vel_bits == 0 else 0.0) \
                > MAX_SETPOINT_SPEED:
            return f"speed above {MAX_SETPOINT_SPEED:g} m/s"
        state = self.quad.state
        vx, vy = float(msg.vx), float(msg.vy)
        body = frame in _BODY_FRAMES
        if body:  # ArduCopter rotates body-frame targets by the vehicle's current yaw
            c, s = math.cos(state.euler[2]), math.sin(state.euler[2])
            vx, vy = c * vx - s * vy, s * vx + c * vy
        height = None
        climb = 0.0
        if use_z:
            if frame == M.MAV_FRAME_LOCAL_NED:
                height = -float(msg.z)
            else:  # offset frames: z relative to where the vehicle is
                height = float(-state.position[2] - msg.z)
            if height < 0.0:
                return f"height {height:.2f} m below the floor"
        elif vel_bits == 0:
            up = self._param("WPNAV_SPEED_UP")
            down = self._param("WPNAV_SPEED_DN")
            climb = min(max(-float(msg.vz), -down), up)
        yaw = None
        yaw_rate = 0.0
        if use_yaw:
            # BODY frames: relative to the current yaw target (ArduCopter's yaw_relative)
            yaw = float(msg.yaw) + (self.quad.yaw_target if body else 0.0)
        elif use_rate:
            yaw_rate = float(msg.yaw_rate)
        return (vx, vy), climb, height, yaw, yaw_rate

    # --- parameters -----------------------------------------------------------------------
    def _param_value(self, name: str, names: list[str]) -> mavlink.MAVLink_message:
        return M.MAVLink_param_value_message(name.encode("ascii"), self.quad.params[name],
                                             M.MAV_PARAM_TYPE_REAL32, len(names),
                                             names.index(name))

    def _on_param_request_list(self, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        if not self._for_us(msg):
            return
        names = sorted(self.quad.params)
        for name in names:
            peer.send(self._param_value(name, names))

    def _on_param_request_read(self, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        if not self._for_us(msg):
            return
        names = sorted(self.quad.params)
        if msg.param_index >= 0:
            if msg.param_index >= len(names):
                self._text(_WARNING, f"Unknown parameter index {msg.param_index}")
                return
            name = names[msg.param_index]
        else:
            name = msg.param_id.upper()
            if name not in names:
                self._text(_WARNING, f"Unknown parameter {name}")
                return
        peer.send(self._param_value(name, names))

    def _on_param_set(self, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        if not self._for_us(msg):
            return
        names = sorted(self.quad.params)
        name = msg.param_id.upper()
        if name not in names:
            self._text(_WARNING, f"Param write failed: unknown {name}")
            return
        try:
            self.quad.set_param(name, float(msg.param_value))
        except (ValueError, KeyError) as e:
            # ArduPilot: refuse, say why, and send the value that stays
            self._text(_WARNING, f"Param write denied: {e}")
            peer.send(self._param_value(name, names))
            return
        log.info("parameter %s = %g", name, self.quad.params[name])
        self._links.broadcast(self._param_value(name, names))


_HANDLERS: dict[str, Callable[[Autopilot, Peer, mavlink.MAVLink_message], None]] = {
    "COMMAND_LONG": Autopilot._on_command_long,
    "COMMAND_INT": Autopilot._on_command_int,
    "SET_MODE": Autopilot._on_set_mode,
    "SET_POSITION_TARGET_LOCAL_NED": Autopilot._on_position_target,
    "PARAM_REQUEST_LIST": Autopilot._on_param_request_list,
    "PARAM_REQUEST_READ": Autopilot._on_param_request_read,
    "PARAM_SET": Autopilot._on_param_set,
}

_COMMANDS: dict[int, Callable[[Autopilot, Peer, tuple[float, ...], int | None], int]] = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: Autopilot._cmd_arm_disarm,
    M.MAV_CMD_DO_SET_MODE: Autopilot._cmd_set_mode,
    M.MAV_CMD_NAV_TAKEOFF: Autopilot._cmd_takeoff,
    M.MAV_CMD_NAV_LAND: Autopilot._cmd_land,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: Autopilot._cmd_rtl,
    M.MAV_CMD_NAV_LOITER_UNLIM: Autopilot._cmd_loiter,
    M.MAV_CMD_CONDITION_YAW: Autopilot._cmd_condition_yaw,
    M.MAV_CMD_REQUEST_MESSAGE: Autopilot._cmd_request_message,
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: Autopilot._cmd_autopilot_capabilities,
    M.MAV_CMD_SET_MESSAGE_INTERVAL: Autopilot._cmd_set_message_interval,
    M.MAV_CMD_GET_MESSAGE_INTERVAL: Autopilot._cmd_get_message_interval,
}

MAX_LAG_S = 0.5  # run(): fallen this far behind the wall clock, stop trying to catch up


def run(ap: Autopilot, speedup: float = 1.0, stop: threading.Event | None = None,
        duration: float | None = None) -> None:
    """Fly ``ap`` in real time times ``speedup`` until ``stop`` is set (or ``duration`` s of
    simulated time have passed): one :meth:`Autopilot.step` per control period, paced by the
    wall clock, handling messages as they arrive in between. ``speedup=math.inf`` runs as fast
    as it can. For tests and examples; the simulation process drives its own loop.
    """
    if not speedup > 0.0:
        raise ValueError(f"speedup must be > 0, got {speedup}")
    stop = stop or threading.Event()
    period = ap.control_period
    start_wall, start_sim = time.monotonic(), ap.time
    while not stop.is_set():
        if duration is not None and ap.time - start_sim >= duration - 1e-9:
            return
        ap.step(period)
        if math.isinf(speedup):
            continue
        due = start_wall + (ap.time - start_sim) / speedup
        late = time.monotonic() - due
        if late > MAX_LAG_S:  # a slow machine: keep the pace from here on, don't sprint
            start_wall += late
            continue
        while not stop.is_set():
            remaining = due - time.monotonic()
            if remaining <= 0.0:
                break
            if ap.wait(min(remaining, 0.05)):
                ap.poll()


__all__ = ["DEFAULT_HOME", "DEFAULT_URL", "Autopilot", "Mode", "run"]
