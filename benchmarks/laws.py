"""The flow laws beside the RL agents: the comparison table, how closely each law's commands
match an agent's on the agent's own frames, and what drives each.

Run: python benchmarks/laws.py [--agents robust|paper] [--episodes 32] [--generated 64]
                               [--frames 300] [--jobs 2] [--out figures]
1. Each law (bee_sitl/laws) and each shipped agent of --agents, judged like any checkpoint:
   --episodes test episodes on each of tunnels 1-6 in still air, 2 on each of the first
   --generated benchmark tunnels, and tunnels 1-6 again in a steady 1 m/s crosswind; a
   markdown table (success per tunnel, crash, time to goal, |y - centre|), and one per tunnel.
2. Agreement: each agent flies tunnels 1-6 (4 test episodes each); each law acts on the same
   frames with the same target velocities; R² of the law's lateral command against the
   agent's (1 - SS_res / SS_tot; 0: no better than the agent's mean command); with
   --recording, also on a recorded SITL flight's frames, targets and commands.
3. laws_attention.png: the agents' mean |SHAP| map over --frames of agent 0's frames beside
   each law's |gradient x input| (bee_sitl/attention/laws.py) on the same frames.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np

LAW_SPECS = ("bee-law:centring", "bee-law:avoidance")
TUNNELS = ("basic", "three", "narrow", "four", "wide", "baffles")


def judge(spec: str, episodes: int, generated: int, jobs: int) -> dict[str, dict]:
    """Summaries of the three tests: still air per tunnel, the benchmark, 1 m/s crosswind."""
    import tunnels
    from bee_sitl.learning.checkpoint import env_kwargs, read_meta
    from bee_sitl.learning.evaluate import run_parallel, summarise
    from vehicle import Wind

    kw = env_kwargs(read_meta(spec))
    still = summarise(run_parallel(spec, TUNNELS, episodes, env_kwargs=kw, jobs=jobs))
    bench = [str(p) for p in tunnels.benchmark(generated)]
    gen = summarise(run_parallel(spec, bench, 2, env_kwargs=kw, jobs=jobs))["all"]
    windy = summarise(run_parallel(spec, TUNNELS, episodes,
                                   env_kwargs={**kw, "wind": Wind(east=1.0)}, jobs=jobs))
    return {"still": still, "generated": gen, "wind": windy}


def row(label: str, r: dict[str, dict]) -> str:
    s, w = r["still"], r["wind"]
    cells = [f"{100 * s[n]['success_rate']:.0f} %" for n in TUNNELS]
    worst = min(w[n]["success_rate"] for n in TUNNELS)
    a = s["all"]
    t = a["mean_time_to_goal"]
    return (f"| {label} | " + " | ".join(cells)
            + f" | {100 * r['generated']['success_rate']:.0f} % "
            f"| {100 * w['all']['success_rate']:.0f} % ({100 * worst:.0f} %) "
            f"| {100 * a['crash_rate']:.0f} % | {'-' if t != t else f'{t:.1f} s'} "
            f"| {a['mean_centring']:.2f} m |")


def agent_frames(ckpt: Path, episodes: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(obs, targets, actions) of every step an agent flies on tunnels 1-6 (test spawns)."""
    from bee_sitl.env import BeeTunnelEnv
    from bee_sitl.learning.actors import load_actor
    from bee_sitl.learning.checkpoint import env_kwargs
    from bee_sitl.learning.evaluate import episode_seed

    actor = load_actor(ckpt)
    env = BeeTunnelEnv(tunnels=list(TUNNELS), spawn="test", **env_kwargs(actor.meta))
    obs_l, tgt_l, act_l = [], [], []
    for ti, name in enumerate(TUNNELS):
        for k in range(episodes):
            obs, _ = env.reset(seed=episode_seed(0, ti, k), options={"tunnel": name})
            done = False
            while not done:
                a = actor(obs[None])[0]
                obs_l.append(obs)
                tgt_l.append(env.target.copy())
                act_l.append(a)
                obs, _, term, trunc, _ = env.step(a)
                done = term or trunc
    return np.stack(obs_l), np.stack(tgt_l), np.stack(act_l)


