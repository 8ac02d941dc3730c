"""``bee-sitl plot``: validation success rate against epoch of a training run, from its
eval.csv files (the paper's Fig. 4c/d)."""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import tunnels
from bee_sitl.config import option


@dataclass
class PlotConfig:
    """``bee-sitl plot``: success rate against epoch of a training run."""

    run: str = field(default="", metadata=option("the --out folder of `bee-sitl train`",
                                                 required=True))
    tunnels: str = field(default="basic,three", metadata=option("tunnels to plot"))
    out: str = field(default="figures", metadata=option("output folder"))


def read_curves(run: Path) -> tuple[list[str], dict[str, list[np.ndarray]], np.ndarray]:
    """Per-agent success-rate curves per tunnel from a training run's eval.csv files."""
    agents = sorted(p for p in run.glob("agent*") if (p / "eval.csv").is_file())
    if not agents:
        raise ValueError(f"{run}: no agent*/eval.csv here; give the --out folder of a "
                         "`bee-sitl train` run")
    curves: dict[str, list[np.ndarray]] = {}
    epochs = np.zeros(0)
    for a in agents:
        with (a / "eval.csv").open() as fh:
            rows = list(csv.DictReader(fh))
        if len(rows) > len(epochs):  # validated epochs (every one, or every n-th)
            epochs = np.array([int(r["epoch"]) for r in rows])
        for key in rows[0]:
            if key.startswith("success_") and key != "success_rate":
                curves.setdefault(key[len("success_"):], []).append(
                    np.array([float(r[key]) for r in rows]))
        curves.setdefault("all", []).append(np.array([float(r["success_rate"]) for r in rows]))
    return [a.name for a in agents], curves, epochs


def plot_run(run: str, out: str, spec: str = "basic,three") -> list[Path]:
    """Write success_vs_epoch.png for the tunnels of ``spec`` (and all of them) to ``out``."""
    from bee_sitl.viz import plots

    names, curves, epochs = read_curves(Path(run))
    wanted = [*tunnels.parse_spec(spec), "all"]
    missing = [n for n in wanted if n not in curves]
    if missing:
        raise ValueError(f"{run}: no success curve for {', '.join(missing)}; "
                         f"it has {', '.join(curves)}")
    fig = plots.success_curves_figure({n: curves[n] for n in wanted}, epochs, names)
    return [plots.save(fig, Path(out) / "success_vs_epoch.png")]
