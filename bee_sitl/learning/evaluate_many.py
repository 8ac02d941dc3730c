"""``bee-sitl eval`` of many checkpoints at once (``--policy 'runs/sweep/*/agent*/best.zip'``,
or a comma list): every checkpoint on its tunnels, one table and one CSV, a row per
(checkpoint, tunnel).

The episodes of all checkpoints are cut into the shards a single evaluation runs (16
consecutive episodes of one checkpoint, batched in one ``EpisodeRunner``), and the shards go
to one pool of processes, or with ``--ray`` to Ray tasks: many checkpoints keep every core
busy, and each checkpoint's episodes are bit for bit those of its own ``bee-sitl eval``.
With ``--latency 0,50,...`` each checkpoint runs once per delay (the same episodes), and the
rows and the CSV get a ``latency_ms`` column after the checkpoint.
"""

from __future__ import annotations

import csv
import glob
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bee_sitl.learning.eval_command import EvalConfig, eval_plan, ms_label, sensing_rows
from bee_sitl.learning.evaluate import gather, run_shards, shard_calls, summarise
from bee_sitl.learning.jobs import backend

__all__ = ["FIELDS", "LATENCY_FIELDS", "evaluate_many", "expand_policies", "is_many", "table",
           "write_csv"]

FIELDS = ["checkpoint", "tunnel", "episodes", "success_rate", "crash_rate",
          "out_of_bounds_rate", "timeout_rate", "mean_progress", "mean_time_to_goal"]
LATENCY_FIELDS = [FIELDS[0], "latency_ms", *FIELDS[1:]]  # with --latency: a row per delay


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
    """The rows (``FIELDS``, or ``LATENCY_FIELDS`` with cfg.latency: one per delay too) of
    every checkpoint of cfg.policy on its tunnels, with a progress bar; written to cfg.csv if
    given."""
    from bee_sitl.progress import bar

    if cfg.out:
        raise ValueError("--out writes one checkpoint's figures; for many, give --csv")
    policies = expand_policies(cfg.policy)
    conditions = sensing_rows(cfg)
    calls: list[tuple] = []
    owner: list[int] = []  # the plan of each call
    plans = []  # (policy, latency, tunnels, episodes)
    for policy in policies:  # each checked (metadata, network) before any episode
        _, names, episodes, kwargs, _ = eval_plan(cfg, policy)
        for ms, sensing in conditions:
            mine = shard_calls(policy, kwargs, names, episodes, cfg.seed, cfg.spawn, sensing)
            owner += [len(plans)] * len(mine)
            calls += mine
            plans.append((policy, ms, names, episodes))
    done: list[list[Any]] = [[] for _ in plans]
    jobs = cfg.jobs or min(os.cpu_count() or 1, len(calls))
    with backend(cfg.ray, cfg.jobs), bar(sum(len(n) * e for _, _, n, e in plans), "eval", "ep",
                                leave=False) as b:
        def progress(i: int, part: list[Any]) -> None:
            done[owner[i]].append(part)
            b.update(len(part))

        run_shards(calls, jobs, cfg.ray, progress)
    rows = []
    for (policy, ms, names, _), parts in zip(plans, done, strict=True):
        summary = summarise(gather(parts))
        for name in names:
            s = summary[name]
            latency = {} if ms is None else {"latency_ms": ms}
            rows.append({"checkpoint": policy, **latency, "tunnel": Path(name).stem,
                         **{k: s[k] for k in FIELDS[2:]}})
    if cfg.csv:
        write_csv(Path(cfg.csv), rows)
    return rows


def write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> Path:
    """The rows as CSV (rates to 4 places; no time to goal without a success: empty); with a
    ``latency_ms`` column when the rows have one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fields = LATENCY_FIELDS if rows and "latency_ms" in rows[0] else FIELDS
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if math.isnan(v) else round(v, 4)) if isinstance(v, float)
                        else v for k, v in r.items()})
    return path


def table(rows: Sequence[dict[str, Any]]) -> str:
    """One line per (checkpoint, tunnel), or per (checkpoint, latency, tunnel): outcome rates
    and mean progress."""
    width = max([10, *(len(r["checkpoint"]) for r in rows)])
    latency = bool(rows) and "latency_ms" in rows[0]
    lat_head = f"{'latency':<9}" if latency else ""
    head = f"{'checkpoint':<{width}}  {lat_head}{'tunnel':<10}{'n':>4}  {'success':>8}" \
           f"{'crash':>7}{'oob':>6}{'timeout':>8}{'prog m':>7}"
    lines = [head, "-" * len(head)]
    for r in rows:
        pct = {k: f"{100 * r[k]:.0f}%" for k in FIELDS[3:7]}
        lat = f"{ms_label(r['latency_ms']):<9}" if latency else ""
        lines.append(f"{r['checkpoint']:<{width}}  {lat}{r['tunnel']:<10}{r['episodes']:>4}  "
                     f"{pct['success_rate']:>8}{pct['crash_rate']:>7}"
                     f"{pct['out_of_bounds_rate']:>6}{pct['timeout_rate']:>8}"
                     f"{r['mean_progress']:>7.2f}")
    return "\n".join(lines)
