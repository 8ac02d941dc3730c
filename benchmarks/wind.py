"""Success rate against steady crosswind for the shipped agents, and its figure.

Run: python benchmarks/wind.py [--episodes N] [--speeds 0,0.5,...] [--out figures]
Each shipped agent (both sets: the paper recipe's and the robust recipe's, where shipped) and
each flow law (--laws) flies N test episodes (default 8) on each of tunnels 1-6 in a steady
crosswind (the air moving east, across the tunnel, through JSBSim's atmosphere) of each
speed; prints the table and writes wind_success.png. One core.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

TUNNELS = ("basic", "three", "narrow", "four", "wide", "baffles")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--speeds", default="0,0.5,1,1.5,2,2.5,3")
    ap.add_argument("--out", default="figures")
    ap.add_argument("--laws", default="bee-law:centring,bee-law:avoidance",
                    help="flow laws flown beside the agents (comma-separated; '' for none)")
    args = ap.parse_args()
    affinity = getattr(os, "sched_setaffinity", None)
    if affinity:
        affinity(0, {min(os.sched_getaffinity(0))})

    from bee_sitl.learning.actors import load_actor
    from bee_sitl.learning.checkpoint import AGENT_SETS, env_kwargs, shipped_agents
    from bee_sitl.learning.evaluate import EpisodeRunner, summarise
    from bee_sitl.viz import plots
    from vehicle import Wind

    speeds = [float(s) for s in args.speeds.split(",")]
    rates: dict[str, list[float]] = {}
    policies = [(f"{which} {ckpt.stem}", str(ckpt)) for which in AGENT_SETS
                for ckpt in shipped_agents(which)]
    policies += [(spec, spec) for spec in args.laws.split(",") if spec]
    for label, spec in policies:
        act = load_actor(spec)
        rates[label] = []
        for v in speeds:
            runner = EpisodeRunner({**env_kwargs(act.meta), "wind": Wind(east=v) if v else None})
            s = summarise(runner.run(act, TUNNELS, args.episodes))
            rates[label].append(s["all"]["success_rate"])
            worst = min(s[n]["success_rate"] for n in TUNNELS)
            print(f"{label:<18} crosswind {v:3.1f} m/s: success {s['all']['success_rate']:5.0%}"
                  f" (worst tunnel {worst:4.0%})", flush=True)
    fig = plots.wind_figure(speeds, rates, f"tunnels 1-6, {args.episodes} test episodes each")
    print(f"wrote {plots.save(fig, Path(args.out) / 'wind_success.png')}")


if __name__ == "__main__":
    main()
