"""The flow laws (bee_sitl/laws): their response to hand-made flow fields, derived from the
formulas in their docstrings with the parameters of their data files, and closed-loop flights."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from bee_sitl.cli import main
from bee_sitl.laws import is_law_spec, law_meta, load_law, parse_law
from bee_sitl.laws.flow import View
from bee_sitl.learning.actors import load_actor
from bee_sitl.learning.checkpoint import read_meta
from bee_sitl.task import PAPER_TASK

STEP = PAPER_TASK.a_max * PAPER_TASK.dt  # 0.15 m/s of target change per unit of action
V_MAX = PAPER_TASK.v_max


def field(law, left: float, right: float, rest: float = 0.0) -> torch.Tensor:
    """An observation whose flow magnitude is `left`/`right` in the law's lateral regions."""
    obs = torch.zeros(1, 3, 60, 80)
    obs[0, 0] = rest
    obs[0, 0][law.left.bool()] = left
    obs[0, 0][law.right.bool()] = right
    obs[0, 1] = 1.0  # direction: irrelevant to these laws, but a real unit vector
    return obs


@pytest.mark.parametrize("spec", ["bee-law:centring", "bee-law:avoidance"])
def test_more_flow_on_the_left_steers_right_by_the_law(spec: str) -> None:
    law = load_law(spec)
    p = law.params
    # flying straight ahead, the regions are mirror images, so sin θ weighs both alike and
    # c = (1.02 − 0.98) / (1.02 + 0.98) = 0.02: v_y* = k_centre · v_max · 0.02
    obs = field(law, 1.02, 0.98)
    target = torch.tensor([[1.0, 0.0]])
    a = law(obs, target)[0]
    if spec.endswith("centring"):
        want = min(p.k_centre * V_MAX * 0.02 / STEP, 1.0)
        assert float(a[1]) == pytest.approx(want, rel=1e-3)
    assert float(a[1]) > 0  # right, away from the nearer (left) wall
    assert float(law(field(law, 0.98, 1.02), target)[0, 1]) == pytest.approx(-float(a[1]),
                                                                            abs=1e-5)


def test_a_sideways_drift_does_not_steer_further_into_it() -> None:
    """Drifting right past two equally far walls, the flow on the left is larger (its rays are
    more perpendicular to the travel); nearness (|flow| / sin θ) sees them equal."""
    law = load_law("bee-law:centring")
    view = View.of(law.camera)
    vel = torch.tensor([0.5, 0.0, 1.5])  # camera frame: 0.5 m/s right, 1.5 forward
    vel = vel / vel.norm()
    cos = torch.einsum("c,chw->hw", vel, view.rays)
    obs = torch.zeros(1, 3, 60, 80)
    obs[0, 0] = (1.0 - cos ** 2).sqrt()  # the flow of walls at one distance: ∝ sin θ
    obs[0, 1] = 1.0
    a = law(obs, torch.tensor([[1.5, 0.5]]))[0]  # target = the drift's velocity
    assert float(a[1]) == pytest.approx((0.0 - 0.5) / STEP if 0.5 / STEP < 1 else -1.0,
                                        abs=1e-3)  # v_y* = 0: it brakes the drift


def test_uniform_flow_above_the_set_point_slows_down() -> None:
    law = load_law("bee-law:centring")
    p = law.params
    obs = field(law, 2.0 * p.set_flow, 2.0 * p.set_flow, rest=2.0 * p.set_flow)
    # v_x* = 1.5 + k_speed·v_max·(F* − 2F*)/F* = 1.5 − k_speed·v_max, at least v_min
    vx = max(1.5 - p.k_speed * V_MAX, p.v_min)
    want = float(np.clip((vx - 1.5) / STEP, -1, 1))
    a = law(obs, torch.tensor([[1.5, 0.0]]))[0]
    assert float(a[0]) == pytest.approx(want, abs=1e-5) and want < 0
    assert float(a[1]) == pytest.approx(0.0, abs=1e-6)  # balanced: no steering
    # the avoidance law slows at least as much (its looming term only subtracts)
    av = load_law("bee-law:avoidance")
    assert float(av(obs, torch.tensor([[1.5, 0.0]]))[0, 0]) <= float(a[0]) + 1e-6


