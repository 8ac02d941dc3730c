"""Shared fixtures: tiny hand-made tunnels whose geometry makes expectations easy to derive."""

from __future__ import annotations

import threading
from collections.abc import Iterator

import numpy as np
import pytest

import tunnels


def corridor(port_y: float = -50.0, starboard_y: float = 2.0, height: float = 30.0,
             columns: list[dict] | None = None) -> tunnels.Tunnel:
    """A straight corridor from x = -5 to 95 with walls at the given y and optional columns."""
    return tunnels.from_dict({
        "name": "corridor",
        "geometry": {"wall_height": height, "flight_height": 1.5, "goal_x": 80.0,
                     "bounds_x": [-7.0, 97.0]},
        "walls": {"port": [[-5.0, port_y], [95.0, port_y]],
                  "starboard": [[-5.0, starboard_y], [95.0, starboard_y]]},
        "columns": columns or [],
        "spawn": {"train": {"x": [-4.0, -3.0], "y": [-0.5, 0.5]},
                  "test": {"x": [-4.0, -3.0], "y": [-0.2, 0.2]}},
    })


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


@pytest.fixture
def ap() -> Iterator[object]:
    """An autopilot on a free loopback TCP port, stepped by the test itself."""
    from vehicle import Quadrotor
    from vehicle.autopilot import Autopilot

    a = Autopilot(Quadrotor(), url="tcpin:127.0.0.1:0")
    yield a
    a.close()


@pytest.fixture
def realtime_ap(ap) -> Iterator[object]:
    """The ``ap`` fixture flown in real time by a runner thread, as a ground station meets a
    vehicle (its time-outs are wall-clock); stopped and joined after the test."""
    from vehicle.autopilot import run

    stop = threading.Event()
    runner = threading.Thread(target=run, args=(ap,), kwargs={"speedup": 1.0, "stop": stop},
                              daemon=True)
    runner.start()
    try:
        yield ap
    finally:
        stop.set()
        runner.join(5.0)
