"""`bee-sitl sim --pose-from URL`: a virtual tunnel around a real vehicle.

Why: a policy should be tried on a real drone before any real tunnel is built. The vehicle
flies for real in an open field; its autopilot's telemetry (LOCAL_POSITION_NED and ATTITUDE,
asked for at 50 Hz) says where it is; this process places it in a virtual tunnel and publishes
the flow frames the scene's camera would see from there, on the same Zenoh keys as the sim,
so ``bee-sitl fly`` (connected to the same autopilot) flies through obstacles that exist only
here. A virtual collision stops the vehicle, then lands it once it has stopped, in the
autopilot's own modes, told apart by its HEARTBEAT: ArduCopter's BRAKE then LAND, PX4's
AUTO.LOITER (its hold) then AUTO.LAND (docs/px4.md).

The mapping (docs/ardupilot.md, "A virtual tunnel around a real vehicle"): the **anchor** is
the first LOCAL_POSITION_NED received while the vehicle is armed (its take-off point and the
heading it armed with; ATTITUDE's yaw then). Until the first arming the anchor follows the
vehicle, so a vehicle waiting on the ground is shown at the spawn point facing +x. Then, with
p0, yaw0 the anchor and Rz(yaw) the NED rotation about down (``bee_sitl.camera.yaw_matrix``):

    x, y (tunnel) = spawn_xy + (Rz(yaw0)ᵀ · (p − p0))_xy     z (tunnel) = p_z (NED, own height)
    velocity = Rz(yaw0)ᵀ · v_ned,   R_tunnel_from_body = Rz(yaw0)ᵀ · R_ned_from_body

so the tunnel's +x lies along the vehicle's heading at arming, and the height is the vehicle's
own above the EKF origin (ArduPilot: the take-off point on the ground; PX4: where its first
GPS fix was, the ground under the vehicle before take-off). A frame goes out every
0.05 s of the vehicle's clock (``time_boot_ms``), on the first position sample at or after
each 50 ms mark. ``--observation-age`` (in whole frames), ``--drop`` and ``--flow-noise``
apply to those frames as in the sim (``SensingEpisode.see``); ``--latency`` is refused: the
vehicle takes fly's setpoints itself.
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

import tunnels
from bee_sitl.camera import yaw_matrix
from bee_sitl.config import parse_numbers
from bee_sitl.flight.autopilots import PX4_AUTO, PX4_LAND, PX4_LOITER, px4_mode_name
from bee_sitl.flight.client import OwnHeartbeat
from bee_sitl.flight.config import SimConfig
from bee_sitl.flight.contact import BrakeLand, Contact, ModeCommand
from bee_sitl.flight.intervals import set_message_interval
from bee_sitl.flight.publisher import FramePublisher
from bee_sitl.progress import interactive
from bee_sitl.scene import Scene
from bee_sitl.sensing import SensingEpisode
from vehicle.autopilot import Mode

FRAME_MS = 50  # a frame every 0.05 s of vehicle time: the task's control period
STREAM_US = 20_000  # LOCAL_POSITION_NED and ATTITUDE at 50 Hz
LINK_TIMEOUT_S = 5.0  # wall seconds without a HEARTBEAT: the link is lost
CONNECT_TIMEOUT_S = 30.0
SOURCE_SYSTEM = 255  # a ground station's id: accepted even with SYSID_ENFORCE
SOURCE_COMPONENT = 192  # MAV_COMP_ID_ONBOARD_COMPUTER2 (fly is 191)
BRAKE = ModeCommand("BRAKE", (int(Mode.BRAKE),))  # ArduCopter's custom mode numbers
LAND = ModeCommand("LAND", (int(Mode.LAND),))
# PX4: DO_SET_MODE param2 the main mode, param3 the sub mode (px4_custom_mode.h); its hold
PX4_HOLD = ModeCommand("AUTO.LOITER", (PX4_AUTO, PX4_LOITER))
PX4_LANDING = ModeCommand("AUTO.LAND", (PX4_AUTO, PX4_LAND))
EXIT_OK, EXIT_CONNECT, EXIT_LINK = 0, 3, 4


class PoseFromError(RuntimeError):
    """The loop cannot go on; ``code`` is the exit status."""

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


def euler_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R_world_from_body of ZYX Euler angles (ATTITUDE's), world NED, body FRD."""
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    return yaw_matrix(yaw) @ ry @ rx


