"""The virtual tunnel end to end: a policy flown by `fly` on a vehicle whose pose comes from
its autopilot's telemetry, over real sockets.

The "real vehicle" is our own simulated ArduCopter (`bee-sitl sim`, its own frames on another
Zenoh endpoint, unused); `bee-sitl sim --pose-from` renders the frames from its telemetry, and
`fly` connects to the same autopilot, flying on those frames. In the obstacle-free tunnel 7
the shipped agent must reach the goal, as it does in the sim.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bee_sitl.flight.procs import free_ports
from bee_sitl.learning.checkpoint import shipped_agents

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]
PY = [sys.executable, "-m", "bee_sitl.cli"]


def test_a_shipped_agent_reaches_the_goal_through_the_virtual_tunnel(tmp_path: Path) -> None:
    mav, *zenoh_ports = free_ports(3)  # distinct: two probes may get one port
    vehicle_zenoh, virtual_zenoh = (f"tcp/127.0.0.1:{p}" for p in zenoh_ports)
    result = tmp_path / "fly.json"
    procs: list[subprocess.Popen] = []

    def start(*args: str) -> subprocess.Popen:
        p = subprocess.Popen([*PY, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
        procs.append(p)
        return p

    try:
        start("sim", "--tunnel", "empty", "--mavlink", f"tcpin:127.0.0.1:{mav}",
              "--zenoh-listen", vehicle_zenoh, "--vehicle", "real", "--quiet")
        start("sim", "--pose-from", f"tcp:127.0.0.1:{mav}", "--tunnel", "empty",
              "--zenoh-listen", virtual_zenoh, "--vehicle", "virtual", "--quiet")
        fly = start("fly", "--policy", str(shipped_agents()[0]), "--mavlink",
                    f"tcp:127.0.0.1:{mav}", "--tunnel", "empty", "--vehicle", "virtual",
                    "--zenoh-connect", virtual_zenoh, "--result", str(result))
        code = fly.wait(180)
        err = fly.stderr.read()
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    assert code == 0, err
    res = json.loads(result.read_text())
    assert res["outcome"] == "success" and res["lost_frames"] == 0
    assert res["trajectory"][-1][0] > 20.0  # past the goal line, in tunnel coordinates
    assert 5.0 < res["time"] < 30.0
