"""A stand-in for PX4's commander and offboard MAVLink link, for what fly uses (test fixture).

Written from PX4's documentation and source read as a specification (flight_modes/offboard.md;
mavlink_receiver.cpp's SET_POSITION_TARGET_LOCAL_NED handler; commander's DO_SET_MODE and
ARM_DISARM handling, UserModeIntention, offboardCheck and failsafe; px4_custom_mode.h;
mavlink_sign_control.cpp), and from what PX4 SITL (SIH) did when tried, not from its code:

* the link: UDP on 127.0.0.1, sending to ``remote_port`` (PX4 SITL: 14540) until a datagram
  arrives, then only to the first sender; system 1, component 1; MAVLink 2, and with a key
  every message signed and every unsigned one dropped except HEARTBEAT, RADIO_STATUS,
  ADSB_VEHICLE and COLLISION;
* HEARTBEAT at 1 Hz (MAV_AUTOPILOT_PX4, custom_mode = main << 16 | sub << 24),
  LOCAL_POSITION_NED at 30 Hz and EXTENDED_SYS_STATE at 5 Hz (the onboard link's rates),
  PARAM_VALUE for PARAM_REQUEST_READ (integers byte for byte in the float, as PX4 sends them),
  COMMAND_ACK to every COMMAND_LONG, MAV_CMD_REQUEST_MESSAGE for those two messages;
* DO_SET_MODE with CUSTOM_MODE_ENABLED: params 4-7 must be 0 (DENIED otherwise); any mode is
  taken while disarmed; armed, OFFBOARD only with a fresh setpoint stream (TEMPORARILY_REJECTED
  without), AUTO.LAND always; after a landing disarm the mode before LAND/RTL returns;
* ARM: refused in OFFBOARD without the stream, or in a mode that prevents arming (LAND, RTL);
  auto-disarm 2 s after touchdown (COM_DISARM_LAND) and 10 s after arming without a take-off
  (COM_DISARM_PRFLT);
* SET_POSITION_TARGET_LOCAL_NED: for system and component 1 (or 0), MAV_FRAME_LOCAL_NED only,
  each axis position or velocity by the type mask; any valid one refreshes the offboard signal,
  and only in OFFBOARD is it flown. The position controller's rule: every axis has a position
  or a velocity, x and y alike (else the setpoint is counted invalid and the vehicle holds);
* the offboard-loss failsafe: armed in OFFBOARD with no setpoint for COM_OF_LOSS_T, the
  vehicle flies COM_OBL_RC_ACT, whose manual modes (0-2) need RC this stand-in does not
  have, so NAV_RCL_ACT's action instead (Return by default, as PX4 SITL did); re-evaluated
  every step, as commander's mode fallback is, so a resumed stream gives OFFBOARD back;
* the vehicle: kinematic. A position axis is flown at 1 m/s per metre of error, a velocity
  axis as commanded (speeds clipped to 12 m/s horizontally, 3 up, 1.5 down); HOLD stops, LAND
  descends at 0.7 m/s, RTL flies home horizontally at 2 m/s then lands (PX4's first climbs to
  its return altitude); the ground is at ``ground_z`` (the local NED z of the ground, which
  need not be 0).

Out of scope: missions, NAV_TAKEOFF, RC, the estimator, MAVLink FTP, parameter writes, PX4's
SIH stall when OFFBOARD is chosen while disarmed with no stream (fly never does that).
"""

from __future__ import annotations

import contextlib
import math
import select
import socket
import struct
import threading
import time
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

M = mavlink
AUTO, OFFBOARD_MAIN = 4, 6


def mode(main: int, sub: int = 0) -> int:
    return main << 16 | sub << 24


LOITER, RTL, LAND, OFFBOARD = mode(AUTO, 3), mode(AUTO, 5), mode(AUTO, 6), mode(OFFBOARD_MAIN)
NAMES = {LOITER: "AUTO.LOITER", RTL: "AUTO.RTL", LAND: "AUTO.LAND", OFFBOARD: "OFFBOARD"}
PREVENTS_ARMING = {LAND, RTL}
UNSIGNED_OK = {M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_RADIO_STATUS,
               M.MAVLINK_MSG_ID_ADSB_VEHICLE, M.MAVLINK_MSG_ID_COLLISION}
INT, REAL = M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_REAL32
DEFAULT_PARAMS: dict[str, tuple[float, int]] = {
    "COM_OF_LOSS_T": (1.0, REAL), "COM_OBL_RC_ACT": (0, INT), "NAV_RCL_ACT": (2, INT),
    "COM_DISARM_LAND": (2.0, REAL), "COM_DISARM_PRFLT": (10.0, REAL),
    "MPC_LAND_SPEED": (0.7, REAL), "MAV_SYS_ID": (1, INT)}
