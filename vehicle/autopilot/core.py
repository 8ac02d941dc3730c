"""The simulated autopilot: a MAVLink 2 endpoint that flies a Quadrotor the way ArduCopter does.

Any MAVLink client (pymavlink, MAVProxy, MAVSDK, a ground station, the onboard policy client)
talks to it as it would to ArduCopter in GUIDED mode: same heartbeat, mode numbers, command
results, velocity-setpoint semantics, 3 s setpoint timeout and parameter protocol. Whatever a
client does here that works must also work on a real ArduCopter; where we do less, we say so
(STATUSTEXT, a non-ACCEPTED result) rather than pretend. docs/autopilot.md lists every
mapping and every difference.

The velocity setpoints end in the vehicle's one entry point,
``Quadrotor.set_velocity_target(..., frame="ned")``, the same call the in-process training env
makes, so both front doors fly the same controller; with a ``delay`` (the world's latency)
they do so on the tick they are due.

Time belongs to the simulation. The process that owns the world calls :meth:`Autopilot.step`
to advance it; telemetry is scheduled on that clock. While simulated time stands still
(lockstep waiting for the next setpoint) it calls :meth:`Autopilot.keepalive`, which keeps
answering and sends a HEARTBEAT every wall second, so a client connecting to a paused
simulation still finds a live vehicle. :func:`run` is a small real-time driver for tests and
examples. Every public method takes the autopilot's lock, so a runner thread may step it
while another thread reports a crash or changes the mode.

This module ties the layers together (see the package docstring): it owns the clock, the lock,
the links and the STATUSTEXTs, dispatches each message to its layer, and flies the setpoints
:mod:`vehicle.autopilot.setpoint` parses through the :class:`~vehicle.autopilot.modes.Flight`.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Iterable

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from vehicle.airframe.controller import Phase
from vehicle.airframe.params import to_si
from vehicle.airframe.quadrotor import Quadrotor, State
from vehicle.autopilot import commands, ftp, mission, params, setpoint, streams
from vehicle.autopilot import telemetry as telem
from vehicle.autopilot.battery import Battery
from vehicle.autopilot.endpoints import Peer
from vehicle.autopilot.link import DEFAULT_URL, Links
from vehicle.autopilot.modes import AIRBORNE, GUIDED_FLAG, Flight, Mode, mode_of, start_mode

log = logging.getLogger(__name__)

M = mavlink

COMPONENT_ID = M.MAV_COMP_ID_AUTOPILOT1
DEFAULT_HOME = (-35.363261, 149.165230, 584.0)  # ArduPilot SITL's default home (CMAC), deg, m
TEXT_REPEAT_S = 1.0  # wall s before the same warning STATUSTEXT is sent again

_LANDED_STATE = {Phase.LANDED: M.MAV_LANDED_STATE_ON_GROUND,
                 Phase.TAKEOFF: M.MAV_LANDED_STATE_TAKEOFF,
                 Phase.FLYING: M.MAV_LANDED_STATE_IN_AIR,
                 Phase.LANDING: M.MAV_LANDED_STATE_LANDING}


class Autopilot:
    """An ArduCopter-compatible MAVLink endpoint flying ``quad``; see the module docstring."""

    def __init__(self, quad: Quadrotor, url: str | Iterable[str] = DEFAULT_URL,
                 system_id: int = 1, home: tuple[float, float, float] = DEFAULT_HOME,
                 signing_key: bytes | str | None = None, mode: str | int | None = None,
                 delay: Callable[[int], int] | None = None) -> None:
        """Open the MAVLink endpoint(s) and take charge of ``quad``.

        ``url``: one pymavlink-style connection string or several (``tcpin:HOST:PORT``,
        ``udpin:HOST:PORT``, ``udpout:HOST:PORT``; port 0 picks a free one, see :attr:`urls`).
        ``home``: latitude, longitude (deg) and altitude (m AMSL) of the local NED origin, the
        floor below x = y = 0. ``signing_key``: 32 bytes, or a passphrase hashed with SHA-256
        (MAVProxy's convention); with it, unsigned packets are refused. ``mode``: the initial
        mode; by default STABILIZE on the ground (ArduCopter's boot mode) and GUIDED when the
        vehicle was reset airborne, so an airborne start is already following setpoints.
        ``delay``: the world's latency: the tick a setpoint received at a tick takes effect at
        (``SensingEpisode.due``); messages are answered as ever meanwhile.
        """
        if not 1 <= int(system_id) <= 255:
            raise ValueError(f"system_id must be 1..255, got {system_id}")
        lat, lon, alt = (float(v) for v in home)
        if not (abs(lat) <= 90.0 and abs(lon) <= 180.0 and math.isfinite(alt)):
            raise ValueError(f"home must be (lat deg, lon deg, alt m), got {home!r}")
        self.quad = quad
        self.system_id = int(system_id)
        url = [url] if isinstance(url, str) else list(url)  # channel n = url[n] (SRn_ rates)
        self._params = params.Store(quad, self.system_id, channels=len(url))
        self._battery = Battery(self._params.values)
        self._epoch = time.time()  # SYSTEM_TIME: UNIX time of time_boot 0
        self.home = (lat, lon, alt)
        self._lock = threading.RLock()
        self._rate = quad.rate_hz
        self._ticks = 0  # physics steps advanced through this autopilot: its clock
        self.delay = delay
        self._setpoints = 0
        self._rejected = 0
        self._last_text: dict[str, float] = {}
        self._text_id = 0  # STATUSTEXT id of the last chunked text
        self._flight = Flight(quad, self._text)
        self._flight.restart(mode, self.time)
        self._missions = mission.Missions(self.home, self._text)  # stored, not flown
        self._ftp = ftp.Server(self._params.entries, self._text)
        self._handlers: dict[str, Callable[[Peer, mavlink.MAVLink_message], None]] = {
            **dict.fromkeys(commands.MESSAGES, self._on_command),
            **dict.fromkeys(params.MESSAGES, self._on_param),
            **dict.fromkeys(mission.MESSAGES, self._on_mission),
            **dict.fromkeys(ftp.MESSAGES, self._on_ftp),
            "SET_POSITION_TARGET_LOCAL_NED": self._on_position_target,
            "REQUEST_DATA_STREAM": lambda peer, msg: streams.request(peer, msg, self.time),
        }
        self._links = Links(url, self.system_id, COMPONENT_ID, signing_key, self._greet)
        for peer in self._links.peers:  # udpout peers, greeted before their channel was known
            self._greet(peer)
        self._params.listeners.append(
            lambda name, value: streams.retune(self._links.peers, name, value, self.time))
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
    def parameters(self) -> params.Store:
        """Every parameter, the airframe's and the autopilot's: ``entries()``, ``get``, ``set``."""
        return self._params

    @property
    def mode(self) -> str:
        """Current flight mode name, e.g. ``'GUIDED'``."""
        return self._flight.mode.name

    @property
    def setpoints_received(self) -> int:
        """Velocity setpoints accepted (and handed to the vehicle, when due) since the start."""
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
        return self._flight.following

    def poll(self) -> int:
        """Handle every message already received (never blocks); returns how many."""
        with self._lock:
            n = self._poll()
            self._links.flush()
            return n

    def step(self, dt: float) -> None:
        """Poll, then advance ``dt`` s (a multiple of the physics step) in slices of at most one
        control period, cut where a delayed setpoint is due, with timeouts and telemetry at each."""
        with self._lock:
            steps = dt * self._rate
            n = round(steps)
            if not math.isfinite(steps) or n < 0 or abs(steps - n) > 1e-6 * max(1.0, steps):
                raise ValueError(f"dt={dt} s is not a non-negative multiple of the physics "
                                 f"step {1.0 / self._rate:.6g} s")
            self._poll()
            per = round(self.quad.control_period * self._rate)
            while n > 0:
                k = self._flight.ticks_to_due(self._ticks, min(per, n))
                h = k / self._rate
                self._flight.guide(self.time, h)
                self.quad.advance(h)
                self._battery.advance(self.quad.state.motor_commands, h)
                self._ticks += k
                n -= k
                self._flight.supervise()
                self._flight.fly_due(self._ticks, self.time)
                telem.send_due(self._links.peers, self.time, self._report, self.quad.armed)
            telem.send_wall_heartbeats(self._links.peers, self._report)
            self._links.flush()

    def keepalive(self) -> None:
        """While simulated time stands still: poll, and send each peer a HEARTBEAT every wall s."""
        with self._lock:
            self._poll()
            telem.send_wall_heartbeats(self._links.peers, self._report)
            self._links.flush()

    def wait(self, timeout: float) -> bool:
        """Sleep up to ``timeout`` s until a message arrives (True) — for lockstep and runners.

        Does not take the lock, so other threads keep access while one waits.
        """
        return self._links.wait(timeout)

    def report_crash(self, what: str) -> None:
        """The simulation saw a collision: say so (STATUSTEXT CRITICAL) and disarm."""
        with self._lock:
            self._text(M.MAV_SEVERITY_CRITICAL, f"Crash: {what}")
            if self.quad.armed:
                self.quad.disarm()
            self._flight.crashed = True
            self._flight.note()
            self._links.flush()

    def set_mode(self, mode: str | int) -> bool:
        """Change mode as a MAVLink DO_SET_MODE would (same rules); True if now in ``mode``."""
        with self._lock:
            ok = self._flight.switch(mode_of(mode))
            self._links.flush()
            return ok

    def reset(self, position: tuple[float, float, float] | np.ndarray = (0.0, 0.0, -1.5),
              velocity: tuple[float, float, float] | np.ndarray = (0.0, 0.0, 0.0),
              yaw: float = 0.0, on_ground: bool = False, mode: str | int | None = None) -> State:
        """Reset the vehicle (``Quadrotor.reset`` arguments) and start the autopilot afresh on
        it: setpoints, timers and mode (default as in the constructor). The clock and the
        links carry on, as a real autopilot's would across a new flight."""
        with self._lock:
            if mode is not None:
                start_mode(mode, airborne=not on_ground)  # refuse before anything changed
            state = self.quad.reset(position=position, velocity=velocity, yaw=yaw,
                                    on_ground=on_ground)
            self._flight.restart(mode, self.time)
            self._battery.reset()  # a new flight, a fresh pack
            return state

    def close(self) -> None:
        """Close every socket; the autopilot cannot be used afterwards. Safe to call twice."""
        with self._lock:
            self._links.close()

    def __enter__(self) -> Autopilot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- what the layers share ----------------------------------------------------------
    def _text(self, severity: int, text: str, key: str | None = None) -> None:
        """STATUSTEXT to every peer; with ``key``, at most once per TEXT_REPEAT_S wall s."""
        if key is not None:
            now = time.monotonic()
            if now - self._last_text.get(key, -math.inf) < TEXT_REPEAT_S:
                return
            self._last_text[key] = now
        level = logging.WARNING if severity <= M.MAV_SEVERITY_WARNING else logging.INFO
        log.log(level, "%s", text)
        self._text_id = self._text_id % 65535 + 1
        for msg in telem.statustext(severity, text, self._text_id):
            self._links.broadcast(msg)

    def _report(self) -> telem.Report:
        flight, quad = self._flight, self.quad
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        base |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if flight.mode in GUIDED_FLAG:
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if quad.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        phase = quad.phase
        if flight.crashed:
            status = M.MAV_STATE_CRITICAL
        elif phase is Phase.LANDED:
            status = M.MAV_STATE_STANDBY
        else:
            status = M.MAV_STATE_ACTIVE
        target = None
        if flight.mode is Mode.GUIDED:
            g = flight.guided
            target = (g.vel[0], g.vel[1], -g.climb, -g.height, quad.yaw_target)
        battery = self._battery.reading() if self._battery.monitored else None
        return telem.Report(self.time, quad.state, int(flight.mode), base, status,
                            _LANDED_STATE[phase], self.home, target,
                            quad.get_property("ap/thr/collective"), battery,
                            self._params.values, self._epoch,
                            mission.current_message(self._missions))

    # --- incoming messages ----------------------------------------------------------------
    def _poll(self) -> int:
        received = self._links.poll()
        for peer, msg in received:
            handler = self._handlers.get(msg.get_type())
            if handler is not None and self._for_us(msg):
                handler(peer, msg)
        self._missions.update()  # re-request or time out a mission upload (wall clock)
        if received:
            self._flight.note()
        return len(received)

    def _for_us(self, msg: mavlink.MAVLink_message) -> bool:
        """Addressed to this vehicle (or broadcast), as ArduPilot's routing decides."""
        return (msg.target_system in (0, self.system_id)
                and getattr(msg, "target_component", 0) in (0, COMPONENT_ID))

    def _on_command(self, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        commands.handle(msg, peer, self._flight, self.time, self._report)

    def _on_param(self, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        params.handle(msg, peer, self._params, self._text, self._links.broadcast)

    def _greet(self, peer: Peer) -> None:
        streams.greet(peer, self.time, getattr(self, "_links", None), self._params.values)

    def _on_mission(self, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        self._missions.handle(msg, peer)

    def _on_ftp(self, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        self._ftp.handle(msg, peer)

    def _on_position_target(self, peer: Peer, msg: mavlink.MAVLink_message) -> None:
        """A velocity setpoint: flown in GUIDED while airborne, refused (and stopped for) when
        invalid, ignored with a word otherwise, as ArduCopter's GCS handler does."""
        flight, quad = self._flight, self.quad
        if flight.mode is not Mode.GUIDED:
            self._text(M.MAV_SEVERITY_WARNING,
                       f"Setpoint ignored: mode {flight.mode.name}, not GUIDED", key="sp-mode")
            return
        if not quad.armed:
            self._text(M.MAV_SEVERITY_WARNING, "Setpoint ignored: disarmed", key="sp-disarmed")
            return
        if quad.phase not in AIRBORNE:
            self._text(M.MAV_SEVERITY_WARNING,
                       f"Setpoint ignored: {quad.phase} (NAV_TAKEOFF first)", key="sp-landed")
            return
        s, p = quad.state, quad.params
        target = setpoint.parse(msg, yaw=float(s.euler[2]), yaw_target=quad.yaw_target,
                                height=float(-s.position[2]),
                                speed_up=to_si("WPNAV_SPEED_UP", p["WPNAV_SPEED_UP"]),
                                speed_down=to_si("WPNAV_SPEED_DN", p["WPNAV_SPEED_DN"]))
        if isinstance(target, setpoint.Rejection):
            self._rejected += 1
            flight.guided.hold(quad)  # ArduCopter: "input is not valid so stop"
            self._text(M.MAV_SEVERITY_WARNING, f"Setpoint rejected: {target.reason}",
                       key="sp-bad:" + target.reason.split()[0])
            return
        if target is None:  # force/acceleration target: ArduCopter drops it without a word
            self._text(M.MAV_SEVERITY_WARNING, "Setpoint ignored: force targets unsupported",
                       key="sp-force")
            return
        due = self._ticks if self.delay is None else self.delay(self._ticks)  # world's latency
        flight.defer(due, target, self._ticks, self.time)  # flown now, or when due
        self._setpoints += 1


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


__all__ = ["DEFAULT_HOME", "Autopilot", "run"]
