"""The `bee-sitl` command: one subcommand per job, each failing with one clear line."""

from __future__ import annotations

import argparse
import math
import re
import sys
from collections.abc import Sequence
from pathlib import Path

from bee_sitl.frames import DEFAULT_ENDPOINT


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="bee-sitl", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("render", help="render one optic-flow frame to .npz (and a picture)")
    r.add_argument("--tunnel", default="basic", help="tunnel name (e.g. basic), index or path")
    r.add_argument("--pose", required=True, help="X,Y,Z,YAW: NED metres (z=-1.5 is 1.5 m up), deg")
    r.add_argument("--velocity", default="0,0,0", help="VX,VY,VZ in m/s, NED")
    r.add_argument("--size", default="80x60", help="WIDTHxHEIGHT in pixels (default 80x60)")
    r.add_argument("--log-magnitude", action="store_true", help="channel 0 as log(1+|flow|/f)")
    r.add_argument("--out", required=True, help="output .npz (depth, flow, obs, ...)")
    r.add_argument("--png", help="also write a picture: top view + flow heatmap with arrows")

    t = sub.add_parser("train", help="train independent PPO agents with the paper's settings")
    t.add_argument("--agents", type=int, default=4, help="independently seeded agents (4)")
    t.add_argument("--epochs", type=int, default=100, help="epochs per agent (100)")
    t.add_argument("--steps-per-epoch", type=int, default=1024, help="PPO n_steps (1024)")
    t.add_argument("--out", default="runs/paper", help="run folder (resumed if it exists)")
    t.add_argument("--seed", type=int, default=0, help="base seed; agent i gets 1000*seed + i")
    t.add_argument("--tunnels", default="1-6", help="training tunnels: 1-6, basic,three, ...")
    t.add_argument("--jobs", type=int, help="agents trained at once (default: one per core)")
    t.add_argument("--eval-episodes", type=int, default=4,
                   help="test episodes per tunnel after each epoch (4)")
    t.add_argument("--save-every-epoch", action="store_true", help="keep epochNNN.zip too")
    t.add_argument("--size", default="80x60", help="camera WIDTHxHEIGHT (80x60)")
    t.add_argument("--log-magnitude", action="store_true", help="channel 0 as log(1+|flow|/f)")
    t.add_argument("--frame-stack", type=int, default=1, help="frames stacked (1)")

    e = sub.add_parser("eval", help="deterministic test episodes of a checkpoint")
    e.add_argument("--policy", required=True, help="checkpoint .zip from `bee-sitl train`")
    e.add_argument("--tunnel", help="NAME, 1-6, all (default: the tunnels it trained on)")
    e.add_argument("--episodes", type=int, default=32, help="episodes per tunnel (32)")
    e.add_argument("--spawn", default="test", choices=("test", "train"))
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--out", help="folder for eval.json, trajectories.npz and figures")

    pl = sub.add_parser("plot", help="success rate vs epoch of a training run (paper Fig. 4c/d)")
    pl.add_argument("--run", required=True, help="the --out folder of `bee-sitl train`")
    pl.add_argument("--tunnels", default="basic,three", help="tunnels to plot (basic,three)")
    pl.add_argument("--out", default="figures", help="output folder (figures/)")

    sm = sub.add_parser("sim", help="world, JSBSim airframe, autopilot (MAVLink), camera (Zenoh)")
    sm.add_argument("--tunnel", default="basic", help="tunnel name, index or path")
    sm.add_argument("--mavlink", default="tcpin:127.0.0.1:5760",
                    help="where the autopilot listens (pymavlink string)")
    mode = sm.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", action="store_true",
                      help="advance only when the setpoint answering the last frame arrived")
    mode.add_argument("--speedup", type=float, default=1.0, help="real time x N (1)")
    sm.add_argument("--vehicle", default="1", help="Zenoh key bee/<vehicle>/... (1)")
    sm.add_argument("--zenoh-listen", action="append", help=f"endpoint ({DEFAULT_ENDPOINT})")
    sm.add_argument("--start", choices=("ground", "air"), default="ground",
                    help="on the floor disarmed, or hovering at flight height in GUIDED")
    sm.add_argument("--spawn", choices=("test", "train"), default="test")
    sm.add_argument("--seed", type=int, default=0, help="draws the spawn point")
    sm.add_argument("--size", default="80x60", help="camera WIDTHxHEIGHT (80x60)")
    sm.add_argument("--log-magnitude", action="store_true")
    sm.add_argument("--duration", type=float, default=math.inf, help="sim seconds, then exit")
    sm.add_argument("--signing-key", help="MAVLink 2 signing passphrase; unsigned is refused")
    sm.add_argument("--quiet", action="store_true", help="no progress line")
    sm.add_argument("--stats", help="write timing measurements (JSON) here on exit")

    fl = sub.add_parser("fly", help="onboard process: Zenoh flow frames -> policy -> MAVLink")
    fl.add_argument("--policy", help="checkpoint .zip (default: shipped agent 0)")
    fl.add_argument("--mavlink", default="tcp:127.0.0.1:5760", help="pymavlink connection string")
    fl.add_argument("--tunnel", default="basic", help="tunnel whose goal line ends the flight")
    fl.add_argument("--vehicle", default="1")
    fl.add_argument("--zenoh-connect", action="append", help=f"endpoint ({DEFAULT_ENDPOINT})")
    fl.add_argument("--signing-key", help="MAVLink 2 signing passphrase")
    fl.add_argument("--result", help="write the outcome and trajectory as JSON here")

    rc = sub.add_parser("record", help="record Zenoh flow frames, state and commands to MCAP")
    rc.add_argument("--out", required=True, help="the .mcap file to write")
    rc.add_argument("--key", default="bee/**", help="Zenoh key expression (bee/**)")
    rc.add_argument("--zenoh-connect", action="append", help=f"endpoint ({DEFAULT_ENDPOINT})")
    rc.add_argument("--duration", type=float, help="wall seconds, then stop (default: Ctrl-C)")
    rc.add_argument("--quiet", action="store_true", help="no progress line")

    an = sub.add_parser("analyse", help="SHAP attention of each agent on a recorded flight")
    an.add_argument("recording", help="an .mcap file from `bee-sitl record` / sitl.py --record")
    an.add_argument("--policy", action="append", default=[],
                    help="a checkpoint; give it once per agent (default: the shipped four)")
    an.add_argument("--out", default="figures", help="output folder (figures/)")
    an.add_argument("--background", type=int, help="background frames (default: 10 %%)")
    an.add_argument("--sigma", type=float, default=1.0, help="Gaussian smoothing, px (1)")
    an.add_argument("--edge-px", type=int, default=1,
                    help="pixels within this of a flow edge count as the discontinuity (1)")
    an.add_argument("--tunnel", help="tunnel of the recording (default: from its state)")
    an.add_argument("--seed", type=int, default=0, help="draws the background frames")
    an.add_argument("--jobs", type=int, help="agents explained at once (default: cores)")
    an.add_argument("--no-animation", action="store_true", help="skip the GIF")
    an.add_argument("--engine", choices=("batched", "shap"), default="batched",
                    help="batched: DeepExplainer's rules in batches, checked against shap to "
                         "1e-6, ~5x faster (default); shap: shap.DeepExplainer itself")
    return p


