"""`bee-sitl flow-node`: a camera's flow frames on Zenoh, end to end, against known geometry.

The "camera" is a lossless PNG sequence rendered by the textured renderer (``PictureCamera``,
320x240 pictures of the 120° pinhole: the estimator's picture size for an 80x60 camera at
``estimator.scale`` 4) along a known trajectory through tunnel 1 at 20 frames/s; a Zenoh
subscriber reads what the node publishes. Expectations:

- the frames: sequence 0, 1, 2, ... without a gap, t = (k + 1)/20 (frame k's flow ends at
  picture k + 1: the first picture has none before it), shape 3x60x80, source "camera";
- the flow: exactly what ``FlowEstimator`` gives on the same pictures (the node must not change
  them, their timing or the rates), and close to the *geometric* flow of the same poses. Measured
  on these trajectories: median end-point error 1.8 px/s straight, 2.0 px/s yawing at 0.5 rad/s
  once derotated, against a median geometric |flow| of 17-18 px/s; the bound is 25% of that
  median |flow| (about 4.2 px/s), so a wrong dt (2×: 13-15 px/s), frames taken in the wrong
  order or a missing derotation (18.5 px/s) all fail;
- derotation: ATTITUDE from a pymavlink sender on UDP makes the yawing flow rotation-free;
  without ``--mavlink`` the same pictures give flow far from the geometric.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import queue
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from pymavlink import mavutil

import tunnels
from bee_sitl.camera import (
    CameraConfig,
    EstimatorConfig,
    FlowCamera,
    Pinhole,
    observation,
    yaw_matrix,
)
from bee_sitl.camera.estimate import FlowEstimator
from bee_sitl.camera.picture import PictureCamera
from bee_sitl.flight.capture import CameraSource
from bee_sitl.flight.config import FlowNodeConfig
from bee_sitl.flight.flow_node import EXIT_CONNECT, LATENCY_WINDOW, FlowNode
from bee_sitl.flight.launch import free_port
from bee_sitl.frames import SOURCE_CODES, FlowFrame, key, zenoh_config

pytestmark = pytest.mark.timeout(120)

FPS = 20.0
N = 24  # pictures; the node publishes N - 1 frames
SPEED = 1.5  # m/s forward (body x)
YAW_RATE = 0.5  # rad/s, the turning trajectory's
CAM = CameraConfig(source="image", estimator=EstimatorConfig(scale=4))  # 320x240 -> 80x60
F = Pinhole(CAM.width, CAM.height, CAM.fov_deg).f
EPE_SHARE = 0.25  # the bound: median end-point error < this share of the median |flow|
M = mavutil.mavlink


def poses(yaw_rate: float) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(position, R_world_from_body, world velocity) of picture k: forward at SPEED, turning
    at ``yaw_rate`` (an arc), level at 1.5 m."""
    out = []
    for k in range(N):
        t = k / FPS
        yaw = yaw_rate * t
        if yaw_rate:
            r = SPEED / yaw_rate
            p = np.array([-4.0 + r * np.sin(yaw), 0.3 + r * (1.0 - np.cos(yaw)), -1.5])
        else:
            p = np.array([-4.0 + SPEED * t, 0.3, -1.5])
        R = yaw_matrix(yaw)
        out.append((p, R, R @ np.array([SPEED, 0.0, 0.0])))
    return out


class Video:
    """A rendered PNG sequence, its pictures and the geometric flow at each picture."""

    def __init__(self, folder: Path, yaw_rate: float) -> None:
        world = tunnels.load("basic")
        cam = PictureCamera(CAM)
        rng = np.random.default_rng(7)
        self.poses = poses(yaw_rate)
        self.pictures = [cam.picture(world, p, R, rng) for p, R, _ in self.poses]
        folder.mkdir(parents=True, exist_ok=True)
        for k, pic in enumerate(self.pictures):
            assert cv2.imwrite(str(folder / f"{k:04d}.png"), pic)
        self.pattern = str(folder / "%04d.png")
        geo = FlowCamera(CameraConfig())  # the paper's camera: exact, rotation-free
        self.geometric = [geo.render(world, p, R, v).flow.reshape(2, -1)
                          for p, R, v in self.poses]

    def direct(self, rates: np.ndarray | None) -> list[np.ndarray]:
        """The observation FlowEstimator makes of picture pairs k, k+1 at the frame period."""
        est = FlowEstimator(CAM)
        out = []
        for a, b in itertools.pairwise(self.pictures):
            obs = np.empty((3, CAM.height * CAM.width), np.float32)
            observation(est.flow(a, b, 1.0 / FPS, rates), F, False, obs)
            out.append(obs)
        return out


