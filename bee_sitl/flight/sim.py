"""`bee-sitl sim`: the world, the JSBSim airframe, the simulated autopilot and the camera.

One process, one clock (simulation time). Every control period it steps the autopilot (which
advances the airframe), checks collisions, renders the camera and publishes the flow frame on
Zenoh ``bee/<vehicle>/flow`` and the state on ``bee/<vehicle>/state``.

``--speedup N`` paces simulation time at N × wall time and applies setpoints when they arrive,
as on a real drone. ``--lockstep`` advances one control period only after the setpoint
answering the last frame arrived, whenever the autopilot is following setpoints (GUIDED,
armed, airborne): deterministic, and as fast as the processes allow. While it waits it re-sends
the last frame (same sequence number) so a subscriber that joined late still gets it.
"""

from __future__ import annotations

import json
import math
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import tunnels
from bee_sitl.camera import CameraConfig, FlowCamera
from bee_sitl.frames import DEFAULT_ENDPOINT, FlowFrame, encode_json, key, zenoh_config
from vehicle import Quadrotor
from vehicle.autopilot import Autopilot

FREE_RUN_SPEEDUP = 10.0  # lockstep outside setpoint following (take-off, landing, idle)
RESEND_PERIOD = 0.2  # s of wall time between re-sends of a frame nobody has answered yet
STALL_AFTER = 3.0  # s of wall time without a setpoint before lockstep lets time run again


@dataclass
class SimOptions:
    tunnel: str = "basic"
    mavlink: str = "tcpin:127.0.0.1:5760"
    lockstep: bool = False
    speedup: float = 1.0
    vehicle: str = "1"
    listen: tuple[str, ...] = (DEFAULT_ENDPOINT,)
    start: str = "ground"  # "ground": disarmed on the floor; "air": hovering, GUIDED, armed
    spawn: str = "test"
    seed: int = 0
    camera: CameraConfig = field(default_factory=CameraConfig)
    duration: float = math.inf  # s of simulation time, then exit
    signing_key: bytes | None = None
    stats: str | None = None  # write timing measurements here (JSON) on exit


