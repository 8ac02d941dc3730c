"""A scripted QGroundControl: the first minute of QGC's connection to an ArduPilot vehicle.

QGroundControl is the ground station most users will point at this autopilot, and it is the
least forgiving client we know: it runs a fixed connect sequence
(``src/Vehicle/InitialConnectStateMachine.cc``) in which every step waits on a wall-clock
timer, retries a fixed number of times, and then gives up quietly. A vehicle that answers late
or not at all does not fail QGC's connect, it makes it slow (tens of seconds) and leaves holes
in what the fly view shows. This module replays that sequence over a real MAVLink link with
QGC's own time-outs and retry counts, and records every retry, every time-out and every
telemetry item the fly view would show, so a test can hold the autopilot to what QGC really
needs rather than to what our own pymavlink scripts happen to tolerate.

Source: mavlink/qgroundcontrol master (commit 00d5b5e0, 2025) for ``Vehicle.cc``,
``FTPManager.{h,cc}``, ``PlanManager.{h,cc}``, ``APMFirmwarePlugin.cc``,
``VehicleLinkManager.h``, ``ComponentInformationManager.cc``; ``ParameterManager.{h,cc}`` from
the current-master code base (the FTP ``@PARAM/param.pck?withdefaults=1`` download with its
PARAM_REQUEST_LIST fall-back). Each constant below names the QGC symbol it copies.

Home position: QGC master asks ArduPilot for HOME_POSITION with MAV_CMD_SET_MESSAGE_INTERVAL
(1 s, in ``APMFirmwarePlugin::initializeStreamRates``, "ArduPilot only sends home position on
first boot and then when it arms"), not with MAV_CMD_GET_HOME_POSITION, which it no longer
sends; PROTOCOL_VERSION is not requested from ArduPilot (``_stateRequestProtocolVersion``).

Which clock: every QGC time-out is a ``QTimer``/``QElapsedTimer``/``QTime`` on the wall clock,
while the autopilot schedules telemetry on simulated time. Run the autopilot at speedup 1 for
this client: faster, a stream that is 1 Hz in simulated time arrives many times a wall second
and would hide a missing or slow stream from QGC's wall-clock watchdogs (the 10 s
BATTERY_STATUS/HOME_POSITION one in particular); slower, QGC's time-outs would fire on a
healthy vehicle.

Deliberate simplifications (none changes what is sent, when, or how often it is retried):
QGC's ``sendMessageMultiple`` repetition of REQUEST_DATA_STREAM is sent once (it is not a
retry: QGC repeats it whatever the answer); the maximum protocol version is taken as 200 once
the vehicle speaks MAVLink 2 (QGC's ``maxProtoVersion()`` gate on fence/rally); the
AVAILABLE_MODES request of ``StandardModes`` is only made with ``daily_build=True``, as in QGC,
where release builds skip it (``#ifdef DAILY_BUILD``).
"""

from __future__ import annotations

import math
import select
import struct
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink import mavutil

M = mavutil.mavlink

# --- QGC's constants, each with the symbol it copies -------------------------------------
QGC_SYSID = 255                      # MAVLinkProtocol default system id
QGC_COMPID = M.MAV_COMP_ID_MISSIONPLANNER  # MAVLinkProtocol::getComponentId() = 190
GCS_HEARTBEAT_S = 1.0                # MultiVehicleManager::kGCSHeartbeatRateMSecs = 1000
HEARTBEAT_LOST_S = 3.5               # VehicleLinkManager::_heartbeatMaxElpasedMSecs = 3500
COMMAND_ACK_TIMEOUT_S = 3.0          # Vehicle::_mavCommandAckTimeoutMSecs() = 3000
COMMAND_CHECK_PERIOD_S = 0.5         # Vehicle::_mavCommandResponseCheckTimeoutMSecs() = 500
COMMAND_MAX_TRIES = 3                # Vehicle::_mavCommandMaxRetryCount = 3
REQUEST_MESSAGE_WAIT_S = 1.0         # Vehicle::_waitForMavlinkMessageMessageReceivedHandler 1000 ms
FTP_ACK_TIMEOUT_S = 1.0              # FTPManager::_ackOrNakTimeoutMsecs = 1000
FTP_MAX_RETRY = 3                    # FTPManager::_maxRetry = 3
PARAM_LIST_TIMEOUT_S = 5.0           # ParameterManager::kParamRequestListTimeoutMs = 5000
PARAM_WAITING_TIMEOUT_S = 3.0        # ParameterManager _waitingParamTimeoutTimer 3000 ms
PARAM_LIST_MAX_RETRY = 4             # ParameterManager::kMaxInitialRequestListRetry = 4
PARAM_SINGLE_MAX_RETRY = 5           # ParameterManager::_maxInitialLoadRetrySingleParam = 5
PARAM_READ_ACK_S = 1.0               # ParameterManager::kWaitForParamValueAckMs = 1000
PARAM_READ_RETRIES = 2               # ParameterManager::kParamRequestReadRetryCount = 2
PARAM_BATCH_MAX = 10                 # ParameterManager::_fillIndexBatchQueue maxBatchSize = 10
PLAN_ACK_TIMEOUT_S = 1.5             # PlanManager::_ackTimeoutMilliseconds = 1500
PLAN_ITEM_TIMEOUT_S = 0.25           # PlanManager::_retryTimeoutMilliseconds = 250
PLAN_MAX_RETRY = 5                   # PlanManager::_maxRetryCount = 5
STREAM_WATCHDOG_S = 10               # APMFirmwarePlugin reinitStreamsTimeoutSecs = 10
PARAM_PCK = "@PARAM/param.pck?withdefaults=1"  # ParameterManager::_startParameterDownload

# APMMavlinkStreamRate.SettingsGroup.json defaults, sent by APMFirmwarePlugin::initializeStreamRates
APM_STREAM_RATES = (
    (M.MAV_DATA_STREAM_RAW_SENSORS, 2), (M.MAV_DATA_STREAM_EXTENDED_STATUS, 2),
    (M.MAV_DATA_STREAM_RC_CHANNELS, 2), (M.MAV_DATA_STREAM_POSITION, 3),
    (M.MAV_DATA_STREAM_EXTRA1, 10), (M.MAV_DATA_STREAM_EXTRA2, 10),
    (M.MAV_DATA_STREAM_EXTRA3, 3),
)
# common.xml ids missing from pymavlink's ardupilotmega dialect
MSG_COMPONENT_INFORMATION = 395
MSG_COMPONENT_METADATA = 397
MSG_AVAILABLE_MODES = 435

