"""`sim --pose-from` with a PX4 vehicle: PX4's streams, its hold-then-land, its mode names.

The vehicle is tests/px4_standin.py's PX4 (its commander: HEARTBEAT with PX4's custom modes,
DO_SET_MODE with params 4-7 zero or DENIED, AUTO.LOITER holds, AUTO.LAND descends and disarms
on touchdown), with what pose-from needs on top: ATTITUDE beside LOCAL_POSITION_NED, and a
pilot in the stand-in's own thread flying OFFBOARD velocities (the stand-in's link locks onto
its first sender, pose-from here, as PX4 SITL's GCS link does). Heading 90°: the vehicle flies
east, which is the tunnel's +x; a column 3 m ahead of the spawn exists only in the tunnel.
"""

from __future__ import annotations

import json
import math
import queue
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from px4_standin import LOITER, OFFBOARD, PX4StandIn
from test_pose_from import field_tunnel

from bee_sitl.flight import pose_from
from bee_sitl.flight.launch import free_port
from bee_sitl.flight.sim import SimConfig
from bee_sitl.frames import key, zenoh_config

pytestmark = pytest.mark.timeout(90)

SPAWN = (-3.0, 0.0)
RADIUS = 0.5 + 0.339  # column radius + rotor disks: the crash distance from the column axis


class PoseVehicle(PX4StandIn):
    """PX4's stand-in with ATTITUDE (level, heading ``yaw``) at 50 Hz, every command and
    message it gets recorded, and a pilot: ``fly(v)`` arms it in OFFBOARD flying NED ``v``."""

    def __init__(self, remote_port: int, yaw: float) -> None:
        super().__init__(remote_port, params={"COM_OF_LOSS_T": 1e9})  # the pilot's stream
        self.yaw = yaw
        self.commands: list[tuple[int, list[float]]] = []
        self.kinds: set[str] = set()
        self.script: list[float] | None = None
        self.requests: queue.Queue[list[float]] = queue.Queue()
        self.att_due = 0.0

    def fly(self, velocity: list[float]) -> None:
        self.requests.put(velocity)

    def _handle(self, m: Any) -> None:
        self.kinds.add(m.get_type())
        super()._handle(m)

    def _command(self, cmd: int, p: list[float]) -> int:
        self.commands.append((cmd, list(p)))
        return super()._command(cmd, p)

    def _step(self, now: float, dt: float) -> None:
        while not self.requests.empty():  # the pilot, on its own link (not modelled)
            self.script = self.requests.get()
            if not self.armed:
                self.armed, self.armed_at, self.took_off = True, now, False
                self.offboard_at = now
                self._set_user_mode(OFFBOARD, now)
        super()._step(now, dt)

    def _commanded(self) -> list[float]:
        if self.nav == OFFBOARD and self.script is not None:
            return list(self.script)
        return super()._commanded()

    def _telemetry(self, now: float) -> None:
        super()._telemetry(now)
        if now >= self.att_due:
            self.att_due = now + 0.02
            self.mav.attitude_send(int(now * 1000) & 0xFFFFFFFF, 0.0, 0.0, self.yaw,
                                   0.0, 0.0, 0.0)


def wait(what: Any, seconds: float, why: str) -> None:
    end = time.monotonic() + seconds
    while not what():
        assert time.monotonic() < end, f"timed out waiting for {why}"
        time.sleep(0.02)


def test_a_px4_vehicle_holds_then_lands_at_a_virtual_column(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import zenoh

    mav_port = free_port()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = SimConfig(tunnel=field_tunnel(tmp_path), vehicle="pfx", listen=(endpoint,),
                    quiet=True, pose_from=f"udpin:127.0.0.1:{mav_port}",
                    spawn_at=f"{SPAWN[0]},{SPAWN[1]}")
    loop = pose_from.build(cfg, link_timeout=3.0)
    states: list[dict] = []
    session = zenoh.open(zenoh_config(connect=[endpoint]))
    sub = session.declare_subscriber(key("pfx", "state"),
                                     lambda s: states.append(json.loads(s.payload.to_bytes())))
    vehicle = PoseVehicle(mav_port, yaw=math.pi / 2).start()
    codes: list[int] = []
    worker = threading.Thread(target=lambda: codes.append(loop.run()), daemon=True)
    try:
        worker.start()
        wait(lambda: loop.frames > 5, 20, "the first frames")
        assert loop.px4  # told by HEARTBEAT.autopilot
        vehicle.fly([0.0, 0.0, -1.0])  # take off
        wait(lambda: vehicle.pos[2] < -1.5, 10, "take-off")
        vehicle.fly([0.0, 1.0, 0.0])  # east: the tunnel's +x
        wait(lambda: vehicle.happened("AUTO.LOITER") is not None, 15, "the hold")
        wait(lambda: vehicle.happened("AUTO.LAND") is not None, 10, "the landing")
        wait(lambda: not vehicle.armed, 15, "the disarm on touchdown")
        time.sleep(0.3)
    finally:
        loop.stop.set()
        worker.join(10)
        vehicle.close()
        sub.undeclare()
        session.close()
        loop.close()
    assert codes == [pose_from.EXIT_OK]
    err = capsys.readouterr().err
    assert "virtual crash into column 0" in err and err.count(": AUTO.LOITER") == 1
    assert err.count(": AUTO.LAND") == 1 and "BRAKE" not in err

    # the streams asked for as PX4 wants: SET_MESSAGE_INTERVAL, params 3-7 zero
    intervals = [p for c, p in vehicle.commands if c == 511]
    asked = {int(p[0]) for p in intervals}
    assert asked == {30, 32}  # ATTITUDE, LOCAL_POSITION_NED
    assert all(p[1] == 20_000 and p[2:] == [0.0] * 5 for p in intervals)
    assert "REQUEST_DATA_STREAM" not in vehicle.kinds
    # the crash modes: DO_SET_MODE (custom, main 4, sub 3 = LOITER, then sub 6 = LAND)
    modes = [p for c, p in vehicle.commands if c == 176]
    assert modes == [[1.0, 4.0, 3.0, 0.0, 0.0, 0.0, 0.0], [1.0, 4.0, 6.0, 0.0, 0.0, 0.0, 0.0]]
    assert [r for c, r in vehicle.acks if c == 176] == [0, 0]  # ACCEPTED
    assert vehicle.happened("AUTO.LOITER") < vehicle.happened("AUTO.LAND") \
        < vehicle.happened("disarmed by landing")
    assert vehicle.nav == LOITER  # PX4 returns to the mode before LAND: here, the hold

    # the state channel: PX4's mode names, the crash where the column's radius begins
    names = [s["mode"] for s in states]
    for name in ("OFFBOARD", "AUTO.LOITER", "AUTO.LAND"):
        assert name in names
    crashed = [s for s in states if s["crashed"] is not None]
    assert crashed and crashed[0]["crashed"] == "column 0"
    x_at_crash = min(s["position"][0] for s in crashed)
    assert -RADIUS - 0.1 < x_at_crash < -RADIUS + 0.1
    assert all(abs(s["position"][1]) < 0.05 for s in states)  # east is straight ahead
