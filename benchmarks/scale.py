"""Past one machine: training throughput on the local process pool and on Ray; vehicles
through a Zenoh router (benchmarks/scale_vehicles.py, when it is there).

Run: python benchmarks/scale.py [--part train|vehicles|all] [--agents 4] [--epochs 3]
                                [--steps 256] [--workers 1,2]
- train: ``bee-sitl train``'s ``train()`` on one small workload (default 4 agents x 3 epochs
  of the paper recipe at 256 steps an epoch, each validated as the recipe does), in a fresh
  temporary run folder each time: on the local pool (``--jobs N``) and on a local Ray instance
  with N workers (``ray.init(num_cpus=N)`` on 127.0.0.1, started before the clock runs; its
  start is timed apart). Prints agent-epochs per minute and Ray's overhead against the local
  pool of as many workers. Needs ``pip install bee-sitl[cluster]`` for the Ray rows.
- vehicles: ``main`` of benchmarks/scale_vehicles.py (another benchmark's; the options this
  one does not know are passed on to it).
On a shared machine the figures move with the other load: run it on a quiet one.
"""

from __future__ import annotations

import argparse
import importlib.util
import inspect
import os
import tempfile
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

VEHICLES = Path(__file__).with_name("scale_vehicles.py")


def train_seconds(args: argparse.Namespace, workers: int, ray: bool) -> tuple[float, float]:
    """(training wall s, Ray's start s) of the workload on ``workers`` processes or workers."""
    from bee_sitl.learning.train import TrainConfig, train

    with tempfile.TemporaryDirectory(prefix="bee-scale-") as tmp:
        cfg = TrainConfig(recipe="paper", out=str(Path(tmp) / "run"), agents=args.agents,
                          epochs=args.epochs, steps_per_epoch=args.steps, jobs=workers,
                          ray="auto" if ray else None)
        if not ray:
            t0 = time.perf_counter()
            train(cfg)
            return time.perf_counter() - t0, 0.0
        from bee_sitl.learning.cluster import session

        t0 = time.perf_counter()
        with session("local", num_cpus=workers):  # train() joins it ("auto")
            t1 = time.perf_counter()
            train(cfg)
            t2 = time.perf_counter()
        return t2 - t1, t1 - t0


def part_train(args: argparse.Namespace) -> list[dict[str, Any]]:
    work = args.agents * args.epochs
    print(f"training: {args.agents} agents x {args.epochs} epochs of the paper recipe at "
          f"{args.steps} steps/epoch ({work} agent-epochs), {os.cpu_count()} cores")
    backends = [False, True]
    if importlib.util.find_spec("ray") is None:
        print("  (ray not installed: pip install 'bee-sitl[cluster]' for the Ray rows)")
        backends = [False]
    rows = []
    for n in args.workers:
        for on_ray in backends:
            wall, start = train_seconds(args, n, on_ray)
            rows.append({"backend": "ray" if on_ray else "local", "workers": n,
                         "wall_s": wall, "start_s": start, "per_min": work / wall * 60.0})
    print(f"{'backend':<8}{'workers':>8}{'wall s':>9}{'agent-epochs/min':>18}"
          f"{'overhead':>10}{'ray start s':>13}")
    for r in rows:
        local = next(x for x in rows if x["backend"] == "local" and x["workers"] == r["workers"])
        over = f"{100 * (r['wall_s'] / local['wall_s'] - 1):+.1f}%" if r["backend"] == "ray" \
            else ""
        start = f"{r['start_s']:.1f}" if r["backend"] == "ray" else ""
        print(f"{r['backend']:<8}{r['workers']:>8}{r['wall_s']:>9.1f}{r['per_min']:>18.1f}"
              f"{over:>10}{start:>13}")
    return rows


def part_vehicles(rest: list[str], asked: bool) -> int:
    """benchmarks/scale_vehicles.py's ``main`` (with ``rest`` if it takes arguments)."""
    if not VEHICLES.is_file():
        print(f"vehicles: {VEHICLES.name} is not here; "
              + ("nothing to run" if asked else "skipped"))
        return 2 if asked else 0
    spec = importlib.util.spec_from_file_location("scale_vehicles", VEHICLES)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    run = module.main  # given the options this script does not know (never our sys.argv)
    result = run(rest) if inspect.signature(run).parameters else run()
    return result if isinstance(result, int) else 0  # an exit status, or its figures


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--part", choices=("train", "vehicles", "all"), default="all")
    ap.add_argument("--agents", type=int, default=4)
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--steps", type=int, default=256, help="steps per epoch")
    ap.add_argument("--workers", type=lambda s: [int(v) for v in s.split(",")],
                    default=[1, 2], help="worker counts to measure, e.g. 1,2")
    args, rest = ap.parse_known_args()
    if rest and args.part == "train":
        ap.error(f"unrecognized arguments: {' '.join(rest)}")
    code = 0
    if args.part in ("train", "all"):
        part_train(args)
    if args.part in ("vehicles", "all"):
        code = part_vehicles(rest, asked=args.part == "vehicles")
    return code


if __name__ == "__main__":
    raise SystemExit(main())
