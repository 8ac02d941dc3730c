"""``bee-sitl plot``: validation success rate against epoch of a training run, from its
eval.csv files (the paper's Fig. 4c/d), and with ``--rollout`` the success of the training
episodes themselves every epoch, from TensorBoard's logs: a recipe that validates only late
(the robust and field ones) shows there how its agents learnt before."""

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
    rollout: bool = field(default=False, metadata=option(
        "also rollout_success.png: the training episodes' success every epoch (stochastic "
        "policy, training conditions), from the agents' TensorBoard logs"))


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


def read_rollout(run: Path, tag: str = "rollout/success_rate"
                 ) -> tuple[list[str], list[np.ndarray]]:
    """Per agent, the training episodes' success rate after each epoch (SB3 logs the mean of
    the last 100 episodes' ``is_success`` once per rollout, i.e. once per epoch)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    names, curves = [], []
    for a in sorted(p for p in run.glob("agent*") if (p / "tb").is_dir()):
        values: dict[int, float] = {}
        for f in sorted((a / "tb").glob("events.out.tfevents.*")):  # a resumed run: several
            acc = EventAccumulator(str(f), size_guidance={"scalars": 0})
            acc.Reload()
            if tag in acc.Tags()["scalars"]:
                values.update({e.step: e.value for e in acc.Scalars(tag)})
        if values:
            names.append(a.name)
            curves.append(np.array([values[k] for k in sorted(values)]))
    if not curves:
        raise ValueError(f"{run}: no agent*/tb logs with {tag}; give the --out folder of a "
                         "`bee-sitl train` run")
    return names, curves


def plot_run(run: str, out: str, spec: str = "basic,three", rollout: bool = False
             ) -> list[Path]:
    """Write success_vs_epoch.png for the tunnels of ``spec`` (and all of them) to ``out``,
    and with ``rollout`` rollout_success.png."""
    from bee_sitl.viz import plots

    written = []
    if rollout:
        names, per_agent = read_rollout(Path(run))
        fig = plots.success_curves_figure({"training episodes": per_agent},
                                          np.arange(1, max(map(len, per_agent)) + 1), names,
                                          ylabel="rollout success rate (last 100 episodes)")
        written.append(plots.save(fig, Path(out) / "rollout_success.png"))

    names, curves, epochs = read_curves(Path(run))
    wanted = [*tunnels.parse_spec(spec), "all"]
    missing = [n for n in wanted if n not in curves]
    if missing:
        raise ValueError(f"{run}: no success curve for {', '.join(missing)}; "
                         f"it has {', '.join(curves)}")
    fig = plots.success_curves_figure({n: curves[n] for n in wanted}, epochs, names)
    return [plots.save(fig, Path(out) / "success_vs_epoch.png"), *written]