# COM_OBL_RC_ACT 3-5, NAV_RCL_ACT 1-3 and 7: the mode flown; None: disarm (Terminate, Disarm)
OBL_ACTION = {3: RTL, 4: LAND, 5: LOITER, 6: None, 7: None}
RCL_ACTION = {1: LOITER, 2: RTL, 3: LAND, 5: None, 6: None, 7: LOITER}
STEP_S = 0.01
RATES = {"HEARTBEAT": 1.0, "LOCAL_POSITION_NED": 30.0, "EXTENDED_SYS_STATE": 5.0}


class _Out:
    """pymavlink's codec writes through ``file.write``: here, one datagram to the partner."""

    def __init__(self, standin: PX4StandIn) -> None:
        self.standin = standin

    def write(self, buf: bytes) -> None:
        peer = self.standin.partner or self.standin.remote
        if peer is not None:
            with contextlib.suppress(OSError):  # nobody listening yet: lost, as on the air
                self.standin.sock.sendto(buf, peer)


class PX4StandIn:
    """PX4 as the far end of fly's offboard link; ``start()`` runs it in a thread."""

    def __init__(self, remote_port: int | None = None, key: bytes | None = None,
                 params: dict[str, float] | None = None, ground_z: float = 0.0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port: int = self.sock.getsockname()[1]
        self.remote = ("127.0.0.1", remote_port) if remote_port else None
        self.partner: tuple[str, int] | None = None  # the first sender: PX4 locks onto it
        self.mav = M.MAVLink(_Out(self), srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        if key is not None:
            s = self.mav.signing
            s.secret_key, s.sign_outgoing, s.link_id = key, True, 0
            s.timestamp = int((time.time() - 1420070400) * 1e5)
            s.allow_unsigned_callback = lambda mav, msg_id: msg_id in UNSIGNED_OK
        self.params = dict(DEFAULT_PARAMS)
        for name, value in (params or {}).items():
            self.params[name] = (value, self.params.get(name, (0, REAL))[1])
        self.ground_z = ground_z
        self.pos = [0.0, 0.0, ground_z]
        self.vel = [0.0, 0.0, 0.0]
        self.armed = False
        self.user_mode = LOITER  # what was asked for; ``nav`` is what is flown (a failsafe)
        self.after_disarm = LOITER
        self.nav = LOITER
        self.landed = True
        self.took_off = False
        self.armed_at = self.landed_at = 0.0
        self.offboard_at = -math.inf  # the last valid setpoint: PX4's offboard_control_mode
        self.sp: tuple[list[float], list[float]] | None = None  # position, velocity (NaN: not)
        self.setpoints: list[tuple[float, int, float, float, float]] = []  # t, mask, z, vx, vy
        self.invalid = 0  # setpoints PX4's position controller would not fly
        self.unsupported_frames = 0
        self.acks: list[tuple[int, int]] = []  # (command, result), as answered
        self.events: list[tuple[float, str]] = []  # (monotonic time, what happened)
        self.dropped_unsigned = 0
        self._due = {name: 0.0 for name in RATES}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- the outside ---------------------------------------------------------------------

    def start(self) -> PX4StandIn:
        self._thread = threading.Thread(target=self.run, daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self.sock.close()

    def __enter__(self) -> PX4StandIn:
        return self.start()

    def __exit__(self, *_: Any) -> None:
        self.close()

    def param(self, name: str) -> float:
        return self.params[name][0]

    def happened(self, what: str) -> float | None:
        """When ``what`` first happened (an event's text), or None."""
        return next((t for t, e in self.events if e == what), None)

    def run(self) -> None:
        last = time.monotonic()
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self.sock], [], [], STEP_S)
            except (OSError, ValueError):
                return
            if ready:
                self._receive()
            now = time.monotonic()
            if now - last >= STEP_S:
                self._step(now, now - last)
                last = now
            self._telemetry(now)

    # -- receiving ------------------------------------------------------------------------

    def _receive(self) -> None:
        for _ in range(64):
            try:
                data, sender = self.sock.recvfrom(65536)
            except (BlockingIOError, OSError):
                return
            if self.partner is None:
                self.partner = sender
            elif sender != self.partner:
                continue
            for m in self.mav.parse_buffer(data) or ():
                if m.get_type() == "BAD_DATA":
                    self.dropped_unsigned += "signature" in getattr(m, "reason", "").lower()
                    continue
                self._handle(m)

    def _handle(self, m: Any) -> None:
        t = m.get_type()
        if t == "COMMAND_LONG" and m.target_system in (0, 1) and m.target_component in (0, 1):
            result = self._command(m.command, [m.param1, m.param2, m.param3, m.param4,
                                               m.param5, m.param6, m.param7])
            self.acks.append((m.command, result))
            self.mav.command_ack_send(m.command, result)
        elif t == "SET_POSITION_TARGET_LOCAL_NED" and m.target_system in (0, 1) \
                and m.target_component in (0, 1):
            self._setpoint(m)
        elif t == "PARAM_REQUEST_READ" and m.target_system in (0, 1):
            name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
            names = list(self.params)
            name = names[m.param_index] if 0 <= m.param_index < len(names) else name
            if name in self.params:
                value, kind = self.params[name]
                raw = struct.unpack("<f", struct.pack("<i", int(value)))[0] if kind == INT \
                    else float(value)
                self.mav.param_value_send(name.encode(), raw, kind, len(names),
                                          names.index(name))

    def _command(self, cmd: int, p: list[float]) -> int:
        now = time.monotonic()
        if cmd == M.MAV_CMD_DO_SET_MODE:
            if any(p[3:7]):
                return M.MAV_RESULT_DENIED
            if not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return M.MAV_RESULT_DENIED
            want = mode(int(p[1]), int(p[2]) if int(p[1]) == AUTO else 0)
            if want not in NAMES:
                return M.MAV_RESULT_TEMPORARILY_REJECTED
            if self.armed and want == OFFBOARD and not self._fresh(now):
                return M.MAV_RESULT_TEMPORARILY_REJECTED
            self._set_user_mode(want, now)
            return M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if round(p[0]) == 1:
                if self.armed:
                    return M.MAV_RESULT_ACCEPTED
                if self.user_mode in PREVENTS_ARMING or \
                        (self.user_mode == OFFBOARD and not self._fresh(now)):
                    self.events.append((now, "arming refused"))
                    return M.MAV_RESULT_TEMPORARILY_REJECTED
                self.armed, self.armed_at, self.took_off = True, now, False
                self.events.append((now, "armed"))
                return M.MAV_RESULT_ACCEPTED
            if round(p[0]) == 0:
                if self.landed or round(p[1]) == 21196:
                    self._disarm(now, "disarmed by command")
                    return M.MAV_RESULT_ACCEPTED
                return M.MAV_RESULT_TEMPORARILY_REJECTED
            return M.MAV_RESULT_DENIED
        if cmd == M.MAV_CMD_REQUEST_MESSAGE:
            sent = {M.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
                    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position,
                    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state}.get(int(p[0]))
            if sent is None:
                return M.MAV_RESULT_DENIED
            sent(now)
            return M.MAV_RESULT_ACCEPTED
        if cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return M.MAV_RESULT_ACCEPTED
        return M.MAV_RESULT_UNSUPPORTED

    def _setpoint(self, m: Any) -> None:
        now = time.monotonic()
        if m.coordinate_frame != M.MAV_FRAME_LOCAL_NED:
            self.unsupported_frames += 1  # PX4 also takes BODY_NED; fly never sends it
            return
        mask = m.type_mask
        pos = [math.nan if mask & bit else v for bit, v in ((1, m.x), (2, m.y), (4, m.z))]
        vel = [math.nan if mask & bit else v for bit, v in ((8, m.vx), (16, m.vy), (32, m.vz))]
        acc = [math.nan if mask & bit else v
               for bit, v in ((64, m.afx), (128, m.afy), (256, m.afz))]
        if all(math.isnan(v) for v in (*pos, *vel, *acc)):
            return  # "SET_POSITION_TARGET_LOCAL_NED invalid": not a proof of life
        self.offboard_at = now
        self.setpoints.append((now, mask, m.z, m.vx, m.vy))
        if self.nav == OFFBOARD:  # vehicle_status.accepts_offboard_setpoints
            self.sp = (pos, vel)

    # -- commander and the vehicle --------------------------------------------------------

    def _fresh(self, now: float) -> bool:
        return now - self.offboard_at < self.param("COM_OF_LOSS_T")

    def _set_user_mode(self, want: int, now: float) -> None:
        self.user_mode = want
        if want not in PREVENTS_ARMING:
            self.after_disarm = want
        if want != OFFBOARD:
            self.sp = None

    def _disarm(self, now: float, why: str) -> None:
        self.armed = False
        self.events.append((now, why))
        self.user_mode = self.after_disarm
        self.sp = None

    def _failsafe_mode(self) -> int | None:
        act = int(self.param("COM_OBL_RC_ACT"))
        if act in OBL_ACTION:
            return OBL_ACTION[act]
        return RCL_ACTION.get(int(self.param("NAV_RCL_ACT")), RTL)  # no RC: RC-loss action

    def _step(self, now: float, dt: float) -> None:
        nav = self.user_mode
        if self.armed and nav == OFFBOARD and not self._fresh(now):
            nav = self._failsafe_mode()
            if nav is None:
                self._disarm(now, "disarmed by failsafe")
                nav = self.user_mode
        if nav != self.nav:
            self.events.append((now, NAMES.get(nav, hex(nav))))
            if nav == OFFBOARD:
                self.sp = None  # setpoints are taken from the next one on
        self.nav = nav
        cmd = self._commanded() if self.armed else [0.0, 0.0, 0.0]
        on_ground = self.pos[2] >= self.ground_z - 1e-3
        if on_ground and cmd[2] >= 0:
            cmd = [0.0, 0.0, 0.0]
        self.vel = cmd
        for i in range(3):
            self.pos[i] += cmd[i] * dt
        self.pos[2] = min(self.pos[2], self.ground_z)
        landed = self.pos[2] >= self.ground_z - 1e-3 and cmd[2] >= 0
        if self.landed and not landed:
            self.took_off = True
            self.events.append((now, "took off"))
        if landed and not self.landed:
            self.landed_at = now
            self.events.append((now, "landed"))
        self.landed = landed
        if self.armed and self.landed:
            if self.took_off and now - self.landed_at > self.param("COM_DISARM_LAND"):
                self._disarm(now, "disarmed by landing")
            elif not self.took_off and now - self.armed_at > self.param("COM_DISARM_PRFLT"):
                self._disarm(now, "disarmed before take-off")

    def _commanded(self) -> list[float]:
        """The velocity the vehicle flies in its mode now (NED, m/s)."""
        if self.nav == OFFBOARD and self.sp is not None:
            pos, vel = self.sp
            ok = all(not (math.isnan(pos[i]) and math.isnan(vel[i])) for i in range(3)) \
                and math.isnan(pos[0]) == math.isnan(pos[1]) \
                and math.isnan(vel[0]) == math.isnan(vel[1])
            if not ok:
                self.invalid += 1
                return [0.0, 0.0, 0.0]
            out = []
            for i in range(3):
                v = 0.0 if math.isnan(vel[i]) else vel[i]
                if not math.isnan(pos[i]):
                    v += pos[i] - self.pos[i]  # P gain 1/s, velocity as feed-forward
                out.append(v)
            speed = math.hypot(out[0], out[1])
            if speed > 12.0:
                out[0], out[1] = out[0] * 12.0 / speed, out[1] * 12.0 / speed
            out[2] = min(max(out[2], -3.0), 1.5)
            return out
        if self.nav == LAND:
            return [0.0, 0.0, self.param("MPC_LAND_SPEED")]
        if self.nav == RTL:
            d = math.hypot(self.pos[0], self.pos[1])
            if d < 0.3:
                return [0.0, 0.0, self.param("MPC_LAND_SPEED")]
            s = min(2.0, d) / d
            return [-self.pos[0] * s, -self.pos[1] * s, 0.0]
        return [0.0, 0.0, 0.0]  # LOITER, or OFFBOARD before its first setpoint: hold

    # -- telemetry ------------------------------------------------------------------------

    def _telemetry(self, now: float) -> None:
        for name, send in (("HEARTBEAT", self._heartbeat),
                           ("LOCAL_POSITION_NED", self._local_position),
                           ("EXTENDED_SYS_STATE", self._extended_sys_state)):
            if now >= self._due[name]:
                self._due[name] = now + 1.0 / RATES[name]
                send(now)

    def _heartbeat(self, now: float) -> None:
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
        if self.nav >> 16 & 0xFF == AUTO:
            base |= M.MAV_MODE_FLAG_GUIDED_ENABLED | M.MAV_MODE_FLAG_AUTO_ENABLED
        if self.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        self.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base, self.nav,
                                M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY)

    def _local_position(self, now: float) -> None:
        self.mav.local_position_ned_send(int(now * 1000) & 0xFFFFFFFF, *self.pos, *self.vel)

    def _extended_sys_state(self, now: float) -> None:
        state = (M.MAV_LANDED_STATE_ON_GROUND if self.landed or not self.armed else
                 M.MAV_LANDED_STATE_LANDING if self.nav == LAND else M.MAV_LANDED_STATE_IN_AIR)
        self.mav.extended_sys_state_send(M.MAV_VTOL_STATE_MC, state)
