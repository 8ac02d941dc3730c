"""Many vehicles at once (``sitl.py --vehicles N``, or ``--router``): N sims and N fly
processes through one Zenoh router, and one recorder of them all.

The j-th vehicle (from 0) is vehicle ``--vehicle + j`` on Zenoh (``bee/<id>/...``) and on
MAVLink (system id the same number), spawned by ``--seed + j`` so no two fly the same path, with
a MAVLink port of its own; its fly connects to that port and subscribes to its own keys only.
Each sim is a world of its own: vehicles in the same tunnel do not see each other and fly
through each other (no collisions between them). Every Zenoh session (sims, flies, recorder,
viewer) is a *client* of one router (a ``bee-sitl router`` child on a free loopback port, or
``--router``), so nothing but the router listens and a vehicle on another machine joins by
pointing ``--zenoh-connect`` at it (docs/router.md). In lockstep each sim waits for its own
fly's setpoints only: the waiting is on its own MAVLink link.
"""

from __future__ import annotations

import contextlib
import json
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bee_sitl.flight.config import SENSING_FIELDS
from bee_sitl.flight.procs import Children, camera_args, free_port, free_ports

PY = [sys.executable, "-m", "bee_sitl.cli"]
RECORDER_WAIT_S = 60.0  # for the recorder's subscription to reach the router (its imports)
# After the sims closed, what is still queued for the recorder (Zenoh's queues, the sockets'
# buffers, its own callback queue: hundreds of frames at the free-running sims' 200 Hz after
# landing) crosses the router; the recorder has it all when its file holds every frame each sim
# published and every command each fly sent. The file is counted once it has been quiet for
# QUIET_S (it flushes every chunk of ~2 frames); no growth for STALL_S means nothing more comes.
QUIET_S, STALL_S, DRAIN_S = 1.0, 15.0, 300.0


@dataclass(frozen=True)
class Vehicle:
    """One vehicle of the fleet: its keys ``bee/<id>/...``, MAVLink system id, seed, port."""

    id: str
    sysid: int
    seed: int
    mavlink_port: int

    @property
    def keys(self) -> str:
        return f"bee/{self.id}/**"


def vehicles(first: str, n: int, seed: int, ports: list[int]) -> list[Vehicle]:
    """Ids ``first``, ``first`` + 1, ... (numbers, which are also the MAVLink system ids),
    seeds ``seed`` + j, the j-th port; one vehicle may keep any id (system id 1 if it is not a
    number 1-255), as ``--vehicle`` always could."""
    if len(set(ports)) != n:
        raise ValueError(f"{n} vehicles need {n} distinct MAVLink ports, got {ports}")
    if n == 1 and not (first.isdigit() and 1 <= int(first) <= 255):
        return [Vehicle(first, 1, seed, ports[0])]
    if not first.isdigit():
        raise ValueError(f"--vehicle {first!r} with --vehicles {n}: the ids are numbered from "
                         "--vehicle; give a number (the first id) or leave it out")
    k = int(first)
    if k < 1 or k + n - 1 > 255:
        raise ValueError(f"--vehicle {first} with --vehicles {n}: ids {k}..{k + n - 1} are also "
                         "MAVLink system ids, which must be 1-255")
    return [Vehicle(str(k + j), k + j, seed + j, ports[j]) for j in range(n)]


def client(endpoint: str) -> list[str]:
    """A session that listens nowhere and reaches everything through the router."""
    return ["--zenoh-mode", "client", "--zenoh-connect", endpoint]


def timing(args: Any) -> list[str]:
    return ["--lockstep"] if args.lockstep else ["--speedup", str(args.speedup)]


def sim_command(v: Vehicle, args: Any, meta: dict[str, Any], links: list[str],
                stats: Path | None) -> list[str]:
    """``bee-sitl sim`` for vehicle ``v`` of a launch (``args``: a ``LaunchConfig``) flying
    ``meta``'s checkpoint: its id, system id, seed and MAVLink port, then ``links`` (how it
    joins Zenoh, a ground station's endpoint) and where it writes its timing. The one builder
    of the sim's command line, for one vehicle (``launch.run``) and a fleet alike."""
    from bee_sitl.learning.checkpoint import env_kwargs

    return [*PY, "sim", "--tunnel", args.tunnel, "--mavlink", f"tcpin:127.0.0.1:{v.mavlink_port}",
            *links, "--home", ",".join(f"{x:.9g}" for x in args.home),
            "--start", args.start, "--seed", str(v.seed),
            "--airframe", env_kwargs(meta)["airframe"], "--vehicle", v.id,
            "--sysid", str(v.sysid), "--wind", ",".join(f"{x:.9g}" for x in args.wind),
            "--gust", f"{args.gust:.9g}", "--quiet",
            *(["--stats", str(stats)] if stats else []), *timing(args),
            *camera_args(meta["env"]["camera"]), *sensing_args(args)]


