"""A sweep's summary: one row per point (its swept values, each agent's validation success at
its best.zip and their mean, epochs done, wall time), printed, as summary.csv and as
summary.png (success against the first swept option, a line per value of the others).

Read from the run folders only (best.json, last.json), so a summary of a sweep that was
interrupted, or trained elsewhere, is the same table.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bee_sitl.learning.train import done_epochs

__all__ = ["success_by", "summary_rows", "swept_keys", "table", "text", "write_summary"]
Point = Any  # bee_sitl.learning.sweep.Point (name, swept, config): that module imports this one


def text(value: Any) -> str:
    """A swept value as a cell and a folder name's part: a table as its keys and values."""
    if isinstance(value, dict):
        return "-".join(f"{k}{text(v)}" for k, v in value.items())
    return str(value)


def swept_keys(points: Sequence[Point]) -> list[str]:
    """The options the points set, in the order the file gives them."""
    return list(dict.fromkeys(k for p in points for k in p.swept))


def _value(p: Point, key: str) -> Any:
    """What a point flies for ``key``: its own value, else the base's or the default."""
    return p.swept[key] if key in p.swept else getattr(p.config, key)


def _read(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.is_file() else None


def summary_rows(root: Path, points: Sequence[Point]) -> list[dict[str, Any]]:
    """One dict per point: point, the swept options, agents, success_agent<i> (NaN where an
    agent has no best.zip yet), success_mean, epochs (the fewest any agent has done), wall_s
    (the longest agent's training time: a point's wall time when its agents run side by side)."""
    keys = swept_keys(points)
    most = max(p.config.agents for p in points)
    rows = []
    for p in points:
        folder = root / p.name
        success, walls, epochs = [], [], []
        for a in range(p.config.agents):
            best, last = _read(folder / f"agent{a}" / "best.json"), \
                _read(folder / f"agent{a}" / "last.json")
            v = (best or {}).get("validation", {}).get("summary", {}).get("success_rate")
            success.append(float(v) if v is not None else math.nan)
            walls.append(float(last["wall_s"]) if last else 0.0)
            epochs.append(done_epochs(folder / f"agent{a}"))
        known = [s for s in success if not math.isnan(s)]
        row: dict[str, Any] = {"point": p.name,
                               **{k: text(_value(p, k)) for k in keys},
                               "agents": p.config.agents}
        for a in range(most):
            row[f"success_agent{a}"] = success[a] if a < len(success) else math.nan
        row["success_mean"] = sum(known) / len(known) if known else math.nan
        row["epochs"] = min(epochs)
        row["wall_s"] = round(max(walls), 1)
        rows.append(row)
    return rows


def _cell(v: Any) -> str:
    if isinstance(v, float):
        return "-" if math.isnan(v) else f"{v:.2f}"
    return str(v)


def table(rows: Sequence[dict[str, Any]]) -> str:
    """A plain-text table of the rows, one line each."""
    if not rows:
        return "(no points)"
    cols = list(rows[0])
    cells = [[c.replace("success_", "") for c in cols]] + [[_cell(r[c]) for c in cols]
                                                           for r in rows]
    widths = [max(len(line[i]) for line in cells) for i in range(len(cols))]
    lines = ["  ".join(t.rjust(w) if i else t.ljust(w) for i, (t, w) in
                       enumerate(zip(line, widths, strict=True))) for line in cells]
    return "\n".join([lines[0], "-" * len(lines[0]), *lines[1:]])


def write_summary(root: Path, rows: Sequence[dict[str, Any]]) -> list[Path]:
    """summary.csv (NaN as an empty cell) and summary.png in ``root``."""
    root.mkdir(parents=True, exist_ok=True)
    path = root / "summary.csv"
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: "" if isinstance(v, float) and math.isnan(v) else v
                        for k, v in r.items()})
    return [path, summary_figure(rows, root / "summary.png")]


def success_by(rows: Sequence[dict[str, Any]]) -> tuple[str, list[Any], dict[str, dict]]:
    """What the figure draws: the x option (the first swept one that is not the seed), its
    values in order, and per combination of the other non-seed options each x's agent
    successes (a point's seeds pooled: they are replicates)."""
    keys = [k for k in rows[0] if k not in ("point", "agents", "epochs", "wall_s")
            and not k.startswith("success_")]
    axes = [k for k in keys if k != "seed"] or keys or ["point"]
    groups: dict[str, dict[Any, list[float]]] = {}
    for r in rows:
        label = ", ".join(f"{k}={r[k]}" for k in axes[1:]) or "mean"
        agents = [v for k, v in r.items() if k.startswith("success_agent") and not math.isnan(v)]
        groups.setdefault(label, {}).setdefault(r[axes[0]], []).extend(agents)
    return axes[0], list(dict.fromkeys(r[axes[0]] for r in rows)), groups


def summary_figure(rows: Sequence[dict[str, Any]], path: Path) -> Path:
    """Success against the first swept option: each agent a dot, their mean a line, one line
    per combination of the other swept options. Seeds are replicates, not an axis: with other
    options swept too, a point's seeds are pooled."""
    from bee_sitl.viz import plots

    plt = plots.plt
    x_key, xs, groups = success_by(rows)
    try:
        pos = {x: float(x) for x in xs}  # numbers: on their own scale
    except ValueError:
        pos = {x: float(i) for i, x in enumerate(xs)}  # names: in the file's order
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for label, by_x in groups.items():
        at = [x for x in xs if by_x.get(x)]
        line = ax.plot([pos[x] for x in at], [sum(by_x[x]) / len(by_x[x]) for x in at], "o-",
                       label=label)[0]
        for x in at:
            ax.plot([pos[x]] * len(by_x[x]), by_x[x], ".", color=line.get_color(), alpha=0.4)
    ax.set_xticks([pos[x] for x in xs], [str(x) for x in xs])
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel(x_key)
    ax.set_ylabel("validation success at best.zip")
    ax.set_title(f"sweep: success vs {x_key} (dots: agents, line: their mean)")
    if len(groups) > 1:
        ax.legend(fontsize="small")
    return plots.save(fig, path)
