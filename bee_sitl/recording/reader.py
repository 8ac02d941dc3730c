"""Read a bee-sitl MCAP recording back: flow frames, states, commands, and what was cut.

Streams the file record by record (``mcap.stream_reader``) instead of trusting the summary at
its end, so a recording whose recorder was killed still yields every complete chunk; where the
file stops short, ``Recording.cut`` says so. Channels are told apart by their schema, not
their topic: the protobuf ``bee_sitl.FlowFrame`` (format 2, the Foxglove channels) and the
``bee-sitl-flow-v1`` message encoding of earlier recordings both give frames; the Foxglove
images, transforms and scene are for viewers and are skipped.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bee_sitl.frames import FLOW_HEADER, FlowFrame, GapCounter
from bee_sitl.recording.schemas import COMMAND_TYPE, FLOW_TYPE, STATE_TYPE, flow_frame_class

V1_ENCODING = "bee-sitl-flow-v1"  # header + payload in one message (recordings before format 2)


@dataclass
class Recording:
    """What `read` got back from one file, in recorded order."""

    path: Path
    frames: list[FlowFrame] = field(default_factory=list)
    states: list[dict[str, Any]] = field(default_factory=list)
    commands: list[dict[str, Any]] = field(default_factory=list)
    lost: int = 0  # sequence gaps among the frames read
    cut: str | None = None  # why the file ended early, if it did
    summary: dict[str, Any] | None = None  # the recorder's own counts (closed files only)

    @property
    def tunnel(self) -> str | None:
        """The tunnel the sim flew, from its state messages."""
        return next((s["tunnel"] for s in self.states if s.get("tunnel")), None)


def read(path: str | Path, vehicle: str | None = None) -> Recording:
    """Everything readable in a recording; one clear line if it is not an MCAP file at all."""
    from mcap.exceptions import EndOfFile, McapError
    from mcap.records import Channel, DataEnd, Footer, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such recording; record one with `bee-sitl record` "
                         "or `scripts/sitl.py --record`")
    rec = Recording(path=path)
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str | None]] = {}  # id -> topic, what it holds
    gaps = GapCounter()
    ended = False
    with path.open("rb") as fh:
        try:
            for r in StreamReader(fh, skip_magic=False).records:
                if isinstance(r, Schema):
                    schemas[r.id] = r.name
                elif isinstance(r, Channel):
                    channels[r.id] = (r.topic, _holds(r.message_encoding,
                                                      schemas.get(r.schema_id)))
                elif isinstance(r, Message):
                    topic, holds = channels.get(r.channel_id, ("", None))
                    if holds is None or (vehicle is not None
                                         and not topic.startswith(f"bee/{vehicle}/")):
                        continue
                    if holds in ("flow", "flow-v1"):
                        f = _frame(r.data) if holds == "flow" else FlowFrame.decode(
                            r.data[FLOW_HEADER.size:], r.data[:FLOW_HEADER.size])
                        gaps.see(f.seq)
                        rec.frames.append(f)
                    elif holds == "state":
                        rec.states.append(json.loads(r.data))
                    else:
                        rec.commands.append(json.loads(r.data))
                elif isinstance(r, Metadata) and r.name == "bee-sitl":
                    rec.summary = json.loads(r.metadata.get("summary", "{}"))
                elif isinstance(r, DataEnd | Footer):
                    ended = True
        except (McapError, EOFError, ValueError, OSError) as exc:
            if ended:  # past the data section: the index and footer do not matter here
                pass
            elif not rec.frames and not channels:
                raise ValueError(f"{path}: not a readable MCAP recording ({exc})") from None
            elif not isinstance(exc, EndOfFile):  # a damaged record, not just a short file
                rec.cut = (f"the file is damaged after {len(rec.frames)} frames ({exc}); "
                           "the frames before it are intact")
    if rec.cut is None and not ended:
        rec.cut = (f"the file ends after {len(rec.frames)} frames without its closing records "
                   "(was the recorder killed?)")
    rec.lost = gaps.lost
    return rec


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
                     obs=obs.reshape(m.channels, m.height, m.width))