# MAVLink FTP (FTPManager / MAVLinkFTP.h): header seq u16, session u8, opcode u8, size u8,
# req_opcode u8, burst_complete u8, padding u8, offset u32; then 239 data bytes.
FTP_HEADER = struct.Struct("<HBBBBBBI")
FTP_DATA_MAX = 239
FTP_OPEN_RO, FTP_READ, FTP_BURST_READ, FTP_RESET_SESSIONS = 4, 5, 15, 2
FTP_ACK, FTP_NAK = 128, 129
FTP_ERR_EOF, FTP_ERR_FAIL_ERRNO = 6, 2
FTP_ERRORS = {0: "None", 1: "Fail", 2: "Fail Errorno", 3: "Invalid Data Size",
              4: "Invalid Session", 5: "No Sessions Available", 6: "EOF",
              7: "Unknown Command", 8: "File Already Exists", 9: "File Protected",
              10: "File Not Found"}  # MavlinkFTP::errorCodeToString

PLAN_TYPES = {M.MAV_MISSION_TYPE_MISSION: "mission", M.MAV_MISSION_TYPE_FENCE: "fence",
              M.MAV_MISSION_TYPE_RALLY: "rally"}


# --- what a run records ---------------------------------------------------------------------
@dataclass
class Event:
    """Something that happened, ``t`` wall seconds after the vehicle's first HEARTBEAT."""

    t: float
    what: str

    def __str__(self) -> str:
        return f"{self.t:7.3f}s  {self.what}"


@dataclass
class Step:
    """One state of QGC's InitialConnectStateMachine, with how long it took and how it ended."""

    name: str
    start: float
    end: float | None = None
    outcome: str = "running"

    @property
    def duration(self) -> float | None:
        return None if self.end is None else self.end - self.start


@dataclass
class QgcResult:
    """What QGC's first minute against a vehicle came to.

    ``connect_time_s``: first HEARTBEAT to the end of the connect sequence (parameters ready,
    mission, fence and rally loaded), the moment QGC's progress bar disappears. ``telemetry``:
    for each item the fly view shows, when it first had a valid value (None: never).
    """

    heartbeat: bool = False
    complete: bool = False
    connect_time_s: float | None = None
    duration_s: float = 0.0
    steps: list[Step] = field(default_factory=list)
    retries: list[Event] = field(default_factory=list)
    timeouts: list[Event] = field(default_factory=list)
    errors: list[Event] = field(default_factory=list)
    log: list[Event] = field(default_factory=list)
    telemetry: dict[str, float | None] = field(default_factory=dict)
    capabilities: int | None = None
    firmware: str | None = None
    param_source: str | None = None
    parameters: dict[str, float] = field(default_factory=dict)
    param_count_reported: int | None = None
    param_count_probe: int | None = None
    missing_params: list[int] = field(default_factory=list)
    plans: dict[str, int | None] = field(default_factory=dict)
    mission_items: list = field(default_factory=list)
    texts: list[tuple[int, str]] = field(default_factory=list)
    messages: Counter = field(default_factory=Counter)

    @property
    def parameters_complete(self) -> bool:
        """QGC's parametersReady with nothing missing, and as many as the vehicle says it has."""
        return (self.param_source is not None and not self.missing_params
                and self.param_count_reported is not None
                and len(self.parameters) == self.param_count_reported)

    def summary(self) -> str:
        """A readable transcript for failure messages and the benchmark."""
        lines = [f"heartbeat={self.heartbeat} complete={self.complete} "
                 f"connect_time={_fmt(self.connect_time_s)} s over {self.duration_s:.1f} s",
                 f"firmware={self.firmware} capabilities=0x{self.capabilities or 0:x} "
                 f"params={len(self.parameters)}/{self.param_count_reported} via "
                 f"{self.param_source} (probe {self.param_count_probe}) "
                 f"missing={self.missing_params[:10]} plans={self.plans}",
                 "steps:"]
        lines += [f"  {s.name:<26} {_fmt(s.duration)} s  {s.outcome}" for s in self.steps]
        lines.append("telemetry: " + ", ".join(f"{k}={_fmt(v)}" for k, v in
                                               self.telemetry.items()))
        for name, events in (("retries", self.retries), ("timeouts", self.timeouts),
                             ("errors", self.errors)):
            lines.append(f"{name} ({len(events)}):")
            lines += [f"  {e}" for e in events[:40]]
        lines.append("vehicle texts: " + "; ".join(t for _, t in self.texts[:20]))
        lines.append("messages received: " + ", ".join(
            f"{k}={v}" for k, v in sorted(self.messages.items())))
        return "\n".join(lines)


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


# --- the event loop: QGC's QTimers on the wall clock ----------------------------------------
class Timer:
    """A single-shot (or repeating) QTimer: ``start`` restarts it, ``stop`` cancels it."""

    def __init__(self, client: QgcClient, interval: float, callback: Callable[[], None],
                 repeat: bool = False) -> None:
        self.client, self.interval, self.callback, self.repeat = client, interval, callback, repeat
        self.deadline: float | None = None

    @property
    def active(self) -> bool:
        return self.deadline is not None

    def start(self, interval: float | None = None) -> None:
        if interval is not None:
            self.interval = interval
        self.deadline = self.client.clock() + self.interval
        self.client.timers.add(self)

    def stop(self) -> None:
        self.deadline = None
        self.client.timers.discard(self)


# --- Vehicle::sendMavCommand / requestMessage ----------------------------------------------
@dataclass
class _Command:
    compid: int
    command: int
    params: tuple[float, ...]
    name: str
    handler: Callable[[int, str | None], None] | None
    max_tries: int
    tries: int = 0
    sent_at: float = 0.0


