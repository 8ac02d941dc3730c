"""Success rate against latency for the shipped agents, and its figure.

Run: python benchmarks/latency.py [--episodes 32] [--latency 0,50,100,150] [--sets paper,robust]
                                  [--flow-source image] [--jobs 2] [--out DIR]
Every agent of every shipped set present (paper, robust, image, and field where
bee_sitl/agents/field/ exists; --sets picks some) flies N test episodes (default 32) on each
of tunnels 1-6 at each latency: its actions applied that many ms after the frame they answer
(bee_sitl/sensing.py), the same episodes at every delay. The episodes run as `bee-sitl eval
--latency` runs them, in shards on --jobs processes (default 2). Prints a markdown table (a
row per agent, a column per latency, and a row per set with its agents' min-max); with --out
also writes latency_success.png (success against latency, one line per agent, one colour per
set) and latency_success.csv. --flow-source image flies every agent on flow estimated from
pictures instead of the flow it was trained on.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

TUNNELS = ("basic", "three", "narrow", "four", "wide", "baffles")
CSV_FIELDS = ["set", "agent", "latency_ms", "episodes", "success_rate", "crash_rate",
              "timeout_rate", *(f"success_{t}" for t in TUNNELS)]


def agents(sets: Sequence[str]) -> list[tuple[str, Path]]:
    """(set, checkpoint) of each agent of ``sets`` (``checkpoint.AGENT_SETS``) in this install."""
    from bee_sitl.learning.checkpoint import shipped_agents

    return [(which, ckpt) for which in sets for ckpt in shipped_agents(which)]


def measure(policies: Sequence[tuple[str, Path]], latencies: Sequence[float], episodes: int,
            flow_source: str | None, jobs: int) -> list[dict[str, Any]]:
    """One row (``CSV_FIELDS``) per agent and latency: ``bee-sitl eval --latency``'s rows of
    every agent in one pool, summed over tunnels 1-6."""
    from bee_sitl.learning.eval_command import EvalConfig
    from bee_sitl.learning.evaluate_many import evaluate_many

    cfg = EvalConfig(policy=",".join(str(p) for _, p in policies), tunnel=",".join(TUNNELS),
                     episodes=episodes, latency=tuple(latencies), flow_source=flow_source,
                     jobs=jobs)
    by: dict[tuple[str, float], dict[str, dict[str, Any]]] = {}
    for r in evaluate_many(cfg):
        by.setdefault((r["checkpoint"], r["latency_ms"]), {})[r["tunnel"]] = r
    rows = []
    for which, ckpt in policies:
        for ms in latencies:
            per = by[(str(ckpt), float(ms))]
            n = sum(per[t]["episodes"] for t in TUNNELS)

            def rate(key: str, per: dict = per, n: int = n) -> float:
                return sum(per[t][key] * per[t]["episodes"] for t in TUNNELS) / n

            rows.append({"set": which, "agent": ckpt.stem, "latency_ms": float(ms),
                         "episodes": n, "success_rate": rate("success_rate"),
                         "crash_rate": rate("crash_rate"), "timeout_rate": rate("timeout_rate"),
                         **{f"success_{t}": per[t]["success_rate"] for t in TUNNELS}})
    return rows


def pct(v: float) -> str:
    """A rate as the docs' tables write it: '83 %'."""
    return f"{100 * v:.0f} %"


def markdown(rows: Sequence[dict[str, Any]], latencies: Sequence[float]) -> str:
    """A row per agent (success over tunnels 1-6 at each latency), each set closed by a row of
    its agents' min-max."""
    lines = ["| set | agent | " + " | ".join(f"{ms:g} ms" for ms in latencies) + " |",
             "|---|---|" + "---|" * len(latencies)]
    sets = list(dict.fromkeys(r["set"] for r in rows))
    for which in sets:
        mine = [r for r in rows if r["set"] == which]
        for agent in dict.fromkeys(r["agent"] for r in mine):
            cells = [next(r for r in mine if r["agent"] == agent and r["latency_ms"] == ms)
                     for ms in latencies]
            lines.append(f"| {which} | {agent} | "
                         + " | ".join(pct(c["success_rate"]) for c in cells) + " |")
        spans = []
        for ms in latencies:
            rates = [r["success_rate"] for r in mine if r["latency_ms"] == ms]
            lo, hi = min(rates), max(rates)
            spans.append(pct(lo) if lo == hi else f"{100 * lo:.0f}–{100 * hi:.0f} %")
        lines.append(f"| **{which}** | **min–max** | " + " | ".join(spans) + " |")
    return "\n".join(lines)


