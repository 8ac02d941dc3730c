"""`bee-sitl fly`: the onboard process. Flow frames in (Zenoh), velocity setpoints out (MAVLink).

It uses only what a real ArduCopter accepts — HEARTBEAT, DO_SET_MODE GUIDED, ARM_DISARM,
NAV_TAKEOFF, SET_POSITION_TARGET_LOCAL_NED (velocity, type_mask 0x0DC7, LOCAL_NED) and
NAV_LAND — so ``--mavlink`` pointed at a real autopilot or ArduPilot SITL needs no change.
The task's rules are ``bee_sitl.task``'s, the env's own: the target velocity is integrated by
``Task.integrate`` and sent as the NED velocity of ``task.velocity_ned``, frames are stacked by
``FrameStack``, the action is ``deterministic_action`` and the flight ends by ``judge``, so a
policy flies the same task here as in training.
"""

from __future__ import annotations

import json
import queue
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bee_sitl.config import option
from bee_sitl.frames import (
    DEFAULT_ENDPOINT,
    FlowFrame,
    GapCounter,
    encode_json,
    key,
    parse_vehicle,
    zenoh_config,
)
from bee_sitl.progress import interactive
from bee_sitl.task import (
    OBS_CHANNELS,
    FrameStack,
    Outcome,
    Task,
    deterministic_action,
    judge,
    velocity_ned,
)
from vehicle.autopilot import DEFAULT_CLIENT_URL, Mode
from vehicle.autopilot.link import SignatureCheck, signing_key

VELOCITY_ONLY = 0x0DC7  # ignore position, acceleration, yaw and yaw rate (ArduPilot docs)
GUIDED = int(Mode.GUIDED)  # ArduCopter's custom mode number
EXIT_OK, EXIT_FAILED, EXIT_INPUT, EXIT_CONNECT, EXIT_LINK = 0, 1, 2, 3, 4
ARM_PATIENCE_S = 90.0  # s a refused arming is retried: a real EKF needs its position first


@dataclass
class FlyConfig:
    """``bee-sitl fly``: the onboard process; every default here is the command's default."""

    policy: str | None = field(default=None, metadata=option(
        "checkpoint .zip (default: shipped agent 0)"))
    mavlink: str = field(default=DEFAULT_CLIENT_URL, metadata=option(
        "the autopilot (pymavlink connection string)"))
    tunnel: str = field(default="basic", metadata=option(
        "tunnel whose goal line and bounds end the flight"))
    vehicle: str = field(default="1", metadata=option(
        "Zenoh keys bee/<vehicle>/...", parse=parse_vehicle))
    zenoh_connect: tuple[str, ...] = field(default=(DEFAULT_ENDPOINT,), metadata=option(
        "Zenoh endpoint of the frame publisher (repeatable)", repeat=True))
    signing_key: str | None = field(default=None, metadata=option(
        "MAVLink 2 signing passphrase"))
    result: str | None = field(default=None, metadata=option(
        "write the outcome and trajectory as JSON here"))
    height: float | None = field(default=None, metadata=option(
        "flight height in m (default: the tunnel's)", parse=float, positive=True))
    link_timeout: float = field(default=5.0, metadata=option(
        "seconds without a heartbeat before the link counts as lost", positive=True))
    land: bool = field(default=True, metadata=option("do not land at the end of the flight"))


class FlyError(RuntimeError):
    """The flight could not go on; ``code`` is the process exit status."""

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


@dataclass
class FlightResult:
    outcome: str
    time: float = 0.0
    frames: int = 0
    lost_frames: int = 0
    trajectory: list[list[float]] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {"outcome": self.outcome, "time": self.time, "frames": self.frames,
                "lost_frames": self.lost_frames, "trajectory": self.trajectory}