def test_an_edge_ahead_turns_away_from_it() -> None:
    law = load_law("bee-law:avoidance")
    view = View.of(law.camera)
    az = torch.rad2deg(view.azimuth)
    obs = torch.zeros(1, 3, 60, 80)
    obs[0, 0] = 0.5
    obs[0, 1] = 1.0
    col = (az > -12) & (az < -3)  # a near column's flow, ahead on the left
    obs[0, 0][:, col] = 2.0
    target = torch.tensor([[1.0, 0.0]])
    assert float(law(obs, target)[0, 1]) > 0  # away from it: to starboard
    assert float(law(obs.flip(-1), target)[0, 1]) < 0  # mirrored: to port
    assert law.params.az_front > 12  # the column is in its frontal regions
    # the centring law, which has no frontal term, does not see it (lateral regions equal)
    centring = load_law("bee-law:centring")
    if centring.params.az_lo >= 12:
        assert float(centring(obs, target)[0, 1]) == pytest.approx(0.0, abs=1e-6)


def test_law_specs_and_their_errors(tmp_path: Path) -> None:
    assert is_law_spec("bee-law") and is_law_spec("bee-law:centring")
    assert is_law_spec(tmp_path / "x.toml") and not is_law_spec("agent0.zip")
    name, params = parse_law("bee-law:centring,k_centre=2.5")
    assert name == "centring" and params["k_centre"] == 2.5
    assert parse_law("bee-law")[0] == "avoidance"
    with pytest.raises(ValueError, match="no law 'nope'"):
        parse_law("bee-law:nope")
    with pytest.raises(ValueError, match="'k_centre' is not NAME=NUMBER"):
        parse_law("bee-law:centring,k_centre")
    with pytest.raises(ValueError, match="unknown k_edge"):
        parse_law("bee-law:centring,k_edge=1")
    f = tmp_path / "mine.toml"
    f.write_text('law = "centring"\n[params]\nk_centre = 1.0\n')
    with pytest.raises(ValueError, match="missing"):
        parse_law(f)
    meta = read_meta("bee-law:centring")  # every command reads a law like a checkpoint
    assert meta["env"]["camera"]["width"] == 80 and meta["env"]["frame_stack"] == 1
    assert meta == law_meta("bee-law:centring")
    assert main(["eval", "--policy", "bee-law:nope"]) == 2


@pytest.mark.parametrize("spec", ["bee-law:centring", "bee-law:avoidance"])
def test_each_law_flies_tunnel_1(spec: str) -> None:
    from bee_sitl.learning.checkpoint import env_kwargs
    from bee_sitl.learning.evaluate import run_episodes

    actor = load_actor(spec)
    eps = run_episodes(actor, ["basic"], 2, env_kwargs=env_kwargs(actor.meta))
    assert [e.outcome for e in eps] == ["success", "success"]


def test_eval_takes_a_law(tmp_path: Path) -> None:
    assert main(["eval", "--policy", "bee-law:centring", "--tunnel", "basic", "--episodes", "1",
                 "--jobs", "1", "--out", str(tmp_path)]) == 0
    res = json.loads((tmp_path / "eval.json").read_text())
    assert res["policy"] == "bee-law:centring" and res["summary"]["basic"]["episodes"] == 1


def test_law_weights_are_the_gradient_of_its_drive() -> None:
    from bee_sitl.attention.laws import law_job, weights

    law = load_law("bee-law:centring")
    p = law.params
    obs = field(law, 1.0, 1.0, rest=0.3).numpy()
    w, _ = weights(law, obs)  # (1, 2, C, H, W)
    # lateral drive k·v_max·(N_L − N_R)/(N_L + N_R), N the region's mean of m / sin θ (θ from
    # straight ahead, at rest): with N_L = N_R = N, a left pixel's derivative is
    # k·v_max / (2N) · 1 / (n_left · sin θ); a right one's, minus that
    left = law.left.bool().numpy()
    sin = np.sqrt(1.0 - law.rays[2].numpy() ** 2)
    n_near = float(np.mean(1.0 / sin[left]))
    want = p.k_centre * V_MAX / (2 * n_near) / (left.sum() * sin[left])
    np.testing.assert_allclose(w[0, 1, 0][left], want, rtol=1e-4)
    assert np.all(w[0, 1, 0][~(left | law.right.bool().numpy())] == 0)  # elsewhere: nothing
    job = law_job("bee-law:centring", obs, sigma=0.0)
    assert job["map"].shape == (1, 60, 80) and job["additivity_error"] == 0.0
