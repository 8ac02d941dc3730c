"""The flight stack end to end, as separate processes over real sockets on 127.0.0.1.

These start `bee-sitl sim` and `bee-sitl fly` (each imports torch, JSBSim and Zenoh), so they
are marked slow: CI runs them, `make test-fast` skips them.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import tunnels
from bee_sitl.env import BeeTunnelEnv
from bee_sitl.flight.procs import free_ports
from bee_sitl.learning.actors import load_actor
from bee_sitl.learning.checkpoint import shipped_agents

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]
PY = [sys.executable, "-m", "bee_sitl.cli"]


class Stack:
    """A sim and (optionally) a fly process on free ports; always ended by stop()."""

    def __init__(self, tmp: Path, *sim_args: str) -> None:
        self.mav, zen = free_ports(2)  # two probes may get one port: never both
        self.endpoint = f"tcp/127.0.0.1:{zen}"
        self.result = tmp / "fly.json"
        self.procs: list[subprocess.Popen] = []
        self.sim = self._start([*PY, "sim", "--mavlink", f"tcpin:127.0.0.1:{self.mav}",
                                "--zenoh-listen", self.endpoint, "--quiet", *sim_args])

    def _start(self, args: list[str]) -> subprocess.Popen:
        p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.procs.append(p)
        return p

    def fly(self, policy: Path, tunnel: str = "basic", *extra: str) -> subprocess.Popen:
        self.fly_proc = self._start([*PY, "fly", "--policy", str(policy), "--mavlink",
                                     f"tcp:127.0.0.1:{self.mav}", "--tunnel", tunnel,
                                     "--zenoh-connect", self.endpoint, "--result",
                                     str(self.result), *extra])
        return self.fly_proc

    def stop(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.terminate()
        for p in self.procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.fixture
def agent() -> Path:
    agents = shipped_agents()
    assert agents, "the package ships its agents"
    return agents[0]


def in_process_trajectory(policy: Path | str, tunnel: str, seed: int,
                          sensing: dict | None = None) -> tuple[np.ndarray, str]:
    """The env episode `bee-sitl sim --seed SEED --spawn test` flies. With ``sensing`` the one
    `SimConfig.draw` stands for: reset(seed=SEED) on the tunnel's test spawn, so the spawn and
    the sensing's draws come from one stream, as the sim draws them from --seed."""
    actor = load_actor(policy)  # a checkpoint, or a flow law that reads the target it steers
    env = BeeTunnelEnv(tunnels=tunnel, sensing=sensing)
    if sensing:
        obs, info = env.reset(seed=seed, options={"tunnel": tunnel, "spawn": "test"})
    else:
        start = tunnels.load(tunnel).sample_spawn(np.random.default_rng(seed), "test")
        obs, info = env.reset(seed=0, options={"tunnel": tunnel, "position": start})
    traj = [info["position"]]
    while True:
        obs, _, term, trunc, info = env.step(actor(obs[None], env.target[None])[0])
        traj.append(info["position"])
        if term or trunc:
            return np.array(traj), info["outcome"]


# the agent's flight is make test-fast's one end-to-end flight (smoke): sim and fly as processes
@pytest.mark.parametrize("which", [pytest.param("agent", marks=pytest.mark.smoke), "flow law"])
def test_lockstep_over_mavlink_and_zenoh_reproduces_the_env(tmp_path: Path, agent: Path,
                                                            which: str) -> None:
    policy = agent if which == "agent" else "bee-law:avoidance"
    stack = Stack(tmp_path, "--tunnel", "basic", "--lockstep", "--start", "air", "--seed", "3")
    try:
        fly = stack.fly(policy)
        assert fly.wait(180) in (0, 1), fly.stderr.read()
        res = json.loads(stack.result.read_text())
    finally:
        stack.stop()
    expected, outcome = in_process_trajectory(policy, "basic", 3)
    flown = np.array(res["trajectory"])
    assert res["outcome"] == outcome == "success" and res["lost_frames"] == 0
    assert len(flown) == len(expected)
    # the only difference: setpoints cross MAVLink as float32. The agent's graded commands keep
    # that rounding below a millimetre; the law's bang-bang ones (its whole wish in one control
    # period) amplify it, measured 5.6 cm at most over the flight
    assert np.abs(flown - expected).max() < (1e-3 if which == "agent" else 0.1)