class Link:
    """The MAVLink side: handshake, mode, arming, takeoff, setpoints, and link health."""

    def __init__(self, url: str, timeout: float = 30.0, signing_key: bytes | None = None) -> None:
        from pymavlink import mavutil

        self.mavutil = mavutil
        deadline = time.monotonic() + timeout
        self.conn = None
        while self.conn is None:
            try:
                self.conn = mavutil.mavlink_connection(url, source_system=1,
                                                       source_component=191, autoreconnect=False)
            except OSError as exc:  # sim not listening yet
                if time.monotonic() > deadline:
                    raise FlyError(f"--mavlink {url}: cannot connect ({exc}); is the autopilot "
                                   "(bee-sitl sim) running there?", EXIT_CONNECT) from None
                time.sleep(0.2)
        hb = self.conn.wait_heartbeat(timeout=max(deadline - time.monotonic(), 1.0))
        if hb is None:
            raise FlyError(f"--mavlink {url}: no heartbeat in {timeout:g} s; is the autopilot "
                           "running and talking MAVLink there?", EXIT_CONNECT)
        if signing_key:  # after the heartbeat: pymavlink rebuilds its codec on MAVLink 2
            self.conn.setup_signing(signing_key, sign_outgoing=True)
            SignatureCheck(self.conn.mav)  # pymavlink's own check can be poisoned keylessly
        self.last_heartbeat = time.monotonic()
        self.armed = bool(hb.base_mode & 128)
        self.mode = hb.custom_mode
        self.landed_state = 0
        self.crashed: str | None = None
        self.statustext: list[str] = []

    def pump(self) -> None:
        """Read everything pending; track heartbeat, arming, mode, landed state, crashes."""
        mavlink = self.mavutil.mavlink
        while True:
            try:
                m = self.conn.recv_match(blocking=False)
            except (OSError, ConnectionError):
                m = None
            if m is None:
                return
            t = m.get_type()
            if t == "HEARTBEAT" and m.get_srcSystem() == self.conn.target_system \
                    and m.autopilot != mavlink.MAV_AUTOPILOT_INVALID:
                self.last_heartbeat = time.monotonic()
                self.armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                self.mode = m.custom_mode
            elif t == "EXTENDED_SYS_STATE":
                self.landed_state = m.landed_state
            elif t == "STATUSTEXT":
                text = m.text if isinstance(m.text, str) else m.text.decode(errors="replace")
                self.statustext.append(text)
                if "crash" in text.lower():
                    self.crashed = text

    def alive(self, within: float) -> bool:
        return time.monotonic() - self.last_heartbeat < within

    def command(self, cmd: int, *params: float, wait: float = 5.0) -> int | None:
        """COMMAND_LONG and its COMMAND_ACK result (None if no ACK came)."""
        p = [*params, 0, 0, 0, 0, 0, 0, 0][:7]
        self.conn.mav.command_long_send(self.conn.target_system, self.conn.target_component,
                                        cmd, 0, *p)
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline:
            ack = self.conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.1)
            if ack is not None and ack.command == cmd:
                return ack.result
        return None

    def request(self, message_id: int) -> None:
        """MAV_CMD_REQUEST_MESSAGE: the autopilot sends it now (works while lockstep waits)."""
        self.conn.mav.command_long_send(self.conn.target_system, self.conn.target_component,
                                        self.mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                        message_id, 0, 0, 0, 0, 0, 0)

    def wait_for(self, condition: Any, timeout: float, what: str,
                 refresh: int | None = None) -> None:
        """Pump messages until condition(); `refresh` is a message id re-requested each 0.5 s."""
        deadline = time.monotonic() + timeout
        asked = 0.0
        while not condition():
            if refresh is not None and time.monotonic() - asked > 0.5:
                self.request(refresh)
                asked = time.monotonic()
            self.pump()
            if self.crashed:
                raise FlyError(f"autopilot reported: {self.crashed}", EXIT_FAILED)
            if time.monotonic() > deadline:
                raise FlyError(f"timed out after {timeout:g} s waiting for {what}", EXIT_LINK)
            time.sleep(0.01)

    def prepare(self, height: float) -> None:
        """GUIDED, armed, and airborne at height (takeoff only if on the ground)."""
        mavlink = self.mavutil.mavlink
        ack = self.command(mavlink.MAV_CMD_DO_SET_MODE,
                           mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED)
        if ack is None:
            raise FlyError("the autopilot did not answer DO_SET_MODE; if it requires MAVLink "
                           "signing, give --signing-key", EXIT_CONNECT)
        self.wait_for(lambda: self.mode == GUIDED, 10.0, "GUIDED mode")
        if not self.armed:
            self.arm()
            self.wait_for(lambda: self.armed, 10.0, "arming")
        ext = mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
        self.wait_for(lambda: self.landed_state != 0, 5.0, "EXTENDED_SYS_STATE", refresh=ext)
        if self.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND:
            result = self.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, height)
            if result != mavlink.MAV_RESULT_ACCEPTED:
                raise FlyError(f"takeoff refused (MAV_RESULT {result})", EXIT_FAILED)
            self.landed_state = 0
            self.wait_for(lambda: self.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR,
                          60.0, f"takeoff to {height:g} m", refresh=ext)

    def arm(self, patience: float = ARM_PATIENCE_S, retry: float = 1.0) -> None:
        """Arm, retrying while the autopilot refuses for up to ``patience`` s.

        A real ArduCopter refuses until its EKF has a position (about 40 s after boot in
        ArduPilot's SITL: "Arm: Need Position Estimate"); our simulated one arms at once.
        """
        mavlink = self.mavutil.mavlink
        deadline = time.monotonic() + patience
        said = False
        while True:
            result = self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            if result in (mavlink.MAV_RESULT_ACCEPTED, None):
                return
            self.pump()
            if time.monotonic() + retry > deadline:
                why = f"; the autopilot said: {self.statustext[-1]}" if self.statustext else ""
                raise FlyError(f"arming refused (MAV_RESULT {result}) for {patience:g} s{why}",
                               EXIT_FAILED)
            if not said:
                print(f"fly: arming refused (MAV_RESULT {result}); retrying for up to "
                      f"{patience:g} s", file=sys.stderr, flush=True)
                said = True
            time.sleep(retry)

    def velocity(self, vx: float, vy: float, t: float) -> None:
        self.conn.mav.set_position_target_local_ned_send(
            int(t * 1000) & 0xFFFFFFFF, self.conn.target_system, self.conn.target_component,
            self.mavutil.mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_ONLY,
            0, 0, 0, vx, vy, 0.0, 0, 0, 0, 0, 0)

    def land(self) -> None:
        self.command(self.mavutil.mavlink.MAV_CMD_NAV_LAND, wait=2.0)

    def close(self) -> None:
        self.conn.close()


