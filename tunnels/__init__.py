"""The tunnel world: the paper's tunnels as TOML files, loader, specs, generator, ray casting,
collisions.

Imports numpy (and numba for the compiled kernels, scipy for the loader's k-d tree and passage
check and the generator's flood fill); never imports ``vehicle`` or ``bee_sitl``. Tunnel files
may be hostile: limits (``MAX_*``) and the vehicle size the loader assumes (``VEHICLE_RADIUS``)
are exported.
"""

from .checks import VEHICLE_RADIUS
from .collision import clearance_map, collides, nearest
from .fields import MAX_BAFFLE_VERTICES, MAX_BAFFLES, MAX_COLUMNS, MAX_FILE_BYTES, MAX_WALL_POINTS
from .generator import dumps, generate, passable, save
from .loader import TUNNEL_DIR, available, from_dict, load, resolve
from .model import (
    FLOOR,
    SKY,
    Column,
    Primitives,
    SpawnRegion,
    Texture,
    Tunnel,
    TunnelError,
    hit_name,
)
from .pools import BENCHMARK_DIR, benchmark
from .raycast import cast
from .spec import parse_spec

__all__ = [
    "BENCHMARK_DIR",
    "FLOOR",
    "MAX_BAFFLES",
    "MAX_BAFFLE_VERTICES",
    "MAX_COLUMNS",
    "MAX_FILE_BYTES",
    "MAX_WALL_POINTS",
    "SKY",
    "TUNNEL_DIR",
    "VEHICLE_RADIUS",
    "Column",
    "Primitives",
    "SpawnRegion",
    "Texture",
    "Tunnel",
    "TunnelError",
    "available",
    "benchmark",
    "cast",
    "clearance_map",
    "collides",
    "dumps",
    "from_dict",
    "generate",
    "hit_name",
    "load",
    "nearest",
    "parse_spec",
    "passable",
    "resolve",
    "save",
]