def wait_for(cond, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def test_killing_the_policy_stops_the_vehicle_and_the_sim_keeps_answering(
        tmp_path: Path, agent: Path) -> None:
    from pymavlink import mavutil

    # 20 m wide and empty: whatever the last setpoint was, 3 s of it hit nothing
    hall = str(tunnels.save(tunnels.from_dict({
        "name": "hall", "geometry": {"wall_height": 3.0, "flight_height": 1.5, "goal_x": 20.0,
                                     "bounds_x": [-7.0, 27.0]},
        "walls": {"port": [[-5.0, -10.0], [25.0, -10.0]],
                  "starboard": [[-5.0, 10.0], [25.0, 10.0]]},
        "spawn": {"train": {"x": [-5.0, -1.0], "y": [-1.0, 1.0]},
                  "test": {"x": [-4.0, -3.0], "y": [-0.5, 0.5]}}}), tmp_path / "hall.toml"))
    stack = Stack(tmp_path, "--tunnel", hall, "--speedup", "2", "--start", "air")
    gcs = None
    try:
        fly = stack.fly(agent, tunnel=hall)
        gcs = mavutil.mavlink_connection(f"tcp:127.0.0.1:{stack.mav}", source_system=255,
                                          retries=60)  # the sim may still be importing
        assert gcs.wait_heartbeat(timeout=60)
        gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                  mavutil.mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50_000,
                                  0, 0, 0, 0, 0)

        def speed() -> float:
            """The newest sample's: the stream (40 a wall second) outruns these looks, and a
            sample read in turn was seconds old once fly, slow to start, took off."""
            m = gcs.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
            while (newer := gcs.recv_match(type="LOCAL_POSITION_NED", blocking=False)) is not None:
                m = newer
            return float(np.hypot(m.vx, m.vy)) if m else 0.0

        wait_for(lambda: speed() > 0.8, 90, "the agent to fly")
        fly.send_signal(signal.SIGKILL)
        fly.wait(10)
        killed_ms = None
        while (m := gcs.recv_match(type="LOCAL_POSITION_NED", blocking=False)) is not None \
                or killed_ms is None:  # drain what queued up: the latest sample is "now"
            if m is not None:
                killed_ms = m.time_boot_ms
        while True:  # GUID_TIMEOUT is 3 s of sim time, then it brakes from ~2 m/s
            m = gcs.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
            assert m is not None, "the sim stopped answering"
            if np.hypot(m.vx, m.vy) < 0.2:
                break
            assert m.time_boot_ms - killed_ms < 5_000, "still moving 5 s after the kill"
        stopped_ms = m.time_boot_ms
        assert stopped_ms - killed_ms >= 2_000  # it kept the last setpoint until the timeout
        gcs.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                  mavutil.mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0,
                                  0, 0)
        ack = gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
        assert ack is not None and ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
        assert stack.sim.poll() is None
    finally:
        if gcs is not None:
            gcs.close()
        stack.stop()


def test_killing_the_sim_makes_fly_exit_with_a_clear_message(tmp_path: Path,
                                                            agent: Path) -> None:
    stack = Stack(tmp_path, "--tunnel", "empty", "--speedup", "1", "--start", "air")
    try:
        fly = stack.fly(agent, tunnel="empty")
        time.sleep(1.0)
        wait_for(lambda: fly.poll() is not None or _flying(stack), 90, "the flight to start")
        stack.sim.send_signal(signal.SIGKILL)
        stack.sim.wait(10)
        code = fly.wait(30)
        err = fly.seen + fly.stderr.read()
    finally:
        stack.stop()
    assert code == 4
    assert "bee-sitl fly: error: lost the autopilot" in err
    assert "Traceback" not in err


def stderr_so_far(p: subprocess.Popen) -> str:
    """All a child has written to stderr so far, read without blocking (kept on ``p.seen``,
    so later calls and a final ``p.stderr.read()`` together give everything once)."""
    fd = p.stderr.fileno()
    os.set_blocking(fd, False)
    try:
        chunk = os.read(fd, 65536).decode(errors="replace")
    except BlockingIOError:
        chunk = ""
    finally:
        os.set_blocking(fd, True)
    p.seen = getattr(p, "seen", "") + chunk
    return p.seen