class Sim:
    def __init__(self, opt: SimOptions) -> None:
        import zenoh

        self.opt = opt
        self.world = tunnels.load(opt.tunnel)
        self.quad = Quadrotor()
        self.autopilot = Autopilot(self.quad, url=opt.mavlink, signing_key=opt.signing_key)
        p = self.world.sample_spawn(np.random.default_rng(opt.seed), opt.spawn)
        # airborne: GUIDED and armed, as the env's episodes start; ground: STABILIZE, disarmed
        air = opt.start == "air"
        self.autopilot.reset(position=p if air else (p[0], p[1], 0.0), velocity=(0.0, 0.0, 0.0),
                             yaw=0.0, on_ground=not air)
        self.camera = FlowCamera(opt.camera)
        self.session = zenoh.open(zenoh_config(listen=list(opt.listen)))
        self.flow_pub = self.session.declare_publisher(
            key(opt.vehicle, "flow"), congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE)
        self.state_pub = self.session.declare_publisher(
            key(opt.vehicle, "state"), congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE)
        self.seq = -1
        self.frame: tuple[bytes, bytes] | None = None
        self.crashed: str | None = None
        self.min_clearance = math.inf
        self.stopping = False
        self.stalled = False
        # measurements for benchmarks/sitl.py: frame -> applied setpoint latency (speedup
        # mode), and sim vs wall time while following setpoints (the episode)
        self.published_at = 0.0
        self.latencies: list[float] = []
        self.follow_sim = 0.0
        self.follow_wall = 0.0

    # ---- one control period ----------------------------------------------------------------
    def publish(self) -> None:
        s = self.quad.state
        self.seq += 1
        obs = self.camera.render(self.world, s.position, s.R_world_from_body, s.velocity,
                                 s.body_rates).obs
        self.frame = FlowFrame(self.seq, s.t, s.position, s.velocity, s.euler, obs).encode()
        self.flow_pub.put(self.frame[0], attachment=self.frame[1])
        self.published_at = time.monotonic()
        self.state_pub.put(encode_json({
            "seq": self.seq, "t": s.t, "tunnel": self.world.name,
            "position": s.position.tolist(),
            "velocity": s.velocity.tolist(), "euler": s.euler.tolist(), "armed": s.armed,
            "mode": self.autopilot.mode, "phase": s.phase, "crashed": self.crashed}))

    def check_collision(self) -> None:
        s = self.quad.state
        d, code = tunnels.nearest(self.world, s.position, floor=False)
        if s.armed and not s.on_ground:
            self.min_clearance = min(self.min_clearance, d)
        if self.crashed is None and d < self.quad.radius:
            self.crashed = tunnels.hit_name(self.world, code)
            self.autopilot.report_crash(self.crashed)

    def wait_for_setpoint(self, answered: int) -> bool:
        """Lockstep: block until a setpoint newer than `answered` came; False if stopping.

        If the onboard process goes silent, time runs on at the control rate after
        STALL_AFTER s of wall time, so the autopilot's setpoint timeout stops the vehicle as
        it would on a real drone (and resumes lockstep when setpoints come back).
        """
        start = last_send = time.monotonic()
        # Before the first setpoint nobody can have gone silent: wait as long as it takes.
        patience = (math.inf if self._setpoints() == 0 else
                    self.quad.control_period if self.stalled else STALL_AFTER)
        while self._setpoints() <= answered:
            if self.stopping or not self.autopilot.following_setpoints:
                return not self.stopping
            if time.monotonic() - start > patience:
                self.stalled = True
                return True
            self.autopilot.wait(0.001)
            self.autopilot.keepalive()
            now = time.monotonic()
            if now - last_send > RESEND_PERIOD and self.frame is not None:
                self.flow_pub.put(self.frame[0], attachment=self.frame[1])
                last_send = now
        self.stalled = False
        return True

    def _setpoints(self) -> int:
        """Setpoints seen, valid or not: an invalid one also answers a frame (and stops)."""
        return self.autopilot.setpoints_received + self.autopilot.setpoints_rejected

    def run(self, progress: bool = True) -> int:
        dt = self.quad.control_period
        self.publish()
        sim0 = self.quad.state.t
        pace_wall, pace_sim = time.monotonic(), sim0  # where wall-clock pacing counts from
        last_print = 0.0
        while not self.stopping and self.quad.state.t - sim0 < self.opt.duration:
            t_wall = time.monotonic()  # a control period's wall time, waiting included
            speedup = self.opt.speedup
            if self.opt.lockstep:
                speedup = FREE_RUN_SPEEDUP
                if self.autopilot.following_setpoints:
                    answered = self._setpoints()
                    # the frame just published is what the next setpoint answers
                    if not self.wait_for_setpoint(answered):
                        break
                    if answered == 0:  # the episode starts with the first setpoint
                        t_wall = time.monotonic()
                    pace_wall, pace_sim = time.monotonic(), self.quad.state.t
            if not (self.opt.lockstep and self.autopilot.following_setpoints):
                ahead = (self.quad.state.t - pace_sim) / speedup - (time.monotonic() - pace_wall)
                if ahead > 0:
                    seen = self._setpoints()
                    self.autopilot.wait(min(ahead, dt))
                    self.autopilot.poll()
                    if self._setpoints() > seen:  # applied now: it answers the last frame
                        self.latencies.append(time.monotonic() - self.published_at)
                    continue
            following = self.autopilot.following_setpoints
            self.autopilot.step(dt)
            self.check_collision()
            self.publish()
            if following:
                self.follow_sim += dt
                self.follow_wall += time.monotonic() - t_wall
            if progress and time.monotonic() - last_print > 1.0:
                last_print = time.monotonic()
                s = self.quad.state
                print(f"\rsim: t={s.t:6.1f} s  x={s.position[0]:6.2f}  mode={self.autopilot.mode}"
                      f"  {'armed' if s.armed else 'disarmed'}", end="", file=sys.stderr,
                      flush=True)
        return 0

    def close(self) -> None:
        for pub in (self.flow_pub, self.state_pub):
            pub.undeclare()
        self.session.close()
        self.autopilot.close()


def run(opt: SimOptions, progress: bool = True) -> int:
    sim = Sim(opt)

    def stop(*_: Any) -> None:
        sim.stopping = True

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    try:
        return sim.run(progress)
    finally:
        sim.close()
        if opt.stats:
            Path(opt.stats).write_text(json.dumps({
                "frames": sim.seq + 1, "latency_s": sim.latencies,
                "following_sim_s": sim.follow_sim, "following_wall_s": sim.follow_wall,
                "min_clearance": sim.min_clearance, "crashed": sim.crashed}))
        if progress:
            print(file=sys.stderr)
