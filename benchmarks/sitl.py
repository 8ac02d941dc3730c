"""The closed loop over real protocols: lockstep real-time factor and setpoint latency.

Run: python benchmarks/sitl.py [--policy ckpt.zip] [--tunnel basic]
- lockstep: `bee-sitl sim --lockstep` + `bee-sitl fly` (MAVLink over TCP, frames over Zenoh);
  real-time factor = simulated time / wall time over the episode (process start-up excluded).
  Target >= 20x for a full 30 s episode: by default the agent flies a 4.2 m wide corridor 75 m
  long, so the episode runs to the 30 s limit instead of ending at the goal after ~13 s.
- speedup 1 (real time): latency from a flow frame's publication to the autopilot applying the
  setpoint that answers it, measured in the sim; median and p99.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import tunnels
from bee_sitl.flight.launch import free_port
from bee_sitl.learning.checkpoint import shipped_agents

PY = [sys.executable, "-m", "bee_sitl.cli"]


def fly_once(policy: str, tunnel: str, timing: list[str], seed: int) -> dict:
    mav, zen = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zen}"
    with tempfile.TemporaryDirectory() as tmp:
        stats, result = Path(tmp) / "stats.json", Path(tmp) / "fly.json"
        sim = subprocess.Popen([*PY, "sim", "--tunnel", tunnel, "--mavlink",
                                f"tcpin:127.0.0.1:{mav}", "--zenoh-listen", endpoint, "--start",
                                "air", "--seed", str(seed), "--quiet", "--stats", str(stats),
                                *timing])
        try:
            start = time.perf_counter()
            subprocess.run([*PY, "fly", "--policy", policy, "--mavlink", f"tcp:127.0.0.1:{mav}",
                            "--tunnel", tunnel, "--zenoh-connect", endpoint, "--result",
                            str(result)], capture_output=True, timeout=600)
            wall = time.perf_counter() - start
        finally:
            sim.terminate()
            sim.wait(30)
        out = json.loads(stats.read_text())
        out["fly"] = json.loads(result.read_text())
        out["wall_incl_startup_s"] = wall
        return out


def corridor(path: Path) -> Path:
    """The basic tunnel's walls, no columns, 75 m long: 30 s at 2 m/s do not reach the goal."""
    return tunnels.save(tunnels.from_dict({
        "name": "corridor75", "description": "benchmark corridor",
        "geometry": {"wall_height": 3.0, "flight_height": 1.5, "goal_x": 65.0,
                     "bounds_x": [-7.0, 72.0]},
        "walls": {"port": [[-5.0, -2.1], [70.0, -2.1]], "starboard": [[-5.0, 2.1], [70.0, 2.1]]},
        "spawn": {"train": {"x": [-5.0, -1.0], "y": [-1.0, 1.0]},
                  "test": {"x": [-4.0, -3.0], "y": [-0.5, 0.5]}}}), path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--policy", default=None)
    ap.add_argument("--tunnel", default=None, help="default: the 75 m corridor")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    policy = args.policy or str(shipped_agents()[0])
    tmp = tempfile.TemporaryDirectory()
    tunnel = args.tunnel or str(corridor(Path(tmp.name) / "corridor75.toml"))

    lock = fly_once(policy, tunnel, ["--lockstep"], args.seed)
    rtf = lock["following_sim_s"] / max(lock["following_wall_s"], 1e-9)
    print(f"lockstep: {lock['fly']['outcome']} after {lock['following_sim_s']:.2f} s simulated "
          f"in {lock['following_wall_s']:.2f} s wall -> real-time factor {rtf:.0f}x "
          f"(target >= 20x: {'ok' if rtf >= 20 else 'BELOW TARGET'}); "
          f"{lock['wall_incl_startup_s']:.1f} s wall with process start-up; "
          f"{lock['fly']['lost_frames']} frames lost")
    rt = fly_once(policy, tunnel, ["--speedup", "1"], args.seed)
    lat = np.array(rt["latency_s"]) * 1e3
    print(f"speedup 1: {rt['fly']['outcome']} after {rt['fly']['time']:.2f} s; frame -> applied "
          f"setpoint latency median {np.median(lat):.2f} ms, p99 {np.percentile(lat, 99):.2f} ms "
          f"over {len(lat)} setpoints")


if __name__ == "__main__":
    main()
