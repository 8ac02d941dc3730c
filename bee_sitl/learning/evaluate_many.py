"""``bee-sitl eval`` of many checkpoints at once (``--policy 'runs/sweep/*/agent*/best.zip'``,
or a comma list): every checkpoint on its tunnels, one table and one CSV, a row per
(checkpoint, tunnel).

The episodes of all checkpoints are cut into the shards a single evaluation runs (16
consecutive episodes of one checkpoint, batched in one ``EpisodeRunner``), and the shards go
to one pool of processes, or with ``--ray`` to Ray tasks: many checkpoints keep every core
busy, and each checkpoint's episodes are bit for bit those of its own ``bee-sitl eval``.
"""

from __future__ import annotations

import csv
import glob
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bee_sitl.learning.evaluate import EvalConfig, eval_plan, run_shards, shards, summarise
from bee_sitl.learning.jobs import backend

__all__ = ["FIELDS", "evaluate_many", "expand_policies", "is_many", "table", "write_csv"]

FIELDS = ["checkpoint", "tunnel", "episodes", "success_rate", "crash_rate",
          "out_of_bounds_rate", "timeout_rate", "mean_progress", "mean_time_to_goal"]


def expand_policies(text: str) -> list[str]:
    """The checkpoints ``--policy`` names: comma-separated, each a path, a glob or a law spec
    (whose own ``,K=V`` parameters stay with it); a glob that matches nothing is an error."""
    from bee_sitl.laws import is_law_spec

    items: list[str] = []
    for part in (p.strip() for p in text.split(",")):
        if "=" in part and items and is_law_spec(items[-1].split(",")[0]):
            items[-1] += "," + part  # bee-law:NAME,K=V
        elif part:
            items.append(part)
    out: list[str] = []
    for item in items:
        if any(c in item for c in "*?["):
            found = sorted(glob.glob(item, recursive=True))
            if not found:
                raise ValueError(f"--policy {item}: no checkpoint matches")
            out += found
        else:
            out.append(item)
    if not out:
        raise ValueError("--policy: give a checkpoint")
    return list(dict.fromkeys(out))


def is_many(cfg: EvalConfig) -> bool:
    """Whether cfg asks for the many-checkpoint table (several policies, or --csv)."""
    return cfg.csv is not None or len(expand_policies(cfg.policy)) > 1


def evaluate_many(cfg: EvalConfig) -> list[dict[str, Any]]:
    """The rows (``FIELDS``) of every checkpoint of cfg.policy on its tunnels, with a progress
    bar; written to cfg.csv if given."""
    from bee_sitl.progress import bar

    if cfg.out:
        raise ValueError("--out writes one checkpoint's figures; for many, give --csv")
    policies = expand_policies(cfg.policy)
    calls, plans = [], []
    for policy in policies:  # each checked (metadata, network) before any episode
        _, names, episodes, kwargs, _ = eval_plan(cfg, policy)
        plans.append((policy, names, episodes))
        calls += [(policy, kwargs, list(names), episodes, cfg.seed, cfg.spawn, s)
                  for s in shards(len(names) * episodes)]
    owner = [c[0] for c in calls]
    done: dict[str, list[Any]] = {p: [] for p in policies}
    jobs = cfg.jobs or min(os.cpu_count() or 1, len(calls))
    with backend(cfg.ray, cfg.jobs), bar(sum(len(n) * e for _, n, e in plans), "eval", "ep",
                                leave=False) as b:
        def progress(i: int, part: list[Any]) -> None:
            done[owner[i]] += part
            b.update(len(part))

        run_shards(calls, jobs, cfg.ray, progress)
    rows = []
    for policy, names, _ in plans:
        summary = summarise([ep for _, ep in sorted(done[policy], key=lambda d: d[0])])
        for name in names:
            s = summary[name]
            rows.append({"checkpoint": policy, "tunnel": Path(name).stem,
                         **{k: s[k] for k in FIELDS[2:]}})
    if cfg.csv:
        write_csv(Path(cfg.csv), rows)
    return rows


def write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> Path:
    """The rows as CSV (rates to 4 places; no time to goal without a success: empty)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if math.isnan(v) else round(v, 4)) if isinstance(v, float)
                        else v for k, v in r.items()})
    return path


def table(rows: Sequence[dict[str, Any]]) -> str:
    """One line per (checkpoint, tunnel): outcome rates and mean progress."""
    width = max([10, *(len(r["checkpoint"]) for r in rows)])
    head = f"{'checkpoint':<{width}}  {'tunnel':<10}{'n':>4}  {'success':>8}{'crash':>7}" \
           f"{'oob':>6}{'timeout':>8}{'prog m':>7}"
    lines = [head, "-" * len(head)]
    for r in rows:
        pct = {k: f"{100 * r[k]:.0f}%" for k in FIELDS[3:7]}
        lines.append(f"{r['checkpoint']:<{width}}  {r['tunnel']:<10}{r['episodes']:>4}  "
                     f"{pct['success_rate']:>8}{pct['crash_rate']:>7}"
                     f"{pct['out_of_bounds_rate']:>6}{pct['timeout_rate']:>8}"
                     f"{r['mean_progress']:>7.2f}")
    return "\n".join(lines)
