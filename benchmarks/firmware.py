"""The shipped agents flown by real firmware: ArduCopter and PX4 SITL, each in two modes.

Given the user's own firmware builds (this project ships and builds neither), every flight
is one shipped agent over one tunnel, with the firmware started afresh:

- ``ardupilot-json``: ArduCopter's SITL flies our airframe through its JSON physics backend
  (``bee-sitl sim --physics-for ardupilot``);
- ``ardupilot-pose``: ArduCopter flies its own SITL physics (``--model X``), the tunnel only
  virtual (``bee-sitl sim --pose-from``, on SERIAL1);
- ``px4-hil``: PX4's SITL flies our airframe through its simulator interface (``bee-sitl sim
  --physics-for px4``, airframe 10016 with ``vehicle/airframe/px4-quad450.params``);
- ``px4-pose``: PX4 flies its own SIH physics (``sihsim_quadx``), the tunnel only virtual
  (pose-from on PX4's ground-station link).

``bee-sitl fly`` flies the agent in each (``--autopilot`` detected). The table gives each
flight's outcome, its time to the goal and its minimum clearance (over the trajectory fly
recorded from the frames, by the scene's collision rule: below the rotor radius, 0.339 m, is a
touch). Firmware binds more than loopback, so as root the script runs itself, and everything it
starts, in a network namespace of its own that has only loopback (``unshare -n``), with a
/tmp of its own; fixed ports are then safe.

``--speedup N`` runs the firmware's clock (and our lockstep sims' pace) at N x wall time: the
wall-clock time fly takes from a frame to its setpoint (Zenoh, the policy, MAVLink: a few ms)
then counts N x in simulated time, so N > 1 adds latency the vehicle would not have.

Run: python benchmarks/firmware.py --ardupilot PATH/build/sitl/bin/arducopter
                                   --px4 PATH/build/px4_sitl_default
                                   [--modes ardupilot-json,ardupilot-pose,px4-hil,px4-pose]
                                   [--agents 0-3] [--tunnels 1-6] [--speedup 1] [--out DIR]
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import tunnels
from bee_sitl.flight.procs import Children
from bee_sitl.flight.px4_params import environment as px4_environment
from bee_sitl.learning.checkpoint import shipped_agents
from bee_sitl.scene import min_clearance
from vehicle.airframe import ROOT_DIR as AIRFRAME_DIR
from vehicle.autopilot import DEFAULT_HOME

MODES = ("ardupilot-json", "ardupilot-pose", "px4-hil", "px4-pose")
BIN = Path(sys.executable).parent
NETNS_FLAG = "BEE_FIRMWARE_NETNS"  # set inside the namespace this script made for itself
FLIGHT_TIMEOUT_S = 300.0  # wall seconds for one flight, arming and landing included
# wall s (at speed-up 1) from starting the firmware to starting fly: ArduCopter's init, and on
# its own physics its first position estimate (about 45 s), without which pose-from has no
# frame for fly; PX4 boots in about 5 s
SETTLE_S = {"ardupilot-json": 10.0, "ardupilot-pose": 45.0, "px4-hil": 5.0, "px4-pose": 8.0}
HOME = ",".join(f"{v:g}" for v in DEFAULT_HOME) + ",0"  # ArduPilot's --home LAT,LON,ALT,YAW


@dataclass
class Flight:
    mode: str
    agent: str
    tunnel: str
    outcome: str
    time_s: float
    clearance_m: float
    wall_s: float
    exit_code: int


def ardupilot_defaults(binary: Path, given: str | None) -> Path:
    """copter.parm of the checkout the binary was built in (or the one given)."""
    if given:
        return Path(given)
    for parent in binary.resolve().parents:
        p = parent / "Tools/autotest/default_params/copter.parm"
        if p.is_file():
            return p
    raise SystemExit(f"--ardupilot {binary}: no Tools/autotest/default_params/copter.parm above "
                     "it; give --ardupilot-defaults PATH/copter.parm")


def commands(mode: str, args: argparse.Namespace, tunnel: str
             ) -> tuple[list[tuple[str, list[str], dict[str, str]]], list[str]]:
    """The processes of one flight, in start order (name, argv, extra env), and fly's extra
    options."""
    bee, s = str(BIN / "bee-sitl"), f"{args.speedup:g}"
    sim = [bee, "sim", "--tunnel", tunnel, "--quiet"]
    if mode.startswith("ardupilot"):
        ap = Path(args.ardupilot)
        copter = ardupilot_defaults(ap, args.ardupilot_defaults)
        base = [str(ap), "--home", HOME, "-w", "--serial0", "tcp:0", "--speedup", s]
        if mode == "ardupilot-json":
            defaults = f"{copter},{AIRFRAME_DIR / 'ardupilot-quad450.parm'}"
            return ([("sim", [*sim, "--physics-for", "ardupilot"], {}),
                     ("arducopter", [*base, "--model", "JSON:127.0.0.1", "--defaults",
                                     defaults], {})],
                    ["--mavlink", "tcp:127.0.0.1:5760"])
        defaults = f"{copter},{copter.with_name('copter-X.parm')}"
        return ([("arducopter", [*base, "--model", "X", "--defaults", defaults], {}),
                 ("sim", [*sim, "--pose-from", "tcp:127.0.0.1:5762"], {})],
                ["--mavlink", "tcp:127.0.0.1:5760"])
    build = Path(args.px4)
    px4 = [str(build / "bin/px4"), "-d", "-w", "px4", str(build / "etc")]
    extra = dict(e.split("=", 1) for e in args.px4_env)
    fly = ["--autopilot", "px4", "--mavlink", "udpin:127.0.0.1:14540"]
    if mode == "px4-hil":
        return ([("sim", [*sim, "--physics-for", "px4", "--speedup", s], {}),
                 ("px4", px4, {**px4_environment(), **extra})], fly)
    sih = {"PX4_SIM_MODEL": "sihsim_quadx", "PX4_SIMULATOR": "sihsim",
           "PX4_SIM_SPEED_FACTOR": s, **extra}
    return ([("px4", px4, sih), ("sim", [*sim, "--pose-from", "udpin:127.0.0.1:14550"], {})],
            fly)


def fly_one(mode: str, agent: Path, tunnel: str, args: argparse.Namespace, out: Path) -> Flight:
    """One flight with fresh firmware in its own folder; every process ended afterwards."""
    where = out / mode / f"{agent.stem}-{tunnel}"
    shutil.rmtree(where, ignore_errors=True)
    where.mkdir(parents=True)
    procs, fly_args = commands(mode, args, tunnel)
    kids = Children()
    t0 = time.monotonic()
    code = -1
    try:
        for name, argv, env in procs:
            log = (where / f"{name}.log").open("w")
            kids.start(argv, cwd=where, env={**os.environ, **env}, stdout=log,
                       stderr=subprocess.STDOUT, start_new_session=True)
            time.sleep(1.0)
        time.sleep(SETTLE_S[mode] / args.speedup)
        with (where / "fly.log").open("w") as log:
            fly = kids.start([str(BIN / "bee-sitl"), "fly", "--policy", str(agent), "--tunnel",
                              tunnel, "--result", "result.json", *fly_args],
                             cwd=where, stdout=log, stderr=subprocess.STDOUT)
            try:
                code = fly.wait(FLIGHT_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                code = -9
    finally:
        kids.stop()
    wall = time.monotonic() - t0
    result = where / "result.json"
    if not result.is_file():
        return Flight(mode, agent.stem, tunnel, f"no result (exit {code})", float("nan"),
                      float("nan"), wall, code)
    res = json.loads(result.read_text())
    path = np.array(res["trajectory"], float).reshape(-1, 3)
    d = min_clearance(tunnels.load(tunnel), path) if len(path) else float("nan")
    return Flight(mode, agent.stem, tunnel, res["outcome"], float(res["time"]), d, wall, code)


def table(flights: list[Flight], speedup: float) -> str:
    lines = [f"speedup {speedup:g}: fly's wall-clock latency counts {speedup:g}x in sim time",
             "| mode | agent | tunnel | outcome | time [s] | min clearance [m] | wall [s] |",
             "|---|---|---|---|---|---|---|"]
    lines += [f"| {f.mode} | {f.agent} | {f.tunnel} | {f.outcome} | {f.time_s:.2f} | "
              f"{f.clearance_m:.2f} | {f.wall_s:.0f} |" for f in flights]
    lines.append("")
    for mode in dict.fromkeys(f.mode for f in flights):
        mine = [f for f in flights if f.mode == mode]
        ok = sum(f.outcome == "success" for f in mine)
        lines.append(f"{mode}: {ok} of {len(mine)} reached the goal")
    return "\n".join(lines)


def indices(spec: str, n: int) -> list[int]:
    """'0-3', '0,2' or '1': agent indices, each below ``n``."""
    out: list[int] = []
    for part in spec.split(","):
        lo, _, hi = part.partition("-")
        out += range(int(lo), int(hi or lo) + 1)
    if not out or not all(0 <= i < n for i in out):
        raise SystemExit(f"--agents {spec}: indices 0-{n - 1}")
    return out


def in_own_netns(argv: list[str]) -> None:
    """Run again inside network and mount namespaces of its own (as root), unless already:
    loopback only, and a /tmp of its own, where PX4 keeps its daemon's socket
    (/tmp/px4-sock-N), which another PX4 on the machine would otherwise share."""
    if os.environ.get(NETNS_FLAG) == "1" or os.geteuid() != 0 or not shutil.which("unshare"):
        return
    script = 'ip link set lo up && mount -t tmpfs tmpfs /tmp && exec "$@"'
    cmd = ["unshare", "-n", "-m", "sh", "-c", script, "sh", sys.executable, *argv]
    raise SystemExit(subprocess.call(cmd, env={**os.environ, NETNS_FLAG: "1"}))


def main() -> None:
    ap = argparse.ArgumentParser(prog="benchmarks/firmware.py", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ardupilot", help="ArduCopter SITL binary (build/sitl/bin/arducopter)")
    ap.add_argument("--ardupilot-defaults", help="its copter.parm (default: found above the "
                    "binary, in Tools/autotest/default_params)")
    ap.add_argument("--px4", help="PX4 SITL build folder (build/px4_sitl_default: bin/px4, etc)")
    ap.add_argument("--px4-env", action="append", default=[], metavar="NAME=VALUE",
                    help="extra environment for PX4 (repeatable), e.g. PX4_PARAM_X=1")
    ap.add_argument("--modes", default=None,
                    help=f"comma-separated of {', '.join(MODES)} (default: all the given "
                         "firmware has)")
    ap.add_argument("--agents", default="0-3", help="shipped paper agents (default: 0-3)")
    ap.add_argument("--tunnels", default="1-6", help="tunnel spec (default: 1-6)")
    ap.add_argument("--speedup", type=float, default=1.0,
                    help="firmware clock x wall time (default: 1; see above)")
    ap.add_argument("--out", type=Path, default=Path("runs/firmware"),
                    help="each flight's logs, and flights.csv (default: runs/firmware)")
    args = ap.parse_args()
    modes = (args.modes.split(",") if args.modes else
             [m for m in MODES if (args.ardupilot if m.startswith("ardupilot") else args.px4)])
    bad = [m for m in modes if m not in MODES]
    if bad or not modes:
        ap.error(f"--modes {args.modes}: choose from {', '.join(MODES)}, and give the firmware "
                 "(--ardupilot, --px4) they need")
    for m in modes:
        path = args.ardupilot if m.startswith("ardupilot") else args.px4
        if not path or not Path(path).exists():
            ap.error(f"mode {m} needs {'--ardupilot' if m.startswith('ardupilot') else '--px4'}"
                     f" (got {path!r})")
    in_own_netns(sys.argv)
    agents = shipped_agents()
    picked = [agents[i] for i in indices(args.agents, len(agents))]
    names = tunnels.parse_spec(args.tunnels)
    args.out = args.out.resolve()
    flights: list[Flight] = []
    total = len(modes) * len(picked) * len(names)
    for mode in modes:
        for agent in picked:
            for t in names:
                f = fly_one(mode, agent, t, args, args.out)
                flights.append(f)
                print(f"[{len(flights)}/{total}] {mode} {f.agent} {t}: {f.outcome}, "
                      f"{f.time_s:.2f} s, clearance {f.clearance_m:.2f} m ({f.wall_s:.0f} s wall)",
                      flush=True)
    with (args.out / "flights.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(Flight.__dataclass_fields__)
        w.writerows([list(vars(f).values()) for f in flights])
    print(table(flights, args.speedup))
    print(f"wrote {args.out / 'flights.csv'}")


if __name__ == "__main__":
    main()
