"""Deterministic test episodes, many at once: outcomes, progress, time to goal, centring;
and ``bee-sitl eval``'s table, JSON and trajectory figures.

Episodes run in a small batch of envs stepped together, so the policy sees one batched forward
per control step instead of one per env. Episode k on tunnel T is always seeded the same way,
so per-epoch evaluations during training are comparable.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import tunnels
from bee_sitl.config import option
from bee_sitl.env import BeeTunnelEnv
from bee_sitl.jsonfile import write_json
from bee_sitl.learning.checkpoint import env_kwargs as checkpoint_env
from bee_sitl.learning.checkpoint import load_policy
from bee_sitl.scene import min_clearance
from bee_sitl.task import Outcome, deterministic_action
from tunnels import Tunnel

CENTRING_MARGIN = 1.0  # m: an x is obstacle-free if no column or baffle lies within this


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


def run_episodes(
    act: Callable[[np.ndarray], np.ndarray],
    tunnel_names: Sequence[str],
    episodes: int,
    seed: int = 0,
    env_kwargs: dict[str, Any] | None = None,
    spawn: str = "test",
    batch: int = 16,
    on_episode: Callable[[Episode], None] | None = None,
) -> list[Episode]:
    """Run `episodes` deterministic episodes on each tunnel; act maps (B, C, H, W) -> (B, 2)."""
    jobs = [(name, ti, k) for ti, name in enumerate(tunnel_names) for k in range(episodes)]
    kwargs = {**(env_kwargs or {}), "tunnels": list(tunnel_names), "spawn": spawn}
    envs = [BeeTunnelEnv(**kwargs) for _ in range(min(batch, len(jobs)))]
    done: list[tuple[int, Episode]] = []
    pending = iter(range(len(jobs)))

    def start(env: BeeTunnelEnv, j: int) -> tuple[BeeTunnelEnv, int, np.ndarray, float]:
        name, ti, k = jobs[j]
        obs, info = env.reset(seed=episode_seed(seed, ti, k), options={"tunnel": name})
        return env, j, obs, float(info["position"][0])

    running = [start(env, j) for env, j in zip(envs, pending, strict=False)]
    while running:
        actions = act(np.stack([r[2] for r in running]))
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
            j_next = next(pending, None)
            if j_next is not None:
                nxt.append(start(env, j_next))
        running = nxt
    return [ep for _, ep in sorted(done, key=lambda d: d[0])]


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


def policy_actor(model: Any) -> Callable[[np.ndarray], np.ndarray]:
    """Deterministic batched actions of an SB3 model (``task.deterministic_action``)."""
    import torch

    from bee_sitl.learning.policy import MeanAction

    torch.set_num_threads(1)  # many small batches: threads only fight the envs for the cores
    net = MeanAction(model.policy).eval()
    return lambda obs: deterministic_action(net, obs)


def table(summary: dict[str, dict[str, float]]) -> str:
    """A plain-text table, one row per tunnel and a final 'all' row."""
    head = f"{'tunnel':<10}{'n':>4}  {'success':>8}{'crash':>7}{'oob':>6}{'timeout':>8}" \
           f"{'t_goal s':>9}{'|y-c| m':>8}{'clear m':>8}{'prog m':>7}"
    rows = [head, "-" * len(head)]
    for name, s in summary.items():
        def pct(k: str, s: dict = s) -> str:
            return f"{100 * s[k]:.0f}%"

        def num(k: str, s: dict = s) -> str:
            return "-" if math.isnan(s[k]) else f"{s[k]:.2f}"

        rows.append(f"{name:<10}{s['episodes']:>4}  {pct('success_rate'):>8}{pct('crash_rate'):>7}"
                    f"{pct('out_of_bounds_rate'):>6}{pct('timeout_rate'):>8}"
                    f"{num('mean_time_to_goal'):>9}{num('mean_centring'):>8}"
                    f"{num('min_clearance'):>8}{num('mean_progress'):>7}")
    return "\n".join(rows)


@dataclass
class EvalConfig:
    """``bee-sitl eval``: deterministic test episodes of one checkpoint."""

    policy: str = field(default="", metadata=option("checkpoint .zip from `bee-sitl train`",
                                                    required=True))
    tunnel: str | None = field(default=None, metadata=option(
        "NAME, 1-6, all (default: the tunnels it trained on)"))
    episodes: int = field(default=32, metadata=option("episodes per tunnel", minimum=1))
    spawn: str = field(default="test", metadata=option("spawn regions",
                                                       choices=("test", "train")))
    seed: int = field(default=0, metadata=option("seeds the episodes"))
    out: str | None = field(default=None, metadata=option(
        "folder for eval.json, trajectories.npz and figures"))


def evaluate_checkpoint(cfg: EvalConfig) -> tuple[dict[str, Any], list[Episode]]:
    """Run cfg.episodes per tunnel with a progress bar; write the results if cfg.out."""
    from bee_sitl.progress import bar

    policy, episodes, spawn, seed = cfg.policy, cfg.episodes, cfg.spawn, cfg.seed
    model, meta = load_policy(policy)
    env_opts = meta["env"]
    names = tunnels.parse_spec(cfg.tunnel) if cfg.tunnel else tuple(env_opts["tunnels"])
    kwargs = checkpoint_env(meta)
    with bar(episodes * len(names), "eval", "ep", leave=False) as b:
        eps = run_episodes(policy_actor(model), names, episodes, seed=seed,
                           env_kwargs=kwargs, spawn=spawn, on_episode=lambda e: b.update())
    summary = summarise(eps)
    result = {"policy": str(policy), "spawn": spawn, "seed": seed, "episodes_per_tunnel": episodes,
              "summary": summary}
    if cfg.out:
        write_eval(Path(cfg.out), result, eps)
    return result, eps


def write_eval(out: Path, result: dict[str, Any], eps: list[Episode]) -> None:
    """eval.json, trajectories.npz and one trajectory figure per tunnel, in ``out``."""
    from bee_sitl.viz import plots

    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "eval.json", result)
    np.savez_compressed(
        out / "trajectories.npz",
        **{f"{e.tunnel}_{i:03d}": e.trajectory for i, e in enumerate(eps)},
        outcomes=np.array([e.outcome for e in eps]), tunnels=np.array([e.tunnel for e in eps]))
    for name in dict.fromkeys(e.tunnel for e in eps):
        mine = [e for e in eps if e.tunnel == name]
        s = result["summary"][name]
        fig = plots.trajectories_figure(
            tunnels.load(name), [(e.trajectory, e.outcome) for e in mine],
            f"{name}: {len(mine)} test episodes, {100 * s['success_rate']:.0f}% success")
        plots.save(fig, out / f"trajectories_{name}.png")
