"""Read a bee-sitl MCAP recording back: flow frames, states, commands, and what was cut.

The file is walked record by record (opcode, uint64 length, body) instead of trusting the
summary at its end, so a recording whose recorder was killed still yields every complete chunk;
where the file stops short, ``Recording.cut`` says so. Every chunk is checked before any of it
is used (its CRC, its LZ4 frame, every record inside parsing to exactly its length), so a
flipped bit costs that chunk, never a wrong frame: the chunk is named in ``Recording.damaged``
and reading goes on at the next record that checks (``_resync``: a scan for the next chunk,
metadata or data-end record whose fields all agree, since a damaged length cannot be trusted).
Schemas and channels also come from the summary section when its CRC holds, so a damaged first
chunk does not orphan the channels it defined. Channels are told apart by their schema, not
their topic: the protobuf ``bee_sitl.FlowFrame`` (format 2) and the ``bee-sitl-flow-v1``
message encoding of earlier recordings both give frames; the Foxglove images, transforms and
scene are for viewers and are skipped.
"""

from __future__ import annotations

import json
import mmap
import re
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np

from bee_sitl.frames import FLOW_HEADER, FlowFrame, GapCounter
from bee_sitl.recording.schemas import COMMAND_TYPE, FLOW_TYPE, STATE_TYPE, flow_frame_class

V1_ENCODING = "bee-sitl-flow-v1"  # header + payload in one message (recordings before format 2)
MAGIC = b"\x89MCAP0\r\n"
MAX_CHUNK = 1 << 30  # an uncompressed size beyond this is a damaged field, not a chunk
_RESYNC = re.compile(rb"[\x06\x0c\x0f]")  # chunk, metadata, data end: where reading resumes
_CHUNK, _MESSAGE_INDEX, _METADATA, _DATA_END, _FOOTER = 0x06, 0x07, 0x0C, 0x0F, 0x02


class DamagedError(ValueError):
    """A record whose bytes do not check; it is skipped."""


@dataclass
class Recording:
    """What `read` got back from one file, in recorded order."""

    path: Path
    frames: list[FlowFrame] = field(default_factory=list)
    states: list[dict[str, Any]] = field(default_factory=list)
    commands: list[dict[str, Any]] = field(default_factory=list)
    lost: int = 0  # sequence gaps among the frames read
    cut: str | None = None  # why the file ended early or what was skipped, if anything
    summary: dict[str, Any] | None = None  # the recorder's own counts (closed files only)
    damaged: list[str] = field(default_factory=list)  # records skipped: where, and why

    @property
    def tunnel(self) -> str | None:
        """The tunnel the sim flew, from its state messages."""
        return next((s["tunnel"] for s in self.states if s.get("tunnel")), None)


def read(path: str | Path, vehicle: str | None = None) -> Recording:
    """Everything readable in a recording; one clear line if it is not an MCAP file at all."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such recording; record one with `bee-sitl record` "
                         "or `scripts/sitl.py --record`")
    rec = Recording(path=path)
    with path.open("rb") as fh:
        if path.stat().st_size < len(MAGIC) or fh.read(len(MAGIC)) != MAGIC:
            raise ValueError(f"{path}: not a readable MCAP recording (no MCAP magic)")
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as buf:
            ended, tail = _walk(buf, rec, vehicle)
    if not ended and not rec.frames and not rec.commands and not rec.states and rec.damaged:
        raise ValueError(f"{path}: not a readable MCAP recording ({rec.damaged[0]})")
    notes = []
    if rec.damaged:
        notes.append(f"{len(rec.damaged)} damaged record(s) skipped ({rec.damaged[0]}); "
                     "everything else was read and checked")
    if tail:
        notes.append(tail)
    rec.cut = "; ".join(notes) or None
    return rec


def topic_counts(path: str | Path) -> dict[str, int]:
    """Messages per topic in a recording, even one still being written (it stops at the last
    complete record): how far a recorder has got, cheaply (no payload is decoded)."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    topics: dict[int, str] = {}
    counts: dict[str, int] = {}
    try:
        with Path(path).open("rb") as fh:
            for r in StreamReader(fh).records:
                if isinstance(r, Channel):
                    topics[r.id] = r.topic
                elif isinstance(r, Message):
                    topic = topics.get(r.channel_id, "")
                    counts[topic] = counts.get(topic, 0) + 1
    except (OSError, McapError, EOFError, ValueError, struct.error):
        pass  # not there yet, or cut mid-record: what came before is what the recorder wrote
    return counts


