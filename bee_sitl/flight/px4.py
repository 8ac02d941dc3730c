"""`bee-sitl sim --physics-for px4`: our world as the simulator of PX4's SITL.

Why: as ``bee_sitl.flight.ardupilot`` does for ArduCopter, this lets the real PX4 firmware fly
our airframe in our tunnels, so ``bee-sitl fly`` can be held against a second real autopilot.
PX4's simulator interface (``simulator_mavlink``, what Gazebo-classic and jMAVSim speak) is
MAVLink over TCP: the simulator listens on 127.0.0.1:4560, PX4 connects, the simulator sends
HIL_SENSOR (and HIL_GPS, HIL_STATE_QUATERNION) and PX4 answers each with
HIL_ACTUATOR_CONTROLS, whose controls[0..3] in [0, 1] drive ``vehicle.Quadrotor``'s four ESCs
directly (our flight controller bypassed). Every control period the camera renders and the
frame goes out on Zenoh exactly as from ``bee_sitl.flight.sim``.

**Lockstep.** PX4's clock is the HIL_SENSOR ``time_usec`` (``px4_clock_settime``): nothing
moves in PX4 between two of them, and nothing moves here until PX4 has answered. The loop,
per sensor period (4 ms: PX4's IMU_INTEG_RATE of 250 Hz in SITL; two 500 Hz physics steps; a
50 ms control period is 25 steps): advance the airframe with the last controls, send the
sensors of the new instant, then, once PX4 has answered at least once (its first answer comes
~72 ms of sim time after it connects), wait for the HIL_ACTUATOR_CONTROLS stamped with that
instant (PX4 stamps its answers with its own clock, which that HIL_SENSOR set), as long as
it takes. An answer stamped earlier (PX4 answers twice now and then while it boots) drives
the motors but does not end the wait. There is deliberately no wall-clock timeout: a PX4
slowed by a loaded machine only slows the simulation, both clocks stop together and the
flight is the same; giving up would advance the physics on stale motors, which PX4 can
never know. A wait past ``SLOW_S`` says so once on stderr; a closed connection (PX4 stopped)
puts the vehicle back at the spawn and waits for PX4 to connect again. Before PX4's first
answer the sensors go out unanswered, paced, as Gazebo does. Simulated time is paced at
``--speedup`` x wall time; when PX4 (or we) fall behind by more than ``MAX_LAG_S`` the pace
restarts from there (no sprint). The protocol as implemented, and what was checked: docs/px4.md.
"""

from __future__ import annotations

import json
import math
import select
import signal
import socket
import sys
import time
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from bee_sitl.flight.config import DEFAULT_HIL_PORT, SimConfig
from bee_sitl.flight.external import ExternalPhysics
from bee_sitl.flight.hil_sensors import HilSensors
from vehicle.autopilot.core import MAX_LAG_S

PHYSICS_HZ = 500  # physics steps: whole numbers per sensor period (2) and control period (25)
SENSOR_HZ = 250  # HIL_SENSOR, PX4's IMU_INTEG_RATE: the lockstep clock
MAG_EVERY, BARO_EVERY, GPS_EVERY, TRUTH_EVERY = 2, 5, 25, 5  # 125, 50, 10, 50 Hz
ARMED_FLAG = 128  # HIL_ACTUATOR_CONTROLS.mode: MAV_MODE_FLAG_SAFETY_ARMED
POLL_S = 0.1  # s, waits wake this often to see a stop request
SLOW_S = 5.0  # s of wall time without an answer: one line, and the wait goes on
SOURCE = (1, 200)  # our system / component id on the link (Gazebo-classic's mavlink_interface)


def esc_commands(controls: Any) -> list[float]:
    """HIL_ACTUATOR_CONTROLS.controls[0..3] (PX4 motors 1..4, 0..1 through pwm_out_sim) as
    ESC commands: PX4's quad-x numbers its motors as ArduCopter's QuadX does, which is our
    airframe's order; NaN or out of range is clipped (an ESC sees no NaN)."""
    return [min(1.0, max(0.0, float(c))) if math.isfinite(c) else 0.0 for c in controls[:4]]


