"""Deterministic test episodes, many at once: outcomes, progress, time to goal, centring;
and ``bee-sitl eval``'s table, JSON and trajectory figures.

Episodes run in a small batch of envs stepped together, so the policy sees one batched forward
per control step instead of one per env. Episode k on tunnel T is always seeded the same way,
so per-epoch evaluations during training are comparable, and so are the rows of a sweep over
sensing conditions (``--latency 0,50,100``: the same episodes, each delay a row).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

import tunnels
from bee_sitl.camera import SOURCES, CameraConfig
from bee_sitl.config import GUST_OPTION, RAY_OPTION, STILL_AIR, WIND_OPTION, option
from bee_sitl.env import BeeTunnelEnv
from bee_sitl.jsonfile import write_json
from bee_sitl.learning.actors import Actor, load_actor
from bee_sitl.learning.checkpoint import env_kwargs as checkpoint_env
from bee_sitl.learning.jobs import backend, run_calls
from bee_sitl.learning.memory import keep_freed_memory
from bee_sitl.scene import min_clearance
from bee_sitl.sensing import Sensing
from bee_sitl.task import Outcome
from tunnels import Tunnel
from vehicle import Wind

CENTRING_MARGIN = 1.0  # m: an x is obstacle-free if no column or baffle lies within this
BATCH = 16  # episodes stepped together (one policy call); also a parallel run's shard


@dataclass
class Episode:
    tunnel: str
    seed: int
    outcome: str
    steps: int
    time: float
    progress: float  # furthest x minus start x, m
    min_clearance: float  # closest approach to a wall, column or baffle, m
    centring: float  # mean |y - centre| over obstacle-free stretches, m (nan if none)
    trajectory: np.ndarray = field(repr=False)  # (T, 3) NED positions


def episode_seed(seed: int, tunnel_index: int, episode: int) -> int:
    return int(np.random.SeedSequence([seed, tunnel_index, episode]).generate_state(1)[0])


def obstacle_free(tunnel: Tunnel, x: np.ndarray) -> np.ndarray:
    """Where along x no column or baffle is within CENTRING_MARGIN (the bees' centring test)."""
    free = np.ones_like(x, dtype=bool)
    for c in tunnel.columns:
        free &= np.abs(x - c.x) > 0.5 * c.dx + CENTRING_MARGIN
    for b in tunnel.baffles:
        free &= (x < b[:, 0].min() - CENTRING_MARGIN) | (x > b[:, 0].max() + CENTRING_MARGIN)
    lo, hi = tunnel.x_range
    return free & (x > lo) & (x < hi)


def centring(tunnel: Tunnel, traj: np.ndarray) -> float:
    mask = obstacle_free(tunnel, traj[:, 0])
    if not mask.any():
        return float("nan")
    return float(np.mean(np.abs(traj[mask, 1] - tunnel.centre_y(traj[mask, 0]))))


class EpisodeRunner:
    """Deterministic episodes on a batch of envs kept between calls (building an env costs
    as much as stepping it a hundred times), stepped together with one batched policy call.

    Library vector envs (Gymnasium's, SB3's) step every sub-env every step and reset it with
    the same options, so a batch of fixed (tunnel, seed) episodes of unequal length would pay
    for the longest one on every env; here a finished episode's env leaves the batch.
    """

    def __init__(self, env_kwargs: dict[str, Any] | None = None, batch: int = BATCH) -> None:
        self.kwargs = dict(env_kwargs or {})
        self.batch = batch
        self.envs: list[BeeTunnelEnv] = []

    def _envs(self, n: int, tunnel_names: Sequence[str]) -> list[BeeTunnelEnv]:
        while len(self.envs) < n:
            self.envs.append(BeeTunnelEnv(**{**self.kwargs, "tunnels": list(tunnel_names)}))
        return self.envs[:n]

    def run(
        self,
        act: Callable[[np.ndarray, np.ndarray], np.ndarray],
        tunnel_names: Sequence[str],
        episodes: int,
        seed: int = 0,
        spawn: str = "test",
        on_episode: Callable[[Episode], None] | None = None,
        only: Sequence[int] | None = None,
        wind: Wind | None = None,
        sensing: dict[str, Any] | None = None,
    ) -> list[Episode]:
        """``episodes`` per tunnel; act maps observations (B, C, H, W) and the target velocities
        flown (B, 2) to actions (B, 2) (an ``actors.Actor``). ``only``: run just these
        indices of the (tunnel, episode) list, tunnel-major (a shard of a parallel run).
        ``wind``: this call's wind instead of the envs' own (still air unless built with one);
        ``sensing``: this call's latency, drops and flow noise (``bee_sitl.sensing.Sensing``'s
        options) instead of the envs' own (none unless built with some).
        """
        options: dict[str, Any] = {"spawn": spawn}
        if wind is not None:
            options["wind"] = wind
        if sensing is not None:
            options["sensing"] = sensing
        jobs = [(name, ti, k) for ti, name in enumerate(tunnel_names) for k in range(episodes)]
        order = list(range(len(jobs))) if only is None else list(only)
        done: list[tuple[int, Episode]] = []
        for c in range(0, len(order), self.batch):  # batch by batch, so a batch's rows (and
            chunk = order[c:c + self.batch]  # the policy's float rounding) never depend on
            envs = self._envs(len(chunk), tunnel_names)  # how many processes share the work
            running = []
            for env, j in zip(envs, chunk, strict=False):
                name, ti, k = jobs[j]
                obs, info = env.reset(seed=episode_seed(seed, ti, k),
                                      options={**options, "tunnel": name})
                running.append((env, j, obs, float(info["position"][0])))
            while running:  # a law steers the target velocity it reads; a network ignores it
                actions = act(np.stack([r[2] for r in running]),
                              np.stack([r[0].target for r in running]))
                nxt = []
                for (env, j, _, x0), a in zip(running, actions, strict=True):
                    o, _, term, trunc, info = env.step(a)
                    if not (term or trunc):
                        nxt.append((env, j, o, x0))
                        continue
                    name, ti, k = jobs[j]
                    traj = np.array(env.trajectory)
                    ep = Episode(
                        tunnel=name, seed=episode_seed(seed, ti, k), outcome=info["outcome"],
                        steps=env.steps, time=info["t"], progress=env.furthest - x0,
                        min_clearance=min_clearance(env.tunnel, traj),
                        centring=centring(env.tunnel, traj), trajectory=traj)
                    done.append((j, ep))
                    if on_episode:
                        on_episode(ep)
                running = nxt
        return [ep for _, ep in sorted(done, key=lambda d: d[0])]


def run_episodes(
    act: Callable[[np.ndarray, np.ndarray], np.ndarray],
    tunnel_names: Sequence[str],
    episodes: int,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    spawn: str = "test",
    batch: int = BATCH,
    on_episode: Callable[[Episode], None] | None = None,
) -> list[Episode]:
    """Run `episodes` deterministic episodes on each tunnel with ``act`` (``EpisodeRunner.run``)."""
    return EpisodeRunner(env_kwargs, batch).run(act, tunnel_names, episodes, seed, spawn,
                                                on_episode)


_WORKER: dict[Any, tuple[Actor, EpisodeRunner]] = {}


def _shard(policy: str, kwargs: dict[str, Any], names: Sequence[str], episodes: int, seed: int,
           spawn: str, only: Sequence[int], sensing: dict[str, Any] | None = None,
           ) -> list[tuple[int, Episode]]:
    """One shard in a worker process; the policy and envs stay for the worker's next shard
    (whatever its sensing: that is a reset option, not the envs')."""
    key = (policy, repr(kwargs), len(only))
    if key not in _WORKER:
        keep_freed_memory()
        _WORKER[key] = (load_actor(policy), EpisodeRunner(kwargs, len(only)))
    act, runner = _WORKER[key]
    return list(zip(only, runner.run(act, names, episodes, seed, spawn, only=only,
                                     sensing=sensing), strict=True))


def _shard_task(*args: Any) -> list[tuple[int, Episode]]:
    """``_shard`` as a call of ``jobs.run_calls`` (a Ray task), whose queue it does not use."""
    return _shard(*args[:-1])


def shards(total: int, shard: int = BATCH) -> list[list[int]]:
    """Episode indices 0..total-1 in runs of ``shard``: the batches one core would step."""
    return [list(range(i, min(i + shard, total))) for i in range(0, total, shard)]


def shard_calls(policy: str, env_kwargs: dict[str, Any], tunnel_names: Sequence[str],
                episodes: int, seed: int = 0, spawn: str = "test",
                sensing: dict[str, Any] | None = None, shard: int = BATCH) -> list[tuple]:
    """``run_shards``' calls for one evaluation (a policy on its tunnels under one sensing):
    its episodes in shards of ``shard``, so several evaluations can share one pool."""
    return [(policy, dict(env_kwargs), list(tunnel_names), episodes, seed, spawn, s, sensing)
            for s in shards(len(tunnel_names) * episodes, shard)]


def run_shards(calls: Sequence[tuple], jobs: int, ray: str | None = None,
               on_shard: Callable[[int, list[tuple[int, Episode]]], None] | None = None,
               ) -> list[list[tuple[int, Episode]]]:
    """Shards (``_shard``'s arguments: policy, env kwargs, tunnels, episodes, seed, spawn,
    indices, sensing; ``shard_calls``) on ``jobs`` processes (concurrent.futures' pool), or
    with ``ray`` as Ray tasks; each shard's (index, Episode) pairs, in the order of
    ``calls``."""
    out: list[Any] = [None] * len(calls)

    def done(i: int, part: list[tuple[int, Episode]]) -> None:
        out[i] = part
        if on_shard:
            on_shard(i, part)

    if ray is not None:
        errors = run_calls(_shard_task, calls, jobs, ray, on_result=done)
        if errors:
            raise RuntimeError("; ".join(f"shard {i}: {e}" for i, e in sorted(errors.items())))
        return out
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn")) as pool:
        futures = {pool.submit(_shard, *c): i for i, c in enumerate(calls)}
        for f in as_completed(futures):
            done(futures[f], f.result())
    return out


def run_parallel(policy: str, tunnel_names: Sequence[str], episodes: int, seed: int = 0,
                 env_kwargs: dict[str, Any] | None = None, spawn: str = "test", jobs: int = 2,
                 on_shard: Callable[[int], None] | None = None,
                 shard: int = BATCH, ray: str | None = None,
                 sensing: dict[str, Any] | None = None) -> list[Episode]:
    """``run_episodes`` of a checkpoint on ``jobs`` processes (or Ray tasks), in shards of
    ``shard`` episodes: bit for bit the episodes ``run_episodes(..., batch=shard)`` runs on
    one core (``sensing``: ``EpisodeRunner.run``'s)."""
    calls = shard_calls(policy, env_kwargs or {}, tunnel_names, episodes, seed, spawn, sensing,
                        shard)

    def counted(i: int, part: list[tuple[int, Episode]]) -> None:
        if on_shard:
            on_shard(len(part))

    return gather(run_shards(calls, jobs, ray, counted))


def gather(parts: Sequence[Sequence[tuple[int, Episode]]]) -> list[Episode]:
    """The episodes of one evaluation's shards (``run_shards``' parts), in episode order."""
    return [ep for _, ep in sorted((d for part in parts for d in part), key=lambda d: d[0])]


def summarise(episodes: Sequence[Episode]) -> dict[str, dict[str, float]]:
    """Per tunnel (and 'all'): outcome rates, mean progress, mean time to goal, centring."""
    by: dict[str, list[Episode]] = {}
    for e in episodes:
        by.setdefault(e.tunnel, []).append(e)
    by["all"] = list(episodes)
    out = {}
    for name, eps in by.items():
        n = len(eps)
        ok = [e for e in eps if e.outcome == "success"]
        cent = [e.centring for e in eps if np.isfinite(e.centring)]
        out[name] = {
            "episodes": n,
            **{f"{o}_rate": sum(e.outcome == o for e in eps) / n for o in Outcome},
            "mean_progress": float(np.mean([e.progress for e in eps])),
            "mean_time_to_goal": float(np.mean([e.time for e in ok])) if ok else float("nan"),
            "mean_centring": float(np.mean(cent)) if cent else float("nan"),
            "min_clearance": float(np.min([e.min_clearance for e in eps])),
        }
    return out


_HEAD = f"{'n':>4}  {'success':>8}{'crash':>7}{'oob':>6}{'timeout':>8}" \
        f"{'t_goal s':>9}{'|y-c| m':>8}{'clear m':>8}{'prog m':>7}"


def _cells(s: dict[str, float]) -> str:
    """One summary's columns of ``table`` (after its label)."""
    def pct(k: str) -> str:
        return f"{100 * s[k]:.0f}%"

    def num(k: str) -> str:
        return "-" if math.isnan(s[k]) else f"{s[k]:.2f}"

    return (f"{s['episodes']:>4}  {pct('success_rate'):>8}{pct('crash_rate'):>7}"
            f"{pct('out_of_bounds_rate'):>6}{pct('timeout_rate'):>8}"
            f"{num('mean_time_to_goal'):>9}{num('mean_centring'):>8}"
            f"{num('min_clearance'):>8}{num('mean_progress'):>7}")


def table(summary: dict[str, dict[str, float]]) -> str:
    """A plain-text table, one row per tunnel and a final 'all' row."""
    head = f"{'tunnel':<10}{_HEAD}"
    return "\n".join([head, "-" * len(head),
                      *(f"{name:<10}{_cells(s)}" for name, s in summary.items())])


def latency_table(rows: Sequence[dict[str, Any]]) -> str:
    """One line per latency row (``evaluate_checkpoint``'s ``result["rows"]``): ``table``'s
    columns over all its tunnels, then each tunnel's success rate, so the delays compare on
    one screen."""
    names = [n for n in rows[0]["summary"] if n != "all"] if rows else []
    widths = [max(6, len(Path(n).stem) + 2) for n in names]
    head = f"{'latency':<10}{_HEAD}" + "".join(
        f"{Path(n).stem:>{w}}" for n, w in zip(names, widths, strict=True))
    lines = [head, "-" * len(head)]
    for r in rows:
        s = r["summary"]
        lines.append(f"{ms_label(r['latency_ms']):<10}{_cells(s['all'])}" + "".join(
            f"{100 * s[n]['success_rate']:>{w - 1}.0f}%"
            for n, w in zip(names, widths, strict=True)))
    return "\n".join(lines)


def ms_label(ms: float) -> str:
    """A latency as a row's label: '50 ms'."""
    return f"{ms:g} ms"


def parse_latencies(text: str) -> tuple[float, ...]:
    """``--latency 0,50,100``: the delays (ms) of eval's rows, each once; one clear line on
    anything else."""
    items = [t.strip() for t in text.split(",")]
    shown = text or "''"
    values: list[float] = []
    for item in items:
        try:
            values.append(_checked(item, "latency_ms"))
        except ValueError as exc:
            which = f"{item!r}: " if len(items) > 1 else ""
            raise ValueError(f"--latency {shown}: {which}{exc} (delays in ms, comma-separated, "
                             "e.g. 0,50,100,150)") from None
    twice = sorted({v for v in values if values.count(v) > 1})
    if twice:
        raise ValueError(f"--latency {text}: {ms_label(twice[0])} given twice (one row each)")
    return tuple(values)


def _checked(text: str, field: str) -> float:
    """``text`` as a number ``Sensing`` takes for ``field``; else ValueError with the reason
    alone (``Sensing``'s own bounds), for the caller to name its option."""
    try:
        value = float(text)
    except ValueError:
        raise ValueError("not a number") from None
    try:
        Sensing(**{field: value})
    except ValueError as exc:
        raise ValueError(str(exc).rpartition(": ")[2]) from None
    return value


def _sensing_value(text: str, flag: str, field: str, unit: str) -> float:
    """``_checked``, its reason in one line naming ``flag`` and the unit."""
    try:
        return _checked(text, field)
    except ValueError as exc:
        raise ValueError(f"{flag} {text}: {exc} ({unit})") from None


def _parse_jitter(text: str) -> float:
    return _sensing_value(text, "--latency-jitter", "jitter_ms", "ms")


def _parse_age(text: str) -> float:
    return _sensing_value(text, "--observation-age", "observation_age_ms", "ms")


def _parse_drop(text: str) -> float:
    return _sensing_value(text, "--drop", "drop", "a probability")


def _parse_flow_noise(text: str) -> float:
    return _sensing_value(text, "--flow-noise", "flow_noise",
                          "a scale of the measured estimator error, 1: as measured")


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

