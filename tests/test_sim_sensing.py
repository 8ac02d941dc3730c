"""`bee-sitl sim --latency/--latency-jitter/--observation-age/--drop/--flow-noise`: the env's
``sensing`` in the SITL world, so a flight and the env episode it stands for still agree.

The rule that pairs them (``SimConfig.draw``): `bee-sitl sim --seed S --spawn test` flies the
episode ``BeeTunnelEnv(sensing=...).reset(seed=S, options={"tunnel": T, "spawn": "test"})``:
one stream from S gives the spawn, then the env's wind and camera generators, then the
sensing's. The unit tests derive their numbers by hand: a setpoint applied d ticks late, the
draws, where the camera renders; the slow one flies the whole stack as processes.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from test_hostile_cli import one_line_error
from test_sitl import Stack, in_process_trajectory

import tunnels
from bee_sitl.env import BeeTunnelEnv
from bee_sitl.flight.config import SimConfig
from bee_sitl.flight.external import ExternalPhysics
from bee_sitl.learning.checkpoint import shipped_agents
from bee_sitl.sensing import Sensing
from vehicle import Quadrotor
from vehicle.autopilot import Autopilot

pytestmark = pytest.mark.timeout(240)

M = mavutil.mavlink
# the options of the flight below, as sim flags and as the env's dict
FLAGS = ("--latency", "100", "--latency-jitter", "10", "--observation-age", "20",
         "--drop", "0.05")
SENSING = {"latency_ms": 100.0, "jitter_ms": 10.0, "observation_age_ms": 20.0, "drop": 0.05}
VN = "ap/cmd/vn-mps"  # the controller's north velocity target (JSBSim property)


# ---- the options -----------------------------------------------------------------------------
def test_the_flags_build_the_envs_sensing() -> None:
    from bee_sitl.cli import _parser
    from bee_sitl.config import build

    args = _parser("sim").parse_args(["sim", *FLAGS, "--flow-noise", "0.5:1"])
    cfg = build(SimConfig, args)
    assert cfg.sensing() == Sensing(**SENSING, flow_noise=(0.5, 1.0))
    args = _parser("sim").parse_args(["sim", "--latency", "0:150"])
    assert build(SimConfig, args).sensing() == Sensing(latency_ms=(0.0, 150.0))
    assert not SimConfig().sensing().active  # the defaults: none, the plain path


@pytest.mark.parametrize(("argv", "says"), [
    (["--drop", "2"], "--drop '2': a probability within [0, 0.95]"),
    (["--drop", "0.5:0.1"], "--drop '0.5:0.1': a probability within [0, 0.95], or LO:HI"),
    (["--latency", "fast"], "--latency 'fast': milliseconds within [0, 2000], or LO:HI"),
    (["--latency", "3000"], "--latency '3000': milliseconds within [0, 2000]"),
    (["--latency-jitter", "-1"], "--latency-jitter '-1': milliseconds within [0, 1000]"),
    (["--observation-age", "nan"], "--observation-age 'nan': milliseconds within [0, 2000]"),
    (["--flow-noise", "11"], "--flow-noise '11': a scale within [0, 10]"),
])
def test_bad_values_give_one_clear_line(capsys, argv: list[str], says: str) -> None:
    assert says in one_line_error(capsys, ["sim", *argv])


@pytest.mark.parametrize(("backend", "named"), [
    (["--pose-from", "tcp:127.0.0.1:9"], "--pose-from"),
    (["--physics-for", "ardupilot"], "--physics-for ardupilot"),
    (["--physics-for", "px4"], "--physics-for px4")])
def test_other_autopilots_refuse_the_latency_and_say_who_takes_it(capsys, backend: list[str],
                                                                  named: str) -> None:
    line = one_line_error(capsys, ["sim", *backend, "--latency-jitter", "5"])
    assert f"--latency/--latency-jitter with {named}: " in line
    assert "only --physics-for bee-sitl (our autopilot) delays them" in line


def test_the_sim_draws_as_the_env_draws_its_episode() -> None:
    tunnel = tunnels.load("basic")
    env = BeeTunnelEnv(tunnels="basic", sensing=SENSING)
    _, info = env.reset(seed=3, options={"tunnel": "basic", "spawn": "test"})
    spawn, sense = SimConfig(seed=3, latency=100.0, latency_jitter=10.0, observation_age=20.0,
                             drop=0.05).draw(tunnel, 260.0, 13)
    # reset puts the vehicle at the spawn (to the FDM's feet-to-metres round trip)
    assert np.abs(spawn - info["position"]).max() < 1e-9
    assert sense is not None and env._sense is not None
    assert sense.rng.bit_generator.state == env._sense.rng.bit_generator.state
    # 100 ms of 260 Hz ticks is 26, 10 ms 3 (2.6), 20 ms 5 (5.2): rendered 5 ticks early
    assert (sense.latency, sense.jitter, sense.age, sense.render_offset) == (26, 3, 5, 5)
    # without sensing the spawn is the one the sim always drew, and nothing else is drawn
    plain, none = SimConfig(seed=3).draw(tunnel, 260.0, 13)
    assert none is None
    assert np.array_equal(plain, tunnel.sample_spawn(np.random.default_rng(3), "test"))


# ---- the autopilot: a setpoint flown d ticks after it arrived ---------------------------------
@pytest.fixture
def delayed():
    """An autopilot hovering in GUIDED whose setpoints take effect D ticks late, a client it has
    greeted, and the ticks at which setpoints arrived (what the delay was asked)."""
    arrived: list[int] = []
    ap = Autopilot(Quadrotor(), url="tcpin:127.0.0.1:0",
                   delay=lambda tick: arrived.append(tick) or tick + D)
    ap.reset()
    client = mavutil.mavlink_connection(f"tcp:127.0.0.1:{ap.urls[0].rsplit(':', 1)[1]}",
                                        source_system=255)
    deadline = time.monotonic() + 5.0
    while client.recv_match(type="HEARTBEAT", blocking=False) is None:
        assert time.monotonic() < deadline, "no HEARTBEAT from the autopilot"
        ap.keepalive()
        time.sleep(0.005)
    yield ap, client, arrived
    client.close()
    ap.close()


D = 30  # ticks: two control periods (13 each) and 4, so the delay crosses a step's slices
TICK = 1.0 / 260.0


def receive_setpoint(ap: Autopilot, client, vn: float = 1.0) -> None:
    """Send a NED velocity setpoint and let the autopilot take it, simulated time standing."""
    seen = ap.setpoints_received
    client.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x0DC7,
                                                  0, 0, 0, vn, 0, 0, 0, 0, 0, 0, 0)
    deadline = time.monotonic() + 5.0
    while ap.setpoints_received == seen:
        assert time.monotonic() < deadline, "the setpoint never arrived"
        ap.wait(0.01)
        ap.poll()


def test_a_setpoint_takes_effect_exactly_d_ticks_after_it_arrived(delayed) -> None:
    ap, client, arrived = delayed
    quad = ap.quad
    ap.step(5 * TICK)  # mid-period: tick 5
    receive_setpoint(ap, client)
    assert arrived == [5] and ap.setpoints_received == 1  # received (and counted) now
    assert quad.get_property(VN) == 0.0
    for tick in range(6, 5 + D + 1):  # one physics tick at a time
        ap.step(TICK)
        assert quad.get_property(VN) == (1.0 if tick == 5 + D else 0.0), tick


def test_a_long_step_is_cut_where_the_setpoint_is_due(delayed) -> None:
    """One step of three periods flies the same as a bare airframe given the target on tick
    D: the autopilot's advance is sliced there, not at its period boundaries only."""
    ap, client, _ = delayed
    receive_setpoint(ap, client)
    height = ap.quad.height_target
    ap.step(39 * TICK)
    ref = Quadrotor()
    ref.reset(position=(0.0, 0.0, -1.5), velocity=(0.0, 0.0, 0.0), yaw=0.0, on_ground=False)
    ref.advance(D * TICK)
    ref.set_velocity_target((1.0, 0.0), height, frame="ned")
    ref.advance((39 - D) * TICK)
    assert np.array_equal(ap.quad.state.position, ref.state.position)
    assert np.array_equal(ap.quad.state.velocity, ref.state.velocity)