def _walk(buf: mmap.mmap, rec: Recording, vehicle: str | None) -> tuple[bool, str | None]:
    """Read the data section into rec; whether it ended properly, and how it ended if not."""
    schemas, channels = _summary_channels(buf)
    gaps = GapCounter()
    try:
        return _walk_from(buf, rec, vehicle, schemas, channels, gaps)
    finally:
        rec.lost = gaps.lost


def _walk_from(buf: mmap.mmap, rec: Recording, vehicle: str | None, schemas: dict[int, str],
               channels: dict[int, tuple[str, Any]], gaps: GapCounter) -> tuple[bool, str | None]:
    """The walk itself, record by record from the first after the magic."""
    from mcap.records import Channel, DataEnd, Message, Metadata, Schema

    pos, end = len(MAGIC), len(buf)
    while pos < end:
        try:
            records, nxt = _record(buf, pos)
        except DamagedError as exc:
            q = _resync(buf, pos + 1)
            if q is None and isinstance(exc, _ShortError) and buf[-len(MAGIC):] != MAGIC:
                # cut short, not closed (a closed file ends in the magic: that is damage)
                return False, (f"the file ends after {len(rec.frames)} frames without its "
                               "closing records (was the recorder killed?)")
            rec.damaged.append(f"byte {pos}: {exc}")
            if q is None:
                return False, f"nothing readable after byte {pos}"
            pos = q
            continue
        for r in records:
            if isinstance(r, Schema):
                schemas[r.id] = r.name
            elif isinstance(r, Channel):
                channels[r.id] = (r.topic, _holds(r.message_encoding, schemas.get(r.schema_id)))
            elif isinstance(r, Message):
                _message(rec, gaps, r, channels, vehicle, pos)
            elif isinstance(r, Metadata) and r.name == "bee-sitl":
                try:
                    rec.summary = json.loads(r.metadata.get("summary", "{}"))
                except ValueError as exc:
                    rec.damaged.append(f"byte {pos}: the recorder's summary ({exc})")
            elif isinstance(r, DataEnd):
                return True, None  # the summary and index after it are not needed here
        pos = nxt
    return False, (f"the file ends after {len(rec.frames)} frames without its closing records "
                   "(was the recorder killed?)")


def _message(rec: Recording, gaps: GapCounter, r: Any, channels: dict[int, tuple[str, Any]],
             vehicle: str | None, pos: int) -> None:
    """One checked message into rec (a message its writer got wrong is skipped and named)."""
    topic, holds = channels.get(r.channel_id, ("", None))
    if holds is None or (vehicle is not None and not topic.startswith(f"bee/{vehicle}/")):
        return
    try:
        if holds in ("flow", "flow-v1"):
            f = _frame(r.data) if holds == "flow" else FlowFrame.decode(
                r.data[FLOW_HEADER.size:], r.data[:FLOW_HEADER.size])
            gaps.see(f.seq)
            rec.frames.append(f)
        elif holds == "state":
            rec.states.append(json.loads(r.data))
        else:
            rec.commands.append(json.loads(r.data))
    except ValueError as exc:
        rec.damaged.append(f"byte {pos}: a {holds} message on {topic} ({exc})")


class _ShortError(DamagedError):
    """A record that runs past the end of the file: a cut file, or a damaged length."""


