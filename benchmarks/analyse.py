"""SHAP analysis wall time: a 600-frame flight explained by the four shipped agents, 2 cores.

Run: python benchmarks/analyse.py [--frames N] [--jobs J] [--engine batched|shap]
                                  [--figures DIR] [--agents paper|robust|image|field]
                                  [--policy a.zip --policy b.zip ...]
Target: <= 60 s for 600 frames, background 10 % of them, four agents (agent0..3), 2 cores.
The frames come from flying the in-process env (tunnel "basic", test spawns) with agent 0's
deterministic policy (of the --agents set, default the paper recipe's; or the first --policy,
which replaces the set: checkpoints not shipped, e.g. runs/field1/agent*/best.zip), episode
after episode, until there are enough; the flight is timed separately. Agents of stacked
frames (env.frame_stack > 1, the field recipe's) fly on the env's stacked observation; the
flight keeps each step's newest frame (obs[:3]), which the analysis stacks again per agent
(bee_sitl.attention.agents.stacked_inputs) and the finding is measured against. Prints the
seconds, the additivity check, each agent's share of |SHAP| per channel, output and stacked
frame (frame_share, newest first), how many explained inputs differ from what flew (the first
frame of each later episode: the env's stack starts from zeros, the analysis's from the
previous episode's last frame), and the finding's numbers (as JSON).
--figures also writes the paper's figure, the per-agent figure and the animation. Agents that
fly on estimated flow (--agents image) are also measured against the geometric flow's edges.
The measured results are in docs/attention.md and docs/benchmarks.md, and
docs/design-notes.md ("SHAP: DeepExplainer's rules, batched").
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np


def fly(n_frames: int, policy: str | Path, seed: int = 0
        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(N, 3, H, W) newest camera frames, (N, 4) poses (x, y, z, yaw) of ``policy``'s flights,
    the geometric camera's frames of the same states (the scene's true flow edges, where the
    agents fly on flow estimated from pictures), and (N, 3·stack, H, W) the observations the
    policy acted on (the env's stack of the last frames, newest first; the frames themselves
    for one frame)."""
    from bee_sitl.camera import FlowCamera
    from bee_sitl.env import BeeTunnelEnv
    from bee_sitl.learning.actors import model_actor
    from bee_sitl.learning.checkpoint import env_kwargs, load_policy
    from bee_sitl.task import OBS_CHANNELS

    model, meta = load_policy(policy)
    act = model_actor(model)
    env = BeeTunnelEnv(tunnels="basic", spawn="test", **env_kwargs(meta))  # its own airframe
    truth_cam = FlowCamera(env.camera_config.with_source("geometric"))
    frames, poses, truth, flown = [], [], [], []
    episode = 0
    while len(frames) < n_frames:
        obs, _ = env.reset(seed=seed + episode)
        episode += 1
        done = False
        while not done and len(frames) < n_frames:
            s = env.quad.state
            frames.append(obs[:OBS_CHANNELS])  # the newest frame: what the analysis stacks
            flown.append(obs)
            poses.append([*s.position, s.euler[2]])
            truth.append(truth_cam.render(env.tunnel, s.position, s.R_world_from_body,
                                          s.velocity, s.body_rates).obs)
            obs, _, term, trunc, _ = env.step(act(obs[None])[0])
            done = term or trunc
    return np.stack(frames), np.array(poses), np.stack(truth), np.stack(flown)


def unlike_flown(policies: list[str], frames: np.ndarray, flown: np.ndarray) -> int:
    """How many of the inputs the flying policy (the first) is explained on differ from the
    observations it flew on: the first frame of each later episode, if it stacks frames."""
    from bee_sitl.attention.agents import frame_stack, stacked_inputs

    x = stacked_inputs(frames, frame_stack(policies[0]))
    if x.shape != flown.shape:
        raise ValueError(f"{policies[0]}: stacked inputs {x.shape}, flown {flown.shape}")
    return int((x != flown).reshape(len(x), -1).any(axis=1).sum())


def main() -> None:
    from bee_sitl.learning.checkpoint import AGENT_SETS, shipped_agents

    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--engine", default="batched", choices=("batched", "shap"))
    ap.add_argument("--sigma", type=float, default=1.0)
    ap.add_argument("--figures", help="folder for the figures and the GIF (default: none)")
    ap.add_argument("--agents", default="paper", choices=tuple(AGENT_SETS),
                    help="which shipped set flies and is explained")
    ap.add_argument("--policy", action="append", default=None, metavar="CKPT",
                    help="a checkpoint to explain instead of a shipped set; repeat for "
                         "several (the first flies)")
    args = ap.parse_args()

    from bee_sitl.attention.agents import analyse_agents
    from bee_sitl.attention.finding import finding

    if args.policy:
        agents = [str(p) for p in args.policy]
    else:
        agents = [str(p) for p in shipped_agents(args.agents)]
        if not agents:
            ap.error(f"--agents {args.agents}: no agents shipped in "
                     f"bee_sitl/{AGENT_SETS[args.agents]}/; give --policy CKPT")
    t0 = time.perf_counter()
    obs, poses, truth, flown = fly(args.frames, agents[0])
    t_fly = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = analyse_agents(agents, obs, background=0.1, sigma=args.sigma, seed=0, jobs=args.jobs,
                         engine=args.engine, progress=False)
    t_shap = time.perf_counter() - t0
    t0 = time.perf_counter()
    found = finding(res["maps"], res["mean"], obs, k=1)
    t_find = time.perf_counter() - t0
    print(f"flight: {len(obs)} frames in {t_fly:.1f} s")
    print(f"SHAP ({args.engine}, {len(agents)} agents, background {len(res['background'])}, "
          f"jobs {args.jobs}): {t_shap:.1f} s (target <= 60 s for 600 frames)")
    print(f"finding: {t_find:.2f} s; additivity error max {res['additivity_error'].max():.1e}")
    print("channel share of |SHAP| (|flow|, u-dir, v-dir) per agent:",
          np.round(res["channel_share"], 3).tolist())
    print("output share of |SHAP| (forward, lateral) per agent:",
          np.round(res["output_share"], 3).tolist())
    print("frame share of |SHAP| (stacked frames, newest first) per agent:",
          [np.round(fs, 3).tolist() for fs in res["frame_share"]])
    print(f"explained inputs unlike the flown observations: "
          f"{unlike_flown(agents, obs, flown)} of {len(obs)} (agent 0's)")
    print(json.dumps(found, indent=2))
    if not np.array_equal(obs, truth):  # estimated flow: also against the scene's own edges
        print("against the geometric flow's discontinuities of the same frames:")
        print(json.dumps(finding(res["maps"], res["mean"], truth, k=1), indent=2))
    if args.figures:
        import tunnels
        from bee_sitl.attention import figures
        from bee_sitl.viz import plots

        world = tunnels.load("basic")
        fov = 120.0
        j = int(np.argmax(poses[:, 0] > 10.0))  # first flight, 2.5 m before a column
        t0 = time.perf_counter()
        plots.save(figures.paper_figure(world, poses[j], obs[j], res["mean"][j], fov,
                                        trajectory=poses[:j + 1]),
                   f"{args.figures}/attention_frame.png")
        plots.save(figures.agents_figure(res["maps"][:, j], obs[j]),
                   f"{args.figures}/attention_agents.png")
        figures.animation(f"{args.figures}/attention.gif", world, poses, obs, res["mean"])
        print(f"figures in {args.figures} ({time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