class Commands:
    """Vehicle's command list: COMMAND_LONG, 3 s ACK time-out checked every 0.5 s, up to 3
    tries for the connect-time commands (``_sendMavCommandShouldRetry``), one for the rest."""

    RETRIED = frozenset({M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, M.MAV_CMD_REQUEST_MESSAGE,
                         M.MAV_CMD_PREFLIGHT_STORAGE, M.MAV_CMD_RUN_PREARM_CHECKS})
    DUPLICABLE = frozenset({M.MAV_CMD_DO_MOTOR_TEST, M.MAV_CMD_SET_MESSAGE_INTERVAL})

    def __init__(self, client: QgcClient) -> None:
        self.c = client
        self.pending: list[_Command] = []
        self.requests: dict[tuple[int, int], dict] = {}
        self.check = Timer(client, COMMAND_CHECK_PERIOD_S, self._check, repeat=True)
        self.check.start()

    def send(self, command: int, *params: float, name: str,
             handler: Callable[[int, str | None], None] | None = None,
             compid: int = M.MAV_COMP_ID_AUTOPILOT1) -> None:
        """Vehicle::_sendMavCommandWorker: refuse a duplicate, queue, send the first try."""
        if (any(p.compid == compid and p.command == command for p in self.pending)
                and command not in self.DUPLICABLE):
            self.c.error(f"{name}: refused, same command still waiting for its ACK")
            if handler:
                handler(M.MAV_RESULT_FAILED, "duplicate")
            return
        p = tuple(params) + (0.0,) * (7 - len(params))
        entry = _Command(compid, command, p, name, handler,
                         COMMAND_MAX_TRIES if command in self.RETRIED else 1)
        self.pending.append(entry)
        self._send(entry)

    def _send(self, e: _Command) -> None:
        e.tries += 1
        if e.tries > e.max_tries:
            self.pending.remove(e)
            self.c.timeout(f"{e.name}: no COMMAND_ACK after {e.max_tries} "
                           f"tr{'ies' if e.max_tries > 1 else 'y'} of "
                           f"{COMMAND_ACK_TIMEOUT_S:.0f} s")
            if e.handler:
                e.handler(M.MAV_RESULT_FAILED, "no response")
            return
        if e.tries > 1:
            self.c.retry(f"{e.name}: COMMAND_LONG again, try {e.tries}/{e.max_tries}")
        e.sent_at = self.c.clock()
        self.c.mav.command_long_send(self.c.target, e.compid, e.command, 0, *e.params)

    def _check(self) -> None:
        """Vehicle::_sendMavCommandResponseTimeoutCheck."""
        now = self.c.clock()
        for e in list(reversed(self.pending)):
            if now - e.sent_at > COMMAND_ACK_TIMEOUT_S:
                self._send(e)

    def on_ack(self, msg) -> None:
        """Vehicle::_handleCommandAck."""
        for e in self.pending:
            if e.compid == msg.get_srcComponent() and e.command == msg.command:
                break
        else:
            return
        if msg.result == M.MAV_RESULT_IN_PROGRESS:
            e.max_tries, e.sent_at = 1, self.c.clock()
            return
        self.pending.remove(e)
        self.c.note(f"COMMAND_ACK {e.name}: {_result(msg.result)}")
        if e.handler:
            e.handler(msg.result, None)

    def request_message(self, msgid: int, name: str,
                        handler: Callable[[bool, object, str | None], None],
                        *params: float) -> None:
        """Vehicle::requestMessage: MAV_CMD_REQUEST_MESSAGE, then the message within 1 s of
        the ACK (checked on every message received)."""
        key = (M.MAV_COMP_ID_AUTOPILOT1, msgid)
        info = {"handler": handler, "acked": False, "wait": None, "name": name}
        self.requests[key] = info

        def acked(result: int, failure: str | None) -> None:
            if key not in self.requests:
                return  # the message came first and already completed the request
            info["acked"] = True
            if result != M.MAV_RESULT_ACCEPTED:
                del self.requests[key]
                handler(False, None, failure or f"COMMAND_ACK {_result(result)}")
                return
            info["wait"] = self.c.clock()

        self.send(M.MAV_CMD_REQUEST_MESSAGE, float(msgid), *params,
                  name=f"REQUEST_MESSAGE({name})", handler=acked)

    def on_message(self, msg) -> None:
        """Vehicle::_waitForMavlinkMessageMessageReceivedHandler."""
        key = (msg.get_srcComponent(), msg.get_msgId())
        info = self.requests.pop(key, None)
        if info is not None:
            if not info["acked"]:
                self.pending[:] = [e for e in self.pending
                                   if not (e.compid == key[0]
                                           and e.command == M.MAV_CMD_REQUEST_MESSAGE)]
            info["handler"](True, msg, None)
            return
        now = self.c.clock()
        for k, i in list(self.requests.items()):
            if i["wait"] is not None and now - i["wait"] > REQUEST_MESSAGE_WAIT_S:
                del self.requests[k]
                self.c.timeout(f"REQUEST_MESSAGE({i['name']}): ACCEPTED but no message "
                               f"within {REQUEST_MESSAGE_WAIT_S:.0f} s")
                i["handler"](False, None, "message not received")
                return  # QGC handles one time-out per message received


def _result(result: int) -> str:
    return M.enums["MAV_RESULT"][result].name if result in M.enums["MAV_RESULT"] else str(result)


