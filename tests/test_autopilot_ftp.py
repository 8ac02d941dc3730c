"""MAVLink FTP over real sockets: ``@PARAM/param.pck`` and the NAKs, as ArduPilot's GCS_FTP.

The file is decoded here by a decoder written from the format (AP_Filesystem_Param.cpp's
comment: header magic/count/total, per entry type+flags, common/name length nibbles, name,
value; zero bytes before an entry are padding) and checked against
``vehicle.autopilot.params.Store.entries``, the one listing. MAVProxy's own FTP client
(pymavlink.mavftp) then fetches it the way ground stations do, without waiting on a timeout.
"""

from __future__ import annotations

import struct
import threading
import time

import pytest
from pymavlink import mavftp, mavutil
from pymavlink.dialects.v20 import ardupilotmega as v20

from vehicle.autopilot import Autopilot, run

pytestmark = pytest.mark.timeout(60)

M = v20
PERIOD = 0.05
ACK, NAK = 128, 129
OPEN, READ, BURST, TERMINATE, RESET, CRC = 4, 5, 15, 1, 2, 14
FAIL, ERRNO, BAD_SIZE, NO_SESSIONS, EOF, NOT_FOUND = 1, 2, 3, 5, 6, 10
EINVAL, EROFS = 22, 30
FORMATS = {1: "<b", 2: "<h", 3: "<i", 4: "<f"}  # AP_Param types: int8, int16, int32, float
AP_TYPE = {M.MAV_PARAM_TYPE_INT8: 1, M.MAV_PARAM_TYPE_INT16: 2, M.MAV_PARAM_TYPE_INT32: 3,
           M.MAV_PARAM_TYPE_REAL32: 4}


class Reply:
    def __init__(self, m) -> None:
        raw = bytes(m.payload)
        (self.seq, self.session, self.opcode, self.size, self.req_opcode, self.burst, _,
         self.offset) = struct.unpack("<HBBBBBBI", raw[:12])
        self.data = raw[12:12 + self.size]
        self.target = (m.target_system, m.target_component)


class Ftp:
    """A ground station speaking FTP to the autopilot; ``ask`` steps the simulation."""

    def __init__(self, ap: Autopilot) -> None:
        port = int(ap.urls[0].rsplit(":", 1)[1])
        self.ap = ap
        self.c = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255)
        self.c.mav = v20.MAVLink(self.c, srcSystem=255, srcComponent=0)
        self.c.mav.robust_parsing = True
        self.c.first_byte, self.c.WIRE_PROTOCOL_VERSION = False, "2.0"
        self.texts: list[str] = []
        self.seq = 0

    def send(self, opcode: int, session: int = 0, data: bytes = b"", offset: int = 0,
             size: int | None = None, seq: int | None = None) -> None:
        self.seq = self.seq + 2 if seq is None else seq
        head = struct.pack("<HBBBBBBI", self.seq, session, opcode,
                           len(data) if size is None else size, 0, 0, 0, offset)
        self.c.mav.file_transfer_protocol_send(0, 1, 1, list((head + data).ljust(251, b"\0")))

    def replies(self, until=lambda r: True, seconds: float = 1.0) -> list[Reply]:
        """FTP replies, stepping the simulation, until one satisfies ``until``."""
        out = []
        for _ in range(round(seconds / PERIOD)):
            self.ap.step(PERIOD)
            while (m := self.c.recv_match(blocking=False)) is not None:
                if m.get_type() == "STATUSTEXT":
                    self.texts.append(m.text)
                elif m.get_type() == "FILE_TRANSFER_PROTOCOL":
                    out.append(Reply(m))
                    if until(out[-1]):
                        return out
        raise AssertionError(f"no matching FTP reply in {seconds} s: {len(out)} received")

    def ask(self, opcode: int, **kw) -> Reply:
        self.send(opcode, **kw)
        return self.replies()[-1]

    def open(self, name: str, session: int = 0) -> Reply:
        return self.ask(OPEN, session=session, data=name.encode())

    def read_all(self, block: int, session: int = 0) -> bytes:
        """The open file, by ReadFile of ``block`` bytes from 0 until EOF."""
        out = b""
        while True:
            r = self.ask(READ, session=session, offset=len(out), size=block)
            if r.opcode == NAK:
                assert list(r.data) == [EOF]
                return out
            assert (r.opcode, r.offset, r.req_opcode) == (ACK, len(out), READ)
            out += r.data


@pytest.fixture
def gcs(ap):
    f = Ftp(ap)
    yield f
    f.c.close()


