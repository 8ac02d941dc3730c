"""Generated tunnel sets: the committed benchmark is what its seeds draw, disjoint from the
training and validation sets; the generator's randomisation (baffles, ellipticity, placement)
stays inside its options."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import tunnels
from tunnels import pools


def test_benchmark_set_is_committed_and_is_what_its_seeds_draw() -> None:
    paths = tunnels.benchmark()
    assert len(paths) == pools.BENCHMARK_SIZE >= 50
    assert [p.name for p in paths[:2]] == ["bench000.toml", "bench001.toml"]
    for i in (0, 1, 37):  # regenerating from the documented seeds gives the same files
        drawn = pools.draw(pools.BENCHMARK_SEED, i, "bench", **pools.BENCHMARK_OPTIONS)
        assert tunnels.dumps(drawn) == paths[i].read_text()
    loaded = [tunnels.load(p) for p in paths]
    assert len({t.name for t in loaded}) == len(loaded)
    assert any(t.baffles for t in loaded) and any(not t.baffles for t in loaded)


def test_sets_are_disjoint_by_seed() -> None:
    bench = {tunnels.dumps(tunnels.load(p)).split("\n", 2)[2] for p in tunnels.benchmark()}
    for seed in (pools.TRAINING_SEED, pools.VALIDATION_SEED):
        for i in range(3):
            t = pools.draw(seed, i, "bench", **pools.BENCHMARK_OPTIONS)
            assert tunnels.dumps(t).split("\n", 2)[2] not in bench


def test_benchmark_count_is_checked() -> None:
    assert len(tunnels.benchmark(5)) == 5
    with pytest.raises(ValueError, match="has 64 tunnels"):
        tunnels.benchmark(65)


def test_write_set_keeps_existing_files(tmp_path: Path) -> None:
    a = pools.write_set(tmp_path, 5, 2, "t")
    a[0].write_text(a[0].read_text().replace("procedurally generated", "kept"))
    b = pools.write_set(tmp_path, 5, 3, "t")
    assert b[:2] == a and "kept" in b[0].read_text() and len(b) == 3


@pytest.mark.parametrize("seed", range(4))
def test_baffles_ellipticity_and_placement_respect_options(seed: int) -> None:
    t = tunnels.generate(np.random.default_rng(seed), width=(5.0, 6.0), n_columns=(2, 2),
                         diameter=(0.5, 1.2), ellipticity=1.5, n_baffles=(2, 2),
                         baffle_depth=(0.2, 0.3), baffle_base=(2.0, 3.0), placement=(0.5, 1.0))
    width = t.starboard[0, 1] - t.port[0, 1]
    assert len(t.columns) == 2 and len(t.baffles) == 2
    for c in t.columns:
        assert 0.5 <= c.dx <= 1.2 and 0.5 <= c.dy <= 1.2
        assert 1 / 1.5 - 0.01 <= c.dx / c.dy <= 1.5 + 0.01  # mm-rounded diameters
        assert 0.5 * t.goal_x <= c.x <= t.goal_x
    for b in t.baffles:  # a triangle standing on one wall, 20-30 % of the width deep
        on_wall = np.isclose(np.abs(b[:, 1]), 0.5 * width)
        assert b.shape == (3, 2) and on_wall.sum() == 2
        depth = 0.5 * width - abs(b[~on_wall][0, 1])
        assert 0.2 * width - 1e-9 <= depth <= 0.3 * width + 1e-9
        assert 2.0 - 1e-9 <= np.ptp(b[:, 0]) <= 3.0 + 1e-9
    assert tunnels.passable(t, 0.45)
