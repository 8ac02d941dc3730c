"""fly's MAVLink side: connect, GUIDED, arm, take off, velocity setpoints, land, link health.

Kept apart from the flight loop (:mod:`bee_sitl.flight.onboard`) so the loop reads as the
paper's: frame in, policy, setpoint out. Everything here speaks only what a real ArduCopter
accepts; every failure is a :class:`FlyError` carrying the process exit status, and the link
reports each of its events (waiting, lost) once, in one line, not once per read.
"""

from __future__ import annotations

import contextlib
import sys
import time
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from vehicle.autopilot import Mode
from vehicle.autopilot.link import SignatureCheck

VELOCITY_ONLY = 0x0DC7  # ignore position, acceleration, yaw and yaw rate (ArduPilot docs)
GUIDED = int(Mode.GUIDED)  # ArduCopter's custom mode number
EXIT_OK, EXIT_FAILED, EXIT_INPUT, EXIT_CONNECT, EXIT_LINK = 0, 1, 2, 3, 4
ARM_PATIENCE_S = 90.0  # s a refused arming is retried: a real EKF needs its position first


class FlyError(RuntimeError):
    """The flight could not go on; ``code`` is the process exit status."""

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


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
    """The MAVLink side: handshake, mode, arming, takeoff, setpoints, and link health."""

    def __init__(self, url: str, timeout: float = 30.0, signing_key: bytes | None = None) -> None:
        from pymavlink import mavutil

        self.mavutil = mavutil
        deadline = time.monotonic() + timeout
        self.conn = None
        self.closed: str | None = None  # why the autopilot's side went away, once it has
        said = False
        while self.conn is None:
            try:  # retries=0: one attempt, no "... sleeping" print; the loop here retries
                self.conn = mavutil.mavlink_connection(url, source_system=1, retries=0,
                                                       source_component=191, autoreconnect=False)
            except OSError as exc:  # sim not listening yet
                if time.monotonic() > deadline:
                    raise FlyError(f"--mavlink {url}: cannot connect ({exc}); is the autopilot "
                                   "(bee-sitl sim) running there?", EXIT_CONNECT) from None
                if not said:
                    print(f"fly: waiting for the autopilot at {url} ({exc})", file=sys.stderr,
                          flush=True)
                    said = True
                time.sleep(0.2)
        if hasattr(self.conn, "handle_eof"):  # TCP: pymavlink prints a line per read after EOF
            self.conn.handle_eof = lambda: self._lost("the autopilot closed the link")
            self.conn.handle_disconnect = lambda: self._lost("the link was reset")
        hb = self.conn.wait_heartbeat(timeout=max(deadline - time.monotonic(), 1.0))
        if hb is None:
            raise FlyError(f"--mavlink {url}: no heartbeat in {timeout:g} s; is the autopilot "
                           "running and talking MAVLink there?", EXIT_CONNECT)
        if signing_key:  # after the heartbeat: pymavlink rebuilds its codec on MAVLink 2
            self.conn.setup_signing(signing_key, sign_outgoing=True)
            SignatureCheck(self.conn.mav)  # pymavlink's own check can be poisoned keylessly
        self.last_heartbeat = time.monotonic()
        self._heartbeat = OwnHeartbeat(self.conn)
        self.armed = bool(hb.base_mode & 128)
        self.mode = hb.custom_mode
        self.landed_state = 0
        self.crashed: str | None = None
        self.statustext: list[str] = []

    def _lost(self, why: str) -> None:
        if self.closed is None:
            self.closed = why
            print(f"fly: {why}", file=sys.stderr, flush=True)
        raise ConnectionError(why)

    def pump(self) -> None:
        """Read everything pending; track heartbeat, arming, mode, landed state, crashes;
        send our own HEARTBEAT when one is due."""
        mavlink = self.mavutil.mavlink
        if self.closed is None:
            self._heartbeat()
        while self.closed is None:
            try:
                m = self.conn.recv_match(blocking=False)
            except (OSError, ConnectionError):
                m = None
            if m is None:
                return
            t = m.get_type()
            if t == "HEARTBEAT" and m.get_srcSystem() == self.conn.target_system \
                    and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
                self.last_heartbeat = time.monotonic()
                self.armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                self.mode = m.custom_mode
            elif t == "EXTENDED_SYS_STATE":
                self.landed_state = m.landed_state
            elif t == "STATUSTEXT":
                text = m.text if isinstance(m.text, str) else m.text.decode(errors="replace")
                self.statustext.append(text)
                if "crash" in text.lower():
                    self.crashed = text

    def alive(self, within: float) -> bool:
        return self.closed is None and time.monotonic() - self.last_heartbeat < within

    def command(self, cmd: int, *params: float, wait: float = 5.0) -> int | None:
        """COMMAND_LONG and its COMMAND_ACK result (None if no ACK came)."""
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        try:
            self.conn.mav.command_long_send(self.conn.target_system,
                                            self.conn.target_component, cmd, 0, *p)
        except (OSError, ConnectionError):
            return None
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline and self.closed is None:
            try:
                ack = self.conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
            except (OSError, ConnectionError):
                return None
            if ack is not None and ack.command == cmd:
                return ack.result
        return None

    def request(self, message_id: int) -> None:
        """MAV_CMD_REQUEST_MESSAGE: the autopilot sends it now (works while lockstep waits)."""
        self.conn.mav.command_long_send(self.conn.target_system, self.conn.target_component,
                                        self.mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                        message_id, 0, 0, 0, 0, 0, 0)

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

    def prepare(self, height: float) -> None:
        """GUIDED, armed, and airborne at height (takeoff only if on the ground)."""
        mavlink = self.mavutil.mavlink
        ack = self.command(mavlink.MAV_CMD_DO_SET_MODE,
                           mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)
        if ack is None:
            raise FlyError("the autopilot did not answer DO_SET_MODE; if it requires MAVLink "
                           "signing, give --signing-key", EXIT_CONNECT)
        self.wait_for(lambda: self.mode == GUIDED, 10.0, "GUIDED mode")
        if not self.armed:
            self.arm()
            self.wait_for(lambda: self.armed, 10.0, "arming")
        ext = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
        self.wait_for(lambda: self.landed_state != 0, 5.0, "EXTENDED_SYS_STATE", refresh=ext)
        if self.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND:
            result = self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, height)
            if result != mavlink.MAV_RESULT_ACCEPTED:
                raise FlyError(f"takeoff refused (MAV_RESULT {result})", EXIT_FAILED)
            self.landed_state = 0
            self.wait_for(lambda: self.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR,
                          60.0, f"takeoff to {height:g} m", refresh=ext)

    def arm(self, patience: float = ARM_PATIENCE_S, retry: float = 1.0) -> None:
        """Arm, retrying while the autopilot refuses for up to ``patience`` s.

        A real ArduCopter refuses until its EKF has a position (about 40 s after boot in
        ArduPilot's SITL: "Arm: Need Position Estimate"); our simulated one arms at once.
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
            time.sleep(retry)

    def velocity(self, vx: float, vy: float, t: float) -> None:
        if self.closed is not None:
            return
        with contextlib.suppress(OSError, ConnectionError):  # gone: alive() will say so
            self.conn.mav.set_position_target_local_ned_send(
                int(t * 1000) & 0xFFFFFFFF, self.conn.target_system, self.conn.target_component,
                self.mavutil.mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY,
                0, 0, 0, vx, vy, 0.0, 0, 0, 0, 0, 0)

    def land(self) -> int | None:
        """NAV_LAND; its MAV_RESULT (None: no answer)."""
        return self.command(self.mavutil.mavlink.MAV_CMD_NAV_LAND, wait=2.0)

    def brake_and_land(self, why: str, timeout: float = 60.0) -> None:
        """After an error in the air: stop, land, wait for the disarm (while the link lives),
        so fly never leaves an airborne vehicle on its last setpoint."""
        if self.closed is not None or not self.armed:
            return
        print(f"fly: {why}; braking and landing", file=sys.stderr, flush=True)
        self.velocity(0.0, 0.0, 0.0)
        if self.land() != self.mavutil.mavlink.MAV_RESULT_ACCEPTED:  # not ours to fly
            print("fly: the autopilot did not accept LAND; it flies on its own failsafes",
                  file=sys.stderr, flush=True)
            return
        end = time.monotonic() + timeout
        while self.armed and self.closed is None and time.monotonic() < end:
            self.pump()
            time.sleep(0.02)

    def close(self) -> None:
        self.conn.close()
