"""Do agents slow down where it is tight? Forward speed against clearance, per agent.

Run: python benchmarks/slowing.py [--policy CKPT ...] [--sets robust] [--episodes 8]
                                  [--clearance 0.6,0.9,1.2] [--skip 2] [--jobs 2] [--out DIR]
Every agent of the shipped --sets (default: the robust recipe's) and every --policy checkpoint
(repeatable, e.g. runs/field1/agent*/best.zip) flies N deterministic test episodes (default 8)
on each of tunnels 1-6 and on the five benchmark tunnels that defeat nearly every agent
(bench012, bench032, bench036, bench044, bench049: tight chicanes passable only by slowing
down, docs/experiment.md), as `bee-sitl eval` flies them (the same seeds, shards of 16 on
--jobs processes, still air, no sensing). Each 50 ms step of every trajectory gives a forward
speed (dx/dt) and a clearance: the distance from the vehicle's centre, at the step's midpoint,
to the nearest wall, column or baffle (tunnels.nearest(..., floor=False)); the first --skip
seconds of each episode (default 2 s: the climb from rest to cruise speed at the spawn, slow
wherever the spawn is) are left out. Prints a markdown table, a row per agent and one per
recipe (its agents' steps pooled): mean forward speed in each clearance bin (the share of its
steps there in brackets), success rate on tunnels 1-6 and on the five, and mean time to goal
(successful episodes).
--out DIR writes slowing.png: speed against clearance, one line per agent, a colour per recipe
(the checkpoint's metadata: robust, field, ...). Default run (four robust agents): well under
2 min on 2 cores; measured numbers in docs/benchmarks.md.
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np

HARD = ("bench012", "bench032", "bench036", "bench044", "bench049")
EDGES = (0.6, 0.9, 1.2)  # m: the clearance bins' edges
SKIP = 2.0  # s: each episode's climb from rest to cruise speed, left out


def tunnel_names() -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Tunnels 1-6 by name and the five hard benchmark tunnels by path."""
    import tunnels

    return tunnels.parse_spec("1-6"), tuple(str(tunnels.BENCHMARK_DIR / f"{b}.toml")
                                            for b in HARD)


def label(ckpt: str | Path) -> tuple[str, str]:
    """(recipe, agent) of a checkpoint: its metadata's recipe, its file's stem (or its folder's,
    for runs/X/agentN/best.zip)."""
    from bee_sitl.learning.checkpoint import read_meta

    p = Path(ckpt)
    name = p.parent.name if p.stem in ("best", "last") else p.stem
    return str(read_meta(p).get("recipe", "?")), name


def fly(policies: Sequence[str], names: Sequence[str], episodes: int, jobs: int,
        seed: int = 0) -> list[list[Any]]:
    """Each policy's episodes (``evaluate.Episode``, with trajectories) on ``names``: every
    policy's shards in one pool, each bit for bit its own `bee-sitl eval --tunnel ...`."""
    from bee_sitl.learning.checkpoint import env_kwargs, read_meta
    from bee_sitl.learning.evaluate import gather, run_shards, shard_calls

    calls, owner = [], []
    for i, p in enumerate(policies):
        mine = shard_calls(p, {**env_kwargs(read_meta(p)), "wind": None}, names, episodes,
                           seed)
        calls += mine
        owner += [i] * len(mine)
    parts: list[list[Any]] = [[] for _ in policies]
    for i, part in enumerate(run_shards(calls, jobs)):
        parts[owner[i]].append(part)
    return [gather(p) for p in parts]


def steps(episodes: Sequence[Any], dt: float, skip: float = 0.0
          ) -> tuple[np.ndarray, np.ndarray]:
    """Forward speed (m/s) and clearance (m) of every step of the episodes after the first
    ``skip`` seconds."""
    import tunnels

    cache: dict[str, Any] = {}
    speed, clear = [], []
    for ep in episodes:
        if ep.tunnel not in cache:
            cache[ep.tunnel] = tunnels.load(ep.tunnel)
        t = cache[ep.tunnel]
        traj = np.asarray(ep.trajectory)[round(skip / dt):]
        if len(traj) < 2:
            continue
        speed.append(np.diff(traj[:, 0]) / dt)
        mid = 0.5 * (traj[1:] + traj[:-1])
        clear.append(np.array([tunnels.nearest(t, m, floor=False)[0] for m in mid]))
    if not speed:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(speed), np.concatenate(clear)