def fly(cfg: FlyConfig, task: Task | None = None, progress: bool = True) -> FlightResult:
    """Fly one episode; returns the outcome, raises FlyError (with an exit code) otherwise."""
    import torch
    import zenoh

    import tunnels
    from bee_sitl.learning.checkpoint import default_policy, load_policy
    from bee_sitl.learning.policy import MeanAction

    # Frames arrive on a Zenoh thread; a short GIL switch interval hands them to this loop at
    # once instead of after Python's default 5 ms (docs/design-notes.md, "Zenoh callbacks").
    sys.setswitchinterval(2e-4)
    torch.set_num_threads(1)
    redraw = progress and interactive()  # a log gets plain lines, not carriage returns
    world = tunnels.load(cfg.tunnel)
    model, meta = load_policy(cfg.policy or default_policy())
    net = MeanAction(model.policy).eval()
    task = task or Task(**meta["env"]["task"])
    cam = meta["env"]["camera"]
    stack = FrameStack(int(meta["env"]["frame_stack"]), cam["height"], cam["width"])
    want = (OBS_CHANNELS, cam["height"], cam["width"])
    height = world.flight_height if cfg.height is None else cfg.height

    key_bytes = None if cfg.signing_key is None else signing_key(cfg.signing_key)
    link = Link(cfg.mavlink, signing_key=key_bytes)
    frames: queue.Queue[FlowFrame] = queue.Queue()
    session = zenoh.open(zenoh_config(connect=list(cfg.zenoh_connect)))
    sub = session.declare_subscriber(
        key(cfg.vehicle, "flow"),
        lambda s: frames.put(FlowFrame.decode(s.payload.to_bytes(),
                                              s.attachment.to_bytes() if s.attachment else b"")))
    # the world's own verdict: a virtual obstacle (--pose-from) is a crash no autopilot reports
    world_crash: list[str] = []
    state_sub = session.declare_subscriber(
        key(cfg.vehicle, "state"), lambda s: _note_crash(s.payload.to_bytes(), world_crash))
    cmd_pub = session.declare_publisher(key(cfg.vehicle, "command"))
    gaps = GapCounter()
    result = FlightResult(outcome="aborted")
    try:
        link.prepare(height)
        target = task.initial_target()
        answered = -1
        t0: float | None = None
        while True:
            link.pump()
            if link.crashed or world_crash:
                result.outcome = Outcome.CRASH
                break
            if not link.alive(cfg.link_timeout):
                raise FlyError(f"lost the autopilot: no heartbeat for {cfg.link_timeout:g} s",
                               EXIT_LINK)
            try:
                f = frames.get(timeout=0.05)
            except queue.Empty:
                continue
            while not frames.empty():  # always answer the newest frame
                newer = frames.get_nowait()
                gaps.see(f.seq)
                f = newer
            gaps.see(f.seq)
            if f.seq <= answered:
                continue  # a re-sent frame we already answered
            if f.obs.shape != want:
                raise FlyError(f"flow frames are {f.obs.shape}, the policy was trained on "
                               f"{want}; run the sim with the policy's camera", EXIT_INPUT)
            if t0 is None:
                t0 = f.t
            x = float(f.position[0])
            result.trajectory.append([float(v) for v in f.position])
            outcome = judge(world, f.position, round((f.t - t0) / task.dt), task)
            if outcome is not None:
                result.outcome, result.time = outcome, f.t - t0
                break
            action = deterministic_action(net, stack.push(f.obs)[None])[0]
            target = task.integrate(target, action)
            link.velocity(*velocity_ned(target), f.t)
            answered = f.seq
            result.frames += 1
            cmd_pub.put(encode_json({"seq": f.seq, "t": f.t, "action": action.tolist(),
                                     "target": target.tolist()}))
            if redraw and result.frames % 20 == 0:
                print(f"\rfly: t={f.t - t0:5.1f} s  x={x:6.2f} m  frames={result.frames}",
                      end="", file=sys.stderr, flush=True)
            elif progress and not redraw and result.frames == 1:
                print(f"fly: flying from x={x:.2f} m (first setpoint answers frame {f.seq})",
                      file=sys.stderr, flush=True)
        result.lost_frames = gaps.lost
        if result.time == 0.0 and t0 is not None and result.trajectory:
            result.time = len(result.trajectory) * task.dt
        if cfg.land and result.outcome != Outcome.CRASH:
            link.velocity(0.0, 0.0, 0.0)
            link.land()
            link.wait_for(lambda: not link.armed, 60.0, "landing (disarm on touchdown)")
    finally:
        if redraw:
            print(file=sys.stderr)
        sub.undeclare()
        state_sub.undeclare()
        cmd_pub.undeclare()
        session.close()
        link.close()
    return result


def _note_crash(payload: bytes, crashes: list[str]) -> None:
    """Remember a state message's crash (what it says it hit); ignore what is not one."""
    try:
        what = json.loads(payload).get("crashed")
    except (ValueError, AttributeError):
        return
    if what and not crashes:
        crashes.append(str(what))


def run(cfg: FlyConfig) -> int:
    """CLI body: one line of outcome, JSON to --result, exit status by outcome."""
    try:
        res = fly(cfg)
    except FlyError as exc:
        print(f"bee-sitl fly: error: {exc}", file=sys.stderr)
        return exc.code
    print(f"fly: {res.outcome} after {res.time:.2f} s, {res.frames} frames, "
          f"{res.lost_frames} lost")
    if cfg.result:
        Path(cfg.result).write_text(json.dumps(res.to_dict()))
    return EXIT_OK if res.outcome == Outcome.SUCCESS else EXIT_FAILED
