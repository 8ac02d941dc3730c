"""MAVLink FTP (FILE_TRANSFER_PROTOCOL) as ArduPilot's ``GCS_FTP`` serves it: ``@PARAM/param.pck``.

Ground stations fetch ArduPilot's parameters as one packed file over FTP (QGroundControl,
Mission Planner and MAVProxy all try it first), so the server answers like ArduPilot:

* Payload header: seq (u16), session, opcode, size, req_opcode, burst_complete, padding,
  offset (u32), then up to 239 data bytes; a reply has seq + 1, the request's session and
  ``req_opcode`` = the request's opcode; a NAK carries the error code in data[0] (and for
  FailErrno the errno in data[1]).
* Up to MAX_SESSIONS sessions, each one open file, keyed by link, system, component and the
  client's session number; a session idle SESSION_TIMEOUT_S may be taken over, one idle
  SESSION_KILL_S is closed. A repeated request (same seq) gets the last reply again.
* OpenFileRO of ``@PARAM/param.pck`` (``?start=N&count=C`` as ArduPilot; ``withdefaults=1``
  is ignored, as by a build without parameter defaults, so the file is the plain 0x671b
  format); ReadFile, BurstReadFile (ACKs until a NAK EndOfFile with burst_complete),
  TerminateSession, ResetSessions, CalcFileCRC32, ListDirectory (an empty root).
* Every other file is FileNotFound, writes fail as on a read-only filesystem (FailErrno
  EROFS), reads without an open file FileNotFound, other opcodes Fail, ACK/NAK are eaten.

The file's format is ArduPilot's ``AP_Filesystem_Param``: header magic 0x671b, the count in
the file and the total count (u16 each), then per parameter a byte of type (AP_Param's:
1 int8, 2 int16, 3 int32, 4 float) and flags, a byte of common-prefix length (low nibble) and
name length - 1 (high nibble), the name's new characters and the value, little-endian. Zero
bytes before an entry are padding, placed so that no value crosses a block of the first
read's size: a block re-read after a lost packet is byte-identical. The parameters are
``vehicle.autopilot.params.Store.entries``.
"""

from __future__ import annotations

import errno
import struct
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, replace
from urllib.parse import parse_qsl

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from vehicle.autopilot import telemetry as telem
from vehicle.autopilot.endpoints import Peer

M = mavlink

MESSAGES = frozenset({"FILE_TRANSFER_PROTOCOL"})

DATA_LEN = 239  # payload bytes after the 12-byte header
MAX_SESSIONS = 5  # AP_MAVLINK_FTP_MAX_SESSIONS
SESSION_TIMEOUT_S = 3.0  # FTP_SESSION_TIMEOUT: an idle session's slot may be reused
SESSION_KILL_S = 20.0  # FTP_SESSION_KILL_TIMEOUT: an idle session is closed
BURST_PACKETS = 2000  # packets per BurstReadFile before the client must ask again
PARAM_FILE = "@PARAM/param.pck"
MAGIC = 0x671B  # param.pck without defaults
CRC_BLOCK = 64  # AP_Filesystem::crc32 reads files in 64-byte blocks

OP = {n: getattr(M, "MAV_FTP_OPCODE_" + n.upper()) for n in (
    "none", "terminatesession", "resetsession", "listdirectory", "openfilero", "readfile",
    "createfile", "writefile", "removefile", "createdirectory", "removedirectory",
    "openfilewo", "rename", "calcfilecrc", "burstreadfile", "ack", "nak")}
ERR_FAIL, ERR_ERRNO, ERR_SIZE = M.MAV_FTP_ERR_FAIL, M.MAV_FTP_ERR_FAILERRNO, \
    M.MAV_FTP_ERR_INVALIDDATASIZE
ERR_NO_SESSIONS, ERR_EOF = M.MAV_FTP_ERR_NOSESSIONSAVAILABLE, M.MAV_FTP_ERR_EOF
ERR_NOT_FOUND, ERR_EXISTS = M.MAV_FTP_ERR_FILENOTFOUND, M.MAV_FTP_ERR_FILEEXISTS

# MAV_PARAM_TYPE -> (AP_Param type, struct format); anything else is sent as a float
_AP_TYPES = {M.MAV_PARAM_TYPE_INT8: (1, "<b"), M.MAV_PARAM_TYPE_INT16: (2, "<h"),
             M.MAV_PARAM_TYPE_INT32: (3, "<i"), M.MAV_PARAM_TYPE_REAL32: (4, "<f")}
_INT_RANGE = {"<b": 1 << 7, "<h": 1 << 15, "<i": 1 << 31}

