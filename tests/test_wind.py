"""Wind through JSBSim's atmosphere: still air unchanged, a crosswind held by a tilt that
balances the airframe's drag, gusts as JSBSim shapes them, the env's per-episode draws."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from bee_sitl.env import BeeTunnelEnv
from vehicle import Quadrotor, Wind

K_LIN = 0.30  # N per m/s (aircraft/quad450: aero/param/k-lin-xy-N_per_mps)
HALF_RHO_CDA = 0.0091875  # kg/m (aero/param/half-rho-cda-y-kg_per_m)


def hover(q: Quadrotor, wind: Wind | None, seconds: float, seed: int = 1) -> np.ndarray:
    q.set_wind(wind, np.random.default_rng(seed))
    q.reset(position=(0.0, 0.0, -1.5))
    q.set_velocity_target((0.0, 0.0), 1.5, frame="ned", yaw=0.0)
    out = []
    for _ in range(round(seconds / 0.05)):
        q.advance(0.05)
        out.append([*q.state.position, q.state.euler[0], *q.air_velocity()])
    return np.array(out)


def test_still_air_is_bit_identical_before_and_after_a_wind() -> None:
    q = Quadrotor()
    calm = hover(q, None, 2.0)
    assert np.array_equal(hover(Quadrotor(), Wind(), 2.0), calm)
    hover(q, Wind(east=2.0, gust=1.0), 2.0)
    assert np.array_equal(hover(q, None, 2.0), calm)  # the wind went with its episode


@pytest.mark.parametrize("east", [1.0, 3.0])
def test_crosswind_is_held_by_the_tilt_that_balances_drag(east: float) -> None:
    q = Quadrotor()
    run = hover(q, Wind(east=east), 8.0)
    drag = K_LIN * east + HALF_RHO_CDA * east * east  # N, the air 'east' m/s past a vehicle at rest
    roll = math.atan2(drag, q._fdm.mass * q._fdm.gravity)
    assert run[-1, 3] == pytest.approx(-roll, rel=0.05)  # tilted west, into the wind
    assert abs(run[-1, 1]) < 0.05  # position held
    assert 0.02 < run[:, 1].max() < 0.2 * east  # blown downwind first, then brought back
    np.testing.assert_allclose(run[-1, 4:], [0.0, east, 0.0], atol=1e-9)


def test_gusts_reach_their_peak_and_are_seeded() -> None:
    q = Quadrotor()
    a = hover(q, Wind(gust=2.0, gust_interval=1.0, gust_duration=1.5), 10.0, seed=3)
    b = hover(q, Wind(gust=2.0, gust_interval=1.0, gust_duration=1.5), 10.0, seed=3)
    assert np.array_equal(a, b)
    speed = np.hypot(a[:, 4], a[:, 5])
    assert speed.max() == pytest.approx(2.0, rel=0.02)  # the cosine gust holds its magnitude
    assert speed.min() == 0.0 and (speed > 0.1).mean() > 0.3
    assert np.all(a[:, 6] == 0.0)  # horizontal gusts
    c = hover(q, Wind(gust=2.0, gust_interval=1.0, gust_duration=1.5), 10.0, seed=4)
    assert not np.array_equal(a, c)


def test_wind_refuses_nonsense() -> None:
    with pytest.raises(ValueError, match="finite"):
        Wind(east=math.nan)
    with pytest.raises(ValueError, match="gust"):
        Wind(gust=-1.0)
    with pytest.raises(ValueError, match="lo <= hi"):
        BeeTunnelEnv(wind={"east": [1.0, -1.0]})
    with pytest.raises(TypeError):
        BeeTunnelEnv(wind={"sideways": 1.0})


def test_env_draws_the_wind_per_episode_from_its_ranges() -> None:
    env = BeeTunnelEnv(tunnels="basic", wind={"east": [-1.5, 1.5]})
    winds = []
    for seed in (0, 1, 0):
        env.reset(seed=seed)
        winds.append(env.quad.wind.east)
    assert winds[0] == winds[2] != winds[1]
    assert all(-1.5 <= w <= 1.5 for w in winds)
    env.reset(seed=0, options={"wind": None})
    assert env.quad.wind is None
    assert env.options()["wind"] == {"east": [-1.5, 1.5]}
    fixed = BeeTunnelEnv(tunnels="basic", wind=1.0)
    fixed.reset(seed=0)
    assert fixed.quad.wind == Wind(east=1.0)


def test_json_backend_reports_the_wind_to_ardupilot() -> None:
    from bee_sitl.flight.ardupilot import JsonPhysics
    from bee_sitl.flight.config import SimConfig

    phys = JsonPhysics(SimConfig(wind=(0.5, 1.0), start="air"), json_port=0, publish=False)
    try:
        line = json.loads(phys.encode())
    finally:
        phys.sock.close()
    np.testing.assert_allclose(line["velocity_wind"], [0.5, 1.0, 0.0], atol=1e-9)


def test_bad_wind_option_is_one_line(capsys: pytest.CaptureFixture) -> None:
    from test_hostile_cli import one_line_error

    for argv in (["sim", "--wind", "east"], ["eval", "--wind", "1,nan"]):
        err = one_line_error(capsys, argv)
        assert f"--wind {argv[2]!r}" in err and "NORTH,EAST" in err
    assert "--gust -1" in one_line_error(capsys, ["sim", "--gust", "-1"])
