"""`bee-sitl flow-node`: a real camera's optic flow, on the sim's Zenoh keys, for `bee-sitl fly`.

Why: a policy trained on the sim's flow frames should fly a real vehicle unchanged. This
process is the real vehicle's camera: every frame from a live camera (``--camera``) or a video
(``--video``) is made grey, remapped once to the policy's pinhole (the calibration's
undistortion and resampling, ``bee_sitl.camera.calibration``), and the flow between it and the
previous frame is estimated over their real time difference (``FlowEstimator``), derotated with
the gyro's body rates from the autopilot (``--mavlink``, ``flight.gyro``), made into the
observation and published by ``FramePublisher`` with source "camera": the same frames, keys
and sequence numbers as the sim's, so ``fly`` cannot tell them apart.

Nothing is lost silently: frames a live camera gave while the estimator was busy are counted
as dropped, frames left out by ``--fps`` as skipped, frames published later than the next
one arrived as late; a frame with no fresh body rates is withheld, and its sequence number
skipped so every subscriber counts the gap; a TCP ``--mavlink`` link the autopilot closes
ends the node (exit 3), since no rate would come again. The first frame has no predecessor,
so while ``--fps`` keeps every frame, published frame k is source frame k + 1 (from a video
at F frames/s: t = (k + 1)/F).
"""

from __future__ import annotations

import collections
import signal
import sys
import threading
import time
from typing import Any

import numpy as np

from bee_sitl.camera.calibration import Rectifier, load_calibration
from bee_sitl.camera.estimate import FlowEstimator
from bee_sitl.camera.geometric import observation
from bee_sitl.flight.capture import CameraSource, Captured, VideoSource
from bee_sitl.flight.config import FlowNodeConfig
from bee_sitl.flight.gyro import VehicleLink
from bee_sitl.flight.publisher import FramePublisher
from bee_sitl.jsonfile import write_json
from bee_sitl.progress import LOG_INTERVAL, interactive

GRID_SLACK = 0.25  # of a period: a frame this early for its --fps slot still takes it
EXIT_OK, EXIT_CONNECT = 0, 3
LATENCY_WINDOW = 1200  # published frames (a minute at 20 Hz) the latency median and p99 are of


def _say(text: str) -> None:
    print(f"flow-node: {text}", file=sys.stderr, flush=True)


