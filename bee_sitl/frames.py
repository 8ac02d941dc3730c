"""What crosses Zenoh: key expressions, the session config, and the flow-frame wire format.

Keys: ``bee/<vehicle>/flow`` (one frame per control period), ``bee/<vehicle>/state`` and
``bee/<vehicle>/command``. A flow frame's payload is the observation as little-endian float32,
C-order (C, H, W); its attachment is a fixed binary header (``FLOW_HEADER``, documented in
docs/frames.md) with a sequence number, so a gap is always detected, never silent. State and
command messages are small JSON objects.
"""

from __future__ import annotations

import json
import re
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"  # the sim listens here; fly and record connect
DEFAULT_VEHICLE = "1"  # --vehicle of every command: bee/1/...
FLOW_MAGIC = b"BEEF"
FLOW_VERSION = 1
# what made a frame's flow: the sim's exact flow, the sim's flow estimated from textured
# pictures, a camera node's estimate from a real camera (bee-sitl flow-node)
SOURCE_CODES = {"geometric": 0, "image": 1, "camera": 2}
SOURCE_NAMES = {v: k for k, v in SOURCE_CODES.items()}
# magic, version, C, H, W, flow source (uint16: SOURCE_CODES), 2 bytes padding, seq, sim time s,
# position NED m (3), velocity NED m/s (3),
# roll pitch yaw rad (3)
FLOW_HEADER = struct.Struct("<4s5H2xQd3d3d3d")


def key(vehicle: str, topic: str) -> str:
    return f"bee/{vehicle}/{topic}"


VEHICLE_ID = re.compile(r"[A-Za-z0-9_.-]{1,64}")  # one Zenoh key chunk, no wildcards


def parse_vehicle(text: str) -> str:
    """A vehicle id for ``bee/<vehicle>/...``: one Zenoh key chunk (no '/', '*', '$', '?',
    '#', not empty), so every key built from it is valid and matches only this vehicle."""
    if not VEHICLE_ID.fullmatch(text):
        raise ValueError(f"--vehicle {text!r}: use 1-64 letters, digits, '_', '-' or '.' "
                         "(it becomes the Zenoh key chunk bee/<vehicle>/...)")
    return text


# The one definition of ``--vehicle ID``: every command that names a vehicle's keys declares
# ``vehicle: str = field(default=DEFAULT_VEHICLE, metadata=option(**VEHICLE_OPTION))``.
VEHICLE_OPTION: dict[str, Any] = {"help": "Zenoh keys bee/<vehicle>/...", "parse": parse_vehicle}


@dataclass
class FlowFrame:
    seq: int
    t: float
    position: np.ndarray
    velocity: np.ndarray
    euler: np.ndarray
    obs: np.ndarray  # (C, H, W) float32
    source: int = 0  # SOURCE_CODES; v1 frames written before it existed carry 0 there

    @property
    def source_name(self) -> str:
        return SOURCE_NAMES.get(self.source, f"unknown ({self.source})")

    def encode(self) -> tuple[bytes, bytes]:
        """(payload, attachment) for a Zenoh put."""
        c, h, w = self.obs.shape
        att = FLOW_HEADER.pack(FLOW_MAGIC, FLOW_VERSION, c, h, w, self.source, self.seq, self.t,
                               *self.position, *self.velocity, *self.euler)
        return np.ascontiguousarray(self.obs, dtype="<f4").tobytes(), att

    @classmethod
    def decode(cls, payload: bytes, attachment: bytes) -> FlowFrame:
        if len(attachment) != FLOW_HEADER.size:
            raise ValueError(f"flow frame attachment of {len(attachment)} bytes; "
                             f"expected {FLOW_HEADER.size}")
        v = FLOW_HEADER.unpack(attachment)
        if v[0] != FLOW_MAGIC or v[1] != FLOW_VERSION:
            raise ValueError(f"flow frame header {v[0]!r} v{v[1]}: not a bee-sitl v1 frame")
        c, h, w = v[2:5]
        obs = np.frombuffer(payload, dtype="<f4")
        if obs.size != c * h * w:
            raise ValueError(f"flow frame payload of {obs.size} floats; header says {c}x{h}x{w}")
        return cls(seq=v[6], t=v[7], position=np.array(v[8:11]), velocity=np.array(v[11:14]),
                   euler=np.array(v[14:17]), obs=obs.reshape(c, h, w), source=v[5])


def encode_json(message: dict[str, Any]) -> bytes:
    return json.dumps(message, separators=(",", ":")).encode()


def _zenoh_why(exc: Exception) -> str:
    """Zenoh's error as one line, without the Rust source location it appends."""
    text = " ".join(str(exc).split())
    inner = re.search(r'msg: "(.*?)", location', text)  # Json5Err(Message { msg: "..." })
    text = inner.group(1) if inner else text
    return re.sub(r" at \S+\.rs:\d+\.?", "", text).strip(" []") or type(exc).__name__