def _flying(stack: Stack) -> bool:
    """fly says on stderr when it starts flying (one line, as its stderr is not a terminal)."""
    return "fly: flying from" in stderr_so_far(stack.fly_proc)


def test_sitl_script_flies_reports_and_leaves_no_process(tmp_path: Path) -> None:
    script = Path(__file__).resolve().parents[1] / "scripts" / "sitl.py"
    mcap = tmp_path / "run.mcap"
    res = subprocess.run([sys.executable, str(script), "--lockstep", "--start", "air",
                          "--tunnel", "basic", "--seed", "4", "--vehicle", "t4", "--out",
                          str(tmp_path), "--record", str(mcap)],
                         capture_output=True, text=True, timeout=200)
    assert res.returncode in (0, 1), res.stderr
    assert "outcome: " in res.stdout and "min clearance" in res.stdout
    assert (tmp_path / "sitl_basic.png").is_file()
    # the recorder got every frame at the lockstep maximum rate, and each command
    from bee_sitl.recording.reader import read

    rec = read(mcap)
    answered = int(res.stdout.split("frames ")[1].split()[0])
    assert rec.cut is None and rec.lost == 0
    assert len(rec.commands) == answered and {c["seq"] for c in rec.commands} <= \
        {f.seq for f in rec.frames}
    assert "0 frames lost" in res.stderr
    children = subprocess.run(["pgrep", "-f", "bee_sitl.cli (sim|fly) .*--vehicle t4"],
                              capture_output=True, text=True)
    assert children.stdout.strip() == ""


