"""``bee-sitl sweep SWEEP.toml``: many training runs from one file, each a run folder of its
own, trained by the same ``train_agent`` locally or as Ray tasks; then a summary.

The file (``sweeps/example.toml``) has ``[base]``, options every point shares, and the points:
``[grid]``, option -> list of values (their cartesian product), and/or ``[[runs]]``, a list of
tables of options (each may have a ``name``). An option is any of ``bee-sitl train``'s
(``TrainConfig``: recipe, seed, tunnels, agents, epochs, steps_per_epoch, eval_episodes,
frame_stack, airframe, ...), ``camera`` as a table of ``CameraConfig`` fields (width, height,
source, log_magnitude, ...) and ``ppo`` as a table of PPO settings. Each point is the run
folder ``OUT/<name>``, its name made of the values that point sets (``seed=1_tunnels=1-6``).

Plain Ray tasks rather than Ray Tune: a Tune trial writes into Tune's own trial folders and
restores through its own checkpoints, where a point here is already a ``bee-sitl train`` run
folder that resumes itself; what Tune would add (search algorithms, schedulers) a grid does
not use. The same command run again resumes: finished points are skipped, an agent cut short
goes on from its last.zip, and a point whose folder holds other options is refused.
"""

from __future__ import annotations

import itertools
import os
import re
import sys
import tomllib
import types
import typing
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import tunnels
from bee_sitl.camera import CameraConfig
from bee_sitl.config import RAY_OPTION, option
from bee_sitl.learning.jobs import backend, run_calls
from bee_sitl.learning.sweep_report import summary_rows, table, text, write_summary
from bee_sitl.learning.train import TrainConfig, agent_job, done_epochs, prepare

__all__ = ["Point", "SweepConfig", "load_sweep", "run", "run_sweep"]

NOT_SWEPT = ("out", "jobs", "ray", "storage")  # the sweep's own options, not a point's
TABLES = ("base", "grid", "runs")
MAX_NAME = 120  # characters of a point's folder name


@dataclass
class SweepConfig:
    """``bee-sitl sweep``: train every point of a sweep file, then summarise them."""

    sweep: str = field(default="", metadata=option(
        "the sweep: a TOML of [base], [grid] and/or [[runs]] of train options "
        "(sweeps/example.toml)", flag="sweep"))
    out: str | None = field(default=None, metadata=option(
        "folder of the points' run folders, summary.csv and summary.png (default: "
        "runs/sweep/<the file's name>)"))
    jobs: int | None = field(default=None, metadata=option(
        "agents trained at once (default: one per core; with --ray: the cores of a local "
        "instance it starts)", parse=int, minimum=1))
    ray: str | None = field(default=None, metadata=option(**RAY_OPTION))
    storage: str | None = field(default=None, metadata=option(
        "folder --out is in; with --ray on a cluster, one every node mounts at this same path"))

    @property
    def folder(self) -> Path:
        return Path(self.storage or "") / (self.out or f"runs/sweep/{Path(self.sweep).stem}")


@dataclass(frozen=True)
class Point:
    name: str
    swept: dict[str, Any]  # the options this point sets itself (its grid values or run)
    config: TrainConfig  # with out unset: the sweep places it


def _options() -> dict[str, Any]:
    """What a sweep may set: TrainConfig's fields but the sweep's own, and their types."""
    hints = typing.get_type_hints(TrainConfig)
    return {f.name: hints[f.name] for f in fields(TrainConfig) if f.name not in NOT_SWEPT}


def _accepts(kind: Any, value: Any) -> bool:
    """Whether a TOML value fits a field's type (``int | None``, ``str``, ``CameraConfig``...)."""
    kinds = typing.get_args(kind) if isinstance(kind, types.UnionType) else (kind,)
    for k in kinds:
        k = typing.get_origin(k) or k
        if k is bool and isinstance(value, bool):
            return True
        if k is int and isinstance(value, int) and not isinstance(value, bool):
            return True
        if k is float and isinstance(value, int | float) and not isinstance(value, bool):
            return True
        if k in (str, dict) and isinstance(value, k):
            return True
        if k is CameraConfig and isinstance(value, dict):
            return True
    return False


def _check(where: str, key: str, value: Any, kinds: dict[str, Any]) -> None:
    if key not in kinds:
        raise ValueError(f"{where} {key}: not an option of `bee-sitl train` a sweep sets "
                         f"(one of: {', '.join(kinds)})")
    if not _accepts(kinds[key], value):
        raise ValueError(f"{where} {key} = {value!r}: expected {kinds[key]}")
    meta = next(f for f in fields(TrainConfig) if f.name == key).metadata.get("cli") or {}
    if meta.get("choices") and value not in meta["choices"]:
        raise ValueError(f"{where} {key} = {value!r}: choose one of {', '.join(meta['choices'])}")
    if meta.get("minimum") is not None and value < meta["minimum"]:
        raise ValueError(f"{where} {key} = {value!r}: must be >= {meta['minimum']:g}")


def point_name(swept: dict[str, Any]) -> str:
    """A folder name from the values a point sets: ``seed=1_tunnels=basic-three``."""
    parts = [f"{k}={text(v)}" for k, v in swept.items()]
    return re.sub(r"[^A-Za-z0-9=._-]+", "-", "_".join(parts))[:MAX_NAME] or "base"


