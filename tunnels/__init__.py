"""The tunnel world: the paper's tunnels as TOML files, loader, specs, generator, ray casting,
collisions.

Imports numpy (and numba for the compiled kernels, scipy for the generator's flood fill); never
imports ``vehicle`` or ``bee_sitl``.
"""

from .collision import clearance_map, collides, nearest
from .generator import dumps, generate, passable, save
from .loader import TUNNEL_DIR, available, from_dict, load, resolve
from .model import FLOOR, SKY, Column, Primitives, SpawnRegion, Tunnel, TunnelError, hit_name
from .raycast import cast
from .spec import parse_spec

__all__ = [
    "FLOOR", "SKY", "TUNNEL_DIR", "Column", "Primitives", "SpawnRegion", "Tunnel", "TunnelError",
    "available", "cast", "clearance_map", "collides", "dumps", "from_dict", "generate",
    "hit_name", "load", "nearest", "parse_spec", "passable", "resolve", "save",
]
