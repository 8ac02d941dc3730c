"""Read a bee-sitl MCAP recording back: flow frames, states, commands, and what was cut.

Streams the file record by record (``mcap.stream_reader``) instead of trusting the summary at
its end, so a recording whose recorder was killed still yields every complete chunk; where the
file stops short, ``Recording.cut`` says so.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bee_sitl.frames import FLOW_HEADER, FlowFrame, GapCounter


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
    from mcap.records import Channel, DataEnd, Footer, Message, Metadata
    from mcap.stream_reader import StreamReader

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no such recording; record one with `bee-sitl record` "
                         "or `scripts/sitl.py --record`")
    rec = Recording(path=path)
    channels: dict[int, str] = {}
    gaps = GapCounter()
    ended = False
    with path.open("rb") as fh:
        try:
            for r in StreamReader(fh, skip_magic=False).records:
                if isinstance(r, Channel):
                    channels[r.id] = r.topic
                elif isinstance(r, Message):
                    topic = channels.get(r.channel_id, "")
                    if vehicle is not None and not topic.startswith(f"bee/{vehicle}/"):
                        continue
                    if topic.endswith("/flow"):
                        h = FLOW_HEADER.size
                        f = FlowFrame.decode(r.data[h:], r.data[:h])
                        gaps.see(f.seq)
                        rec.frames.append(f)
                    elif topic.endswith("/state"):
                        rec.states.append(json.loads(r.data))
                    elif topic.endswith("/command"):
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