def _glue_negative_values(argv: list[str]) -> list[str]:
    """Let `--pose -3,0,-1.5,0` work: argparse would take '-3,...' for an option."""
    out: list[str] = []
    for a in argv:
        if out and out[-1].startswith("--") and "=" not in out[-1] \
                and re.match(r"^-[0-9.]", a):
            out[-1] = f"{out[-1]}={a}"
        else:
            out.append(a)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = _parser().parse_args(_glue_negative_values(argv))
    try:
        if args.command == "render":
            from bee_sitl.cli.render import run

            print(run(args.tunnel, args.pose, args.velocity, args.size, args.out, args.png,
                      args.log_magnitude))
        elif args.command == "train":
            _train(args)
        elif args.command == "sim":
            return _sim(args)
        elif args.command == "fly":
            from bee_sitl.flight.onboard import run as fly_run

            if args.policy is None:
                args.policy = str(_default_policy())
            return fly_run(args)
        elif args.command == "record":
            from bee_sitl.recording.writer import run as record_run

            return record_run(args.out, args.key, args.zenoh_connect, args.quiet, args.duration)
        elif args.command == "analyse":
            _analyse(args)
        elif args.command == "eval":
            _eval(args)
        elif args.command == "plot":
            from bee_sitl.learning.report import plot_run

            print("wrote " + ", ".join(str(p) for p in plot_run(args.run, args.out,
                                                                 args.tunnels)))
    except (ValueError, OSError) as exc:  # TunnelError is a ValueError
        print(f"bee-sitl {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"bee-sitl {args.command}: interrupted", file=sys.stderr)
        return 130
    return 0


def _camera_options(args: argparse.Namespace) -> dict:
    from bee_sitl.cli.render import parse_size

    w, h = parse_size(args.size)
    return {"camera": {"width": w, "height": h, "log_magnitude": args.log_magnitude},
            "frame_stack": args.frame_stack}


def _train(args: argparse.Namespace) -> None:
    from bee_sitl.env import parse_tunnels
    from bee_sitl.learning.train import TrainConfig, train

    for name in ("agents", "epochs", "steps_per_epoch", "eval_episodes", "frame_stack"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')} {getattr(args, name)}: must be >= 1")
    parse_tunnels(args.tunnels)  # fail before any process starts
    cfg = TrainConfig(out=args.out, agents=args.agents, epochs=args.epochs,
                      steps_per_epoch=args.steps_per_epoch, seed=args.seed, tunnels=args.tunnels,
                      jobs=args.jobs, eval_episodes=args.eval_episodes,
                      save_every_epoch=args.save_every_epoch, env=_camera_options(args))
    finals = train(cfg)
    print("trained: " + ", ".join(str(p) for p in finals))


def _default_policy() -> Path:
    from bee_sitl.learning.checkpoint import shipped_agents

    agents = shipped_agents()
    if not agents:
        raise ValueError("no shipped agents in this install; give --policy ckpt.zip")
    return agents[0]


def _sim(args: argparse.Namespace) -> int:
    from bee_sitl.camera import CameraConfig
    from bee_sitl.cli.render import parse_size
    from bee_sitl.flight.onboard import signing_key
    from bee_sitl.flight.sim import SimOptions, run

    if args.speedup <= 0:
        raise ValueError(f"--speedup {args.speedup}: must be positive")
    w, h = parse_size(args.size)
    key = signing_key(args.signing_key) if args.signing_key else None
    opt = SimOptions(tunnel=args.tunnel, mavlink=args.mavlink, lockstep=args.lockstep,
                     speedup=args.speedup, vehicle=args.vehicle,
                     listen=tuple(args.zenoh_listen or [DEFAULT_ENDPOINT]), start=args.start,
                     spawn=args.spawn, seed=args.seed,
                     camera=CameraConfig(width=w, height=h, log_magnitude=args.log_magnitude),
                     duration=args.duration, signing_key=key, stats=args.stats)
    return run(opt, progress=not args.quiet)


def _analyse(args: argparse.Namespace) -> None:
    from bee_sitl.attention.analyse import run as analyse_run
    from bee_sitl.learning.checkpoint import shipped_agents

    policies = args.policy or [str(p) for p in shipped_agents()]
    res = analyse_run(args.recording, policies, out=args.out, background=args.background,
                      sigma=args.sigma, seed=args.seed, jobs=args.jobs, tunnel=args.tunnel,
                      edge_px=args.edge_px, animate=not args.no_animation,
                      engine=args.engine)
    f = res["finding"]
    print(f"{res['frames']} frames of {res['tunnel']}, {len(policies)} agents, "
          f"background {res['background']}")
    for name, v in f.items():
        if isinstance(v, dict) and "edge_ratio" in v:
            print(f"  {name:<8} attention on flow edges / elsewhere {v['edge_ratio']:6.2f}   "
                  f"corr(attention, |flow|) {v['magnitude_corr']:+.2f}")
    print("wrote " + ", ".join(res["written"]))


def _eval(args: argparse.Namespace) -> None:
    import json

    from bee_sitl.learning.report import evaluate_checkpoint, table

    if args.episodes < 1:
        raise ValueError(f"--episodes {args.episodes}: must be >= 1")
    result, _ = evaluate_checkpoint(args.policy, args.tunnel, args.episodes, args.spawn,
                                    args.seed, args.out)
    print(table(result["summary"]))
    if args.out:
        print(f"wrote {args.out}/eval.json, trajectories.npz, trajectories_*.png")
    else:
        print(json.dumps(result["summary"]["all"]))


if __name__ == "__main__":
    sys.exit(main())
