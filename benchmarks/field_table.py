"""The field agents' table: every condition the field targets name, per agent, checked.

Run: python benchmarks/field_table.py [--policy A.zip --policy B.zip ...] [--set field]
                                     [--episodes 32] [--generated 64] [--out figures]

Each checkpoint flies, on the test spawns with the evaluation's seeds (``bee-sitl eval``'s):
tunnels 1-6 in still air (``--episodes`` each), the committed generated benchmark (2 each),
tunnels 1-6 with the actions 100 ms and 150 ms late, in a steady 1 m/s crosswind, and on flow
estimated from pictures. Prints a markdown table with each target met or not (issue 26: each
agent >= 95 % on every one of tunnels 1-6, >= 92 % on the benchmark, >= 90 % at 100 ms and
>= 80 % at 150 ms, >= 90 % in the crosswind, >= 85 % on image flow) and writes
``field_table.csv`` and ``field_table.json`` to ``--out``. Both cores (``--jobs``).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run by path from anywhere, like the other benchmarks
    sys.path.insert(0, str(ROOT))
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

TUNNELS = ("basic", "three", "narrow", "four", "wide", "baffles")
# (column, the eval options it flies with, target): the conditions of the field targets, in
# the table's order; each is what `bee-sitl eval` flies for those options (``eval_plan``)
CONDITIONS: list[tuple[str, dict[str, Any], float]] = [
    ("still", {}, 0.95),  # target on every tunnel, not the mean
    ("benchmark", {"generated": True}, 0.92),
    ("latency 100 ms", {"sensing": {"latency_ms": 100.0}}, 0.90),
    ("latency 150 ms", {"sensing": {"latency_ms": 150.0}}, 0.80),
    ("crosswind 1 m/s", {"wind": (0.0, 1.0)}, 0.90),
    ("image flow", {"flow_source": "image"}, 0.85),
]


def evaluate(policy: str, episodes: int, generated: int, jobs: int) -> dict[str, Any]:
    """Every condition for one checkpoint: success over all its episodes, per tunnel too."""
    from bee_sitl.config import STILL_AIR
    from bee_sitl.learning.eval_command import EvalConfig, eval_plan
    from bee_sitl.learning.evaluate import run_parallel, summarise

    out: dict[str, Any] = {}
    for name, cond, _ in CONDITIONS:
        cfg = EvalConfig(policy=policy, tunnel=None if cond.get("generated") else ",".join(TUNNELS),
                         generated=generated if cond.get("generated") else None,
                         episodes=None if cond.get("generated") else episodes,
                         wind=cond.get("wind", STILL_AIR), flow_source=cond.get("flow_source"))
        _, names, n, kw, _ = eval_plan(cfg, policy)
        t0 = time.perf_counter()
        eps = run_parallel(policy, names, n, seed=0, env_kwargs=kw, spawn="test", jobs=jobs,
                           sensing=cond.get("sensing"))
        s = summarise(eps)
        out[name] = {"success": s["all"]["success_rate"], "episodes": len(eps),
                     "crash": s["all"]["crash_rate"],
                     "time_to_goal": s["all"]["mean_time_to_goal"]}
        if not cond.get("generated"):
            out[name]["tunnels"] = {t: s[t]["success_rate"] for t in TUNNELS}
        print(f"  {Path(policy).parent.name}/{Path(policy).stem} {name}: "
              f"{out[name]['success']:.1%} ({time.perf_counter() - t0:.0f} s)", flush=True)
    return out


def met(res: dict[str, Any]) -> dict[str, bool]:
    """Each target, met or not (the still-air one on every tunnel)."""
    ok = {}
    for name, _, target in CONDITIONS:
        r = res[name]
        ok[name] = (min(r["tunnels"].values()) if name == "still" else r["success"]) >= target
    return ok


def markdown(results: dict[str, dict[str, Any]]) -> str:
    head = ["agent", *TUNNELS, "benchmark", "1-6 at 100 ms", "1-6 at 150 ms",
            "1-6 in 1 m/s crosswind", "1-6 on image flow", "targets met"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label, res in results.items():
        ok = met(res)

        def pct(name: str, ok: dict[str, bool] = ok, res: dict[str, Any] = res) -> str:
            r = res[name]
            worst = f" (worst {min(r['tunnels'].values()):.0%})" if "tunnels" in r else ""
            return f"{r['success']:.0%}{worst}" + ("" if ok[name] else " ✗")

        still = [f"{res['still']['tunnels'][t]:.0%}"
                 + ("" if res["still"]["tunnels"][t] >= 0.95 else " ✗") for t in TUNNELS]
        cells = [label, *still, *(pct(n) for n, _, _ in CONDITIONS[1:]),
                 f"{sum(ok.values())} of {len(ok)}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", action="append", default=[],
                    help="a checkpoint (repeatable; default: the shipped --set)")
    ap.add_argument("--set", default="field", help="the shipped set flown without --policy")
    ap.add_argument("--episodes", type=int, default=32, help="test episodes per tunnel")
    ap.add_argument("--generated", type=int, default=64, help="benchmark tunnels (2 each)")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", default="figures")
    args = ap.parse_args()

    from bee_sitl.learning.checkpoint import shipped_agents

    policies = args.policy or [str(p) for p in shipped_agents(args.set)]
    if not policies:
        ap.error(f"no shipped {args.set} agents in this install; give --policy A.zip ...")
    results: dict[str, dict[str, Any]] = {}
    t0 = time.perf_counter()
    for p in policies:
        label = f"{Path(p).parent.name}/{Path(p).stem}"
        results[label] = evaluate(p, args.episodes, args.generated, args.jobs)
    print(markdown(results))
    verdict = {label: met(r) for label, r in results.items()}
    every = all(all(v.values()) for v in verdict.values())
    print(f"every agent meets every target: {'yes' if every else 'no'} "
          f"({time.perf_counter() - t0:.0f} s)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "field_table.json").write_text(json.dumps(
        {"episodes_per_tunnel": args.episodes, "generated": args.generated,
         "results": results, "met": verdict, "every_target_met": every}, indent=2))
    with (out / "field_table.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["agent", "condition", "tunnel", "success"])
        for label, res in results.items():
            for name, r in res.items():
                w.writerow([label, name, "all", round(r["success"], 4)])
                for t, v in r.get("tunnels", {}).items():
                    w.writerow([label, name, t, round(v, 4)])
    print(f"wrote {out / 'field_table.json'}, {out / 'field_table.csv'}")


if __name__ == "__main__":
    main()