def recorded_frames(path: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(obs, targets, actions) of the frames a recorded flight's policy answered (MCAP from
    ``scripts/sitl.py --record``): each command names its frame, action and the target it
    set; the target the frame was flown with is the one the previous command set."""
    from bee_sitl.recording.reader import read

    rec = read(path)
    by_seq = {f.seq: f for f in rec.frames}
    cmds = [c for c in rec.commands if c["seq"] in by_seq and "target" in c]
    obs = np.stack([by_seq[c["seq"]].obs for c in cmds])
    after = np.array([c["target"] for c in cmds])
    before = np.vstack([np.zeros((1, 2)), after[:-1]])
    return obs, before, np.array([c["action"] for c in cmds])


def detail(label: str, r: dict[str, dict]) -> list[str]:
    """Per tunnel: success, crash, time to goal, |y - centre| (still air)."""
    out = []
    for n in TUNNELS:
        s = r["still"][n]
        t = s["mean_time_to_goal"]
        out.append(f"| {label} | {n} | {100 * s['success_rate']:.0f} % | "
                   f"{100 * s['crash_rate']:.0f} % | {'-' if t != t else f'{t:.1f} s'} | "
                   f"{s['mean_centring']:.2f} m |")
    return out


def r2(y: np.ndarray, yhat: np.ndarray) -> float:
    return float(1.0 - np.sum((y - yhat) ** 2) / np.sum((y - y.mean()) ** 2))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--agents", default="robust", choices=("paper", "robust"))
    ap.add_argument("--episodes", type=int, default=32)
    ap.add_argument("--generated", type=int, default=64)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default="figures")
    ap.add_argument("--skip-table", action="store_true", help="only agreement and figure")
    ap.add_argument("--laws-only", action="store_true",
                    help="the table's rows for the laws only (the agents' are `bee-sitl eval`'s)")
    ap.add_argument("--recording", help="an MCAP of a flight (scripts/sitl.py --record): R² "
                    "on its recorded frames, targets and commands too")
    args = ap.parse_args()

    import torch

    from bee_sitl.attention.agents import analyse_agents
    from bee_sitl.attention.laws import law_job
    from bee_sitl.learning.actors import load_actor
    from bee_sitl.learning.checkpoint import shipped_agents
    from bee_sitl.viz import plots

    torch.set_num_threads(1)
    agents = shipped_agents(args.agents)
    if not args.skip_table:
        head = ("| policy | " + " | ".join(TUNNELS) + " | generated benchmark | 1 m/s "
                "crosswind (worst) | crash (1–6) | time to goal | \\|y − centre\\| |")
        lines = [head, "|" + "---|" * (len(TUNNELS) + 6)]
        per = ["| policy | tunnel | success | crash | time to goal | \\|y − centre\\| |",
               "|---|---|---|---|---|---|"]
        for spec in [*LAW_SPECS, *([] if args.laws_only else map(str, agents))]:
            label = spec if spec in LAW_SPECS else f"{args.agents} {Path(spec).stem}"
            r = judge(spec, args.episodes, args.generated, args.jobs)
            lines.append(row(label, r))
            per += detail(label, r)
            print(lines[-1], flush=True)
        print("\n".join(lines))
        print("\n".join(per))

    laws = {spec: load_actor(spec) for spec in LAW_SPECS}
    print("\nR² of the lateral command, law against agent, on the agent's own frames:")
    first_frames = None
    for ckpt in agents:
        obs, tgt, act = agent_frames(ckpt)
        if first_frames is None:
            first_frames = obs
        fits = {spec: r2(act[:, 1], law(obs, tgt)[:, 1]) for spec, law in laws.items()}
        print(f"  {args.agents} {ckpt.stem} ({len(obs)} frames): "
              + ", ".join(f"{s}: {v:.2f}" for s, v in fits.items()), flush=True)

    if args.recording:
        obs, tgt, act = recorded_frames(args.recording)
        fits = {spec: r2(act[:, 1], law(obs, tgt)[:, 1]) for spec, law in laws.items()}
        print(f"  {args.recording} ({len(obs)} frames): "
              + ", ".join(f"{s}: {v:.2f}" for s, v in fits.items()), flush=True)

    frames = first_frames[np.linspace(0, len(first_frames) - 1, args.frames).astype(int)]
    shap = analyse_agents([str(p) for p in agents], frames, jobs=args.jobs, progress=False)
    maps = {f"{args.agents} agents: mean |SHAP|": shap["mean"].mean(axis=0)}
    for spec in LAW_SPECS:
        maps[f"{spec}: |gradient × input|"] = law_job(spec, frames, 1.0)["map"].mean(axis=0)
    fig = plots.weight_maps_figure(maps, frames.mean(axis=0)[0])
    print(f"wrote {plots.save(fig, Path(args.out) / 'laws_attention.png')}")


if __name__ == "__main__":
    main()
