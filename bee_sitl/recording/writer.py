"""`bee-sitl record`: every Zenoh flow frame, state and command into an MCAP file that
Foxglove (and Lichtblick) open as it is.

MCAP is what ROS 2 and Foxglove record to; every channel is one Foxglove decodes (protobuf or
JSON with a complete schema; ``foxglove.Converter`` makes them, the live view serves the same),
and docs/recording.md lists them. Chunks are small (about two flow frames) and flushed to the
OS as soon as they are written, so a killed recorder loses at most the open chunk and leaves a
file whose complete chunks read back. Sequence gaps are counted and reported; repeats of a
frame (lockstep re-sends) are recorded once. The first write the OS refuses (a full disk) ends
the recording: one line, exit status 3, and the file up to its last complete chunk reads back.
"""

from __future__ import annotations

import contextlib
import errno
import json
import re
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from bee_sitl.config import option
from bee_sitl.frames import (
    DEFAULT_ENDPOINT,
    ZENOH_CONFIG_OPTION,
    ZENOH_MODE_OPTION,
    GapCounter,
    open_session,
    zenoh_config,
)
from bee_sitl.progress import interactive
from bee_sitl.recording.schemas import Schema

CHUNK_SIZE = 256 * 1024  # about two flow frames with their images: a kill loses little
FORMAT = "bee-sitl-foxglove-2"  # the summary's "format"; v1 files have none (reader.py)
WRITE_FAILED = 3  # exit status when the file could not be written (0: complete, 1: gaps)


class Recorder:
    """Writes what a Zenoh subscriber receives, as Foxglove channels; thread-safe, one writer."""

    def __init__(self, out: str | Path, fov_deg: float | None = None,
                 opener: Callable[[Path], BinaryIO] | None = None) -> None:
        """``opener`` makes the file object (default: a buffered file; a test's full disk)."""
        from mcap.writer import CompressionType, Writer

        from bee_sitl.recording.foxglove import Converter

        self.path = Path(out)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # buffered (raw writes may be partial); flushed below
        self._fh = opener(self.path) if opener else self.path.open("wb")
        self._w = Writer(self._fh, chunk_size=CHUNK_SIZE, compression=CompressionType.LZ4)
        try:
            self._w.start(profile="", library="bee-sitl")
        except OSError:
            self._fh.close()
            raise
        self._lock = threading.Lock()
        self.converter = Converter(fov_deg=fov_deg)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.counts: dict[str, int] = {}  # Zenoh samples recorded, per key
        self.written: dict[str, int] = {}  # MCAP messages, per topic
        self.wall: tuple[int, int] | None = None  # wall clock (ns), first and last sample
        self.closed = False
        self.failed: OSError | None = None  # the write that ended the recording, if one did
        self.done = threading.Event()  # set to end the recording: a failed write (or run's
        # signals)

    @property
    def frames(self) -> int:
        """Flow frames handed to the file so far."""
        return sum(v for k, v in self.counts.items() if k.endswith("/flow"))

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
            try:
                for m in messages:
                    self._w.add_message(self._channel(m.topic, m.schema), log_time=m.log_time,
                                        data=m.data, publish_time=m.log_time,
                                        sequence=m.sequence)
                    self.written[m.topic] = self.written.get(m.topic, 0) + 1
                if messages:
                    self._fh.flush()  # a finished chunk reaches the OS now: a kill cannot lose it
            except OSError as exc:  # a full disk: every later write would fail alike
                self._fail(exc)
                return
            if messages:
                self.counts[key] = self.counts.get(key, 0) + 1
                self.wall = (self.wall[0] if self.wall else now, now)

    def summary(self) -> dict[str, Any]:
        c = self.converter
        return {"format": FORMAT, "messages": dict(self.counts), "repeats_dropped": c.repeats,
                "lost": {k: g.lost for k, g in c.gaps.items()}, "channels": dict(self.written),
                "malformed": c.malformed, "ignored": dict(c.ignored),
                "wall_time_ns": list(self.wall or ())}

    def _fail(self, exc: OSError) -> None:
        """Stop at the first refused write: what is on disk ends at a complete chunk or a cut
        record, which the reader handles; writing on would only repeat the error."""
        self.failed, self.closed = exc, True
        with contextlib.suppress(OSError):  # it flushes what it can; the rest is lost
            self._fh.close()
        self.done.set()

    def close(self) -> dict[str, Any]:
        with self._lock:
            if not self.closed:
                self.closed = True
                s = self.summary()
                try:
                    self._w.add_metadata("bee-sitl", {"summary": json.dumps(s)})
                    self._w.finish()
                    self._fh.close()
                except OSError as exc:
                    self._fail(exc)
        return self.summary()


