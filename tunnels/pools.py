"""Sets of generated tunnels, disjoint by seed: training, validation and the fixed benchmark.

Each set draws tunnel i from ``np.random.SeedSequence([SET_SEED, i])`` with its own
``SET_SEED``, so no tunnel of one set can be drawn by another. The benchmark set is committed
as files (``tunnels/benchmark/``) so a change to the generator cannot silently change what
agents are judged on; training and validation tunnels are drawn when a run starts and saved
in its folder.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .generator import generate, save
from .loader import TUNNEL_DIR

BENCHMARK_DIR = TUNNEL_DIR / "benchmark"
BENCHMARK_SEED = 7_000_001
TRAINING_SEED = 7_000_002
VALIDATION_SEED = 7_000_003
BENCHMARK_SIZE = 64

# What the benchmark draws: the generator's defaults (2-4 columns, 3-7 m wide), with a
# baffle in some. The robust recipe trains on a wider distribution (bee_sitl.learning.recipes).
BENCHMARK_OPTIONS: dict[str, Any] = {"n_baffles": (0, 1)}


def draw(set_seed: int, index: int, prefix: str, **options: Any) -> Any:
    """Tunnel ``index`` of the set seeded ``set_seed``, named ``{prefix}{index:03d}``."""
    rng = np.random.default_rng(np.random.SeedSequence([set_seed, index]))
    return generate(rng, name=f"{prefix}{index:03d}", **options)


def _write(path: Path, set_seed: int, index: int, prefix: str, options: dict[str, Any]) -> None:
    tmp = path.with_suffix(".tmp")
    save(draw(set_seed, index, prefix, **options), tmp)
    tmp.replace(path)  # whole or absent: an interrupted run redraws it


def write_set(folder: Path, set_seed: int, count: int, prefix: str, jobs: int = 1,
              **options: Any) -> list[Path]:
    """Draw ``count`` tunnels into ``folder`` as TOML (kept if already there), on ``jobs``
    processes; their paths, in order."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / f"{prefix}{i:03d}.toml" for i in range(count)]
    todo = [(p, i) for i, p in enumerate(paths) if not p.is_file()]
    if jobs > 1 and len(todo) > jobs:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn")) as pool:
            for f in [pool.submit(_write, p, set_seed, i, prefix, options) for p, i in todo]:
                f.result()
    else:
        for p, i in todo:
            _write(p, set_seed, i, prefix, options)
    return paths


def benchmark(count: int | None = None) -> list[Path]:
    """The first ``count`` (default all) tunnels of the committed benchmark set."""
    paths = sorted(BENCHMARK_DIR.glob("bench*.toml"))
    if count is not None:
        if not 1 <= count <= len(paths):
            raise ValueError(f"--generated {count}: the benchmark set has {len(paths)} "
                             f"tunnels ({BENCHMARK_DIR}); ask for 1 to {len(paths)}")
        paths = paths[:count]
    return paths