def decode(data: bytes) -> tuple[int, int, int, list[tuple[str, float, int, int]], int]:
    """param.pck -> magic, count, total, (name, value, AP type, value offset) per entry and
    the number of padding bytes."""
    magic, num, total = struct.unpack_from("<HHH", data)
    out, i, last, pads = [], 6, b"", 0
    while i < len(data):
        if data[i] == 0:  # padding
            i, pads = i + 1, pads + 1
            continue
        ptype, flags = data[i] & 0x0F, data[i] >> 4
        assert flags == 0  # no default values in the file
        common, n = data[i + 1] & 0x0F, (data[i + 1] >> 4) + 1
        name = last[:common] + data[i + 2:i + 2 + n]
        fmt = FORMATS[ptype]
        out.append((name.decode(), struct.unpack_from(fmt, data, i + 2 + n)[0], ptype, i + 2 + n))
        last, i = name, i + 2 + n + struct.calcsize(fmt)
    return magic, num, total, out, pads


def f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def expected(ap: Autopilot) -> list[tuple[str, float, int]]:
    """params.entries as the file must carry them: (name, value, AP_Param type)."""
    return [(name, f32(value) if t == M.MAV_PARAM_TYPE_REAL32 else int(value), AP_TYPE[t])
            for name, value, t in ap.parameters.entries()]


def unsplit(entries: list, block: int) -> bool:
    """No value crosses a ``block``-byte boundary (ArduPilot's padding rule)."""
    return all(o // block == (o + struct.calcsize(FORMATS[t]) - 1) // block
               for _, _, t, o in entries)


def crc32_ardupilot(data: bytes) -> int:
    """CRC-32 as AP_Math's crc_crc32: reflected polynomial 0xEDB88320, start 0, no final xor."""
    crc = 0
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ (0xEDB88320 if crc & 1 else 0)
    return crc


def test_reset_sessions_is_acked(gcs) -> None:
    r = gcs.ask(RESET, seq=41)
    assert (r.seq, r.opcode, r.req_opcode, r.size, r.target) == (42, ACK, RESET, 0, (255, 0))


def test_a_burst_read_of_param_pck_is_the_parameter_list(gcs, ap) -> None:
    want = expected(ap)
    n = len(want)
    opened = gcs.open("@PARAM/param.pck")
    assert (opened.opcode, opened.req_opcode, opened.size) == (ACK, OPEN, 4)
    assert struct.unpack("<I", opened.data)[0] == 12 * n  # ArduPilot's size estimate
    assert "ArduCopter V4.5.0-dev (bee-sitl)" in gcs.texts  # the banner, as on ArduPilot
    gcs.send(BURST, offset=0, size=239)
    packets = gcs.replies(until=lambda r: r.opcode == NAK)
    *acks, end = packets
    assert [r.seq for r in packets] == list(range(gcs.seq + 1, gcs.seq + 1 + len(packets)))
    data = b"".join(r.data for r in acks)
    assert [r.offset for r in acks] == list(range(0, len(data), 239))
    assert all(r.size == 239 for r in acks[:-1]) and 0 < acks[-1].size <= 239
    assert (list(end.data), end.burst, end.offset) == ([EOF], 1, len(data))
    magic, num, total, entries, _ = decode(data)
    assert (magic, num, total) == (0x671B, n, n)
    assert [e[:3] for e in entries] == want
    assert unsplit(entries, 239)  # so a block read again is byte-identical
    # first entry by hand: float type, nothing in common with "", its whole name
    (name0, value0, type0), (name1, _, type1) = want[0], want[1]
    name0, name1 = name0.encode(), name1.encode()
    assert data[6:8 + len(name0)] == bytes([type0, (len(name0) - 1) << 4]) + name0
    assert struct.unpack_from(FORMATS[type0], data, 8 + len(name0))[0] == value0
    # the second: after the first's value, its prefix shared with the first
    common = next(i for i, (a, b) in enumerate(zip(name0 + b"\0", name1, strict=False))
                  if a != b)
    second = 8 + len(name0) + struct.calcsize(FORMATS[type0])
    assert data[second:second + 2] == bytes([type1, common | (len(name1) - common - 1) << 4])
    assert data[second + 2:second + 2 + len(name1) - common] == name1[common:]
    assert gcs.ask(TERMINATE).opcode == ACK
    r = gcs.ask(READ, size=239)
    assert (r.opcode, list(r.data)) == (NAK, [NOT_FOUND])


def test_read_file_blocks_pad_values_and_hold_one_block_size(gcs, ap) -> None:
    assert gcs.open("@PARAM/param.pck").opcode == ACK
    data = gcs.read_all(80)  # MAVProxy's burst size
    _, num, total, entries, pads = decode(data)
    assert num == total == len(expected(ap))
    assert [e[:3] for e in entries] == expected(ap)
    assert unsplit(entries, 80) and pads > 0  # values that would cross were padded
    r = gcs.ask(READ, offset=0, size=40)  # another size than the first read's
    assert (r.opcode, list(r.data)) == (NAK, [ERRNO, EINVAL])