@pytest.fixture(scope="module")
def straight(tmp_path_factory: pytest.TempPathFactory) -> Video:
    return Video(tmp_path_factory.mktemp("straight"), 0.0)


@pytest.fixture(scope="module")
def turning(tmp_path_factory: pytest.TempPathFactory) -> Video:
    return Video(tmp_path_factory.mktemp("turning"), YAW_RATE)


def flow_of(obs: np.ndarray) -> np.ndarray:
    """(2, N) px/s back from an observation: |flow|/f times the unit direction."""
    o = obs.reshape(3, -1).astype(np.float64)
    return np.stack([o[0] * F * o[1], o[0] * F * o[2]])


def median_epe(frames: list[np.ndarray], video: Video) -> tuple[float, float]:
    """Median end-point error of frame k's flow against picture k+1's geometric flow, and the
    median geometric |flow| (px/s)."""
    err = [np.linalg.norm(flow_of(o) - video.geometric[k + 1], axis=0)
           for k, o in enumerate(frames)]
    mag = [np.linalg.norm(g, axis=0) for g in video.geometric[1:]]
    return float(np.median(np.concatenate(err))), float(np.median(np.concatenate(mag)))


class Subscriber:
    """The test's ear on bee/<vehicle>/flow and state."""

    def __init__(self, endpoint: str, vehicle: str) -> None:
        import zenoh

        self.frames: queue.Queue[FlowFrame] = queue.Queue()
        self.states: dict[int, dict] = {}
        self.session = zenoh.open(zenoh_config(connect=[endpoint]))
        self.subs = [
            self.session.declare_subscriber(key(vehicle, "flow"), lambda s: self.frames.put(
                FlowFrame.decode(s.payload.to_bytes(), s.attachment.to_bytes()))),
            self.session.declare_subscriber(key(vehicle, "state"), lambda s: self.states.setdefault(
                (d := json.loads(s.payload.to_bytes()))["seq"], d))]

    def take(self, n: int, timeout: float = 20.0) -> list[FlowFrame]:
        out = []
        deadline = time.monotonic() + timeout
        while len(out) < n and time.monotonic() < deadline:
            with contextlib.suppress(queue.Empty):
                out.append(self.frames.get(timeout=0.1))
        return out

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


def run_node(cfg: FlowNodeConfig, expect: int, setup=None) -> tuple[list[FlowFrame],
                                                                    dict[int, dict], FlowNode]:
    """The node's loop in a thread, the test subscribed; the frames it published."""
    node = FlowNode(cfg)
    if setup is not None:
        setup(node)
    sub = Subscriber(cfg.listen[0], cfg.vehicle)
    codes: list[int] = []
    worker = threading.Thread(target=lambda: codes.append(node.run()), daemon=True)
    try:
        worker.start()
        frames = sub.take(expect)
        worker.join(20)
        assert codes == [0]
        time.sleep(0.1)  # the last state message
    finally:
        node.stop.set()
        worker.join(10)
        node.close()
        sub.close()
    return frames, sub.states, node


def udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Autopilot:
    """A tiny vehicle: HEARTBEAT and the body rates (ATTITUDE or SCALED_IMU) at 50 Hz over UDP
    to the node's udpin port, until closed."""

    def __init__(self, port: int, kind: str = "ATTITUDE", yaw_rate: float = YAW_RATE) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                               source_component=1)
        self.kind, self.yaw_rate = kind, yaw_rate
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        t0 = time.monotonic()
        while not self.stop.is_set():
            ms = int(1000 * (time.monotonic() - t0))
            self.conn.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                         0, 4, 0)
            if self.kind == "ATTITUDE":
                self.conn.mav.attitude_send(ms, 0.0, 0.0, 0.1, 0.0, 0.0, self.yaw_rate)
                self.conn.mav.local_position_ned_send(ms, 1.0, 2.0, -1.5, 0.5, 0.0, 0.0)
            else:
                self.conn.mav.scaled_imu_send(ms, 0, 0, -1000, 0, 0,
                                              round(1000 * self.yaw_rate), 0, 0, 0)
            time.sleep(0.02)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        self.conn.close()


def node_config(video: Video, vehicle: str, **kw) -> FlowNodeConfig:
    return FlowNodeConfig(**{"video": video.pattern, "video_fps": FPS, "camera": CAM,
                             "vehicle": vehicle, "listen": (f"tcp/127.0.0.1:{free_port()}",),
                             "wait": 20.0, "quiet": True, **kw})


