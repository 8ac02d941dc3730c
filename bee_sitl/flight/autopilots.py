"""Each autopilot's own protocol as fly uses it: ArduCopter's GUIDED, PX4's OFFBOARD.

Why one class per autopilot: their rules differ exactly where a flight is at risk. ArduCopter
takes off with NAV_TAKEOFF in GUIDED, holds its height on a velocity-only setpoint and flies
the last one for GUID_TIMEOUT if fly goes silent. PX4 accepts OFFBOARD only while setpoints
stream, leaves it (its offboard-loss failsafe) COM_OF_LOSS_T after they stop, and holds a
height only when given one as a position. So each class keeps its autopilot's modes and
sequence (prepare, velocity, keepalive, brake, land) in one place, as vehicle.autopilot.modes
keeps ArduCopter's, and :class:`~bee_sitl.flight.client.Link` keeps what they share: socket,
heartbeats, commands, parameters, link health. The PX4 sequence and its reasons: docs/px4.md.
"""

from __future__ import annotations

import struct
import sys
import time

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from bee_sitl.flight.client import EXIT_CONNECT, EXIT_FAILED, FlyError, Link
from vehicle.autopilot import Mode

M = mavlink
AUTOPILOTS = ("auto", "ardupilot", "px4")  # fly's --autopilot choices
GUIDED = int(Mode.GUIDED)  # ArduCopter's custom mode number
NO_ANSWER = ("the autopilot did not answer DO_SET_MODE; if it requires MAVLink signing, give "
             "--signing-key")


class AutopilotProtocol:
    """What fly asks of any autopilot; the sequence that ends a flight is the same for all."""

    name = "autopilot"

    def __init__(self, link: Link) -> None:
        self.link = link

    def prepare(self, height: float) -> None:
        """Fly's mode, armed, airborne at ``height`` m (a take-off only from the ground)."""
        raise NotImplementedError

    def velocity(self, vx: float, vy: float, t: float) -> None:
        """The policy's NED velocity, answering the frame of sim time ``t``."""
        raise NotImplementedError

    def land(self) -> int | None:
        """Start landing; the MAV_RESULT (None: no answer)."""
        raise NotImplementedError

    def brake(self) -> None:
        """Stop horizontally, at the flight height."""
        self.velocity(0.0, 0.0, 0.0)

    def after_landing(self) -> None:
        """Leave the landed vehicle in a mode that needs nothing from fly."""

    def hover(self) -> None:
        """The end of a flight that does not land (--no-land). ArduCopter: nothing; GUIDED
        flies the last setpoint for GUID_TIMEOUT, then stops and holds."""

    def finish(self, timeout: float = 60.0) -> None:
        """The normal end of a flight: stop, land, wait for the disarm on touchdown."""
        self.brake()
        self.land()
        self.link.wait_for(lambda: not self.link.armed, timeout, "landing (disarm on touchdown)")
        self.after_landing()

    def brake_and_land(self, why: str, timeout: float = 60.0) -> None:
        """After an error in the air: stop, land, wait for the disarm (while the link lives),
        so fly never leaves an airborne vehicle on its last setpoint."""
        link = self.link
        if link.closed is not None or not link.armed:
            return
        print(f"fly: {why}; braking and landing", file=sys.stderr, flush=True)
        self.brake()
        if self.land() != M.MAV_RESULT_ACCEPTED:  # not ours to fly
            print("fly: the autopilot did not accept LAND; it flies on its own failsafes",
                  file=sys.stderr, flush=True)
            return
        end = time.monotonic() + timeout
        while link.armed and link.closed is None and time.monotonic() < end:
            link.pump()
            time.sleep(0.02)
        if not link.armed:
            self.after_landing()