def test_start_count_and_withdefaults_queries(gcs, ap) -> None:
    want = expected(ap)
    assert gcs.open("@PARAM/param.pck?start=2&count=3").opcode == ACK
    _, num, total, entries, _ = decode(gcs.read_all(239))
    assert (num, total) == (3, len(want))
    assert [e[:3] for e in entries] == want[2:5]
    assert gcs.open("@PARAM/param.pck?withdefaults=1", session=1).opcode == ACK
    with_defaults = gcs.read_all(239, session=1)
    assert gcs.open("@PARAM/param.pck", session=2).opcode == ACK
    assert with_defaults == gcs.read_all(239, session=2)  # no defaults: the plain 0x671b file
    r = gcs.open("@PARAM/param.pck?start=70000", session=3)
    assert (r.opcode, list(r.data)) == (NAK, [ERRNO, EINVAL])


@pytest.mark.parametrize("request_, answer", [
    (dict(opcode=OPEN, data=b"@SYS/uarts.txt"), [NOT_FOUND]),
    (dict(opcode=OPEN, data=b"@PARAM/param.pck", size=5), [BAD_SIZE]),  # size != name
    (dict(opcode=READ, size=239), [NOT_FOUND]),  # nothing open in this session
    (dict(opcode=BURST, size=239), [NOT_FOUND]),
    (dict(opcode=7, data=b"x"), [NOT_FOUND]),  # WriteFile: nothing open
    (dict(opcode=6, data=b"/logs/x.bin"), [ERRNO, EROFS]),  # CreateFile: read-only
    (dict(opcode=8, data=b"/logs/x.bin"), [NOT_FOUND]),  # RemoveFile of no file
    (dict(opcode=3, data=b"/"), [EOF]),  # ListDirectory: an empty root
    (dict(opcode=3, data=b"@PARAM"), [NOT_FOUND]),
    (dict(opcode=12, data=b"/x"), [FAIL]),  # TruncateFile: unsupported
    (dict(opcode=99), [FAIL]),
    (dict(opcode=OPEN, data=b"x", size=240), [BAD_SIZE]),
])
def test_everything_else_gets_ardupilots_nak(gcs, request_, answer) -> None:
    r = gcs.ask(**request_)
    assert (r.opcode, list(r.data), r.size) == (NAK, answer, len(answer))
    assert (r.req_opcode, r.seq) == (request_["opcode"], gcs.seq + 1)


def test_an_unsupported_opcode_is_said(gcs) -> None:
    gcs.ask(12, data=b"/x")
    assert "Unsupported FTP: 12" in gcs.texts


def test_a_repeated_request_gets_the_same_reply_not_a_second_open(gcs) -> None:
    first = gcs.open("@PARAM/param.pck")
    again = gcs.ask(OPEN, data=b"@PARAM/param.pck", seq=gcs.seq)  # the same seq: lost reply
    assert (again.opcode, again.seq, again.data) == (ACK, first.seq, first.data)
    other = gcs.open("@PARAM/param.pck")  # a new request: one file per session
    assert (other.opcode, list(other.data)) == (NAK, [FAIL])


def test_the_crc_is_ardupilots_over_64_byte_reads(gcs) -> None:
    assert gcs.open("@PARAM/param.pck", session=1).opcode == ACK
    file64 = gcs.read_all(64, session=1)
    r = gcs.ask(CRC, data=b"@PARAM/param.pck")
    assert (r.opcode, r.size) == (ACK, 4)
    assert struct.unpack("<I", r.data)[0] == crc32_ardupilot(file64)
    assert list(gcs.ask(CRC, data=b"/nothing").data) == [NOT_FOUND]


def test_five_busy_sessions_leave_no_sixth(gcs) -> None:
    for session in range(5):
        assert gcs.open("@PARAM/param.pck", session=session).opcode == ACK
    r = gcs.open("@PARAM/param.pck", session=5)
    assert (r.opcode, list(r.data)) == (NAK, [NO_SESSIONS])
    assert gcs.ask(TERMINATE, session=0).opcode == ACK  # frees one
    assert gcs.open("@PARAM/param.pck", session=5).opcode == ACK


def test_mavproxys_ftp_client_fetches_the_parameters_at_once(ap) -> None:
    stop = threading.Event()
    runner = threading.Thread(target=run, args=(ap, 10.0, stop), daemon=True)
    runner.start()
    port = int(ap.urls[0].rsplit(":", 1)[1])
    master = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255)
    try:
        master.wait_heartbeat(timeout=5)
        got: list[bytes] = []
        t0 = time.monotonic()
        client = mavftp.MAVFTP(master, 1, 1)  # sends ResetSessions and waits for its ACK
        client.cmd_get(["@PARAM/param.pck?withdefaults=1"], callback=lambda fh: got.append(
            fh.read()))
        result = client.process_ftp_reply("OpenFileRO", timeout=10)
        elapsed = time.monotonic() - t0
        assert result.error_code == mavftp.FtpError.Success
        pdata = mavftp.MAVFTP.ftp_param_decode(got[0])
        assert [(n.decode(), v, t) for n, v, t in pdata.params] == expected(ap)
        assert elapsed < 3.0  # well inside its 3.7 s idle timeout: nothing was waited out
    finally:
        stop.set()
        runner.join(5)
        master.close()
