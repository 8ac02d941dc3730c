"""SHAP attention: exactness on the shipped agents, aggregation and the finding on hand-made
maps whose numbers follow from their construction, and the figures."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import tunnels
from bee_sitl.attention import figures
from bee_sitl.attention.agents import analyse_agents
from bee_sitl.attention.engine import (
    _layers,
    attention_map,
    background_indices,
    expected_value,
    explain,
    mean_action,
)
from bee_sitl.attention.finding import discontinuity_mask, finding, flow_edges
from bee_sitl.camera import FlowCamera, yaw_matrix
from bee_sitl.learning.checkpoint import shipped_agents
from bee_sitl.viz import plots

AGENTS = shipped_agents()


def render(poses: list[tuple], velocities: list[tuple]) -> np.ndarray:
    """Observations of the easier tunnel at (x, y, yaw deg) poses, 1.5 m up, level."""
    t = tunnels.load("basic")
    cam = FlowCamera()
    return np.stack([cam.render(t, np.array([x, y, -1.5]), yaw_matrix(math.radians(yaw)),
                                np.array(v)).obs
                     for (x, y, yaw), v in zip(poses, velocities, strict=True)])


@pytest.fixture(scope="module")
def flight() -> dict[str, np.ndarray]:
    """8 frames to explain and 6 background frames, columns and walls in view."""
    xs = [-3.0, -1.0, 0.5, 4.0, 7.0, 9.5, 11.0, 15.0]
    frames = render([(x, 0.3 * math.sin(x), 5.0 * math.cos(x)) for x in xs],
                    [(1.5, 0.3 * math.cos(x), 0.0) for x in xs])
    bg = render([(x, -0.2, 0.0) for x in (-2.0, 2.0, 6.0, 10.0, 13.0, 17.0)],
                [(s, 0.1, 0.0) for s in (0.5, 1.0, 1.5, 2.0, 1.0, 1.5)])
    return {"frames": frames, "background": bg}


@pytest.fixture(scope="module")
def values(flight: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    f, b = flight["frames"], flight["background"]
    return {"batched": explain(AGENTS[0], f, b, check_additivity=False),
            "shap": explain(AGENTS[0], f, b, engine="shap", check_additivity=False)}


def test_four_shipped_agents() -> None:
    assert len(AGENTS) == 4


@pytest.mark.parametrize("engine", ["batched", "shap"])
def test_additive_on_a_shipped_agent(flight: dict, values: dict, engine: str) -> None:
    f, b = flight["frames"], flight["background"]
    sv = values[engine]
    assert sv.shape == (len(f), 2, 3, 60, 80) and sv.dtype == np.float32
    total = sv.astype(np.float64).sum(axis=(2, 3, 4)) + expected_value(AGENTS[0], b)
    np.testing.assert_allclose(total, mean_action(AGENTS[0], f), rtol=0, atol=1e-4)
    assert np.abs(sv).sum() > 0.05  # the frames differ from the background: something to explain


def test_batched_engine_reproduces_shap_deepexplainer(values: dict) -> None:
    assert np.abs(values["batched"] - values["shap"]).max() < 1e-6
    assert np.abs(values["shap"]).max() > 1e-3


def test_batched_engine_reproduces_shap_with_the_320x240_input_pool() -> None:
    """The other layer sequence the paper's network takes: MaxPool 4 first, so the generic
    path (a max-pool rule at the input, no conv regrouping) is checked as well."""
    import gymnasium as gym
    import torch
    from stable_baselines3.common.policies import ActorCriticPolicy

    from bee_sitl.learning.policy import MeanAction, policy_kwargs

    torch.manual_seed(0)
    space = gym.spaces.Box(0.0, np.inf, (3, 240, 320), np.float32)
    policy = ActorCriticPolicy(space, gym.spaces.Box(-1.0, 1.0, (2,), np.float32),
                               lambda _: 3e-4, **policy_kwargs())
    net = MeanAction(policy)
    assert isinstance(_layers(net)[0], torch.nn.MaxPool2d)
    t = tunnels.load("basic")
    cam = FlowCamera(width=320, height=240)
    obs = np.stack([cam.render(t, np.array([x, 0.2, -1.5]), yaw_matrix(0.0),
                               np.array([1.0 + 0.1 * x, 0.2, 0.0])).obs
                    for x in (-3.0, 0.0, 4.0, 9.0, 11.0)])
    a = explain(net, obs[:2], obs[2:])
    b = explain(net, obs[:2], obs[2:], engine="shap")
    assert np.abs(a - b).max() < 1e-6 and np.abs(b).max() > 1e-4


def test_each_agent_explained_separately_and_deterministically(flight: dict,
                                                               values: dict) -> None:
    f, b = flight["frames"], flight["background"]
    again = explain(AGENTS[0], f, b)
    np.testing.assert_array_equal(again, values["batched"])
    m0 = attention_map(values["batched"], 0)
    m1 = attention_map(explain(AGENTS[1], f, b), 0)
    assert np.abs(m1 - m0).sum() / m0.sum() > 0.1  # a different network looks elsewhere


def test_explain_reports_progress_and_rejects_mismatched_frames(flight: dict) -> None:
    f, b = flight["frames"], flight["background"]
    seen: list[tuple[int, int]] = []
    explain(AGENTS[0], f[:3], b, batch=2, progress=lambda d, t: seen.append((d, t)))
    assert seen == [(2, 3), (3, 3)]
    with pytest.raises(ValueError, match="same frame shape"):
        explain(AGENTS[0], f, b[:, :, :30])
    with pytest.raises(ValueError, match="engine"):
        explain(AGENTS[0], f, b, engine="kernel")


def test_attention_map_sums_outputs_and_channels_and_smoothing_keeps_the_total() -> None:
    sv = np.zeros((2, 2, 3, 20, 30), np.float32)
    sv[0, 0, 0, 10, 15] = 1.0
    sv[0, 1, 2, 10, 15] = -2.0  # |.| : signs of outputs and channels do not cancel
    sv[1] = 0.5
    raw = attention_map(sv, 0)
    assert raw.shape == (2, 20, 30)
    assert raw[0, 10, 15] == 3.0 and raw[0].sum() == 3.0
    np.testing.assert_allclose(raw[1], 0.5 * 2 * 3)
    smooth = attention_map(sv, 2.0)
    np.testing.assert_allclose(smooth.sum(axis=(1, 2)), raw.sum(axis=(1, 2)), rtol=1e-5)
    assert smooth[0].max() < 0.1 * raw[0].max()  # a point spreads over ≈ 2πσ² pixels
    np.testing.assert_allclose(smooth[1], 3.0, rtol=1e-5)  # uniform stays uniform


def test_background_indices() -> None:
    idx = background_indices(600, 0.1, seed=3)
    assert len(idx) == 60 and len(set(idx)) == 60 and np.all(np.diff(idx) > 0)
    np.testing.assert_array_equal(idx, background_indices(600, 0.1, seed=3))
    assert len(background_indices(600, 25)) == 25
    np.testing.assert_array_equal(background_indices(10, [1, 4]), [1, 4])
    with pytest.raises(ValueError):
        background_indices(10, 11)


@pytest.mark.slow
def test_analyse_agents_in_parallel_equals_serial(flight: dict) -> None:
    f = np.concatenate([flight["frames"], flight["background"]])
    kw = {"background": 4, "sigma": 1.0, "seed": 1, "progress": False}
    serial = analyse_agents(AGENTS[:2], f, jobs=1, **kw)
    par = analyse_agents(AGENTS[:2], f, jobs=2, **kw)
    assert serial["maps"].shape == (2, len(f), 60, 80)
    np.testing.assert_allclose(par["maps"], serial["maps"], rtol=0, atol=1e-7)
    np.testing.assert_allclose(serial["mean"], serial["maps"].mean(axis=0))
    assert len(serial["background"]) == 4
    assert serial["additivity_error"].max() < 1e-4
    np.testing.assert_allclose(serial["channel_share"].sum(axis=1), 1.0)


# ---- the finding on hand-made frames -----------------------------------------------------
H, W = 6, 8


def step_frames(n: int = 2, left: float = 1.0, right: float = 3.0) -> np.ndarray:
    """Magnitude `left` in columns 0-3 and `right` in 4-7: one vertical edge, columns 3 and 4."""
    f = np.zeros((n, 3, H, W), np.float32)
    f[:, 0, :, : W // 2] = left
    f[:, 0, :, W // 2:] = right
    f[:, 1] = 1.0
    return f


def test_flow_edge_rule() -> None:
    edge = flow_edges(step_frames())
    assert edge[:, :, [3, 4]].all() and edge.sum() == 2 * H * 2
    assert not flow_edges(step_frames(right=1.4)).any()  # 1.4× is no edge
    assert flow_edges(step_frames(left=0.0, right=0.1))[:, :, [3, 4]].all()  # sky
    assert not flow_edges(step_frames(left=0.0, right=0.0)).any()
    mask = discontinuity_mask(step_frames(), k=1)
    assert mask[:, :, 2:6].all() and mask.sum() == 2 * H * 4


def test_finding_ratios_and_correlations_follow_from_the_maps() -> None:
    f = step_frames()
    on = discontinuity_mask(f, k=0).astype(np.float32)
    maps = np.stack([on, 2 * on + (1 - on), np.ones_like(on), f[:, 0]])
    res = finding(maps, maps.mean(axis=0), f, k=0)
    assert res["discontinuity_pixel_share"] == 2 / W
    assert math.isinf(res["agent0"]["edge_ratio"]) and res["agent0"]["edge_mass_share"] == 1.0
    assert res["agent1"]["edge_ratio"] == pytest.approx(2.0)
    assert res["agent2"]["edge_ratio"] == pytest.approx(1.0)
    assert res["agent2"]["edge_mass_share"] == pytest.approx(2 / W)
    assert res["agent2"]["left_share"] == pytest.approx(0.5)
    assert res["agent3"]["magnitude_corr"] == pytest.approx(1.0)
    assert res["agent3"]["left_share"] == pytest.approx(1 / 4)  # 1 vs 3 per pixel
    assert math.isnan(res["agent2"]["magnitude_corr"])  # uniform attention: undefined
    json.dumps(res)  # plain floats


def test_left_right_asymmetry_correlation() -> None:
    f = np.stack([step_frames(1, 1.0, r)[0] for r in (2.0, 3.0, 4.0, 0.5)])
    mag = f[:, 0]
    res = finding(np.stack([mag, mag[:, :, ::-1]]), mag, f)
    assert res["agent0"]["lr_asymmetry_corr"] == pytest.approx(1.0)  # follows the flow
    assert res["agent1"]["lr_asymmetry_corr"] == pytest.approx(-1.0)  # looks away from it


# ---- figures -------------------------------------------------------------------------------
def test_figures_write_png_and_gif(tmp_path, flight: dict) -> None:
    from PIL import Image

    f = flight["frames"][:4]
    maps = np.random.default_rng(0).random((4, 4, 60, 80)).astype(np.float32)
    mean = maps.mean(axis=0)
    t = tunnels.load("basic")
    poses = np.array([[x, 0.0, -1.5, 0.0] for x in (-3.0, -1.0, 0.5, 4.0)])
    a = plots.save(figures.paper_figure(t, poses[2], f[2], mean[2], 120.0,
                                        trajectory=poses[:3]), tmp_path / "frame.png")
    b = plots.save(figures.agents_figure(maps[:, 2], f[2]), tmp_path / "agents.png")
    gif = figures.animation(tmp_path / "flight.gif", t, poses, f, mean, every=1, dpi=40)
    for p in (a, b):
        assert Image.open(p).format == "PNG"
    with Image.open(gif) as im:
        assert im.format == "GIF" and im.n_frames == 4
