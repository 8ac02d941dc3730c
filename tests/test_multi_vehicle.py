"""Many vehicles through one Zenoh router: `bee-sitl router`, `sitl.py --vehicles N`.

Fast: the router's Zenoh config, its endpoints, a real router routing between two clients by
key and ending on SIGTERM, the fleet's numbering and each child's command line read back by
the real `sim`/`fly` parsers. Slow (real sims, flies, recorder, router): two vehicles in lockstep
reach the goal on the paths the in-process env flies from their seeds, nothing lost, the MCAP
holding every frame of each; Ctrl-C with `--router` ends every child but the given router.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_hostile_cli import one_line_error
from test_sitl import in_process_trajectory

from bee_sitl.cli import COMMANDS, _glue_negative_values, _parser
from bee_sitl.cli.options import camera_default, camera_from_args
from bee_sitl.config import build
from bee_sitl.flight import procs
from bee_sitl.flight.fleet import Vehicle, fly_args, record_args, sim_args, vehicles
from bee_sitl.flight.launch import LaunchConfig, free_port
from bee_sitl.flight.launch import main as sitl_main
from bee_sitl.flight.router import RouterConfig, router_config
from bee_sitl.frames import parse_endpoint, zenoh_config
from bee_sitl.learning.checkpoint import read_meta, shipped_agents

zenoh = pytest.importorskip("zenoh")
pytestmark = pytest.mark.timeout(120)
PY = [sys.executable, "-m", "bee_sitl.cli"]
SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "sitl.py"


def get(cfg: Any, key: str) -> Any:
    return json.loads(cfg.get_json(key))


# ---- the router's config --------------------------------------------------------------------
def test_router_config_is_a_router_on_its_endpoints_with_multicast_off() -> None:
    cfg = router_config(RouterConfig(listen=("tcp/127.0.0.1:7501", "tcp/127.0.0.1:7502"),
                                     connect=("tcp/10.1.2.3:7447",)))
    assert get(cfg, "mode") == "router"
    assert get(cfg, "listen/endpoints") == ["tcp/127.0.0.1:7501", "tcp/127.0.0.1:7502"]
    assert get(cfg, "connect/endpoints") == ["tcp/10.1.2.3:7447"]
    assert get(cfg, "scouting/multicast/enabled") is False
    assert get(cfg, "transport/shared_memory/enabled") is False  # frames copied: none lost


def test_the_router_listens_on_loopback_by_default() -> None:
    assert RouterConfig().listen == ("tcp/127.0.0.1:7447",)
    assert get(router_config(RouterConfig()), "connect/endpoints") == []


@pytest.mark.parametrize("text", ["tcp/127.0.0.1:7447", "tcp/0.0.0.0:7447", "udp/[::1]:7447",
                                  "tls/router.example:7447", "tcp/10.0.0.1:7447#iface=eth0"])
def test_endpoints_zenoh_and_we_accept(text: str) -> None:
    assert parse_endpoint(text) == text


@pytest.mark.parametrize("text", ["", "7447", "tcp/127.0.0.1", "tcp/127.0.0.1:0",
                                  "tcp/127.0.0.1:65536", "bogus/127.0.0.1:7447",
                                  "tcp//127.0.0.1:7447"])
def test_endpoints_a_vehicle_could_not_join_are_refused(text: str) -> None:
    with pytest.raises(ValueError, match="PROTOCOL/HOST:PORT"):
        parse_endpoint(text)


def test_a_bad_listen_endpoint_is_one_line(capsys) -> None:
    line = one_line_error(capsys, ["router", "--listen", "tcp/127.0.0.1:0"])
    assert "'tcp/127.0.0.1:0'" in line and "PORT 1-65535" in line


def test_a_client_listens_nowhere_and_needs_an_endpoint() -> None:
    cfg = zenoh_config(listen=["tcp/127.0.0.1:7600"], connect=["tcp/127.0.0.1:7447"],
                       mode="client")
    assert get(cfg, "mode") == "client" and get(cfg, "listen/endpoints") == []
    assert get(cfg, "transport/shared_memory/enabled") is False
    peer = zenoh_config(connect=["tcp/127.0.0.1:7447"])  # a peer as before: it listens
    assert get(peer, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert get(peer, "transport/shared_memory/enabled") is True  # Zenoh's default, untouched
    with pytest.raises(ValueError, match="--zenoh-connect"):
        zenoh_config(mode="client")


def _router(port: int) -> subprocess.Popen:
    p = subprocess.Popen([*PY, "router", "--listen", f"tcp/127.0.0.1:{port}"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = p.stdout.readline()
    assert line.startswith(f"router: listening on tcp/127.0.0.1:{port} "), \
        (line, p.stderr.read() if p.poll() is not None else "")
    return p


def _end(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.kill()
    p.wait()


def test_a_router_routes_by_key_between_clients_and_ends_on_sigterm() -> None:
    """Two clients that cannot reach each other but through the router (they listen nowhere):
    vehicle 1's subscriber gets bee/1/flow and not bee/2/flow; SIGTERM ends the router with
    status 0 and its port is closed."""
    import socket

    port = free_port()
    router = _router(port)
    sessions = []
    try:
        ep = [f"tcp/127.0.0.1:{port}"]
        for _ in range(3):
            sessions.append(zenoh.open(zenoh_config(connect=ep, mode="client")))
        sim, fly1, fly2 = sessions
        got: dict[str, list[str]] = {"1": [], "2": []}
        subs = [fly1.declare_subscriber("bee/1/**", lambda s: got["1"].append(str(s.key_expr))),
                fly2.declare_subscriber("bee/2/**", lambda s: got["2"].append(str(s.key_expr)))]
        deadline = time.monotonic() + 10
        while not (got["1"] and got["2"]) and time.monotonic() < deadline:
            sim.put("bee/1/flow", b"one")
            sim.put("bee/2/flow", b"two")
            time.sleep(0.1)
        assert set(got["1"]) == {"bee/1/flow"} and set(got["2"]) == {"bee/2/flow"}
        for s in subs:
            s.undeclare()
    finally:
        for s in reversed(sessions):
            s.close()
        if router.poll() is None:
            router.send_signal(signal.SIGTERM)
        try:
            code = router.wait(15)
        finally:
            _end(router)
    assert code == 0
    with socket.socket() as probe:
        assert probe.connect_ex(("127.0.0.1", port)) != 0  # nothing listens there any more


def test_a_busy_port_is_one_line(capsys) -> None:
    port = free_port()
    router = _router(port)
    try:
        line = one_line_error(capsys, ["router", "--listen", f"tcp/127.0.0.1:{port}"])
    finally:
        router.terminate()
        _end(router)
    assert "Address already in use" in line


def test_a_router_with_a_zenoh_file_admits_only_its_users(tmp_path: Path) -> None:
    """`bee-sitl router --zenoh-config`: with user/password authentication (the users of
    docs/zenoh-users.txt) an anonymous client is refused at connect; fly's credentials
    (docs/zenoh-secure-fly.json5) get in and their frames reach record's."""
    docs = Path(__file__).resolve().parents[1] / "docs"
    users = tmp_path / "users.txt"
    users.write_text((docs / "zenoh-users.txt").read_text())
    conf = tmp_path / "router.json5"
    conf.write_text(json.dumps({"transport": {"auth": {"usrpwd": {
        "dictionary_file": str(users)}}}}))
    port = free_port()
    ep = [f"tcp/127.0.0.1:{port}"]
    router = subprocess.Popen([*PY, "router", "--listen", ep[0], "--zenoh-config", str(conf)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sessions = []
    try:
        assert router.stdout.readline().startswith("router: listening")
        with pytest.raises(Exception, match="Unable to connect"):
            zenoh.open(zenoh_config(connect=ep, mode="client"))
        for name in ("zenoh-secure-fly.json5", "zenoh-secure-record.json5"):
            sessions.append(zenoh.open(zenoh_config(connect=ep, config_file=str(docs / name))))
        fly, rec = sessions
        got: list[str] = []
        sub = rec.declare_subscriber("bee/**", lambda s: got.append(str(s.key_expr)))
        deadline = time.monotonic() + 10
        while not got and time.monotonic() < deadline:
            fly.put("bee/3/command", b"{}")
            time.sleep(0.1)
        sub.undeclare()
        assert got and got[0] == "bee/3/command"
    finally:
        for s in sessions:
            s.close()
        router.terminate()
        _end(router)


# ---- the fleet's numbering and its children's command lines ------------------------------------
def test_vehicles_are_numbered_from_vehicle_with_seed_plus_j() -> None:
    assert vehicles("1", 3, 5, [9001, 9002, 9003]) == [
        Vehicle("1", 1, 5, 9001), Vehicle("2", 2, 6, 9002), Vehicle("3", 3, 7, 9003)]
    # another machine's launcher joining the same router: ids 3, 4 (system ids too)
    assert vehicles("3", 2, 0, [9001, 9002]) == [Vehicle("3", 3, 0, 9001),
                                                 Vehicle("4", 4, 1, 9002)]
    assert vehicles("t4", 1, 2, [9001]) == [Vehicle("t4", 1, 2, 9001)]  # one: any id, as before
    assert vehicles("7", 1, 0, [9001])[0].keys == "bee/7/**"


@pytest.mark.parametrize(("first", "n", "ports", "why"), [
    ("t4", 2, [1, 2], "numbered"), ("255", 2, [1, 2], "1-255"), ("0", 2, [1, 2], "1-255"),
    ("1", 2, [5, 5], "distinct")])
def test_vehicles_that_cannot_be_told_apart_are_refused(first: str, n: int, ports: list[int],
                                                        why: str) -> None:
    with pytest.raises(ValueError, match=why):
        vehicles(first, n, 0, ports)


def test_free_ports_never_repeats_one(monkeypatch) -> None:
    handed = iter([5, 5, 6, 7, 6, 8])  # the kernel may hand a port out again
    monkeypatch.setattr(procs, "free_port", lambda: next(handed))
    assert procs.free_ports(3, taken=[6]) == [5, 7, 8]


def _parsed(argv: list[str]) -> Any:
    """What the real `bee-sitl <command>` makes of a child's command line."""
    assert argv[:3] == PY
    command = argv[3]
    ns = _parser(command).parse_args(_glue_negative_values(argv[3:]))
    cls = COMMANDS[command].config_class()
    extra = {"camera": camera_from_args(ns, camera_default(cls))} if COMMANDS[command].camera \
        else {}
    return build(cls, ns, **extra)


def test_each_vehicle_gets_its_own_sim_port_keys_and_system_id(tmp_path: Path) -> None:
    policy = str(shipped_agents()[0])
    meta = read_meta(policy)
    args = LaunchConfig(vehicles=2, lockstep=True, seed=7, record=str(tmp_path / "r.mcap"))
    fleet = vehicles(args.vehicle, args.vehicles, args.seed, [40001, 40002])
    ep = "tcp/127.0.0.1:40000"
    sims = [_parsed(sim_args(v, args, ep, meta, tmp_path / f"s{v.id}.json")) for v in fleet]
    flies = [_parsed(fly_args(v, args, policy, ep, tmp_path / f"f{v.id}.json")) for v in fleet]
    assert [(s.vehicle, s.sysid, s.seed, s.mavlink) for s in sims] == [
        ("1", 1, 7, ("tcpin:127.0.0.1:40001",)), ("2", 2, 8, ("tcpin:127.0.0.1:40002",))]
    assert [(f.vehicle, f.mavlink) for f in flies] == [("1", "tcp:127.0.0.1:40001"),
                                                      ("2", "tcp:127.0.0.1:40002")]
    for c in (*sims, *flies):  # clients of the router, nothing else
        assert c.zenoh_mode == "client" and c.zenoh_config is None
    assert all(s.connect == (ep,) and s.lockstep for s in sims)
    assert all(f.zenoh_connect == (ep,) for f in flies)
    assert sims[0].camera.width == meta["env"]["camera"]["width"]  # the policy's camera
    rec = _parsed(record_args(args, ep))
    assert (rec.key, rec.zenoh_connect, rec.zenoh_mode) == ("bee/**", (ep,), "client")


@pytest.mark.parametrize(("extra", "why"), [
    (["--vehicles", "2", "--vehicle", "t4"], "numbered"),
    (["--vehicles", "2", "--gcs", "tcpin:127.0.0.1:5999"], "--gcs"),
    (["--vehicles", "2", "--zenoh-config", "docs/zenoh-secure.json5"], "router"),
    (["--router", "tcp/127.0.0.1"], "PROTOCOL/HOST:PORT"),
    (["--router", "tcp/127.0.0.1:FREE"], "is bee-sitl router running there?")])
def test_what_the_fleet_cannot_do_fails_before_any_child(capsys, monkeypatch, extra: list[str],
                                                         why: str) -> None:
    monkeypatch.chdir(Path(__file__).resolve().parents[1])  # docs/ for --zenoh-config
    extra = [a.replace("FREE", str(free_port())) for a in extra]  # nobody listens there
    started: list[list[str]] = []
    monkeypatch.setattr(procs.subprocess, "Popen", lambda a, **kw: started.append(a))
    try:
        code = sitl_main(extra)
    except SystemExit as exc:  # argparse's own refusal
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and why in err and "Traceback" not in err
    assert started == []


# ---- end to end ---------------------------------------------------------------------------------


def left_over(pattern: str) -> str:
    return subprocess.run(["pgrep", "-af", pattern], capture_output=True, text=True).stdout


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_two_vehicles_in_lockstep_through_the_router(tmp_path: Path) -> None:
    """`--vehicles 2 --lockstep --record`: both reach the goal, each on the path the env flies
    from its own seed (lockstep held per vehicle; ids 41, 42 are their MAVLink system ids too),
    nothing lost, and the MCAP holds every frame each sim published, on its own channel."""
    from bee_sitl.recording.reader import read

    policy = str(shipped_agents()[0])
    mcap, stats = tmp_path / "fleet.mcap", tmp_path / "stats.json"
    res = subprocess.run([sys.executable, str(SCRIPT), "--vehicles", "2", "--vehicle", "41",
                          "--lockstep", "--start", "air", "--tunnel", "basic", "--seed", "3",
                          "--policy", policy, "--record", str(mcap), "--stats", str(stats),
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=360)
    assert res.returncode == 0, res.stderr[-3000:]
    endpoint = re.search(r"Zenoh router (tcp/127\.0\.0\.1:\d+) \(started\)", res.stderr).group(1)
    rows = {r["vehicle"]: r for r in json.loads(stats.read_text())["vehicles"]}
    assert sorted(rows) == ["41", "42"]
    for vid, seed in (("41", 3), ("42", 4)):
        row = rows[vid]
        assert (row["sysid"], row["seed"], row["outcome"], row["lost_frames"]) == \
            (int(vid), seed, "success", 0)
        assert f"vehicle {vid}: outcome: success" in res.stdout
        flown = np.array(row["trajectory"])
        expected, _ = in_process_trajectory(policy, "basic", seed)
        assert len(flown) == len(expected) and np.abs(flown - expected).max() < 1e-3
        rec = read(mcap, vehicle=vid)
        assert rec.cut is None and rec.lost == 0
        assert len(rec.frames) == row["sim"]["frames"]  # every frame its sim published
        assert [f.seq for f in rec.frames] == list(range(row["sim"]["frames"]))
        assert len(rec.commands) == row["frames"]  # each setpoint fly sent, as a command
        assert f"vehicle {vid}: recorded {row['sim']['frames']} of the {row['sim']['frames']} " \
            f"frames its sim published (0 lost) and {row['frames']} of its fly's " \
            f"{row['frames']} commands" in res.stdout
    assert np.abs(np.array(rows["41"]["trajectory"][0]) -
                  np.array(rows["42"]["trajectory"][0])).max() > 0.01  # two spawns, two paths
    summary = read(mcap).summary
    assert {"bee/41/flow", "bee/42/flow"} <= set(summary["channels"])
    assert summary["lost"] == {"bee/41/flow": 0, "bee/42/flow": 0}
    assert f"fleet: 2 vehicles through {endpoint}: 2 success" in res.stdout
    assert (tmp_path / "sitl_basic.png").is_file()
    assert left_over(r"bee_sitl.cli (sim|fly) .*--vehicle 4[12]") == ""
    assert left_over(f"bee_sitl.cli router --listen {endpoint}") == ""


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_ctrl_c_ends_every_child_but_a_given_router(tmp_path: Path) -> None:
    """`--router ENDPOINT`: the fleet joins a running router instead of starting one; Ctrl-C
    mid-flight ends both sims and both flies (status 130), and the router, not the launcher's,
    still routes."""
    from test_sitl import end, launch, wait_for

    port = free_port()
    router = _router(port)
    ep = f"tcp/127.0.0.1:{port}"
    p = launch(SCRIPT, "--vehicles", "2", "--vehicle", "77", "--router", ep, "--speedup", "1",
               "--tunnel", "empty", "--out", str(tmp_path))
    try:
        wait_for(lambda: left_over(r"bee_sitl.cli fly .*--vehicle 78").strip() != "", 90, "fly")
        time.sleep(3.0)
        p.send_signal(signal.SIGINT)
        code = p.wait(60)
        err = p.stderr.read()
    finally:
        end(p)
        alive = router.poll() is None
        router.terminate()
        _end(router)
    assert code == 130 and "interrupted" in err
    assert f"Zenoh router {ep} (given)" in err
    assert alive
    assert left_over(r"bee_sitl.cli (sim|fly) .*--vehicle 7[78]") == ""
