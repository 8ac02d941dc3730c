"""`bee-sitl sim --physics-for ardupilot`: our world as the physics of ArduPilot's SITL.

Why: our own autopilot (vehicle/autopilot) is a model of ArduCopter; this lets the real
firmware fly the same airframe in the same tunnel, so ``bee-sitl fly`` can be held against
ArduCopter itself. ArduPilot's JSON SITL backend (``--model JSON:127.0.0.1``) sends one binary
servo packet per physics frame to UDP port 9002 and blocks until it gets one JSON line back
(lockstep: ArduPilot drives the clock). Each packet's PWM becomes the four ESC commands of
``vehicle.Quadrotor`` (its flight controller bypassed), the airframe advances one frame, and
the reply carries the IMU, pose and velocity. Every control period the camera renders and
the frame goes out on Zenoh exactly as from ``bee_sitl.flight.sim``. The protocol as
implemented, and the decisions on time, lost, repeated and backward frames: docs/ardupilot.md.
"""

from __future__ import annotations

import json
import math
import select
import signal
import socket
import struct
import sys
from typing import Any

from bee_sitl.flight.config import DEFAULT_JSON_PORT, SimConfig
from bee_sitl.flight.external import ExternalPhysics

FRAME_RATE_HZ = 400  # our physics rate = ArduPilot's SIM_RATE_HZ (ardupilot-quad450.parm)
# servo packets, little-endian (x86/ARM): magic, frame_rate, frame_count, pwm[16 | 32]
SERVO_16 = struct.Struct("<HHI16H")  # 40 bytes, magic 18458
SERVO_32 = struct.Struct("<HHI32H")  # 72 bytes, magic 29569 (SERVO_32_ENABLE 1)
MAGIC = {18458: SERVO_16, 29569: SERVO_32}
PWM_MIN, PWM_MAX = 1000.0, 2000.0  # ArduCopter's MOT_PWM_MIN / MOT_PWM_MAX in the .parm
RANGE_MAX = 40.0  # m, rng_1 (a downward rangefinder) reports at most this
POLL_S = 0.1  # s, the receive loop wakes this often to see a stop request


def esc_commands(pwm: tuple[int, ...]) -> list[float]:
    """Servo outputs 1..4 (ArduCopter QuadX motors 1..4) as ESC commands in [0, 1].

    The airframe's ESC is thrust-linearised (thrust = command x T_max), which is what
    ArduCopter assumes with MOT_THST_EXPO 0, so the command is the PWM's linear fraction.
    """
    return [min(1.0, max(0.0, (p - PWM_MIN) / (PWM_MAX - PWM_MIN))) for p in pwm[:4]]


