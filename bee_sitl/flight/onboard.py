"""`bee-sitl fly`: the onboard process. Flow frames in (Zenoh), velocity setpoints out (MAVLink).

It speaks each autopilot's own protocol (``bee_sitl.flight.autopilots``; ``--autopilot``,
by default read from the HEARTBEAT): ArduCopter's — DO_SET_MODE GUIDED, ARM_DISARM,
NAV_TAKEOFF, SET_POSITION_TARGET_LOCAL_NED (velocity, type_mask 0x0DC7, LOCAL_NED), NAV_LAND —
or PX4's OFFBOARD — setpoints streamed first, OFFBOARD, arm, climb on a position z, AUTO.LAND —
so ``--mavlink`` pointed at a real autopilot, ArduPilot's or PX4's SITL needs no change.
The task's rules are ``bee_sitl.task``'s, the env's own: the target velocity is integrated by
``Task.integrate`` and sent as the NED velocity of ``task.velocity_ned``, frames are stacked by
``FrameStack``, the action is ``deterministic_action`` (through ``learning.actors``: a
checkpoint's network or a flow law, given the target it steers) and the flight ends by
``judge``, so a policy flies the same task here as in training.
"""

from __future__ import annotations

import json
import queue
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bee_sitl.camera import CameraConfig
from bee_sitl.config import option
from bee_sitl.flight.autopilots import AUTOPILOTS, attach
from bee_sitl.flight.client import (  # noqa: F401 (re-exported: fly's exit codes)
    EXIT_CONNECT,
    EXIT_FAILED,
    EXIT_INPUT,
    EXIT_LINK,
    EXIT_OK,
    FlyError,
    Link,
    parse_mavlink_url,
)
from bee_sitl.frames import (
    DEFAULT_ENDPOINT,
    DEFAULT_VEHICLE,
    VEHICLE_OPTION,
    ZENOH_CONFIG_OPTION,
    ZENOH_MODE_OPTION,
    FlowFrame,
    FrameCheck,
    GapCounter,
    encode_json,
    key,
    open_session,
    zenoh_config,
)
from bee_sitl.progress import interactive
from bee_sitl.task import (
    OBS_CHANNELS,
    FrameStack,
    Outcome,
    Task,
    judge,
    velocity_ned,
)
from vehicle.autopilot import DEFAULT_CLIENT_URL
from vehicle.autopilot.link import signing_key


@dataclass
class FlyConfig:
    """``bee-sitl fly``: the onboard process; every default here is the command's default."""

    policy: str | None = field(default=None, metadata=option(
        "checkpoint .zip or a flow law, bee-law[:NAME,K=V] (default: shipped agent 0)"))
    mavlink: str = field(default=DEFAULT_CLIENT_URL, metadata=option(
        "the autopilot (pymavlink connection string; PX4 SITL's offboard link: "
        "udpin:127.0.0.1:14540)", parse=parse_mavlink_url))
    autopilot: str = field(default="auto", metadata=option(
        "the autopilot's protocol: ArduPilot's GUIDED or PX4's OFFBOARD (auto: as its "
        "HEARTBEAT says)", choices=AUTOPILOTS))
    tunnel: str = field(default="basic", metadata=option(
        "tunnel whose goal line and bounds end the flight"))
    vehicle: str = field(default=DEFAULT_VEHICLE, metadata=option(**VEHICLE_OPTION))
    zenoh_connect: tuple[str, ...] = field(default=(DEFAULT_ENDPOINT,), metadata=option(
        "Zenoh endpoint of the frame publisher, or of a bee-sitl router (repeatable)",
        repeat=True))
    zenoh_mode: str | None = field(default=None, metadata=option(**ZENOH_MODE_OPTION))
    zenoh_config: str | None = field(default=None, metadata=option(**ZENOH_CONFIG_OPTION))
    signing_key: str | None = field(default=None, metadata=option(
        "MAVLink 2 signing passphrase"))
    result: str | None = field(default=None, metadata=option(
        "write the outcome and trajectory as JSON here"))
    height: float | None = field(default=None, metadata=option(
        "flight height in m (default: the tunnel's)", parse=float, positive=True))
    link_timeout: float = field(default=5.0, metadata=option(
        "seconds without a heartbeat before the link counts as lost", positive=True))
    land: bool = field(default=True, metadata=option(
        "do not land at the end of the flight (PX4: hold in AUTO.LOITER)"))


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