def sensing_args(args: Any) -> list[str]:
    """The launch's latency, frame age, drops and flow noise as the sim's flags (only those
    set: a flight without them runs the sim's plain path)."""
    out = []
    for name in SENSING_FIELDS:
        v = getattr(args, name, 0.0)
        if v != 0.0:
            text = ":".join(f"{x:.9g}" for x in v) if isinstance(v, tuple) else f"{v:.9g}"
            out += [f"--{name.replace('_', '-')}", text]
    return out


def sim_args(v: Vehicle, args: Any, endpoint: str, meta: dict[str, Any],
             stats: Path) -> list[str]:
    """A fleet's sim for vehicle ``v``: a client of the router at ``endpoint``."""
    return sim_command(v, args, meta, client(endpoint), stats)


def fly_args(v: Vehicle, args: Any, policy: str, endpoint: str, result: Path) -> list[str]:
    """``bee-sitl fly`` for vehicle ``v``: its own sim's port, its own keys."""
    return [*PY, "fly", "--policy", policy, "--mavlink", f"tcp:127.0.0.1:{v.mavlink_port}",
            "--tunnel", args.tunnel, *client(endpoint), "--vehicle", v.id,
            "--result", str(result)]


def record_args(args: Any, endpoint: str) -> list[str]:
    """One recorder of every vehicle (``bee/**``)."""
    return [*PY, "record", "--out", args.record, *client(endpoint), "--key", "bee/**",
            "--quiet"]


def _refuse(args: Any) -> None:
    """What the fleet cannot do yet, said before anything starts."""
    if args.gcs:
        raise ValueError("--gcs with --vehicles/--router: connect a ground station to a "
                         "vehicle's own MAVLink port instead (printed at start)")
    if args.zenoh_config or args.zenoh_config_fly or args.zenoh_config_record:
        raise ValueError("--zenoh-config with --vehicles/--router: through a router the access "
                         "control belongs on the router (bee-sitl router --zenoh-config, "
                         "docs/router.md); the example files are for one sim")


def reachable(endpoint: str) -> None:
    """A client session to ``endpoint`` opens (then closes), or one OSError line."""
    from bee_sitl.frames import open_session, zenoh_config

    try:
        open_session(zenoh_config(connect=[endpoint], mode="client")).close()
    except OSError as exc:
        raise OSError(f"--router {endpoint}: {exc}; is bee-sitl router running there?") \
            from None


def wait_subscribed(endpoint: str, key: str, timeout: float) -> bool:
    """Whether a subscriber of ``key`` (the recorder) is known to the router within
    ``timeout``: a probe publisher's matching status, Zenoh's own, so no frame is published
    before the recorder hears it."""
    from bee_sitl.frames import open_session, zenoh_config

    session = open_session(zenoh_config(connect=[endpoint], mode="client"))
    try:
        probe = session.declare_publisher(key)
        deadline = time.monotonic() + timeout
        while not probe.matching_status.matching:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.05)
        probe.undeclare()
        return True
    finally:
        session.close()


def wait_recorded(path: Path, expected: dict[str, int], quiet: float = QUIET_S,
                  stall: float = STALL_S, timeout: float = DRAIN_S) -> bool:
    """Whether the recording at ``path`` holds ``expected`` messages per topic (at least)
    before it stops growing for ``stall`` seconds or ``timeout`` passes; it is counted
    (``topic_counts``) each time it has been quiet for ``quiet`` seconds."""
    from bee_sitl.recording.reader import topic_counts

    deadline = time.monotonic() + timeout
    size, since, counted = -1, time.monotonic(), -1
    while time.monotonic() < deadline:
        now = path.stat().st_size if path.exists() else 0
        if now != size:
            size, since = now, time.monotonic()
        elif time.monotonic() - since >= quiet and counted != size:
            counted = size
            have = topic_counts(path)
            if all(have.get(k, 0) >= n for k, n in expected.items()):
                return True
        if time.monotonic() - since >= stall:
            return False
        time.sleep(0.1)
    return False


