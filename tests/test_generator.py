"""Procedural tunnels: seeded, valid, passable, and saved/loaded like the paper's."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import corridor

import tunnels


def test_same_seed_same_tunnel() -> None:
    a = tunnels.generate(np.random.default_rng(7))
    b = tunnels.generate(np.random.default_rng(7))
    c = tunnels.generate(np.random.default_rng(8))
    assert a.columns == b.columns and a.columns != c.columns


@pytest.mark.parametrize("seed", range(6))
def test_generated_tunnels_are_passable_and_respect_options(seed: int) -> None:
    t = tunnels.generate(np.random.default_rng(seed), width=(3.0, 4.0), n_columns=(3, 3),
                         diameter=(0.5, 1.0), clearance=0.4)
    width = t.starboard[0, 1] - t.port[0, 1]
    assert 3.0 <= width <= 4.0 and len(t.columns) == 3
    assert all(0.5 <= c.dx <= 1.0 and 0.5 <= c.dy <= 1.0 for c in t.columns)
    assert tunnels.passable(t, 0.4)


def test_blocked_tunnel_is_not_passable() -> None:
    # A 3 m wide column in a 4 m corridor leaves two 0.5 m gaps: too narrow for 0.3 m radius.
    t = corridor(port_y=-2.0, starboard_y=2.0,
                 columns=[{"x": 10.0, "y": 0.0, "dx": 1.0, "dy": 3.0}])
    assert tunnels.passable(t, 0.2)
    assert not tunnels.passable(t, 0.3)


def test_impossible_request_fails_clearly() -> None:
    with pytest.raises(tunnels.TunnelError, match="no passable tunnel"):
        tunnels.generate(np.random.default_rng(0), width=1.0, n_columns=(6, 6),
                         diameter=(0.9, 1.0), clearance=0.45, max_tries=5)


def test_dump_and_load_round_trip(tmp_path: Path) -> None:
    t = tunnels.generate(np.random.default_rng(3))
    path = tunnels.save(t, tmp_path / "gen.toml")
    back = tunnels.load(path)
    assert back.columns == t.columns  # exact: floats are written in round-trip form
    np.testing.assert_array_equal(back.port, t.port)
    assert back.spawn == t.spawn
    paper = tunnels.load("baffles")
    again = tunnels.load(tunnels.save(paper, tmp_path / "baffles.toml"))
    np.testing.assert_allclose(again.primitives.segments, paper.primitives.segments)