Entries = list[tuple[str, float, int]]


def param_pck(entries: Entries, block: int, start: int = 0, count: int = 0) -> bytes:
    """The ``@PARAM/param.pck`` file ArduPilot builds for reads of ``block`` bytes: the
    parameters from index ``start``, ``count`` of them (0: all)."""
    chosen = entries[start:start + count] if count else entries[start:]
    out = bytearray(struct.pack("<HHH", MAGIC, len(chosen), len(entries)))
    last = b""
    for name, value, mav_type in chosen:
        ap_type, fmt = _AP_TYPES.get(mav_type, (4, "<f"))
        raw = name.encode("ascii")[:16]
        common = 0
        while common < min(len(raw), len(last)) and raw[common] == last[common]:
            common += 1
        common = min(common, len(raw) - 1)  # at least one new character
        if fmt in _INT_RANGE:
            top = _INT_RANGE[fmt]
            value = max(-top, min(top - 1, round(value)))
        data = struct.pack(fmt, value)
        record = bytes([ap_type, common | (len(raw) - common - 1) << 4]) + raw[common:] + data
        end = (len(out) + len(record)) % block
        if len(data) > 1 and 0 < end < len(data):
            out += bytes(len(data) - end)  # pad: the value starts a block
        out += record
        last = raw
    return bytes(out)


class _ParamFile:
    """An open ``param.pck``: built at the first read, whose size every later read must have
    (ArduPilot's rule, so that padding never moves between re-reads)."""

    def __init__(self, entries: Entries, start: int, count: int) -> None:
        self.entries, self.start, self.count = entries, start, count
        self.block = 0
        self.data = b""

    def read(self, offset: int, count: int) -> bytes | int:
        """``count`` bytes at ``offset`` (fewer at the end, none past it), or an errno."""
        if not self.block and count:
            self.block = count
            self.data = param_pck(self.entries, count, self.start, self.count)
        if self.block and count != self.block:
            return errno.EINVAL
        if offset < 6 and self.start >= len(self.entries):
            return errno.EINVAL
        return self.data[offset:offset + count]


def _open_param(name: str, entries: Callable[[], Entries]) -> _ParamFile | int | None:
    """``@PARAM/param.pck[?query]`` opened (or EINVAL for a bad query); None: not that file."""
    path, _, query = name.partition("?")
    if path != PARAM_FILE:
        return None
    found = {"start": 0, "count": 0}
    for key, value in parse_qsl(query):
        if key in found:  # strtoul: the leading digits, 0 without any
            digits = value[:len(value) - len(value.lstrip("0123456789"))]
            found[key] = int(digits) if digits else 0
            if found[key] >= 0xFFFF:
                return errno.EINVAL
    return _ParamFile(entries(), found["start"], found["count"])


@dataclass(slots=True)
class _Frame:
    """One FTP payload: the header fields and the data."""

    seq: int
    session: int
    opcode: int
    size: int
    req_opcode: int
    burst: int
    offset: int
    data: bytes = b""

    @classmethod
    def parse(cls, payload: list[int]) -> _Frame:
        raw = bytes(payload).ljust(12 + DATA_LEN, b"\0")
        seq, session, op, size, req, burst, _pad, offset = struct.unpack("<HBBBBBBI", raw[:12])
        return cls(seq, session, op, size, req, burst, offset, raw[12:12 + DATA_LEN])

    def payload(self) -> list[int]:
        head = struct.pack("<HBBBBBBI", self.seq & 0xFFFF, self.session, self.opcode,
                           self.size, self.req_opcode, self.burst, 0, self.offset & 0xFFFFFFFF)
        return list(head + self.data[:DATA_LEN].ljust(DATA_LEN, b"\0"))


@dataclass(slots=True)
class _Session:
    peer: Peer | None = None
    sysid: int = -1
    compid: int = -1
    number: int = -1
    file: _ParamFile | None = None
    last_send: float | None = None  # None: idle (never replied, or terminated)


@dataclass(slots=True)
class _Reply:
    """The last reply sent, kept to answer a repeated request without acting again."""

    frame: _Frame
    peer: Peer
    to: tuple[int, int]


def _nak(reply: _Frame, code: int, err: int | None = None) -> None:
    if code == ERR_ERRNO and err == errno.ENOENT:
        code, err = ERR_NOT_FOUND, None
    elif code == ERR_ERRNO and err == errno.EEXIST:
        code, err = ERR_EXISTS, None
    reply.opcode = OP["nak"]
    reply.data = bytes([code]) if err is None else bytes([code, err])
    reply.size = len(reply.data)