def measure(policy: str, episodes: Sequence[Any], easy: Sequence[str],
            edges: Sequence[float], skip: float = SKIP) -> dict[str, Any]:
    """One agent's row: speed and share of steps per clearance bin, success on tunnels 1-6
    and on the hard five, mean time to goal, and its steps' clearances and speeds."""
    from bee_sitl.learning.checkpoint import read_meta

    dt = float(read_meta(policy)["env"]["task"].get("dt", 0.05))
    v, c = steps(episodes, dt, skip)
    bins = np.digitize(c, edges)  # 0: below edges[0], len(edges): above the last
    per = [v[bins == b] for b in range(len(edges) + 1)]
    easy_set = set(easy)
    on_easy = [e for e in episodes if e.tunnel in easy_set]
    on_hard = [e for e in episodes if e.tunnel not in easy_set]
    ok = [e.time for e in episodes if e.outcome == "success"]

    def rate(eps: Sequence[Any]) -> float:
        return sum(e.outcome == "success" for e in eps) / len(eps) if eps else math.nan

    recipe, name = label(policy)
    return {"policy": policy, "recipe": recipe, "agent": name,
            "speed": [float(x.mean()) if len(x) else math.nan for x in per],
            "share": [len(x) / len(v) if len(v) else math.nan for x in per],
            "mean_speed": float(v.mean()) if len(v) else math.nan,
            "success_easy": rate(on_easy), "success_hard": rate(on_hard),
            "success": rate(episodes), "time_to_goal": float(np.mean(ok)) if ok else math.nan,
            "clearance": c, "v": v}


def bin_names(edges: Sequence[float]) -> list[str]:
    return [f"< {edges[0]:g}", *(f"{a:g}–{b:g}" for a, b in itertools.pairwise(edges)),
            f"> {edges[-1]:g}"]


def markdown(rows: Sequence[dict[str, Any]], edges: Sequence[float]) -> str:
    """A row per agent: forward speed (m/s) per clearance bin, the share of its steps there in
    brackets; mean speed, success on tunnels 1-6 and on the hard five, mean time to goal."""
    heads = [f"v, clearance {b} m" for b in bin_names(edges)]
    lines = ["| recipe | agent | " + " | ".join(heads)
             + " | mean v | success 1–6 | success hard 5 | time to goal |",
             "|---|---|" + "---|" * (len(heads) + 4)]

    def pct(x: float) -> str:
        return "–" if math.isnan(x) else f"{100 * x:.0f} %"

    def share(x: float) -> str:
        return "–" if math.isnan(x) else f"{100 * x:.1f} %"

    def num(x: float, unit: str = "") -> str:
        return "–" if math.isnan(x) else f"{x:.2f}{unit}"

    for r in rows:
        cells = [f"{num(v)} ({share(s)})" for v, s in zip(r["speed"], r["share"], strict=True)]
        lines.append(f"| {r['recipe']} | {r['agent']} | " + " | ".join(cells)
                     + f" | {num(r['mean_speed'])} | {pct(r['success_easy'])} | "
                     f"{pct(r['success_hard'])} | {num(r['time_to_goal'], ' s')} |")
    for recipe in dict.fromkeys(r["recipe"] for r in rows):  # each recipe's steps pooled
        mine = [r for r in rows if r["recipe"] == recipe]
        c = np.concatenate([r["clearance"] for r in mine])
        v = np.concatenate([r["v"] for r in mine])
        b = np.digitize(c, edges)
        cells = [f"{num(float(v[b == k].mean()) if (b == k).any() else math.nan)} "
                 f"({share(float((b == k).mean()))})" for k in range(len(edges) + 1)]
        lines.append(f"| **{recipe}** | **all** | " + " | ".join(cells)
                     + f" | {num(float(v.mean()))} | "
                     f"{pct(float(np.mean([r['success_easy'] for r in mine])))} | "
                     f"{pct(float(np.mean([r['success_hard'] for r in mine])))} | "
                     f"{num(float(np.nanmean([r['time_to_goal'] for r in mine])), ' s')} |")
    return "\n".join(lines)


