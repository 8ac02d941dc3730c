"""Tunnel validation time against the number of columns: the loader must stay O(n log n).

Run: python benchmarks/tunnel_validation.py [--sizes 400,2000,20000,150000] [--old DIR]
[--timeout S]. Columns stand on a jittered 1 m grid, 9 rows across a 10 m wide tunnel, with
diameters 0.3 .. 0.6 m (seeded), so none overlap and the loader does every check. Prints the
time of ``tunnels.from_dict`` (validation + primitives) for every size, and of ``tunnels.load``
(read + parse + validate) for the sizes whose TOML file fits under ``MAX_FILE_BYTES``.
``--old DIR`` times a different copy of the ``tunnels`` package instead (a directory holding a
``tunnels/`` folder, e.g. an old loader kept outside the repo), each size in a subprocess
killed after ``--timeout`` seconds.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np


def tunnel_dict(n: int, seed: int = 0) -> dict[str, Any]:
    """A valid tunnel with n columns, 9 rows on a jittered 1 m grid."""
    rng = np.random.default_rng(seed)
    length = n // 9 + 12.0
    k = np.arange(n)
    x = 1.0 + k // 9 + rng.uniform(-0.15, 0.15, n)
    y = -4.0 + k % 9 + rng.uniform(-0.15, 0.15, n)
    d = rng.uniform(0.3, 0.6, (n, 2)).round(3)
    return {
        "name": f"bench{n}",
        "geometry": {"wall_height": 3.0, "flight_height": 1.5, "goal_x": length - 10.0,
                     "bounds_x": [-7.0, length - 3.0]},
        "walls": {"port": [[-5.0, -5.0], [length - 5.0, -5.0]],
                  "starboard": [[-5.0, 5.0], [length - 5.0, 5.0]]},
        "columns": [{"x": round(float(a), 3), "y": round(float(b), 3), "dx": float(p),
                     "dy": float(q)} for a, b, (p, q) in zip(x, y, d, strict=True)],
        "spawn": {"train": {"x": [-5.0, -1.0], "y": [-1.0, 1.0]},
                  "test": {"x": [-4.0, -3.0], "y": [-0.5, 0.5]}},
    }


def toml_text(data: dict[str, Any]) -> str:
    """The dict as a tunnel file (the generator's writer needs a Tunnel, which needs a load)."""
    g, w = data["geometry"], data["walls"]
    out = [f'name = "{data["name"]}"', "", "[geometry]"]
    out += [f"{k} = {v}" for k, v in g.items()]
    out += ["", "[walls]", f"port = {w['port']}", f"starboard = {w['starboard']}"]
    for c in data["columns"]:
        out += ["[[columns]]", f"x = {c['x']}", f"y = {c['y']}", f"dx = {c['dx']}",
                f"dy = {c['dy']}"]
    for which, r in data["spawn"].items():
        out += [f"[spawn.{which}]", f"x = {r['x']}", f"y = {r['y']}"]
    return "\n".join(out) + "\n"


def time_one(n: int) -> tuple[float, float | None, int]:
    """(from_dict s, load s or None, file bytes) for n columns, in this process."""
    import tunnels

    data = tunnel_dict(n)
    t0 = time.perf_counter()
    assert len(tunnels.from_dict(data).columns) == n
    t_dict = time.perf_counter() - t0
    text = toml_text(data)
    size = len(text.encode())
    t_load = None
    if size <= getattr(tunnels, "MAX_FILE_BYTES", float("inf")):
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "bench.toml"
            path.write_text(text)
            t0 = time.perf_counter()
            assert len(tunnels.load(path).columns) == n
            t_load = time.perf_counter() - t0
    return t_dict, t_load, size


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="400,2000,20000,150000")
    ap.add_argument("--old", default=None, help="directory holding another tunnels/ package")
    ap.add_argument("--timeout", type=float, default=120.0)
    ap.add_argument("--one", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one is not None:  # child run: print the numbers for one size
        print(*time_one(args.one))
        return
    print(f"{'columns':>8} {'file kB':>8} {'from_dict s':>12} {'load s':>8}")
    for n in (int(s) for s in args.sizes.split(",")):
        cmd = [sys.executable, __file__, "--one", str(n)]
        env = None
        if args.old:
            import os

            env = dict(os.environ, PYTHONPATH=str(Path(args.old).resolve()), PYTHONSAFEPATH="1")
        try:
            out = subprocess.run(cmd, capture_output=True, text=True, check=True, env=env,
                                 timeout=args.timeout).stdout.split()
        except subprocess.TimeoutExpired:
            print(f"{n:>8} {'':>8} {f'> {args.timeout:g}':>12} {'-':>8}", flush=True)
            continue
        t_dict, t_load, size = float(out[0]), out[1], int(out[2])
        load = "n/a" if t_load == "None" else f"{float(t_load):.3f}"
        print(f"{n:>8} {size / 1000:>8.0f} {t_dict:>12.3f} {load:>8}", flush=True)


if __name__ == "__main__":
    main()