def run_fleet(args: Any, prog: str, world: Any, policy: str, meta: dict[str, Any]) -> int:
    """The fleet's flight (``args``: a ``LaunchConfig``): every child ended on every exit path,
    the router last; the status is 0 if every vehicle succeeded, else the worst fly status."""
    _refuse(args)
    own_router = args.router is None
    router_port = free_port() if own_router else None
    ports = free_ports(args.vehicles, taken=[router_port] if router_port else [])
    fleet = vehicles(args.vehicle, args.vehicles, args.seed, ports)
    endpoint = args.router or f"tcp/127.0.0.1:{router_port}"
    tmp = tempfile.TemporaryDirectory(prefix="bee-fleet-")
    folder = Path(tmp.name)
    routers, children = Children(), Children()

    def on_term(*_: Any) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    code = 1
    try:
        router = None
        if own_router:
            router = routers.start([*PY, "router", "--listen", endpoint], prefix="")
            if routers.relay(router).wait_for("router: listening", 60.0) is None:
                raise OSError(f"the Zenoh router did not start on {endpoint}"
                              + (f" (status {router.poll()})" if router.poll() else ""))
        else:  # fail in one line now, not in every child later
            reachable(endpoint)
        print(f"{prog}: Zenoh router {endpoint} ({'started' if own_router else 'given'}); "
              f"others join with --zenoh-mode client --zenoh-connect {endpoint}",
              file=sys.stderr)
        recorder = None
        if args.record:
            recorder = children.start(record_args(args, endpoint), prefix="")
            if not wait_subscribed(endpoint, f"bee/{fleet[0].id}/flow", RECORDER_WAIT_S):
                raise OSError(f"the recorder did not subscribe through {endpoint}")
        if args.foxglove is not None:
            children.start([*PY, "view", *client(endpoint), "--key", "bee/**", "--port",
                            str(args.foxglove), "--quiet"], prefix="")
            print(f"{prog}: Foxglove: open ws://127.0.0.1:{args.foxglove}", file=sys.stderr)
        sims = [children.start(sim_args(v, args, endpoint, meta, folder / f"sim-{v.id}.json"),
                               prefix=f"vehicle {v.id}: ") for v in fleet]
        for v in fleet:
            print(f"{prog}: vehicle {v.id}: MAVLink tcp:127.0.0.1:{v.mavlink_port} (system id "
                  f"{v.sysid}), seed {v.seed}, Zenoh {v.keys}", file=sys.stderr)
        flies = [children.start(fly_args(v, args, policy, endpoint, folder / f"fly-{v.id}.json"),
                                prefix=f"vehicle {v.id}: ") for v in fleet]
        _watch(prog, fleet, sims, flies, router, time.monotonic() + args.timeout, args.timeout)
        codes = [f.returncode if f.returncode is not None else 1 for f in flies]
        for p in sims:  # they write their stats on the way out
            p.terminate()
        for p in sims:
            with contextlib.suppress(subprocess.TimeoutExpired):  # then killed by stop()
                p.wait(30)
        if recorder is not None:
            wait_recorded(Path(args.record), _published(fleet, folder))
            recorder.terminate()  # it writes its last chunk and summary
            with contextlib.suppress(subprocess.TimeoutExpired):
                recorder.wait(30)
        rows = [_row(v, c, folder) for v, c in zip(fleet, codes, strict=True)]
        recorded = _recorded(args.record) if args.record else None
        report(world, fleet, rows, recorded, Path(args.out), endpoint)
        if args.stats:
            write_stats(args.stats, rows, endpoint, timing(args))
        code = 0 if not any(codes) else max(codes)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; stopping {len(fleet)} sims, their fly processes"
              + (" and the router" if own_router else ""), file=sys.stderr)
        code = 130
    finally:
        children.stop()
        routers.stop()  # last: the others close their sessions through it
        tmp.cleanup()
    return code


def _watch(prog: str, fleet: list[Vehicle], sims: list[subprocess.Popen],
           flies: list[subprocess.Popen], router: subprocess.Popen | None, deadline: float,
           timeout: float) -> None:
    """Until every fly has ended, the router died, or the deadline. A vehicle whose fly ended
    (landed) has its sim ended at once: its recording stops with its flight, and the others
    get the CPU. A sim that dies mid-flight is said once (its fly then loses the link and
    ends by itself)."""
    said: set[str] = set()
    while any(f.poll() is None for f in flies):
        for v, s, f in zip(fleet, sims, flies, strict=True):
            if f.poll() is not None and s.poll() is None:
                s.terminate()  # it writes its stats on the way out
            elif s.poll() is not None and f.poll() is None and v.id not in said:
                said.add(v.id)
                print(f"{prog}: error: vehicle {v.id}'s sim exited (status {s.returncode}) "
                      "mid-flight", file=sys.stderr)
        if router is not None and router.poll() is not None:
            print(f"{prog}: error: the Zenoh router exited (status {router.returncode})",
                  file=sys.stderr)
            return
        if time.monotonic() > deadline:
            print(f"{prog}: error: no outcome after {timeout:g} s; stopping", file=sys.stderr)
            return
        time.sleep(0.1)