def figure(rows: Sequence[dict[str, Any]], title: str, width: float = 0.1) -> Any:
    """Mean forward speed against clearance (bins of ``width`` m with at least 20 steps), one
    line per agent, one colour per recipe."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 3.8))
    recipes = list(dict.fromkeys(r["recipe"] for r in rows))
    hi = max((float(r["clearance"].max()) for r in rows if len(r["clearance"])), default=2.0)
    grid = np.arange(0.0, min(hi, 2.5) + width, width)
    for i, recipe in enumerate(recipes):
        mine = [r for r in rows if r["recipe"] == recipe]
        for j, r in enumerate(mine):
            b = np.digitize(r["clearance"], grid)
            x, y = [], []
            for k in range(1, len(grid)):
                sel = b == k
                if sel.sum() >= 20:
                    x.append(grid[k - 1] + width / 2)
                    y.append(float(r["v"][sel].mean()))
            ax.plot(x, y, marker="os^Dv<>p"[j % 8], ms=3, lw=1.0, alpha=0.75, color=f"C{i}",
                    label=recipe if j == 0 else None)
    ax.set_xlabel("clearance to the nearest wall, column or baffle, m")
    ax.set_ylabel("mean forward speed dx/dt, m/s")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", action="append", default=[], metavar="CKPT",
                    help="a checkpoint to measure besides the --sets; repeat for several")
    ap.add_argument("--sets", default="robust",
                    help="shipped agent sets, comma-separated ('' for none; default robust)")
    ap.add_argument("--episodes", type=int, default=8, help="test episodes per tunnel")
    ap.add_argument("--clearance", default=",".join(f"{e:g}" for e in EDGES),
                    help="the clearance bins' edges, m, comma-separated, increasing")
    ap.add_argument("--skip", type=float, default=SKIP,
                    help="seconds left out at each episode's start (the climb from rest to "
                         "cruise speed, slow wherever the spawn is)")
    ap.add_argument("--jobs", type=int, default=2, help="processes stepping episodes")
    ap.add_argument("--seed", type=int, default=0, help="the episodes' seed (eval's --seed)")
    ap.add_argument("--out", default=None, help="folder for slowing.png")
    args = ap.parse_args(argv)

    from bee_sitl.learning.checkpoint import AGENT_SETS, shipped_agents

    try:
        edges = [float(e) for e in args.clearance.split(",") if e.strip()]
    except ValueError:
        ap.error(f"--clearance {args.clearance}: numbers, comma-separated")
    if not edges or any(b <= a for a, b in itertools.pairwise(edges)):
        ap.error(f"--clearance {args.clearance}: give increasing edges")
    if args.skip < 0:
        ap.error("--skip: not negative")
    if args.episodes < 1 or args.jobs < 1:
        ap.error("--episodes and --jobs: at least 1")
    policies: list[str] = []
    for s in (s.strip() for s in args.sets.split(",")):
        if not s:
            continue
        if s not in AGENT_SETS:
            ap.error(f"--sets {s}: choose among {', '.join(AGENT_SETS)}")
        if not shipped_agents(s):
            ap.error(f"--sets {s}: no agents shipped in bee_sitl/{AGENT_SETS[s]}/")
        policies += [str(p) for p in shipped_agents(s)]
    policies += [str(p) for p in args.policy]
    if not policies:
        ap.error("no agents: give --sets or --policy")
    try:
        for p in policies:
            label(p)  # each checkpoint's metadata checked before any episode
    except ValueError as exc:
        ap.error(str(exc))
    easy, hard = tunnel_names()
    names = [*easy, *hard]
    print(f"{len(policies)} agents, tunnels 1-6 and {', '.join(HARD)}, {args.episodes} test "
          f"episodes each: {len(policies) * len(names) * args.episodes} episodes on "
          f"{args.jobs} processes", file=sys.stderr, flush=True)
    flown = fly(policies, names, args.episodes, args.jobs, args.seed)
    rows = [measure(p, eps, easy, edges, args.skip) for p, eps in zip(policies, flown, strict=True)]
    print(markdown(rows, edges))
    if args.out:
        from bee_sitl.viz import plots

        title = (f"tunnels 1-6 and {len(HARD)} hard benchmark tunnels, {args.episodes} test "
                 "episodes each")
        print(f"wrote {plots.save(figure(rows, title), Path(args.out) / 'slowing.png')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
