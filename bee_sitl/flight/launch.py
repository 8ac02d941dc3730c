"""`bee-sitl sitl` / `scripts/sitl.py`: the closed loop as separate processes on real protocols.

Starts ``bee-sitl sim`` (world, airframe, autopilot, camera) and ``bee-sitl fly`` (the onboard
policy process) as children on free loopback ports, shows the flight's progress, prints the
outcome, writes a trajectory figure, and ends every child on every exit path, Ctrl-C included.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import tempfile
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from bee_sitl.config import GUST_OPTION, STILL_AIR, WIND_OPTION, option
from bee_sitl.flight.config import DEFAULT_HOME, SENSING_FIELDS, SimConfig, parse_home
from bee_sitl.flight.fleet import (
    PY,
    Vehicle,
    run_fleet,
    sim_command,
    stats_row,
    timing,
    write_stats,
)
from bee_sitl.flight.procs import Children, free_port
from bee_sitl.frames import DEFAULT_VEHICLE, VEHICLE_OPTION, ZENOH_CONFIG_OPTION, parse_endpoint
from bee_sitl.sensing import Range

# the sim's sensing options, passed on to it as they are (one definition: SimConfig's)
_SIM = {f.name: f for f in fields(SimConfig) if f.name in SENSING_FIELDS}

__all__ = ["Children", "LaunchConfig", "free_port", "main", "run"]  # free_port: tests' too


@dataclass
class LaunchConfig:
    """``bee-sitl sitl`` and ``scripts/sitl.py``: one flight; every default here is theirs."""

    policy: str | None = field(default=None, metadata=option(
        "checkpoint .zip or a flow law, bee-law[:NAME,K=V] (default: a shipped agent)"))
    tunnel: str = field(default="basic", metadata=option("tunnel name, index or path"))
    lockstep: bool = field(default=False, metadata=option(
        "deterministic, as fast as the processes allow"))
    speedup: float = field(default=1.0, metadata=option("real time x N", positive=True))
    seed: int = field(default=0, metadata=option("draws the spawn point"))
    start: str = field(default="ground", metadata=option(
        "take off from the floor, or start hovering at the spawn", choices=("ground", "air")))
    vehicle: str = field(default=DEFAULT_VEHICLE, metadata=option(**{
        **VEHICLE_OPTION, "help": "Zenoh keys bee/<vehicle>/...; with --vehicles N the first "
        "of N numbered ids"}))
    vehicles: int = field(default=1, metadata=option(
        "fly N vehicles at once, ids --vehicle, +1, ... (MAVLink system ids the same), the j-th "
        "(from 0) spawned by --seed + j, all through one Zenoh router (docs/router.md)",
        minimum=1, metavar="N"))
    router: str | None = field(default=None, metadata=option(
        "join this running bee-sitl router (e.g. tcp/127.0.0.1:7447) instead of starting one; "
        "even one vehicle then flies through it", parse=parse_endpoint, metavar="ENDPOINT"))
    stats: str | None = field(default=None, metadata=option(
        "write each vehicle's outcome and its sim's timing (frame rate, frame -> setpoint "
        "latency) as JSON here", metavar="FILE"))
    record: str | None = field(default=None, metadata=option(
        "also record the flight (frames, state, commands) to this MCAP file"))
    gcs: str | None = field(default=None, metadata=option(
        "also let a ground station in: a second MAVLink endpoint of the sim, e.g. "
        "tcpin:127.0.0.1:5760 (QGroundControl, MAVProxy --master tcp:127.0.0.1:5760)"))
    home: tuple[float, float, float] = field(default=DEFAULT_HOME, metadata=option(
        "LAT,LON,ALT of the tunnel's origin, where the ground station's map puts the flight",
        parse=parse_home, metavar="LAT,LON,ALT"))
    foxglove: int | None = field(default=None, metadata=option(
        "also serve the flight live to Foxglove on ws://127.0.0.1:PORT (bee-sitl view)",
        parse=int, minimum=1))
    wind: tuple[float, float] = field(default=STILL_AIR, metadata=option(**WIND_OPTION))
    gust: float = field(default=0.0, metadata=option(**GUST_OPTION))
    latency: Range = field(default=0.0, metadata=_SIM["latency"].metadata)
    latency_jitter: float = field(default=0.0, metadata=_SIM["latency_jitter"].metadata)
    observation_age: Range = field(default=0.0, metadata=_SIM["observation_age"].metadata)
    drop: Range = field(default=0.0, metadata=_SIM["drop"].metadata)
    flow_noise: Range = field(default=0.0, metadata=_SIM["flow_noise"].metadata)
    out: str = field(default="figures", metadata=option("folder for the trajectory figure"))
    zenoh_config: str | None = field(default=None, metadata=option(**ZENOH_CONFIG_OPTION))
    zenoh_config_fly: str | None = field(default=None, metadata=option(**{
        **ZENOH_CONFIG_OPTION,
        "help": "fly's Zenoh file, its own user (docs/zenoh-secure-fly.json5); "
                "default: --zenoh-config"}))
    zenoh_config_record: str | None = field(default=None, metadata=option(**{
        **ZENOH_CONFIG_OPTION,
        "help": "record's and view's Zenoh file (docs/zenoh-secure-record.json5); "
                "default: --zenoh-config"}))
    timeout: float = field(default=600.0, metadata=option("wall seconds before giving up",
                                                          positive=True))


def parser() -> argparse.ArgumentParser:
    from bee_sitl.config import add_options

    ap = argparse.ArgumentParser(prog="sitl.py", description=__doc__)
    add_options(ap, LaunchConfig, skip=("lockstep", "speedup"))
    mode = ap.add_mutually_exclusive_group()
    add_options(mode, LaunchConfig, only=("lockstep", "speedup"))
    return ap


def main(argv: list[str] | None = None) -> int:
    """``scripts/sitl.py``: the same job as ``bee-sitl sitl``, errors in one line."""
    from bee_sitl.config import build

    args = build(LaunchConfig, parser().parse_args(argv))
    try:
        return run(args, "sitl.py")
    except (ValueError, OSError) as exc:
        print(f"sitl.py: error: {exc}", file=sys.stderr)
        return 2


def run(args: LaunchConfig, prog: str = "bee-sitl sitl") -> int:
    """One closed-loop flight (``bee-sitl sitl`` and ``scripts/sitl.py``); bad input raises
    ValueError before any child starts, the flight's own failures are its exit status."""
    import tunnels
    from bee_sitl.learning.checkpoint import default_policy, read_meta

    world = tunnels.load(args.tunnel)
    policy = args.policy or str(default_policy())
    meta = read_meta(policy)
    if args.vehicles > 1 or args.router is not None:
        return run_fleet(args, prog, world, policy, meta)

    mav, zen = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{zen}"
    zcfg = {role: ["--zenoh-config", path] if path else [] for role, path in (
        ("sim", args.zenoh_config), ("fly", args.zenoh_config_fly or args.zenoh_config),
        ("record", args.zenoh_config_record or args.zenoh_config))}
    result_file = Path(tempfile.mkstemp(prefix="bee-fly-", suffix=".json")[1])
    sim_stats = (Path(tempfile.mkstemp(prefix="bee-sim-", suffix=".json")[1]) if args.stats
                 else None)
    res = None
    children = Children()

    def on_term(*_: Any) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    code = 1
    try:
        gcs = ["--mavlink", args.gcs] if args.gcs else []
        only = Vehicle(args.vehicle, 1, args.seed, mav)  # system id 1, as it always was
        sim = children.start(sim_command(only, args, meta,
                                         [*gcs, "--zenoh-listen", endpoint, *zcfg["sim"]],
                                         sim_stats))
        recorder = None
        if args.record:
            recorder = children.start([*PY, "record", "--out", args.record, "--zenoh-connect",
                                       endpoint, "--key", f"bee/{args.vehicle}/**", "--quiet",
                                       *zcfg["record"]])
        print(f"{prog}: MAVLink tcp:127.0.0.1:{mav}"
              + (f" and {args.gcs} (ground station)" if args.gcs else "")
              + f", Zenoh {endpoint} (bee-sitl record/view --zenoh-connect {endpoint})",
              file=sys.stderr)
        if args.foxglove is not None:
            children.start([*PY, "view", "--zenoh-connect", endpoint, "--key",
                            f"bee/{args.vehicle}/**", "--port", str(args.foxglove), "--quiet",
                            *zcfg["record"]])
            print(f"{prog}: Foxglove: open ws://127.0.0.1:{args.foxglove}", file=sys.stderr)
        fly = children.start([*PY, "fly", "--policy", policy, "--mavlink",
                              f"tcp:127.0.0.1:{mav}", "--tunnel", args.tunnel,
                              "--zenoh-connect", endpoint, "--vehicle", args.vehicle,
                              "--result", str(result_file), *zcfg["fly"]])
        deadline = time.monotonic() + args.timeout
        while fly.poll() is None:
            if sim.poll() is not None:
                print(f"{prog}: error: the sim exited (status {sim.returncode}) mid-flight",
                      file=sys.stderr)
                break
            if time.monotonic() > deadline:
                print(f"{prog}: error: no outcome after {args.timeout:g} s; stopping",
                      file=sys.stderr)
                break
            time.sleep(0.1)
        code = fly.returncode if fly.returncode is not None else 1
        if recorder is not None:  # let it write its last chunk and summary
            recorder.terminate()
            recorder.wait(30)
        if result_file.stat().st_size:
            res = json.loads(result_file.read_text())
            report(world, res, Path(args.out), args)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; stopping the sim and the onboard process", file=sys.stderr)
        code = 130
    finally:
        children.stop()
        result_file.unlink(missing_ok=True)
        if sim_stats is not None:  # the sim wrote its timing on the way out
            sim = json.loads(sim_stats.read_text()) if sim_stats.stat().st_size else None
            write_stats(args.stats, [stats_row(args.vehicle, 1, args.seed, f"tcp:127.0.0.1:{mav}",
                                               code, res, sim)], None, timing(args))
            sim_stats.unlink(missing_ok=True)
    return code


def report(world: Any, res: dict[str, Any], out: Path, args: LaunchConfig) -> None:
    from bee_sitl.scene import min_clearance
    from bee_sitl.viz import plots

    traj = np.array(res["trajectory"]) if res["trajectory"] else np.zeros((0, 3))
    clearance = min_clearance(world, traj) if len(traj) else float("nan")
    print(f"outcome: {res['outcome']}  time {res['time']:.2f} s  min clearance "
          f"{clearance:.2f} m  frames {res['frames']} ({res['lost_frames']} lost)")
    if len(traj):
        fig = plots.trajectories_figure(world, [(traj, res["outcome"])],
                                        f"closed loop on {world.name}: "
                                        f"{res['outcome']} in {res['time']:.1f} s")
        path = plots.save(fig, out / f"sitl_{world.name}.png")
        print(f"wrote {path}")