class FlowNode:
    """Frames in, flow frames out; ``run()`` until the video ends, a limit, or ``stop``.

    ``keep_times`` (a benchmark's finite run): every published frame's latency and capture time
    (``captured_at``, by sequence number); otherwise only the last ``LATENCY_WINDOW`` latencies
    are kept, so a node left running holds a bounded amount."""

    def __init__(self, cfg: FlowNodeConfig, keep_times: bool = False) -> None:
        if (cfg.device is None) == (cfg.video is None):
            raise ValueError("give --camera INDEX or --video FILE")
        if cfg.device is not None and cfg.calibration is None:
            raise ValueError("--camera needs --calibration FILE: a lens's focal length and "
                             "distortion are not the policy's pinhole (docs/flow-node.md)")
        if cfg.video is not None and cfg.mavlink and not cfg.realtime:
            raise ValueError(f"--video {cfg.video} with --mavlink needs --realtime: body rates "
                             "are matched to frames by wall time, which means nothing for "
                             "frames decoded as fast as they go")
        self.cfg = cfg
        self.camera = cfg.camera
        self.stop = threading.Event()
        self.warnings: list[str] = []
        calibration = load_calibration(cfg.calibration) if cfg.calibration else None
        self.source: VideoSource | CameraSource = (
            VideoSource(cfg.video, cfg.video_fps, cfg.realtime) if cfg.video is not None
            else CameraSource(cfg.device or 0))
        self.link: VehicleLink | None = None
        self.out: FramePublisher | None = None
        try:
            self.rectify = Rectifier(self.camera, self.source.size, calibration)
            self.estimator = FlowEstimator(self.camera)
            self.f = self.estimator.pinhole.f
            if cfg.mavlink:
                self.link = VehicleLink(cfg.mavlink)
            self.out = FramePublisher(cfg.vehicle, cfg.listen, cfg.zenoh_config, source="camera",
                                      connect=cfg.connect, mode=cfg.zenoh_mode)
            self.obs = np.empty((3, self.camera.height, self.camera.width), np.float32)
            self._warm_up()
        except BaseException:
            self.close()
            raise
        for w in (self.source.warning, self.rectify.warning):
            if w:
                self.warnings.append(w)
        if cfg.device is not None:
            unused = [flag for flag, given in (("--video-fps", cfg.video_fps is not None),
                                               ("--realtime", cfg.realtime)) if given]
            if unused:
                verb = "applies" if len(unused) == 1 else "apply"
                self.warnings.append(f"{' and '.join(unused)} {verb} to --video only: ignored "
                                     f"with --camera {cfg.device}")
        if self.link is None:
            self.warnings.append("no --mavlink: the flow is not derotated (the policy will see "
                                 "the vehicle's rotation as motion)")
        # s, capture -> publish: the last LATENCY_WINDOW published frames' (all: keep_times)
        self.latencies: collections.deque[float] = collections.deque(
            maxlen=None if keep_times else LATENCY_WINDOW)
        self.latency_max = 0.0  # s, of every published frame
        self.captured_at: dict[int, float] | None = {} if keep_times else None  # seq -> wall
        self.counts = {"read": 0, "published": 0, "skipped": 0, "late": 0, "no_rates": 0,
                       "out_of_order": 0}
        self.first_t: float | None = None
        self.last_t: float | None = None
        self._dropped_before = self._gaps_before = 0  # the camera's, before the loop began

    # ---- the loop ---------------------------------------------------------------------------
    def run(self, progress: bool = False) -> int:
        """Publish until the video ends, ``--duration``/``--frames``, or ``stop`` is set."""
        cfg, out = self.cfg, self.out
        assert out is not None
        if self.link is not None and not self.link.wait(cfg.link_timeout, self.stop):
            if self.stop.is_set():
                return EXIT_OK
            if self.link.closed is not None:
                return self._link_lost()
            _say(f"error: no body rates (ATTITUDE or IMU) from --mavlink {cfg.mavlink} in "
                 f"{cfg.link_timeout:g} s")
            return EXIT_CONNECT
        if cfg.wait > 0 and not self._wait_for_subscriber(cfg.wait):
            _say(f"no subscriber after --wait {cfg.wait:g} s: publishing anyway")
        period = 1.0 / cfg.fps
        prev: tuple[Captured, np.ndarray] | None = None
        due: float | None = None  # frame time of the next --fps slot
        said_no_rates = False
        tty = interactive()
        last_line = time.monotonic()
        self._dropped_before, self._gaps_before = self.dropped, self.gaps
        while not self.stop.is_set():
            if self.link is not None and self.link.closed is not None:
                return self._link_lost()  # no rate will come again: withholding is forever
            cap = self.source.read()
            if cap is None:
                break
            self.counts["read"] += 1
            if self.first_t is None:
                self.first_t = cap.t
            if cap.t - self.first_t > cfg.duration + 1e-9:
                break
            if prev is not None and cap.t <= prev[0].t:
                self.counts["out_of_order"] += 1  # a stamp that does not move: no dt
                continue
            if due is not None and cap.t < due - GRID_SLACK * period:
                self.counts["skipped"] += 1
                continue
            # on the grid while frames keep up with it, else the grid restarts here
            due = (due if due is not None and cap.t - due < period else cap.t) + period
            picture = self.rectify(cap.image)
            if prev is None:
                prev = (cap, picture)
                continue
            rates = None
            if self.link is not None:
                rates = self.link.rates(prev[0].wall, cap.wall)
                if rates is None:
                    self.counts["no_rates"] += 1
                    out.skip()  # withheld: its number is used up, so every reader sees it
                    prev = (cap, picture)
                    if not said_no_rates:
                        _say("no fresh body rates: withholding frames until the gyro is back")
                        said_no_rates = True
                    continue
                if said_no_rates:
                    _say(f"body rates back ({self.counts['no_rates']} frames withheld)")
                    said_no_rates = False
            self.publish(cap, prev, picture, rates)
            prev = (cap, picture)
            if cfg.frames is not None and self.counts["published"] >= cfg.frames:
                break
            now = time.monotonic()
            if progress and now - last_line > (0.5 if tty else LOG_INTERVAL):
                last_line = now  # a terminal's line redrawn; a log's, a plain line now and then
                print(("\r" if tty else "") + f"flow-node: {self.summary()}",
                      end="" if tty else "\n", file=sys.stderr, flush=True)
        if progress and tty:
            print(file=sys.stderr)
        return EXIT_OK

    def publish(self, cap: Captured, prev: tuple[Captured, np.ndarray], picture: np.ndarray,
                rates: np.ndarray | None) -> None:
        """The flow from ``prev``'s picture to ``picture`` over their frame times, out."""
        assert self.out is not None
        dt = cap.t - prev[0].t
        flow = self.estimator.flow(prev[1], picture, dt, rates)
        observation(flow, self.f, self.camera.log_magnitude, self.obs.reshape(3, -1))
        if self.link is not None:
            position, velocity, euler = self.link.pose()
        else:
            position = velocity = euler = np.zeros(3)
        self.out.publish(cap.t, position, velocity, euler, self.obs, {
            "source": "flow-node", "input": self.source.description, "frame": cap.index,
            "dt": dt, "derotated": rates is not None,
            "rates": None if rates is None else rates.tolist(),
            "rates_from": None if self.link is None else self.link.kind,
            "dropped": cap.dropped, "skipped": self.counts["skipped"]})  # up to this frame
        latency = self.out.published_at - cap.wall
        self.latencies.append(latency)
        self.latency_max = max(self.latency_max, latency)
        if self.captured_at is not None:
            self.captured_at[self.out.seq] = cap.wall
        self.counts["published"] += 1
        if latency > dt:  # the next frame was due before this one went out
            self.counts["late"] += 1
        self.last_t = cap.t

    def _warm_up(self) -> None:
        """One flow of blank pictures now: the compiled kernels load and DIS allocates before
        the first real frame, whose latency would otherwise be ten times the others'."""
        w, h = self.camera.picture_size
        blank = np.zeros((h, w), np.uint8)
        observation(self.estimator.flow(blank, blank, 1.0, np.zeros(3)), self.f,
                    self.camera.log_magnitude, self.obs.reshape(3, -1))

    def _link_lost(self) -> int:
        assert self.link is not None
        _say(f"error: --mavlink {self.cfg.mavlink}: {self.link.closed}, so no body rates to "
             "derotate with; restart the node once the autopilot is back")
        return EXIT_CONNECT

    def _wait_for_subscriber(self, seconds: float) -> bool:
        assert self.out is not None
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and not self.stop.is_set():
            if self.out.matched():
                return True
            time.sleep(0.02)
        return self.out.matched()

    # ---- what it did ------------------------------------------------------------------------
    @property
    def dropped(self) -> int:
        """Frames lost before the node took them: overwritten by a newer one, or unreadable."""
        s = self.source
        return s.dropped + getattr(s, "failed", 0) - self._dropped_before

    @property
    def gaps(self) -> int:
        """Frames a live camera's driver seems to have skipped, by the read times against the
        rate it states (an estimate: a camera that slows down in dim light counts here too)."""
        return getattr(self.source, "missed", 0) - self._gaps_before

    def stats(self) -> dict[str, Any]:
        """What ``--stats`` writes: every count, the frame rate, the latencies (s: median and
        p99 of the last ``LATENCY_WINDOW`` frames, the maximum of all)."""
        lat = np.fromiter(self.latencies, float, len(self.latencies)) if self.latencies \
            else np.zeros(1)
        span = (self.last_t - self.first_t) if self.last_t is not None and \
            self.first_t is not None else 0.0
        return {**self.counts, "dropped": self.dropped, "camera_gaps": self.gaps,
                "input": self.source.description,
                "frame_time_s": span, "rate_hz": self.counts["published"] / span if span else 0,
                "latency_median_s": float(np.median(lat)),
                "latency_p99_s": float(np.percentile(lat, 99)),
                "latency_max_s": self.latency_max, "coverage": self.rectify.coverage,
                "derotated": self.link is not None,
                "camera_clock": getattr(self.source, "clock", None)}

    def summary(self) -> str:
        """The one line printed at the end (and as progress): nothing lost goes unsaid."""
        s = self.stats()
        return (f"{s['published']} frames over {s['frame_time_s']:.2f} s ({s['rate_hz']:.1f} "
                f"Hz), latency median {1e3 * s['latency_median_s']:.1f} ms "
                f"(p99 {1e3 * s['latency_p99_s']:.1f}); {s['dropped']} dropped, {s['late']} "
                f"late, {s['skipped']} skipped by --fps, {s['no_rates']} withheld without "
                "body rates" + (f", {s['camera_gaps']} missing in the camera's stream"
                                if s["camera_gaps"] else ""))

    def close(self) -> None:
        """Zenoh, the MAVLink thread and the camera, each once (a second call does nothing)."""
        if getattr(self, "_closed", False):
            return
        self._closed = True
        for part in (self.out, self.link, self.source):
            if part is not None:
                part.close()


def run(cfg: FlowNodeConfig) -> int:
    """The process: until the video ends, a limit, or SIGTERM/SIGINT; one summary line."""
    node = FlowNode(cfg)
    progress = not cfg.quiet

    def stop(*_: Any) -> None:
        node.stop.set()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    try:
        for w in node.warnings:
            _say(f"warning: {w}")
        if progress:
            w, h = node.camera.picture_size
            _say(f"{node.source.description} ({node.source.size[0]}x{node.source.size[1]}) -> "
                 f"{w}x{h} pinhole, {node.camera.fov_deg:g}° -> flow {node.camera.width}x"
                 f"{node.camera.height} on bee/{cfg.vehicle}/flow"
                 + (f", derotated by {cfg.mavlink}" if cfg.mavlink else ""))
        return node.run(progress)
    finally:  # what was published, however it ended (a camera unplugged included)
        node.close()
        print(f"flow-node: {node.summary()}", flush=True)
        if cfg.stats:
            write_json(cfg.stats, node.stats())