# --- FTPManager: download state machine ------------------------------------------------------
class Ftp:
    """FTPManager::download: OpenFileRO, BurstReadFile, fill missing blocks (ReadFile),
    ResetSessions; 1 s ACK/NAK time-out, 3 retries (none for OpenFileRO)."""

    def __init__(self, client: QgcClient) -> None:
        self.c = client
        self.expected_seq = 0  # FTPManager::_expectedIncomingSeqNumber, kept across downloads
        self.timer = Timer(client, FTP_ACK_TIMEOUT_S, self._timeout)
        self.state: str | None = None
        self.on_done: Callable[[bytes | None, str], None] | None = None
        self.on_progress: Callable[[float], None] | None = None

    def download(self, path: str, on_done: Callable[[bytes | None, str], None],
                 on_progress: Callable[[float], None]) -> bool:
        if self.state is not None:
            return False  # "Cannot download. Already in another operation"
        self.path, self.on_done, self.on_progress = path, on_done, on_progress
        self.session, self.size, self.offset, self.written, self.retry = 0, 0, 0, 0, 0
        self.data, self.missing = bytearray(), []
        self.state = "open"
        self.c.note(f"FTP OpenFileRO {path}")
        self._request(FTP_OPEN_RO, 0, path.encode())
        return True

    def _request(self, opcode: int, offset: int, data: bytes = b"", size: int | None = None,
                 session: int | None = None) -> None:
        """FTPManager::_sendRequestExpectAck: outgoing seq is one past the last incoming."""
        self.timer.start()
        seq = (self.expected_seq + 1) & 0xFFFF
        self.expected_seq = (self.expected_seq + 2) & 0xFFFF
        n = len(data) if size is None else size
        payload = FTP_HEADER.pack(seq, self.session if session is None else session, opcode,
                                  n, 0, 0, 0, offset) + data.ljust(FTP_DATA_MAX, b"\0")
        self.c.mav.file_transfer_protocol_send(0, self.c.target, M.MAV_COMP_ID_AUTOPILOT1,
                                               list(payload))

    def _burst(self, first: bool) -> None:
        if first:
            self.retry = 0
        else:
            self.expected_seq = (self.expected_seq - 2) & 0xFFFF  # same seq as last request
        self._request(FTP_BURST_READ, self.offset, size=FTP_DATA_MAX)

    def _fill(self, first: bool) -> None:
        if not self.missing:
            self._advance("reset")  # checksize false: no size check (the @PARAM file)
            return
        ofs, n = self.missing[0]
        if first:
            self.retry = 0
        else:
            self.expected_seq = (self.expected_seq - 2) & 0xFFFF
        self.offset = ofs
        self._request(FTP_READ, ofs, size=min(FTP_DATA_MAX, n))

    def _advance(self, state: str) -> None:
        self.state = state
        if state == "burst":
            self._burst(True)
        elif state == "fill":
            self._fill(True)
        elif state == "reset":
            self._request(FTP_RESET_SESSIONS, 0, session=0)

    def _complete(self, error: str) -> None:
        """FTPManager::_downloadComplete."""
        self.timer.stop()
        self.state = None
        done, self.on_done = self.on_done, None
        if done:
            done(bytes(self.data) if not error else None, error)

    def _timeout(self) -> None:
        if self.state == "open":
            self.c.timeout(f"FTP OpenFileRO {self.path}: no ACK/NAK within "
                           f"{FTP_ACK_TIMEOUT_S:.0f} s")
            self._complete("Download failed")
        elif self.state in ("burst", "fill"):
            self.retry += 1
            if self.retry > FTP_MAX_RETRY:
                self.c.timeout(f"FTP {self.state} at offset {self.offset}: retries exceeded")
                self._complete("Download failed")
            else:
                self.c.retry(f"FTP {self.state} read at offset {self.offset} again, "
                             f"retry {self.retry}")
                (self._burst if self.state == "burst" else self._fill)(False)
        elif self.state == "reset":
            self.c.timeout("FTP ResetSessions: no ACK within 1 s")
            self._complete("")

    def on_message(self, msg) -> None:
        """FTPManager::_mavlinkMessageReceived and the state's AckOrNak handler."""
        if self.state is None or msg.target_system != QGC_SYSID:
            return
        raw = bytes(msg.payload)
        seq, session, opcode, size, req_opcode, burst_complete, _, offset = \
            FTP_HEADER.unpack_from(raw)
        data = raw[FTP_HEADER.size:FTP_HEADER.size + size]
        if ((self.expected_seq - 1 - seq) & 0xFFFF) < 0x7FFF:
            return  # an old or reordered packet
        nak = _ftp_error(data) if opcode == FTP_NAK else None
        if self.state == "open":
            if req_opcode != FTP_OPEN_RO or seq != self.expected_seq:
                return
            self.timer.stop()
            if opcode == FTP_ACK:
                if size != 4:
                    self._complete("Download failed")
                    return
                self.session, self.size = session, struct.unpack("<I", data[:4])[0]
                self.c.note(f"FTP open ACK: session {session}, size {self.size}")
                self._advance("burst")
            elif opcode == FTP_NAK:
                self.c.note(f"FTP open NAK: {nak}")
                self._complete(f"Download failed: {nak}")
        elif self.state == "burst":
            if req_opcode != FTP_BURST_READ or session != self.session:
                return
            self.timer.stop()
            if opcode == FTP_ACK:
                if seq < self.expected_seq:
                    return
                if offset != self.offset:
                    if offset > self.offset:
                        self.missing.append((self.offset, offset - self.offset))
                    else:
                        self.timer.start()
                        return
                self._write(offset, data)
                self.offset = offset + size
                if burst_complete:
                    self.expected_seq = seq
                    self._burst(True)
                else:
                    self.expected_seq = (seq + 1) & 0xFFFF
                    self.timer.start()
                self._progress()
            elif opcode == FTP_NAK:
                if data[:1] == bytes([FTP_ERR_EOF]):
                    if seq != self.expected_seq:
                        self.expected_seq = seq
                        self._burst(True)
                    else:
                        self._advance("fill")
                else:
                    self._complete("Download failed")
        elif self.state == "fill":
            if req_opcode != FTP_READ or seq != self.expected_seq or session != self.session:
                return
            self.timer.stop()
            if opcode == FTP_ACK:
                if offset != self.offset:
                    self.retry += 1
                    if self.retry > FTP_MAX_RETRY:
                        self._complete("Download failed")
                    else:
                        self.c.retry(f"FTP read at offset {self.offset}: wrong offset, again")
                        self._fill(False)
                    return
                self._write(offset, data)
                ofs, n = self.missing[0]
                ofs, n = ofs + size, n - size
                if n <= 0:
                    self.missing.pop(0)
                else:
                    self.missing[0] = (ofs, n)
                self._fill(True)
                self._progress()
            elif opcode == FTP_NAK:
                if data[:1] == bytes([FTP_ERR_EOF]):
                    self._advance("reset")
                else:
                    self._complete("Download failed")
        elif self.state == "reset":
            if req_opcode != FTP_RESET_SESSIONS or seq != self.expected_seq:
                return
            self.timer.stop()
            self._complete("")

    def _write(self, offset: int, data: bytes) -> None:
        if len(self.data) < offset + len(data):
            self.data.extend(b"\0" * (offset + len(data) - len(self.data)))
        self.data[offset:offset + len(data)] = data
        self.written += len(data)

    def _progress(self) -> None:
        if self.size and self.on_progress:
            self.on_progress(self.written / self.size)


def _ftp_error(data: bytes) -> str:
    """FTPManager::_errorMsgFromNak."""
    if not data:
        return "Invalid Nak format"
    if data[0] == FTP_ERR_FAIL_ERRNO:
        return f"errno {data[1]}" if len(data) == 2 else "Invalid Nak format"
    return FTP_ERRORS.get(data[0], "Unknown Error") if len(data) == 1 else "Invalid Nak format"


def parse_param_pck(data: bytes) -> tuple[list[tuple[str, float]], int] | None:
    """ParameterManager::_parseParamFile: ArduPilot's packed parameter file, or None if QGC
    would reject it (bad magic, num_params != total_params, truncated, count mismatch)."""
    if len(data) < 6:
        return None
    magic, num, total = struct.unpack_from("<HHH", data)
    if magic not in (0x671B, 0x671C) or num != total:
        return None
    sizes = {1: ("<b", 1), 2: ("<h", 2), 3: ("<i", 4), 4: ("<f", 4)}
    out: list[tuple[str, float]] = []
    pos, name = 6, b""
    while True:
        while pos < len(data) and data[pos] == 0:  # padding
            pos += 1
        if pos >= len(data):
            return (out, num) if len(out) == num else None
        ptype, flags = data[pos] & 0x0F, data[pos] >> 4
        if pos + 1 >= len(data) or ptype not in sizes:
            return None
        name_len, common = (data[pos + 1] >> 4) + 1, data[pos + 1] & 0x0F
        pos += 2
        if name_len + common > 16 or pos + name_len > len(data):
            return None
        name = name[:common] + data[pos:pos + name_len]
        pos += name_len
        fmt, n = sizes[ptype]
        count = 2 if flags & 1 else 1
        if pos + n * count > len(data):
            return None
        value = struct.unpack_from(fmt, data, pos)[0]
        pos += n * count
        out.append((name.decode("ascii", "replace"), float(value)))
        if len(out) > num:
            return None


