"""`bee-sitl sweep`: the points a file gives, its one-line errors, a small sweep trained,
summarised and resumed (the second half on Ray where it is installed)."""

from __future__ import annotations

import csv
import json
import os
import textwrap
from pathlib import Path

import pytest

from bee_sitl.cli import main
from bee_sitl.learning.sweep import load_sweep, point_name

pytestmark = pytest.mark.timeout(300)
ROOT = Path(__file__).resolve().parents[1]


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "s.toml"
    p.write_text(textwrap.dedent(text))
    return p


def test_the_example_is_two_seeds_by_two_tunnel_sets() -> None:
    points = load_sweep(ROOT / "sweeps" / "example.toml")
    assert [p.name for p in points] == ["seed=0_tunnels=basic-three", "seed=0_tunnels=1-6",
                                       "seed=1_tunnels=basic-three", "seed=1_tunnels=1-6"]
    assert [(p.config.seed, p.config.tunnels) for p in points] == [
        (0, "basic,three"), (0, "1-6"), (1, "basic,three"), (1, "1-6")]
    assert {(p.config.agents, p.config.epochs, p.config.recipe) for p in points} == {
        (2, 3, "paper")}


def test_a_grid_is_a_product_and_runs_are_added(tmp_path) -> None:
    points = load_sweep(write(tmp_path, """
        [base]
        epochs = 2
        [grid]
        seed = [0, 1, 2]
        frame_stack = [1, 2]
        [[runs]]
        name = "big-camera"
        camera = { width = 160, height = 120 }
        [[runs]]
        recipe = "robust"
        ppo = { n_epochs = 2 }
    """))
    assert len(points) == 3 * 2 + 2
    assert points[1].name == "seed=0_frame_stack=2" and points[1].config.frame_stack == 2
    big = points[6]
    assert big.name == "big-camera" and big.config.camera.width == 160
    assert big.config.epochs == 2 and big.config.seed == 0  # base, then the default
    assert points[7].name == "recipe=robust_ppo=n_epochs2"
    assert points[7].config.plan().ppo["n_epochs"] == 2


@pytest.mark.parametrize("body, message", [
    ("[grid]\nseeds = [1]\n", "[grid] seeds: not an option of `bee-sitl train`"),
    ("[grid]\nseed = 1\n", "[grid] seed: expected a non-empty list of values"),
    ("[grid]\nseed = []\n", "[grid] seed: expected a non-empty list of values"),
    ("[base]\nepochs = 'ten'\n[grid]\nseed = [1]\n", "[base] epochs = 'ten': expected"),
    ("[base]\nagents = 0\n[grid]\nseed = [1]\n", "[base] agents = 0: must be >= 1"),
    ("[grid]\nrecipe = ['fast']\n", "[grid] recipe = 'fast': choose one of paper"),
    ("[grid]\nout = ['x']\n", "[grid] out: not an option"),
    ("[[runs]]\ntunnels = 'nowhere'\n", "point tunnels=nowhere: nowhere: unknown tunnel"),
    ("[[runs]]\ncamera = { widht = 8 }\n", "camera widht: not a camera field"),
    ("[[runs]]\nname = 'a/b'\nseed = 1\n", "name 'a/b': letters, digits"),
    ("[[runs]]\nseed = 1\n[[runs]]\nseed = 1\n", "two points are both 'seed=1'"),
    ("[base]\nseed = 1\n", "nothing to sweep"),
    ("[grid\n", "not valid TOML"),
    ("[sweep]\nseed = [1]\n", "sweep: not a table of a sweep"),
])
def test_a_bad_sweep_is_one_line_naming_the_file_and_key(tmp_path, capsys, body,
                                                          message) -> None:
    path = write(tmp_path, body)
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"bee-sitl sweep: error: {path}: ") and "\n" not in err
    assert message in err
    assert not (tmp_path / "out").exists()


def test_point_names_are_safe_folder_names() -> None:
    assert point_name({"airframe": "../x/y.parm", "tunnels": "basic, three"}) == \
        "airframe=..-x-y.parm_tunnels=basic-three"  # no /: one folder