def _name(req: _Frame) -> str | None:
    """The path a request names, or None if its size does not match (ArduPilot's check)."""
    data = req.data
    length = data.find(b"\0")
    length = len(data) if length < 0 else length
    if req.size == 0 or not (length == req.size
                             or (req.size - length == 1 and data[-1] == 0)):
        return None
    return data[:min(length, DATA_LEN - 1)].decode("latin-1")


class Server:
    """The vehicle's FTP server over all links; see the module docstring."""

    def __init__(self, entries: Callable[[], Entries], say: Callable[[int, str], None]) -> None:
        """``entries()``: the parameter listing (``params.Store.entries``), read when the file
        is opened. ``say(severity, text)``: a STATUSTEXT to every link."""
        self._entries = entries
        self._say = say
        self._sessions = [_Session() for _ in range(MAX_SESSIONS)]
        self._last: _Reply | None = None

    def handle(self, msg: mavlink.MAVLink_message, peer: Peer) -> None:
        """One FILE_TRANSFER_PROTOCOL request (already known to be for us): act, reply."""
        req = _Frame.parse(msg.payload)
        to = (msg.get_srcSystem(), msg.get_srcComponent())
        now = time.monotonic()
        for s in self._sessions:  # ArduPilot's worker closes sessions idle too long
            if s.last_send is not None and now - s.last_send > SESSION_KILL_S:
                s.file, s.last_send = None, None
        if req.opcode == OP["resetsession"]:
            for s in self._sessions:
                if (s.peer, s.sysid, s.compid) == (peer, *to):
                    s.file, s.last_send = None, None
            self._send(self._reply(req), peer, to)  # always ACK, sessions closed or not
            return
        session = next((s for s in self._sessions if (s.peer, s.sysid, s.compid, s.number)
                        == (peer, *to, req.session)), None)
        if session is None:
            session = max(self._sessions, key=lambda s: now - (s.last_send or -1e18))
            if session.last_send is not None and now - session.last_send < SESSION_TIMEOUT_S:
                reply = self._reply(req)
                _nak(reply, ERR_NO_SESSIONS)
                self._send(reply, peer, to)
                return
            session.peer, session.sysid, session.compid = peer, *to
            session.number, session.file = req.session, None
        last = self._last
        if (last is not None and last.to == to and last.frame.session == req.session
                and (req.seq + 1) & 0xFFFF == last.frame.seq
                and last.frame.data[:1] != bytes([ERR_NO_SESSIONS])):
            self._push(session, last.frame, last.peer, to)  # a repeat: same answer again
            return
        reply = self._reply(req)
        if not self._act(session, req, reply, peer, to, now):
            self._push(session, reply, peer, to)

    # --- replies ------------------------------------------------------------------------
    @staticmethod
    def _reply(req: _Frame) -> _Frame:
        return _Frame((req.seq + 1) & 0xFFFF, req.session, OP["ack"], 0, req.opcode, 0, 0)

    def _send(self, reply: _Frame, peer: Peer, to: tuple[int, int]) -> None:
        self._last = _Reply(replace(reply), peer, to)
        peer.send(M.MAVLink_file_transfer_protocol_message(0, to[0], to[1], reply.payload()))

    def _push(self, session: _Session, reply: _Frame, peer: Peer, to: tuple[int, int]) -> None:
        session.last_send = time.monotonic()  # marks the session active
        self._send(reply, peer, to)
        if reply.req_opcode == OP["terminatesession"]:
            session.last_send = None

    # --- the opcodes --------------------------------------------------------------------
    def _act(self, s: _Session, req: _Frame, reply: _Frame, peer: Peer,
             to: tuple[int, int], now: float) -> bool:
        """Fill ``reply`` for ``req``; True when nothing more is to be sent (bursts, ACK/NAK)."""
        op = req.opcode
        if req.size > DATA_LEN:
            _nak(reply, ERR_SIZE)
        elif op == OP["none"]:
            pass
        elif op == OP["terminatesession"]:
            s.file = None
        elif op in (OP["ack"], OP["nak"]):
            return True  # not expected from a client: eaten
        elif op in (OP["readfile"], OP["burstreadfile"], OP["writefile"]):
            if s.file is None or op == OP["writefile"]:
                _nak(reply, ERR_NOT_FOUND)  # nothing open (nothing can be open to write)
            elif op == OP["readfile"]:
                self._read(s.file, req.offset, min(DATA_LEN, req.size), reply)
            else:
                return self._burst(s, req, reply, peer, to)
        elif op == OP["openfilero"]:
            if s.file is not None and s.last_send is not None \
                    and now - s.last_send > SESSION_TIMEOUT_S:
                s.file = None  # the client must have missed our open reply
            name = _name(req)
            if s.file is not None:
                _nak(reply, ERR_FAIL)  # one file per session
            elif name is None:
                _nak(reply, ERR_SIZE)
            else:
                opened = _open_param(name, self._entries)
                if opened is None:
                    _nak(reply, ERR_NOT_FOUND)
                elif isinstance(opened, int):
                    _nak(reply, ERR_ERRNO, opened)
                else:
                    s.file = opened
                    reply.size, reply.data = 4, struct.pack("<I", 12 * len(opened.entries))
                    self._banner(peer)  # ArduPilot: "compatibility with old banner download"
        elif op in (OP["openfilewo"], OP["createfile"]):
            if s.file is not None:
                _nak(reply, ERR_FAIL)
            else:
                self._refuse_write(req, reply, create=True)
        elif op in (OP["createdirectory"], OP["removedirectory"], OP["removefile"],
                    OP["rename"]):
            self._refuse_write(req, reply, create=op == OP["createdirectory"])
        elif op == OP["listdirectory"]:
            name = _name(req)
            reply.offset = req.offset
            if name is None:
                _nak(reply, ERR_SIZE)
            else:
                _nak(reply, ERR_EOF if name.rstrip("/") == "" else ERR_NOT_FOUND)
        elif op == OP["calcfilecrc"]:
            self._crc(req, reply)
        else:
            self._say(M.MAV_SEVERITY_DEBUG, f"Unsupported FTP: {op}")
            _nak(reply, ERR_FAIL)
        return False

    @staticmethod
    def _read(file: _ParamFile, offset: int, count: int, reply: _Frame) -> bool:
        """One read into ``reply``: ACK with data, NAK EOF or FailErrno; True if data came."""
        chunk = file.read(offset, count)
        if isinstance(chunk, int):
            _nak(reply, ERR_ERRNO, chunk)
        elif not chunk:
            _nak(reply, ERR_EOF)
        else:
            reply.opcode, reply.size, reply.data = OP["ack"], len(chunk), chunk
            reply.offset = offset
            return True
        return False

    def _burst(self, s: _Session, req: _Frame, reply: _Frame, peer: Peer,
               to: tuple[int, int]) -> bool:
        """BurstReadFile: ACKs of ``size`` bytes (0: 239) from ``offset`` until EOF (a NAK with
        burst_complete) or BURST_PACKETS (the last ACK with burst_complete)."""
        count = min(DATA_LEN, req.size or DATA_LEN)
        offset = req.offset
        for i in range(BURST_PACKETS):
            if not self._read(s.file, offset, count, reply):
                reply.burst, reply.offset = 1, offset
                return False  # the NAK goes out as the reply
            reply.burst = int(i == BURST_PACKETS - 1)
            self._push(s, reply, peer, to)
            offset += reply.size
            reply.seq = (reply.seq + 1) & 0xFFFF
        return True

    @staticmethod
    def _refuse_write(req: _Frame, reply: _Frame, create: bool) -> None:
        """Our files are read-only (FailErrno EROFS); a missing one is FileNotFound."""
        name = _name(req)
        if name is None:
            _nak(reply, ERR_SIZE)
        elif create or name.partition("?")[0] == PARAM_FILE:
            _nak(reply, ERR_ERRNO, errno.EROFS)
        else:
            _nak(reply, ERR_NOT_FOUND)

    def _crc(self, req: _Frame, reply: _Frame) -> None:
        """CRC-32 of a file as AP_Filesystem computes it (table CRC, start 0, no final xor)."""
        name = _name(req)
        opened = None if name is None else _open_param(name, self._entries)
        if name is None:
            _nak(reply, ERR_SIZE)
        elif opened is None:
            _nak(reply, ERR_NOT_FOUND)
        elif isinstance(opened, int):
            _nak(reply, ERR_ERRNO, opened)
        else:
            data = param_pck(opened.entries, CRC_BLOCK, opened.start, opened.count)
            crc = zlib.crc32(data, 0xFFFFFFFF) ^ 0xFFFFFFFF
            reply.size, reply.data = 4, struct.pack("<I", crc)

    @staticmethod
    def _banner(peer: Peer) -> None:
        major, minor, patch = telem.ARDUCOPTER_VERSION
        text = f"ArduCopter V{major}.{minor}.{patch}-dev ({telem.CUSTOM_VERSION.decode()})"
        for m in telem.statustext(M.MAV_SEVERITY_INFO, text, 0):
            peer.send(m)
