"""`sim --pose-from`: our simulated ArduCopter plays the real vehicle in an open field.

The autopilot flies in a runner thread (``vehicle.autopilot.run``, 4x real time) from a
take-off point off the NED origin with a 90° heading; a scripted pymavlink client flies it
(GUIDED, arm, take-off, forward = east); the pose-from loop runs in a thread against it and a
Zenoh subscriber reads its frames. Expectations are derived by hand from the client's own
telemetry (same ``time_boot_ms``): tunnel = spawn + Rz(yaw0)ᵀ·(p − p0), the height the
vehicle's own; the forward flight runs into a column that exists only in the tunnel file.
"""

from __future__ import annotations

import json
import math
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

import tunnels
from bee_sitl.camera import CameraConfig, FlowCamera
from bee_sitl.flight import pose_from
from bee_sitl.flight.launch import free_port
from bee_sitl.flight.sim import SimConfig
from bee_sitl.frames import FlowFrame, key, zenoh_config
from vehicle import Quadrotor
from vehicle.autopilot import Autopilot, run

pytestmark = pytest.mark.timeout(90)

M = mavutil.mavlink
START = (2.0, -1.0)  # the take-off point, NED (m), off the EKF origin on purpose
SPAWN = (-3.0, 0.0)  # where it is put in the tunnel
VEL = (0.1, 1.0)  # NED north, east: forward (east) and a little north -> tunnel -y
RADIUS = 0.5 + 0.339  # column radius + rotor disks: the crash distance from the column axis


def field_tunnel(tmp: Path) -> str:
    """Walls far apart, one column on the path, 3 m ahead of the spawn."""
    return str(tunnels.save(tunnels.from_dict({
        "name": "field", "geometry": {"wall_height": 3.0, "flight_height": 1.5,
                                      "goal_x": 20.0, "bounds_x": [-7.0, 27.0]},
        "walls": {"port": [[-5.0, -4.0], [25.0, -4.0]],
                  "starboard": [[-5.0, 4.0], [25.0, 4.0]]},
        "columns": [{"x": 0.0, "y": 0.0, "dx": 1.0, "dy": 1.0}],
        "spawn": {"train": {"x": [-4.0, -3.0], "y": [-0.5, 0.5]},
                  "test": {"x": [-4.0, -3.0], "y": [-0.5, 0.5]}}}), tmp / "field.toml"))


def r_hand(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rz(yaw)·Ry(pitch)·Rx(roll), written out."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch),
                              math.sin(pitch), math.cos(yaw), math.sin(yaw))
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


class Client:
    """The pilot's script: records telemetry by time_boot_ms and the modes heartbeats show."""

    def __init__(self, port: int) -> None:
        self.c = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=250)
        hb = self.c.wait_heartbeat(timeout=10)
        assert hb is not None
        self.pos: dict[int, object] = {}
        self.att: dict[int, object] = {}
        self.modes: list[int] = []
        self.armed = False
        self.see(hb)
        for msg_id, us in ((M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20_000),
                           (M.MAVLINK_MSG_ID_ATTITUDE, 20_000),
                           (M.MAVLINK_MSG_ID_HEARTBEAT, 50_000)):
            self.cmd(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, us)

    def cmd(self, command: int, *p: float) -> None:
        q = [*p, 0, 0, 0, 0, 0, 0, 0][:7]
        self.c.mav.command_long_send(1, 1, command, 0, *q)

    def pump(self, seconds: float = 0.0):
        """Read for ``seconds`` (what is pending at least); the last position seen."""
        last, end = None, time.monotonic() + seconds
        while True:
            m = self.c.recv_match(blocking=True, timeout=0.02)
            if m is not None:
                self.see(m)
                if m.get_type() == "LOCAL_POSITION_NED":
                    last = m
            now = time.monotonic()
            if now >= end and (m is None or now >= end + 0.1):  # streams never pause
                return last

    def see(self, m) -> None:
        t = m.get_type()
        if t == "LOCAL_POSITION_NED":
            self.pos[m.time_boot_ms] = m
        elif t == "ATTITUDE":
            self.att[m.time_boot_ms] = m
        elif t == "HEARTBEAT" and m.get_srcSystem() == 1:
            if not self.modes or self.modes[-1] != m.custom_mode:
                self.modes.append(m.custom_mode)
            self.armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    def until(self, what, seconds: float, why: str) -> None:
        end = time.monotonic() + seconds
        while not what():
            assert time.monotonic() < end, f"timed out waiting for {why}"
            self.pump(0.02)


