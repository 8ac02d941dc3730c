"""fly's MAVLink link: connect, handshake, commands, parameters, setpoints, link health.

Kept apart from the flight loop (:mod:`bee_sitl.flight.onboard`) so the loop reads as the
paper's: frame in, policy, setpoint out; and apart from each autopilot's own protocol
(:mod:`bee_sitl.flight.autopilots`: ArduCopter's GUIDED, PX4's OFFBOARD), so this file holds
only what every MAVLink autopilot shares. Every failure is a :class:`FlyError` carrying the
process exit status, and the link reports each of its events (waiting, refused, lost) once,
in one line, not once per read.
"""

from __future__ import annotations

import contextlib
import sys
import time
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from vehicle.autopilot.link import SignatureCheck

VELOCITY_ONLY = 0x0DC7  # ignore position, acceleration, yaw and yaw rate (ArduPilot docs)
EXIT_OK, EXIT_FAILED, EXIT_INPUT, EXIT_CONNECT, EXIT_LINK = 0, 1, 2, 3, 4
ARM_PATIENCE_S = 90.0  # s a refused arming is retried: a real EKF needs its position first
RECONNECT_S = 0.2  # s between attempts while the autopilot closes the connection at once


class FlyError(RuntimeError):
    """The flight could not go on; ``code`` is the process exit status."""

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


class _ClosedEarlyError(ConnectionError):
    """The autopilot closed the connection before its first HEARTBEAT (a full server does)."""


class OwnHeartbeat:
    """Our HEARTBEAT once a wall second on ``conn``, as every MAVLink component sends one (and
    an autopilot closes a client silent for a minute, or a silent one when it is full)."""

    def __init__(self, conn: Any) -> None:
        self.conn, self.sent = conn, -float("inf")

    def __call__(self) -> None:
        if time.monotonic() - self.sent < 1.0:
            return
        self.sent = time.monotonic()
        with contextlib.suppress(OSError, ConnectionError):  # a dead link says so elsewhere
            self.conn.mav.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                         mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)


URL_SCHEMES = ("tcp", "tcpin", "udp", "udpin", "udpout", "udpbcast")


def parse_mavlink_url(text: str) -> str:
    """A pymavlink connection string fly can use: SCHEME:HOST:PORT (port 1..65535) or a serial
    device path (/dev/..., optionally ,BAUD); one line naming the option on anything else,
    instead of pymavlink opening "garbage" as a serial port."""
    if text.startswith("/dev/"):
        return text
    parts = text.split(":")
    ok = len(parts) == 3 and parts[0] in URL_SCHEMES and parts[1] != "" \
        and parts[2].isdigit() and 1 <= int(parts[2]) <= 65535
    if not ok:
        raise ValueError(f"--mavlink {text!r}: expected SCHEME:HOST:PORT with SCHEME one of "
                         f"{', '.join(URL_SCHEMES)} and PORT 1-65535 (e.g. tcp:127.0.0.1:5760), "
                         "or a serial device /dev/...")
    return text


