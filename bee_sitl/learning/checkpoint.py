"""Checkpoints: an SB3 ``.zip`` plus a ``.json`` of what it was trained on.

Later tools (eval, fly, analyse) read the metadata before loading, so a policy is never run on
observations of another shape or meaning without a clear error.
"""

from __future__ import annotations

import json
import math
import subprocess
from importlib import resources
from pathlib import Path
from typing import Any

from bee_sitl import __version__
from bee_sitl.camera import MAX_SIDE

SHIPPED = "agents"  # package folder of the shipped agents: the paper recipe's, and
AGENT_SETS = {"paper": SHIPPED, "robust": f"{SHIPPED}/robust",  # the robust recipe's inside it
              "image": f"{SHIPPED}/image",  # and the image recipe's (image flow)
              "field": f"{SHIPPED}/field"}  # and the field recipe's (latency, noisy flow)


def meta_path(ckpt: str | Path) -> Path:
    return Path(ckpt).with_suffix(".json")


def git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                             timeout=5, cwd=Path(__file__).resolve().parent)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def write_meta(ckpt: str | Path, **fields: Any) -> Path:
    meta = {"package": "bee-sitl", "version": __version__, "git_commit": git_commit(), **fields}
    p = meta_path(ckpt)
    p.write_text(json.dumps(meta, indent=2, sort_keys=True))
    return p


def read_meta(ckpt: str | Path) -> dict[str, Any]:
    """Metadata of a checkpoint (or of a law spec, ``bee_sitl.laws``: the options it is flown
    with); one clear line if the checkpoint or its metadata is missing."""
    from bee_sitl.laws import is_law_spec, law_meta

    if is_law_spec(ckpt):
        return law_meta(ckpt)
    ckpt = Path(ckpt)
    if not ckpt.is_file():
        raise ValueError(f"{ckpt}: no such checkpoint; give the path to a .zip written by "
                         "`bee-sitl train`")
    p = meta_path(ckpt)
    if not p.is_file():
        raise ValueError(f"{ckpt}: no metadata file {p.name} beside it; checkpoints must come "
                         "from `bee-sitl train` (which writes both)")
    try:
        meta = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise ValueError(f"{p}: unreadable metadata ({exc}); re-save the checkpoint") from None
    if not isinstance(meta, dict) or meta.get("package") != "bee-sitl" \
            or not isinstance(meta.get("env"), dict):
        raise ValueError(f"{p}: not bee-sitl checkpoint metadata (no 'env' options)")
    _check_env(meta["env"], p)
    return meta


def _check_env(env: dict[str, Any], where: Path) -> None:
    """The metadata fields later tools build the observation from, with their types: a
    hand-edited or foreign file is refused here, in one line, not deep inside torch."""
    def bad(field: str, want: str) -> ValueError:
        return ValueError(f"{where}: env.{field} must be {want}; re-save the checkpoint with "
                          "`bee-sitl train`")

    cam = env.get("camera")
    if not isinstance(cam, dict):
        raise bad("camera", "an object of camera options")
    for name in ("width", "height"):
        v = cam.get(name)
        if type(v) is not int or not 2 <= v <= MAX_SIDE:
            raise bad(f"camera.{name}", f"an integer in [2, {MAX_SIDE}]")
    fs = env.get("frame_stack")
    if type(fs) is not int or not 1 <= fs <= 64:
        raise bad("frame_stack", "an integer in [1, 64]")
    task = env.get("task")
    if not isinstance(task, dict):
        raise bad("task", "an object of task options")
    for name, v in task.items():  # NaN may stand in the eval stats, never in what is flown
        if isinstance(v, float) and not math.isfinite(v):
            raise bad(f"task.{name}", "a finite number")
    if "airframe" in env and not isinstance(env["airframe"], str):
        raise bad("airframe", "a parameter-set name")


