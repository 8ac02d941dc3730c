"""Clearance and first contact, one rule for every world loop, and what each does at a crash.

Why: every world loop (``sim``, ``ardupilot``, ``pose_from``, and any backend to come) judges
contact by the scene's rule, keeps the closest approach and the first thing touched, and puts
that on the state channel's ``crashed``; only who flies the vehicle differs, so only the
reaction to the first contact does. The reaction is a callable of the ``Crash``, named by
backend:

* ``report(autopilot)``: our own simulated autopilot is told (STATUSTEXT, disarm), as a real
  one would notice a crash (``sim``);
* ``log(loop, flier)``: one stderr line and nothing else; the real firmware flies on
  (ArduPilot through the JSON physics, any hardware in the loop);
* ``BrakeLand``: the tunnel is virtual and the vehicle real, so it is stopped, then landed,
  by the two mode changes its autopilot knows (ArduCopter: BRAKE, LAND) (``pose_from``).

Which samples count towards the closest approach is each loop's own rule (``armed_airborne``,
``airborne``, or every sample): a contact counts always.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from bee_sitl.scene import Scene


@dataclass(frozen=True)
class Crash:
    """The first contact: what was touched (``tunnels.hit_name``), when (s, the loop's
    clock) and where (tunnel frame, m)."""

    what: str
    t: float
    position: np.ndarray


Reaction = Callable[[Crash], None]


class Contact:
    """Minimum clearance and first contact of one vehicle in one scene."""

    def __init__(self, scene: Scene, reaction: Reaction) -> None:
        """``scene``: its tunnel (read at each check, so it may be swapped) and airframe's
        radius make the rule; ``reaction``: called once, at the first contact."""
        self.scene = scene
        self.reaction = reaction
        self.reset()

    def reset(self) -> None:
        """A new flight (the vehicle back at its spawn): nothing touched, no approach yet."""
        self.min_clearance = math.inf
        self.crashed: str | None = None

    def check(self, position: np.ndarray, t: float, counted: bool = True) -> Crash | None:
        """The rule at ``position``; ``counted``: whether this sample's clearance counts
        towards ``min_clearance``. The first contact is kept and reacted to, and returned;
        later ones change nothing (None)."""
        d, touched = self.scene.contact_at(position)
        if counted:
            self.min_clearance = min(self.min_clearance, d)
        if self.crashed is not None or touched is None:
            return None
        self.crashed = touched
        crash = Crash(touched, t, np.array(position, dtype=np.float64))
        self.reaction(crash)
        return crash

    def state(self) -> dict[str, str | None]:
        """What the state channel carries of it: ``crashed``, null until the first contact."""
        return {"crashed": self.crashed}


# ---- which samples count towards the closest approach --------------------------------------
def armed_airborne(state: Any) -> bool:
    """Our autopilot's flight (``sim``): armed and off the ground, as an episode flies."""
    return bool(state.armed and not state.on_ground)


def airborne(state: Any) -> bool:
    """ArduPilot's (``ardupilot``): off the ground; its arming is not ours to see."""
    return not state.on_ground


# ---- the reactions ---------------------------------------------------------------------------
class _Reports(Protocol):
    def report_crash(self, what: str) -> None: ...


def report(autopilot: _Reports) -> Reaction:
    """Tell our simulated autopilot, which says so on MAVLink and disarms (``sim``)."""
    return lambda crash: autopilot.report_crash(crash.what)


def log(loop: str, flier: str) -> Reaction:
    """One stderr line, nothing else: ``flier``'s firmware flies on (``ardupilot``: "ArduPilot"),
    and the state channel tells ``fly``."""
    def say(crash: Crash) -> None:
        print(f"{loop}: crashed into the {crash.what} at t={crash.t:.2f} s ({flier} flies "
              "on; reported on the state channel)", file=sys.stderr, flush=True)
    return say


@dataclass(frozen=True)
class ModeCommand:
    """A flight mode as DO_SET_MODE sends it: its name (for the log) and the parameters after
    param1's MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (ArduCopter: param2 the mode's number)."""

    name: str
    custom: tuple[float, ...]


STOPPED_SPEED = 0.2  # m/s: braked enough to land
BRAKE_MAX_MS = 2000  # or land this long (vehicle time) after braking whatever the speed


class BrakeLand:
    """Stop, then land (``pose_from``): ``brake`` at the crash, ``land`` once the horizontal
    speed is below ``STOPPED_SPEED``, ``BRAKE_MAX_MS`` after braking, or at once if braking
    is refused; each once. The modes are parameters, so another autopilot names its own."""

    def __init__(self, set_mode: Callable[[ModeCommand], None], brake: ModeCommand,
                 land: ModeCommand, say: Callable[[str], None]) -> None:
        self.set_mode, self.brake, self.land_mode, self.say = set_mode, brake, land, say
        self.brake_ms: int | None = None  # vehicle time braking was commanded
        self.landing = False

    def __call__(self, crash: Crash) -> None:
        self.brake_ms = round(crash.t * 1000)  # the loop's t is its time_boot_ms / 1000
        x, y = crash.position[:2]
        self.say(f"virtual crash into {crash.what} at t={crash.t:.2f} s, x={x:.2f} y={y:.2f}: "
                 f"{self.brake.name}")
        self.set_mode(self.brake)

    @property
    def braking(self) -> bool:
        """Braking commanded, landing not yet."""
        return self.brake_ms is not None and not self.landing

    def sample(self, t_ms: int, speed: float) -> None:
        """A position sample (vehicle time, ms; horizontal speed, m/s): land once stopped."""
        if not self.braking:
            return
        assert self.brake_ms is not None
        if speed < STOPPED_SPEED or t_ms - self.brake_ms >= BRAKE_MAX_MS:
            self.land(f"stopped ({speed:.2f} m/s)" if speed < STOPPED_SPEED
                      else f"still {speed:.2f} m/s after {BRAKE_MAX_MS / 1000:g} s")

    def refused(self) -> None:
        """The autopilot refused a mode change: if it was the brake, land now."""
        if self.braking:
            self.land(f"{self.brake.name} refused")

    def land(self, why: str) -> None:
        self.landing = True
        self.say(f"{why}: {self.land_mode.name}")
        self.set_mode(self.land_mode)
