"""ArduCopter's flight modes and their rules, and what GUIDED flies between setpoints.

One place for the mode numbers and the rules ArduCopter's ``Mode`` classes encode (which
modes arm, take off, count as guided, descend or hold), for switching mode, for GUIDED's
target (ArduCopter's ``mode_guided.cpp``: the velocity, climb rate, height and yaw rate it
flies, the setpoint timeout, the stop at the current height), and for what the vehicle did
on its own (a crash-check disarm, LAND's touchdown). docs/autopilot.md lists each rule next
to ArduCopter's.
"""

from __future__ import annotations

import enum
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from vehicle.airframe.controller import Phase
from vehicle.airframe.params import to_si
from vehicle.airframe.quadrotor import Quadrotor
from vehicle.autopilot.setpoint import Setpoint


class Mode(enum.IntEnum):
    """The ArduCopter flight modes implemented, with ArduCopter's numbers (custom_mode)."""

    STABILIZE = 0  # the boot mode; on the ground only (it needs a pilot on the sticks)
    GUIDED = 4  # follow MAVLink velocity setpoints
    LOITER = 5  # hold position and height (nobody on the sticks)
    RTL = 6  # land where it is (see docs/autopilot.md)
    LAND = 9  # descend at LAND_SPEED, disarm on touchdown
    BRAKE = 17  # stop and hold


ARMABLE = frozenset({Mode.STABILIZE, Mode.GUIDED, Mode.LOITER})  # Mode::allows_arming
USER_TAKEOFF = frozenset({Mode.GUIDED, Mode.LOITER})  # Mode::has_user_takeoff
GUIDED_FLAG = frozenset({Mode.GUIDED, Mode.LOITER, Mode.RTL, Mode.BRAKE})  # base_mode bit
DESCENDING = frozenset({Mode.LAND, Mode.RTL})
HOLDING = frozenset({Mode.GUIDED, Mode.LOITER, Mode.BRAKE})
AIRBORNE = frozenset({Phase.FLYING, Phase.TAKEOFF})  # phases in which targets are flown

STABILIZE_AIRBORNE = ("STABILIZE needs a pilot: start an airborne vehicle in GUIDED, LOITER "
                      "or BRAKE")


def mode_of(mode: str | int) -> Mode:
    """A mode from its ArduCopter name or number; ValueError naming the choices otherwise."""
    try:
        return Mode[mode.upper()] if isinstance(mode, str) else Mode(int(mode))
    except (KeyError, ValueError):
        choices = ", ".join(f"{m.name} ({m.value})" for m in Mode)
        raise ValueError(f"unknown flight mode {mode!r}; implemented: {choices}") from None


def start_mode(mode: str | int | None, airborne: bool) -> Mode:
    """The mode a (re)started autopilot begins in: ``mode``, or by default STABILIZE on the
    ground (ArduCopter's boot mode) and GUIDED in the air; ValueError for STABILIZE airborne,
    which nobody would be flying."""
    chosen = (Mode.GUIDED if airborne else Mode.STABILIZE) if mode is None else mode_of(mode)
    if chosen is Mode.STABILIZE and airborne:
        raise ValueError(STABILIZE_AIRBORNE)
    return chosen


@dataclass(slots=True)
class GuidedTarget:
    """What GUIDED flies, all NED/SI: horizontal velocity, climb rate (up), height, yaw rate,
    and the (simulated) time of the last setpoint, None when none is being followed; and the
    setpoints received but not yet due (``Flight.defer``: a delay in the vehicle's world)."""

    vel: tuple[float, float] = (0.0, 0.0)
    climb: float = 0.0
    height: float = 0.0
    yaw_rate: float = 0.0
    last_setpoint: float | None = None
    pending: deque[tuple[int, Setpoint]] = field(default_factory=deque)  # (due tick, setpoint)

    @classmethod
    def adopt(cls, quad: Quadrotor, now: float) -> GuidedTarget:
        """The vehicle as it is now: airborne, its velocity and height target; landed, still."""
        s = quad.state
        if quad.phase is Phase.LANDED:
            return cls(height=float(-s.position[2]))
        vel = (float(s.velocity[0]), float(s.velocity[1]))
        # the vehicle's own height target, not the measured height: the two differ in the
        # last bits (the FDM's feet-to-metres round trip), and lockstep must reproduce
        # in-process runs bit for bit. A velocity flown from a reset counts as just
        # commanded: it times out.
        return cls(vel=vel, height=quad.height_target,
                   last_setpoint=now if any(vel) else None)

    def stop(self, height: float) -> None:
        """No velocity, climb or yaw rate; hold ``height``; no setpoint being followed, and
        none still to come: a stop (a hold, a rejected setpoint, the timeout) is not overtaken
        by setpoints received before it."""
        self.vel, self.climb, self.yaw_rate = (0.0, 0.0), 0.0, 0.0
        self.height = height
        self.last_setpoint = None
        self.pending.clear()

    def hold(self, quad: Quadrotor) -> None:
        """Stop and hold the current height (entering GUIDED/LOITER/BRAKE in the air, or a
        rejected setpoint), as ArduCopter's mode init holds at the stopping point."""
        self.stop(float(-quad.state.position[2]))
        if quad.phase in AIRBORNE:
            quad.set_velocity_target(self.vel, self.height, frame="ned")

    def follow(self, sp: Setpoint, now: float, quad: Quadrotor) -> None:
        """Fly a new setpoint (ArduCopter's ModeGuided::set_velocity and friends)."""
        height = sp.height
        if height is None:
            # vz is a climb rate that moves the height target; entering velocity control
            # from a takeoff or a hold starts from where the vehicle is, as ArduCopter does
            if self.last_setpoint is None and quad.phase is Phase.TAKEOFF:
                self.height = float(-quad.state.position[2])
            height = self.height
        self.vel, self.climb, self.height, self.yaw_rate = sp.vel, sp.climb, height, sp.yaw_rate
        self.last_setpoint = now
        quad.set_velocity_target(sp.vel, height, frame="ned", yaw=sp.yaw)

    def run(self, quad: Quadrotor, now: float, h: float, timeout: float) -> bool:
        """Before a slice of ``h`` s: the setpoint timeout, then climb and yaw-rate integration.

        Returns True when the setpoint just timed out (the caller says so).
        """
        changed = timed_out = False
        if self.last_setpoint is not None and now - self.last_setpoint >= timeout - 1e-9:
            # ArduCopter: velocity (and yaw rate) targets older than GUID_TIMEOUT are zeroed.
            self.stop(self.height)
            changed = timed_out = True
        if self.climb:
            self.height = max(0.0, self.height + self.climb * h)
            changed = True
        yaw = None
        if self.yaw_rate:
            yaw = quad.yaw_target + self.yaw_rate * h
            changed = True
        if changed:
            quad.set_velocity_target(self.vel, self.height, frame="ned", yaw=yaw)
        return timed_out