@dataclass(frozen=True)
class Anchor:
    """Where the vehicle started (NED, its EKF frame) and where that is in the tunnel."""

    ned: np.ndarray  # p0, (3,)
    yaw: float  # yaw0, rad
    spawn: np.ndarray  # (x, y) in the tunnel

    def map(self, position: np.ndarray, velocity: np.ndarray, euler: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Tunnel position, velocity, Euler angles and R_tunnel_from_body of a NED pose."""
        rt = yaw_matrix(self.yaw).T
        d = rt @ (position - self.ned)
        pos = np.array([self.spawn[0] + d[0], self.spawn[1] + d[1], position[2]])
        yaw = math.remainder(float(euler[2]) - self.yaw, math.tau)
        eul = np.array([euler[0], euler[1], yaw])
        return pos, rt @ velocity, eul, rt @ euler_matrix(*euler)


def _say(text: str) -> None:
    print(f"pose-from: {text}", file=sys.stderr, flush=True)


class PoseFrom:
    """The loop: telemetry in, mapped pose and flow frames out, stop and land on a crash."""

    def __init__(self, url: str, scene: Scene, spawn: Sequence[float], vehicle: str,
                 listen: Sequence[str], link_timeout: float = LINK_TIMEOUT_S,
                 zenoh_config: str | None = None, zenoh_connect: Sequence[str] = (),
                 zenoh_mode: str | None = None, brake: ModeCommand | None = None,
                 land: ModeCommand | None = None, sense: SensingEpisode | None = None) -> None:
        """``brake``, ``land``: the two modes a virtual crash sends; by default the
        autopilot's own, from its HEARTBEAT (PX4: AUTO.LOITER, AUTO.LAND; else ArduCopter's
        BRAKE, LAND). ``sense``: what the frames go through (counted in frames), if any."""
        from pymavlink import mavutil

        self.mavutil = mavutil
        self.url, self.scene, self.link_timeout = url, scene, link_timeout
        self.spawn = np.array([float(spawn[0]), float(spawn[1])])
        self.stop = threading.Event()
        self.conn: Any = None
        self.out = FramePublisher(vehicle, listen, zenoh_config, connect=zenoh_connect,
                                  mode=zenoh_mode)
        self.anchor: Anchor | None = None
        self.anchored = False  # fixed at the first armed sample
        self.armed = False
        self.attitude: Any = None  # the latest ATTITUDE
        self.pending: Any = None  # a LOCAL_POSITION_NED waiting for its instant's ATTITUDE
        self.next_ms: int | None = None  # vehicle time of the next frame
        self.last_ms: int | None = None
        self.first_ms: int | None = None
        self.modes_given = (brake, land)
        self.brake_land = BrakeLand(self.set_mode, brake or BRAKE, land or LAND, _say)
        self.px4 = False  # the vehicle's HEARTBEAT says MAV_AUTOPILOT_PX4
        self.custom_mode = 0  # its last HEARTBEAT's
        self.contact = Contact(scene, self.brake_land)
        self.frames = 0
        self.sense = sense
        here = np.array([*self.spawn, -scene.tunnel.flight_height])  # compile the camera now
        scene.camera.render(scene.tunnel, here, np.eye(3), np.zeros(3))

    # ---- the link ---------------------------------------------------------------------------
    def connect(self, timeout: float = CONNECT_TIMEOUT_S) -> None:
        deadline = time.monotonic() + timeout
        while self.conn is None:
            try:
                self.conn = self.mavutil.mavlink_connection(
                    self.url, source_system=SOURCE_SYSTEM, source_component=SOURCE_COMPONENT,
                    autoreconnect=False)
            except OSError as exc:
                if time.monotonic() > deadline or self.stop.is_set():
                    raise PoseFromError(f"--pose-from {self.url}: cannot connect ({exc})",
                                        EXIT_CONNECT) from None
                time.sleep(0.2)
        while not self.stop.is_set():
            hb = self.conn.wait_heartbeat(timeout=0.5)
            if hb is not None and self.conn.probably_vehicle_heartbeat(hb):  # not a GCS's
                self.armed = bool(hb.base_mode & self.mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                self.custom_mode = hb.custom_mode
                self.identify(hb.autopilot)
                return
            if time.monotonic() > deadline:
                raise PoseFromError(f"--pose-from {self.url}: no heartbeat in {timeout:g} s",
                                    EXIT_CONNECT)

    def identify(self, autopilot: int) -> None:
        """PX4 or not, by HEARTBEAT.autopilot: its crash modes, unless given."""
        self.px4 = autopilot == self.mavutil.mavlink.MAV_AUTOPILOT_PX4
        if self.px4:
            brake, land = self.modes_given
            self.brake_land.brake = brake or PX4_HOLD
            self.brake_land.land_mode = land or PX4_LANDING

    def mode_name(self) -> str:
        """The vehicle's flight mode as its autopilot names it (PX4: main.sub, AUTO.LOITER)."""
        return px4_mode_name(self.custom_mode) if self.px4 else self.conn.flightmode

    def command(self, cmd: int, *params: float) -> None:
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self.conn.mav.command_long_send(self.conn.target_system, self.conn.target_component,
                                        cmd, 0, *p)

    def request_streams(self) -> None:
        m = self.mavutil.mavlink
        for msg_id in (m.MAVLINK_MSG_ID_ATTITUDE, m.MAVLINK_MSG_ID_LOCAL_POSITION_NED):
            set_message_interval(self.conn.mav, self.conn.target_system,
                                 self.conn.target_component, msg_id, STREAM_US)

    def set_mode(self, mode: ModeCommand) -> None:
        m = self.mavutil.mavlink
        self.command(m.MAV_CMD_DO_SET_MODE, m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, *mode.custom)

    # ---- the loop ---------------------------------------------------------------------------
    def run(self, duration: float = math.inf, progress: bool = False) -> int:
        """Until ``stop`` is set, ``duration`` s of vehicle time, or the link is lost."""
        m = self.mavutil.mavlink
        self.connect()
        last_hb = asked = time.monotonic()
        self.request_streams()
        last_print = 0.0
        heartbeat = OwnHeartbeat(self.conn)
        while not self.stop.is_set():
            heartbeat()
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.1)
            except (OSError, ConnectionError):
                msg = None
                time.sleep(0.1)
            now = time.monotonic()
            if msg is None:  # judged only once all that arrived is read (a slow render)
                if now - last_hb > self.link_timeout:
                    _say(f"lost the autopilot: no heartbeat for {self.link_timeout:g} s")
                    return EXIT_LINK
                if self.last_ms is None and now - asked > 1.0:  # no position yet: ask again
                    self.request_streams()
                    asked = now
                continue
            kind = msg.get_type()
            if kind == "HEARTBEAT":
                if msg.get_srcSystem() == self.conn.target_system \
                        and msg.autopilot != m.MAV_AUTOPILOT_INVALID:
                    last_hb = now
                    self.armed = bool(msg.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED)
                    self.custom_mode = msg.custom_mode
            elif kind == "ATTITUDE":
                self.attitude = msg
                if self.pending is not None and msg.time_boot_ms >= self.pending.time_boot_ms:
                    self.on_position(self.pending)
            elif kind == "COMMAND_ACK" and msg.command == m.MAV_CMD_DO_SET_MODE:
                if msg.result != m.MAV_RESULT_ACCEPTED:
                    _say(f"mode change refused (MAV_RESULT {msg.result})")
                    self.brake_land.refused()
            elif kind == "LOCAL_POSITION_NED":
                if self.pending is not None:  # its ATTITUDE never came: the latest one
                    self.on_position(self.pending)
                if self.attitude is not None and self.attitude.time_boot_ms >= msg.time_boot_ms:
                    self.on_position(msg)
                else:  # ArduPilot may send the sample's ATTITUDE after it: wait for that
                    self.pending = msg
                if self.first_ms is not None and self.last_ms is not None \
                        and (self.last_ms - self.first_ms) / 1000.0 >= duration:
                    break
                if progress and now - last_print > 1.0:
                    last_print = now
                    print(f"\rpose-from: t={msg.time_boot_ms / 1000:7.1f} s  "
                          f"frames={self.frames}  clearance={self.contact.min_clearance:5.2f} m",
                          end="", file=sys.stderr, flush=True)
        return EXIT_OK

    def on_position(self, msg: Any) -> None:
        """One LOCAL_POSITION_NED: anchor, map, check the collision, maybe a frame.

        Rendered with the ATTITUDE of the same instant where one came (the two are streamed
        separately and in no fixed order), else with the latest."""
        self.pending = None
        t_ms = int(msg.time_boot_ms)
        if self.last_ms is not None and t_ms < self.last_ms:  # the autopilot rebooted
            self.next_ms = None
        self.last_ms = t_ms
        if self.first_ms is None:
            self.first_ms = t_ms
        att = self.attitude
        if att is None:
            return  # no attitude yet: nothing to render from
        p = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
        v = np.array([msg.vx, msg.vy, msg.vz], dtype=np.float64)
        euler = np.array([att.roll, att.pitch, att.yaw], dtype=np.float64)
        if not self.anchored:
            self.anchor = Anchor(p, float(euler[2]), self.spawn)
            self.anchored = self.armed
        assert self.anchor is not None
        pos, vel, eul, R = self.anchor.map(p, v, euler)
        if self.anchored:  # every sample counts: the vehicle is flown, wherever it is
            self.contact.check(pos, t_ms / 1000.0)
        self.brake_land.sample(t_ms, math.hypot(msg.vx, msg.vy))
        if self.next_ms is not None and t_ms < self.next_ms:
            return
        self.next_ms = (t_ms if self.next_ms is None else self.next_ms) + FRAME_MS
        while self.next_ms <= t_ms:  # fell behind: one frame now, back on the 50 ms grid
            self.next_ms += FRAME_MS
        rates = np.array([att.rollspeed, att.pitchspeed, att.yawspeed], dtype=np.float64)
        scene = self.scene
        obs = scene.camera.render(scene.tunnel, pos, R, vel, rates).obs
        if self.sense is not None:
            obs = self.sense.see(obs) if self.frames else self.sense.start(obs)
        a = self.anchor
        self.out.publish(t_ms / 1000.0, pos, vel, eul, obs, {
            "source": "pose-from", "tunnel": scene.tunnel.name, "armed": self.armed,
            "mode": self.mode_name(), **self.contact.state(), "anchored": self.anchored,
            "anchor_ned": a.ned.tolist(), "anchor_yaw": a.yaw,
            "vehicle_ned": p.tolist(), "min_clearance": self.contact.min_clearance})
        self.frames += 1

    def close(self) -> None:
        self.out.close()
        if self.conn is not None:
            self.conn.close()


