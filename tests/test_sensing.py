"""The env's sensing (bee_sitl/sensing.py): latency, observation age, lost frames, jitter and
per-episode ranges, each against a flight or a count derived by hand; and `bee-sitl eval
--latency`, a row per delay on the same episodes.

The clock: the airframe steps at 260 Hz and the policy every 50 ms, so a period is 13 ticks;
a latency of L ms is round(L · 0.26) ticks (Python's round: 25 ms = 6.5 ticks -> 6).
"""

from __future__ import annotations

import csv
import itertools
import json
import re
from pathlib import Path

import numpy as np
import pytest
from test_hostile_cli import one_line_error

from bee_sitl.cli import main
from bee_sitl.env import BeeTunnelEnv
from bee_sitl.sensing import Sensing, SensingEpisode
from bee_sitl.task import HEADING, velocity_ned

pytestmark = pytest.mark.timeout(120)

RATE = 260.0  # Hz: the airframe's physics rate (quad450.parm's SIM_RATE_HZ)
PERIOD = 13  # ticks per 50 ms control period
SEED = 11
# forward at full acceleration for 3 steps (0.45 m/s), then a slow zig-zag: the target changes
# every step, so a target flown a step late is a different flight
ACTIONS = [np.array([1.0, 0.0])] * 3 + [np.array([0.2 * (-1) ** k, 0.4 * (-1) ** (k // 3)])
                                        for k in range(37)]
ZEROS = {"latency_ms": 0.0, "jitter_ms": 0.0, "observation_age_ms": 0.0, "drop": 0.0,
         "flow_noise": 0.0}


def make_env(**kw) -> BeeTunnelEnv:
    """Tunnel 1 through a 16x12 camera: the flow is the same rule, just cheaper."""
    return BeeTunnelEnv(tunnels="basic", spawn="test", camera={"width": 16, "height": 12}, **kw)


def fly(env: BeeTunnelEnv, actions=ACTIONS, options: dict | None = None, force=None,
        ) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """(observations, positions, targets chosen) from reset on; ``force``: a SensingEpisode
    put in place of the episode's own after reset."""
    obs, info = env.reset(seed=SEED, options=options)
    if force is not None:
        env._sense = force
    seen, where, targets = [obs], [info["position"]], []
    for a in actions:
        obs, _, term, trunc, info = env.step(a)
        assert not (term or trunc), info["outcome"]
        seen.append(obs)
        where.append(info["position"])
        targets.append(env.target.copy())
    return seen, where, targets


def same(a: list[np.ndarray], b: list[np.ndarray]) -> bool:
    return len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


@pytest.fixture(scope="module")
def plain() -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    env = make_env()
    assert round(env.task.dt * env.quad.rate_hz) == PERIOD and env.quad.rate_hz == RATE
    return fly(env)


def test_all_zero_sensing_is_the_plain_env_bit_for_bit(plain) -> None:
    env = make_env(sensing=ZEROS)
    assert not env.sensing.active
    assert same(fly(env)[0], plain[0]) and same(fly(env)[1], plain[1])
    assert env._sense is None  # the plain path, not a delayed one of zero
    as_option = fly(make_env(), options={"sensing": ZEROS})  # reset's option alike
    assert same(as_option[0], plain[0]) and same(as_option[1], plain[1])


def test_a_forced_episode_of_zeros_flies_the_plain_trajectory(plain) -> None:
    """The delayed path itself (targets queued, the camera rendering at the period's end),
    with nothing to delay: the plain env's frames and positions exactly."""
    zero = SensingEpisode(0, 0, 0, 0.0, 0.0, np.random.default_rng(0), PERIOD, RATE)
    seen, where, _ = fly(make_env(), force=zero)
    assert same(seen, plain[0]) and same(where, plain[1])


def test_one_period_of_latency_is_each_target_flown_one_step_late(plain) -> None:
    env = make_env(sensing={"latency_ms": 50.0})
    seen, where, targets = fly(env)
    assert env._sense.latency == PERIOD
    assert same(targets, plain[2])  # the same open-loop targets
    # the reference: the plain vehicle, driven by hand, target k set at the start of step k+1
    ref = make_env()
    obs, info = ref.reset(seed=SEED)
    assert np.array_equal(obs, seen[0]) and np.array_equal(info["position"], where[0])
    quad, frame = ref.quad, np.empty_like(obs)
    for k in range(len(ACTIONS)):
        if k:
            quad.set_velocity_target(velocity_ned(targets[k - 1]), ref.tunnel.flight_height,
                                     frame="ned", yaw=HEADING)
        quad.advance(ref.task.dt)
        assert np.array_equal(quad.state.position, where[k + 1]), k
        ref.scene.observe(frame)
        assert np.array_equal(frame, seen[k + 1]), k
    assert not np.array_equal(where[-1], plain[1][-1])  # and it is another flight than plain


def test_an_observation_one_period_old_is_the_previous_frame(plain) -> None:
    env = make_env(sensing={"observation_age_ms": 50.0})
    seen, where, _ = fly(env)
    assert (env._sense.age, env._sense.render_offset) == (PERIOD, 0)
    assert same(where, plain[1])  # the same flight (the actions are fixed) ...
    assert np.array_equal(seen[0], plain[0][0])  # ... seen a step late: reset's frame twice
    assert same(seen[1:], plain[0][:-1])


def spy(env: BeeTunnelEnv) -> list[tuple[int, tuple[float, float]]]:
    """(tick since reset, NED velocity) of each target the vehicle is given from now on."""
    quad, log, tick = env.quad, [], [0]
    advance, set_target = quad.advance, quad.set_velocity_target

    def counted(duration: float) -> None:
        tick[0] += round(duration * RATE)
        advance(duration)

    def logged(v, *args, **kw):
        log.append((tick[0], tuple(v)))
        return set_target(v, *args, **kw)

    quad.advance, quad.set_velocity_target = counted, logged
    return log


def test_half_a_period_of_latency_applies_each_target_at_tick_6() -> None:
    env = make_env(sensing={"latency_ms": 25.0})
    env.reset(seed=SEED)
    assert env._sense.latency == 6  # 25 ms x 260 Hz = 6.5 ticks, round half to even
    log = spy(env)
    targets = []
    for a in ACTIONS[:5]:
        env.step(a)
        targets.append(velocity_ned(env.target))
    assert log == [(PERIOD * k + 6, t) for k, t in enumerate(targets)]


def test_half_a_period_of_latency_lies_between_none_and_one_period() -> None:
    """Accelerating forward, each delay flies the same targets later: less far, in order."""
    x = {}
    for ms in (0.0, 25.0, 50.0):
        env = make_env(sensing={"latency_ms": ms})
        x[ms] = fly(env, actions=[np.array([1.0, 0.0])] * 10)[1][-1][0]
    assert x[0.0] > x[25.0] > x[50.0]


def test_half_the_frames_dropped_repeat_about_half_the_observations() -> None:
    """400 steps forward at 0.45 m/s: every fresh frame differs from the last (the plain env:
    no repeat), so each exact repeat is a lost frame; drop 0.5 gives Binomial(400, 0.5)
    repeats, 200 ± 10: within 5 σ."""
    actions = [np.array([1.0, 0.0])] * 3 + [np.zeros(2)] * 397

    def repeats(env: BeeTunnelEnv) -> int:
        seen = fly(env, actions=actions)[0]
        return sum(np.array_equal(a, b) for a, b in itertools.pairwise(seen))

    assert repeats(make_env()) == 0
    n = repeats(make_env(sensing={"drop": 0.5}))
    assert 150 <= n <= 250, n


def test_jitter_never_lets_an_action_overtake_an_earlier_one() -> None:
    """Latency 13 ± 10 ticks: each action is due in [t + 3, t + 23] or, were that before the
    previous action's, with it; never earlier."""
    ep = SensingEpisode(PERIOD, 10, 0, 0.0, 0.0, np.random.default_rng(5), PERIOD, RATE)
    ticks = [PERIOD * k for k in range(500)]
    due = [ep.due(t) for t in ticks]
    assert all(a <= b for a, b in itertools.pairwise(due))
    assert all(t + 3 <= d <= t + 23 for t, d in zip(ticks, due, strict=True))
    assert any(a == b for a, b in itertools.pairwise(due))  # the clamp did happen
    short = SensingEpisode(3, 10, 0, 0.0, 0.0, np.random.default_rng(6), PERIOD, RATE)
    assert all(short.due(t) >= t for t in ticks)  # a negative delay is no delay


def test_jittered_targets_reach_the_vehicle_in_the_order_chosen() -> None:
    env = make_env(sensing={"latency_ms": 50.0, "jitter_ms": 40.0})
    env.reset(seed=SEED)
    assert (env._sense.latency, env._sense.jitter) == (13, 10)  # round(10.4)
    log = spy(env)
    targets = []
    for a in ACTIONS:
        env.step(a)
        targets.append(velocity_ned(env.target))
    applied = [v for _, v in log]
    assert applied == targets[:len(applied)] and len(applied) >= len(targets) - 3
    assert [t for t, _ in log] == sorted(t for t, _ in log)


def test_a_range_is_drawn_per_episode_within_bounds_and_again_for_the_same_seed() -> None:
    spec = {"latency_ms": [20.0, 120.0], "drop": [0.0, 0.3], "observation_age_ms": 30.0}
    env, twin = make_env(sensing=spec), make_env(sensing=spec)
    draws = []
    for seed in range(12):
        env.reset(seed=seed)
        s = env._sense
        assert 5 <= s.latency <= 31 and 0.0 <= s.drop <= 0.3  # round(5.2), round(31.2) ticks
        assert s.age == 8  # a fixed value stays fixed: round(7.8)
        draws.append((s.latency, s.drop))
    assert len({d[0] for d in draws}) >= 6 and len({d[1] for d in draws}) == 12
    for seed in (0, 7):
        twin.reset(seed=seed)
        assert (twin._sense.latency, twin._sense.drop) == draws[seed]
    env.reset(seed=3, options={"sensing": {"latency_ms": 100.0}})  # one episode's own
    assert (env._sense.latency, env._sense.drop) == (26, 0.0)
    env.reset(seed=3)
    assert (env._sense.latency, env._sense.drop) == draws[3]  # and back


@pytest.mark.parametrize(("options", "name"), [
    ({"drop": 2}, "drop"), ({"latency_ms": -1}, "latency_ms"),
    ({"latency_ms": [100, 50]}, "latency_ms"), ({"flow_noise": 11}, "flow_noise"),
    ({"latency": 1}, "latency"),
    ({"jitter_ms": [1, 2]}, "jitter_ms"), ({"drop": "x"}, "drop")])
def test_bad_values_fail_naming_the_option(options: dict, name: str) -> None:
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        Sensing.coerce(options)
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        make_env(sensing=options)


def test_sensing_that_is_not_a_dict_fails_in_one_line() -> None:
    with pytest.raises(ValueError, match="sensing 5"):
        Sensing.coerce(5)  # type: ignore[arg-type]


def test_a_bad_reset_option_fails_too() -> None:
    env = make_env()
    with pytest.raises(ValueError, match=r"unknown option.*latency; known: latency_ms"):
        env.reset(seed=0, options={"sensing": {"latency": 50}})


# ---- bee-sitl eval --latency -------------------------------------------------------------


def test_eval_latency_parses_delays_and_refuses_nonsense_in_one_line(capsys) -> None:
    from bee_sitl.learning.eval_command import parse_latencies

    assert parse_latencies("0,50,100,150") == (0.0, 50.0, 100.0, 150.0)
    assert parse_latencies("25") == (25.0,)
    within = "milliseconds within [0, 2000]"  # Sensing's limit (bee_sitl.sensing.LIMITS)
    for bad, why in [("0,abc", f"'abc': {within}"), ("0,-5", f"'-5': {within}"),
                     ("5000", within), ("0,,50", f"an empty item: {within}"),
                     ("50,50", "50 ms given twice")]:
        with pytest.raises(ValueError, match="^" + re.escape(f"--latency {bad!r}: {why}")):
            parse_latencies(bad)
    for argv, line in [(["--latency", "0,abc"], f"--latency '0,abc': 'abc': {within}"),
                       (["--latency", "-50"], f"--latency '-50': {within}"),
                       (["--drop", "2"], "--drop '2': a probability within [0, 0.95]"),
                       (["--drop", "0:0.5"], "--drop '0:0.5': a probability within [0, 0.95]"),
                       (["--flow-noise", "x"], "--flow-noise 'x': a scale within [0, 10]"),
                       (["--latency-jitter", "1001"],
                        "--latency-jitter '1001': milliseconds within [0, 1000]")]:
        assert line in one_line_error(capsys, ["eval", "--policy", "x.zip", *argv])


def test_the_flags_take_sensings_own_limits() -> None:
    """sim's and eval's sensing flags parse through bee_sitl.sensing: Sensing's LIMITS."""
    from bee_sitl.flight import config as sim
    from bee_sitl.learning import eval_command as ev
    from bee_sitl.sensing import LIMITS

    flags = {"latency_ms": (sim.parse_latency, ev.parse_latencies),
             "jitter_ms": (sim.parse_jitter, ev._parse_jitter),
             "observation_age_ms": (sim.parse_age, ev._parse_age),
             "drop": (sim.parse_drop, ev._parse_drop),
             "flow_noise": (sim.parse_flow_noise, ev._parse_flow_noise)}
    assert set(flags) == set(LIMITS)
    for name, hi in LIMITS.items():
        with pytest.raises(ValueError, match=rf"\b{name}\b"):
            Sensing(**{name: hi * 1.01})
        for parse in flags[name]:
            assert parse(f"{hi:g}") in (hi, (hi,))
            with pytest.raises(ValueError, match=re.escape(f"within [0, {hi:g}]")):
                parse(f"{hi * 1.01:g}")


def test_eval_latency_runs_a_row_per_delay_on_the_same_episodes(tmp_path: Path,
                                                                 capsys) -> None:
    from bee_sitl.learning.checkpoint import shipped_agents
    from bee_sitl.learning.eval_command import EvalConfig, evaluate_checkpoint

    agent = str(shipped_agents("paper")[0])
    out = tmp_path / "eval"
    assert main(["eval", "--policy", agent, "--episodes", "1", "--tunnel", "basic",
                 "--latency", "0,150", "--jobs", "1", "--out", str(out)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split()[:2] == ["latency", "n"] and lines[0].split()[-1] == "basic"
    assert [ln.split()[:3] for ln in lines[2:4]] == [["0", "ms", "1"], ["150", "ms", "1"]]
    res = json.loads((out / "eval.json").read_text())
    assert [r["latency_ms"] for r in res["rows"]] == [0.0, 150.0]
    assert res["rows"][1]["sensing"] == {**ZEROS, "latency_ms": 150.0}
    npz = np.load(out / "trajectories.npz")
    assert list(npz["latency_ms"]) == [0.0, 150.0] and list(npz["tunnels"]) == ["basic"] * 2
    assert not np.array_equal(npz["basic_000"], npz["basic_001"])  # the delay flew otherwise
    assert sorted(p.name for p in out.glob("*.png")) == ["trajectories_basic_0ms.png",
                                                         "trajectories_basic_150ms.png"]
    # no latency at all is eval as it was: the 0 ms row is that very episode
    cfg = EvalConfig(policy=agent, tunnel="basic", episodes=1, jobs=1)
    plain, eps = evaluate_checkpoint(cfg)
    assert "sensing" not in plain and "rows" not in plain
    assert plain["summary"] == res["rows"][0]["summary"]
    _, both = evaluate_checkpoint(EvalConfig(policy=agent, tunnel="basic", episodes=1, jobs=1,
                                             latency=(0.0, 150.0)))
    assert [e.seed for e in both] == [eps[0].seed] * 2
    assert np.array_equal(both[0].trajectory, eps[0].trajectory)


def test_a_parallel_shard_carries_its_sensing() -> None:
    """The function a worker process runs (here in this one): the sensing in its call is
    the one its episodes fly."""
    from bee_sitl.learning.actors import load_actor
    from bee_sitl.learning.checkpoint import env_kwargs, shipped_agents
    from bee_sitl.learning.evaluate import EpisodeRunner, _shard, shard_calls

    agent = str(shipped_agents("paper")[0])
    act = load_actor(agent)
    kw = env_kwargs(act.meta)
    late = {**ZEROS, "latency_ms": 150.0}
    calls = shard_calls(agent, kw, ["basic"], 1, 0, "test", late)
    assert len(calls) == 1 and calls[0][-1] == late
    (_, ep), = _shard(*calls[0])
    mine = EpisodeRunner(kw).run(act, ["basic"], 1, sensing=late)[0]
    plain = EpisodeRunner(kw).run(act, ["basic"], 1)[0]
    assert np.array_equal(ep.trajectory, mine.trajectory)
    assert not np.array_equal(ep.trajectory, plain.trajectory)


def test_the_rows_csv_carries_the_latency_column(tmp_path: Path) -> None:
    from bee_sitl.learning.evaluate_many import FIELDS, LATENCY_FIELDS, table, write_csv

    row = {"checkpoint": "a.zip", "tunnel": "basic", "episodes": 2, "success_rate": 0.5,
           "crash_rate": 0.5, "out_of_bounds_rate": 0.0, "timeout_rate": 0.0,
           "mean_progress": 10.0, "mean_time_to_goal": 12.5}
    rows = [{"checkpoint": "a.zip", "latency_ms": ms, **row} for ms in (0.0, 100.0)]
    with write_csv(tmp_path / "rows.csv", rows).open() as fh:
        got = list(csv.DictReader(fh))
    assert list(got[0]) == LATENCY_FIELDS == ["checkpoint", "latency_ms", *FIELDS[1:]]
    assert [r["latency_ms"] for r in got] == ["0.0", "100.0"]
    assert [ln.split()[1:3] for ln in table(rows).splitlines()[2:]] == [["0", "ms"],
                                                                        ["100", "ms"]]
    with write_csv(tmp_path / "plain.csv", [row]).open() as fh:  # without: as it was
        assert list(next(csv.DictReader(fh))) == FIELDS