class Flight:
    """One autopilot's flight state: the mode, GUIDED's target and the crash flag, changed by
    ArduCopter's rules. ``say(severity, text)`` is where its STATUSTEXTs go."""

    def __init__(self, quad: Quadrotor, say: Callable[[int, str], None]) -> None:
        self.quad = quad
        self.say = say
        self.mode = Mode.STABILIZE
        self.guided = GuidedTarget()
        self.crashed = False
        self._was_armed = False
        self._was_phase = Phase.LANDED

    def restart(self, mode: str | int | None, now: float) -> None:
        """Adopt the vehicle as it is now: targets from its state, mode by :func:`start_mode`."""
        self.mode = start_mode(mode, airborne=self.quad.phase is not Phase.LANDED)
        self.guided = GuidedTarget.adopt(self.quad, now)
        self.crashed = False
        self.note()

    @property
    def following(self) -> bool:
        """GUIDED, armed and airborne, not taking off or landing: setpoints are being flown."""
        quad = self.quad
        return self.mode is Mode.GUIDED and quad.armed and quad.phase is Phase.FLYING

    def switch(self, number: int) -> bool:
        """ArduCopter's set_mode, saying why on failure; True if now in mode ``number``."""
        try:
            new = Mode(number)
        except ValueError:
            return self._refuse(f"mode {number} not available")
        if new is self.mode:
            return True
        quad = self.quad
        phase = quad.phase
        if phase is Phase.LANDING:
            return self._refuse("landing in progress")
        if new is Mode.STABILIZE and phase is not Phase.LANDED:
            return self._refuse("STABILIZE needs a pilot")
        self.mode = new
        if new in HOLDING and phase in AIRBORNE:
            self.guided.hold(quad)
        elif new in DESCENDING:
            if phase in AIRBORNE:
                quad.land()
            elif quad.armed:
                quad.disarm()
        self.note()
        return True

    def _refuse(self, why: str) -> bool:
        self.say(mavlink.MAV_SEVERITY_WARNING, f"Mode change failed: {why}")
        return False

    def guide(self, now: float, h: float) -> None:
        """GUIDED before each slice of ``h`` s: setpoint timeout, climb and yaw-rate integration."""
        if not self.following:
            return
        timeout = to_si("GUID_TIMEOUT", self.quad.params["GUID_TIMEOUT"])
        if self.guided.run(self.quad, now, h, timeout):
            self.say(mavlink.MAV_SEVERITY_INFO, "Guided: setpoint timeout, stopping")

    def defer(self, due: int, sp: Setpoint, tick: int, now: float) -> None:
        """A setpoint received at ``tick`` that takes effect at tick ``due`` (never before one
        received earlier), flown at once if due now. Why: latency lives in the vehicle's
        world (the sim's ``--latency``), while the protocol answers as ever."""
        pending = self.guided.pending
        pending.append((max(due, pending[-1][0]) if pending else due, sp))
        self.fly_due(tick, now)

    def fly_due(self, tick: int, now: float) -> None:
        """Fly the deferred setpoints due by ``tick``, as if they had just come; dropped if
        the vehicle no longer takes setpoints (mode, disarm, landed), as a new one would be."""
        pending, quad = self.guided.pending, self.quad
        while pending and pending[0][0] <= tick:
            sp = pending.popleft()[1]
            if self.mode is not Mode.GUIDED or not quad.armed or quad.phase not in AIRBORNE:
                pending.clear()
                return
            self.guided.follow(sp, now, quad)

    def ticks_to_due(self, tick: int, most: int) -> int:
        """Physics ticks from ``tick`` to the next deferred setpoint (at most ``most``): where
        the autopilot slices its advance, so each takes effect on its own tick."""
        pending = self.guided.pending
        return min(most, max(1, pending[0][0] - tick)) if pending else most

    def supervise(self) -> None:
        """After each slice: what the vehicle did on its own, and LAND's disarm on touchdown."""
        quad = self.quad
        armed, phase = quad.armed, quad.phase
        if self._was_armed and not armed and self._was_phase is not Phase.LANDED:
            # The controller's crash check (FS_CRASH_CHECK) disarmed it in the air.
            self.say(mavlink.MAV_SEVERITY_CRITICAL, "Crash: Disarming")
            self.crashed = True
        if self.mode in DESCENDING and armed and phase is Phase.LANDED:
            quad.disarm()  # ArduCopter's LAND disarms as soon as it has landed
        self.note()

    def note(self) -> None:
        """Remember arm state and phase, to tell later what the vehicle did on its own."""
        self._was_armed = self.quad.armed
        self._was_phase = self.quad.phase