def load_zenoh_config(path: str) -> Any:
    """Zenoh's own configuration file (JSON5), or one ValueError line naming the file.

    A ``usrpwd`` dictionary file it names must exist: otherwise Zenoh would only fail when the
    session opens, after the tunnel and the airframe were loaded."""
    import zenoh

    try:
        cfg = zenoh.Config.from_file(path)
    except Exception as exc:  # zenoh.ZError: missing file, bad JSON5, unknown key
        raise ValueError(f"--zenoh-config {path!r}: {_zenoh_why(exc)}") from None
    users = json.loads(cfg.get_json("transport/auth/usrpwd/dictionary_file"))  # JSON text
    if users and not Path(users).is_file():
        raise ValueError(f"--zenoh-config {path!r}: its usrpwd dictionary_file {users!r} "
                         "does not exist (a relative path is relative to the working folder)")
    return cfg


def check_zenoh_config(path: str) -> str:
    """``--zenoh-config``'s parser: the path, once the file has loaded (fail before work)."""
    load_zenoh_config(path)
    return path


# The one definition of ``--zenoh-config FILE``: every command that opens Zenoh declares
# ``zenoh_config: str | None = field(default=None, metadata=option(**ZENOH_CONFIG_OPTION))``.
ZENOH_CONFIG_OPTION: dict[str, Any] = {
    "help": "Zenoh configuration file (JSON5): TLS, user/password, access control; the "
            "command line still sets the endpoints (docs/frames.md, Securing Zenoh)",
    "parse": check_zenoh_config, "metavar": "FILE"}


# ``--zenoh-mode``: a peer (the default: the sim listens, the others connect, no router) or a
# client of a router (``bee-sitl router``, docs/router.md): it listens nowhere, and every
# message it sends or receives passes the router it connects to.
ZENOH_MODES = ("peer", "client")
ZENOH_MODE_OPTION: dict[str, Any] = {
    "help": "peer, or client of a bee-sitl router at --zenoh-connect (listens nowhere; "
            "docs/router.md) (default: peer, or the --zenoh-config file's mode)",
    "choices": ZENOH_MODES}


# PROTOCOL/HOST:PORT, then Zenoh's own ?metadata or #config; the protocols Zenoh links over IP
ENDPOINT = re.compile(r"(tcp|udp|tls|quic|ws)/(\[[0-9A-Fa-f:.]+\]|[^/:\[\]\s?#]+):(\d+)([?#].*)?")


def parse_endpoint(text: str) -> str:
    """A router's endpoint, ``PROTOCOL/HOST:PORT`` with a known port (what vehicles join), that
    Zenoh's own config accepts; one line saying what is expected otherwise, so a typo fails on
    the command line, not when a session opens (Zenoh alone takes ``bogus/x`` and port 99999)."""
    import zenoh

    m = ENDPOINT.fullmatch(text)
    if m is None or not 1 <= int(m.group(3)) <= 65535:
        raise ValueError(f"{text!r}: expected PROTOCOL/HOST:PORT with PROTOCOL one of tcp, udp, "
                         "tls, quic, ws and PORT 1-65535, e.g. tcp/127.0.0.1:7447")
    try:
        zenoh.Config().insert_json5("connect/endpoints", json.dumps([text]))
    except Exception as exc:  # zenoh.ZError
        raise ValueError(f"{text!r}: not a Zenoh endpoint ({_zenoh_why(exc)}); expected e.g. "
                         "tcp/127.0.0.1:7447") from None
    return text


def zenoh_config(listen: list[str] | None = None, connect: list[str] | None = None,
                 config_file: str | None = None, mode: str | None = None) -> Any:
    """Peer mode, no multicast scouting, explicit loopback endpoints: no router needed.

    A peer that connects also listens on a free loopback port, so peers that learn of each
    other through the sim (gossip) connect directly: the recorder hears fly's commands.
    ``mode`` (``--zenoh-mode``, or ``"router"`` for ``bee-sitl router``) replaces the peer
    default and the file's mode. A client listens nowhere, whatever ``listen`` says (Zenoh
    would open a listener for a client that is given one): all it hears comes through the
    endpoint it connected to, a router or the sim. Clients and routers copy every payload over
    the link, never through Zenoh's shared-memory shortcut (on by default for payloads over
    3 KB between processes of one host, a file's setting included): through a router, four
    vehicles' frames to a busy recorder lost 1-3 % of them with it, none without (a sample's
    SHM buffer is reclaimed if its reader does not reach it in time, zenoh issue #2628), and
    these streams promise never to lose a frame.

    With ``config_file`` (``--zenoh-config``) the session starts from Zenoh's own file, which
    carries the security (``transport/auth``, ``transport/link/tls``, ``access_control``) and
    may set ``mode``; the command line then overrides only what it owns: the listen and
    connect endpoints, multicast scouting (off) and, for clients and routers, shared memory
    (off). The mode is the file's (Zenoh's default, peer, if it names none; ``mode`` overrides
    it) because Zenoh's ACL can only name the sender of a message it received over a link the
    sender opened: the example files make fly and record clients of the sim, so everything
    passes the sim's ACL (docs/frames.md, Securing Zenoh).
    """
    import zenoh

    cfg = zenoh.Config() if config_file is None else load_zenoh_config(config_file)
    if mode is not None or config_file is None:
        cfg.insert_json5("mode", json.dumps(mode or "peer"))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    mode = json.loads(cfg.get_json("mode"))
    if mode in ("client", "router"):
        cfg.insert_json5("transport/shared_memory/enabled", "false")
    client = mode == "client"
    if client and not connect:
        raise ValueError("a Zenoh client needs --zenoh-connect: the router (or sim) it joins")
    listen = [] if client else list(listen or ["tcp/127.0.0.1:0"])
    for what, endpoints in (("listen", listen),
                            ("connect", list(connect or []))):
        try:
            cfg.insert_json5(f"{what}/endpoints", json.dumps(endpoints))
        except Exception as exc:  # zenoh.ZError: not PROTOCOL/ADDRESS
            raise ValueError(f"--zenoh-{what} {' '.join(endpoints)}: {_zenoh_why(exc)}; "
                             "expected e.g. tcp/127.0.0.1:7447") from None
    return cfg