# --- ParameterManager ----------------------------------------------------------------------
class Parameters:
    """ParameterManager's initial load on ArduPilot: FTP first, PARAM_REQUEST_LIST after."""

    def __init__(self, client: QgcClient, on_ready: Callable[[], None]) -> None:
        self.c, self.on_ready = client, on_ready
        self.tryftp = True                      # _tryftp(vehicle->apmFirmware())
        self.retry_count = 0                    # _initialRequestRetryCount
        self.load_progress = 0.0
        self.initial_load_complete = False
        self.values: dict[str, float] = {}
        self.count: int | None = None           # _paramCountMap[1]
        self.waiting: dict[int, int] | None = None  # _waitingReadParamIndexMap[1]: idx -> retries
        self.failed: list[int] = []
        self.batch_active = False
        self.batch: list[int] = []
        self.waiting_for_default = False
        self.reads: dict[int, dict] = {}
        self.waiting_on = ""                    # what the 5 s timer is waiting for
        self.list_timer = Timer(client, PARAM_LIST_TIMEOUT_S, self._list_timeout)
        self.wait_timer = Timer(client, PARAM_WAITING_TIMEOUT_S, self._waiting_timeout)

    def start(self) -> None:
        """ParameterManager::_startParameterDownload(MAV_COMP_ID_ALL)."""
        self.waiting_on = "FTP" if self.tryftp else "PARAM_REQUEST_LIST"
        if self.tryftp:
            if not self.initial_load_complete:
                self.list_timer.start()
            self.wait_timer.stop()
            if not self.c.ftp.download(PARAM_PCK, self._ftp_done, self._ftp_progress):
                self.c.error("FTPManager::download refused: another FTP operation running")
            return
        if not self.initial_load_complete:
            self.list_timer.start()
        if self.waiting is not None and self.count is not None:
            self.waiting = dict.fromkeys(range(self.count), 0)
        self.c.note("PARAM_REQUEST_LIST")
        self.c.source = "PARAM_REQUEST_LIST"
        self.c.mav.param_request_list_send(self.c.target, 0)

    def _ftp_progress(self, progress: float) -> None:
        self.load_progress = progress
        if progress > 0.001:
            self.list_timer.stop()

    def _ftp_done(self, data: bytes | None, error: str) -> None:
        """ParameterManager::_ftpDownloadComplete."""
        fallback, immediate = True, False
        if not error:
            parsed = parse_param_pck(data or b"")
            if parsed is not None:
                params, num = parsed
                self.values = dict(params)
                self.count, self.waiting = num, {}
                self.c.source = "FTP " + PARAM_PCK
                self.c.note(f"param.pck parsed: {num} parameters")
                self._check_complete()
                self.load_progress = 0.0
                return
            self.c.error("param.pck rejected by QGC's parser (_parseParamFile)")
        elif "File Not Found" in error:
            immediate = self.retry_count == 0
        elif 0.0001 < self.load_progress < 0.01:
            self.c.error("FTP parameter download too slow, falling back")
        elif self.retry_count == 1:
            self.c.error(f"FTP parameter download failed twice ({error}), falling back to "
                         "PARAM_REQUEST_LIST")
        else:
            self.c.error(f"FTP parameter download failed ({error}), will retry")
            fallback = False
        if fallback:
            self.tryftp, self.retry_count = False, 0
            if immediate:
                self._list_timeout(expired=False)
                return
            self.waiting_on = "the FTP failure; PARAM_REQUEST_LIST only when it expires"
        self.list_timer.start()

    def _list_timeout(self, expired: bool = True) -> None:
        """ParameterManager::_paramRequestListTimeout."""
        how = "FTP" if self.tryftp else "PARAM_REQUEST_LIST"
        if expired:
            self.c.timeout(f"parameters: {PARAM_LIST_TIMEOUT_S:.0f} s timer expired, waiting "
                           f"on {self.waiting_on}")
        self.retry_count += 1
        if self.retry_count <= PARAM_LIST_MAX_RETRY:
            if expired:
                self.c.retry(f"parameters requested again ({how}), retry {self.retry_count}")
            self.start()
            return
        self.c.error("Vehicle did not respond to request for parameters")

    def on_message(self, msg) -> None:
        """ParameterManager::mavlinkMessageReceived / _handleParamValue."""
        if msg.get_type() != "PARAM_VALUE":
            return
        compid = msg.get_srcComponent()
        if self.tryftp and compid == M.MAV_COMP_ID_AUTOPILOT1 and not self.initial_load_complete:
            return  # QGC ignores the autopilot's PARAM_VALUEs while it tries FTP
        if compid != M.MAV_COMP_ID_AUTOPILOT1:
            return
        index = msg.param_index
        read = self.reads.pop(index, None)
        if read is not None:
            read["timer"].stop()
        if index == 65535 and self.list_timer.active:
            return  # "Disregarding unrequested param prior to initial list response"
        self.list_timer.stop()
        self.wait_timer.stop()
        if self.count is None:
            self.count = msg.param_count
            self.c.result.param_count_reported = msg.param_count
        if self.waiting is None:
            self.waiting = dict.fromkeys(range(msg.param_count), 0)
        if index in self.waiting:
            del self.waiting[index]
            if index in self.batch:
                self.batch.remove(index)
            self._fill_batch(False)
        if self.waiting or M.MAV_COMP_ID_AUTOPILOT1 not in self._components():
            self.wait_timer.start()
        self.values[msg.param_id] = msg.param_value
        self._check_complete()

    def _components(self) -> set[int]:
        return {M.MAV_COMP_ID_AUTOPILOT1} if self.values else set()

    def _fill_batch(self, on_timeout: bool) -> bool:
        """ParameterManager::_fillIndexBatchQueue: re-request missing indices, 5 tries each."""
        if not self.batch_active or self.waiting is None:
            return False
        if on_timeout:
            self.batch.clear()
        for index in sorted(self.waiting):
            if index in self.batch:
                continue
            if len(self.batch) > PARAM_BATCH_MAX:
                break
            self.waiting[index] += 1
            if self.waiting[index] > PARAM_SINGLE_MAX_RETRY:
                self.failed.append(index)
                del self.waiting[index]
                self.c.timeout(f"parameter index {index}: gave up after "
                               f"{PARAM_SINGLE_MAX_RETRY} re-requests")
            else:
                self.batch.append(index)
                self.c.retry(f"PARAM_REQUEST_READ index {index} (missing after the list), "
                             f"re-request {self.waiting[index]}")
                self._read(index)
        return bool(self.batch)

    def _read(self, index: int) -> None:
        """ParameterManager::_mavlinkParamRequestRead: 1 s wait, 2 retries."""
        entry = self.reads.get(index) or {"tries": 0}
        entry["tries"] += 1
        if "timer" not in entry:
            entry["timer"] = Timer(self.c, PARAM_READ_ACK_S, lambda: self._read_timeout(index))
        self.reads[index] = entry
        entry["timer"].start()
        self.c.mav.param_request_read_send(self.c.target, M.MAV_COMP_ID_AUTOPILOT1, b"", index)

    def _read_timeout(self, index: int) -> None:
        entry = self.reads.get(index)
        if entry is None:
            return
        if entry["tries"] > PARAM_READ_RETRIES:
            del self.reads[index]
            self.c.timeout(f"PARAM_REQUEST_READ index {index}: no PARAM_VALUE")
            return
        self.c.retry(f"PARAM_REQUEST_READ index {index} again")
        self._read(index)

    def _waiting_timeout(self) -> None:
        """ParameterManager::_waitingParamTimeout."""
        missing = len(self.waiting or {})
        self.c.timeout(f"parameters: {PARAM_WAITING_TIMEOUT_S:.0f} s without a PARAM_VALUE, "
                       f"{missing} of {self.count} still missing")
        self.batch_active = True
        requested = self._fill_batch(True)
        if not requested and not self.waiting_for_default and not self._components():
            self.wait_timer.start()
            self.waiting_for_default = True
            return
        self.waiting_for_default = False
        self._check_complete()
        if requested:
            self.wait_timer.start()

    def _check_complete(self) -> None:
        """ParameterManager::_checkInitialLoadComplete."""
        if self.initial_load_complete or self.waiting or not self._components():
            return
        self.initial_load_complete = True
        self.on_ready()


