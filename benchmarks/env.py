"""Env throughput and training wall time, one core.

Run: python benchmarks/env.py [--seconds S]
- env steps/s at 80x60 (JSBSim physics + controller + camera + reward), random actions over
  the six training tunnels, episodes reset as they end; target >= 2,000 steps/s.
Training's own figures (epoch breakdown, recipes' wall time) are benchmarks/train.py's.
"""

from __future__ import annotations

import argparse
import os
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=10.0)
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    sps = env_steps_per_second(args.seconds)
    print(f"env 80x60: {sps:7.0f} steps/s ({1e6 / sps:6.1f} us/step)  target >= 2000: "
          f"{'ok' if sps >= 2000 else 'BELOW TARGET'}")


if __name__ == "__main__":
    main()