class ArduPilot(AutopilotProtocol):
    """ArduCopter (and our simulated autopilot, its model): GUIDED, NAV_TAKEOFF, velocity-only
    setpoints (0x0DC7), NAV_LAND."""

    name = "ArduPilot"

    def prepare(self, height: float) -> None:
        """GUIDED, armed, and airborne at height (takeoff only if on the ground).

        GUIDED is asked for again after arming if the autopilot left it meanwhile: a real
        ArduCopter that is still initialising accepts GUIDED, then puts its boot mode back
        when its init ends (ModeReason INITIALISED), while arming is still being refused.
        """
        link = self.link
        self._guided()
        if not link.armed:
            link.arm()
            link.wait_for(lambda: link.armed, 10.0, "arming")
            link.pump()
            if link.mode != GUIDED:
                print(f"fly: the autopilot left GUIDED for mode {link.mode} while arming; "
                      "asking for GUIDED again", file=sys.stderr, flush=True)
                self._guided()
        ext = M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
        link.wait_for(lambda: link.landed_state != 0, 5.0, "EXTENDED_SYS_STATE", refresh=ext)
        if link.landed_state == M.MAV_LANDED_STATE_ON_GROUND:
            result = link.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, height)
            if result != M.MAV_RESULT_ACCEPTED:
                raise FlyError(f"takeoff refused (MAV_RESULT {result})", EXIT_FAILED)
            link.landed_state = 0
            link.wait_for(lambda: link.landed_state == M.MAV_LANDED_STATE_IN_AIR,
                          60.0, f"takeoff to {height:g} m", refresh=ext)

    def _guided(self) -> None:
        link = self.link
        ack = link.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)
        if ack is None:
            raise FlyError(NO_ANSWER, EXIT_CONNECT)
        link.wait_for(lambda: link.mode == GUIDED, 10.0, "GUIDED mode")

    def velocity(self, vx: float, vy: float, t: float) -> None:
        self.link.velocity(vx, vy, t)

    def land(self) -> int | None:
        """NAV_LAND; its MAV_RESULT (None: no answer)."""
        return self.link.command(M.MAV_CMD_NAV_LAND, wait=2.0)


def px4_mode(main: int, sub: int = 0) -> int:
    """PX4's custom_mode: main mode in byte 2, sub mode in byte 3 (px4_custom_mode.h)."""
    return main << 16 | sub << 24


PX4_AUTO, PX4_OFFBOARD = 4, 6  # PX4_CUSTOM_MAIN_MODE_*
PX4_LOITER, PX4_RTL, PX4_LAND = 3, 5, 6  # PX4_CUSTOM_SUB_MODE_AUTO_*
PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD",
            7: "STABILIZED", 10: "TERMINATION"}
PX4_AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND",
                20: "DESCEND"}
# COM_OBL_RC_ACT and NAV_RCL_ACT values, as commander_params.yaml names them
OFFBOARD_LOSS = {0: "Position mode", 1: "Altitude mode", 2: "Stabilized", 3: "Return mode",
                 4: "Land mode", 5: "Hold mode", 6: "Terminate", 7: "Disarm"}
RC_LOSS = {1: "Hold mode", 2: "Return mode", 3: "Land mode", 5: "Terminate", 6: "Disarm",
           7: "Hold mode"}
# SET_POSITION_TARGET_LOCAL_NED: x, y, vz, acceleration, yaw and yaw rate ignored; z is a
# position, vx and vy velocities. PX4 reads each axis on its own (mavlink_receiver.cpp) and
# its position controller takes a position on some axes and a velocity on others
# (PositionControl::_inputValid: every axis one of them, x and y alike).
Z_POSITION_XY_VELOCITY = 0x0DE3


def px4_mode_name(custom_mode: int) -> str:
    main, sub = custom_mode >> 16 & 0xFF, custom_mode >> 24 & 0xFF
    name = PX4_MAIN.get(main, f"main mode {main}")
    return f"{name}.{PX4_AUTO_SUB.get(sub, sub)}" if main == PX4_AUTO else name


def px4_param(msg: object) -> float | int | None:
    """A PARAM_VALUE's value as PX4 sends it: integers byte for byte in the float's bits."""
    if msg is None:
        return None
    value, kind = msg.param_value, msg.param_type
    if kind in (M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_UINT32, M.MAV_PARAM_TYPE_INT16,
                M.MAV_PARAM_TYPE_UINT16, M.MAV_PARAM_TYPE_INT8, M.MAV_PARAM_TYPE_UINT8):
        return struct.unpack("<i", struct.pack("<f", value))[0]
    return value