# --- PlanManager ----------------------------------------------------------------------------
class Plan:
    """PlanManager::loadFromVehicle for one MAV_MISSION_TYPE: MISSION_REQUEST_LIST (1.5 s
    ACK time-out), MISSION_REQUEST_INT per item (0.25 s), MISSION_ACK; 5 retries."""

    def __init__(self, client: QgcClient, mission_type: int,
                 on_done: Callable[[bool], None]) -> None:
        self.c, self.type, self.on_done = client, mission_type, on_done
        self.name = PLAN_TYPES[mission_type]
        self.expected: str | None = None
        self.retries = 0
        self.items: list = []
        self.to_read: list[int] = []
        self.count: int | None = None
        self.timer = Timer(client, PLAN_ACK_TIMEOUT_S, self._timeout)

    def load(self) -> None:
        self.retries = 0
        self._request_list()

    def _request_list(self) -> None:
        self.to_read, self.items = [], []
        self.c.mav.mission_request_list_send(self.c.target, M.MAV_COMP_ID_AUTOPILOT1, self.type)
        self._expect("count")

    def _expect(self, what: str) -> None:
        self.expected = what
        self.timer.start(PLAN_ITEM_TIMEOUT_S if what == "item" else PLAN_ACK_TIMEOUT_S)

    def _request_item(self) -> None:
        self.c.mav.mission_request_int_send(self.c.target, M.MAV_COMP_ID_AUTOPILOT1,
                                            self.to_read[0], self.type)
        self._expect("item")

    def _timeout(self) -> None:
        """PlanManager::_ackTimeout."""
        listing = self.expected == "count"
        what = "MISSION_COUNT" if listing else "MISSION_ITEM_INT"
        wait = PLAN_ACK_TIMEOUT_S if listing else PLAN_ITEM_TIMEOUT_S
        self.c.timeout(f"{self.name}: no {what} within {wait} s")
        if self.retries > PLAN_MAX_RETRY:
            failed = "Mission request list" if listing else "Mission read"
            self.c.error(f"{self.name}: {failed} failed, maximum retries exceeded.")
            self._finish(False)
            return
        self.retries += 1
        again = "MISSION_REQUEST_LIST" if listing else "MISSION_REQUEST_INT"
        self.c.retry(f"{self.name}: {again} again, retry {self.retries}")
        if listing:
            self._request_list()
        else:
            self._request_item()

    def _finish(self, ok: bool) -> None:
        self.timer.stop()
        self.expected = None
        self.on_done(ok)

    def _complete(self) -> None:
        """PlanManager::_readTransactionComplete: MISSION_ACK(ACCEPTED) to the vehicle."""
        self.c.mav.mission_ack_send(self.c.target, M.MAV_COMP_ID_AUTOPILOT1,
                                    M.MAV_MISSION_ACCEPTED, self.type)
        self._finish(True)

    def on_message(self, msg) -> None:
        """PlanManager::_mavlinkMessageReceived (only while a transaction is in progress)."""
        if self.expected is None:
            return
        kind = msg.get_type()
        if getattr(msg, "mission_type", 0) != self.type and kind in (
                "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ACK"):
            return
        if kind == "MISSION_COUNT":
            if self.expected != "count":
                return
            self.timer.stop()
            self.retries, self.count = 0, msg.count
            self.c.note(f"{self.name}: MISSION_COUNT {msg.count}")
            if msg.count == 0:
                self._complete()
            else:
                self.to_read = list(range(msg.count))
                self._request_item()
        elif kind == "MISSION_ITEM_INT":
            if self.expected != "item" or msg.seq not in self.to_read:
                if self.expected == "item":
                    self._expect("item")
                return
            self.timer.stop()
            self.to_read.remove(msg.seq)
            self.items.append(msg)
            self.retries = 0
            if self.to_read:
                self._request_item()
            else:
                self._complete()
        elif kind == "MISSION_ACK":
            if msg.type == M.MAV_MISSION_INVALID_SEQUENCE:
                return  # APM: "possibly bogus MAV_MISSION_INVALID_SEQUENCE", ignored
            self.c.error(f"{self.name}: vehicle sent MISSION_ACK {msg.type} while QGC "
                         f"waited for {self.expected}")
            self._finish(False)


