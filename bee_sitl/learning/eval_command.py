"""``bee-sitl eval``: its options (``EvalConfig`` and the sensing flags' parsers), what a
config flies (``eval_plan``, ``sensing_rows``), one checkpoint's evaluation with a progress bar
(``evaluate_checkpoint``), its latency table, and eval.json, trajectories.npz and trajectory
figures (``write_eval``). The episodes themselves are ``bee_sitl.learning.evaluate``'s.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

import tunnels
from bee_sitl.camera import SOURCES, CameraConfig
from bee_sitl.config import GUST_OPTION, RAY_OPTION, STILL_AIR, WIND_OPTION, option
from bee_sitl.jsonfile import write_json
from bee_sitl.learning.actors import Actor, load_actor
from bee_sitl.learning.checkpoint import env_kwargs as checkpoint_env
from bee_sitl.learning.evaluate import (
    BATCH,
    TABLE_HEAD,
    Episode,
    EpisodeRunner,
    gather,
    run_shards,
    shard_calls,
    summarise,
    table_cells,
)
from bee_sitl.learning.jobs import backend
from bee_sitl.sensing import Sensing, flag_parser, sensing_value, takes
from vehicle import Wind


def latency_table(rows: Sequence[dict[str, Any]]) -> str:
    """One line per latency row (``evaluate_checkpoint``'s ``result["rows"]``): ``table``'s
    columns over all its tunnels, then each tunnel's success rate, so the delays compare on
    one screen."""
    names = [n for n in rows[0]["summary"] if n != "all"] if rows else []
    widths = [max(6, len(Path(n).stem) + 2) for n in names]
    head = f"{'latency':<10}{TABLE_HEAD}" + "".join(
        f"{Path(n).stem:>{w}}" for n, w in zip(names, widths, strict=True))
    lines = [head, "-" * len(head)]
    for r in rows:
        s = r["summary"]
        lines.append(f"{ms_label(r['latency_ms']):<10}{table_cells(s['all'])}" + "".join(
            f"{100 * s[n]['success_rate']:>{w - 1}.0f}%"
            for n, w in zip(names, widths, strict=True)))
    return "\n".join(lines)


def ms_label(ms: float) -> str:
    """A latency as a row's label: '50 ms'."""
    return f"{ms:g} ms"


def parse_latencies(text: str) -> tuple[float, ...]:
    """``--latency 0,50,100``: the delays (ms) of eval's rows, each once, each within
    ``Sensing``'s limits (bee_sitl/sensing.py); one clear line on anything else."""
    items = [t.strip() for t in text.split(",")]
    values: list[float] = []
    for item in items:
        try:
            values.append(float(sensing_value(item, "latency_ms")))
        except ValueError:
            which = ("" if len(items) == 1 else "an empty item: " if not item
                     else f"{item!r}: ")
            raise ValueError(f"--latency {text!r}: {which}{takes('latency_ms')} (delays, "
                             "comma-separated, e.g. 0,50,100,150)") from None
    twice = sorted({v for v in values if values.count(v) > 1})
    if twice:
        raise ValueError(f"--latency {text!r}: {ms_label(twice[0])} given twice (one row each)")
    return tuple(values)


# the other sensing flags: one value each (the same in every row), Sensing's own parsers
_parse_jitter = flag_parser("jitter_ms", "--latency-jitter")
_parse_age = flag_parser("observation_age_ms", "--observation-age")
_parse_drop = flag_parser("drop", "--drop")
_parse_flow_noise = flag_parser("flow_noise", "--flow-noise")


@dataclass
class EvalConfig:
    """``bee-sitl eval``: deterministic test episodes of one checkpoint (or of many: one row
    per checkpoint and tunnel, ``bee_sitl.learning.evaluate_many``); with ``latency``, once
    per delay on the same episodes, the other sensing conditions in each (bee_sitl/sensing.py)."""

    policy: str = field(default="", metadata=option(
        "checkpoint .zip from `bee-sitl train`, or a flow law: bee-law[:NAME,K=V] or a law "
        ".toml (bee_sitl/laws); or several, comma-separated and/or a glob "
        "('runs/sweep/*/agent*/best.zip'): one row per checkpoint and tunnel", required=True))
    tunnel: str | None = field(default=None, metadata=option(
        "NAME, 1-6, all (default: the tunnels it trained on)"))
    generated: int | None = field(default=None, metadata=option(
        "instead, the first N tunnels of the generated benchmark set (tunnels/benchmark/, "
        "never trained or validated on)", parse=int, minimum=1))
    episodes: int | None = field(default=None, metadata=option(
        "episodes per tunnel (default: 32, or 2 per generated tunnel)", parse=int, minimum=1))
    wind: tuple[float, float] = field(default=STILL_AIR, metadata=option(**WIND_OPTION))
    gust: float = field(default=0.0, metadata=option(**GUST_OPTION))
    latency: tuple[float, ...] = field(default=(), metadata=option(
        "actions applied this late, ms (bee_sitl/sensing.py); several, comma-separated "
        "(0,50,100,150): one row each, on the same episodes", parse=parse_latencies,
        metavar="MS[,MS...]"))
    latency_jitter: float = field(default=0.0, metadata=option(
        "each action's latency varies by up to this, ms, either way", parse=_parse_jitter,
        metavar="MS"))
    observation_age: float = field(default=0.0, metadata=option(
        "the frame the policy sees was rendered this long before, ms", parse=_parse_age,
        metavar="MS"))
    drop: float = field(default=0.0, metadata=option(
        "probability that a frame is lost (the policy sees the last one again)",
        parse=_parse_drop, metavar="P"))
    flow_noise: float = field(default=0.0, metadata=option(
        "noise on the flow: the image estimator's fitted error times this (1: as measured, "
        "bee_sitl/camera/noise.py)", parse=_parse_flow_noise, metavar="SCALE"))
    spawn: str = field(default="test", metadata=option("spawn regions",
                                                       choices=("test", "train")))
    seed: int = field(default=0, metadata=option("seeds the episodes"))
    flow_source: str | None = field(default=None, metadata=option(
        "fly on this flow instead of the one it was trained on: geometric (exact) or image "
        "(estimated from textured pictures)", choices=SOURCES))
    out: str | None = field(default=None, metadata=option(
        "folder for eval.json, trajectories.npz and figures"))
    jobs: int | None = field(default=None, metadata=option(
        "processes stepping episodes (default: one per core; 1: in this process)", parse=int,
        minimum=1))
    csv: str | None = field(default=None, metadata=option(
        "write one row per checkpoint and tunnel to this CSV (outcome rates, mean progress)"))
    ray: str | None = field(default=None, metadata=option(**RAY_OPTION))


def eval_plan(cfg: EvalConfig, policy: str) -> tuple[Actor, tuple[str, ...], int,
                                                     dict[str, Any], Wind | None]:
    """What cfg flies a policy on: the actor, tunnels, episodes per tunnel, env kwargs, wind."""
    if cfg.generated and cfg.tunnel:
        raise ValueError("--generated and --tunnel: give one of them")
    actor = load_actor(policy)
    env_opts = actor.meta["env"]
    if cfg.generated:
        names = tuple(str(p) for p in tunnels.benchmark(cfg.generated))
    else:
        names = tunnels.parse_spec(cfg.tunnel) if cfg.tunnel else tuple(env_opts["tunnels"])
    episodes = cfg.episodes or (2 if cfg.generated else 32)
    wind = Wind.from_options(cfg.wind, cfg.gust)
    kwargs = {**checkpoint_env(actor.meta), "wind": wind}
    if cfg.flow_source:  # the same camera, its flow from elsewhere
        kwargs["camera"] = CameraConfig.coerce(kwargs["camera"]).with_source(cfg.flow_source)
    return actor, names, episodes, kwargs, wind


def sensing_rows(cfg: EvalConfig) -> list[tuple[float | None, dict[str, Any] | None]]:
    """(latency, sensing options) of each row cfg asks for: one per ``--latency`` value, the
    other conditions in every row; without ``--latency`` one row of the other conditions, or
    ``[(None, None)]`` when there are none (eval exactly as without sensing)."""
    other = {"jitter_ms": cfg.latency_jitter, "observation_age_ms": cfg.observation_age,
             "drop": cfg.drop, "flow_noise": cfg.flow_noise}
    if not cfg.latency:
        plain = Sensing(**other)
        return [(None, plain.to_dict() if plain.active else None)]
    return [(float(ms), Sensing(latency_ms=ms, **other).to_dict()) for ms in cfg.latency]


def describe_sensing(sensing: dict[str, Any] | None, skip: Sequence[str] = ()) -> str:
    """The non-zero conditions of a sensing dict, for a caption: 'drop 0.1, flow noise 1'."""
    names = {"latency_ms": ("latency", " ms"), "jitter_ms": ("latency jitter", " ms"),
             "observation_age_ms": ("observation age", " ms"), "drop": ("drop", ""),
             "flow_noise": ("flow noise", "")}
    return ", ".join(f"{names[k][0]} {v:g}{names[k][1]}" for k, v in (sensing or {}).items()
                     if k not in skip and v)


def evaluate_checkpoint(cfg: EvalConfig) -> tuple[dict[str, Any], list[Episode]]:
    """Run cfg.episodes per tunnel with a progress bar; write the results if cfg.out.

    With ``cfg.latency`` the result has ``rows`` (latency_ms, sensing, summary), one per
    delay, all on the same episodes, in place of ``summary``; the episodes are returned row
    after row."""
    from bee_sitl.progress import bar

    policy, spawn, seed = cfg.policy, cfg.spawn, cfg.seed
    actor, names, episodes, kwargs, wind = eval_plan(cfg, policy)
    rows = sensing_rows(cfg)
    per_row = episodes * len(names)
    jobs = cfg.jobs or min(os.cpu_count() or 1, len(rows) * math.ceil(per_row / BATCH))
    with backend(cfg.ray, cfg.jobs), bar(per_row * len(rows), "eval", "ep", leave=False) as b:
        if jobs > 1 or cfg.ray is not None:  # every row's shards in one pool
            calls = [c for _, sensing in rows for c in shard_calls(
                str(policy), kwargs, names, episodes, seed, spawn, sensing)]
            parts = run_shards(calls, jobs, cfg.ray, lambda i, part: b.update(len(part)))
            n = len(calls) // len(rows)
            runs = [gather(parts[r * n:(r + 1) * n]) for r in range(len(rows))]
        else:
            runner = EpisodeRunner(kwargs)
            runs = [runner.run(actor, names, episodes, seed, spawn,
                               on_episode=lambda e: b.update(), sensing=sensing)
                    for _, sensing in rows]

    def summaries(eps: list[Episode]) -> dict[str, Any]:
        if cfg.generated:  # one row for the set; each tunnel's success rate beside it
            per = summarise(eps)
            return {"summary": summarise([replace(e, tunnel="generated") for e in eps]),
                    "generated_tunnels": {Path(n).stem: per[n]["success_rate"] for n in names}}
        return {"summary": summarise(eps)}

    result: dict[str, Any] = {
        "policy": str(policy), "spawn": spawn, "seed": seed, "episodes_per_tunnel": episodes,
        "flow_source": CameraConfig.coerce(kwargs["camera"]).source,
        "wind": (wind or Wind()).to_dict()}
    if cfg.latency:
        result["rows"] = [{"latency_ms": ms, "sensing": sensing, **summaries(eps)}
                          for (ms, sensing), eps in zip(rows, runs, strict=True)]
        eps = [e for run in runs for e in run]
        latency = [ms for (ms, _), run in zip(rows, runs, strict=True) for _ in run]
    else:
        if rows[0][1] is not None:
            result["sensing"] = rows[0][1]
        result.update(summaries(runs[0]))
        eps, latency = runs[0], None
    if cfg.out:
        write_eval(Path(cfg.out), result, eps, latency)
    return result, eps


def write_eval(out: Path, result: dict[str, Any], eps: list[Episode],
               latency: Sequence[float | None] | None = None) -> None:
    """eval.json, trajectories.npz and one trajectory figure per tunnel, in ``out``.

    ``latency``: each episode's row (``--latency``): the npz gets a ``latency_ms`` array
    beside ``outcomes`` and ``tunnels``, and the figures are one per tunnel and latency
    (``trajectories_NAME_50ms.png``)."""
    from bee_sitl.viz import plots

    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "eval.json", result)
    rows = list(latency) if latency is not None else [None] * len(eps)
    extra = {"latency_ms": np.array(rows, float)} if latency is not None else {}
    np.savez_compressed(
        out / "trajectories.npz",
        **{f"{Path(e.tunnel).stem}_{i:03d}": e.trajectory for i, e in enumerate(eps)},
        outcomes=np.array([e.outcome for e in eps]),
        tunnels=np.array([Path(e.tunnel).stem for e in eps]), **extra)
    # a name, or a generated tunnel's path; with latency rows, each row's own
    for name, ms in dict.fromkeys(zip((e.tunnel for e in eps), rows, strict=True)):
        mine = [e for e, r in zip(eps, rows, strict=True) if e.tunnel == name and r == ms]
        s = summarise(mine)[name]
        tunnel = tunnels.load(name)
        at, tag = ("", "") if ms is None else (f" at {ms_label(ms)} latency", f"_{ms:g}ms")
        fig = plots.trajectories_figure(
            tunnel, [(e.trajectory, e.outcome) for e in mine],
            f"{tunnel.name}: {len(mine)} test episodes{at}, "
            f"{100 * s['success_rate']:.0f}% success")
        plots.save(fig, out / f"trajectories_{tunnel.name}{tag}.png")

