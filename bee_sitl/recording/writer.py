"""`bee-sitl record`: every Zenoh flow frame, state and command into an MCAP file.

MCAP is what ROS 2 and Foxglove record to; docs/recording.md gives the schemas, so a reader with
only the ``mcap`` package and numpy gets the arrays back. Chunks are small (about four flow
frames) and flushed to the OS as soon as they are written, so a killed recorder loses at most
the open chunk and leaves a file whose complete chunks read back. Sequence gaps are counted
and reported; repeats of a frame (lockstep re-sends) are recorded once.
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
from bee_sitl.frames import DEFAULT_ENDPOINT, FLOW_HEADER, GapCounter, zenoh_config
from bee_sitl.progress import interactive

FLOW_ENCODING = "bee-sitl-flow-v1"
CHUNK_SIZE = 256 * 1024
FLOW_SCHEMA = f"""bee-sitl flow frame, version 1.
Message data = {FLOW_HEADER.size}-byte header + payload.
Header, little-endian struct '{FLOW_HEADER.format}': magic b'BEEF', uint16 version, uint16 C,
uint16 H, uint16 W, uint16 padding, 2 bytes padding, uint64 seq, float64 sim time [s],
float64[3] position NED [m], float64[3] velocity NED [m/s], float64[3] roll pitch yaw [rad].
Payload: float32 little-endian, C-order (C, H, W): |flow|/f [rad/s], udot/|flow|, vdot/|flow|.
"""
STATE_SCHEMA = {"type": "object", "title": "bee-sitl vehicle state", "properties": {
    "seq": {"type": "integer"}, "t": {"type": "number"}, "tunnel": {"type": "string"},
    "position": {"type": "array"}, "velocity": {"type": "array"}, "euler": {"type": "array"},
    "armed": {"type": "boolean"}, "mode": {"type": "string"}, "phase": {"type": "string"}}}
COMMAND_SCHEMA = {"type": "object", "title": "bee-sitl onboard command", "properties": {
    "seq": {"type": "integer"}, "t": {"type": "number"}, "action": {"type": "array"},
    "target": {"type": "array"}}}


class Recorder:
    """Writes what a Zenoh subscriber receives; thread-safe, one writer."""

    def __init__(self, out: str | Path) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(out)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = self.path.open("wb")  # buffered (raw writes may be partial); flushed below
        self._w = Writer(self._fh, chunk_size=CHUNK_SIZE, compression=CompressionType.LZ4)
        self._w.start(profile="", library="bee-sitl")
        self._lock = threading.Lock()
        self._schemas = {
            "flow": self._w.register_schema("bee_sitl.FlowFrame", FLOW_ENCODING,
                                            FLOW_SCHEMA.encode()),
            "state": self._w.register_schema("bee_sitl.State", "jsonschema",
                                             json.dumps(STATE_SCHEMA).encode()),
            "command": self._w.register_schema("bee_sitl.Command", "jsonschema",
                                               json.dumps(COMMAND_SCHEMA).encode()),
        }
        self._channels: dict[str, int] = {}
        self.gaps: dict[str, GapCounter] = {}
        self.counts: dict[str, int] = {}
        self.repeats = 0
        self.closed = False

    def _channel(self, key: str) -> int:
        if key not in self._channels:
            kind = key.rsplit("/", 1)[-1]
            if kind == "flow":
                self._channels[key] = self._w.register_channel(key, FLOW_ENCODING,
                                                               self._schemas["flow"])
            elif kind in ("state", "command"):
                self._channels[key] = self._w.register_channel(key, "json", self._schemas[kind])
            else:
                self._channels[key] = self._w.register_channel(key, "application/octet-stream",
                                                               0)
        return self._channels[key]

    def write(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        now = time.time_ns()
        with self._lock:
            if self.closed:
                return
            seq, sim_ns = 0, now
            if key.endswith("/flow") and attachment and len(attachment) == FLOW_HEADER.size:
                h = FLOW_HEADER.unpack(attachment)
                seq, sim_ns = h[6], round(h[7] * 1e9)
                gaps = self.gaps.setdefault(key, GapCounter())
                if gaps.last is not None and seq <= gaps.last:
                    self.repeats += 1
                    return
                gaps.see(seq)
                data = attachment + payload
            else:
                data = payload
                if key.endswith(("/state", "/command")):
                    try:
                        msg = json.loads(payload)
                        seq, sim_ns = int(msg.get("seq", 0)), round(float(msg.get("t", 0)) * 1e9)
                    except (ValueError, TypeError):
                        pass
            self._w.add_message(self._channel(key), log_time=now, data=data,
                                publish_time=sim_ns, sequence=seq)
            self._fh.flush()  # a finished chunk reaches the OS now, so a kill cannot lose it
            self.counts[key] = self.counts.get(key, 0) + 1

    def summary(self) -> dict[str, Any]:
        return {"messages": dict(self.counts), "repeats_dropped": self.repeats,
                "lost": {k: g.lost for k, g in self.gaps.items()}}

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
class RecordConfig:
    """``bee-sitl record``: every default here is the command's default."""

    out: str = field(default="", metadata=option("the .mcap file to write", required=True))
    key: str = field(default="bee/**", metadata=option("Zenoh key expression"))
    zenoh_connect: tuple[str, ...] = field(default=(DEFAULT_ENDPOINT,), metadata=option(
        "Zenoh endpoint to connect to (repeatable)", repeat=True))
    duration: float | None = field(default=None, metadata=option(
        "wall seconds, then stop (default: until Ctrl-C)", parse=float, positive=True))
    quiet: bool = field(default=False, metadata=option("no progress line"))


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
    return 0 if lost == 0 else 1
