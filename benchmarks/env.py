"""Env throughput and training wall time, one core.

Run: python benchmarks/env.py [--seconds S] [--train-epochs N]
- env steps/s at 80x60 (JSBSim physics + controller + camera + reward), random actions over
  the six training tunnels, episodes reset as they end; target >= 2,000 steps/s.
- the wall time of training one agent with the paper's settings for N epochs (default 5),
  with the per-epoch evaluation, and that time scaled to the paper's 100 epochs. The 4-agent
  figure is measured by `bee-sitl train` itself (see README).
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np


def env_steps_per_second(seconds: float) -> float:
    from bee_sitl.env import BeeTunnelEnv

    env = BeeTunnelEnv()
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (4096, 2)).astype(np.float32)
    env.reset(seed=0)
    n, ep, start = 0, 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        _, _, term, trunc, _ = env.step(actions[n % len(actions)])
        n += 1
        if term or trunc:
            ep += 1
            env.reset(seed=ep)
    return n / (time.perf_counter() - start)


def training_seconds(epochs: int) -> float:
    import torch

    from bee_sitl.learning.train import TrainConfig, train_agent

    torch.set_num_threads(1)
    out = tempfile.mkdtemp(prefix="bee-bench-")
    try:
        start = time.perf_counter()
        train_agent(TrainConfig(out=out, agents=1, epochs=epochs), 0)
        return time.perf_counter() - start
    finally:
        shutil.rmtree(out, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--train-epochs", type=int, default=5)
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    sps = env_steps_per_second(args.seconds)
    print(f"env 80x60: {sps:7.0f} steps/s ({1e6 / sps:6.1f} us/step)  target >= 2000: "
          f"{'ok' if sps >= 2000 else 'BELOW TARGET'}")
    if args.train_epochs > 0:
        s = training_seconds(args.train_epochs)
        per = s / args.train_epochs
        print(f"train one agent: {s:6.1f} s for {args.train_epochs} epochs ({per:.2f} s/epoch "
              f"incl. evaluation) -> {100 * per / 60:.1f} min for 100 epochs on one core; "
              f"4 agents on 2 cores ~ {2 * 100 * per / 60:.1f} min")


if __name__ == "__main__":
    main()