class HilPhysics(ExternalPhysics):
    """The simulator end of PX4's HIL protocol, on a TCP socket (127.0.0.1 only)."""

    source, flier = "px4", "PX4"

    def __init__(self, opt: SimConfig, hil_port: int | None = None,
                 publish: bool = True) -> None:
        """``opt``: a ``SimConfig`` (tunnel, camera, airframe, vehicle, Zenoh, seed, spawn,
        home, speedup); ``hil_port`` 0 binds a free port (``self.port`` tells which)."""
        if opt.start == "air":
            raise ValueError("--start air with --physics-for px4: PX4 boots disarmed on the "
                             "ground and takes off itself; leave --start out")
        super().__init__(opt, PHYSICS_HZ, publish)
        self.sensors = HilSensors(opt.home, seed=opt.seed)
        self.per_sensor = self.rate // SENSOR_HZ  # physics steps per HIL_SENSOR
        assert self.per_sensor * SENSOR_HZ == self.rate  # and a frame is 25 steps, 12.5 sensors
        self.speedup = opt.speedup
        port = DEFAULT_HIL_PORT if hil_port is None else hil_port
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind(("127.0.0.1", port))
        self.server.listen(1)
        self.port: int = self.server.getsockname()[1]
        self.conn: socket.socket | None = None
        self.mav = mavlink.MAVLink(None, srcSystem=SOURCE[0], srcComponent=SOURCE[1])
        self.mav.robust_parsing = True
        self.connections = 0
        self.sent = 0  # HIL_SENSOR messages since the last reset
        self.replies = 0  # HIL_ACTUATOR_CONTROLS received (all connections)
        self.late = 0  # replies stamped before the HIL_SENSOR just sent
        self.armed = False
        self.stalled_s = 0.0
        self.stopping = False
        self.reset()

    # ---- the vehicle ------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the spawn on the floor, motors stopped and ours to drive, t = 0."""
        self.place()
        self.quad.set_motor_commands([0.0] * 4)  # external mode from the start: PX4's ESCs
        self.scene.reset_camera()
        self.sent = 0
        self.answering = False  # PX4 has answered a HIL_SENSOR since the reset
        self.publish()

    @property
    def time_usec(self) -> int:
        """PX4's clock: physics time since the reset, µs, exact."""
        return self.steps * 1_000_000 // self.rate

    def state(self) -> dict[str, Any]:
        return {"armed": self.armed, "stalled_s": round(self.stalled_s, 3)}

    # ---- the protocol -----------------------------------------------------------------------
    def messages(self) -> bytes:
        """This instant's sensors: HIL_SENSOR always; the magnetometer, barometer, GPS and
        ground truth every MAG_EVERY, BARO_EVERY... sensor periods, starting with the first."""
        n, s, t = self.sent, self.quad.state, self.time_usec
        r = self.sensors.read(s)
        out = [self.sensors.hil_sensor(self.mav, r, t, mag=n % MAG_EVERY == 0,
                                       baro=n % BARO_EVERY == 0)]
        if n % GPS_EVERY == 0:
            out.append(self.sensors.hil_gps(self.mav, r, s.velocity, t))
        if n % TRUTH_EVERY == 0:
            out.append(self.sensors.hil_state(self.mav, s, r, self.quad.air_velocity(), t))
        return b"".join(m.pack(self.mav) for m in out)

    def receive(self, timeout: float) -> int | None:
        """Read what PX4 sent within ``timeout`` s: the last HIL_ACTUATOR_CONTROLS's controls
        now drive the motors. Returns how many answered the HIL_SENSOR just sent (stamped
        with its time: PX4 stamps them with its clock, which that message set); None once
        PX4 closed the connection."""
        assert self.conn is not None
        ready, _, _ = select.select([self.conn], [], [], timeout)
        if not ready:
            return 0
        try:
            data = self.conn.recv(65536)
        except OSError:
            data = b""
        if not data:
            return None
        current, last = 0, None
        for msg in self.mav.parse_buffer(data) or []:
            if msg.get_msgId() == mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS:
                last = msg
                self.replies += 1
                if msg.time_usec >= self.time_usec:
                    current += 1
                else:
                    self.late += 1  # a second answer to an earlier one (PX4, at boot)
        if last is not None:
            self.armed = bool(last.mode & ARMED_FLAG)
            self.quad.set_motor_commands(esc_commands(last.controls))
        return current

    def step(self) -> bool:
        """One sensor period (see the module's docstring); False if PX4 went away."""
        assert self.conn is not None
        self.advance(self.per_sensor)
        try:
            self.conn.sendall(self.messages())
        except OSError:
            return False
        self.sent += 1
        if not self.answering:  # PX4 booting: nothing waited for until it answers once
            seen = self.replies
            if self.receive(0.0) is None:
                return False
            self.answering = self.replies > seen
            return True
        waited, warned = time.monotonic(), False
        while not self.stopping:
            got = self.receive(POLL_S)
            if got is None:
                return False
            if got:
                return True
            if not warned and time.monotonic() - waited > SLOW_S:
                warned = True
                print(f"px4: no HIL_ACTUATOR_CONTROLS for {SLOW_S:g} s after the HIL_SENSOR "
                      f"of t={self.steps / self.rate:.3f} s; lockstep: still waiting",
                      file=sys.stderr, flush=True)
        return True

    def accept(self) -> bool:
        """Wait up to POLL_S for PX4 to connect; a second connection is a new PX4: the
        vehicle goes back to the spawn."""
        ready, _, _ = select.select([self.server], [], [], POLL_S)
        if not ready:
            return False
        self.conn, addr = self.server.accept()
        self.conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        if self.connections:
            self.reset()
        self.connections += 1
        print(f"px4: PX4 connected from {addr[0]}:{addr[1]}", file=sys.stderr, flush=True)
        return True

    def drop(self) -> None:
        """PX4 closed the connection (stopped or restarted)."""
        if self.conn is not None:
            self.conn.close()
            self.conn = None
            print(f"px4: PX4 closed the connection at t={self.steps / self.rate:.2f} s; "
                  "waiting for it to connect again", file=sys.stderr, flush=True)

    def serve(self, duration: float = math.inf) -> int:
        """Until ``stopping`` or ``duration`` s of sim time; paced at the speed-up."""
        pace_wall, pace_sim = time.monotonic(), 0.0
        while not self.stopping and self.steps / self.rate < duration:
            if self.conn is None:
                if self.accept():
                    pace_wall, pace_sim = time.monotonic(), self.steps / self.rate
                continue
            if not self.step():
                self.drop()
                continue
            t = self.steps / self.rate
            ahead = (t - pace_sim) / self.speedup - (time.monotonic() - pace_wall)
            if ahead < -MAX_LAG_S:  # PX4 or we fell behind: the pace goes on from here
                self.stalled_s -= ahead
                pace_wall, pace_sim = time.monotonic(), t
            elif ahead > 0.0:
                time.sleep(ahead)
        return 0

    def stats(self) -> dict[str, Any]:
        """The run's counts, for the exit line and ``--stats``."""
        return {"sim_s": self.steps / self.rate, "hil_sensor": self.sent,
                "replies": self.replies, "late": self.late, "connections": self.connections,
                "stalled_s": self.stalled_s, "min_clearance": self.min_clearance,
                "crashed": self.crashed}

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None
        self.server.close()
        super().close()


def run(opt: SimConfig) -> int:
    """The world process for PX4: ``opt`` is the ``SimConfig`` (with ``hil_port``)."""
    phys = HilPhysics(opt, int(opt.hil_port))

    def stop(*_: Any) -> None:
        phys.stopping = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    if not opt.quiet:
        print(f"px4: HIL simulator on tcp 127.0.0.1:{phys.port} ({SENSOR_HZ} Hz sensors, "
              f"{phys.rate} Hz physics, home {opt.home[0]:.6f},{opt.home[1]:.6f} with the "
              f"{phys.sensors.field.name} magnetic field); start PX4 none_iris (docs/px4.md)",
              file=sys.stderr, flush=True)
    try:
        return phys.serve(opt.duration)
    finally:
        phys.close()
        if opt.stats:
            Path(opt.stats).write_text(json.dumps(phys.stats()))
        if not opt.quiet:
            s = phys.stats()
            print(f"px4: {s['hil_sensor']} HIL_SENSOR, {s['replies']} replies ({s['late']} "
                  f"late), {s['connections']} connections, {s['stalled_s']:.1f} s stalled, "
                  f"crashed: {s['crashed']}", file=sys.stderr, flush=True)
