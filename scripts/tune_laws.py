"""Tune the flow laws' parameters on the training tunnels (bee_sitl/learning/tune_laws.py)
and write the best into bee_sitl/laws/params/<law>.toml.

Run: python scripts/tune_laws.py [--laws centring,avoidance] [--candidates 48] [--refine 32]
                                 [--episodes 4]
One law per process, in parallel; a table of the five best per law at the end.
"""

from __future__ import annotations

import argparse
import os
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context


def _tune(law: str, n: int, episodes: int, seed: int, refine: int) -> list[dict]:
    import torch

    from bee_sitl.learning.memory import keep_freed_memory
    from bee_sitl.learning.tune_laws import tune

    torch.set_num_threads(1)
    keep_freed_memory()

    def say(i: int, row: dict) -> None:
        s = row["summary"]
        print(f"{law} candidate {i:3d}: success {s['success_rate']:.0%}, progress "
              f"{s['mean_progress']:.1f} m", flush=True)

    return tune(law, n, episodes, seed, refine, on_candidate=say)


def build_parser() -> argparse.ArgumentParser:
    """The options, apart from main() so the docs' command-line reference can read them."""
    ap = argparse.ArgumentParser(prog="tune_laws.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--laws", default="centring,avoidance",
                    help="the laws to tune, comma-separated")
    ap.add_argument("--candidates", type=int, default=48,
                    help="candidates per law in the random stage, the law file's own first")
    ap.add_argument("--episodes", type=int, default=4, help="per training tunnel")
    ap.add_argument("--seed", type=int, default=0, help="draws the candidates and episodes")
    ap.add_argument("--refine", type=int, default=32,
                    help="candidates drawn around the random stage's best")
    ap.add_argument("--dry-run", action="store_true", help="report, do not write the files")
    return ap


def main() -> None:
    from bee_sitl.learning.tune_laws import write_law

    args = build_parser().parse_args()
    laws = [s for s in args.laws.split(",") if s]
    jobs = min(len(laws), os.cpu_count() or 1)
    with ProcessPoolExecutor(jobs, mp_context=get_context("spawn")) as pool:
        results = dict(zip(laws, pool.map(_tune, laws, [args.candidates] * len(laws),
                                          [args.episodes] * len(laws),
                                          [args.seed] * len(laws),
                                          [args.refine] * len(laws)), strict=True))
    for law, rows in results.items():
        print(f"\n{law}: best of {len(rows)} (training tunnels 1-6, training spawns, "
              f"{args.episodes} episodes each)")
        for r in rows[:5]:
            s = r["summary"]
            print(f"  #{r['candidate']:<3d} success {s['success_rate']:.0%}  progress "
                  f"{s['mean_progress']:.1f} m  time {s['mean_time_to_goal']:.1f} s  "
                  + " ".join(f"{k}={v:.3g}" for k, v in r["params"].items()))
        if not args.dry_run:
            best = rows[0]
            write_law(law, best["params"],
                      f"candidate {best['candidate']} of {len(rows)}, python scripts/"
                      f"tune_laws.py --candidates {args.candidates} --episodes "
                      f"{args.episodes} --seed {args.seed} --refine {args.refine}: "
                      f"{best['summary']['success_rate']:.0%} on the training spawns")


if __name__ == "__main__":
    main()
