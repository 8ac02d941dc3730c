"""Training speed: evaluation of 24 episodes, one epoch's breakdown, both recipes' wall time.

Run: python benchmarks/train.py [--epochs N] [--full paper|robust]
- evaluation: 24 deterministic test episodes (4 per tunnel 1-6) of shipped agent 0, batched
  (one policy call per control step for all running envs), with the envs built in the call
  ("cold", as before) and kept from an earlier call ("warm", as training now does); one core;
  target <= 1 s.
- one epoch of each recipe, split into rollout, update and validation: a short run of one
  agent on one core (default 6 epochs; the robust recipe validates every 4th).
- --full RECIPE: `bee-sitl train --recipe RECIPE` itself, four agents on all cores, wall time
  (targets: paper <= 10 min, robust <= 15 min). Takes that long.
"""

from __future__ import annotations

import argparse
import csv
import os
import shutil
import tempfile
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")


def evaluation_seconds() -> tuple[float, float, int]:
    from bee_sitl.learning.checkpoint import default_policy, env_kwargs, load_policy
    from bee_sitl.learning.evaluate import EpisodeRunner, policy_actor

    model, meta = load_policy(default_policy())
    act, names = policy_actor(model), meta["env"]["tunnels"]
    t0 = time.perf_counter()
    runner = EpisodeRunner(env_kwargs(meta))
    eps = runner.run(act, names, 4)
    cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    runner.run(act, names, 4)
    return cold, time.perf_counter() - t0, sum(e.steps for e in eps)


def epoch_breakdown(recipe: str, epochs: int) -> dict[str, float]:
    import torch

    from bee_sitl.learning.train import TrainConfig, train_agent

    torch.set_num_threads(1)
    out = tempfile.mkdtemp(prefix="bee-bench-")
    try:
        start = time.perf_counter()
        train_agent(TrainConfig(recipe=recipe, out=out, agents=1, epochs=epochs), 0)
        wall = time.perf_counter() - start
        with open(os.path.join(out, "agent0", "eval.csv")) as fh:
            rows = list(csv.DictReader(fh))
    finally:
        shutil.rmtree(out, ignore_errors=True)
    n = len(rows)
    return {"wall_per_epoch": wall / epochs,
            "rollout": sum(float(r["rollout_s"]) for r in rows) / n,
            "update": sum(float(r["update_s"]) for r in rows) / n,
            "validation": sum(float(r["validate_s"]) for r in rows) / n,
            "validations_per_epoch": n / epochs}


def full_run(recipe: str) -> float:
    from bee_sitl.learning.train import TrainConfig, train

    out = tempfile.mkdtemp(prefix="bee-bench-")
    try:
        start = time.perf_counter()
        train(TrainConfig(recipe=recipe, out=out))
        return time.perf_counter() - start
    finally:
        shutil.rmtree(out, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--epochs", type=int, default=6)
    ap.add_argument("--full", choices=("paper", "robust"))
    args = ap.parse_args()
    if args.full:
        s = full_run(args.full)
        target = {"paper": 10, "robust": 15}[args.full]
        print(f"train --recipe {args.full}, 4 agents, {os.cpu_count()} cores: {s / 60:.1f} min "
              f"({s:.0f} s)  target <= {target} min: {'ok' if s <= 60 * target else 'ABOVE'}")
        return
    affinity = getattr(os, "sched_setaffinity", None)
    if affinity:
        affinity(0, {min(os.sched_getaffinity(0))})
    cold, warm, steps = evaluation_seconds()
    print(f"evaluation, 24 episodes ({steps} steps), one core: {cold:.2f} s building its envs, "
          f"{warm:.2f} s with them kept  target <= 1 s: {'ok' if warm <= 1 else 'ABOVE'}")
    from bee_sitl.learning.recipes import RECIPES

    for name, r in RECIPES.items():
        n = max(args.epochs, r.validate_every)
        b = epoch_breakdown(name, n)
        per_val = b["validation"] * b["validations_per_epoch"]
        per = b["rollout"] + b["update"] + per_val
        print(f"recipe {name}: one epoch ({r.steps_per_epoch} steps, {r.n_envs} env(s)) "
              f"{per:.2f} s on one core = rollout {b['rollout']:.2f} + update "
              f"{b['update']:.2f} + validation {per_val:.2f} ({b['validation']:.2f} s every "
              f"{r.validate_every}); start-up {n * (b['wall_per_epoch'] - per):.1f} s -> "
              f"4 agents x {r.epochs} epochs on 2 cores ~ {2 * r.epochs * per / 60:.1f} min "
              "(the first epochs' episodes are short: --full measures it)")


if __name__ == "__main__":
    main()
