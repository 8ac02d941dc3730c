"""Hand-written flow laws, the bee's own: centring + speed regulation (``centring``), and that
plus avoidance by flow edges and looming (``avoidance``).

A law is an nn.Module mapping (observation, target velocity) to the task's action, like a
checkpoint's deterministic policy, so every command that flies or evaluates a policy takes
either (``bee_sitl.learning.actors``). Its parameters live in ``params/<law>.toml``; a law
spec is ``bee-law`` (the avoidance law), ``bee-law:centring``, ``bee-law:avoidance,k_edge=2``
or the path of a .toml file written like those.
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Any

import tunnels
from bee_sitl.camera import CameraConfig
from bee_sitl.laws.avoidance import AvoidanceLaw, AvoidanceParams
from bee_sitl.laws.centring import CentringLaw, CentringParams
from bee_sitl.task import PAPER_TASK, TRAINING_TUNNELS, Task
from vehicle import DEFAULT_AIRFRAME

PARAMS_DIR = Path(__file__).parent / "params"
PREFIX = "bee-law"
DEFAULT_LAW = "avoidance"
LAWS: dict[str, tuple[type[CentringLaw], type[CentringParams]]] = {
    "centring": (CentringLaw, CentringParams),
    "avoidance": (AvoidanceLaw, AvoidanceParams),
}

__all__ = ["LAWS", "AvoidanceLaw", "CentringLaw", "is_law_spec", "law_file", "law_meta",
           "load_law", "parse_law"]


def is_law_spec(spec: str | Path) -> bool:
    """True for ``bee-law[:...]`` and for .toml files (a checkpoint is a .zip)."""
    s = str(spec)
    return s == PREFIX or s.startswith(PREFIX + ":") or s.endswith(".toml")


def law_file(name: str) -> Path:
    return PARAMS_DIR / f"{name}.toml"


def parse_law(spec: str | Path) -> tuple[str, dict[str, float]]:
    """(law name, parameters) of a spec; ValueError with what to do on a bad one."""
    s = str(spec)
    overrides: dict[str, float] = {}
    if s.endswith(".toml"):
        path = Path(s)
    else:
        rest = s[len(PREFIX) + 1:] if s.startswith(PREFIX + ":") else ""
        parts = [p for p in rest.split(",") if p]
        name = DEFAULT_LAW
        if parts and "=" not in parts[0]:
            name = parts.pop(0)
        if name not in LAWS:
            raise ValueError(f"{s}: no law {name!r}; choose one of {', '.join(LAWS)}")
        for p in parts:
            k, sep, v = p.partition("=")
            try:
                if not sep:
                    raise ValueError
                overrides[k.strip()] = float(v)
            except ValueError:
                raise ValueError(f"{s}: {p!r} is not NAME=NUMBER") from None
        path = law_file(name)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{s}: no such law file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not a law file ({exc})") from None
    name = data.get("law")
    if name not in LAWS:
        raise ValueError(f"{path}: 'law' must be one of {', '.join(LAWS)}, not {name!r}")
    params = {**data.get("params", {}), **overrides}
    fields = {f.name for f in dataclasses.fields(LAWS[name][1])}
    unknown, missing = set(params) - fields, fields - set(params)
    if unknown or missing:
        raise ValueError(f"{s}: law {name} takes {', '.join(sorted(fields))}"
                         + (f"; unknown {', '.join(sorted(unknown))}" if unknown else "")
                         + (f"; missing {', '.join(sorted(missing))}" if missing else ""))
    bad = [k for k, v in params.items() if not isinstance(v, (int, float)) or v != v]
    if bad:
        raise ValueError(f"{s}: {', '.join(sorted(bad))} must be numbers")
    return name, {k: float(v) for k, v in params.items()}


def load_law(spec: str | Path, camera: CameraConfig | dict[str, Any] | None = None,
             task: Task = PAPER_TASK) -> CentringLaw:
    """The law a spec names, in eval mode, for this camera (default: the paper's)."""
    name, params = parse_law(spec)
    cls, pcls = LAWS[name]
    cam = None if camera is None else CameraConfig.coerce(camera)
    return cls(pcls(**params), cam, task).eval()


def law_meta(spec: str | Path) -> dict[str, Any]:
    """A checkpoint-like metadata dict for a law: the env options it is flown with (the
    paper's camera, one frame, the paper's task, the default airframe) and its parameters."""
    name, params = parse_law(spec)
    return {"env": {"camera": dataclasses.asdict(CameraConfig()), "frame_stack": 1,
                    "task": PAPER_TASK.to_dict(), "airframe": DEFAULT_AIRFRAME,
                    "tunnels": list(tunnels.parse_spec(TRAINING_TUNNELS)), "spawn": "train"},
            "law": name, "params": params, "path": str(spec)}
