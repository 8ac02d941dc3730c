"""FlowNoise: the fitted estimator error on a geometric observation, checked by hand."""

from __future__ import annotations

import numpy as np
import pytest

from bee_sitl.camera.noise import FlowNoise


def uniform_frame(m: float, H: int = 60, W: int = 80, angle: float = 0.3) -> np.ndarray:
    """Every pixel the same flow: magnitude m (rad/s), direction ``angle``."""
    frame = np.empty((3, H, W), np.float32)
    frame[0], frame[1], frame[2] = m, np.cos(angle), np.sin(angle)
    return frame


def test_scale_zero_is_an_unchanged_copy() -> None:
    frame = uniform_frame(1.0)
    out = FlowNoise.load().apply(frame, np.random.default_rng(0), 0.0)
    assert out is not frame and out.dtype == np.float32
    np.testing.assert_array_equal(out, frame)


def test_the_frame_is_not_modified_and_a_seed_repeats() -> None:
    frame = uniform_frame(1.0)
    before = frame.copy()
    noise = FlowNoise.load()
    a = noise.apply(frame, np.random.default_rng(7), 1.0)
    b = noise.apply(frame, np.random.default_rng(7), 1.0)
    np.testing.assert_array_equal(frame, before)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, frame)


def test_the_default_load_is_cached() -> None:
    assert FlowNoise.load() is FlowNoise.load()


@pytest.mark.parametrize("m, b", [(1.2, 4), (2.4, 5), (5.0, 6)])
def test_gain_spread_and_zeroed_share_are_the_tables(m: float, b: int) -> None:
    """A uniform frame of magnitude m in bin b: per cell, the mean along-flow component is
    gain·m, the across-flow one 0, the zeroed share p_zero; the spreads' ratio to the toml's
    σ is the tail's (a fixed shape): checked as the along/across MAD ratio."""
    noise = FlowNoise.load()
    H, W, angle = 120, 160, 0.3
    frame = uniform_frame(m, H, W, angle)
    ghat = np.array([np.cos(angle), np.sin(angle)])
    cells = np.arange(H)[:, None] * 3 // H * 4 + np.arange(W)[None, :] * 4 // W
    rng = np.random.default_rng(1)
    outs = [noise.apply(frame, rng, 1.0) for _ in range(8)]
    q = np.asarray(noise.params["tail"]["quantiles"])
    z_std = float(np.sqrt(np.mean(q[1:] ** 2)))  # crude: the tail's rms (upper bound of sd)
    for c in range(12):
        sel = cells == c
        flow = np.concatenate([o[0][sel] * o[1:, sel] for o in outs], axis=1)  # (2, n)
        n = flow.shape[1]
        zero = (flow == 0).all(axis=0)
        p = noise.params["p_zero"][b][c]
        assert abs(zero.mean() - p) < 4 * np.sqrt(p * (1 - p) / n) + 1e-9
        kept = flow[:, ~zero]
        along = ghat @ kept
        across = ghat[0] * kept[1] - ghat[1] * kept[0]
        g, sa, sc = (noise.params[k][b][c] for k in ("gain", "sigma_along", "sigma_across"))
        k = kept.shape[1]
        assert abs(np.median(along) - g * m) < 4 * 1.253 * sa * z_std / np.sqrt(k) + 1e-6
        assert abs(np.median(across)) < 4 * 1.253 * sc * z_std / np.sqrt(k) + 1e-6
        # MAD of the standardised tail is its median |z| (the 0.5 quantile): σ · q(0.5)
        q50 = float(np.interp(0.5, noise.params["tail"]["probs"], q))
        mad = np.median(np.abs(along - np.median(along)))
        assert mad == pytest.approx(sa * q50, rel=0.1)
        assert np.median(np.abs(across)) == pytest.approx(sc * q50, rel=0.1)


def test_zero_flow_stays_zero_away_from_flow_and_directions_are_unit() -> None:
    noise = FlowNoise.load()
    frame = uniform_frame(0.9)
    frame[:, :20] = 0.0  # a sky band over the top third
    out = noise.apply(frame, np.random.default_rng(3), 1.0)
    assert (out[:, :19] == 0).all()  # beyond the sky's one-pixel border with the wall
    on = out[0] > 0
    np.testing.assert_allclose(np.hypot(out[1], out[2])[on], 1.0, atol=1e-5)
    assert (out[1:, ~on] == 0).all()
    border = out[0, 19] > 0
    assert border.mean() == pytest.approx(noise.params["sky"]["p_border"], abs=0.15)


def test_another_size_and_more_error_with_scale() -> None:
    noise = FlowNoise.load()
    frame = uniform_frame(1.0, 24, 32)
    spread = []
    for s in (0.5, 1.0, 2.0):
        out = noise.apply(frame, np.random.default_rng(5), s)
        assert out.shape == frame.shape
        v = out[0] * out[1:]
        spread.append(np.median(np.hypot(*(v - frame[0] * frame[1:]))))
    assert spread[0] < spread[1] < spread[2]