@pytest.mark.slow
def test_a_real_vehicle_flies_a_virtual_tunnel_and_brakes_at_a_virtual_column(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import zenoh

    ap = Autopilot(Quadrotor(), url="tcpin:127.0.0.1:0")
    ap.reset(position=(*START, 0.0), yaw=math.pi / 2, on_ground=True)
    port = int(ap.urls[0].rsplit(":", 1)[1])
    stop = threading.Event()
    runner = threading.Thread(target=run, args=(ap,), kwargs={"speedup": 4.0, "stop": stop},
                              daemon=True)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    tunnel = field_tunnel(tmp_path)
    cfg = SimConfig(tunnel=tunnel, vehicle="pf", listen=(endpoint,), quiet=True,
              pose_from=f"tcp:127.0.0.1:{port}", spawn_at=f"{SPAWN[0]},{SPAWN[1]}")
    loop = pose_from.build(cfg, link_timeout=2.0)
    codes: list[int] = []
    worker = threading.Thread(target=lambda: codes.append(loop.run()), daemon=True)
    got: queue.Queue[FlowFrame] = queue.Queue()
    states: dict[int, dict] = {}
    session = zenoh.open(zenoh_config(connect=[endpoint]))
    subs = [session.declare_subscriber(key("pf", "flow"), lambda s: got.put(FlowFrame.decode(
                s.payload.to_bytes(), s.attachment.to_bytes()))),
            session.declare_subscriber(key("pf", "state"), lambda s: states.setdefault(
                (d := json.loads(s.payload.to_bytes()))["seq"], d))]
    client = None
    try:
        runner.start()
        worker.start()
        client = Client(port)
        client.until(lambda: loop.frames > 0 and got.qsize() > 0, 20, "the first frames")
        client.cmd(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
        client.until(lambda: client.modes[-1] == 4, 10, "GUIDED")
        client.cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        client.until(lambda: client.armed, 10, "arming")
        client.cmd(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.5)
        client.until(lambda: (p := client.pump()) is not None and p.z < -1.45, 20, "take-off")
        while client.modes[-1] == 4:  # forward until the virtual crash puts it in BRAKE
            client.c.mav.set_position_target_local_ned_send(
                0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x0DC7, 0, 0, 0, *VEL, 0, 0, 0, 0, 0, 0)
            client.pump(0.02)
            assert ap.time < 40, "never crashed"
        client.until(lambda: client.modes[-1] == 9, 10, "LAND after BRAKE")
        client.until(lambda: not client.armed, 30, "touchdown")
        client.pump(0.5)
        assert ap.mode == "LAND"
        stop.set()  # the vehicle goes silent: the link is lost
        runner.join(10)
        worker.join(10)
        assert codes == [pose_from.EXIT_LINK]
    finally:
        stop.set()
        loop.stop.set()
        worker.join(10)
        runner.join(10)
        loop.close()
        for s in subs:
            s.undeclare()
        session.close()
        if client is not None:
            client.c.close()
        ap.close()
    err = capsys.readouterr().err
    assert err.count("BRAKE") == 1 and err.count(": LAND") == 1 and "lost the autopilot" in err
    assert client.modes[-3:] == [4, 17, 9]

    frames = [got.get_nowait() for _ in range(got.qsize())]
    # every frame numbered in order; 20 Hz of vehicle time once the 50 Hz streams run
    assert [f.seq for f in frames] == list(range(frames[0].seq, frames[0].seq + len(frames)))
    armed = [f for f in frames if states[f.seq]["anchored"]]
    assert len(armed) > 100
    assert np.allclose(np.diff([f.t for f in armed]), 0.05, atol=1e-9)

    # the anchor: the first armed sample, at the take-off point with the 90° heading
    a = states[armed[0].seq]
    p0, yaw0 = np.array(a["anchor_ned"]), a["anchor_yaw"]
    assert np.allclose(p0[:2], START, atol=0.01) and abs(yaw0 - math.pi / 2) < 0.01
    assert all(states[f.seq]["anchor_ned"] == a["anchor_ned"] for f in armed)

    camera = FlowCamera(CameraConfig())
    world = tunnels.load(tunnel)
    c, s = math.cos(yaw0), math.sin(yaw0)
    checked = 0
    last = min(max(client.pos), max(client.att))  # the two arrive in no fixed order
    seen = [f for f in armed if round(f.t * 1000) <= last]
    for f in seen:
        m, att = client.pos[round(f.t * 1000)], client.att[round(f.t * 1000)]
        dn, de = m.x - p0[0], m.y - p0[1]
        want = np.array([SPAWN[0] + c * dn + s * de, SPAWN[1] - s * dn + c * de, m.z])
        np.testing.assert_allclose(f.position, want, atol=1e-6)
        np.testing.assert_allclose(f.position[:2], [SPAWN[0] + de, SPAWN[1] - dn],
                                   atol=0.02 * math.hypot(dn, de) + 1e-3)  # 90°, by eye
        vel = np.array([c * m.vx + s * m.vy, -s * m.vx + c * m.vy, m.vz])
        np.testing.assert_allclose(f.velocity, vel, atol=1e-6)
        R = r_hand(att.roll, att.pitch, att.yaw - yaw0)
        np.testing.assert_allclose(camera.render(world, want, R, vel).obs, f.obs, atol=1e-4)
        checked += 1
    assert checked == len(seen) > len(armed) - 20

    # flown forward = east = tunnel +x, a little north = tunnel -y, into column 0
    hit = next(f for f in armed if states[f.seq]["crashed"])
    assert states[hit.seq]["crashed"] == "column 0"
    before = armed[armed.index(hit) - 1]
    assert np.hypot(*hit.position[:2]) < RADIUS <= np.hypot(*before.position[:2])
    assert hit.position[0] > SPAWN[0] + 2.0 and hit.position[1] < SPAWN[1]


SCRIPT = """
import sys
from bee_sitl.flight.sim import SimConfig, run

sys.exit(run(SimConfig(tunnel=sys.argv[1], pose_from=sys.argv[2], vehicle="pt",
                       listen=(sys.argv[3],), quiet=True)))
"""  # the sim's own entry, dispatching on --pose-from


def test_run_ends_cleanly_on_sigterm(tmp_path: Path) -> None:
    import zenoh

    ap = Autopilot(Quadrotor(), url="tcpin:127.0.0.1:0")
    stop = threading.Event()
    runner = threading.Thread(target=run, args=(ap,), kwargs={"speedup": 2.0, "stop": stop},
                              daemon=True)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    got: queue.Queue[int] = queue.Queue()
    runner.start()
    proc = subprocess.Popen([sys.executable, "-c", SCRIPT, field_tunnel(tmp_path),
                             ap.urls[0].replace("tcpin", "tcp"), endpoint],
                            stderr=subprocess.PIPE, text=True)
    session = zenoh.open(zenoh_config(connect=[endpoint]))
    sub = session.declare_subscriber(key("pt", "flow"), lambda s: got.put(1))
    try:
        got.get(timeout=40)  # frames flow (seeded spawn, defaults of SimConfig)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(15) == 0
        assert "error" not in proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
        sub.undeclare()
        session.close()
        stop.set()
        runner.join(10)
        ap.close()
