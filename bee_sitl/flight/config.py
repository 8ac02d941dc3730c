"""The frame publishers' options: the world process (``bee-sitl sim``) and the camera node.

Our simulated autopilot flying the airframe (``sim``), ArduPilot's SITL flying it through the
JSON interface (``ardupilot``) and a real vehicle's telemetry placed in a virtual tunnel
(``pose_from``) all read ``SimConfig``, so each option has one default, and draw their flight
as the env draws the episode it stands for (``SimConfig.draw``); ``FlowNodeConfig`` is
``bee-sitl flow-node``'s (a real camera's flow on the same Zenoh keys), beside it so the two
publishers' shared options (``--vehicle``, ``--zenoh-listen``) stay alike.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from bee_sitl.camera import CameraConfig
from bee_sitl.camera.calibration import load_calibration
from bee_sitl.config import GUST_OPTION, STILL_AIR, WIND_OPTION, option, parse_numbers
from bee_sitl.flight.client import parse_mavlink_url
from bee_sitl.frames import (
    DEFAULT_ENDPOINT,
    DEFAULT_VEHICLE,
    VEHICLE_OPTION,
    ZENOH_CONFIG_OPTION,
    ZENOH_MODE_OPTION,
)
from bee_sitl.sensing import Range, Sensing, SensingEpisode, flag_parser
from bee_sitl.task import Task
from vehicle import DEFAULT_AIRFRAME, Wind
from vehicle.autopilot import DEFAULT_HOME, DEFAULT_URL

if TYPE_CHECKING:
    from tunnels import Tunnel

DEFAULT_JSON_PORT = 9002  # where ArduPilot's JSON backend sends (SIM_JSON's control port)
DEFAULT_HIL_PORT = 4560  # where PX4's simulator_mavlink connects (instance 0)


def parse_home(text: str) -> tuple[float, float, float]:
    """'-35.36,149.17,584' -> (lat, lon, alt); one clear line on anything else."""
    lat, lon, alt = parse_numbers(text, 3, "--home", "LAT,LON,ALT in degrees and metres")
    if not (abs(lat) <= 90 and abs(lon) <= 180):
        raise ValueError(f"--home {text!r}: latitude must be within 90 deg, longitude 180 deg")
    return lat, lon, alt


def parse_sysid(text: str) -> int:
    """A MAVLink system id, 1-255 (0 is broadcast), or one clear line."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not 1 <= value <= 255:
        raise ValueError(f"--sysid {text!r}: a MAVLink system id is a whole number 1-255")
    return value


# the sensing flags: Sensing's own parsers and limits (bee_sitl/sensing.py), LO:HI drawn per
# flight where the option has ranges (all but --latency-jitter: each setpoint draws its own)
parse_latency = flag_parser("latency_ms", "--latency", ranges=True)
parse_jitter = flag_parser("jitter_ms", "--latency-jitter")
parse_age = flag_parser("observation_age_ms", "--observation-age", ranges=True)
parse_drop = flag_parser("drop", "--drop", ranges=True)
parse_flow_noise = flag_parser("flow_noise", "--flow-noise", ranges=True)


# SimConfig's sensing fields (bee_sitl.sensing), which the launcher passes on as they are
SENSING_FIELDS = ("latency", "latency_jitter", "observation_age", "drop", "flow_noise")


