"""Training speed: evaluation of 24 episodes, one epoch's breakdown, both recipes' wall time.

Run: python benchmarks/train.py [--epochs N] [--full paper|robust]
- evaluation: 24 deterministic test episodes (4 per tunnel 1-6) of shipped agent 0, batched
  (one policy call per control step for all running envs), with the envs built in the call
  ("cold", as before) and kept from an earlier call ("warm", as training now does); one core;
  target <= 1 s.
- one env step's floor: the airframe's control period (13 JSBSim steps + controller) and
  the camera's ray cast, which every rollout and validation step pays.
- one epoch of each recipe, split into rollout, update and validation: a short run of one
  agent on one core (default 6 epochs; the robust recipe's run covers one validation), and
  for the paper recipe the floor its steps and measured update put under 4 agents' wall.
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
    from bee_sitl.learning.actors import model_actor
    from bee_sitl.learning.checkpoint import default_policy, env_kwargs, load_policy
    from bee_sitl.learning.evaluate import EpisodeRunner

    model, meta = load_policy(default_policy())
    act, names = model_actor(model), meta["env"]["tunnels"]
    t0 = time.perf_counter()
    runner = EpisodeRunner(env_kwargs(meta))
    eps = runner.run(act, names, 4)
    cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    runner.run(act, names, 4)
    return cold, time.perf_counter() - t0, sum(e.steps for e in eps)


def step_floor(n: int = 2000) -> tuple[float, float]:
    """Seconds per env step that no training or evaluation code can avoid: the airframe's
    control period (13 JSBSim steps and the controller: ``Quadrotor.advance``) and the
    camera's ray cast (``Scene.observe``), hovering in tunnel 1."""
    import numpy as np

    from bee_sitl.env import BeeTunnelEnv

    env = BeeTunnelEnv(tunnels="basic")
    env.reset(seed=0)
    quad, scene = env.quad, env.scene
    obs = np.empty(env.camera.obs_shape, np.float32)
    height = env.tunnel.flight_height
    t0 = time.perf_counter()
    for _ in range(n):
        quad.set_velocity_target((0.0, 0.0), height, frame="ned", yaw=0.0)
        quad.advance(env.task.dt)
    t1 = time.perf_counter()
    for _ in range(n):
        scene.observe(obs)
    return (t1 - t0) / n, (time.perf_counter() - t1) / n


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
    physics, camera = step_floor()
    print(f"one env step's floor: {1e6 * physics:.0f} us airframe (13 JSBSim steps + "
          f"controller) + {1e6 * camera:.0f} us ray cast = {1e6 * (physics + camera):.0f} us; "
          f"24 episodes of {steps} steps >= {steps * (physics + camera):.2f} s on one core")
    from bee_sitl.learning.recipes import RECIPES

    for name, r in RECIPES.items():
        n = max(args.epochs, r.validate_every)
        b = epoch_breakdown(name, n)
        validated = sum(map(r.validates, range(1, r.epochs + 1)))  # the recipe's, not this run's
        per_val = b["validation"] * validated / r.epochs
        per = b["rollout"] + b["update"] + per_val
        ran = b["rollout"] + b["update"] + b["validation"] * b["validations_per_epoch"]
        print(f"recipe {name}: one epoch ({r.steps_per_epoch} steps, {r.n_envs} env(s)) "
              f"{per:.2f} s on one core = rollout {b['rollout']:.2f} + update "
              f"{b['update']:.2f} + validation {per_val:.2f} ({b['validation']:.2f} s, "
              f"{validated} times in {r.epochs}); start-up "
              f"{n * (b['wall_per_epoch'] - ran):.1f} s -> 4 agents x {r.epochs} epochs on 2 "
              f"cores ~ {2 * r.epochs * per / 60:.1f} min (the first epochs' episodes are "
              "short: --full measures it)")
        if name == "paper":  # what 4 agents x 100 epochs cost with nothing but the env
            floor = (r.steps_per_epoch + steps) * (physics + camera) + b["update"]
            print(f"  its floor: ({r.steps_per_epoch} rollout + {steps} validation steps) x "
                  f"{1e6 * (physics + camera):.0f} us + the update {b['update']:.2f} s = "
                  f"{floor:.2f} s an epoch -> {2 * r.epochs * floor / 60:.1f} min for 4 agents "
                  "on 2 cores, with no policy forward and no Python around the env")


if __name__ == "__main__":
    main()
