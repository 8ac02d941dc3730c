"""Deterministic test episodes, many at once: outcomes, progress, time to goal, centring;
their summary and its table.

Episodes run in a small batch of envs stepped together, so the policy sees one batched forward
per control step instead of one per env. Episode k on tunnel T is always seeded the same way,
so per-epoch evaluations during training are comparable, and so are the rows of a sweep over
sensing conditions (``--latency 0,50,100``: the same episodes, each delay a row; the command
itself is ``bee_sitl.learning.eval_command``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bee_sitl.env import BeeTunnelEnv
from bee_sitl.learning.actors import Actor, load_actor
from bee_sitl.learning.jobs import run_calls
from bee_sitl.learning.memory import keep_freed_memory
from bee_sitl.scene import min_clearance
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


# the columns' heads after a row's label: ``table``'s and ``eval_command.latency_table``'s
TABLE_HEAD = f"{'n':>4}  {'success':>8}{'crash':>7}{'oob':>6}{'timeout':>8}" \
        f"{'t_goal s':>9}{'|y-c| m':>8}{'clear m':>8}{'prog m':>7}"


def table_cells(s: dict[str, float]) -> str:
    """One summary's columns of ``table`` (after its label), under ``TABLE_HEAD``."""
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
    head = f"{'tunnel':<10}{TABLE_HEAD}"
    return "\n".join([head, "-" * len(head),
                      *(f"{name:<10}{table_cells(s)}" for name, s in summary.items())])
