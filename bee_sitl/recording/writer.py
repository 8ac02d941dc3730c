"""`bee-sitl record`: every Zenoh flow frame, state and command into an MCAP file that
Foxglove (and Lichtblick) open as it is.

MCAP is what ROS 2 and Foxglove record to; every channel is one Foxglove decodes (protobuf or
JSON with a complete schema; ``foxglove.Converter`` makes them, the live view serves the same),
and docs/recording.md lists them. Chunks are small (about two flow frames) and flushed to the
OS as soon as they are written, so a killed recorder loses at most the open chunk and leaves a
file whose complete chunks read back. Sequence gaps are counted and reported; repeats of a
frame (lockstep re-sends) are recorded once.
"""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bee_sitl.config import option
from bee_sitl.frames import DEFAULT_ENDPOINT, GapCounter, zenoh_config
from bee_sitl.progress import interactive
from bee_sitl.recording.schemas import Schema

CHUNK_SIZE = 256 * 1024  # about two flow frames with their images: a kill loses little
FORMAT = "bee-sitl-foxglove-2"  # the summary's "format"; v1 files have none (reader.py)


class Recorder:
    """Writes what a Zenoh subscriber receives, as Foxglove channels; thread-safe, one writer."""

    def __init__(self, out: str | Path, fov_deg: float | None = None) -> None:
        from mcap.writer import CompressionType, Writer

        from bee_sitl.recording.foxglove import Converter

        self.path = Path(out)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = self.path.open("wb")  # buffered (raw writes may be partial); flushed below
        self._w = Writer(self._fh, chunk_size=CHUNK_SIZE, compression=CompressionType.LZ4)
        self._w.start(profile="", library="bee-sitl")
        self._lock = threading.Lock()
        self.converter = Converter(fov_deg=fov_deg)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}  # Zenoh samples recorded, per key
        self.written: dict[str, int] = {}  # MCAP messages, per topic
        self.wall: tuple[int, int] | None = None  # wall clock (ns), first and last sample
        self.closed = False

    @property
    def gaps(self) -> dict[str, GapCounter]:
        return self.converter.gaps

    @property
    def repeats(self) -> int:
        return self.converter.repeats

    def _channel(self, topic: str, schema: Schema) -> int:
        if topic not in self._channels:
            if schema.name not in self._schemas:
                self._schemas[schema.name] = self._w.register_schema(
                    schema.name, schema.encoding, schema.data)
            self._channels[topic] = self._w.register_channel(
                topic, schema.message_encoding, self._schemas[schema.name])
        return self._channels[topic]

    def write(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        """One Zenoh sample: its Foxglove messages, stamped with simulation time."""
        now = time.time_ns()
        with self._lock:
            if self.closed:
                return
            messages = self.converter.convert(key, payload, attachment)
            for m in messages:
                self._w.add_message(self._channel(m.topic, m.schema), log_time=m.log_time,
                                    data=m.data, publish_time=m.log_time, sequence=m.sequence)
                self.written[m.topic] = self.written.get(m.topic, 0) + 1
            if messages:
                self._fh.flush()  # a finished chunk reaches the OS now, so a kill cannot lose it
                self.counts[key] = self.counts.get(key, 0) + 1
                self.wall = (self.wall[0] if self.wall else now, now)

    def summary(self) -> dict[str, Any]:
        c = self.converter
        return {"format": FORMAT, "messages": dict(self.counts), "repeats_dropped": c.repeats,
                "lost": {k: g.lost for k, g in c.gaps.items()}, "channels": dict(self.written),
                "malformed": c.malformed, "ignored": dict(c.ignored),
                "wall_time_ns": list(self.wall or ())}

    def close(self) -> dict[str, Any]:
        with self._lock:
            if not self.closed:
                self.closed = True
                s = self.summary()
                self._w.add_metadata("bee-sitl", {"summary": json.dumps(s)})
                self._w.finish()
                self._fh.close()
        return self.summary()


@dataclass
class SubscriberConfig:
    """What every Zenoh subscriber command (``record``, ``view``) takes, defaults included."""

    key: str = field(default="bee/**", metadata=option("Zenoh key expression"))
    zenoh_connect: tuple[str, ...] = field(default=(DEFAULT_ENDPOINT,), metadata=option(
        "Zenoh endpoint to connect to (repeatable)", repeat=True))
    duration: float | None = field(default=None, metadata=option(
        "wall seconds, then stop (default: until Ctrl-C)", parse=float, positive=True))
    quiet: bool = field(default=False, metadata=option("no progress line"))


@dataclass
class RecordConfig(SubscriberConfig):
    """``bee-sitl record``: every default here is the command's default."""

    out: str = field(default="", metadata=option("the .mcap file to write", required=True))


def run(cfg: RecordConfig) -> int:
    """Record until SIGINT/SIGTERM (or cfg.duration wall seconds); report what was lost."""
    import zenoh

    out, key, duration = cfg.out, cfg.key, cfg.duration
    quiet = cfg.quiet or not interactive()  # a log gets the summary line, not redraws
    rec = Recorder(out)
    session = zenoh.open(zenoh_config(connect=list(cfg.zenoh_connect)))
    sub = session.declare_subscriber(
        key, lambda s: rec.write(str(s.key_expr), s.payload.to_bytes(),
                                 s.attachment.to_bytes() if s.attachment else None))
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    start = time.monotonic()
    try:
        while not stop.wait(1.0):
            if duration is not None and time.monotonic() - start > duration:
                break
            if not quiet:
                n = sum(v for k, v in rec.counts.items() if k.endswith("/flow"))
                print(f"\rrecord: {n} frames -> {out}", end="", file=sys.stderr, flush=True)
    finally:
        sub.undeclare()
        session.close()
        s = rec.close()
    lost = sum(s["lost"].values())
    frames = sum(v for k, v in s["messages"].items() if k.endswith("/flow"))
    print(f"{'' if quiet else chr(10)}record: {frames} frames, "
          f"{sum(s['messages'].values()) - frames} other messages, {lost} frames lost "
          f"(sequence gaps), {s['repeats_dropped']} repeats dropped -> {out}", file=sys.stderr)
    if s["malformed"] or s["ignored"]:
        print(f"record: not recorded: {s['malformed']} malformed messages, "
              f"{sum(s['ignored'].values())} on other keys ({', '.join(s['ignored'])})",
              file=sys.stderr)
    return 0 if lost == 0 else 1
