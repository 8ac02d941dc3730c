"""Copy a training run's best.zip checkpoints into the package, without optimizer state.

    bee-sitl train --recipe robust --out runs/robust
    python scripts/ship_agents.py --run runs/robust --set robust

`bee-sitl train` itself keeps each agent's best.zip: the epoch with the best validation
(training spawn regions with seeds no test uses, and for the robust recipe generated
validation tunnels and a crosswind; the rule is in bee_sitl/learning/train.py). This script
only strips the optimizer's state (the file shrinks to 40 %) and writes the set's README. The
shipped agents are then judged by `bee-sitl eval` on the test spawns, like any checkpoint.
(The paper set in bee_sitl/agents/ was picked before training kept best.zip, by a separate
validation of per-epoch checkpoints recorded in each agent's .json.)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bee_sitl.learning.checkpoint import (
    AGENT_SETS,
    load_policy,
    read_meta,
    save_for_shipping,
    write_meta,
)

PACKAGE = Path(__file__).resolve().parents[1] / "bee_sitl"


def build_parser() -> argparse.ArgumentParser:
    """The options, apart from main() so the docs' command-line reference can read them."""
    ap = argparse.ArgumentParser(prog="ship_agents.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", default="runs/robust", help="a `bee-sitl train` --out folder")
    ap.add_argument("--set", default="robust", choices=tuple(AGENT_SETS),
                    help="which shipped set to (re)write")
    ap.add_argument("--out", help="folder to write (default: the set's package folder)")
    return ap


def main() -> None:
    args = build_parser().parse_args()
    run = Path(args.run)
    out = Path(args.out) if args.out else PACKAGE / AGENT_SETS[args.set]
    out.mkdir(parents=True, exist_ok=True)
    agents = sorted(p for p in run.glob("agent*") if (p / "best.zip").is_file())
    if not agents:
        sys.exit(f"ship_agents: error: {run}: no agent*/best.zip; give the --out folder of a "
                 "finished `bee-sitl train` run")
    for folder in agents:
        src = folder / "best.zip"
        dst = out / f"{folder.name}.zip"
        save_for_shipping(load_policy(src)[0], dst)
        meta = read_meta(src)
        meta["shipped"] = {"from": f"{folder.name}/best.zip", "command":
                           "python scripts/ship_agents.py " + " ".join(sys.argv[1:])}
        meta.pop("git_commit", None)
        write_meta(dst, **{k: v for k, v in meta.items() if k not in ("package", "version")})
        v = meta["validation"]
        print(f"{folder.name}: epoch {meta['epoch']} (validation success "
              f"{v['summary']['success_rate']:.0%} of {v['episodes']}) -> {dst}")
    first = read_meta(agents[0] / "best.zip")
    (out / "README.md").write_text(
        f"# Shipped agents: the {first.get('recipe', 'paper')} recipe\n\n"
        f"{len(agents)} independently seeded PPO agents trained on the "
        f"`{first['env']['airframe']}` airframe by\n\n    {first['command']}\n\n"
        "each the `best.zip` its training kept (see `bee_sitl/learning/train.py`), copied "
        "without optimizer state by\n\n    python scripts/ship_agents.py "
        + " ".join(sys.argv[1:]) + "\n\nEach `.json` holds the env options (camera, task, "
        "airframe, wind and tunnel pool while training), seed, training command and the "
        "validation that chose the epoch.\n")


if __name__ == "__main__":
    main()