def test_the_figure_pools_seeds_and_draws_the_other_option() -> None:
    from bee_sitl.learning.sweep_report import success_by

    rows = [{"point": f"p{s}{t}", "seed": str(s), "tunnels": t, "recipe": "paper", "agents": 2,
             "success_agent0": v, "success_agent1": v + 0.25 * s, "success_mean": 0.0,
             "epochs": 3, "wall_s": 1.0}
            for s in (0, 1) for t, v in (("basic,three", 0.5), ("1-6", 0.25))]
    rows[0]["success_agent1"] = float("nan")  # an agent without best.zip yet: left out
    x_key, xs, groups = success_by(rows)
    assert x_key == "tunnels" and xs == ["basic,three", "1-6"]
    by = groups["recipe=paper"]
    assert sorted(by["basic,three"]) == [0.5, 0.5, 0.75] and sorted(by["1-6"]) == [0.25, 0.25,
                                                                                  0.25, 0.5]
    assert success_by([{k: v for k, v in r.items() if k not in ("tunnels", "recipe")}
                       for r in rows])[0] == "seed"  # only seeds swept: then they are the axis


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow
@pytest.mark.ray  # its second half on Ray, where installed
def test_a_sweep_trains_summarises_and_resumes(tmp_path, capsys) -> None:
    spec = """
        [base]
        agents = 2
        epochs = {epochs}
        steps_per_epoch = 64
        eval_episodes = 1
        tunnels = "basic"
        ppo = {{ batch_size = 32, n_epochs = 1 }}
        [grid]
        seed = [0, 1]
    """
    out = tmp_path / "sweep"
    path = write(tmp_path, spec.format(epochs=1))
    assert main(["sweep", str(path), "--out", str(out)]) == 0
    rows = _rows(out / "summary.csv")
    assert [(r["point"], r["seed"], r["epochs"]) for r in rows] == [("seed=0", "0", "1"),
                                                                  ("seed=1", "1", "1")]
    for r in rows:
        best = [json.loads((out / r["point"] / f"agent{a}" / "best.json").read_text())
                for a in range(2)]
        rates = [b["validation"]["summary"]["success_rate"] for b in best]
        assert [float(r["success_agent0"]), float(r["success_agent1"])] == rates
        assert float(r["success_mean"]) == pytest.approx(sum(rates) / 2)
        assert [b["seed"] for b in best] == [1000 * int(r["seed"]), 1000 * int(r["seed"]) + 1]
    assert (out / "summary.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    printed = capsys.readouterr().out
    assert "seed=1" in printed and f"wrote {out / 'summary.csv'}" in printed

    # two epochs now: each agent goes on from its last.zip (on Ray where it is installed)
    path = write(tmp_path, spec.format(epochs=2))
    ray = []
    try:
        import ray as _  # noqa: F401

        ray = ["--ray", "local"]
    except ImportError:
        if os.environ.get("CI", "").lower() not in ("", "0", "false"):
            raise
    assert main(["sweep", str(path), "--out", str(out), *ray]) == 0
    for r in _rows(out / "summary.csv"):
        assert r["epochs"] == "2"
        eval_rows = _rows(out / r["point"] / "agent1" / "eval.csv")
        assert [(int(e["epoch"]), int(e["timesteps"])) for e in eval_rows] == [(1, 64), (2, 128)]

    # finished: run again, nothing is trained (no checkpoint is written again)
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("*/agent*/last.zip")}
    assert len(stamps) == 4
    assert main(["sweep", str(path), "--out", str(out)]) == 0
    assert {p: p.stat().st_mtime_ns for p in out.glob("*/agent*/last.zip")} == stamps


def test_a_point_whose_folder_holds_another_run_is_refused(tmp_path, capsys) -> None:
    path = write(tmp_path, "[grid]\nseed = [0]\n")
    (tmp_path / "out" / "seed=0").mkdir(parents=True)
    (tmp_path / "out" / "seed=0" / "config.json").write_text('{"agents": 9}')
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "holds a run with other options" in capsys.readouterr().err