def fly(cfg: FlyConfig, task: Task | None = None, progress: bool = True) -> FlightResult:
    """Fly one episode; returns the outcome, raises FlyError (with an exit code) otherwise."""
    import torch
    import zenoh

    import tunnels
    from bee_sitl.learning.actors import load_actor
    from bee_sitl.learning.checkpoint import default_policy

    # Frames arrive on a Zenoh thread; a short GIL switch interval hands them to this loop at
    # once instead of after Python's default 5 ms (docs/design-notes.md, "Zenoh callbacks").
    sys.setswitchinterval(2e-4)
    torch.set_num_threads(1)
    redraw = progress and interactive()  # a log gets plain lines, not carriage returns
    world = tunnels.load(cfg.tunnel)
    actor = load_actor(cfg.policy or default_policy())  # a checkpoint or a flow law
    meta = actor.meta
    task = task or Task(**meta["env"]["task"])
    cam = meta["env"]["camera"]
    stack = FrameStack(int(meta["env"]["frame_stack"]), cam["height"], cam["width"])
    want = (OBS_CHANNELS, cam["height"], cam["width"])
    height = world.flight_height if cfg.height is None else cfg.height

    key_bytes = None if cfg.signing_key is None else signing_key(cfg.signing_key)
    link = Link(cfg.mavlink, signing_key=key_bytes, retry_closed=cfg.link_timeout)
    try:
        pilot = attach(link, cfg.autopilot)
    except FlyError:
        link.close()
        raise
    frames: queue.Queue[FlowFrame] = queue.Queue()
    undecodable: list[str] = []
    session = open_session(zenoh_config(connect=list(cfg.zenoh_connect),
                                      config_file=cfg.zenoh_config, mode=cfg.zenoh_mode))
    sub = session.declare_subscriber(
        key(cfg.vehicle, "flow"), lambda s: _decode(s, frames, undecodable))
    # the world's own verdict: a virtual obstacle (--pose-from) is a crash no autopilot reports
    world_crash: list[str] = []
    state_sub = session.declare_subscriber(
        key(cfg.vehicle, "state"), lambda s: _note_crash(s.payload.to_bytes(), world_crash))
    # reliable and never dropped, as the frames: through a router, a congested link to the
    # recorder dropped a command now and then (Zenoh's default for a put is DROP); blocking
    # costs fly nothing until the socket's buffer (thousands of commands) is full
    cmd_pub = session.declare_publisher(key(cfg.vehicle, "command"),
                                        congestion_control=zenoh.CongestionControl.BLOCK,
                                        reliability=zenoh.Reliability.RELIABLE)
    gaps = GapCounter()
    check = FrameCheck(want, task.dt)
    result = FlightResult(outcome="aborted")
    try:
        first = _first_frame(frames, check, link, cfg.link_timeout)  # all checks before take-off
        _note_source(first, CameraConfig(**cam).source)
        frames.put(first)
        pilot.prepare(height)
        target = task.initial_target()
        answered = -1
        t0: float | None = None
        while True:
            link.pump()
            if link.crashed or world_crash:
                result.outcome = Outcome.CRASH
                break
            if not link.alive(cfg.link_timeout):
                raise FlyError(f"lost the autopilot: {link.closed or 'no heartbeat for '}"
                               f"{'' if link.closed else f'{cfg.link_timeout:g} s'}", EXIT_LINK)
            if undecodable:
                _refused(check, f"an undecodable frame ({undecodable.pop()})")
            try:
                batch = [frames.get(timeout=0.05)]
            except queue.Empty:
                continue
            while not frames.empty():
                batch.append(frames.get_nowait())
            newest = None
            for g in batch:  # each checked in order; the newest good one is answered
                why = check.check(g)
                if why is None:
                    gaps.see(g.seq)
                    newest = g
                else:  # logged and skipped: a forged or corrupt frame is never flown
                    _refused(check, f"frame {g.seq} refused: {why}")
            if newest is None:
                if check.consecutive_refused * task.dt > cfg.link_timeout:
                    raise FlyError(f"no acceptable flow frame for {cfg.link_timeout:g} s",
                                   EXIT_LINK)
                continue
            f = newest
            if f.seq <= answered:
                continue  # a re-sent frame we already answered
            if t0 is None:
                t0 = f.t
            x = float(f.position[0])
            result.trajectory.append([float(v) for v in f.position])
            outcome = judge(world, f.position, round((f.t - t0) / task.dt), task)
            if outcome is not None:
                result.outcome, result.time = outcome, f.t - t0  # sim time, from the frames
                break
            action = actor(stack.push(f.obs)[None], target[None])[0]
            target = task.integrate(target, action)
            pilot.velocity(*velocity_ned(target), f.t)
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
            pilot.finish()
        elif not cfg.land:
            pilot.hover()
    except BaseException as exc:  # any way out in the air: never abandon the vehicle
        if redraw:
            print(file=sys.stderr)
        redraw = False
        why = ("interrupted" if isinstance(exc, KeyboardInterrupt) else str(exc)
               if isinstance(exc, FlyError) else f"{type(exc).__name__}: {exc}")
        pilot.brake_and_land(why)
        raise
    finally:
        if redraw:
            print(file=sys.stderr)
        sub.undeclare()
        state_sub.undeclare()
        cmd_pub.undeclare()
        session.close()
        link.close()
    return result


