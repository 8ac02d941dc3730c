"""The `bee-sitl` command: one subcommand per job, each failing with one clear line."""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Sequence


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
            from .render import run

            print(run(args.tunnel, args.pose, args.velocity, args.size, args.out, args.png,
                      args.log_magnitude))
    except (ValueError, OSError) as exc:  # TunnelError is a ValueError
        print(f"bee-sitl {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"bee-sitl {args.command}: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