def open_session(cfg: Any) -> Any:
    """``zenoh.open`` with its failures (a busy port, an unreachable router, a refused
    login) as one OSError line instead of a Rust-located traceback."""
    import zenoh

    try:
        return zenoh.open(cfg)
    except Exception as exc:  # zenoh.ZError
        raise OSError(f"Zenoh: {_zenoh_why(exc)}") from None


class GapCounter:
    """Counts sequence gaps so a lost frame is always reported."""

    def __init__(self) -> None:
        self.last: int | None = None
        self.lost = 0
        self.received = 0

    def see(self, seq: int) -> int:
        """Record a sequence number; returns how many frames were skipped before it."""
        gap = 0 if self.last is None or seq <= self.last else seq - self.last - 1
        self.lost += gap
        self.received += 1
        self.last = seq if self.last is None else max(self.last, seq)
        return gap


class FrameCheck:
    """What a consumer accepts of a flow frame before acting on it.

    Frames arrive from whoever can put on the key (a forged one made fly print "success after
    999992.80 s" and land): each is checked against the expected shape, finite values, and the
    stream so far — sequence numbers that only move forward by a plausible amount, sim time
    that moves with them, and a position that moves no faster than ``max_speed``. A frame
    that fails is refused (:meth:`check` says why) and leaves the stream's state untouched, so
    the next genuine frame is judged against the last genuine one. A repeat (same sequence
    number, a lockstep re-send) is not an error; the caller decides what a repeat means.
    """

    MAX_SEQ_JUMP = 200  # frames: 10 s at 20 Hz without one frame is not a gap, it is a lie
    TIME_SLACK_S = 1.0  # sim time may run this far from seq x period (a reset, a stall)

    def __init__(self, shape: tuple[int, int, int], period: float,
                 max_speed: float = 30.0) -> None:
        self.shape, self.period, self.max_speed = tuple(shape), period, max_speed
        self.last: FlowFrame | None = None
        self.refused = 0
        self.consecutive_refused = 0

    def check(self, f: FlowFrame) -> str | None:
        """None if ``f`` may be acted on (and it becomes the last frame), else why not."""
        why = self._why(f)
        if why is None:
            self.last = f
            self.consecutive_refused = 0
        else:
            self.refused += 1
            self.consecutive_refused += 1
        return why

    def _why(self, f: FlowFrame) -> str | None:
        if tuple(f.obs.shape) != self.shape:
            return (f"shape {'x'.join(map(str, f.obs.shape))}, expected "
                    f"{'x'.join(map(str, self.shape))}")
        values = (f.t, *f.position, *f.velocity, *f.euler)
        if not all(np.isfinite(values)) or not np.isfinite(f.obs).all():
            return "a value that is not finite"
        if np.linalg.norm(f.velocity) > self.max_speed:
            return f"speed {np.linalg.norm(f.velocity):.3g} m/s over {self.max_speed:g}"
        last = self.last
        if last is None:
            return None
        steps = f.seq - last.seq
        if steps < 0:
            return f"sequence {f.seq} after {last.seq}"
        if steps > self.MAX_SEQ_JUMP:
            return f"sequence jump {last.seq} -> {f.seq}"
        dt = f.t - last.t
        if not 0.0 <= dt <= steps * self.period + self.TIME_SLACK_S or (steps and dt == 0.0):
            return f"sim time {last.t:.3f} -> {f.t:.3f} s over {steps} frames"
        moved = float(np.linalg.norm(np.asarray(f.position) - last.position))
        if moved > self.max_speed * dt + 0.5:
            return f"a jump of {moved:.3g} m in {dt:.3g} s"
        return None
