"""Lockstep: hold simulated time until the setpoint that answers the last frame has come.

The simulation publishes a frame and the onboard process answers it with one velocity
setpoint; in lockstep the world advances one control period only after that answer, so a run
is deterministic however slow either process is. This is the autopilot's side of that
contract (as ArduPilot's SITL waits on its JSON physics backend), kept here so any world
process can use it and say only how to re-send its frame. docs/design-notes.md ("Lockstep,
precisely") gives the rules.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from vehicle.autopilot.core import Autopilot

RESEND_PERIOD = 0.2  # s wall between re-sends of an unanswered frame
STALL_AFTER = 3.0  # s wall of silence (after setpoints have flowed) before time runs on
_POLL_S = 0.001  # s wall the autopilot sleeps on its sockets between checks


class Lockstep:
    """Waits on ``autopilot`` for the setpoint answering each frame; see :meth:`wait`."""

    def __init__(self, autopilot: Autopilot, resend: Callable[[], None] | None = None,
                 resend_period: float = RESEND_PERIOD, stall_after: float = STALL_AFTER) -> None:
        """``resend`` re-sends the frame being waited on (same sequence number), so a
        subscriber that joined late still gets it; it is called every ``resend_period`` wall
        s of waiting. ``stall_after``: wall s of silence before time runs on."""
        self.autopilot = autopilot
        self.resend = resend
        self.resend_period = float(resend_period)
        self.stall_after = float(stall_after)
        self.stalled = False  # the last wait gave up on a silent client

    @property
    def setpoints(self) -> int:
        """Setpoints seen, valid or not: an invalid one also answers a frame (and stops)."""
        return self.autopilot.setpoints_received + self.autopilot.setpoints_rejected

    def wait(self, answered: int, stopping: Callable[[], bool] = lambda: False) -> bool:
        """Block until :attr:`setpoints` exceeds ``answered`` (the count when the frame went
        out); True to advance, False if ``stopping()`` says the process is shutting down.

        Before the first setpoint it waits as long as it takes: nobody can have gone silent
        yet. Once setpoints have flowed it gives up after ``stall_after`` s of wall time (one
        control period if the last wait gave up too), sets :attr:`stalled` and returns True,
        so time runs on at the control rate and the autopilot's GUID_TIMEOUT (simulated time)
        stops the vehicle as it would on a real drone. It returns True at once when the
        autopilot stops following setpoints (a mode change, a landing). While waiting it
        keeps the autopilot answering (:meth:`Autopilot.keepalive`).
        """
        ap = self.autopilot
        start = last_send = time.monotonic()
        patience = (math.inf if self.setpoints == 0 else
                    ap.control_period if self.stalled else self.stall_after)
        while self.setpoints <= answered:
            if stopping():
                return False
            if not ap.following_setpoints:
                return True
            if time.monotonic() - start > patience:
                self.stalled = True
                return True
            ap.wait(_POLL_S)
            ap.keepalive()
            now = time.monotonic()
            if self.resend is not None and now - last_send > self.resend_period:
                self.resend()
                last_send = now
        self.stalled = False
        return True
