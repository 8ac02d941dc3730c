"""`bee-sitl view`: a flight live in Foxglove, over Foxglove's WebSocket protocol.

A Zenoh subscriber like the recorder, whose samples go through the same ``foxglove.Converter``
and out through foxglove-sdk's WebSocket server (``foxglove.start_server``) instead of into a
file, so a live flight shows exactly the channels of its recording. The server binds
127.0.0.1 only, on its own ``foxglove.Context`` (nothing else logged in the process reaches
it), advertises the ``time`` capability and broadcasts the simulation time of every frame, so
the viewer's clock is the sim's. Open Foxglove, "Open connection", ``ws://127.0.0.1:8765``.
"""

from __future__ import annotations

import sys
import threading
from dataclasses import dataclass, field
from typing import Any

from bee_sitl.config import option
from bee_sitl.frames import open_session, zenoh_config
from bee_sitl.progress import interactive
from bee_sitl.recording.foxglove import Converter, Message
from bee_sitl.recording.writer import SubscriberConfig, check_key, serve_until_stopped

HOST = "127.0.0.1"


@dataclass
class ViewConfig(SubscriberConfig):
    """``bee-sitl view``: every default here is the command's default."""

    port: int = field(default=8765, metadata=option(
        "WebSocket port on 127.0.0.1 (0: any free port)", minimum=0))


class LiveServer:
    """Converted samples logged to foxglove-sdk channels of one WebSocket server."""

    def __init__(self, port: int = 8765, name: str = "bee-sitl",
                 converter: Converter | None = None) -> None:
        import foxglove
        from foxglove.websocket import Capability

        self._foxglove = foxglove
        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=name, host=HOST, port=port,
                                                context=self.context,
                                                capabilities=[Capability.Time])
        except RuntimeError as exc:  # FoxgloveError: the port is taken, most likely
            raise OSError(f"WebSocket server on {HOST}:{port}: {exc}; "
                          "choose another port with --port") from None
        self.converter = converter or Converter()
        self.channels: dict[str, Any] = {}
        self.frames = 0
        self._lock = threading.Lock()
        self._closed = False

    @property
    def port(self) -> int:
        return self.server.port

    def _channel(self, m: Message) -> Any:
        if m.topic not in self.channels:
            fg = self._foxglove
            self.channels[m.topic] = fg.Channel(
                m.topic, schema=fg.Schema(name=m.schema.name, encoding=m.schema.encoding,
                                          data=m.schema.data),
                message_encoding=m.schema.message_encoding, context=self.context)
        return self.channels[m.topic]

    def write(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        """One Zenoh sample to every channel it feeds (the Zenoh callback; thread-safe)."""
        with self._lock:
            if self._closed:
                return
            messages = self.converter.convert(key, payload, attachment)
            for m in messages:
                self._channel(m).log(m.data, log_time=m.log_time)
            if messages and key.endswith("/flow"):
                self.frames += 1
                self.server.broadcast_time(messages[0].log_time)

    def close(self) -> None:
        with self._lock:
            self._closed = True
            for ch in self.channels.values():
                ch.close()
            self.server.stop()


class View:
    """A Zenoh subscriber feeding a ``LiveServer``; ``close()`` ends both (also on ``with``)."""

    def __init__(self, cfg: ViewConfig) -> None:

        check_key(cfg.key)  # one line for a key Zenoh refuses, before the server starts
        self.live = LiveServer(cfg.port)
        try:
            self.session = open_session(zenoh_config(connect=list(cfg.zenoh_connect),
                                                   config_file=cfg.zenoh_config,
                                                   mode=cfg.zenoh_mode))
        except Exception:
            self.live.close()
            raise
        self.subscriber = self.session.declare_subscriber(
            cfg.key, lambda s: self.live.write(
                str(s.key_expr), s.payload.to_bytes(),
                s.attachment.to_bytes() if s.attachment else None))

    @property
    def port(self) -> int:
        return self.live.port

    def close(self) -> None:
        self.subscriber.undeclare()
        self.session.close()
        self.live.close()

    def __enter__(self) -> View:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()


def run(cfg: ViewConfig) -> int:
    """Serve until SIGINT/SIGTERM (or cfg.duration wall seconds); say what was served."""
    quiet = cfg.quiet or not interactive()
    view = View(cfg)
    print(f"view: ws://{HOST}:{view.port} (Foxglove: Open connection -> Foxglove WebSocket), "
          f"Zenoh {', '.join(cfg.zenoh_connect)} {cfg.key}", file=sys.stderr, flush=True)
    try:
        serve_until_stopped(cfg, threading.Event(), None if quiet else
                            lambda: f"view: {view.live.frames} frames served")
    finally:
        view.close()
    c = view.live.converter
    lost = sum(g.lost for g in c.gaps.values())
    print(f"{'' if quiet else chr(10)}view: {view.live.frames} frames, {lost} lost "
          f"(sequence gaps), {c.repeats} repeats dropped", file=sys.stderr)
    return 0
