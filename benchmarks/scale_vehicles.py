"""Many vehicles through one Zenoh router: each vehicle's frame rate, latency and frames lost.

Run: python benchmarks/scale_vehicles.py [--vehicles 1 2 4] [--policy ckpt.zip] [--tunnel basic]

For each N, ``scripts/sitl.py --vehicles N --router EP --start air --record`` twice, every
vehicle's numbers from the launcher's ``--stats`` (each sim's own measurements, as
``benchmarks/sitl.py`` takes them):
- ``--lockstep``: frame rate = flow frames per wall second while following setpoints (the
  flight; start-up excluded), i.e. the real-time factor x 20 Hz. Each sim waits only for its
  own fly, so N vehicles share the CPU, not a clock.
- ``--speedup 1`` (real time): latency from a frame's publication to the autopilot applying the
  setpoint that answers it (frame -> router -> fly -> policy -> MAVLink -> sim), median and p99.
- lost: fly's sequence gaps (both runs), the recorder's gaps on that vehicle's flow, and the
  frames its sim published that the recording lacks.
One ``bee-sitl router`` started here carries every run, so the N = 1 row goes through it too.
The vehicles share this machine's cores with one recorder (of ``bee/**``) and the router.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from bee_sitl.flight.procs import free_port
from bee_sitl.learning.checkpoint import shipped_agents

PY = [sys.executable, "-m", "bee_sitl.cli"]
SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "sitl.py"


def _fly(n: int, endpoint: str, timing: list[str], policy: str, tunnel: str, seed: int,
         tmp: Path) -> dict[str, dict[str, Any]]:
    """One launch of N vehicles; per vehicle its ``--stats`` row and what the MCAP holds."""
    from bee_sitl.recording.reader import read

    tag = timing[0].lstrip("-")
    stats, mcap = tmp / f"stats-{n}-{tag}.json", tmp / f"rec-{n}-{tag}.mcap"
    res = subprocess.run([sys.executable, str(SCRIPT), "--vehicles", str(n), "--router",
                          endpoint, "--start", "air", "--tunnel", tunnel, "--seed", str(seed),
                          "--policy", policy, "--record", str(mcap), "--stats", str(stats),
                          "--out", str(tmp), *timing], capture_output=True, text=True,
                         timeout=900)
    if not stats.is_file():
        raise RuntimeError(f"sitl.py --vehicles {n} {' '.join(timing)} failed "
                           f"({res.returncode}):\n{res.stderr[-2000:]}")
    summary = read(mcap).summary or {"messages": {}, "lost": {}}
    rows = {}
    for row in json.loads(stats.read_text())["vehicles"]:
        key = f"bee/{row['vehicle']}/flow"
        published = (row.get("sim") or {}).get("frames", 0)
        row["recorded_lost"] = summary["lost"].get(key, 0)
        row["recorded_missing"] = published - summary["messages"].get(key, 0)
        rows[row["vehicle"]] = row
    return rows


def measure(vehicles: tuple[int, ...] = (1, 2, 4), policy: str | None = None,
            tunnel: str = "basic", seed: int = 0) -> list[dict[str, Any]]:
    """One dict per vehicle of each fleet size: frame rate (lockstep), latency (real time),
    outcomes and frames lost, all through one router started here and ended on return."""
    policy = policy or str(shipped_agents()[0])
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = subprocess.Popen([*PY, "router", "--listen", endpoint], stdout=subprocess.PIPE,
                              text=True)
    out: list[dict[str, Any]] = []
    try:
        if not router.stdout.readline().startswith("router: listening"):
            raise RuntimeError(f"bee-sitl router did not start on {endpoint}")
        with tempfile.TemporaryDirectory(prefix="bee-scale-") as tmp:
            for n in vehicles:
                lock = _fly(n, endpoint, ["--lockstep"], policy, tunnel, seed, Path(tmp))
                real = _fly(n, endpoint, ["--speedup", "1"], policy, tunnel, seed, Path(tmp))
                for vid, a in lock.items():
                    b = real[vid]
                    lat = np.array((b.get("sim") or {}).get("latency_s") or [np.nan]) * 1e3
                    sim = a.get("sim") or {}
                    out.append({
                        "vehicles": n, "vehicle": vid, "lockstep_outcome": a["outcome"],
                        "frame_rate_hz": sim.get("frame_rate_hz"),
                        "real_time_factor": (sim["following_sim_s"] / sim["following_wall_s"]
                                             if sim.get("following_wall_s") else None),
                        "realtime_outcome": b["outcome"],
                        "latency_median_ms": float(np.median(lat)),
                        "latency_p99_ms": float(np.percentile(lat, 99)),
                        "setpoints": int(np.isfinite(lat).sum()),
                        "lost_fly": a.get("lost_frames", 0) + b.get("lost_frames", 0),
                        "lost_recorded": a["recorded_lost"] + b["recorded_lost"],
                        "missing_recorded": a["recorded_missing"] + b["recorded_missing"]})
    finally:
        router.terminate()
        router.wait(30)
    return out


def table(rows: list[dict[str, Any]]) -> str:
    """The rows as docs/router.md quotes them, with each fleet's total frame rate."""
    head = (f"{'N':>2} {'vehicle':>7}  {'lockstep':>9} {'frames/s':>9} {'x real':>7}  "
            f"{'real time':>9} {'median ms':>9} {'p99 ms':>7}  {'lost fly/rec/missing':>20}")
    lines = [head, "-" * len(head)]
    for n in sorted({r["vehicles"] for r in rows}):
        mine = [r for r in rows if r["vehicles"] == n]
        for r in mine:
            fps = r["frame_rate_hz"] or float("nan")
            rtf = r["real_time_factor"] or float("nan")
            lost = f"{r['lost_fly']}/{r['lost_recorded']}/{r['missing_recorded']}"
            lines.append(f"{n:>2} {r['vehicle']:>7}  {r['lockstep_outcome'] or '-':>9} "
                         f"{fps:>9.0f} {rtf:>6.1f}x  {r['realtime_outcome'] or '-':>9} "
                         f"{r['latency_median_ms']:>9.2f} {r['latency_p99_ms']:>7.2f}  "
                         f"{lost:>20}")
        total = sum(r["frame_rate_hz"] or 0.0 for r in mine)
        lines.append(f"{n:>2} {'all':>7}  {'':>9} {total:>9.0f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vehicles", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--policy", default=None)
    ap.add_argument("--tunnel", default="basic")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="also write the rows here")
    args = ap.parse_args(argv)
    rows = measure(tuple(args.vehicles), args.policy, args.tunnel, args.seed)
    print(table(rows))
    if args.json:
        from bee_sitl.jsonfile import write_json

        print(f"wrote {write_json(args.json, rows)}")
    return rows


if __name__ == "__main__":
    main()
