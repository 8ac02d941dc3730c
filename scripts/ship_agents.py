"""Pick each trained agent's checkpoint by validation and copy it into the package.

    bee-sitl train --agents 4 --epochs 100 --out runs/paper --save-every-epoch
    python scripts/ship_agents.py --run runs/paper

Why selection: PPO's deterministic policy swings from epoch to epoch (see the success curves
in the README), so the last epoch is not the best one. For each agent, the epochs whose
per-epoch evaluation succeeded in >= 95 % of its episodes are candidates (the latest --max
of them); each candidate is validated on the *training* spawn regions with seeds the test
evaluation never uses, and the best mean success (latest epoch on ties) is shipped. The
shipped agents are then judged by `bee-sitl eval` on the test spawns, as any checkpoint.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

from bee_sitl.learning.checkpoint import (
    SHIPPED,
    env_kwargs,
    load_policy,
    read_meta,
    save_for_shipping,
    write_meta,
)
from bee_sitl.learning.evaluate import policy_actor, run_episodes, summarise
from bee_sitl.progress import bar

PACKAGE_AGENTS = Path(__file__).resolve().parents[1] / "bee_sitl" / SHIPPED
VALIDATION_SEED = 10_000  # never used by the per-epoch or the test evaluation


def candidates(folder: Path, threshold: float, most: int) -> list[int]:
    with (folder / "eval.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    good = [int(r["epoch"]) for r in rows if float(r["success_rate"]) >= threshold]
    return good[-most:] if good else [int(rows[-1]["epoch"])]


def validate(ckpt: Path, episodes: int, seed: int) -> dict:
    model, meta = load_policy(ckpt)
    env = meta["env"]
    eps = run_episodes(policy_actor(model), env["tunnels"], episodes, seed=seed, spawn="train",
                       env_kwargs=env_kwargs(meta))
    return summarise(eps)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", default="runs/paper", help="a `bee-sitl train` --out folder")
    ap.add_argument("--episodes", type=int, default=16, help="validation episodes per tunnel")
    ap.add_argument("--threshold", type=float, default=0.95)
    ap.add_argument("--max", type=int, default=12, help="candidates per agent")
    ap.add_argument("--out", default=str(PACKAGE_AGENTS))
    args = ap.parse_args()
    run, out = Path(args.run), Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    agents = sorted(p for p in run.glob("agent*") if (p / "eval.csv").is_file())
    for folder in agents:
        agent = int(folder.name[len("agent"):])
        scores = {}
        epochs = candidates(folder, args.threshold, args.max)
        with bar(len(epochs), folder.name, "ckpt") as b:
            for epoch in epochs:
                s = validate(folder / f"epoch{epoch:03d}.zip", args.episodes,
                             VALIDATION_SEED + agent)
                scores[epoch] = (s["all"]["success_rate"], epoch)
                b.update()
        best = max(scores, key=lambda e: scores[e])
        src = folder / f"epoch{best:03d}.zip"
        dst = out / f"agent{agent}.zip"
        save_for_shipping(load_policy(src)[0], dst)  # without the optimizer's state
        meta = read_meta(src)
        meta["selection"] = {
            "rule": __doc__.split("\n\n")[2].replace("\n", " ").strip(),
            "epoch": best, "validation_success": {str(e): v[0] for e, v in scores.items()},
            "validation_episodes_per_tunnel": args.episodes,
            "command": "python scripts/ship_agents.py " + " ".join(sys.argv[1:])}
        meta.pop("git_commit", None)
        write_meta(dst, **{k: v for k, v in meta.items() if k not in ("package", "version")})
        print(f"{folder.name}: shipped epoch {best} (validation success "
              f"{scores[best][0]:.0%}) -> {dst}")
    first = json.loads((agents[0] / "last.json").read_text())
    (out / "README.md").write_text(
        "# Shipped agents\n\nFour independently seeded PPO agents trained with the paper's "
        f"settings on the `{first['env'].get('airframe', 'quad450-unshaped')}` airframe by\n\n"
        "    " + first["command"] + "\n\nand picked by validation with\n\n    python "
        "scripts/ship_agents.py " + " ".join(sys.argv[1:]) + "\n\n(see that script for the "
        "rule). Each `.json` "
        "holds the env options (camera, task, airframe), seed, training command and selection "
        "(with the selection's own command); "
        "the `.zip` files carry no optimizer state.\n")


if __name__ == "__main__":
    main()
