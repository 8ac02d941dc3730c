"""The world process's options (``bee-sitl sim``), shared by its three world loops.

Our simulated autopilot flying the airframe (``sim``), ArduPilot's SITL flying it through the
JSON interface (``ardupilot``) and a real vehicle's telemetry placed in a virtual tunnel
(``pose_from``) all read this one dataclass, so each option has one default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from bee_sitl.camera import CameraConfig
from bee_sitl.config import GUST_OPTION, STILL_AIR, WIND_OPTION, option, parse_numbers
from bee_sitl.frames import DEFAULT_ENDPOINT, ZENOH_CONFIG_OPTION, parse_vehicle
from vehicle import DEFAULT_AIRFRAME, Wind
from vehicle.autopilot import DEFAULT_HOME, DEFAULT_URL

DEFAULT_JSON_PORT = 9002  # where ArduPilot's JSON backend sends (SIM_JSON's control port)


def parse_home(text: str) -> tuple[float, float, float]:
    """'-35.36,149.17,584' -> (lat, lon, alt); one clear line on anything else."""
    lat, lon, alt = parse_numbers(text, 3, "--home", "LAT,LON,ALT in degrees and metres")
    if not (abs(lat) <= 90 and abs(lon) <= 180):
        raise ValueError(f"--home {text!r}: latitude must be within 90 deg, longitude 180 deg")
    return lat, lon, alt


@dataclass
class SimConfig:
    """``bee-sitl sim``: the world process; every default here is the command's default."""

    def wind_model(self) -> Wind | None:
        """The JSBSim wind this world flies in (None: still air)."""
        return Wind.from_options(self.wind, self.gust)

    tunnel: str = field(default="basic", metadata=option("tunnel name, index or path"))
    mavlink: tuple[str, ...] = field(default=(DEFAULT_URL,), metadata=option(
        "where the autopilot listens (pymavlink connection string; repeatable: the n-th is "
        "MAVLink channel n, rated by SRn_*, e.g. a second one for a ground station)",
        repeat=True))
    lockstep: bool = field(default=False, metadata=option(
        "advance only when the setpoint answering the last frame arrived"))
    speedup: float = field(default=1.0, metadata=option("real time x N", positive=True))
    vehicle: str = field(default="1", metadata=option(
        "Zenoh keys bee/<vehicle>/...", parse=parse_vehicle))
    listen: tuple[str, ...] = field(default=(DEFAULT_ENDPOINT,), metadata=option(
        "Zenoh endpoint to listen on (repeatable)", flag="--zenoh-listen", repeat=True))
    zenoh_config: str | None = field(default=None, metadata=option(**ZENOH_CONFIG_OPTION))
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
        "GPS reports; give ArduPilot SITL the same with --home", parse=parse_home,
        metavar="LAT,LON,ALT"))
    physics_for: str = field(default="bee-sitl", metadata=option(
        "whose autopilot flies the airframe: bee-sitl (our simulated ArduCopter, on --mavlink) "
        "or ardupilot (ArduPilot SITL through its JSON interface; our controller off)",
        choices=("bee-sitl", "ardupilot")))
    json_port: int = field(default=DEFAULT_JSON_PORT, metadata=option(
        "with --physics-for ardupilot: the UDP port ArduPilot's JSON model sends to",
        minimum=1))
    pose_from: str | None = field(default=None, metadata=option(
        "no physics: take the pose of the vehicle this autopilot reports (a MAVLink URL) "
        "and fly it through the tunnel virtually"))
    spawn_at: str | None = field(default=None, metadata=option(
        "with --pose-from: X,Y (m) in the tunnel where the vehicle's start goes (default: the "
        "--spawn region drawn with --seed)", metavar="X,Y"))