def check_key(key: str) -> str:
    """A key expression Zenoh accepts, or one line saying why not (Zenoh's own error ends
    in a Rust source path)."""
    import zenoh

    try:
        zenoh.KeyExpr(key)
    except zenoh.ZError as exc:
        why = re.sub(r" at \S+\.rs:\d+\.?$", "", str(exc).strip())
        raise ValueError(f"--key {key!r}: not a Zenoh key expression ({why})") from None
    return key


@dataclass
class SubscriberConfig:
    """What every Zenoh subscriber command (``record``, ``view``) takes, defaults included."""

    key: str = field(default="bee/**", metadata=option("Zenoh key expression"))
    zenoh_connect: tuple[str, ...] = field(default=(DEFAULT_ENDPOINT,), metadata=option(
        "Zenoh endpoint to connect to (repeatable)", repeat=True))
    zenoh_mode: str | None = field(default=None, metadata=option(**ZENOH_MODE_OPTION))
    zenoh_config: str | None = field(default=None, metadata=option(**ZENOH_CONFIG_OPTION))
    duration: float | None = field(default=None, metadata=option(
        "wall seconds, then stop (default: until Ctrl-C)", parse=float, positive=True))
    quiet: bool = field(default=False, metadata=option("no progress line"))


@dataclass
class RecordConfig(SubscriberConfig):
    """``bee-sitl record``: every default here is the command's default."""

    out: str = field(default="", metadata=option("the .mcap file to write", required=True))


def serve_until_stopped(cfg: SubscriberConfig, stop: threading.Event,
                        progress: Callable[[], str] | None) -> None:
    """What every subscriber command does while its callbacks work: wait for SIGINT/SIGTERM,
    ``stop`` or ``cfg.duration`` wall seconds, redrawing ``progress()`` each second; the
    caller's signal handlers are given back (an in-process caller keeps its Ctrl-C)."""
    before = {sig: signal.signal(sig, lambda *_: stop.set())
              for sig in (signal.SIGINT, signal.SIGTERM)}
    start = time.monotonic()
    try:
        while not stop.wait(1.0):
            if cfg.duration is not None and time.monotonic() - start > cfg.duration:
                break
            if progress is not None:
                print(f"\r{progress()}", end="", file=sys.stderr, flush=True)
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)


def run(cfg: RecordConfig) -> int:
    """Record until SIGINT/SIGTERM (or cfg.duration wall seconds); report what was lost."""

    out, key = cfg.out, cfg.key
    quiet = cfg.quiet or not interactive()  # a log gets the summary line, not redraws
    check_key(key)  # before the file: a refused key leaves nothing behind
    rec = Recorder(out)
    session = open_session(zenoh_config(connect=list(cfg.zenoh_connect),
                                      config_file=cfg.zenoh_config, mode=cfg.zenoh_mode))
    sub = session.declare_subscriber(
        key, lambda s: rec.write(str(s.key_expr), s.payload.to_bytes(),
                                 s.attachment.to_bytes() if s.attachment else None))
    try:  # until a signal, the duration, or the first failed write (rec.done)
        serve_until_stopped(cfg, rec.done, None if quiet else
                            lambda: f"record: {rec.frames} frames -> {out}")
    finally:
        sub.undeclare()
        session.close()
        s = rec.close()
    lost = sum(s["lost"].values())
    frames = sum(v for k, v in s["messages"].items() if k.endswith("/flow"))
    newline = "" if quiet else chr(10)
    if rec.failed is not None:
        print(f"{newline}record: writing {out} failed after {frames} frames: "
              f"{_reason(rec.failed)}; the file so far is readable", file=sys.stderr)
        newline = ""
    print(f"{newline}record: {frames} frames, "
          f"{sum(s['messages'].values()) - frames} other messages, {lost} frames lost "
          f"(sequence gaps), {s['repeats_dropped']} repeats dropped -> {out}", file=sys.stderr)
    if s["malformed"] or s["ignored"]:
        print(f"record: not recorded: {s['malformed']} malformed messages, "
              f"{sum(s['ignored'].values())} on other keys ({', '.join(s['ignored'])})",
              file=sys.stderr)
    if rec.failed is not None:
        return WRITE_FAILED
    return 0 if lost == 0 else 1


def _reason(exc: OSError) -> str:
    """``[Errno 28] No space left on device``, without a file name the line already says."""
    if exc.errno is not None:
        return f"[Errno {exc.errno}] {exc.strerror or errno.errorcode.get(exc.errno, '')}"
    return str(exc)