def test_a_stop_is_not_overtaken_by_setpoints_still_due(delayed) -> None:
    """A rejected setpoint stops the vehicle at once (ArduCopter's rule) and drops the ones
    still to come: they were sent before the stop."""
    ap, client, _ = delayed
    receive_setpoint(ap, client)
    seen = ap.setpoints_rejected
    client.mav.set_position_target_local_ned_send(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x0DC7,
                                                  0, 0, 0, float("nan"), 0, 0, 0, 0, 0, 0, 0)
    deadline = time.monotonic() + 5.0
    while ap.setpoints_rejected == seen:
        assert time.monotonic() < deadline
        ap.wait(0.01)
        ap.poll()
    ap.step((D + 13) * TICK)
    assert ap.quad.get_property(VN) == 0.0


# ---- the frame side of another autopilot's physics -------------------------------------------
def test_external_physics_renders_age_early_and_starts_each_flight(monkeypatch) -> None:
    """ArduPilot's and PX4's physics (400, 500 Hz): 20 ms is 8 ticks at 400 Hz, so of a 20-tick
    period the camera renders at tick 12 and the frame goes out at 20, what the policy sees."""
    phys = ExternalPhysics(SimConfig(observation_age=20.0, drop=0.05), 400, publish=False)
    assert (phys.decim, phys.sense.render_offset) == (20, 8)
    renders: list[int] = []
    render = phys.scene.render
    monkeypatch.setattr(phys.scene, "render", lambda: renders.append(phys.steps) or render())
    seen: list[bool] = []
    start, see = phys.sense.start, phys.sense.see
    monkeypatch.setattr(phys.sense, "start", lambda f: seen.append(True) or start(f))
    monkeypatch.setattr(phys.sense, "see", lambda f: seen.append(False) or see(f))
    phys.place()
    phys.publish()  # the flight's first frame, rendered now
    phys.advance(45)
    assert renders == [0, 12, 32]
    assert seen == [True, False, False]
    phys.close()