def build_config(values: dict[str, Any]) -> TrainConfig:
    """The TrainConfig of a point's options (checked as `bee-sitl train` checks them)."""
    values = dict(values)
    if "camera" in values:
        known = [f.name for f in fields(CameraConfig)]
        wrong = [k for k in values["camera"] if k not in known]
        if wrong:
            raise ValueError(f"camera {wrong[0]}: not a camera field (one of: "
                             f"{', '.join(known)})")
        values["camera"] = CameraConfig(**values["camera"])
    cfg = TrainConfig(**values)
    cfg.plan()  # steps a multiple of the envs, ...
    tunnels.parse_spec(cfg.tunnels)
    return cfg


def load_sweep(path: str | Path) -> list[Point]:
    """The points of a sweep file; ValueError naming the file and the key on anything wrong."""
    path = Path(path)
    try:
        spec = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot read the sweep ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None
    kinds = _options()
    for key in spec:
        if key not in TABLES:
            raise ValueError(f"{path}: {key}: not a table of a sweep (one of: "
                             f"[base], [grid], [[runs]])")
    base, grid, runs = spec.get("base", {}), spec.get("grid", {}), spec.get("runs", [])
    if not isinstance(base, dict) or not isinstance(grid, dict):
        raise ValueError(f"{path}: base and grid must be tables ([base], [grid])")
    if not isinstance(runs, list) or not all(isinstance(r, dict) for r in runs):
        raise ValueError(f"{path}: runs must be a list of tables ([[runs]])")
    for k, v in base.items():
        _check(f"{path}: [base]", k, v, kinds)
    for k, vs in grid.items():
        if not isinstance(vs, list) or not vs:
            raise ValueError(f"{path}: [grid] {k}: expected a non-empty list of values")
        for v in vs:
            _check(f"{path}: [grid]", k, v, kinds)
    if not grid and not runs:
        raise ValueError(f"{path}: nothing to sweep: give a [grid] and/or [[runs]]")
    swept = [dict(zip(grid, vs, strict=True)) for vs in itertools.product(*grid.values())] \
        if grid else []
    names: list[str | None] = [None] * len(swept)
    for i, r in enumerate(runs):
        r = dict(r)
        names.append(r.pop("name", None))
        for k, v in r.items():
            _check(f"{path}: [[runs]] #{i + 1}", k, v, kinds)
        swept.append(r)
    points: list[Point] = []
    for given, values in zip(names, swept, strict=True):
        name = str(given) if given is not None else point_name(values)
        if not re.fullmatch(r"[A-Za-z0-9=._-]+", name) or name in (".", ".."):
            raise ValueError(f"{path}: name {given!r}: letters, digits and =._- only")
        if any(p.name == name for p in points):
            raise ValueError(f"{path}: two points are both {name!r}; give one a name")
        try:
            cfg = build_config({**base, **values})
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{path}: point {name}: {exc}") from None
        points.append(Point(name, values, cfg))
    return points


def run_sweep(cfg: SweepConfig) -> tuple[list[Point], dict[str, str]]:
    """Train every point (finished ones skipped, cut-short agents resumed), one progress bar
    a point; the points and each failed point's one-line reason."""
    points = load_sweep(cfg.sweep)
    with backend(cfg.ray, cfg.jobs):
        return points, _train(cfg, points)


def _train(cfg: SweepConfig, points: list[Point]) -> dict[str, str]:
    from bee_sitl.progress import bar

    root = cfg.folder
    workers = cfg.jobs or os.cpu_count() or 1
    calls, where, bars = [], [], []
    for i, p in enumerate(points):
        run = prepare(replace(p.config, out=str(root / p.name)), workers)
        epochs = run.plan().epochs
        done = [min(done_epochs(run.folder / f"agent{a}"), epochs) for a in range(run.agents)]
        b = bar(run.agents * epochs, p.name, "epoch", position=i)
        b.update(sum(done))
        bars.append(b)
        for a in range(run.agents):
            if done[a] < epochs or not (run.folder / f"agent{a}" / "best.zip").is_file():
                calls.append((run, a, len(where)))
                where.append((i, a))

    def progress(msg: tuple[int, int, float | None]) -> None:
        i, _ = where[msg[0]]
        bars[i].update(1)

    try:
        errors = run_calls(agent_job, calls, workers, cfg.ray, on_message=progress)
    finally:
        for b in bars:
            b.close()
    failed: dict[str, str] = {}
    for job, reason in sorted(errors.items()):
        i, a = where[job]
        failed[points[i].name] = f"agent {a}: {reason}"
    return failed


def run(cfg: SweepConfig) -> int:
    """The command: train, then print and write the summary; 1 if a point failed."""
    points, failed = run_sweep(cfg)
    rows = summary_rows(cfg.folder, points)
    print(table(rows))
    for path in write_summary(cfg.folder, rows):
        print(f"wrote {path}")
    for name, reason in failed.items():
        print(f"bee-sitl sweep: {name}: {reason}", file=sys.stderr)
    return 1 if failed else 0
