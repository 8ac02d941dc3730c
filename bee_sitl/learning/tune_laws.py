"""A flow law's parameters by seeded random search, on the training tunnels only.

Each candidate flies the training tunnels (1-6) from their *training* spawn regions with seeds
of its own (``TUNE_SEED``), never the test spawns or the generated benchmark, so the laws are
judged on the same tests as the agents and tuned on nothing those tests use. Candidate 0 is the
law file's current parameters; the rest are drawn uniformly from ``params/search.toml``, and a
refining stage draws more around the best of those. The best (success rate, then mean
progress, then the shorter time to goal) is written back to the law file by
``scripts/tune_laws.py``.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Callable
from typing import Any

import numpy as np

from bee_sitl.laws import LAWS, PARAMS_DIR, law_file, law_meta, load_law
from bee_sitl.learning.actors import Actor
from bee_sitl.learning.checkpoint import env_kwargs
from bee_sitl.learning.evaluate import EpisodeRunner, summarise

TUNE_SEED = 20_000  # episode seeds no test or validation uses


def search_ranges() -> dict[str, tuple[float, float]]:
    data = tomllib.loads((PARAMS_DIR / "search.toml").read_text())
    return {k: (float(lo), float(hi)) for k, (lo, hi) in data["ranges"].items()}


def candidates(law: str, n: int, seed: int = 0, around: dict[str, float] | None = None,
               spread: float = 0.25) -> list[dict[str, float]]:
    """The law file's parameters, then n - 1 draws from the search ranges; with ``around``,
    n draws near those parameters instead (each scaled by U(1 - spread, 1 + spread), kept in
    its range): the refining stage."""
    base = law_meta(f"bee-law:{law}")["params"]
    ranges = {k: v for k, v in search_ranges().items() if k in base}
    rng = np.random.default_rng([TUNE_SEED, seed, 0 if around is None else 1])
    if around is not None:
        return [{**around, **{k: float(np.clip(around[k] * rng.uniform(1 - spread, 1 + spread),
                                               lo, hi)) for k, (lo, hi) in ranges.items()}}
                for _ in range(n)]
    out = [dict(base)]
    for _ in range(n - 1):
        out.append({**base, **{k: float(rng.uniform(lo, hi)) for k, (lo, hi) in ranges.items()}})
    return out


def score(summary: dict[str, dict[str, float]]) -> tuple[float, float, float]:
    a = summary["all"]
    t = a["mean_time_to_goal"]
    return a["success_rate"], a["mean_progress"], -(t if math.isfinite(t) else 1e9)


def tune(law: str, n: int = 32, episodes: int = 4, seed: int = 0, refine: int = 0,
         on_candidate: Callable[[int, dict[str, Any]], None] | None = None
         ) -> list[dict[str, Any]]:
    """Every candidate's parameters and summary, best first: n random ones, then ``refine``
    drawn around the best of those."""
    meta = law_meta(f"bee-law:{law}")
    names = meta["env"]["tunnels"]
    runner = EpisodeRunner(env_kwargs(meta))
    cls, pcls = LAWS[law]
    rows: list[dict[str, Any]] = []
    stage = candidates(law, n, seed)
    i = 0
    while stage:
        params = stage.pop(0)
        net = cls(pcls(**params), None).eval()
        actor = Actor(f"bee-law:{law}#{i}", "law", net, meta)
        summary = summarise(runner.run(actor, names, episodes, seed=TUNE_SEED + seed,
                                       spawn="train"))
        row = {"candidate": i, "params": params, "score": score(summary),
               "summary": summary["all"]}
        rows.append(row)
        if on_candidate:
            on_candidate(i, row)
        i += 1
        if i == n and refine:
            best = max(rows, key=lambda r: r["score"])["params"]
            stage = candidates(law, refine, seed, around=best)
    return sorted(rows, key=lambda r: r["score"], reverse=True)


def write_law(law: str, params: dict[str, float], note: str) -> None:
    """The law file with these parameters (field order kept) and a line saying how."""
    fields = [f.name for f in dataclasses.fields(LAWS[law][1])]
    head = [ln for ln in law_file(law).read_text().splitlines() if ln.startswith("#")
            and not ln.startswith("# tuned:")]
    body = [*head, f"# tuned: {note}", f'law = "{law}"', "", "[params]",
            *(f"{k} = {params[k]:.4g}" for k in fields)]
    law_file(law).write_text("\n".join(body) + "\n")
    load_law(f"bee-law:{law}")  # the file reads back
