"""The README's opening picture: one flight through a tunnel, and the optic flow seen on it.

A shipped agent flies one deterministic test episode of ``BeeTunnel-v0`` (the env the agents
were trained in); the top view shows the path, and the panels below show the flow the agent
saw at a few points along it, each point marked on the path with its camera's field of view.
The flow panels are the camera's frame (``Scene.render``: geometric flow, pure) at each pose,
the flow the observation was made of.

Run: python benchmarks/flight_figure.py [--policy bee_sitl/agents/agent0.zip] [--tunnel three]
                                        [--seed 0] [--panels 3] [--out docs/img/flight.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import bee_sitl  # noqa: F401  (registers BeeTunnel-v0)
from bee_sitl.env import BeeTunnelEnv
from bee_sitl.learning.actors import load_actor
from bee_sitl.learning.checkpoint import env_kwargs, shipped_agents


def fly(policy: str, tunnel: str, seed: int) -> tuple[BeeTunnelEnv, list[dict], str]:
    """One deterministic test episode; per step the pose, velocity and the camera's flow."""
    actor = load_actor(policy)
    env = BeeTunnelEnv(tunnels=tunnel, spawn="test", **env_kwargs(actor.meta))
    obs, info = env.reset(seed=seed, options={"tunnel": tunnel})
    steps = []
    while True:
        s = env.quad.state
        steps.append({"position": s.position.copy(), "yaw": float(s.euler[2]),
                      "flow": env.scene.render().flow})
        obs, _, terminated, truncated, info = env.step(
            actor(obs[None], info["target_velocity"][None])[0])
        if terminated or truncated:
            break
    return env, steps, str(info["outcome"])


def figure(env: BeeTunnelEnv, steps: list[dict], outcome: str, panels: int, title: str):
    from bee_sitl.viz import plots

    plt = plots.plt
    path = np.array([s["position"] for s in steps])
    picks = np.linspace(0, len(steps) - 1, panels + 2)[1:-1].round().astype(int)
    fig = plt.figure(figsize=(4.2 * panels, 6.6))
    grid = fig.add_gridspec(2, panels, height_ratios=[1.15, 1])
    top = fig.add_subplot(grid[0, :])
    plots.draw_tunnel(top, env.tunnel)
    top.plot(path[:, 0], path[:, 1], color="tab:red", lw=1.5, label=f"flight: {outcome}")
    f = env.scene.camera.f
    for k, i in enumerate(picks):
        s = steps[i]
        plots.draw_camera(top, s["position"], s["yaw"], env.camera_config.fov_deg, reach=2.0)
        top.annotate(str(k + 1), s["position"][:2], textcoords="offset points",
                     xytext=(0, -12), ha="center", color="tab:red", weight="bold")
        ax = fig.add_subplot(grid[1, k])
        plots.draw_flow(ax, s["flow"], f)
        ax.set_title(f"{k + 1}: t = {i * env.task.dt:.1f} s, x = {s['position'][0]:.1f} m")
    top.legend(loc="upper right", fontsize=8)
    top.set_title(title)
    fig.tight_layout()
    return fig


def main() -> None:
    ap = argparse.ArgumentParser(prog="benchmarks/flight_figure.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", default=None,
                    help="checkpoint (default: the shipped paper agent 0)")
    ap.add_argument("--tunnel", default="three", help="tunnel name or index (default: three)")
    ap.add_argument("--seed", type=int, default=0, help="test-spawn seed (default: 0)")
    ap.add_argument("--panels", type=int, default=3, choices=range(1, 7), metavar="1..6",
                    help="flow panels along the flight (default: 3)")
    ap.add_argument("--out", type=Path, default=Path("figures/flight.png"),
                    help="the figure (default: figures/flight.png)")
    args = ap.parse_args()
    from bee_sitl.viz import plots

    policy = args.policy or str(shipped_agents()[0])
    env, steps, outcome = fly(policy, args.tunnel, args.seed)
    name = Path(policy).stem
    fig = figure(env, steps, outcome, args.panels,
                 f"{name} through tunnel {env.tunnel.name}: {outcome} after "
                 f"{(len(steps) - 1) * env.task.dt:.1f} s")
    print(f"{name}, tunnel {env.tunnel.name}, seed {args.seed}: {outcome} after "
          f"{len(steps) - 1} steps")
    print(f"wrote {plots.save(fig, args.out)}")


if __name__ == "__main__":
    main()