def _decode(sample: Any, frames: queue.Queue[FlowFrame], bad: list[str]) -> None:
    """Zenoh's callback: a frame for the loop, or a note of why it could not be one."""
    try:
        frames.put(FlowFrame.decode(sample.payload.to_bytes(),
                                    sample.attachment.to_bytes() if sample.attachment else b""))
    except ValueError as exc:
        bad.append(str(exc))


def _refused(check: FrameCheck, what: str) -> None:
    """One line per refused frame for the first few, then one per hundred."""
    if check.refused <= 3 or check.refused % 100 == 0:
        print(f"fly: {what} ({check.refused} refused so far)", file=sys.stderr, flush=True)


def _note_source(frame: FlowFrame, trained_on: str) -> None:
    """One line when the frames' flow is not the kind the policy learnt on: it flies, but the
    gap is measured (docs/image-flow.md) and a researcher should know."""
    made = frame.source_name
    estimated = made in ("image", "camera")
    if (trained_on == "image") != estimated:
        print(f"fly: note: the policy was trained on {trained_on} flow, these frames carry "
              f"{made} flow", file=sys.stderr, flush=True)


def _first_frame(frames: queue.Queue[FlowFrame], check: FrameCheck, link: Link,
                 timeout: float) -> FlowFrame:
    """The first acceptable frame, before take-off: a camera of the wrong size or a silent
    publisher is found on the ground, not in the air."""
    deadline = time.monotonic() + max(timeout, 10.0)
    last = "none arrived"
    while time.monotonic() < deadline:
        link.pump()
        try:
            f = frames.get(timeout=0.05)
        except queue.Empty:
            continue
        why = check.check(f)
        if why is None:
            return f
        last = why
        if why.startswith("shape"):
            raise FlyError(f"flow frames have {why}: the policy was trained on that camera; "
                           "run the sim with the policy's camera (--size)", EXIT_INPUT)
    raise FlyError(f"no acceptable flow frame before take-off ({last}); is the sim publishing "
                   "on this --vehicle and --zenoh-connect?", EXIT_LINK)


def _note_crash(payload: bytes, crashes: list[str]) -> None:
    """Remember a state message's crash (what it says it hit); ignore what is not one."""
    try:
        what = json.loads(payload).get("crashed")
    except (ValueError, AttributeError):
        return
    if what and not crashes:
        crashes.append(str(what))


def run(cfg: FlyConfig) -> int:
    """CLI body: one line of outcome, JSON to --result, exit status by outcome. SIGTERM is
    taken as Ctrl-C: the vehicle brakes and lands before the process ends."""
    def interrupt(*_: Any) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)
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