def build(opt: SimConfig, link_timeout: float = LINK_TIMEOUT_S) -> PoseFrom:
    """The loop for a sim config: its tunnel, camera, airframe's radius, spawn, Zenoh keys."""
    if not opt.pose_from:
        raise ValueError("--pose-from: give the autopilot's MAVLink URL")
    if opt.wind_model() is not None:
        raise ValueError("--wind/--gust with --pose-from: a real vehicle's pose has no "
                         "simulated physics to blow on; leave them out")
    opt.refuse_latency("--pose-from")
    scene = Scene(tunnels.load(opt.tunnel), opt.camera, airframe=opt.airframe)
    spawn_at: Sequence[float] | None = None
    if opt.spawn_at:
        spawn_at = parse_numbers(opt.spawn_at, 2, "--spawn-at", "X,Y in metres, e.g. -3.5,0")
    # the sensing counts in frames: one tick a frame, so the age is whole frames
    spawn, sense = opt.draw(scene.tunnel, 1000.0 / FRAME_MS, 1, spawn_at)
    return PoseFrom(opt.pose_from, scene, spawn[:2], opt.vehicle, opt.listen, link_timeout,
                    opt.zenoh_config, opt.connect, opt.zenoh_mode, sense=sense)


def run(opt: SimConfig) -> int:
    """The process: until SIGTERM/SIGINT or opt.duration; 3 no autopilot, 4 link lost."""
    loop = build(opt)
    progress = not opt.quiet and interactive()

    def stop(*_: Any) -> None:
        loop.stop.set()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    try:
        if not opt.quiet:
            _say(f"{opt.pose_from} -> tunnel {loop.scene.tunnel.name}, spawn "
                 f"({loop.spawn[0]:.2f}, {loop.spawn[1]:.2f}); anchored at the first armed "
                 "position")
        return loop.run(opt.duration, progress)
    except PoseFromError as exc:
        _say(f"error: {exc}")
        return exc.code
    finally:
        loop.close()
        if progress:
            print(file=sys.stderr)