class JsonPhysics(ExternalPhysics):
    """The physics end of ArduPilot's JSON SITL protocol, on a UDP socket (127.0.0.1)."""

    source, flier = "ardupilot", "ArduPilot"

    def __init__(self, opt: SimConfig, json_port: int | None = None,
                 publish: bool = True) -> None:
        """``opt``: a ``SimConfig`` (tunnel, camera, airframe, vehicle, listen, seed, spawn,
        start); ``json_port`` 0 binds a free port (``self.port`` tells which)."""
        super().__init__(opt, FRAME_RATE_HZ, publish)
        self.air = opt.start == "air"
        port = DEFAULT_JSON_PORT if json_port is None else json_port
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.port: int = self.sock.getsockname()[1]
        self.packets = 0  # servo packets answered (repeats included)
        self.lost = 0  # frames skipped by frame_count
        self.repeats = 0  # packets with the last frame_count again
        self.restarts = 0  # frame_count went backwards
        self.refused_rates: set[int] = set()
        self.stopping = False
        self.reset()

    # ---- the vehicle ------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the spawn (on the floor, or hovering at it with ``start="air"``), t = 0."""
        self.place(self.air)
        self.last_frame: int | None = None
        self.reply: bytes = b""
        self.publish()

    def state(self) -> dict[str, Any]:
        return {"frames_lost": self.lost}

    # ---- the protocol -----------------------------------------------------------------------
    def frame_steps(self, frame_rate: int) -> int:
        """Physics steps per frame: 1/frame_rate must be a whole number of them."""
        if frame_rate > 0 and self.rate % frame_rate == 0:
            return self.rate // frame_rate
        if frame_rate not in self.refused_rates:
            self.refused_rates.add(frame_rate)
            print(f"ardupilot: frame_rate {frame_rate} Hz refused (1/{frame_rate} s is not a "
                  f"whole number of {self.rate} Hz physics steps): stepping 1/{self.rate} s; "
                  f"set SIM_RATE_HZ {self.rate}", file=sys.stderr, flush=True)
        return 1

    def handle(self, data: bytes) -> bytes | None:
        """One servo packet -> the JSON line answering it (None: not a servo packet)."""
        if len(data) < 2:
            return None
        layout = MAGIC.get(int.from_bytes(data[:2], "little"))
        if layout is None or len(data) != layout.size:
            return None
        _, frame_rate, frame, *pwm = layout.unpack(data)
        self.packets += 1
        if self.last_frame is not None and frame == self.last_frame:
            self.repeats += 1  # our answer was lost or late: the same answer, time stands
            return self.reply
        if self.last_frame is not None and frame < self.last_frame:
            self.restarts += 1  # ArduPilot restarted: its frame_count starts again
            print(f"ardupilot: frame_count {frame} after {self.last_frame}: ArduPilot "
                  "restarted, vehicle back at the spawn", file=sys.stderr, flush=True)
            self.reset()
        frames = 1
        if self.last_frame is not None and frame > self.last_frame + 1:
            frames = frame - self.last_frame  # lost packets: time follows frame_count
            self.lost += frames - 1
        self.last_frame = frame
        self.quad.set_motor_commands(esc_commands(tuple(pwm)))
        self.advance(frames * self.frame_steps(frame_rate))
        self.reply = self.encode()
        return self.reply

    def encode(self) -> bytes:
        """The state now as SIM_JSON reads it: one line, preceded and ended by a newline.

        ``velocity`` comes before ``velocity_wind``: SIM_JSON finds keys by substring, first
        match. Floats are Python's shortest repr, so equal states give equal bytes.
        """
        s = self.quad.state
        msg: dict[str, Any] = {
            "timestamp": self.steps / self.rate,
            "imu": {"gyro": s.body_rates.tolist(), "accel_body": s.specific_force.tolist()},
            "position": s.position.tolist(),
            "quaternion": s.quaternion.tolist(),
            "velocity": s.velocity.tolist(),
            "velocity_wind": self.quad.air_velocity().tolist(),
        }
        down = float(s.R_world_from_body[2, 2])  # body z (down) against world down
        if down > 0.1:
            msg["rng_1"] = min(RANGE_MAX, float(-s.position[2]) / down)
        return ("\n" + json.dumps(msg, separators=(",", ":"), allow_nan=False)
                + "\n").encode("ascii")

    def serve(self, duration: float = math.inf) -> int:
        """Answer packets until ``stopping`` or ``duration`` s of sim time; lockstep: the clock
        only moves when a packet comes."""
        while not self.stopping and self.steps / self.rate < duration:
            ready, _, _ = select.select([self.sock], [], [], POLL_S)
            if not ready:
                continue
            data, addr = self.sock.recvfrom(4096)
            reply = self.handle(data)
            if reply is not None:
                self.sock.sendto(reply, addr)  # back to where the packet came from
        return 0

    def close(self) -> None:
        self.sock.close()
        super().close()


def run(opt: SimConfig) -> int:
    """The world process for ArduPilot: ``opt`` is the ``SimConfig`` (with ``json_port``)."""
    port = int(opt.json_port)
    phys = JsonPhysics(opt, port)

    def stop(*_: Any) -> None:
        phys.stopping = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    if not opt.quiet:
        print(f"ardupilot: JSON physics on udp 127.0.0.1:{phys.port}, {phys.rate} Hz frames; "
              "start ArduPilot with --model JSON:127.0.0.1 (docs/ardupilot.md)",
              file=sys.stderr, flush=True)
    try:
        return phys.serve(opt.duration)
    finally:
        phys.close()
        if not opt.quiet:
            print(f"ardupilot: {phys.packets} packets, {phys.lost} frames lost, "
                  f"{phys.repeats} repeated, {phys.restarts} restarts, crashed: {phys.crashed}",
                  file=sys.stderr, flush=True)
