"""The env <-> onboard contract (bee_sitl.task): each rule on numbers derived by hand."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import tunnels
from bee_sitl.env import BeeTunnelEnv
from bee_sitl.scene import Scene
from bee_sitl.task import (
    PAPER_TASK,
    FrameStack,
    Outcome,
    Task,
    deterministic_action,
    judge,
    velocity_ned,
)

BASIC = tunnels.load("basic")  # goal_x 20, bounds_x (-7, 27)


def test_judge_in_order_crash_bounds_goal_time() -> None:
    y = BASIC.spawn["test"].y[0]
    inside, beyond_goal, outside = (np.array([x, y, -1.5]) for x in (0.0, 20.5, 27.5))
    assert judge(BASIC, inside, 10, PAPER_TASK) is None
    assert judge(BASIC, inside, 10, PAPER_TASK, crashed=True) is Outcome.CRASH
    assert judge(BASIC, beyond_goal, 10, PAPER_TASK, crashed=True) is Outcome.CRASH
    assert judge(BASIC, outside, 10, PAPER_TASK) is Outcome.OUT_OF_BOUNDS
    assert judge(BASIC, beyond_goal, 10, PAPER_TASK) is Outcome.SUCCESS
    # 30 s at 20 Hz = 600 periods: the 600th step truncates, the 599th does not
    assert judge(BASIC, inside, 599, PAPER_TASK) is None
    assert judge(BASIC, inside, 600, PAPER_TASK) is Outcome.TIMEOUT
    assert Outcome.SUCCESS == "success"  # the strings results and figures carry


def test_integration_starts_from_rest_and_clips() -> None:
    t = PAPER_TASK.initial_target()
    assert t.tolist() == [0.0, 0.0]
    t = PAPER_TASK.integrate(t, np.array([1.0, -0.5]))  # 3 m/s^2 x 0.05 s = 0.15 m/s
    np.testing.assert_allclose(t, [0.15, -0.075])
    for _ in range(100):
        t = PAPER_TASK.integrate(t, np.array([5.0, -5.0]))  # actions clip to +-1, v to +-2
    assert t.tolist() == [2.0, -2.0]


def test_the_frame_rule_is_ned_at_heading_zero() -> None:
    assert velocity_ned(np.array([1.5, -0.25])) == (1.5, -0.25)


def test_frame_stack_keeps_the_newest_first() -> None:
    s = FrameStack(2, 2, 3)
    a, b = np.full((3, 2, 3), 1.0, np.float32), np.full((3, 2, 3), 2.0, np.float32)
    s.push(a)
    out = s.push(b)
    assert out.shape == (6, 2, 3) and (out[:3] == 2.0).all() and (out[3:] == 1.0).all()
    s.clear()
    assert not s.array.any()
    with pytest.raises(ValueError, match="at least 1"):
        FrameStack(0, 2, 3)


def test_the_deterministic_action_is_the_clipped_mean() -> None:
    net = torch.nn.Linear(1, 2)
    with torch.no_grad():
        net.weight[:] = torch.tensor([[3.0], [-0.5]])
        net.bias[:] = 0.0
    obs = np.array([[1.0], [0.5]], np.float32)
    np.testing.assert_allclose(deterministic_action(net, obs), [[1.0, -0.5], [1.0, -0.25]])


def test_dt_must_be_the_vehicles_control_period() -> None:
    with pytest.raises(ValueError, match="BEE_CTRL_PERIOD"):
        Scene(BASIC, vehicle_params={"BEE_CTRL_PERIOD": 0.1})
    with pytest.raises(ValueError, match="control period"):
        Task(dt=0.1).check_period(0.05)


def test_the_env_flies_the_target_as_the_onboard_process_sends_it() -> None:
    env = BeeTunnelEnv(tunnels="basic")
    env.reset(seed=0)
    target = PAPER_TASK.initial_target()
    for action in ([1.0, 0.0], [0.5, -1.0], [-1.0, 1.0]):
        env.step(np.array(action))
        target = PAPER_TASK.integrate(target, np.array(action))
        # what the controller flies is the NED velocity fly sends as LOCAL_NED
        sent = (env.quad.get_property("ap/cmd/vn-mps"), env.quad.get_property("ap/cmd/ve-mps"))
        assert sent == velocity_ned(target)
        assert env.quad.yaw_target == 0.0