def write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> Path:
    """The rows (``CSV_FIELDS``), rates to 4 places: for docs/field.md's numbers."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: round(v, 4) if isinstance(v, float) else v for k, v in r.items()})
    return path


def figure(rows: Sequence[dict[str, Any]], latencies: Sequence[float], title: str) -> Any:
    """Success against latency: one line per agent, one colour per set (its legend entry)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 3.8))
    sets = list(dict.fromkeys(r["set"] for r in rows))
    # agents of equal rates would hide each other: each set a little aside, each agent a marker
    step = 0.006 * (max(latencies) - min(latencies) or 1.0)
    for i, which in enumerate(sets):
        mine = [r for r in rows if r["set"] == which]
        x = [ms + (i - (len(sets) - 1) / 2) * step for ms in latencies]
        for j, agent in enumerate(dict.fromkeys(r["agent"] for r in mine)):
            y = [next(r["success_rate"] for r in mine
                      if r["agent"] == agent and r["latency_ms"] == ms) for ms in latencies]
            ax.plot(x, y, marker="os^Dv<>p"[j % 8], ms=4, lw=1.0, alpha=0.75, color=f"C{i}",
                    label=which if j == 0 else None)
    ax.set_ylim(-0.03, 1.03)
    ax.set_xlabel("latency, ms (action applied after the frame it answers)")
    ax.set_ylabel("success rate, tunnels 1-6")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=32, help="test episodes per tunnel")
    ap.add_argument("--latency", default="0,50,100,150", help="delays, ms, comma-separated")
    ap.add_argument("--sets", default=None,
                    help="agent sets, comma-separated (default: every set shipped here)")
    ap.add_argument("--flow-source", choices=("geometric", "image"), default=None,
                    help="fly every agent on this flow (default: each agent's own)")
    ap.add_argument("--jobs", type=int, default=2, help="processes stepping episodes")
    ap.add_argument("--out", default=None,
                    help="folder for latency_success.png and latency_success.csv")
    args = ap.parse_args(argv)

    from bee_sitl.learning.checkpoint import AGENT_SETS, shipped_agents
    from bee_sitl.learning.eval_command import parse_latencies

    try:
        latencies = parse_latencies(args.latency)
    except ValueError as exc:
        ap.error(str(exc))
    if args.episodes < 1 or args.jobs < 1:
        ap.error("--episodes and --jobs: at least 1")
    if args.sets is None:
        sets = [s for s in AGENT_SETS if shipped_agents(s)]
    else:
        sets = [s.strip() for s in args.sets.split(",") if s.strip()]
        for s in sets:
            if s not in AGENT_SETS:
                ap.error(f"--sets {s}: choose among {', '.join(AGENT_SETS)}")
            if not shipped_agents(s):
                ap.error(f"--sets {s}: no agents shipped in bee_sitl/{AGENT_SETS[s]}/")
    policies = agents(sets)
    if not policies:
        ap.error("no shipped agents in this install")
    flow = f", {args.flow_source} flow" if args.flow_source else ""
    print(f"{len(policies)} agents ({', '.join(sets)}), tunnels 1-6, {args.episodes} test "
          f"episodes each, latency {', '.join(f'{ms:g}' for ms in latencies)} ms{flow}: "
          f"{len(policies) * len(latencies) * len(TUNNELS) * args.episodes} episodes on "
          f"{args.jobs} processes", file=sys.stderr, flush=True)
    rows = measure(policies, latencies, args.episodes, args.flow_source, args.jobs)
    print(markdown(rows, latencies))
    if args.out:
        from bee_sitl.viz import plots

        out = Path(args.out)
        title = f"tunnels 1-6, {args.episodes} test episodes each{flow}"
        print(f"wrote {plots.save(figure(rows, latencies, title), out / 'latency_success.png')}"
              f", {write_csv(out / 'latency_success.csv', rows)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
