"""BeeTunnel-v0: API discipline, every reward and ending, reproducibility."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import bee_sitl  # noqa: F401  (registers BeeTunnel-v0)
import tunnels
from bee_sitl.env import BeeTunnelEnv
from bee_sitl.task import Task


def fly(env: BeeTunnelEnv, action: tuple[float, float], position: tuple[float, float, float],
        tunnel: str = "basic", limit: int = 700) -> tuple[list[float], bool, bool, dict]:
    env.reset(seed=0, options={"tunnel": tunnel, "position": position})
    rewards = []
    for _ in range(limit):
        _, r, term, trunc, info = env.step(np.array(action, dtype=np.float32))
        rewards.append(r)
        if term or trunc:
            return rewards, term, trunc, info
    raise AssertionError("episode did not end")


def test_gymnasium_and_sb3_env_checkers() -> None:
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    check_env(gym.make("BeeTunnel-v0").unwrapped, skip_render_check=True)
    sb3_check_env(BeeTunnelEnv(), warn=True)


def test_spaces_tell_the_truth() -> None:
    env = BeeTunnelEnv()
    assert env.observation_space.shape == (3, 60, 80)
    assert env.observation_space.dtype == np.float32
    assert env.action_space.low.tolist() == [-1, -1] and env.action_space.high.tolist() == [1, 1]
    obs, _ = env.reset(seed=1)
    assert env.observation_space.contains(obs)


def test_action_is_scaled_to_3_mps2_and_target_clipped_at_2_mps() -> None:
    env = BeeTunnelEnv(tunnels="empty")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([1.0, -0.5], np.float32))
    np.testing.assert_allclose(info["target_velocity"], [3.0 * 0.05, -1.5 * 0.05])
    for _ in range(20):
        _, _, _, _, info = env.step(np.array([1.0, -5.0], np.float32))  # clipped to -1
    np.testing.assert_allclose(info["target_velocity"], [2.0, -2.0])


def test_drive_into_a_column_is_minus_one_and_terminated() -> None:
    env = BeeTunnelEnv()
    col = tunnels.load("basic").columns[0]  # (1.6, -1.05), 1 m round
    rewards, term, trunc, info = fly(env, (1.0, 0.0), (-1.0, col.y, -1.5))
    assert term and not trunc and info["outcome"] == "crash"
    assert rewards[-1] == -1.0 and all(r >= 0 for r in rewards[:-1])
    # the sphere (radius 0.339 m) touches the column's face at x = 1.6 - 0.5 - 0.339 = 0.761;
    # at ≤ 2 m/s the 50 ms step overshoots that by at most 0.1 m
    assert 0.761 <= info["position"][0] <= 0.761 + 0.1


def test_hover_is_truncated_at_600_steps_not_terminated() -> None:
    env = BeeTunnelEnv()
    rewards, term, trunc, info = fly(env, (0.0, 0.0), (-3.0, 0.0, -1.5))
    assert trunc and not term and info["outcome"] == "timeout"
    assert len(rewards) == 600 == Task().max_steps
    assert sum(rewards) < 0.01  # hovering makes no progress
    assert abs(info["position"][2] + 1.5) < 0.05


def test_reaching_the_goal_line_is_success() -> None:
    env = BeeTunnelEnv()
    rewards, term, trunc, info = fly(env, (1.0, 0.0), (18.5, 0.0, -1.5))
    assert term and not trunc and info["is_success"] and info["outcome"] == "success"
    assert info["position"][0] > 20.0
    # the rewards add up to the furthest x reached minus the start
    assert sum(rewards) == pytest.approx(info["position"][0] - 18.5, abs=1e-9)


def test_leaving_the_bounds_is_minus_half() -> None:
    env = BeeTunnelEnv()
    rewards, term, _, info = fly(env, (-1.0, 0.0), (-6.0, 0.0, -1.5))
    assert term and info["outcome"] == "out_of_bounds" and rewards[-1] == -0.5
    assert info["position"][0] <= -7.0


def test_same_seed_same_episode() -> None:
    a, b = BeeTunnelEnv(), BeeTunnelEnv()
    acts = np.random.default_rng(3).uniform(-1, 1, (80, 2)).astype(np.float32)
    oa, ia = a.reset(seed=42)
    ob, ib = b.reset(seed=42)
    np.testing.assert_array_equal(oa, ob)
    assert ia["tunnel"] == ib["tunnel"]
    for act in acts:
        ra, rb = a.step(act), b.step(act)
        np.testing.assert_array_equal(ra[0], rb[0])
        assert ra[1:4] == rb[1:4]
        np.testing.assert_array_equal(ra[4]["position"], rb[4]["position"])
        if ra[2] or ra[3]:
            break
    c = BeeTunnelEnv()
    _, ic = c.reset(seed=43)
    assert ic["tunnel"] != ia["tunnel"] or not np.array_equal(ic["position"], ia["position"])


def test_tunnels_drawn_uniformly_and_spawns_in_region() -> None:
    env = BeeTunnelEnv(spawn="test")
    seen = {}
    for s in range(120):
        _, info = env.reset(seed=s)
        seen[info["tunnel"]] = seen.get(info["tunnel"], 0) + 1
        r = env.tunnel.spawn["test"]
        assert r.x[0] <= info["position"][0] <= r.x[1] and r.y[0] <= info["position"][1] <= r.y[1]
    assert set(seen) == {"basic", "three", "narrow", "four", "wide", "baffles"}  # paper 1-6
    assert min(seen.values()) >= 8  # 20 expected each


def test_options_frame_stack_camera_generated_and_render() -> None:
    env = BeeTunnelEnv(frame_stack=2, camera={"width": 32, "height": 24, "log_magnitude": True})
    obs, _ = env.reset(seed=0)
    assert obs.shape == (6, 24, 32)
    assert np.all(obs[3:] == 0)  # no previous frame yet
    obs2, *_ = env.step(np.array([1.0, 0.0], np.float32))
    np.testing.assert_array_equal(obs2[3:], obs[:3])
    gen = BeeTunnelEnv(generated=True, render_mode="rgb_array")
    _, info = gen.reset(seed=5)
    assert info["tunnel"] == "generated"
    gen.step(np.zeros(2, np.float32))
    img = gen.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8
    with pytest.raises(ValueError, match="spawn"):
        BeeTunnelEnv(spawn="middle")


def test_pool_replay_favours_the_tunnels_failed_most() -> None:
    pool = [str(p) for p in tunnels.benchmark(4)]
    env = BeeTunnelEnv(tunnels="basic", pool=pool, pool_share=1.0, pool_replay=1.0)
    env._pool_runs[:] = [[10, 0], [10, 10], [10, 0], [10, 0]]  # episodes, failures
    names = []
    for seed in range(700):
        env.reset(seed=seed)
        names.append(env.tunnel.name)
    # weights (failures + 1) / (episodes + 2): 11/12 against 1/12 for each of the others
    assert abs(names.count("bench001") - 700 * 11 / 14) < 60
    uniform = BeeTunnelEnv(tunnels="basic", pool=pool, pool_share=1.0)
    uniform._pool_runs[:] = env._pool_runs
    counts = []
    for seed in range(400):
        uniform.reset(seed=seed)
        counts.append(uniform.tunnel.name)
    assert abs(counts.count("bench001") - 100) < 35
    # an episode on a pool tunnel is counted when it ends, with its outcome
    env._pool_runs[:] = 0
    env.reset(seed=1)
    i = pool.index(str(tunnels.BENCHMARK_DIR / f"{env.tunnel.name}.toml"))
    done, info = False, {}
    while not done:
        _, _, term, trunc, info = env.step(np.array([1.0, 1.0], np.float32))  # into a wall
        done = term or trunc
    assert env._pool_runs[i].tolist() == [1.0, float(info["outcome"] != "success")]
    assert env._pool_runs.sum(axis=0).tolist() == env._pool_runs[i].tolist()
    with pytest.raises(ValueError, match="pool_replay"):
        BeeTunnelEnv(pool=pool, pool_replay=2.0)


def test_replay_favours_the_named_tunnels_failed_most_too() -> None:
    env = BeeTunnelEnv(tunnels="basic,three,wide", pool_replay=1.0)
    env._named_runs[:] = [[10, 0], [10, 0], [10, 10]]  # the wide tunnel fails every time
    names = []
    for seed in range(600):
        env.reset(seed=seed)
        names.append(env.tunnel.name)
    assert abs(names.count("wide") - 600 * 11 / 13) < 50  # weights 1/12, 1/12, 11/12
    env._named_runs[:] = 0  # an episode counts in its tunnel's row when it ends
    env.reset(seed=3)
    i = env.tunnel_names.index(env.tunnel.name)
    done, info = False, {}
    while not done:
        _, _, term, trunc, info = env.step(np.array([1.0, 1.0], np.float32))  # into a wall
        done = term or trunc
    assert env._named_runs[i].tolist() == [1.0, float(info["outcome"] != "success")]
    assert env._named_runs.sum() == env._named_runs[i].sum()
    # an evaluation episode (tunnel given) counts nowhere
    env.reset(seed=4, options={"tunnel": "basic"})
    for _ in range(3):
        env.step(np.zeros(2, np.float32))
    assert env._named_runs.sum() == env._named_runs[i].sum()