# ---- the command, as a process --------------------------------------------------------------
def test_the_command_publishes_numbered_timed_camera_frames_of_the_estimated_flow(
        straight: Video, tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    stats = tmp_path / "stats.json"
    proc = subprocess.Popen(
        [sys.executable, "-m", "bee_sitl.cli", "flow-node", "--video", straight.pattern,
         "--video-fps", str(FPS), "--estimator-scale", "4", "--zenoh-listen", endpoint,
         "--vehicle", "fn1", "--wait", "30", "--quiet", "--stats", str(stats)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sub = None
    try:
        port = int(endpoint.rsplit(":", 1)[1])
        deadline = time.monotonic() + 30
        while True:  # the node's endpoint is up once it has loaded
            assert proc.poll() is None, proc.communicate()
            try:
                socket.create_connection(("127.0.0.1", port), 0.2).close()
                break
            except OSError:
                assert time.monotonic() < deadline, "the node never listened"
                time.sleep(0.1)
        sub = Subscriber(endpoint, "fn1")
        frames = sub.take(N - 1, timeout=30)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if sub is not None:
            sub.close()
    assert proc.returncode == 0, err
    assert "not derotated" in err  # no --mavlink: said once, as a warning
    assert f"flow-node: {N - 1} frames" in out and "0 dropped, 0 late" in out
    assert [f.seq for f in frames] == list(range(N - 1))
    assert np.allclose([f.t for f in frames], (np.arange(N - 1) + 1) / FPS, atol=1e-9)
    assert all(f.obs.shape == (3, 60, 80) and f.source == SOURCE_CODES["camera"]
               for f in frames)
    assert all(np.all(f.position == 0) and np.all(f.euler == 0) for f in frames)
    s = json.loads(stats.read_text())
    assert (s["published"], s["dropped"], s["skipped"], s["no_rates"]) == (N - 1, 0, 0, 0)

    direct = straight.direct(None)
    for f, d in zip(frames, direct, strict=True):  # the node's flow is the estimator's
        assert np.allclose(f.obs.reshape(3, -1), d, atol=1e-6)
    epe, mag = median_epe([f.obs for f in frames], straight)
    assert mag > 10.0 and epe < EPE_SHARE * mag, (epe, mag)


# ---- derotation by the autopilot's body rates ------------------------------------------------
@pytest.mark.parametrize("kind", ["ATTITUDE", "SCALED_IMU"])
def test_body_rates_from_mavlink_derotate_the_flow(turning: Video, kind: str) -> None:
    port = udp_port()
    vehicle = Autopilot(port, kind)
    try:
        cfg = node_config(turning, "fn2", mavlink=f"udpin:127.0.0.1:{port}", link_timeout=10.0,
                          realtime=True)  # the rates are matched to frames by wall time
        frames, states, _ = run_node(cfg, N - 1)
    finally:
        vehicle.close()
    assert [f.seq for f in frames] == list(range(N - 1))
    st = states[frames[-1].seq]
    assert st["derotated"] and st["rates_from"] == kind
    assert np.allclose(st["rates"], [0.0, 0.0, YAW_RATE])
    if kind == "ATTITUDE":  # the pose comes along: LOCAL_POSITION_NED and ATTITUDE's angles
        assert np.allclose(frames[-1].position, [1.0, 2.0, -1.5])
        assert np.allclose(frames[-1].velocity, [0.5, 0.0, 0.0])
        assert np.allclose(frames[-1].euler, [0.0, 0.0, 0.1])
    direct = turning.direct(np.array([0.0, 0.0, YAW_RATE]))
    for f, d in zip(frames, direct, strict=True):
        assert np.allclose(f.obs.reshape(3, -1), d, atol=1e-6)
    epe, mag = median_epe([f.obs for f in frames], turning)
    assert epe < EPE_SHARE * mag, (epe, mag)


def test_without_derotation_a_turn_is_not_the_geometric_flow(turning: Video) -> None:
    frames, states, _ = run_node(node_config(turning, "fn3"), N - 1)
    assert len(frames) == N - 1 and not states[frames[-1].seq]["derotated"]
    epe, mag = median_epe([f.obs for f in frames], turning)
    derotated, _ = median_epe(turning.direct(np.array([0.0, 0.0, YAW_RATE])), turning)
    assert epe > 0.6 * mag and epe > 3.0 * derotated, (epe, derotated, mag)


def test_a_frame_without_body_rates_is_withheld_and_its_number_skipped(turning: Video) -> None:
    port = udp_port()
    vehicle = Autopilot(port)
    quiet = {4, 5, 9}  # the frames (by source index) whose period had no rates

    def gyro_gaps(node: FlowNode) -> None:
        rates = node.link.rates
        seen = iter(range(1, N))
        node.link.rates = lambda a, b: None if next(seen) in quiet else rates(a, b)

    try:
        cfg = node_config(turning, "fn4", mavlink=f"udpin:127.0.0.1:{port}", link_timeout=10.0,
                          realtime=True)
        frames, _, node = run_node(cfg, N - 1 - len(quiet), gyro_gaps)
    finally:
        vehicle.close()
    assert [f.seq for f in frames] == [k for k in range(N - 1) if k + 1 not in quiet]
    assert node.counts["no_rates"] == len(quiet) and node.counts["published"] == N - 1 - 3


def test_fps_limit_skips_frames_on_a_grid_and_counts_them(straight: Video) -> None:
    frames, _, node = run_node(node_config(straight, "fn5", fps=10.0), N // 2 - 1)
    assert np.allclose(np.diff([f.t for f in frames]), 0.1, atol=1e-9)  # every other picture
    assert [f.seq for f in frames] == list(range(len(frames))) and len(frames) == N // 2 - 1
    assert node.counts["skipped"] == N // 2
    assert node.latencies.maxlen == LATENCY_WINDOW and node.captured_at is None  # bounded


def test_a_tcp_link_the_autopilot_closes_ends_the_node_with_one_line(
        straight: Video, capsys: pytest.CaptureFixture[str]) -> None:
    """Rates for 0.2 s, then the autopilot closes its end: no rate will come again, so the node
    exits (connect-failure code) instead of withholding every frame from then on."""
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)

    def autopilot() -> None:
        conn, _ = server.accept()
        with conn:
            for _ in range(10):
                conn.sendall(mav.heartbeat_encode(M.MAV_TYPE_QUADROTOR,
                                                  M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 4, 0).pack(mav)
                             + mav.attitude_encode(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(mav))
                time.sleep(0.02)

    thread = threading.Thread(target=autopilot, daemon=True)
    thread.start()
    node = FlowNode(node_config(straight, "fn8", mavlink=f"tcp:127.0.0.1:{port}", wait=0.0,
                                link_timeout=10.0, realtime=True))
    try:
        start = time.monotonic()
        assert node.run() == EXIT_CONNECT
        assert time.monotonic() - start < 1.0  # well before the 1.2 s video's end
    finally:
        node.close()
        thread.join(5)
        server.close()
    err = capsys.readouterr().err.strip().splitlines()
    why = "(the autopilot closed the link|the link was reset)"  # reset: our heartbeats unread
    assert len(err) == 1 and re.fullmatch(
        f"flow-node: error: --mavlink tcp:127.0.0.1:{port}: {why}, so no body rates to "
        "derotate with; restart the node once the autopilot is back", err[0]), err


# ---- calibration: a distorted lens remapped to the policy's pinhole ----------------------------
RAW = (640, 480)
LENSES = {  # a mild barrel lens (114° across: short of 120°) and a 156° fisheye
    "pinhole": (np.array([[300.0, 0.0, 330.5], [0.0, 302.0, 236.8], [0.0, 0.0, 1.0]]),
                np.array([[-0.2, 0.03, 0.001, -0.0008, 0.0]])),
    "fisheye": (np.array([[230.0, 0.0, 318.2], [0.0, 231.0, 241.5], [0.0, 0.0, 1.0]]),
                np.array([[0.02, -0.005, 0.001, -0.0002]])),
}


def write_yaml(path: Path, model: str) -> Path:
    """The lens as cv2.FileStorage writes a calibration."""
    K, dist = LENSES[model]
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", RAW[0])
    fs.write("image_height", RAW[1])
    fs.write("camera_matrix", K)
    fs.write("distortion_coefficients", dist)
    fs.write("distortion_model", model)
    fs.release()
    return path


def brightness(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A smooth scene painted on the directions (x, y, 1): grey levels 38-218."""
    ax, ay = np.arctan(x), np.arctan2(y, np.hypot(1.0, x))
    return 128.0 + 60.0 * np.sin(7.0 * ax) * np.cos(5.0 * ay) + 30.0 * np.sin(11.0 * (ax + ay))


def raw_frame(model: str) -> np.ndarray:
    """What the lens sees of the scene: every raw pixel's ray by OpenCV's own undistortion."""
    K, dist = LENSES[model]
    xs, ys = np.meshgrid(np.arange(RAW[0], dtype=np.float64), np.arange(RAW[1], dtype=np.float64))
    pts = np.stack([xs.ravel(), ys.ravel()], 1).reshape(-1, 1, 2)
    if model == "fisheye":
        n = cv2.fisheye.undistortPoints(pts, K, dist.reshape(4, 1)).reshape(-1, 2)
    else:
        crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
        n = cv2.undistortPoints(pts, K, dist, criteria=crit).reshape(-1, 2)
    return np.clip(np.round(brightness(n[:, 0], n[:, 1])), 0, 255).astype(np.uint8).reshape(
        RAW[1], RAW[0])


def pinhole_picture() -> np.ndarray:
    """The same scene through the policy's pinhole at the picture size."""
    w, h = CAM.picture_size
    pin = Pinhole(w, h, CAM.fov_deg)
    return brightness(pin.u / pin.f, pin.v / pin.f).reshape(h, w)


@pytest.mark.parametrize("model", ["pinhole", "fisheye"])
def test_the_remap_of_a_distorted_frame_recovers_the_pinhole_picture(model: str,
                                                                    tmp_path: Path) -> None:
    from bee_sitl.camera.calibration import Rectifier, load_calibration

    cal = load_calibration(write_yaml(tmp_path / "lens.yaml", model))
    assert cal.model == model and cal.size == RAW
    rect = Rectifier(CAM, RAW, cal)
    raw = raw_frame(model)
    got = rect(cv2.cvtColor(raw, cv2.COLOR_GRAY2BGR)).astype(np.float64)  # colour made grey
    want = pinhole_picture()
    assert got.shape == want.shape == (240, 320)
    K, dist = LENSES[model]
    if model == "pinhole":  # the truth of which rays the lens sees: OpenCV's projection
        w, h = CAM.picture_size
        pin = Pinhole(w, h, CAM.fov_deg)
        rays = np.stack([pin.u / pin.f, pin.v / pin.f, np.ones(w * h)], 1)
        px = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, dist)[0].reshape(-1, 2)
        inside = (px[:, 0] >= -0.5) & (px[:, 0] <= RAW[0] - 0.5) & \
            (px[:, 1] >= -0.5) & (px[:, 1] <= RAW[1] - 0.5)
        assert 0.5 < inside.mean() < 0.95 and abs(rect.coverage - inside.mean()) < 0.01
        assert rect.reduce == (213, 160)  # 300 px a radian against the picture's 92: 3x3 areas
        assert rect.warning is not None and str(tmp_path / "lens.yaml") in rect.warning
        crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
        edges = np.array([[[-0.5, K[1, 2]]], [[RAW[0] - 0.5, K[1, 2]]]])
        x = cv2.undistortPoints(edges, K, dist, criteria=crit)[:, 0, 0]
        across = np.degrees(np.arctan(x[1]) - np.arctan(x[0]))  # about 114°: short of 120°
        assert "outside the camera's view" in rect.warning and abs(rect.fov[0] - across) < 0.5
        seen = cv2.erode(inside.reshape(h, w).astype(np.uint8), np.ones((5, 5))) > 0
        unseen = cv2.dilate(inside.reshape(h, w).astype(np.uint8), np.ones((5, 5))) == 0
        assert np.all(got[unseen] == 0)  # out of the lens's view: black, no texture
    else:
        assert rect.coverage == 1.0 and rect.warning is None and rect.fov[0] > 150
        assert rect.reduce == (320, 240)  # 230 px a radian against the picture's 92: 2x2 areas
        seen = np.ones(want.shape, bool)
    err = np.abs(got - want)[seen]  # measured: mean 0.3, p99 0.9; half a pixel off: 1.6, 4.7
    assert err.mean() < 1.0 and np.percentile(err, 99) < 3.0, (err.mean(), err.max())
    # the control: the same frame only resized is far from the pinhole picture
    resized = cv2.resize(raw, CAM.picture_size, interpolation=cv2.INTER_AREA).astype(float)
    assert np.abs(resized - want)[seen].mean() > 10.0


def test_a_plain_json_calibration_reads_as_the_yaml_does(tmp_path: Path) -> None:
    from bee_sitl.camera.calibration import load_calibration

    K, dist = LENSES["pinhole"]
    path = tmp_path / "lens.json"
    path.write_text(json.dumps({"camera_matrix": K.tolist(), "image_width": RAW[0],
                                "image_height": RAW[1],
                                "distortion_coefficients": dist.ravel().tolist()}))
    a, b = load_calibration(path), load_calibration(write_yaml(tmp_path / "l.yaml", "pinhole"))
    assert np.array_equal(a.K, b.K) and np.array_equal(a.dist, b.dist) and a.size == b.size
    fs = cv2.FileStorage(str(tmp_path / "cv.json"), cv2.FILE_STORAGE_WRITE)  # OpenCV's JSON
    for name, value in (("image_width", RAW[0]), ("image_height", RAW[1]),
                        ("camera_matrix", K), ("distortion_coefficients", dist)):
        fs.write(name, value)
    fs.release()
    c = load_calibration(tmp_path / "cv.json")
    assert np.array_equal(c.K, K) and np.array_equal(c.dist, dist)
    half = c.scaled((320, 240))  # the same lens binned 2x2: pixel centres kept
    assert np.allclose(half.K[0], [150.0, 0.0, (330.5 + 0.5) / 2 - 0.5])


YAML = "%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\n"
MATRIX = "camera_matrix: !!opencv-matrix\n   rows: {r}\n   cols: 3\n   dt: d\n   data: [{d}]\n"
K_OK = "300., 0., 320., 0., 300., 240., 0., 0., 1."


@pytest.mark.parametrize("name, text, why", [
    ("empty.yaml", "", "the file is empty"),
    ("broken.yaml", "hello: [1, 2\n", "not an OpenCV YAML/XML/JSON file"),
    ("nok.yaml", YAML, "no field camera_matrix"),
    ("k23.yaml", YAML + MATRIX.format(r=2, d="1., 0., 1., 0., 1., 1."), "camera_matrix is 2x3"),
    ("kneg.yaml", YAML + MATRIX.format(r=3, d=K_OK.replace("300.", "-300.", 1)), "fx, fy > 0"),
    ("kout.yaml", YAML + MATRIX.format(r=3, d=K_OK.replace("320.", "900.")), "outside the"),
    ("d3.yaml", YAML + MATRIX.format(r=3, d=K_OK) + "distortion_coefficients: [0.1, 0.2, 0.3]\n",
     "distortion_coefficients has 3 values"),
    ("fish5.yaml", YAML + MATRIX.format(r=3, d=K_OK) + "distortion_model: fisheye\n"
     "distortion_coefficients: [0.1, 0.2, 0.3, 0.4, 0.5]\n", "the fisheye model takes 4"),
    ("model.yaml", YAML + MATRIX.format(r=3, d=K_OK) + "distortion_model: banana\n",
     "distortion_model 'banana'"),
    ("w0.yaml", YAML.replace("640", "0") + MATRIX.format(r=3, d=K_OK), "image_width 0"),
    ("nan.json", '{"image_width": 640, "image_height": 480, "camera_matrix": '
     '[[NaN, 0, 320], [0, 300, 240], [0, 0, 1]]}', "not JSON (NaN is not a number)"),
    ("list.json", "[1, 2, 3]", "not a calibration"),
    ("missing.yaml", None, "no such file"),
])
def test_a_bad_calibration_file_is_one_line_naming_file_and_field(
        name: str, text: str | None, why: str, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    from test_hostile_cli import one_line_error

    path = tmp_path / name
    if text is not None:
        path.write_text(text)
    line = one_line_error(capsys, ["flow-node", "--video", "v.avi", "--calibration", str(path)])
    assert f"calibration {path}: " in line and why in line, line


@pytest.mark.parametrize("argv, why", [
    (["flow-node"], "give --camera INDEX or --video FILE"),
    (["flow-node", "--camera", "0"], "--camera needs --calibration FILE"),
    (["flow-node", "--video", "/nonexistent/v.avi"], "--video /nonexistent/v.avi: no such file"),
    (["flow-node", "--video", "v.avi", "--fps", "0"], "--fps 0.0: must be positive"),
    (["flow-node", "--video", "v.avi", "--estimator-scale", "9"], "--estimator-scale '9'"),
    (["flow-node", "--video", "v.avi", "--mavlink", "udpin:127.0.0.1:14551"],
     "--video v.avi with --mavlink needs --realtime"),
])
def test_a_bad_command_line_is_one_line(argv: list[str], why: str,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    from test_hostile_cli import one_line_error

    assert why in one_line_error(capsys, argv)


def test_a_calibrated_video_file_is_remapped_and_timed_by_its_container(tmp_path: Path) -> None:
    """An FFV1 .avi (lossless) of a still fisheye view: its own 20 frames/s give the times,
    the calibration's remap the picture; a still scene has no flow."""
    path = tmp_path / "raw.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), FPS, RAW, False)
    assert writer.isOpened()
    still = raw_frame("fisheye")
    for _ in range(5):
        writer.write(still)
    writer.release()
    cfg = FlowNodeConfig(video=str(path), calibration=str(write_yaml(tmp_path / "l.yaml",
                                                                     "fisheye")),
                         camera=CAM, vehicle="fn6", listen=(f"tcp/127.0.0.1:{free_port()}",),
                         wait=20.0, quiet=True)
    frames, _, node = run_node(cfg, 4)
    assert node.rectify.maps is not None and node.rectify.coverage == 1.0
    assert [f.seq for f in frames] == [0, 1, 2, 3]
    assert np.allclose([f.t for f in frames], np.arange(1, 5) / FPS, atol=1e-6)
    assert max(float(np.median(f.obs[0])) for f in frames) * F < 0.5  # px/s: nothing moved


class FakeCapture:
    """cv2.VideoCapture's stand-in for a live camera: pictures at 30 frames/s, in colour;
    ``stamps``: with a driver's timestamps (CAP_PROP_POS_MSEC, on its own clock), else 0."""

    def __init__(self, pictures: list[np.ndarray], stamps: bool = False) -> None:
        self.pictures = [cv2.cvtColor(p, cv2.COLOR_GRAY2BGR) for p in pictures]
        self.given = 0
        self.t0 = time.monotonic()
        self.stamps = stamps

    def isOpened(self) -> bool:  # noqa: N802 (OpenCV's name)
        return True

    def get(self, prop: int) -> float:
        if prop == cv2.CAP_PROP_POS_MSEC and self.stamps:
            return 4.2e6 + 1000.0 * self.given / 30.0  # the frame last read, taken on the grid
        return 30.0 if prop == cv2.CAP_PROP_FPS else 0.0

    def read(self) -> tuple[bool, np.ndarray]:
        time.sleep(max(0.0, self.t0 + (self.given + 1) / 30.0 - time.monotonic()))
        self.given += 1
        return True, self.pictures[self.given % len(self.pictures)]

    def release(self) -> None:
        pass


@pytest.mark.parametrize("slow", [False, True])
def test_a_live_camera_is_read_by_a_thread_on_the_fps_grid_and_every_frame_counted(
        straight: Video, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, slow: bool) -> None:
    """30 frames/s in, 20 Hz out (two frames in three, by their read times); every frame the
    camera gave between two published ones is skipped by --fps or counted dropped, also when
    the estimator is slower than the camera (``slow``: 80 ms a frame)."""
    fake = FakeCapture(straight.pictures)
    monkeypatch.setattr(cv2, "VideoCapture", lambda *_: fake)
    w, h = CAM.picture_size
    f = w / (2 * np.tan(np.radians(60)))
    lens = tmp_path / "pinhole.json"  # the policy's own pinhole: the remap is the identity
    lens.write_text(json.dumps({"image_width": w, "image_height": h, "camera_matrix": [
        [f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1]]}))
    cfg = FlowNodeConfig(device=0, calibration=str(lens), camera=CAM, vehicle="fn7",
                         listen=(f"tcp/127.0.0.1:{free_port()}",), wait=20.0, quiet=True,
                         frames=20, video_fps=25.0)

    def slow_estimator(node: FlowNode) -> None:
        flow = node.estimator.flow
        node.estimator.flow = lambda *a: (time.sleep(0.08), flow(*a))[1]

    frames, states, node = run_node(cfg, 20, slow_estimator if slow else None)
    assert "--video-fps applies to --video only: ignored with --camera 0" in node.warnings
    assert node.source.clock == "read"  # the fake driver gives no stamps
    assert [f.seq for f in frames] == list(range(20))
    assert all(s["input"] == "camera 0" for s in states.values())
    c = node.counts
    if slow:
        assert node.dropped >= 20 and c["published"] == 20, (node.dropped, c)
    else:
        gaps = np.diff([f.t for f in frames])
        assert abs(gaps.mean() - 0.05) < 0.006 and gaps.min() > 0.02, gaps
        assert c["published"] == 20 and abs(c["skipped"] - c["read"] / 3) <= 3, c
    st = [states[f.seq] for f in frames]  # between two frames, each camera frame is counted
    for a, b in itertools.pairwise(st):
        assert b["frame"] - a["frame"] - 1 == (b["skipped"] - a["skipped"]) + \
            (b["dropped"] - a["dropped"]), (a, b)
    assert np.array_equal(node.rectify(fake.pictures[3]), straight.pictures[3])
    assert np.array_equal(node.rectify(straight.pictures[3][:, :, None]), straight.pictures[3])


def test_a_live_camera_is_timed_by_its_drivers_stamps_while_they_advance(
        straight: Video, monkeypatch: pytest.MonkeyPatch) -> None:
    """The driver's stamps lie on the 30 frames/s grid; the read times jitter around it."""
    fake = FakeCapture(straight.pictures, stamps=True)
    monkeypatch.setattr(cv2, "VideoCapture", lambda *_: fake)
    camera = CameraSource(0)
    try:
        frames = [camera.read() for _ in range(6)]
        assert camera.clock == "driver"
        fake.stamps = False  # the stamps stop advancing: read times from here, no jump back
        later = [camera.read() for _ in range(4)]
    finally:
        camera.close()
    t = np.array([f.t for f in frames])
    index = np.array([f.index for f in frames])
    assert np.allclose(t, index / 30.0, rtol=0.0, atol=1e-6), (t, index)
    assert camera.clock == "read" and np.all(np.diff([f.t for f in frames + later]) > 0)