class PX4(AutopilotProtocol):
    """PX4 in OFFBOARD: setpoints streamed before the switch and all the way to AUTO.LAND.

    Take-off is PX4's offboard pattern (stream, OFFBOARD, arm, climb on a position z), not
    NAV_TAKEOFF: one mode from arming to the landing, so no mode switch in the air can be
    refused; PX4's own arming check refuses to arm in OFFBOARD without the stream; and no AMSL
    altitude is needed (NAV_TAKEOFF's param 7 is one, from GLOBAL_POSITION_INT, which a
    flow-only vehicle without GPS may not have). Height: the setpoint's z is a position, the
    flight height above the ground's local z, with vx, vy as velocities: on a velocity-only
    setpoint PX4 holds vz = 0, not a height, and would drift.

    Whenever fly waits (frames late, none yet, a command's ACK, the landing), ``keepalive``
    (the link's ``on_idle``) re-sends: the last setpoint for LAST_SETPOINT_S, then a hold
    (zero horizontal velocity at the flight height), at STREAM_HZ, so PX4 never sees a gap of
    COM_OF_LOSS_T while fly lives.
    """

    name = "PX4"
    STREAM_HZ = 20.0  # the stream's rate while fly waits (PX4 needs 2 Hz and COM_OF_LOSS_T)
    LAST_SETPOINT_S = 0.25  # a late frame: the last setpoint again this long, then a hold
    STREAM_FIRST_S = 0.5  # s of setpoints before the switch to OFFBOARD
    CLIMBED = 0.1  # take-off done within this fraction of the height

    def __init__(self, link: Link) -> None:
        super().__init__(link)
        self.z: float | None = None  # the local NED z flown; None: not streaming yet
        self.last = (0.0, 0.0, 0.0)  # vx, vy, t of the policy's last setpoint
        self.fresh = -float("inf")  # when it was given
        self.sent = -float("inf")  # when any setpoint last went out
        self.flying = False  # in OFFBOARD at the flight height: a mode change is news
        self.said_left = False
        link.on_idle = self.keepalive

    def set_mode(self, main: int, sub: int = 0) -> int | None:
        """DO_SET_MODE with PX4's custom main and sub mode (params 4-7 zero, or DENIED)."""
        return self.link.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                 main, sub, wait=2.0)

    def say_failsafe(self) -> None:
        """One line: what PX4 does if fly's setpoints stop (fly dies, the link fails)."""
        link = self.link
        loss_t = px4_param(link.param("COM_OF_LOSS_T"))
        act = px4_param(link.param("COM_OBL_RC_ACT"))
        if loss_t is None or act is None:
            print("fly: PX4 did not answer PARAM_REQUEST_READ (COM_OF_LOSS_T, COM_OBL_RC_ACT): "
                  "what it does if fly's setpoints stop is unknown", file=sys.stderr, flush=True)
            return
        what = f"{OFFBOARD_LOSS.get(act, act)} (COM_OBL_RC_ACT {act})"
        if act in (0, 1, 2):  # a manual mode: without RC, PX4 takes the RC-loss action
            rc = px4_param(link.param("NAV_RCL_ACT"))
            what += (f", or without RC {RC_LOSS.get(rc, rc)} (NAV_RCL_ACT {rc})"
                     if rc is not None else ", or without RC its NAV_RCL_ACT")
        print(f"fly: if fly's setpoints stop for {loss_t:g} s (COM_OF_LOSS_T), PX4 switches to "
              f"{what}", file=sys.stderr, flush=True)

    def prepare(self, height: float) -> None:
        """Stream a hold, OFFBOARD, arm, climb to ``height`` (from the ground only)."""
        link = self.link
        self.say_failsafe()
        ext, pos = M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED
        link.wait_for(lambda: link.landed_state != 0, 5.0, "EXTENDED_SYS_STATE", refresh=ext)
        link.wait_for(lambda: link.position is not None, 10.0,
                      "LOCAL_POSITION_NED (OFFBOARD needs PX4's local position)", refresh=pos)
        on_ground = link.landed_state == M.MAV_LANDED_STATE_ON_GROUND
        z_now = link.position[2]
        self.z = z_now - height if on_ground else z_now  # airborne: the height it is at
        link.pause(self.STREAM_FIRST_S)  # keepalive streams: always before OFFBOARD
        ack = self.set_mode(PX4_OFFBOARD)
        if ack is None:
            raise FlyError(NO_ANSWER, EXIT_CONNECT)
        if ack != M.MAV_RESULT_ACCEPTED:
            raise FlyError(f"PX4 refused OFFBOARD (MAV_RESULT {ack}) while fly streamed "
                           "setpoints; has it a local position estimate?", EXIT_FAILED)
        offboard = px4_mode(PX4_OFFBOARD)
        link.wait_for(lambda: link.mode == offboard, 10.0, "OFFBOARD mode")
        if not link.armed:
            link.arm()
            link.wait_for(lambda: link.armed, 10.0, "arming")
        if on_ground:
            near = self.z + self.CLIMBED * height
            link.wait_for(lambda: link.position[2] <= near, 60.0, f"take-off to {height:g} m",
                          refresh=pos)
        self.flying = True

    def _send(self, vx: float, vy: float, t: float) -> None:
        self.link.setpoint(Z_POSITION_XY_VELOCITY, self.z, vx, vy, t)
        self.sent = time.monotonic()

    def velocity(self, vx: float, vy: float, t: float) -> None:
        self.last, self.fresh = (vx, vy, t), time.monotonic()
        if self.z is not None:
            self._send(vx, vy, t)

    def keepalive(self) -> None:
        """The stream while fly waits: due every 1/STREAM_HZ s, the last setpoint if it is
        recent, else a hold; and one line if PX4 left OFFBOARD mid-flight."""
        if self.z is None:
            return
        now = time.monotonic()
        if self.flying and not self.said_left and self.link.mode != px4_mode(PX4_OFFBOARD):
            self.said_left = True
            print(f"fly: PX4 left OFFBOARD for {px4_mode_name(self.link.mode)} (a failsafe or "
                  "a pilot); fly streams on, PX4 flies its own mode", file=sys.stderr,
                  flush=True)
        if now - self.sent < 1.0 / self.STREAM_HZ:
            return
        vx, vy, t = self.last
        if now - self.fresh > self.LAST_SETPOINT_S:
            vx = vy = 0.0
        self._send(vx, vy, t)

    def brake(self) -> None:
        self.velocity(0.0, 0.0, self.last[2])

    def land(self) -> int | None:
        """AUTO.LAND (DO_SET_MODE 1, 4, 6): PX4 lets any state switch to it."""
        self.flying = False
        return self.set_mode(PX4_AUTO, PX4_LAND)

    def hover(self) -> None:
        """Stop, then AUTO.LOITER: PX4's hold needs no stream, OFFBOARD's ends with fly."""
        self.brake()
        self.flying = False
        if self.set_mode(PX4_AUTO, PX4_LOITER) != M.MAV_RESULT_ACCEPTED:
            print("fly: PX4 did not accept AUTO.LOITER; when fly's setpoints stop, it flies "
                  "its offboard-loss failsafe", file=sys.stderr, flush=True)

    def after_landing(self) -> None:
        """AUTO.LOITER on the ground: after a landing disarm PX4 returns to the mode before
        LAND, OFFBOARD, whose stream ends with fly."""
        if self.link.closed is None:
            self.set_mode(PX4_AUTO, PX4_LOITER)


def attach(link: Link, choice: str = "auto") -> AutopilotProtocol:
    """The protocol for the autopilot behind ``link``: ``choice``, or with "auto" the one its
    HEARTBEAT names (MAV_AUTOPILOT_ARDUPILOTMEGA 3, our simulated one too; PX4 12)."""
    kinds = {M.MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot", M.MAV_AUTOPILOT_PX4: "px4"}
    said = link.heartbeat.autopilot
    detected = kinds.get(said)
    if choice == "auto":
        if detected is None:
            raise FlyError(f"the autopilot's HEARTBEAT says MAV_AUTOPILOT {said}; fly speaks "
                           "ArduPilot (3) and PX4 (12): give --autopilot ardupilot or px4 if "
                           "it speaks one of them", EXIT_CONNECT)
        choice = detected
    elif detected != choice:
        print(f"fly: note: --autopilot {choice}, but the HEARTBEAT says MAV_AUTOPILOT {said}",
              file=sys.stderr, flush=True)
    pilot = {"ardupilot": ArduPilot, "px4": PX4}[choice](link)
    print(f"fly: autopilot {pilot.name} (HEARTBEAT autopilot {said})", file=sys.stderr,
          flush=True)
    return pilot