@dataclass
class SimConfig:
    """``bee-sitl sim``: the world process; every default here is the command's default."""

    def wind_model(self) -> Wind | None:
        """The JSBSim wind this world flies in (None: still air)."""
        return Wind.from_options(self.wind, self.gust)

    def sensing(self) -> Sensing:
        """What lies between a picture and the vehicle acting on it: the env's ``sensing``."""
        return Sensing(latency_ms=self.latency, jitter_ms=self.latency_jitter,
                       observation_age_ms=self.observation_age, drop=self.drop,
                       flow_noise=self.flow_noise)

    def draw(self, tunnel: Tunnel, tick_hz: float, period_ticks: int,
             spawn_at: Sequence[float] | None = None) -> tuple[np.ndarray, SensingEpisode | None]:
        """The flight's spawn point and sensing draw, as ``BeeTunnelEnv.reset(seed=--seed,
        options={"tunnel": ..., "spawn": --spawn})`` draws its episode (with ``spawn_at``:
        ``options={"position": ...}``, no spawn drawn), so the flight and that episode agree.

        One stream from ``--seed``: the spawn, then the env's wind and (image flow) camera
        generators, then the sensing's. Without sensing nothing past the spawn is drawn, as
        the env draws nothing for it (None). ``tick_hz``, ``period_ticks``: the clock the
        sensing counts in (physics ticks, a control period of them)."""
        rng = np.random.default_rng(self.seed)
        spawn = (np.asarray(spawn_at, dtype=np.float64) if spawn_at is not None
                 else tunnel.sample_spawn(rng, self.spawn))
        sensing = self.sensing()
        if not sensing.active:
            return spawn, None
        rng.integers(2**63)  # the env's wind generator (still air or fixed: no other draw)
        if self.camera.source == "image":
            rng.integers(2**63)  # the env's camera noise generator
        stream = np.random.default_rng(int(rng.integers(2**63)))
        return spawn, sensing.episode(stream, tick_hz, period_ticks)

    def refuse_latency(self, backend: str) -> None:
        """``--latency``/``--latency-jitter`` are our autopilot's to apply: with another's (or
        a real vehicle's), fly's setpoints reach it directly. One clear line."""
        if self.latency != 0.0 or self.latency_jitter != 0.0:
            raise ValueError(f"--latency/--latency-jitter with {backend}: fly's setpoints go "
                             "to that autopilot directly; only --physics-for bee-sitl (our "
                             "autopilot) delays them (--observation-age, --drop and "
                             "--flow-noise apply here)")

    tunnel: str = field(default="basic", metadata=option("tunnel name, index or path"))
    mavlink: tuple[str, ...] = field(default=(DEFAULT_URL,), metadata=option(
        "where the autopilot listens (pymavlink connection string; repeatable: the n-th is "
        "MAVLink channel n, rated by SRn_*, e.g. a second one for a ground station)",
        repeat=True))
    lockstep: bool = field(default=False, metadata=option(
        "advance only when the setpoint answering the last frame arrived"))
    speedup: float = field(default=1.0, metadata=option("real time x N", positive=True))
    vehicle: str = field(default=DEFAULT_VEHICLE, metadata=option(**VEHICLE_OPTION))
    listen: tuple[str, ...] = field(default=(DEFAULT_ENDPOINT,), metadata=option(
        "Zenoh endpoint to listen on (repeatable)", flag="--zenoh-listen", repeat=True))
    connect: tuple[str, ...] = field(default=(), metadata=option(
        "Zenoh endpoint to connect to, a bee-sitl router's (repeatable; docs/router.md)",
        flag="--zenoh-connect", repeat=True))
    zenoh_mode: str | None = field(default=None, metadata=option(**ZENOH_MODE_OPTION))
    zenoh_config: str | None = field(default=None, metadata=option(**ZENOH_CONFIG_OPTION))
    sysid: int = field(default=1, metadata=option(
        "the autopilot's MAVLink system id (SYSID_THISMAV), 1-255: one per vehicle where "
        "several share a ground station", parse=parse_sysid))
    start: str = field(default="ground", metadata=option(
        "on the floor disarmed, or hovering at the spawn in GUIDED", choices=("ground", "air")))
    spawn: str = field(default="test", metadata=option("spawn regions",
                                                       choices=("test", "train")))
    seed: int = field(default=0, metadata=option("draws the spawn point"))
    camera: CameraConfig = field(default_factory=CameraConfig)  # CLI: --size, --log-magnitude
    airframe: str = field(default=DEFAULT_AIRFRAME, metadata=option(
        "the airframe's parameter set: a name (quad450, quad450-unshaped) or a .parm path"))
    wind: tuple[float, float] = field(default=STILL_AIR, metadata=option(**WIND_OPTION))
    gust: float = field(default=0.0, metadata=option(**GUST_OPTION))
    duration: float = field(default=math.inf, metadata=option(
        "simulated seconds, then exit (default: until stopped)", positive=True))
    signing_key: str | None = field(default=None, metadata=option(
        "MAVLink 2 signing passphrase; unsigned packets are then refused"))
    stats: str | None = field(default=None, metadata=option(
        "write timing measurements (JSON) here on exit"))
    quiet: bool = field(default=False, metadata=option("no progress line"))
    home: tuple[float, float, float] = field(default=DEFAULT_HOME, metadata=option(
        "LAT,LON,ALT (deg, deg, m AMSL) of the tunnel's origin on the floor: what our autopilot's "
        "GPS reports, and PX4's HIL GPS; give ArduPilot SITL the same with --home",
        parse=parse_home,
        metavar="LAT,LON,ALT"))
    physics_for: str = field(default="bee-sitl", metadata=option(
        "whose autopilot flies the airframe: bee-sitl (our simulated ArduCopter, on --mavlink), "
        "ardupilot (ArduPilot SITL through its JSON interface) or px4 (PX4 SITL through its "
        "HIL simulator interface); with the last two our controller is off",
        choices=("bee-sitl", "ardupilot", "px4")))
    json_port: int = field(default=DEFAULT_JSON_PORT, metadata=option(
        "with --physics-for ardupilot: the UDP port ArduPilot's JSON model sends to",
        minimum=1))
    hil_port: int = field(default=DEFAULT_HIL_PORT, metadata=option(
        "with --physics-for px4: the TCP port (127.0.0.1) PX4's simulator_mavlink connects "
        "to, 4560 + its instance number", minimum=1))
    pose_from: str | None = field(default=None, metadata=option(
        "no physics: take the pose of the vehicle this autopilot reports (a MAVLink URL) "
        "and fly it through the tunnel virtually"))
    spawn_at: str | None = field(default=None, metadata=option(
        "with --pose-from: X,Y (m) in the tunnel where the vehicle's start goes (default: the "
        "--spawn region drawn with --seed)", metavar="X,Y"))
    # what lies between a picture and the vehicle acting on it (bee_sitl.sensing): the env's
    # sensing option, drawn per flight from --seed as the env draws it per episode (draw)
    latency: Range = field(default=0.0, metadata=option(
        "setpoints take effect this many ms after the frame they answer (LO:HI: drawn per "
        "flight); --physics-for bee-sitl only", parse=parse_latency, metavar="MS"))
    latency_jitter: float = field(default=0.0, metadata=option(
        "each setpoint's latency varies by up to this many ms either way", parse=parse_jitter,
        metavar="MS"))
    observation_age: Range = field(default=0.0, metadata=option(
        "the frame published was rendered this many ms before (LO:HI: drawn per flight)",
        parse=parse_age, metavar="MS"))
    drop: Range = field(default=0.0, metadata=option(
        "probability that a frame is lost: the last one goes out again (LO:HI: drawn per "
        "flight)", parse=parse_drop, metavar="P"))
    flow_noise: Range = field(default=0.0, metadata=option(
        "scale of the flow estimator's fitted error on the frames (1: as measured; LO:HI: "
        "drawn per flight)", parse=parse_flow_noise, metavar="SCALE"))