def launch(script: Path, *args: str) -> subprocess.Popen:
    """The launcher in a process group of its own, so :func:`end` can reach its children even
    when a failed assertion skipped the Ctrl-C that ends them."""
    return subprocess.Popen([sys.executable, str(script), *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            preexec_fn=_default_sigint)


def _default_sigint() -> None:
    """A test run started as a shell's background job has SIGINT ignored, and an ignored signal
    is inherited: Python then installs no KeyboardInterrupt handler, and Ctrl-C does nothing."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def end(p: subprocess.Popen) -> None:
    """Whatever is left of a launched flight: the launcher and every child in its group."""
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(30)
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(p.pid, signal.SIGKILL)
    p.wait()


def test_sitl_ctrl_c_ends_every_child(tmp_path: Path) -> None:
    script = Path(__file__).resolve().parents[1] / "scripts" / "sitl.py"
    p = launch(script, "--speedup", "1", "--tunnel", "empty", "--vehicle", "t77", "--out",
               str(tmp_path))
    try:
        wait_for(lambda: subprocess.run(["pgrep", "-f", "bee_sitl.cli fly .*--vehicle t77"],
                                        capture_output=True).returncode == 0, 60, "fly")
        time.sleep(3.0)
        p.send_signal(signal.SIGINT)
        code = p.wait(30)
    finally:
        end(p)
    assert code == 130
    assert "interrupted" in p.stderr.read()
    left = subprocess.run(["pgrep", "-f", "bee_sitl.cli (sim|fly) .*--vehicle t77"],
                          capture_output=True, text=True)
    assert left.stdout.strip() == ""


def test_signed_link_flies_and_an_unsigned_client_is_refused(tmp_path: Path, agent: Path) -> None:
    stack = Stack(tmp_path, "--tunnel", "basic", "--lockstep", "--start", "air",
                  "--signing-key", "hive-secret")
    try:
        unsigned = stack.fly(agent)
        assert unsigned.wait(60) == 3
        assert "did not answer DO_SET_MODE; if it requires MAVLink signing" in \
            unsigned.stderr.read()
        signed = stack.fly(agent, "basic", "--signing-key", "hive-secret")
        assert signed.wait(120) in (0, 1)
        res = json.loads(stack.result.read_text())
        assert res["frames"] > 100 and res["outcome"] in ("success", "crash")
    finally:
        stack.stop()


def test_sitl_foxglove_and_a_ground_station_join_the_flight(tmp_path: Path) -> None:
    """`--foxglove PORT`: a Foxglove client connecting to the launched flight is advertised the
    flight's channels and receives its frames; `--gcs URL --home 47,8,500`: a ground station on
    that endpoint sees the vehicle at that home (GPS_RAW_INT within 1e-4 deg: the spawn is a few
    metres from the origin); Ctrl-C ends the viewer with the rest."""
    from pymavlink import mavutil
    from websockets.sync.client import connect

    script = Path(__file__).resolve().parents[1] / "scripts" / "sitl.py"
    port, gcs_port = free_ports(2)
    p = launch(script, "--speedup", "1", "--tunnel", "empty", "--vehicle", "fx1", "--foxglove",
               str(port), "--out", str(tmp_path), "--gcs", f"tcpin:127.0.0.1:{gcs_port}",
               "--home", "47,8,500")
    topics: set[str] = set()
    frames = 0
    try:
        wait_for(lambda: subprocess.run(["pgrep", "-f", "bee_sitl.cli view .*--port "
                                         f"{port}"], capture_output=True).returncode == 0,
                 60, "view")
        deadline = time.monotonic() + 90
        while True:  # the server comes up after the view's imports
            try:
                ws = connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"],
                             open_timeout=5, max_size=None)
                break
            except OSError:
                assert time.monotonic() < deadline, "the viewer never listened"
                time.sleep(0.5)
        with ws:
            ids: dict[int, str] = {}
            while frames < 3:
                assert time.monotonic() < deadline, f"advertised {sorted(topics)}"
                msg = ws.recv(timeout=30)
                if isinstance(msg, str):
                    m = json.loads(msg)
                    if m["op"] == "advertise":
                        ids.update({c["id"]: c["topic"] for c in m["channels"]})
                        topics = set(ids.values())
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                            {"id": cid, "channelId": cid} for cid in ids]}))
                elif msg[0] == 1 and ids.get(int.from_bytes(msg[1:5], "little")) == \
                        "bee/fx1/flow":
                    frames += 1
        gcs = mavutil.mavlink_connection(f"tcp:127.0.0.1:{gcs_port}", source_system=255)
        try:
            assert gcs.wait_heartbeat(timeout=10) is not None
            for stream in (mavutil.mavlink.MAV_DATA_STREAM_EXTENDED_STATUS,
                           mavutil.mavlink.MAV_DATA_STREAM_POSITION):
                gcs.mav.request_data_stream_send(1, 0, stream, 5, 1)
            local: dict[int, object] = {}
            fixes: dict[int, object] = {}
            give_up = time.monotonic() + 20
            while not set(local) & set(fixes) and time.monotonic() < give_up:  # the same instant
                m = gcs.recv_match(type=["GPS_RAW_INT", "LOCAL_POSITION_NED"], blocking=True,
                                   timeout=1)
                if m is not None and m.get_type() == "LOCAL_POSITION_NED":
                    local[m.time_boot_ms] = m
                elif m is not None:
                    fixes[m.time_usec // 1000] = m
        finally:
            gcs.close()
        both = sorted(set(local) & set(fixes))
        assert both, f"no GPS_RAW_INT at a LOCAL_POSITION_NED's instant: {sorted(fixes)[:5]}, " \
            f"{sorted(local)[:5]}"
        gps, ned = fixes[both[0]], local[both[0]]  # flat earth around --home, R = 6378137 m
        north = math.radians((gps.lat - 47e7) * 1e-7) * 6378137.0
        east = math.radians((gps.lon - 8e7) * 1e-7) * 6378137.0 * math.cos(math.radians(47))
        assert abs(north - ned.x) < 0.02 and abs(east - ned.y) < 0.02  # 1e-7 deg is 1.1 cm
        p.send_signal(signal.SIGINT)
        code = p.wait(30)
    finally:
        end(p)
    assert code == 130
    assert f"and tcpin:127.0.0.1:{gcs_port} (ground station)" in p.stderr.read()
    assert {"bee/fx1/flow", "bee/fx1/flow/colour", "bee/fx1/tf", "bee/fx1/tunnel"} <= topics
    left = subprocess.run(["pgrep", "-f", "bee_sitl.cli (sim|fly|view) .*fx1"],
                          capture_output=True, text=True)
    assert left.stdout.strip() == ""
