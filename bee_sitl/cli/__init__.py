"""The `bee-sitl` command: one subcommand per job, each failing with one clear line.

Every subcommand's options come from its job's config dataclass (``TrainConfig``,
``SimConfig``, ``FlyConfig``, ...) through ``bee_sitl.config``: the defaults live in those
dataclasses only. Only the chosen subcommand's module is imported, so heavy modules (torch,
zenoh, shap) load only where they are needed.
"""

from __future__ import annotations

import argparse
import importlib
import json
import re
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from bee_sitl.cli.options import add_camera_options, camera_default, camera_from_args
from bee_sitl.config import add_options, build


def _render(cfg: Any) -> None:
    from bee_sitl.cli.render import run

    print(run(cfg))


def _train(cfg: Any) -> None:
    import tunnels
    from bee_sitl.learning.train import train

    tunnels.parse_spec(cfg.tunnels)  # fail before any process starts
    print("trained: " + ", ".join(str(p) for p in train(cfg)))


def _eval(cfg: Any) -> None:
    from bee_sitl.learning.eval_command import (
        describe_sensing,
        evaluate_checkpoint,
        latency_table,
        sensing_rows,
    )
    from bee_sitl.learning.evaluate import table
    from bee_sitl.learning.evaluate_many import evaluate_many, is_many

    # the conditions every row shares, said once above the table (none: nothing printed)
    caption = describe_sensing(sensing_rows(cfg)[0][1], skip=("latency_ms",))
    if is_many(cfg):  # several checkpoints (or --csv): a row per checkpoint and tunnel
        from bee_sitl.learning.evaluate_many import table as rows_table

        rows = evaluate_many(cfg)
        if caption:
            print(f"sensing: {caption}")
        print(rows_table(rows))
        if cfg.csv:
            print(f"wrote {cfg.csv}")
        return
    result, _ = evaluate_checkpoint(cfg)
    if caption:
        print(f"sensing: {caption}")
    if "rows" in result:  # --latency: a row per delay, on the same episodes
        print(latency_table(result["rows"]))
    else:
        print(table(result["summary"]))
    if cfg.out:
        print(f"wrote {cfg.out}/eval.json, trajectories.npz, trajectories_*.png")
    elif "rows" in result:
        print(json.dumps([{"latency_ms": r["latency_ms"], **r["summary"]["all"]}
                          for r in result["rows"]]))
    else:
        print(json.dumps(result["summary"]["all"]))


def _plot(cfg: Any) -> None:
    from bee_sitl.learning.curves import plot_run

    print("wrote " + ", ".join(str(p) for p in plot_run(cfg.run, cfg.out, cfg.tunnels,
                                                        cfg.rollout)))


def _analyse(cfg: Any) -> None:
    from bee_sitl.attention.analyse import run

    res = run(cfg)
    print(f"{res['frames']} frames of {res['tunnel']}, {len(res['policies'])} agents, "
          f"background {res['background']}")
    for name, v in res["finding"].items():
        if isinstance(v, dict) and "edge_ratio" in v:
            print(f"  {name:<8} attention on flow edges / elsewhere {v['edge_ratio']:6.2f}   "
                  f"corr(attention, |flow|) {v['magnitude_corr']:+.2f}")
    print("wrote " + ", ".join(res["written"]))


def _module_run(module: str) -> Callable[[Any], int | None]:
    """The job module's own ``run(cfg)``, imported when called."""
    return lambda cfg: importlib.import_module(module).run(cfg)