# ---- the whole stack ---------------------------------------------------------------------------
@pytest.mark.slow
def test_a_sensed_lockstep_flight_reproduces_the_env_episode(tmp_path: Path) -> None:
    """The sim and fly as processes, over MAVLink and Zenoh, with 100 ± 10 ms latency, frames
    20 ms old, 5 % lost and the estimator's measured flow error: the env episode with the same
    options, drawn from the same seed, flown to within the float32 setpoints' rounding (as
    without sensing; measured 4e-7 m, 9e-7 m without the flow error)."""
    agent = shipped_agents()[0]
    stats = tmp_path / "sim.json"
    stack = Stack(tmp_path, "--tunnel", "basic", "--lockstep", "--start", "air", "--seed", "3",
                  *FLAGS, "--flow-noise", "1", "--stats", str(stats))
    try:
        fly = stack.fly(agent)
        assert fly.wait(180) in (0, 1), fly.stderr.read()
        res = json.loads(stack.result.read_text())
    finally:
        stack.stop()
    drawn = json.loads(stats.read_text())["sensing"]
    assert (drawn["latency_ms"], drawn["drop"], drawn["flow_noise"]) == (100.0, 0.05, 1.0)
    expected, outcome = in_process_trajectory(agent, "basic", 3,
                                              sensing={**SENSING, "flow_noise": 1.0})
    flown = np.array(res["trajectory"])
    assert res["outcome"] == outcome and res["lost_frames"] == 0  # a drop is a repeat, no gap
    assert len(flown) == len(expected)
    assert np.abs(flown - expected).max() < 1e-3
    plain, _ = in_process_trajectory(agent, "basic", 3)  # and the sensing made a difference
    n = min(len(plain), len(expected))
    assert np.abs(plain[:n] - expected[:n]).max() > 1e-2