def _record(buf: mmap.mmap, pos: int) -> tuple[list[Any], int]:
    """The records at pos (a chunk's, checked), and where the next record starts."""
    if pos + 9 > len(buf):
        raise _ShortError("a record cut short")
    op, length = struct.unpack_from("<BQ", buf, pos)
    nxt = pos + 9 + length
    if nxt > len(buf):
        raise _ShortError(f"record 0x{op:02x} of {length} bytes runs past the end of the file")
    if op == _CHUNK:
        return _chunk(memoryview(buf)[pos + 9:nxt]), nxt
    if (pos == len(MAGIC) and op == 0x01) or op in (_MESSAGE_INDEX, _METADATA, _DATA_END, 0x09):
        return [_parse(op, bytes(buf[pos + 9:nxt]))], nxt
    raise DamagedError(f"record 0x{op:02x} does not belong in a bee-sitl data section "
                  "(messages, schemas and channels are only read from checked chunks)")


def _parse(op: int, body: bytes) -> Any:
    """One record's body, which must parse to exactly its length."""
    from mcap import records as r

    readers: dict[int, Callable[[Any], Any]] = {
        0x01: r.Header.read, 0x03: r.Schema.read, 0x04: r.Channel.read,
        0x05: lambda s: r.Message.read(s, len(body)), _MESSAGE_INDEX: r.MessageIndex.read,
        0x09: r.Attachment.read, _METADATA: r.Metadata.read, _DATA_END: r.DataEnd.read}
    from mcap.data_stream import ReadDataStream

    stream = ReadDataStream(BytesIO(body))
    try:
        record = readers[op](stream)
    except Exception as exc:  # mcap raises struct, EOF, Unicode errors alike
        raise DamagedError(f"record 0x{op:02x} does not parse ({type(exc).__name__})") from None
    if stream.count != len(body):
        raise DamagedError(f"record 0x{op:02x} is {stream.count} bytes, "
                           f"its length says {len(body)}")
    return record


def _chunk(body: memoryview) -> list[Any]:
    """A chunk's records, only if its CRC, compression and every record inside check."""
    if len(body) < 40:
        raise DamagedError("a chunk too short for its header")
    size, crc, n = struct.unpack_from("<QII", body, 16)
    if n > 16 or 28 + 4 + n + 8 > len(body):
        raise DamagedError("a chunk whose compression field is damaged")
    compression = bytes(body[32:32 + n])
    (records_len,) = struct.unpack_from("<Q", body, 32 + n)
    if 40 + n + records_len != len(body) or size > MAX_CHUNK:
        raise DamagedError("a chunk whose sizes disagree")
    out = _decompress(compression, body[40 + n:], size)
    if len(out) != size:
        raise DamagedError(f"a chunk of {len(out)} bytes, {size} by its header")
    if crc != 0 and zlib.crc32(out) != crc:
        raise DamagedError(f"a chunk whose CRC does not match (0x{zlib.crc32(out):08x}, "
                      f"0x{crc:08x} written)")
    records, pos = [], 0
    while pos < len(out):
        if pos + 9 > len(out):
            raise DamagedError("a chunk whose last record is cut short")
        op, length = struct.unpack_from("<BQ", out, pos)
        if pos + 9 + length > len(out):
            raise DamagedError("a chunk whose records overrun it")
        if op in (0x03, 0x04, 0x05):
            records.append(_parse(op, out[pos + 9:pos + 9 + length]))
        pos += 9 + length
    return records


