"""`bee-sitl sim`: the world, the JSBSim airframe, the simulated autopilot and the camera.

One process, one clock (simulation time). Every control period it steps the autopilot (which
advances the airframe of the shared ``bee_sitl.scene``), checks collisions by the scene's rule,
renders the camera and publishes the flow frame on
Zenoh ``bee/<vehicle>/flow`` and the state on ``bee/<vehicle>/state``.

``--speedup N`` paces simulation time at N × wall time and applies setpoints when they arrive,
as on a real drone. ``--lockstep`` advances one control period only after the setpoint
answering the last frame arrived, whenever the autopilot is following setpoints (GUIDED,
armed, airborne): deterministic, and as fast as the processes allow. The waiting is
``vehicle.autopilot.lockstep``'s; here it re-sends the last frame (same sequence number) so a
subscriber that joined late still gets it.

``--latency``, ``--observation-age``, ``--drop``, ``--flow-noise`` (``bee_sitl.sensing``, the
env's ``sensing``, drawn from ``--seed`` as the env draws its episode: ``SimConfig.draw``) put
in the world what a real vehicle puts between a picture and acting on it: the camera renders
``render_offset`` ticks before each period's end, the frame passes through
``SensingEpisode.see`` before it goes out (a lost frame is the last one again, under the next
sequence number, with the pose of now), and the autopilot flies each setpoint ``due()`` ticks
after the tick it arrived at (``Autopilot(delay=...)``: it answers and reports as ever). Why
there: fly, MAVLink and Zenoh stay as they are, and a flight reproduces the env's episode.
"""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

import tunnels
from bee_sitl.flight.config import SimConfig
from bee_sitl.flight.contact import Contact, armed_airborne, report
from bee_sitl.flight.publisher import FramePublisher
from bee_sitl.progress import interactive
from bee_sitl.scene import Scene
from vehicle.autopilot import Autopilot
from vehicle.autopilot.core import MAX_LAG_S
from vehicle.autopilot.lockstep import Lockstep

FREE_RUN_SPEEDUP = 10.0  # lockstep outside setpoint following (take-off, landing, idle)