class Link:
    """The MAVLink side every autopilot shares: handshake, commands, parameters, setpoints,
    arming, and link health (heartbeats, the socket, what the autopilot reports)."""

    def __init__(self, url: str, timeout: float = 30.0, signing_key: bytes | None = None,
                 retry_closed: float = 5.0) -> None:
        """Connect and wait for the autopilot's first HEARTBEAT, within ``timeout`` s.

        An autopilot that closes the connection before that first HEARTBEAT (ours does when
        all its client slots are taken) is tried again for ``retry_closed`` s (fly's
        ``--link-timeout``): a slot may free a moment later.
        """
        from pymavlink import mavutil

        self.mavutil = mavutil
        deadline = time.monotonic() + timeout
        self.closed: str | None = None  # why the autopilot's side went away, once it has
        self._said_waiting = False
        refused_until: float | None = None
        while True:
            self.conn = self._open(url, deadline)
            try:
                hb = self._first_heartbeat(url, deadline, timeout)
                break
            except _ClosedEarlyError:
                self.conn.close()
            now = time.monotonic()
            if refused_until is None:
                refused_until = now + retry_closed
                print(f"fly: the autopilot at {url} closed the connection before its first "
                      f"heartbeat (all its client slots taken?); retrying for up to "
                      f"{retry_closed:g} s", file=sys.stderr, flush=True)
            if now + RECONNECT_S > refused_until:
                raise FlyError(f"--mavlink {url}: the autopilot closed every connection before "
                               f"its first heartbeat for {retry_closed:g} s; are all its client "
                               "slots taken?", EXIT_CONNECT)
            time.sleep(RECONNECT_S)
        if hasattr(self.conn, "handle_eof"):  # TCP: pymavlink prints a line per read after EOF
            self.conn.handle_eof = lambda: self._lost("the autopilot closed the link")
            self.conn.handle_disconnect = lambda: self._lost("the link was reset")
        if signing_key:  # after the heartbeat: pymavlink rebuilds its codec on MAVLink 2
            self.conn.setup_signing(signing_key, sign_outgoing=True)
            SignatureCheck(self.conn.mav)  # pymavlink's own check can be poisoned keylessly
        self.heartbeat = hb  # the first one: which autopilot this is (autopilots.attach)
        self.last_heartbeat = time.monotonic()
        self._heartbeat = OwnHeartbeat(self.conn)
        self.armed = bool(hb.base_mode & 128)
        self.mode = hb.custom_mode
        self.landed_state = 0
        self.position: tuple[float, float, float] | None = None  # LOCAL_POSITION_NED x, y, z
        self.crashed: str | None = None
        self.statustext: list[str] = []
        self.params: dict[str, Any] = {}  # name -> the last PARAM_VALUE for it
        self.acks: dict[int, int] = {}  # command -> the result of its last COMMAND_ACK
        # called whenever fly pumps or waits: an autopilot that needs a setpoint stream even
        # while fly waits (PX4's OFFBOARD) keeps it alive here
        self.on_idle: Callable[[], None] | None = None

    def _open(self, url: str, deadline: float) -> Any:
        while True:
            try:  # retries=0: one attempt, no "... sleeping" print; the loop here retries
                return self.mavutil.mavlink_connection(url, source_system=1, retries=0,
                                                       source_component=191,
                                                       autoreconnect=False)
            except OSError as exc:  # sim not listening yet
                if time.monotonic() > deadline:
                    raise FlyError(f"--mavlink {url}: cannot connect ({exc}); is the autopilot "
                                   "(bee-sitl sim) running there?", EXIT_CONNECT) from None
                if not self._said_waiting:
                    print(f"fly: waiting for the autopilot at {url} ({exc})", file=sys.stderr,
                          flush=True)
                    self._said_waiting = True
                time.sleep(0.2)

    def _first_heartbeat(self, url: str, deadline: float, timeout: float) -> Any:
        """The first vehicle HEARTBEAT (a ground station's forwarded one is not the vehicle);
        _ClosedEarlyError if the autopilot closes the connection first."""
        def closed() -> None:
            raise _ClosedEarlyError("closed before the first heartbeat")

        if hasattr(self.conn, "handle_eof"):
            self.conn.handle_eof = self.conn.handle_disconnect = closed
        while True:
            hb = self.conn.wait_heartbeat(timeout=max(deadline - time.monotonic(), 1.0))
            if hb is not None and self.conn.probably_vehicle_heartbeat(hb):
                return hb
            if hb is None or time.monotonic() > deadline:
                raise FlyError(f"--mavlink {url}: no heartbeat in {timeout:g} s; is the "
                               "autopilot running and talking MAVLink there?", EXIT_CONNECT)

    def _lost(self, why: str) -> None:
        if self.closed is None:
            self.closed = why
            print(f"fly: {why}", file=sys.stderr, flush=True)
        raise ConnectionError(why)

    def pump(self) -> None:
        """Read everything pending; track heartbeat, arming, mode, landed state, position,
        crashes, parameters and ACKs; send our own HEARTBEAT (and on_idle's) when due."""
        if self.closed is None:
            self._heartbeat()
            if self.on_idle is not None:
                self.on_idle()
        while self.closed is None:
            try:
                m = self.conn.recv_match(blocking=False)
            except (OSError, ConnectionError):
                m = None
            if m is None:
                return
            self._note(m)

    def _note(self, m: Any) -> None:
        t = m.get_type()
        if t == "HEARTBEAT" and m.get_srcSystem() == self.conn.target_system \
                and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
            self.last_heartbeat = time.monotonic()
            self.armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            self.mode = m.custom_mode
        elif t == "EXTENDED_SYS_STATE":
            self.landed_state = m.landed_state
        elif t == "LOCAL_POSITION_NED":
            self.position = (m.x, m.y, m.z)
        elif t == "COMMAND_ACK":
            self.acks[m.command] = m.result
        elif t == "PARAM_VALUE":
            name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
            self.params[name.rstrip("\x00")] = m
        elif t == "STATUSTEXT":
            text = m.text if isinstance(m.text, str) else m.text.decode(errors="replace")
            self.statustext.append(text)
            if "crash" in text.lower():
                self.crashed = text

    def alive(self, within: float) -> bool:
        return self.closed is None and time.monotonic() - self.last_heartbeat < within

    def command(self, cmd: int, *params: float, wait: float = 5.0) -> int | None:
        """COMMAND_LONG and its COMMAND_ACK result (None if no ACK came); the link is pumped
        while it waits, so a stream the autopilot needs goes on."""
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        self.acks.pop(cmd, None)
        try:
            self.conn.mav.command_long_send(self.conn.target_system,
                                            self.conn.target_component, cmd, 0, *p)
        except (OSError, ConnectionError):
            return None
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline and self.closed is None:
            self.pump()
            if cmd in self.acks:
                return self.acks.pop(cmd)
            time.sleep(0.005)
        return None

    def request(self, message_id: int) -> None:
        """MAV_CMD_REQUEST_MESSAGE: the autopilot sends it now (works while lockstep waits)."""
        self.conn.mav.command_long_send(self.conn.target_system, self.conn.target_component,
                                        self.mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                        message_id, 0, 0, 0, 0, 0, 0)

    def param(self, name: str, timeout: float = 1.0) -> Any:
        """PARAM_REQUEST_READ by name; the PARAM_VALUE answering it, or None."""
        self.params.pop(name, None)
        with contextlib.suppress(OSError, ConnectionError):
            self.conn.mav.param_request_read_send(self.conn.target_system,
                                                  self.conn.target_component, name.encode(), -1)
        deadline = time.monotonic() + timeout
        while name not in self.params and time.monotonic() < deadline and self.closed is None:
            self.pump()
            time.sleep(0.01)
        return self.params.get(name)

    def wait_for(self, condition: Any, timeout: float, what: str,
                 refresh: int | None = None) -> None:
        """Pump messages until condition(); `refresh` is a message id re-requested each 0.5 s."""
        deadline = time.monotonic() + timeout
        asked = 0.0
        while not condition():
            if refresh is not None and time.monotonic() - asked > 0.5:
                self.request(refresh)
                asked = time.monotonic()
            self.pump()
            if self.crashed:
                raise FlyError(f"autopilot reported: {self.crashed}", EXIT_FAILED)
            if time.monotonic() > deadline:
                raise FlyError(f"timed out after {timeout:g} s waiting for {what}", EXIT_LINK)
            time.sleep(0.01)

    def pause(self, seconds: float) -> None:
        """Wait ``seconds`` while pumping the link (our heartbeat and on_idle go on)."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.pump()
            time.sleep(min(left, 0.02))

    def arm(self, patience: float = ARM_PATIENCE_S, retry: float = 1.0) -> None:
        """Arm, retrying while the autopilot refuses for up to ``patience`` s.

        A real ArduCopter refuses until its EKF has a position (about 40 s after boot in
        ArduPilot's SITL: "Arm: Need Position Estimate"), PX4 until its preflight checks
        pass; our simulated autopilot arms at once.
        """
        mavlink = self.mavutil.mavlink
        deadline = time.monotonic() + patience
        said = False
        while True:
            result = self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            if result in (mavlink.MAV_RESULT_ACCEPTED, None):
                return
            self.pump()
            if time.monotonic() + retry > deadline:
                why = f"; the autopilot said: {self.statustext[-1]}" if self.statustext else ""
                raise FlyError(f"arming refused (MAV_RESULT {result}) for {patience:g} s{why}",
                               EXIT_FAILED)
            if not said:
                print(f"fly: arming refused (MAV_RESULT {result}); retrying for up to "
                      f"{patience:g} s", file=sys.stderr, flush=True)
                said = True
            self.pause(retry)

    def setpoint(self, type_mask: int, z: float, vx: float, vy: float, t: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED) with ``type_mask``: a position
        z and a velocity vx, vy (vz 0); what the mask ignores is ignored."""
        if self.closed is not None:
            return
        with contextlib.suppress(OSError, ConnectionError):  # gone: alive() will say so
            self.conn.mav.set_position_target_local_ned_send(
                int(t * 1000) & 0xFFFFFFFF, self.conn.target_system, self.conn.target_component,
                self.mavutil.mavlink.MAV_FRAME_LOCAL_NED, type_mask,
                0, 0, z, vx, vy, 0.0, 0, 0, 0, 0, 0)

    def velocity(self, vx: float, vy: float, t: float) -> None:
        """The velocity-only setpoint (type_mask 0x0DC7): ArduCopter's GUIDED holds its height
        on it."""
        self.setpoint(VELOCITY_ONLY, 0.0, vx, vy, t)

    def close(self) -> None:
        self.conn.close()
