"""The paper's tunnels load with PAPER.md's numbers; every bad input fails with a clear line."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

import tunnels
from tunnels import TunnelError

# name: (index, port y, starboard y, number of columns, number of baffles), from PAPER.md
PAPER = {
    "squished": (0, -8.35, -3.15, 0, 0),
    "basic": (1, -2.1, 2.1, 2, 0),
    "three": (2, 2.9, 8.8, 3, 0),
    "narrow": (3, 9.75, 11.85, 2, 0),
    "four": (4, 12.55, 16.5, 3, 0),
    "wide": (5, 17.69, 26.8, 3, 0),
    "baffles": (6, 28.0, 35.3, 0, 3),
    "empty": (7, 36.52, 41.39, 0, 0),
}


@pytest.mark.parametrize("name", list(PAPER))
def test_paper_tunnel_loads_with_paper_numbers(name: str) -> None:
    index, port, stbd, ncol, nbaf = PAPER[name]
    t = tunnels.load(name)
    assert t.name == name and t.index == index
    assert t.port[0, 1] == port and t.starboard[0, 1] == stbd
    assert len(t.columns) == ncol and len(t.baffles) == nbaf
    assert t.x_range == (-5.0, 25.0) and t.goal_x == 20.0 and t.bounds_x == (-7.0, 27.0)
    assert t.flight_height < t.wall_height
    assert tunnels.load(str(index)).name == name  # by paper index
    assert tunnels.load(tunnels.TUNNEL_DIR / f"{name}.toml").name == name  # by path


def test_squished_pinches_at_the_paper_points() -> None:
    t = tunnels.load("squished")
    for x in (6.55, 18.05):
        p, s = t.wall_y(x)
        assert (p, s) == (-6.9, -4.6)


def test_paper_spawn_regions() -> None:
    t = tunnels.load("three")
    assert t.spawn["train"].x == (-5.0, -1.0) and t.spawn["train"].y == (4.2, 7.0)
    assert t.spawn["test"].x == (-4.0, -3.0) and t.spawn["test"].y == (5.5, 6.5)
    p = t.sample_spawn(np.random.default_rng(0), "test")
    assert -4 <= p[0] <= -3 and 5.5 <= p[1] <= 6.5 and p[2] == -t.flight_height


def test_elliptic_column_diameters() -> None:
    c = tunnels.load("four").columns[0]
    assert (c.x, c.y, c.dx, c.dy) == (5.6, 12.85, 1.0, 1.5)


BASIC = (tunnels.TUNNEL_DIR / "basic.toml").read_text()


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("old", "new", "field", "problem"),
    [
        ("wall_height = 3.0", "", "geometry.wall_height", "missing field"),
        ("port = [[-5, -2.1], [25, -2.1]]", "port = [[-5, 2.5], [25, 2.5]]", "walls",
         "negative width"),
        ("x = 1.6\ny = -1.05", "x = 1.6\ny = -3.0", "columns[0]", "outside the walls"),
        ("x = 12.5\ny = 0.65", "x = 1.9\ny = -0.6", "columns[1]", "overlaps columns[0]"),
        ("x = [-4.0, -3.0]\ny = [-0.5, 0.5]", "x = [1.0, 2.0]\ny = [-1.0, 0.5]", "spawn.test",
         "inside columns[0]"),
        ("flight_height = 1.5", "flight_height = 1.5\nflight_hieght = 2", "geometry.flight_hieght",
         "unknown key"),
        ("dx = 1   # diameter along x\ndy = 1", "dx = -1\ndy = 1", "columns[0].dx",
         "must be positive"),
        ('name = "basic"', 'name = "basic"\ncolour = "red"', "colour", "unknown key"),
    ],
)
def test_bad_tunnel_file_fails_with_file_field_and_problem(
    tmp_path: Path, old: str, new: str, field: str, problem: str
) -> None:
    assert old in BASIC, old
    path = _write(tmp_path, BASIC.replace(old, new, 1))
    with pytest.raises(TunnelError) as err:
        tunnels.load(path)
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}: {field}: "), msg
    assert problem in msg


def test_not_toml_and_unknown_name(tmp_path: Path) -> None:
    with pytest.raises(TunnelError, match=r"bad\.toml: not valid TOML"):
        tunnels.load(_write(tmp_path, "name = = 3"))
    with pytest.raises(TunnelError, match="unknown tunnel; choose one of squished, basic"):
        tunnels.load("no-such-tunnel")
    with pytest.raises(TunnelError, match="no such tunnel file"):
        tunnels.load(tmp_path / "missing.toml")


def test_spawn_region_reaching_past_the_wall(tmp_path: Path) -> None:
    path = _write(tmp_path, BASIC.replace("y = [-1, 1]", "y = [-1, 2.5]", 1))
    with pytest.raises(TunnelError, match=re.escape("spawn.train: region")):
        tunnels.load(path)