class Sim:
    def __init__(self, opt: SimConfig) -> None:

        self.opt = opt
        self.scene = Scene(tunnels.load(opt.tunnel), opt.camera, airframe=opt.airframe,
                           wind=opt.wind_model(), seed=opt.seed)
        self.world = self.scene.tunnel
        self.quad = self.scene.quad
        self.rate = self.quad.rate_hz
        self.period_ticks = round(self.quad.control_period * self.rate)
        p, self.sense = opt.draw(self.world, self.rate, self.period_ticks)
        # a passphrase: the autopilot's link derives the key (vehicle.autopilot.link)
        self.autopilot = Autopilot(self.quad, url=opt.mavlink, signing_key=opt.signing_key,
                                   home=opt.home, system_id=opt.sysid,
                                   delay=self.sense.due if self.sense else None)
        # airborne: GUIDED and armed, as the env's episodes start; ground: STABILIZE, disarmed
        air = opt.start == "air"
        self.autopilot.reset(position=p if air else (p[0], p[1], 0.0), velocity=(0.0, 0.0, 0.0),
                             yaw=0.0, on_ground=not air)
        self.scene.reset_camera()  # image flow: the first frame has a picture before it
        self.out = FramePublisher(opt.vehicle, opt.listen, opt.zenoh_config,
                                  source=opt.camera.source, connect=opt.connect,
                                  mode=opt.zenoh_mode)
        self.lockstep = Lockstep(self.autopilot, resend=self.out.resend)
        self.contact = Contact(self.scene, report(self.autopilot))  # it disarms, says so
        self.stopping = False
        self.stalled_s = 0.0  # wall time the loop fell behind and did not make up (clock rule)
        # measurements for benchmarks/sitl.py: frame -> applied setpoint latency (speedup
        # mode), and sim vs wall time while following setpoints (the episode)
        self.latencies: list[float] = []
        self.follow_sim = 0.0
        self.follow_wall = 0.0

    # ---- one control period ----------------------------------------------------------------
    def publish(self, obs: np.ndarray | None = None) -> None:
        """The frame (``obs``, else the camera's now) with the pose and state of now."""
        s = self.quad.state
        obs = self.scene.render().obs if obs is None else obs
        self.out.publish(s.t, s.position, s.velocity, s.euler, obs,
                         {"tunnel": self.world.name, "armed": s.armed,
                          "mode": self.autopilot.mode, "phase": s.phase,
                          **self.contact.state(), "stalled_s": round(self.stalled_s, 3)})

    def check_collision(self) -> None:
        s = self.quad.state
        self.contact.check(s.position, s.t, counted=armed_airborne(s))

    def period(self) -> None:
        """One control period: the autopilot advances it, collisions, the frame out. With
        sensing the camera renders ``render_offset`` ticks before the end, and what goes out
        is what the policy sees of it (``SensingEpisode.see``), as in the env's step."""
        sense = self.sense
        if sense is None:
            self.autopilot.step(self.quad.control_period)
            self.check_collision()
            self.publish()
            return
        off = sense.render_offset
        self.autopilot.step((self.period_ticks - off) / self.rate)
        frame = self.scene.render().obs
        if off:
            self.autopilot.step(off / self.rate)
        self.check_collision()
        self.publish(sense.see(frame))

    def run(self, progress: bool = True) -> int:
        dt = self.quad.control_period
        self.publish(self.sense.start(self.scene.render().obs) if self.sense else None)
        sim0 = self.quad.state.t
        pace_wall, pace_sim = time.monotonic(), sim0  # where wall-clock pacing counts from
        last_print = 0.0
        while not self.stopping and self.quad.state.t - sim0 < self.opt.duration:
            t_wall = time.monotonic()  # a control period's wall time, waiting included
            speedup = self.opt.speedup
            if self.opt.lockstep:
                speedup = FREE_RUN_SPEEDUP
                if self.autopilot.following_setpoints:
                    answered = self.lockstep.setpoints
                    # the frame just published is what the next setpoint answers
                    if not self.lockstep.wait(answered, lambda: self.stopping):
                        break
                    if answered == 0:  # the episode starts with the first setpoint
                        t_wall = time.monotonic()
                    pace_wall, pace_sim = time.monotonic(), self.quad.state.t
            if not (self.opt.lockstep and self.autopilot.following_setpoints):
                ahead = (self.quad.state.t - pace_sim) / speedup - (time.monotonic() - pace_wall)
                if ahead < -MAX_LAG_S:  # a stall: go on at the speed-up from here, no sprint
                    self.stalled_s -= ahead
                    pace_wall, pace_sim = time.monotonic(), self.quad.state.t
                    ahead = 0.0
                if ahead > 0:
                    seen = self.lockstep.setpoints
                    self.autopilot.wait(min(ahead, dt))
                    self.autopilot.poll()
                    if self.lockstep.setpoints > seen:  # applied now: it answers the last frame
                        self.latencies.append(time.monotonic() - self.out.published_at)
                    continue
            following = self.autopilot.following_setpoints
            self.period()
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
        self.out.close()
        self.autopilot.close()


def run(opt: SimConfig) -> int:
    """The sim process: run until stopped or opt.duration; the timing stats on exit.

    With ``--pose-from`` or ``--physics-for ardupilot|px4`` another world loop runs instead
    (the pose comes from a real vehicle, or ArduPilot's or PX4's SITL drives the airframe);
    same frames on Zenoh.
    """
    if opt.pose_from:
        from bee_sitl.flight.pose_from import run as run_pose_from

        return run_pose_from(opt)
    if opt.physics_for == "ardupilot":
        from bee_sitl.flight.ardupilot import run as run_ardupilot

        return run_ardupilot(opt)
    if opt.physics_for == "px4":
        from bee_sitl.flight.px4 import run as run_px4

        return run_px4(opt)
    sim = Sim(opt)
    progress = not opt.quiet and interactive()  # a log gets no carriage-return lines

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
                "frames": sim.out.seq + 1, "latency_s": sim.latencies,
                "following_sim_s": sim.follow_sim, "following_wall_s": sim.follow_wall,
                "min_clearance": sim.contact.min_clearance, "crashed": sim.contact.crashed,
                **({"sensing": sim.sense.describe()} if sim.sense else {})}))
        if progress:
            print(file=sys.stderr)
