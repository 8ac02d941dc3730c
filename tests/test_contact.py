"""One contact rule for every world loop (bee_sitl/flight/contact.py), in conftest's corridor.

The corridor's walls stand at y = -50 (port) and y = 2 (starboard), with no columns, so a CG at
y gives a clearance of 2 - y to the starboard wall; the quad450's rotor disks reach 0.339 m
(docs/airframe.md), so y = 1.75 (0.25 m) touches and y = 0.5 (1.5 m) does not. Every distance
below is a binary fraction, so equal means equal.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import corridor

from bee_sitl.flight.ardupilot import JsonPhysics
from bee_sitl.flight.config import SimConfig
from bee_sitl.flight.contact import (
    BRAKE_MAX_MS,
    STOPPED_SPEED,
    BrakeLand,
    Contact,
    Crash,
    ModeCommand,
    airborne,
    armed_airborne,
    log,
    report,
)
from bee_sitl.scene import Scene

CLEAR = np.array([10.0, 0.5, -1.5])  # 1.5 m from the starboard wall
TOUCH = np.array([10.0, 1.75, -1.5])  # 0.25 m: inside the rotor disks
PORT = np.array([10.0, -49.875, -1.5])  # 0.125 m from the port wall


@pytest.fixture(scope="module")
def scene() -> Scene:
    s = Scene(corridor())
    assert 0.25 < s.quad.radius < 1.5  # 0.339 m: the premise of the numbers above
    return s


class Calls(list):
    """A reaction that records the crashes it was called with."""

    def __call__(self, crash: Crash) -> None:
        self.append(crash)


def test_clearance_is_the_closest_approach_and_the_first_contact_is_kept(scene: Scene) -> None:
    calls = Calls()
    c = Contact(scene, calls)
    assert c.min_clearance == math.inf and c.crashed is None
    assert c.state() == {"crashed": None}
    assert c.check(CLEAR, 0.5) is None
    assert c.min_clearance == 1.5 and c.crashed is None and calls == []
    crash = c.check(TOUCH, 1.25)
    assert crash is not None and crash.what == "starboard wall" and crash.t == 1.25
    np.testing.assert_array_equal(crash.position, TOUCH)
    assert c.min_clearance == 0.25 and c.crashed == "starboard wall"
    assert c.state() == {"crashed": "starboard wall"}
    assert c.check(PORT, 2.0) is None  # another contact: closer, but not the first
    assert c.min_clearance == 0.125 and c.crashed == "starboard wall"
    assert c.check(TOUCH, 2.5) is None and c.check(CLEAR, 3.0) is None
    assert calls == [crash]  # the reaction fired once
    assert c.min_clearance == 0.125  # a farther sample changes nothing


def test_an_uncounted_sample_keeps_the_clearance_but_its_contact_counts(scene: Scene) -> None:
    calls = Calls()
    c = Contact(scene, calls)
    assert c.check(CLEAR, 0.0, counted=False) is None and c.min_clearance == math.inf
    assert c.check(TOUCH, 0.05, counted=False) is not None  # on the ground, against a wall
    assert c.min_clearance == math.inf and c.crashed == "starboard wall" and len(calls) == 1
    c.check(CLEAR, 0.1)
    assert c.min_clearance == 1.5


def test_reset_starts_a_new_flight_whose_first_contact_reacts_again(scene: Scene) -> None:
    calls = Calls()
    c = Contact(scene, calls)
    c.check(TOUCH, 1.0)
    c.reset()
    assert c.min_clearance == math.inf and c.crashed is None
    c.check(PORT, 0.0)
    assert c.crashed == "port wall" and [k.what for k in calls] == ["starboard wall", "port wall"]


def test_the_tunnel_is_read_at_each_check(scene: Scene) -> None:
    c = Contact(scene, Calls())
    saved = scene.tunnel
    try:
        scene.tunnel = corridor(starboard_y=0.75)  # the wall moved to 0.25 m from CLEAR
        c.check(CLEAR, 0.0)
    finally:
        scene.tunnel = saved
    assert c.min_clearance == 0.25 and c.crashed == "starboard wall"


@pytest.mark.parametrize("armed, on_ground, sim, ardupilot", [
    (True, False, True, True),  # flying: both count
    (True, True, False, False),  # armed on the floor: neither
    (False, False, False, True),  # disarmed in the air (ArduPilot's arming is not ours): ardupilot
    (False, True, False, False),
])
def test_which_samples_count_per_loop(armed: bool, on_ground: bool, sim: bool,
                                      ardupilot: bool) -> None:
    state = SimpleNamespace(armed=armed, on_ground=on_ground)
    assert armed_airborne(state) is sim and airborne(state) is ardupilot


def test_report_tells_the_autopilot_what_was_touched() -> None:
    told: list[str] = []
    autopilot = SimpleNamespace(report_crash=told.append)
    report(autopilot)(Crash("column 0", 3.0, np.zeros(3)))
    assert told == ["column 0"]


def test_log_says_one_line_and_does_nothing_else(capsys: pytest.CaptureFixture[str]) -> None:
    log("ardupilot", "ArduPilot")(Crash("port wall", 1.25, np.zeros(3)))
    out = capsys.readouterr()
    assert out.out == ""
    assert out.err == ("ardupilot: crashed into the port wall at t=1.25 s (ArduPilot flies on; "
                       "reported on the state channel)\n")


BRAKE = ModeCommand("BRAKE", (17,))
LAND = ModeCommand("LAND", (9,))


def brake_land(brake: ModeCommand = BRAKE, land: ModeCommand = LAND
               ) -> tuple[BrakeLand, list[ModeCommand], list[str]]:
    sent: list[ModeCommand] = []
    said: list[str] = []
    return BrakeLand(sent.append, brake, land, said.append), sent, said


def test_brake_then_land_after_the_longest_brake() -> None:
    assert (STOPPED_SPEED, BRAKE_MAX_MS) == (0.2, 2000)  # pose_from's, docs/ardupilot.md
    r, sent, said = brake_land()
    r.sample(500, 0.0)  # no crash yet: nothing to land from
    assert sent == [] and not r.braking
    r(Crash("column 0", 1.0, np.array([0.5, -0.25, -1.5])))
    assert sent == [BRAKE] and r.brake_ms == 1000 and r.braking
    assert said == ["virtual crash into column 0 at t=1.00 s, x=0.50 y=-0.25: BRAKE"]
    r.sample(1000, 1.0)
    r.sample(2999, 0.5)  # 1999 ms braking, still 0.5 m/s
    assert sent == [BRAKE]
    r.sample(3000, 0.5)  # 2000 ms
    assert sent == [BRAKE, LAND] and said[-1] == "still 0.50 m/s after 2 s: LAND"
    r.sample(3050, 0.0)
    r.refused()
    assert sent == [BRAKE, LAND] and len(said) == 2  # each once


def test_brake_then_land_once_stopped() -> None:
    r, sent, said = brake_land()
    r(Crash("port wall", 2.5, np.zeros(3)))
    r.sample(2500, 0.25)  # not below 0.2 m/s
    assert sent == [BRAKE]
    r.sample(2550, 0.125)
    assert sent == [BRAKE, LAND] and said[-1] == "stopped (0.12 m/s): LAND"


def test_a_refused_brake_lands_at_once_and_a_refusal_before_any_crash_is_ignored() -> None:
    r, sent, said = brake_land()
    r.refused()
    assert sent == [] and said == []
    r(Crash("column 1", 4.0, np.zeros(3)))
    r.refused()
    assert sent == [BRAKE, LAND] and said[-1] == "BRAKE refused: LAND"


def test_the_modes_are_the_backends_to_name() -> None:
    """Another autopilot's two modes go out as given: names in the log, numbers to DO_SET_MODE."""
    hold, down = ModeCommand("HOLD", (4.0, 3.0)), ModeCommand("DOWN", (4.0, 6.0))
    r, sent, said = brake_land(hold, down)
    r(Crash("column 0", 0.5, np.zeros(3)))
    r.refused()
    assert sent == [hold, down]
    assert said == ["virtual crash into column 0 at t=0.50 s, x=0.00 y=0.00: HOLD",
                    "HOLD refused: DOWN"]


def test_a_contact_drives_brake_land_once(scene: Scene) -> None:
    r, sent, _ = brake_land()
    c = Contact(scene, r)
    c.check(TOUCH, 1.0)
    c.check(PORT, 1.05)
    assert sent == [BRAKE] and r.brake_ms == 1000


@pytest.mark.parametrize("start, counted", [("air", 0.25), ("ground", math.inf)])
def test_ardupilot_counts_off_the_ground_and_a_contact_always(
        start: str, counted: float, capsys: pytest.CaptureFixture[str]) -> None:
    """The JSON physics at its reset: hovering at y = 1.75, or on the floor below it."""
    phys = JsonPhysics(SimConfig(tunnel="basic", start=start, quiet=True), json_port=0,
                       publish=False)
    try:
        phys.scene.tunnel = corridor()
        phys.spawn = np.array([-3.5, 1.75, -1.5])
        phys.reset()
        assert phys.quad.state.on_ground is (start == "ground")
        assert phys.min_clearance == counted and phys.crashed == "starboard wall"
    finally:
        phys.close()
    assert capsys.readouterr().err.count("ardupilot: crashed into the starboard wall") == 1