def _decompress(compression: bytes, data: memoryview, size: int) -> bytes:
    """A chunk's records, never more than its header's size (a damaged frame header could
    otherwise ask for any amount of memory): LZ4 (ours), zstd (mcap's default), or none."""
    import lz4.frame
    import zstandard

    try:
        if compression == b"lz4":
            if lz4.frame.get_frame_info(data).get("content_size", 0) not in (0, size):
                raise DamagedError("a chunk whose LZ4 frame disagrees with its size")
            return lz4.frame.decompress(data)
        if compression == b"zstd":
            if zstandard.get_frame_parameters(data).content_size not in (
                    size, zstandard.CONTENTSIZE_UNKNOWN):
                raise DamagedError("a chunk whose zstd frame disagrees with its size")
            return zstandard.decompress(data, max_output_size=size)
    except (RuntimeError, ValueError, zstandard.ZstdError) as exc:
        raise DamagedError(f"a chunk that does not decompress ({exc})") from None
    if compression == b"":
        return bytes(data)
    raise DamagedError(f"a chunk compressed with {compression!r}")


def _resync(buf: mmap.mmap, start: int) -> int | None:
    """Where reading resumes after damage: the next record whose every field checks."""
    for m in _RESYNC.finditer(buf, start):
        q = m.start()
        if q + 9 > len(buf):
            return None
        op, length = struct.unpack_from("<BQ", buf, q)
        if (op == _DATA_END and length != 4) or q + 9 + length > len(buf) or length < 4:
            continue
        try:
            _record(buf, q)
        except DamagedError:
            continue
        return q
    return None


def _summary_channels(buf: mmap.mmap) -> tuple[dict[int, str], dict[int, tuple[str, Any]]]:
    """Schemas and channels repeated in the summary section, if its CRC holds (else none)."""
    from mcap.records import Channel, Schema

    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, Any]] = {}
    footer = len(buf) - len(MAGIC) - 29
    if footer < len(MAGIC) or buf[-len(MAGIC):] != MAGIC or buf[footer] != _FOOTER:
        return schemas, channels
    start, _, crc = struct.unpack_from("<QQI", buf, footer + 9)
    if not len(MAGIC) <= start <= footer or crc == 0 \
            or zlib.crc32(buf[start:len(buf) - len(MAGIC) - 4]) != crc:
        return schemas, channels
    found: list[Any] = []
    pos = start
    try:
        while pos + 9 <= footer:
            op, length = struct.unpack_from("<BQ", buf, pos)
            if op in (0x03, 0x04):
                found.append(_parse(op, bytes(buf[pos + 9:pos + 9 + length])))
            pos += 9 + length
    except DamagedError:  # a CRC collision, or another writer's layout: the chunks alone
        return schemas, channels
    for r in found:
        if isinstance(r, Schema):
            schemas[r.id] = r.name
    for r in found:
        if isinstance(r, Channel):
            channels[r.id] = (r.topic, _holds(r.message_encoding, schemas.get(r.schema_id)))
    return schemas, channels


def _holds(message_encoding: str, schema: str | None) -> str | None:
    """What a channel carries for the analyser: flow (format 2 or v1), state, command, or None."""
    if message_encoding == V1_ENCODING:
        return "flow-v1"
    if schema == FLOW_TYPE and message_encoding == "protobuf":
        return "flow"
    return {STATE_TYPE: "state", COMMAND_TYPE: "command"}.get(schema or "")


def _frame(data: bytes) -> FlowFrame:
    """A ``bee_sitl.FlowFrame`` protobuf message back to the frame, its array bit for bit."""
    from google.protobuf.message import DecodeError

    try:
        m = flow_frame_class().FromString(data)
    except DecodeError as exc:
        raise ValueError(f"flow frame: not a bee_sitl.FlowFrame ({exc})") from None
    obs = np.frombuffer(m.obs, dtype="<f4")
    if obs.size != m.channels * m.height * m.width or len(m.position) != 3:
        raise ValueError(f"flow frame {m.seq}: {obs.size} floats for "
                         f"{m.channels}x{m.height}x{m.width}")
    return FlowFrame(seq=m.seq, t=m.t, position=np.array(m.position),
                     velocity=np.array(m.velocity), euler=np.array(m.euler),
                     obs=obs.reshape(m.channels, m.height, m.width), source=m.source)