def _row(v: Vehicle, code: int, folder: Path) -> dict[str, Any]:
    """One vehicle's outcome (fly's result) and its sim's timing (``--stats``)."""
    res = _json(folder / f"fly-{v.id}.json")
    return stats_row(v.id, v.sysid, v.seed, f"tcp:127.0.0.1:{v.mavlink_port}", code, res,
                     _json(folder / f"sim-{v.id}.json"))


def _published(fleet: list[Vehicle], folder: Path) -> dict[str, int]:
    """Each vehicle's frames (its sim's stats) and commands (one per frame its fly answered)."""
    out: dict[str, int] = {}
    for v in fleet:
        sim, res = _json(folder / f"sim-{v.id}.json"), _json(folder / f"fly-{v.id}.json")
        out[f"bee/{v.id}/flow"] = sim["frames"] if sim else 0
        out[f"bee/{v.id}/command"] = res["frames"] if res else 0
    return out


def _json(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.is_file() and path.stat().st_size else None


def stats_row(vehicle: str, sysid: int, seed: int, mavlink: str, code: int,
              res: dict[str, Any] | None, sim: dict[str, Any] | None) -> dict[str, Any]:
    """What ``--stats`` writes of one vehicle; the frame rate is frames per wall second while
    following setpoints (the flight), as ``benchmarks/sitl.py`` measures it."""
    from bee_sitl.task import Task

    row: dict[str, Any] = {"vehicle": vehicle, "sysid": sysid, "seed": seed,
                           "mavlink": mavlink, "exit": code, "outcome": None}
    if res is not None:
        row.update({k: v for k, v in res.items() if k != "trajectory"})
        row["trajectory"] = res["trajectory"]
    if sim is not None:
        wall = sim["following_wall_s"]
        row["sim"] = {**sim, "frame_rate_hz": (sim["following_sim_s"] / Task().dt / wall
                                               if wall > 0 else None)}
    return row


def write_stats(path: str, rows: list[dict[str, Any]], router: str | None,
                timing_args: list[str]) -> None:
    from bee_sitl.jsonfile import write_json

    write_json(path, {"router": router, "timing": " ".join(timing_args), "vehicles": rows})


def _recorded(path: str) -> dict[str, Any] | None:
    """The recorder's own counts per key (``messages``, ``lost``), from the file's summary."""
    from bee_sitl.recording.reader import read

    try:
        return read(path).summary
    except (OSError, ValueError):
        return None


def report(world: Any, fleet: list[Vehicle], rows: list[dict[str, Any]],
           recorded: dict[str, Any] | None, out: Path, endpoint: str) -> None:
    """A line per vehicle (the one-vehicle launcher's line), the summary, one figure."""
    from bee_sitl.scene import min_clearance
    from bee_sitl.viz import plots

    flights = []
    for v, row in zip(fleet, rows, strict=True):
        if row["outcome"] is None:
            print(f"vehicle {v.id}: no outcome (fly exit status {row['exit']})")
            continue
        traj = np.array(row["trajectory"]) if row["trajectory"] else np.zeros((0, 3))
        clearance = min_clearance(world, traj) if len(traj) else float("nan")
        print(f"vehicle {v.id}: outcome: {row['outcome']}  time {row['time']:.2f} s  min "
              f"clearance {clearance:.2f} m  frames {row['frames']} ({row['lost_frames']} lost)")
        if recorded is not None and row.get("sim"):
            key, got = f"bee/{v.id}/flow", recorded["messages"]
            print(f"vehicle {v.id}: recorded {got.get(key, 0)} of the {row['sim']['frames']} "
                  f"frames its sim published ({recorded['lost'].get(key, 0)} lost) and "
                  f"{got.get(f'bee/{v.id}/command', 0)} of its fly's {row['frames']} commands")
        if len(traj):
            flights.append((traj, row["outcome"]))
    done = [r["outcome"] for r in rows if r["outcome"] is not None]
    tally = ", ".join(f"{done.count(o)} {o}" for o in sorted(set(done))) or "no outcome"
    print(f"fleet: {len(fleet)} vehicles through {endpoint}: {tally}; "
          f"{sum(r.get('frames', 0) for r in rows)} frames, "
          f"{sum(r.get('lost_frames', 0) for r in rows)} lost")
    if flights:
        fig = plots.trajectories_figure(world, flights, f"{len(fleet)} vehicles on "
                                        f"{world.name}: {tally}")
        print(f"wrote {plots.save(fig, out / f'sitl_{world.name}.png')}")
