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
from typing import Any

import numpy as np

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"  # the sim listens here; fly and record connect
FLOW_MAGIC = b"BEEF"
FLOW_VERSION = 1
# magic, version, C, H, W, padding (uint16 + 2 bytes), seq, sim time s,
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


@dataclass
class FlowFrame:
    seq: int
    t: float
    position: np.ndarray
    velocity: np.ndarray
    euler: np.ndarray
    obs: np.ndarray  # (C, H, W) float32

    def encode(self) -> tuple[bytes, bytes]:
        """(payload, attachment) for a Zenoh put."""
        c, h, w = self.obs.shape
        att = FLOW_HEADER.pack(FLOW_MAGIC, FLOW_VERSION, c, h, w, 0, self.seq, self.t,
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
                   euler=np.array(v[14:17]), obs=obs.reshape(c, h, w))


def encode_json(message: dict[str, Any]) -> bytes:
    return json.dumps(message, separators=(",", ":")).encode()


def zenoh_config(listen: list[str] | None = None, connect: list[str] | None = None) -> Any:
    """Peer mode, no multicast scouting, explicit loopback endpoints: no router needed.

    A peer that connects also listens on a free loopback port, so peers that learn of each
    other through the sim (gossip) connect directly: the recorder hears fly's commands.
    """
    import zenoh

    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("listen/endpoints", json.dumps(list(listen or ["tcp/127.0.0.1:0"])))
    cfg.insert_json5("connect/endpoints", json.dumps(list(connect or [])))
    return cfg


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