def check_calibration(path: str) -> str:
    """``--calibration``'s parser: the path, once the file has loaded (fail before work)."""
    load_calibration(path)
    return path


@dataclass
class FlowNodeConfig:
    """``bee-sitl flow-node``: a real camera's flow frames; every default is the command's."""

    device: int | None = field(default=None, metadata=option(
        "a live camera, by its cv2.VideoCapture index (needs --calibration)", flag="--camera",
        parse=int, minimum=0, metavar="INDEX"))
    video: str | None = field(default=None, metadata=option(
        "a video file or an image sequence (frames/%%04d.png) instead of a camera",
        metavar="FILE"))
    video_fps: float | None = field(default=None, metadata=option(
        "with --video: its frame rate (default: the file's; an image sequence states none)",
        parse=float, positive=True))
    calibration: str | None = field(default=None, metadata=option(
        "OpenCV calibration (YAML/JSON: camera_matrix, distortion_coefficients, image_width, "
        "image_height); without it --video frames are taken as the policy's pinhole, resized",
        parse=check_calibration, metavar="FILE"))
    mavlink: str | None = field(default=None, metadata=option(
        "the autopilot, for body rates (ATTITUDE) to derotate the flow and the frames' pose "
        "(pymavlink connection string; default: none, no derotation)",
        parse=parse_mavlink_url))
    vehicle: str = field(default=DEFAULT_VEHICLE, metadata=option(**VEHICLE_OPTION))
    listen: tuple[str, ...] = field(default=(DEFAULT_ENDPOINT,), metadata=option(
        "Zenoh endpoint to listen on (repeatable)", flag="--zenoh-listen", repeat=True))
    connect: tuple[str, ...] = field(default=(), metadata=option(
        "Zenoh endpoint to connect to, a bee-sitl router's (repeatable; docs/router.md)",
        flag="--zenoh-connect", repeat=True))
    zenoh_mode: str | None = field(default=None, metadata=option(**ZENOH_MODE_OPTION))
    zenoh_config: str | None = field(default=None, metadata=option(**ZENOH_CONFIG_OPTION))
    camera: CameraConfig = field(default_factory=lambda: CameraConfig(source="image"))
    fps: float = field(default=1.0 / Task().dt, metadata=option(
        "at most this many frames a second of frame time (fly answers each frame with one "
        "control period's action)", positive=True))
    duration: float = field(default=math.inf, metadata=option(
        "seconds of frame time, then exit (default: to the end of the video, or until "
        "stopped)", positive=True))
    frames: int | None = field(default=None, metadata=option(
        "publish this many frames, then exit", parse=int, minimum=1))
    realtime: bool = field(default=False, metadata=option(
        "with --video: hand out its frames at its own rate, as a camera would (default: as "
        "fast as they are estimated; --mavlink needs it)"))
    wait: float = field(default=0.0, metadata=option(
        "wait up to this many seconds for a subscriber before the first frame (a replay "
        "nobody hears is lost)", minimum=0.0))
    link_timeout: float = field(default=30.0, metadata=option(
        "with --mavlink: seconds to wait for the first body rates before giving up",
        positive=True))
    stats: str | None = field(default=None, metadata=option(
        "write frame counts and latencies (JSON) here on exit", metavar="FILE"))
    quiet: bool = field(default=False, metadata=option("no progress line"))
