"""A stand-in for ArduPilot's side of the JSON SITL protocol (test fixture only).

Written from the protocol as ArduPilot's SIM_JSON documents and parses it, not from its
code: servo packets ``<HHI16H`` (magic 18458, frame_rate, frame_count, 16 PWM), one per
frame, each waited on for the reply; the reply stream is split at newlines and only a line
with a newline both before and after it is read; keys are found by substring search (section
first, then key), a number read two characters after the key's name, a vector by skipping to
the first character that starts a number. Missing ``timestamp``, ``imu/gyro``,
``imu/accel_body`` or ``velocity``, or neither ``attitude`` nor ``quaternion``: the reply is
dropped, as the firmware drops it.
"""

from __future__ import annotations

import re
import socket
import struct
from collections.abc import Sequence
from typing import Any

SERVO_16 = struct.Struct("<HHI16H")
MAGIC_16 = 18458
NUMBER = re.compile(r"-?\d+(\.\d*)?([eE][-+]?\d+)?")
# (section, key, how many numbers; 0 = a scalar), required
KEYS = [("", "timestamp", 0, True), ("imu", "gyro", 3, True), ("imu", "accel_body", 3, True),
        ("", "position", 3, False), ("", "attitude", 3, False), ("", "quaternion", 4, False),
        ("", "velocity", 3, True), ("", "rng_1", 0, False), ("", "velocity_wind", 3, False)]


def _numbers(text: str, count: int) -> list[float] | None:
    out: list[float] = []
    p = 0
    for i in range(count):
        while p < len(text) and not (text[p] == "-" or text[p].isdigit()):
            p += 1
        m = NUMBER.match(text, p)
        if m is None:
            return None
        out.append(float(m.group()))
        p = m.end()
        while p < len(text) and text[p] not in ",]":
            p += 1
        if i < count - 1:
            if p >= len(text) or text[p] != ",":
                return None
            p += 1
    return out


def parse(line: str) -> dict[str, Any] | None:
    """One line as SIM_JSON reads it: {key: float | [floats]} or None if it would drop it."""
    got: dict[str, Any] = {}
    for section, name, count, required in KEYS:
        p = line.find(section)
        if p < 0:
            if required:
                return None
            continue
        p = line.find(name, p + len(section) + 1)
        if p < 0:
            if required:
                return None
            continue
        rest = line[p + len(name) + 2:]
        if count == 0:
            m = NUMBER.match(rest.lstrip())
            got[name] = float(m.group()) if m else 0.0
        else:
            v = _numbers(rest, count)
            if v is None:
                return None
            got[name] = v
    if "attitude" not in got and "quaternion" not in got:
        return None
    return got


class ArduPilotStandIn:
    """Sends servo packets to the physics at 127.0.0.1:port and reads the replies."""

    def __init__(self, port: int, frame_rate: int = 400, timeout: float = 10.0) -> None:
        self.addr = ("127.0.0.1", port)
        self.frame_rate = frame_rate
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(timeout)
        self.frame_count = 0
        self.buffer = b""
        self.raw: list[bytes] = []  # every datagram received, as received

    def send(self, pwm: Sequence[int], frame_count: int | None = None) -> None:
        n = self.frame_count if frame_count is None else frame_count
        values = list(pwm) + [0] * (16 - len(pwm))
        self.sock.sendto(SERVO_16.pack(MAGIC_16, self.frame_rate, n, *values), self.addr)

    def receive(self) -> dict[str, Any] | None:
        """The next datagram; the newest line framed by newlines, parsed (None: dropped)."""
        data, _ = self.sock.recvfrom(65000)
        self.raw.append(data)
        self.buffer += data
        end = self.buffer.rfind(b"\n")
        start = self.buffer.rfind(b"\n", 0, end) if end > 0 else -1
        if start < 0:
            return None
        line = self.buffer[start + 1:end].decode("ascii")
        self.buffer = self.buffer[end:]
        return parse(line)

    def frame(self, pwm: Sequence[int], frame_count: int | None = None) -> dict[str, Any]:
        """One lockstep frame: send, wait for the reply; frame_count then counts on."""
        self.send(pwm, frame_count)
        reply = self.receive()
        assert reply is not None, f"reply dropped: {self.raw[-1]!r}"
        if frame_count is not None:
            self.frame_count = frame_count
        self.frame_count += 1
        return reply

    def fly(self, pwm: Sequence[int], frames: int) -> list[dict[str, Any]]:
        return [self.frame(pwm) for _ in range(frames)]

    def close(self) -> None:
        self.sock.close()
