"""The paper's network, a tiny training run that resumes, eval and plot on its checkpoints."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from bee_sitl.cli import main
from bee_sitl.env import BeeTunnelEnv
from bee_sitl.learning.checkpoint import read_meta
from bee_sitl.learning.policy import MeanAction, PaperCNN
from bee_sitl.learning.train import PAPER_PPO, TrainConfig, train_agent


def test_paper_cnn_shapes() -> None:
    small = PaperCNN(BeeTunnelEnv().observation_space)
    # 60x80 -> conv 5x5/3: 19x26 -> pool 2: 9x13, 16 channels
    assert small.features_dim == 16 * 9 * 13
    assert not any(isinstance(m, nn.MaxPool2d) and m.kernel_size == 4 for m in small.modules())
    big = PaperCNN(BeeTunnelEnv(camera={"width": 320, "height": 240}).observation_space)
    assert isinstance(big.net[0], nn.MaxPool2d) and big.net[0].kernel_size == 4
    assert big.features_dim == small.features_dim  # the paper's 4x4 pool brings 240x320 to 60x80


def test_network_is_shap_friendly_and_matches_the_paper(tmp_path: Path) -> None:
    from stable_baselines3 import PPO

    from bee_sitl.learning.policy import policy_kwargs

    model = PPO("MlpPolicy", BeeTunnelEnv(), policy_kwargs=policy_kwargs(), n_steps=64,
                device="cpu")
    net = MeanAction(model.policy)
    mods = [m for m in net.modules() if not list(m.children())]
    kinds = [type(m).__name__ for m in mods]
    assert kinds == ["Conv2d", "ReLU", "MaxPool2d", "Flatten", "Linear", "Tanh", "Linear"]
    assert len({id(m) for m in mods}) == len(mods)  # no module used twice
    assert not any(getattr(m, "inplace", False) for m in mods)
    assert model.policy.mlp_extractor.value_net[0].out_features == 64
    assert model.policy.value_net.out_features == 1
    obs = torch.zeros(2, 3, 60, 80)
    assert net(obs).shape == (2, 2)
    np.testing.assert_allclose(net(obs[:1]).detach().numpy()[0],
                               model.policy.predict(obs[0].numpy(), deterministic=True)[0],
                               atol=1e-6)


def tiny(out: Path, epochs: int) -> TrainConfig:
    return TrainConfig(out=str(out), agents=1, epochs=epochs, steps_per_epoch=64,
                       tunnels="basic", eval_episodes=1, ppo={**PAPER_PPO, "batch_size": 32,
                                                              "n_epochs": 1})


@pytest.mark.slow
def test_train_resumes_and_checkpoints_carry_metadata(tmp_path: Path) -> None:
    train_agent(tiny(tmp_path, 2), 0)
    train_agent(tiny(tmp_path, 3), 0)  # "interrupted" after 2 epochs, asked for 3
    with (tmp_path / "agent0" / "eval.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3]
    assert [int(r["timesteps"]) for r in rows] == [64, 128, 192]
    assert all(float(r["rollout_s"]) > 0 and float(r["update_s"]) > 0 for r in rows)
    last = read_meta(tmp_path / "agent0" / "last.zip")
    assert last["epoch"] == 3 and last["env"]["camera"]["width"] == 80
    assert last["seed"] == 0 and last["package"] == "bee-sitl" and last["recipe"] == "paper"
    assert (tmp_path / "agent0" / "tb").is_dir()
    # best.zip: the epoch with the best validation (success, then progress), latest on ties
    scores = [(float(r["success_rate"]), float(r["mean_progress"]), int(r["epoch"]))
              for r in rows]
    best = read_meta(tmp_path / "agent0" / "best.zip")
    assert best["epoch"] == max(scores)[2]
    v = best["validation"]
    assert v["seed"] == 10_000 and v["episodes"] == 1  # training spawns, not the test seeds
    assert v["score"][0] == pytest.approx(float(rows[best["epoch"] - 1]["success_rate"]))

    # eval: table, JSON and trajectory figures
    out = tmp_path / "eval"
    assert main(["eval", "--policy", str(tmp_path / "agent0" / "best.zip"), "--episodes", "2",
                 "--out", str(out)]) == 0
    res = json.loads((out / "eval.json").read_text())
    s = res["summary"]["basic"]
    assert s["episodes"] == 2
    assert sum(s[f"{o}_rate"] for o in ("success", "crash", "out_of_bounds", "timeout")) == 1
    assert (out / "trajectories_basic.png").is_file()
    assert main(["plot", "--run", str(tmp_path), "--tunnels", "basic", "--out",
                 str(tmp_path / "fig")]) == 0
    assert (tmp_path / "fig" / "success_vs_epoch.png").is_file()


def test_missing_metadata_fails_clearly(tmp_path: Path) -> None:
    # (a camera mismatch is tested where it is checked: tests/test_analyse.py)
    (tmp_path / "x.zip").write_bytes(b"")
    with pytest.raises(ValueError, match=r"no metadata file x\.json"):
        read_meta(tmp_path / "x.zip")
    with pytest.raises(ValueError, match="no such checkpoint"):
        read_meta(tmp_path / "missing.zip")


def test_train_refuses_a_run_folder_with_other_options(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "config.json").write_text(json.dumps({"agents": 9}))
    rc = main(["train", "--out", str(tmp_path), "--epochs", "1"])
    assert rc == 2
    assert "holds a run with other options" in capsys.readouterr().err


def test_eval_bad_policy_is_one_line(capsys: pytest.CaptureFixture) -> None:
    assert main(["eval", "--policy", "nope.zip"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("bee-sitl eval: error: nope.zip: no such checkpoint; give the path to a .zip "
                   "written by `bee-sitl train`")


def test_recipes() -> None:
    paper, robust = TrainConfig().plan(), TrainConfig(recipe="robust").plan()
    assert paper.ppo == PAPER_PPO and paper.n_envs == 1 and paper.steps_per_epoch == 1024
    assert paper.epochs == 100 and not paper.anneal_lr and paper.wind is None
    assert paper.pool == 0 and paper.validate_every == 1
    assert [e for e in range(1, 101) if paper.validates(e)] == list(range(1, 101))
    assert [e for e in range(1, robust.epochs + 1) if robust.validates(e)] == \
        list(range(robust.validate_from, robust.epochs + 1, robust.validate_every))
    assert TrainConfig(recipe="robust", epochs=85).plan().validates(85)  # the last, always
    assert robust.n_envs > 1 and robust.anneal_lr and robust.pool and robust.wind
    assert robust.steps_per_epoch % robust.n_envs == 0
    assert TrainConfig().folder == Path("runs/paper")
    assert TrainConfig(recipe="robust").folder == Path("runs/robust")
    assert TrainConfig(epochs=7, steps_per_epoch=512).plan().epochs == 7
    with pytest.raises(ValueError, match="multiple of the robust recipe's 8 envs"):
        TrainConfig(recipe="robust", steps_per_epoch=100).plan()
    assert TrainConfig().identity() != TrainConfig(recipe="robust").identity()


@pytest.mark.slow
def test_robust_recipe_trains_on_generated_tunnels_in_wind(tmp_path: Path,
                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    import dataclasses

    from bee_sitl.learning import recipes

    small = dataclasses.replace(recipes.RECIPES["robust"], pool=2, validation_pool=2,
                                validate_every=2)
    monkeypatch.setitem(recipes.RECIPES, "robust", small)
    cfg = TrainConfig(recipe="robust", out=str(tmp_path), agents=1, epochs=2,
                      steps_per_epoch=64, tunnels="basic", eval_episodes=1,
                      ppo={"batch_size": 32, "n_epochs": 1})
    best = train_agent(cfg, 0)
    meta = read_meta(best)
    assert meta["recipe"] == "robust" and meta["env"]["wind"] == small.wind
    # 1 still-air episode, 2 generated tunnels, 1 episode in each of the two crosswinds
    assert meta["env"]["pool"] == 2 and meta["validation"]["episodes"] == 1 + 2 + 2
    assert len(list((tmp_path / "tunnels" / "train").glob("*.toml"))) == 2
    with (tmp_path / "agent0" / "eval.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["epoch"]) for r in rows] == [2] and "success_generated" in rows[0]
    row = rows[0]
    cells = [float(row[k]) for k in ("success_basic", "success_generated", "success_wind+1",
                                     "success_wind-1")]
    assert meta["validation"]["score"][0] == min(cells)  # one tunnel: its rate is its worst


def test_eval_on_the_generated_benchmark_and_in_wind(tmp_path: Path) -> None:
    from bee_sitl.learning.checkpoint import default_policy

    out = tmp_path / "gen"
    assert main(["eval", "--policy", str(default_policy()), "--generated", "2", "--episodes",
                 "1", "--wind", "0,1", "--out", str(out)]) == 0
    res = json.loads((out / "eval.json").read_text())
    assert set(res["summary"]) == {"generated", "all"}
    assert res["summary"]["generated"]["episodes"] == 2
    assert set(res["generated_tunnels"]) == {"bench000", "bench001"}
    assert res["wind"]["east"] == 1.0
    assert sorted(p.name for p in out.iterdir()) == [
        "eval.json", "trajectories.npz", "trajectories_bench000.png", "trajectories_bench001.png"]


def _children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


@pytest.mark.slow
def test_sigterm_stops_the_workers_too(tmp_path: Path) -> None:
    import contextlib
    import os
    import signal
    import subprocess
    import sys
    import time

    proc = subprocess.Popen(
        [sys.executable, "-m", "bee_sitl.cli", "train", "--out", str(tmp_path), "--agents", "2",
         "--epochs", "50", "--steps-per-epoch", "64", "--tunnels", "basic"],
        stderr=subprocess.PIPE, text=True)
    workers: list[int] = []
    try:
        deadline = time.monotonic() + 60
        while not (tmp_path / "agent1" / "eval.csv").is_file() and time.monotonic() < deadline:
            time.sleep(0.2)
        workers = [c for c in _children(proc.pid)
                   if "spawn_main" in Path(f"/proc/{c}/cmdline").read_text()]
        assert len(workers) == 2
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 130
        assert "interrupted" in proc.stderr.read()
        time.sleep(0.5)
        assert not [w for w in workers if Path(f"/proc/{w}").exists()
                    and "Z" not in Path(f"/proc/{w}/stat").read_text().rsplit(")", 1)[1][:3]]
    finally:
        proc.kill()
        proc.wait()
        for w in workers:  # never leave one behind, even when the test fails
            with contextlib.suppress(OSError):
                os.kill(w, signal.SIGKILL)


@pytest.mark.slow
def test_parallel_evaluation_runs_the_same_episodes() -> None:
    from bee_sitl.learning.actors import model_actor
    from bee_sitl.learning.checkpoint import default_policy, env_kwargs, load_policy
    from bee_sitl.learning.evaluate import run_episodes, run_parallel

    model, meta = load_policy(default_policy())
    kw = {**env_kwargs(meta), "wind": {"east": 0.5}}
    one = run_episodes(model_actor(model), ["basic", "narrow"], 3, seed=5, env_kwargs=kw,
                       batch=2)
    shards: list[int] = []
    two = run_parallel(str(default_policy()), ["basic", "narrow"], 3, seed=5, env_kwargs=kw,
                       jobs=2, shard=2, on_shard=shards.append)
    assert sorted(shards) == [2, 2, 2]
    assert [(e.tunnel, e.seed, e.outcome, e.steps) for e in one] == \
        [(e.tunnel, e.seed, e.outcome, e.steps) for e in two]
    assert all(np.array_equal(a.trajectory, b.trajectory) for a, b in zip(one, two, strict=True))


@pytest.mark.slow
def test_image_recipe_goes_on_from_the_robust_agent_on_image_flow(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import dataclasses

    import torch

    from bee_sitl.learning import recipes
    from bee_sitl.learning.checkpoint import load_model, shipped_agents

    # learning rate 0: one epoch of PPO moves no weight, so the checkpoint *is* where it
    # started — robust agent 0's network exactly, not a fresh initialisation
    small = dataclasses.replace(recipes.RECIPES["image"], pool=0, pool_share=0.0,
                                validation_pool=0, validation_wind=(), wind=None,
                                validate_every=1, validate_from=0)
    monkeypatch.setitem(recipes.RECIPES, "image", small)
    cfg = TrainConfig(recipe="image", out=str(tmp_path), agents=1, epochs=1,
                      steps_per_epoch=64, tunnels="basic", eval_episodes=1,
                      ppo={"batch_size": 32, "n_epochs": 1, "learning_rate": 0.0})
    assert cfg.env_kwargs()["camera"]["source"] == "image"
    best = train_agent(cfg, 0)
    meta = read_meta(best)
    assert meta["env"]["camera"]["source"] == "image" and meta["recipe"] == "image"
    start = load_model(shipped_agents("robust")[0]).policy.state_dict()
    got = load_model(best).policy.state_dict()
    assert start.keys() == got.keys()
    assert all(torch.equal(start[k], got[k]) for k in start)
