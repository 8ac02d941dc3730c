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
    meta = read_meta(tmp_path / "agent0" / "final.zip")
    assert meta["epoch"] == 3 and meta["env"]["camera"]["width"] == 80
    assert meta["seed"] == 0 and meta["package"] == "bee-sitl"
    assert (tmp_path / "agent0" / "tb").is_dir()

    # eval: table, JSON and trajectory figures
    out = tmp_path / "eval"
    assert main(["eval", "--policy", str(tmp_path / "agent0" / "final.zip"), "--episodes", "2",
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