# --- the client ------------------------------------------------------------------------------
class QgcClient:
    """QGroundControl's first minute against one vehicle over one link."""

    def __init__(self, url: str, daily_build: bool = False, target: int = 1) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=QGC_SYSID,
                                               source_component=QGC_COMPID, autoreconnect=False)
        self.target = target
        self.daily_build = daily_build
        self.timers: set[Timer] = set()
        self.t0: float | None = None
        self.result = QgcResult()
        self.source: str | None = None
        self.commands = Commands(self)
        self.ftp = Ftp(self)
        self.params = Parameters(self, self._parameters_ready)
        self.plan: Plan | None = None
        self.step: Step | None = None
        self.states: list[Callable[[], None]] = []
        self.last_heartbeat: float | None = None
        self.comm_lost = False
        self.last_battery = self.last_home = math.floor(time.time())
        self.streams_initialised = False
        self.hb = Timer(self, GCS_HEARTBEAT_S, self._send_heartbeat, repeat=True)
        self.comm_check = Timer(self, 1.0, self._comm_check, repeat=True)

    @property
    def mav(self):
        """The codec to send with; pymavlink replaces it when the link turns MAVLink 2."""
        return self.conn.mav

    # -- recording ---------------------------------------------------------------------------
    def clock(self) -> float:
        return time.monotonic()

    def _now(self) -> float:
        return 0.0 if self.t0 is None else self.clock() - self.t0

    def note(self, what: str) -> None:
        self.result.log.append(Event(self._now(), what))

    def retry(self, what: str) -> None:
        self.result.retries.append(Event(self._now(), what))
        self.note("RETRY " + what)

    def timeout(self, what: str) -> None:
        self.result.timeouts.append(Event(self._now(), what))
        self.note("TIMEOUT " + what)

    def error(self, what: str) -> None:
        self.result.errors.append(Event(self._now(), what))
        self.note("ERROR " + what)

    def _seen(self, item: str) -> None:
        if self.result.telemetry.get(item) is None:
            self.result.telemetry[item] = self._now()

    # -- the loop ------------------------------------------------------------------------------
    def run(self, duration: float = 60.0, linger_after_connect: float | None = None,
            heartbeat_timeout: float = 10.0) -> QgcResult:
        """Connect and run QGC's first ``duration`` wall seconds (counted from the vehicle's
        first HEARTBEAT); with ``linger_after_connect``, stop that long after the connect
        sequence completes if that comes first. Always closes the link."""
        r = self.result
        r.telemetry = dict.fromkeys(("gps_fix", "ground_speed", "climb", "battery", "home",
                                     "prearm_ready"))
        try:
            self._send_heartbeat()
            self.hb.start()
            start = self.clock()
            end: float | None = None
            while True:
                now = self.clock()
                if self.t0 is None and now - start > heartbeat_timeout:
                    self.error(f"no HEARTBEAT within {heartbeat_timeout:.0f} s")
                    break
                if end is None and self.t0 is not None:
                    end = self.t0 + duration
                if end is not None and linger_after_connect is not None and r.complete:
                    end = min(end, self.t0 + r.connect_time_s + linger_after_connect)
                if end is not None and now >= end:
                    break
                deadlines = [t.deadline for t in self.timers if t.deadline is not None]
                wait = min([*deadlines, end or now + 0.05, now + 0.05]) - now
                self._pump(max(0.0, wait))
                self._fire_timers()
            r.duration_s = self._now()
            if r.heartbeat:
                r.param_count_probe = self._probe_param_count()
        finally:
            self.conn.close()
        if self.step is not None and self.step.end is None:
            self.step.outcome = "still running when the run ended"
        r.parameters = dict(self.params.values)
        r.missing_params = sorted(self.params.failed + list(self.params.waiting or {}))
        r.param_source = self.source if self.params.initial_load_complete else None
        if r.param_count_reported is None:
            r.param_count_reported = self.params.count
        return r

    def _pump(self, wait: float) -> None:
        try:
            ready, _, _ = select.select([self.conn.port], [], [], wait)
        except (OSError, ValueError):
            return
        if not ready:
            return
        while (msg := self.conn.recv_msg()) is not None:
            if msg.get_type() != "BAD_DATA":
                self._dispatch(msg)

    def _fire_timers(self) -> None:
        now = self.clock()
        for t in sorted((t for t in list(self.timers) if t.deadline is not None
                         and t.deadline <= now), key=lambda t: t.deadline):
            if t.deadline is None or t.deadline > now:
                continue
            if t.repeat:
                t.deadline += t.interval
                if t.deadline <= now:
                    t.deadline = now + t.interval
            else:
                t.stop()
            t.callback()

    # -- Vehicle::_mavlinkMessageReceived ------------------------------------------------------
    def _dispatch(self, msg) -> None:
        if msg.get_srcSystem() != self.target:
            return
        kind = msg.get_type()
        compid = msg.get_srcComponent()
        if kind == "HEARTBEAT" and compid == M.MAV_COMP_ID_AUTOPILOT1:
            self.last_heartbeat = self.clock()
            if self.comm_lost:
                self.comm_lost = False
                self.note("communication regained")
            if self.t0 is None:
                self._vehicle_created(msg)
        if self.t0 is None:
            return
        self.result.messages[kind] += 1
        self._stream_watchdog(kind)
        if kind == "FILE_TRANSFER_PROTOCOL" and compid == M.MAV_COMP_ID_AUTOPILOT1:
            self.ftp.on_message(msg)
        self.params.on_message(msg)
        self.commands.on_message(msg)
        self._facts(msg, kind)
        if kind == "COMMAND_ACK":
            self.commands.on_ack(msg)
        elif kind == "STATUSTEXT":
            self.result.texts.append((msg.severity, msg.text))
            self.note(f"STATUSTEXT {msg.severity} {msg.text!r}")
        if self.plan is not None:
            self.plan.on_message(msg)

    def _facts(self, msg, kind: str) -> None:
        """The fact groups behind the fly view: what QGC would show, and when it first could."""
        if kind == "GPS_RAW_INT" and msg.fix_type >= M.GPS_FIX_TYPE_3D_FIX:
            self._seen("gps_fix")          # VehicleGPSFactGroup: lock = fix_type
        elif kind == "VFR_HUD":            # VehicleFactGroup::_handleVfrHud
            if math.isfinite(msg.groundspeed):
                self._seen("ground_speed")
            if math.isfinite(msg.climb):
                self._seen("climb")
        elif kind == "BATTERY_STATUS" and msg.id == 0:  # BatteryFactGroupListModel
            if msg.voltages[0] != 0xFFFF or msg.battery_remaining != -1:
                self._seen("battery")
        elif kind == "HOME_POSITION" and (msg.latitude or msg.longitude):
            self._seen("home")             # Vehicle::_handleHomePosition
        elif kind == "SYS_STATUS":         # Vehicle::_handleSysStatus: readyToFly
            bit = M.MAV_SYS_STATUS_PREARM_CHECK
            if msg.onboard_control_sensors_enabled & msg.onboard_control_sensors_health & bit:
                self._seen("prearm_ready")

    def _stream_watchdog(self, kind: str) -> None:
        """APMFirmwarePlugin::adjustIncomingMavlinkMessage: BATTERY_STATUS or HOME_POSITION
        silent for more than 10 s (QTime::secsTo, whole wall seconds) re-initialises the
        stream rates."""
        if not self.streams_initialised:
            return
        now = math.floor(time.time())
        if kind == "BATTERY_STATUS":
            self.last_battery = now
        elif kind == "HOME_POSITION":
            self.last_home = now
        gone = [n for n, t in (("BATTERY_STATUS", self.last_battery),
                               ("HOME_POSITION", self.last_home)) if now - t > STREAM_WATCHDOG_S]
        if gone:
            self.retry(f"stream watchdog: no {' / '.join(gone)} for {STREAM_WATCHDOG_S} s, "
                       "stream rates requested again")
            self._initialize_stream_rates()

    def _send_heartbeat(self) -> None:
        """MultiVehicleManager::_sendGCSHeartbeat."""
        self.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID,
                                M.MAV_MODE_MANUAL_ARMED, 0, M.MAV_STATE_ACTIVE)

    def _comm_check(self) -> None:
        """VehicleLinkManager::_commLostCheck."""
        if (self.last_heartbeat is not None and not self.comm_lost
                and self.clock() - self.last_heartbeat > HEARTBEAT_LOST_S):
            self.comm_lost = True
            self.timeout(f"communication lost: no HEARTBEAT for {HEARTBEAT_LOST_S} s")

    # -- Vehicle construction and the InitialConnectStateMachine -------------------------------
    def _vehicle_created(self, heartbeat) -> None:
        self.t0 = self.clock()
        self.result.heartbeat = True
        self.note(f"HEARTBEAT type {heartbeat.type} autopilot {heartbeat.autopilot}: "
                  "vehicle created")
        if heartbeat.autopilot != M.MAV_AUTOPILOT_ARDUPILOTMEGA:
            self.error(f"autopilot {heartbeat.autopilot} is not ArduPilot: QGC would not use "
                       "its APM plugin")
        self._send_heartbeat()  # MultiVehicleManager: a GCS heartbeat at once
        self.comm_check.start()
        self.states = [self._s_autopilot_version, self._s_protocol_version,
                       self._s_standard_modes, self._s_comp_info, self._s_parameters,
                       self._s_mission, self._s_fence, self._s_rally, self._s_complete]
        self._advance()  # Vehicle(): _initialConnectStateMachine->start() ...
        self._initialize_stream_rates()  # ... then _firmwarePlugin->initializeVehicle()

    def _initialize_stream_rates(self) -> None:
        """APMFirmwarePlugin::initializeStreamRates."""
        self.streams_initialised = True
        for stream, rate in APM_STREAM_RATES:
            self.mav.request_data_stream_send(self.target, M.MAV_COMP_ID_AUTOPILOT1, stream,
                                              rate, 1)
        for msgid, name in ((M.MAVLINK_MSG_ID_HOME_POSITION, "HOME_POSITION"),
                            (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, "EXTENDED_SYS_STATE")):
            self.commands.send(M.MAV_CMD_SET_MESSAGE_INTERVAL, float(msgid), 1_000_000.0,
                               name=f"SET_MESSAGE_INTERVAL({name}, 1 s)",
                               handler=self._interval_result(name))
        self.last_battery = self.last_home = math.floor(time.time())

    def _interval_result(self, name: str) -> Callable[[int, str | None], None]:
        def done(result: int, failure: str | None) -> None:
            if failure is None and result != M.MAV_RESULT_ACCEPTED:
                self.error(f"SET_MESSAGE_INTERVAL({name}) {_result(result)}")
        return done

    def _begin(self, name: str) -> None:
        self.step = Step(name, self._now())
        self.result.steps.append(self.step)

    def _end(self, outcome: str = "ok") -> None:
        if self.step is not None and self.step.end is None:
            self.step.end, self.step.outcome = self._now(), outcome

    def _advance(self, outcome: str = "ok") -> None:
        self._end(outcome)
        if self.states:
            self.states.pop(0)()

    def _s_autopilot_version(self) -> None:
        self._begin("AUTOPILOT_VERSION")

        def done(ok: bool, msg, failure: str | None) -> None:
            if ok:
                self.result.capabilities = msg.capabilities
                v = msg.flight_sw_version
                self.result.firmware = f"{v >> 24}.{(v >> 16) & 0xFF}.{(v >> 8) & 0xFF}"
                self._advance()
            else:
                # InitialConnectStateMachine: failure -> assumed capabilities for ArduPilot
                self.result.capabilities = (M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
                                            | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                                            | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                                            | M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)
                self._advance(f"failed: {failure}, capabilities assumed")
        self.commands.request_message(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, "AUTOPILOT_VERSION",
                                      done)

    def _s_protocol_version(self) -> None:
        self._begin("PROTOCOL_VERSION")
        self._advance("skipped: ArduPilot firmware (as QGC)")

    def _s_standard_modes(self) -> None:
        self._begin("AVAILABLE_MODES")
        if not self.daily_build:
            self._advance("skipped: release build (#ifdef DAILY_BUILD, as QGC)")
            return
        self.commands.request_message(
            MSG_AVAILABLE_MODES, "AVAILABLE_MODES",
            lambda ok, m, f: self._advance("ok" if ok else f"failed: {f}"), 1.0)

    def _s_comp_info(self) -> None:
        """ComponentInformationManager: COMPONENT_METADATA, then the deprecated
        COMPONENT_INFORMATION; no metadata types are supported without them."""
        self._begin("COMPONENT_METADATA")

        def deprecated(ok: bool, m, failure: str | None) -> None:
            self._advance("ok" if ok else f"none: {failure} (QGC carries on)")

        def metadata(ok: bool, m, failure: str | None) -> None:
            if ok:
                self._advance()
                return
            self.commands.request_message(MSG_COMPONENT_INFORMATION, "COMPONENT_INFORMATION",
                                          deprecated)
        self.commands.request_message(MSG_COMPONENT_METADATA, "COMPONENT_METADATA", metadata)

    def _s_parameters(self) -> None:
        self._begin("parameters")
        self.params.start()

    def _parameters_ready(self) -> None:
        """Vehicle::_parametersReady: SYSTEM_TIME twice, then the next state."""
        for _ in range(2):
            self.mav.system_time_send(int(time.time() * 1e6), 0)
        self._advance(f"ok via {self.source}")

    def _load_plan(self, mission_type: int, capability: int | None) -> None:
        name = PLAN_TYPES[mission_type]
        self._begin(name)
        caps = self.result.capabilities or 0
        if capability is not None and not caps & capability:
            self.result.plans[name] = None
            cap = M.enums["MAV_PROTOCOL_CAPABILITY"][capability].name
            self._advance(f"skipped: AUTOPILOT_VERSION lacks {cap} (QGC: not supported)")
            return

        def done(ok: bool) -> None:
            self.result.plans[name] = self.plan.count if ok else None
            if ok and mission_type == M.MAV_MISSION_TYPE_MISSION:
                self.result.mission_items = list(self.plan.items)
            self.plan = None
            self._advance("ok" if ok else "failed")
        self.plan = Plan(self, mission_type, done)
        self.plan.load()

    def _s_mission(self) -> None:
        self._load_plan(M.MAV_MISSION_TYPE_MISSION, None)

    def _s_fence(self) -> None:
        self._load_plan(M.MAV_MISSION_TYPE_FENCE, M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE)

    def _s_rally(self) -> None:
        self._load_plan(M.MAV_MISSION_TYPE_RALLY, M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)

    def _s_complete(self) -> None:
        self.result.complete = True
        self.result.connect_time_s = self._now()
        self.step = None
        self.note("initial connect complete")

    # -- not QGC: the test's own cross-check, after the minute ---------------------------------
    def _probe_param_count(self) -> int | None:
        """PARAM_REQUEST_READ index 0: the vehicle's own param_count, to compare with what
        QGC loaded. Sent after QGC's minute, so it cannot change what QGC saw."""
        self.mav.param_request_read_send(self.target, M.MAV_COMP_ID_AUTOPILOT1, b"", 0)
        deadline = self.clock() + 2.0
        while self.clock() < deadline:
            m = self.conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
            if m is not None and m.get_srcSystem() == self.target and m.param_index == 0:
                return m.param_count
        return None


def run_qgc(port: int, duration: float = 60.0,
            linger_after_connect: float | None = None, daily_build: bool = False) -> QgcResult:
    """QGC's first minute against the vehicle listening on ``tcp:127.0.0.1:port``."""
    return QgcClient(f"tcp:127.0.0.1:{port}", daily_build=daily_build).run(
        duration=duration, linger_after_connect=linger_after_connect)


__all__ = ["QgcClient", "QgcResult", "parse_param_pck", "run_qgc"]