def shipped_agents(which: str = "paper") -> list[Path]:
    """The pretrained agents of one set inside the package (``AGENT_SETS``), sorted."""
    if which not in AGENT_SETS:
        raise ValueError(f"agent set {which!r}: choose one of {', '.join(AGENT_SETS)}")
    folder = resources.files("bee_sitl") / AGENT_SETS[which]
    return sorted(Path(str(p)) for p in folder.iterdir() if str(p).endswith(".zip")) \
        if folder.is_dir() else []


# Checkpoints from before the airframe's GUIDED shaping carry no "airframe": they were trained
# on the parameter set kept as quad450-unshaped (docs/airframe.md).
LEGACY_AIRFRAME = "quad450-unshaped"


def env_kwargs(meta: dict[str, Any]) -> dict[str, Any]:
    """BeeTunnelEnv options that fix what the checkpoint saw and flew: camera, frame stack,
    task and airframe (the parameter set, by name)."""
    env = meta["env"]
    return {"camera": env["camera"], "frame_stack": env["frame_stack"], "task": env["task"],
            "airframe": env.get("airframe", LEGACY_AIRFRAME)}


def default_policy() -> Path:
    """The shipped agent a command flies when no --policy is given (agent 0)."""
    agents = shipped_agents()
    if not agents:
        raise ValueError("no shipped agents in this install; give --policy ckpt.zip")
    return agents[0]


def load_model(ckpt: str | Path, device: str = "cpu", **kwargs: Any) -> Any:
    """``PPO.load`` with the network's classes taken from this package, not from the zip.

    SB3 pickles ``policy_kwargs`` by reference to the module that defined the features
    extractor when the checkpoint was saved; supplying them here keeps every checkpoint
    loadable when that module moves (the shipped agents were saved as ``bee_sitl.policy``).
    """
    from stable_baselines3 import PPO

    from bee_sitl.learning.policy import policy_kwargs

    try:
        return PPO.load(str(ckpt), device=device,
                        custom_objects={"policy_kwargs": policy_kwargs()}, **kwargs)
    except (OSError, MemoryError, KeyboardInterrupt):
        raise
    except Exception as exc:  # SB3 asserts, KeyErrors, BadZipFile, torch's unpickling ...
        raise ValueError(f"{ckpt}: not a loadable PPO checkpoint ({type(exc).__name__}: "
                         f"{str(exc).splitlines()[0] if str(exc) else 'no detail'}); give a "
                         ".zip written by `bee-sitl train`") from None


def save_for_shipping(model: Any, path: str | Path) -> Path:
    """Save ``model`` with a fresh, empty optimizer: the network flies and explains the same,
    and the file is 40 % of the training checkpoint (Adam keeps two moments per weight).

    Resuming training from it restarts Adam's moments, as a new run would."""
    p = model.policy
    p.optimizer = p.optimizer_class(p.parameters(), lr=model.lr_schedule(1.0),
                                    **p.optimizer_kwargs)
    # nor the envs' last observations (eight frames with the robust recipe's eight envs)
    model.save(str(path), exclude=["_last_obs", "_last_original_obs", "_last_episode_starts"])
    return Path(path)


def load_policy(ckpt: str | Path, device: str = "cpu") -> tuple[Any, dict[str, Any]]:
    """SB3 PPO model and its metadata, after checking the metadata exists."""
    from bee_sitl.task import OBS_CHANNELS

    meta = read_meta(ckpt)
    meta["path"] = str(ckpt)
    model = load_model(ckpt, device)
    cam, stack = meta["env"]["camera"], meta["env"]["frame_stack"]
    said = (OBS_CHANNELS * stack, cam["height"], cam["width"])
    takes = tuple(model.observation_space.shape)
    if takes != said:
        raise ValueError(f"{meta_path(ckpt)}: says the network sees {'x'.join(map(str, said))} "
                         f"(stack x channels, height, width), the network in {Path(ckpt).name} "
                         f"takes {'x'.join(map(str, takes))}; the metadata belongs to another "
                         "checkpoint")
    return model, meta
