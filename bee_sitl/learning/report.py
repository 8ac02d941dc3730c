"""`bee-sitl eval` and `bee-sitl plot`: tables, JSON, trajectories and the paper's Fig. 4."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from bee_sitl.env import parse_tunnels
from bee_sitl.jsonfile import write_json
from bee_sitl.learning.checkpoint import load_policy
from bee_sitl.learning.evaluate import Episode, policy_actor, run_episodes, summarise

COLUMNS = ("success_rate", "crash_rate", "out_of_bounds_rate", "timeout_rate",
           "mean_time_to_goal", "mean_centring", "min_clearance", "mean_progress")


def table(summary: dict[str, dict[str, float]]) -> str:
    """A plain-text table, one row per tunnel and a final 'all' row."""
    head = f"{'tunnel':<10}{'n':>4}  {'success':>8}{'crash':>7}{'oob':>6}{'timeout':>8}" \
           f"{'t_goal s':>9}{'|y-c| m':>8}{'clear m':>8}{'prog m':>7}"
    rows = [head, "-" * len(head)]
    for name, s in summary.items():
        def pct(k: str, s: dict = s) -> str:
            return f"{100 * s[k]:.0f}%"

        def num(k: str, s: dict = s) -> str:
            return "-" if math.isnan(s[k]) else f"{s[k]:.2f}"

        rows.append(f"{name:<10}{s['episodes']:>4}  {pct('success_rate'):>8}{pct('crash_rate'):>7}"
                    f"{pct('out_of_bounds_rate'):>6}{pct('timeout_rate'):>8}"
                    f"{num('mean_time_to_goal'):>9}{num('mean_centring'):>8}"
                    f"{num('min_clearance'):>8}{num('mean_progress'):>7}")
    return "\n".join(rows)


def evaluate_checkpoint(policy: str, tunnel: str | None, episodes: int, spawn: str, seed: int,
                        out: str | None) -> tuple[dict[str, Any], list[Episode]]:
    from tqdm import tqdm

    model, meta = load_policy(policy)
    env_opts = meta["env"]
    names = parse_tunnels(tunnel) if tunnel else tuple(env_opts["tunnels"])
    env_kwargs = {"camera": env_opts["camera"], "frame_stack": env_opts["frame_stack"],
                  "task": env_opts["task"]}
    with tqdm(total=episodes * len(names), desc="eval", unit="ep", leave=False) as bar:
        eps = run_episodes(policy_actor(model), names, episodes, seed=seed,
                           env_kwargs=env_kwargs, spawn=spawn, on_episode=lambda e: bar.update())
    summary = summarise(eps)
    result = {"policy": str(policy), "spawn": spawn, "seed": seed, "episodes_per_tunnel": episodes,
              "summary": summary}
    if out:
        write_eval(Path(out), result, eps)
    return result, eps


def write_eval(out: Path, result: dict[str, Any], eps: list[Episode]) -> None:
    import tunnels
    from bee_sitl.viz import plots

    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "eval.json", result)
    np.savez_compressed(
        out / "trajectories.npz",
        **{f"{e.tunnel}_{i:03d}": e.trajectory for i, e in enumerate(eps)},
        outcomes=np.array([e.outcome for e in eps]), tunnels=np.array([e.tunnel for e in eps]))
    for name in dict.fromkeys(e.tunnel for e in eps):
        mine = [e for e in eps if e.tunnel == name]
        s = result["summary"][name]
        fig = plots.trajectories_figure(
            tunnels.load(name), mine,
            f"{name}: {len(mine)} test episodes, {100 * s['success_rate']:.0f}% success")
        plots.save(fig, out / f"trajectories_{name}.png")


def read_curves(run: Path) -> tuple[list[str], dict[str, list[np.ndarray]], np.ndarray]:
    """Per-agent success-rate curves per tunnel from a training run's eval.csv files."""
    agents = sorted(p for p in run.glob("agent*") if (p / "eval.csv").is_file())
    if not agents:
        raise ValueError(f"{run}: no agent*/eval.csv here; give the --out folder of a "
                         "`bee-sitl train` run")
    curves: dict[str, list[np.ndarray]] = {}
    longest = 0
    for a in agents:
        with (a / "eval.csv").open() as fh:
            rows = list(csv.DictReader(fh))
        longest = max(longest, len(rows))
        for key in rows[0]:
            if key.startswith("success_") and key != "success_rate":
                curves.setdefault(key[len("success_"):], []).append(
                    np.array([float(r[key]) for r in rows]))
        curves.setdefault("all", []).append(np.array([float(r["success_rate"]) for r in rows]))
    return [a.name for a in agents], curves, np.arange(1, longest + 1)


def plot_run(run: str, out: str, tunnels_: str = "basic,three") -> list[Path]:
    from bee_sitl.viz import plots

    names, curves, epochs = read_curves(Path(run))
    wanted = [*parse_tunnels(tunnels_), "all"]
    missing = [n for n in wanted if n not in curves]
    if missing:
        raise ValueError(f"{run}: no success curve for {', '.join(missing)}; "
                         f"it has {', '.join(curves)}")
    fig = plots.success_curves_figure({n: curves[n] for n in wanted}, epochs, names)
    return [plots.save(fig, Path(out) / "success_vs_epoch.png")]