@dataclass(frozen=True)
class Command:
    """One subcommand: its help, its config dataclass ("module:Class") and what runs it."""

    help: str
    config: str
    run: Callable[[Any], int | None]
    camera: bool = False  # --size/--log-magnitude fill the config's CameraConfig
    flow_source: bool = True  # camera: --flow-source (False: the flow is always estimated)
    exclusive: tuple[str, ...] = ()  # options of which at most one may be given

    def config_class(self) -> type:
        module, _, name = self.config.partition(":")
        return getattr(importlib.import_module(module), name)

    def add_options(self, parser: argparse.ArgumentParser) -> None:
        cls = self.config_class()
        add_options(parser, cls, skip=self.exclusive)
        if self.exclusive:
            add_options(parser.add_mutually_exclusive_group(), cls, only=self.exclusive)
        if self.camera:
            add_camera_options(parser, flow_source=self.flow_source, default=camera_default(cls))

    def __call__(self, args: argparse.Namespace) -> int | None:
        cls = self.config_class()
        extra = {"camera": camera_from_args(args, camera_default(cls))} if self.camera else {}
        return self.run(build(cls, args, **extra))


COMMANDS: dict[str, Command] = {
    "render": Command("render one optic-flow frame to .npz (and a picture)",
                      "bee_sitl.cli.render:RenderConfig", _render, camera=True),
    "train": Command("train independent PPO agents with the paper's settings",
                     "bee_sitl.learning.train:TrainConfig", _train, camera=True),
    "sweep": Command("train a grid or list of runs from a TOML, then summarise them",
                     "bee_sitl.learning.sweep:SweepConfig",
                     _module_run("bee_sitl.learning.sweep")),
    "eval": Command("deterministic test episodes of a checkpoint",
                    "bee_sitl.learning.eval_command:EvalConfig", _eval),
    "plot": Command("success rate vs epoch of a training run (paper Fig. 4c/d)",
                    "bee_sitl.learning.curves:PlotConfig", _plot),
    "sim": Command("world, JSBSim airframe, autopilot (MAVLink), camera (Zenoh)",
                   "bee_sitl.flight.sim:SimConfig", _module_run("bee_sitl.flight.sim"),
                   camera=True, exclusive=("lockstep", "speedup")),
    "fly": Command("onboard process: Zenoh flow frames -> policy -> MAVLink",
                   "bee_sitl.flight.onboard:FlyConfig", _module_run("bee_sitl.flight.onboard")),
    "sitl": Command("one closed-loop flight: sim + fly as processes (scripts/sitl.py)",
                    "bee_sitl.flight.launch:LaunchConfig", _module_run("bee_sitl.flight.launch"),
                    exclusive=("lockstep", "speedup")),
    "router": Command("a Zenoh router many vehicles (on many machines) join (docs/router.md)",
                      "bee_sitl.flight.router:RouterConfig",
                      _module_run("bee_sitl.flight.router")),
    "flow-node": Command("a real camera (or a video): estimated flow -> Zenoh flow frames",
                         "bee_sitl.flight.config:FlowNodeConfig",
                         _module_run("bee_sitl.flight.flow_node"), camera=True,
                         flow_source=False, exclusive=("device", "video")),
    "record": Command("record Zenoh flow frames, state and commands to MCAP",
                      "bee_sitl.recording.writer:RecordConfig",
                      _module_run("bee_sitl.recording.writer")),
    "view": Command("serve Zenoh flow frames, state and commands live to Foxglove (WebSocket)",
                    "bee_sitl.recording.live:ViewConfig", _module_run("bee_sitl.recording.live")),
    "analyse": Command("SHAP attention of each agent on a recorded flight",
                       "bee_sitl.attention.analyse:AnalyseConfig", _analyse),
}


def _parser(command: str | None) -> argparse.ArgumentParser:
    """The parser, with the options of ``command`` only: building one subcommand's options
    imports its job's module, and a child process should not pay for the others."""
    p = argparse.ArgumentParser(prog="bee-sitl", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    for name, cmd in COMMANDS.items():
        sp = sub.add_parser(name, help=cmd.help, description=cmd.help)
        if name == command:
            cmd.add_options(sp)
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
    argv = _glue_negative_values(list(sys.argv[1:] if argv is None else argv))
    args = _parser(next((a for a in argv if not a.startswith("-")), None)).parse_args(argv)
    try:
        return COMMANDS[args.command](args) or 0
    except (ValueError, OSError) as exc:  # TunnelError is a ValueError
        print(f"bee-sitl {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"bee-sitl {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
