"""Shared fixtures: tiny hand-made tunnels whose geometry makes expectations easy to derive;
and the order and grouping of the tests that `pytest -n N` (make test, make test-fast) relies on."""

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


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Two rules for the parallel run (pyproject's addopts gives ``--dist loadgroup``).

    Tests marked ``ray`` are one xdist group, run one after another on one worker: ``--ray``
    alone (auto) joins whatever Ray instance runs on the machine (Ray finds them among the
    processes, not by port), so a training test would join another test's local instance and
    die with it when that test shut it down.

    Slow tests come first: a worker that takes a long flight near the end would run it alone
    while the other has nothing left; the many short ones fill in after them. The order is
    otherwise the collection's (a stable sort).
    """
    for item in items:
        if item.get_closest_marker("ray") is not None:
            item.add_marker(pytest.mark.xdist_group("ray"))
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)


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
