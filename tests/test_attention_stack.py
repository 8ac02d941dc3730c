"""Agents of stacked frames (the field recipe's two): `bee-sitl analyse` explains them on the
inputs they flew on, beside single-frame agents; eval, fly and sitl load their checkpoints.

The checkpoints are tiny untrained PPO models on a 16x12 camera (the paper's network fits:
conv 5x5/3 -> 3x4 -> max-pool -> 1x2), their metadata the keys a field agent's carries."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_analyse import write_recording

from bee_sitl.attention.agents import analyse_agents, stacked_inputs
from bee_sitl.attention.engine import attention_map, explain, mean_action
from bee_sitl.cli import main
from bee_sitl.env import BeeTunnelEnv
from bee_sitl.learning.checkpoint import load_model, load_policy, read_meta, write_meta
from bee_sitl.recording.reader import read
from bee_sitl.sensing import Sensing

W, H = 16, 12
FIELD_SENSING = {"latency_ms": [0.0, 150.0], "jitter_ms": 10.0, "drop": [0.0, 0.1],
                 "flow_noise": [0.0, 1.0]}  # the field recipe's (bee_sitl.learning.recipes)
FIELD_TASK = {"clearance_cost": 0.05, "clearance_margin": 0.4}
BACKGROUND = 3


def checkpoint(path: Path, stack: int, seed: int, zero_older: bool = False) -> Path:
    """An untrained PPO checkpoint seeing `stack` frames, with a field agent's metadata: the
    env's own options (env.sensing as the env writes it, env.task with the clearance cost).
    zero_older: the first conv's weights on every older frame's channels set to 0 by hand."""
    import torch
    from stable_baselines3 import PPO

    from bee_sitl.learning.policy import policy_kwargs

    env = BeeTunnelEnv(tunnels="basic", camera={"width": W, "height": H}, frame_stack=stack,
                       task=FIELD_TASK)
    model = PPO("MlpPolicy", env, policy_kwargs=policy_kwargs(), n_steps=64, seed=seed,
                device="cpu")
    if zero_older:
        with torch.no_grad():
            model.policy.features_extractor.net[0].weight[:, 3:] = 0.0
    model.save(str(path))
    write_meta(path, env={**env.options(), "sensing": Sensing.coerce(FIELD_SENSING).to_dict()},
               recipe="field")
    return path


def record(path: Path, steps: int) -> Path:
    """A recording as sim + fly write it: a 16x12 flight accelerating forward and drifting
    left (so the flow changes from frame to frame), every frame answered by a command."""
    env = BeeTunnelEnv(tunnels="basic", spawn="test", camera={"width": W, "height": H})
    return write_recording(path, env, 1, steps, lambda k, obs: np.array(
        [1.0, 0.5 if k % 4 < 2 else -0.5], np.float32))


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The recording, its frames, a stack-1 agent, a stack-2 agent and a stack-2 agent blind
    to its older frame; and one analysis of all three side by side."""
    d = tmp_path_factory.mktemp("stack")
    rec = record(d / "run.mcap", 12)
    frames = np.stack([f.obs for f in read(rec).frames])
    agents = {"one": checkpoint(d / "one.zip", 1, 0), "two": checkpoint(d / "two.zip", 2, 1),
              "blind": checkpoint(d / "blind.zip", 2, 2, zero_older=True)}
    res = analyse_agents([agents[k] for k in ("one", "two", "blind")], frames,
                         background=BACKGROUND, jobs=1, progress=False)
    return {"dir": d, "rec": rec, "frames": frames, "agents": agents, "res": res}


def test_the_stacked_input_of_frame_k_is_frame_k_then_frame_k_minus_1(flight: dict) -> None:
    f = flight["frames"]
    x = stacked_inputs(f, 2)
    assert x.shape == (len(f), 6, H, W) and x.dtype == np.float32
    np.testing.assert_array_equal(x[0], np.concatenate([f[0], np.zeros_like(f[0])]))
    for k in range(1, len(f)):
        np.testing.assert_array_equal(x[k], np.concatenate([f[k], f[k - 1]]))
    np.testing.assert_array_equal(stacked_inputs(f, 1), f)
    assert np.abs(f[1:] - f[:-1]).max() > 0  # the frames differ: the check means something
    with pytest.raises(ValueError, match="camera frames"):
        stacked_inputs(x, 2)  # stacked already: refused, not stacked twice


def test_each_agent_is_explained_on_its_own_stacked_input(flight: dict) -> None:
    res, f, agents = flight["res"], flight["frames"], flight["agents"]
    assert res["frame_stack"].tolist() == [1, 2, 2]
    np.testing.assert_array_equal(res["outputs"][1], mean_action(str(agents["two"]),
                                                                 stacked_inputs(f, 2)))
    np.testing.assert_array_equal(res["outputs"][0], mean_action(str(agents["one"]), f))
    assert res["maps"].shape == (3, len(f), H, W)  # one (H, W) map per frame, any stack
    assert res["additivity_error"].max() < 1e-4
    np.testing.assert_allclose(res["channel_share"].sum(axis=1), 1.0)
    for share in res["frame_share"]:
        assert share.sum() == pytest.approx(1.0)


def test_an_agent_blind_to_the_older_frame_gives_it_no_share(flight: dict) -> None:
    """Its conv weights on the older frame are zero, so the output's gradient there is zero
    and so is every DeepSHAP value: the older frame's share is exactly 0, and its map is the
    map of the single-frame network with the same newest-frame weights."""
    import torch

    res, f, agents = flight["res"], flight["frames"], flight["agents"]
    newest, older = res["frame_share"][2]
    assert older == 0.0 and newest == 1.0
    assert res["frame_share"][1][1] > 0.01  # an untrained agent with older weights uses them
    single = load_model(agents["one"])
    blind = load_model(agents["blind"]).policy.state_dict()
    for key in [k for k in blind if k.endswith("features_extractor.net.0.weight")]:
        blind[key] = blind[key][:, :3]  # the shared extractor, under each of its names
    single.policy.load_state_dict(blind)
    bg = res["background"]
    with torch.no_grad():
        m1 = attention_map(explain(single, f, f[bg]), 1.0)
    np.testing.assert_allclose(res["maps"][2], m1, rtol=1e-4, atol=1e-6 * m1.max())


def test_a_single_frame_agent_beside_stacked_ones_keeps_its_numbers(flight: dict) -> None:
    res, f, agents = flight["res"], flight["frames"], flight["agents"]
    alone = analyse_agents([agents["one"]], f, background=BACKGROUND, jobs=1, progress=False)
    np.testing.assert_array_equal(alone["background"], res["background"])
    for k in ("maps", "outputs", "expected_values", "channel_share", "output_share"):
        np.testing.assert_array_equal(alone[k][0], res[k][0])
    assert alone["frame_share"][0].tolist() == [1.0]
    sv = explain(str(agents["one"]), f, f[res["background"]])
    np.testing.assert_array_equal(attention_map(sv, 1.0), res["maps"][0])


def test_analyse_agents_field_writes_the_frame_shares(flight: dict,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """--agents field explains the shipped field set (here: the three test agents in its
    place), stacked and single-frame alike, and attention.json says each one's frame shares."""
    from bee_sitl.learning import checkpoint

    out, agents = flight["dir"] / "fig", flight["agents"]
    real = checkpoint.shipped_agents
    monkeypatch.setattr(checkpoint, "shipped_agents", lambda which="paper": [
        agents[k] for k in ("one", "two", "blind")] if which == "field" else real(which))
    assert main(["analyse", str(flight["rec"]), "--agents", "field", "--out", str(out),
                 "--background", str(BACKGROUND), "--jobs", "1", "--no-animation"]) == 0
    res = json.loads((out / "attention.json").read_text())
    assert res["policies"] == [str(agents[k]) for k in ("one", "two", "blind")]
    assert res["frame_stack"] == [1, 2, 2]
    assert res["frame_share"][0] == [1.0] and res["frame_share"][2][1] == 0.0
    assert res["frame_share"][1] == pytest.approx(flight["res"]["frame_share"][1].tolist())
    assert max(res["additivity_error"]) < 1e-4 and res["frames"] == len(flight["frames"])
    for who in ("agent0", "agent1", "agent2", "mean"):
        assert -1 <= res["finding"][who]["magnitude_corr"] <= 1
    assert (out / "attention_agents.png").is_file()


def test_the_analyse_help_names_every_shipped_set() -> None:
    import dataclasses

    from bee_sitl.attention.analyse import AnalyseConfig
    from bee_sitl.learning.checkpoint import AGENT_SETS

    f = next(f for f in dataclasses.fields(AnalyseConfig) if f.name == "agents")
    assert "field" in AGENT_SETS and f.metadata["cli"]["choices"] == tuple(AGENT_SETS)
    for name in AGENT_SETS:
        assert f"the {name} recipe's" in f.metadata["cli"]["help"]


# ---- the field checkpoint's metadata loads wherever a checkpoint is flown -----------------
def test_a_field_checkpoint_loads_in_eval_fly_and_sitl(flight: dict,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    from bee_sitl.flight import onboard
    from bee_sitl.flight.fleet import Vehicle, sim_command
    from bee_sitl.flight.launch import LaunchConfig
    from bee_sitl.learning.actors import load_actor
    from bee_sitl.learning.eval_command import EvalConfig, eval_plan
    from bee_sitl.task import FrameStack, Task

    ckpt = str(flight["agents"]["two"])
    meta = read_meta(ckpt)
    assert meta["env"]["sensing"]["latency_ms"] == [0.0, 150.0]
    assert meta["env"]["task"]["clearance_cost"] == 0.05 and meta["env"]["frame_stack"] == 2
    model, _ = load_policy(ckpt)
    assert tuple(model.observation_space.shape) == (6, H, W)

    # eval: the plan's env options build the env the checkpoint was trained in; its actor acts
    actor, names, _, kwargs, _ = eval_plan(EvalConfig(policy=ckpt, tunnel="basic"), ckpt)
    env = BeeTunnelEnv(**{**kwargs, "tunnels": list(names)})
    obs, _ = env.reset(seed=0)
    assert obs.shape == (6, H, W) and env.task.clearance_cost == 0.05
    env.step(actor(obs[None], env.target[None])[0])

    # fly: everything before the MAVLink link (actor, task, frame stack) takes it
    class LinkReachedError(Exception):
        pass

    def no_link(*_: Any, **__: Any) -> None:
        raise LinkReachedError

    monkeypatch.setattr(onboard, "Link", no_link)
    with pytest.raises(LinkReachedError):
        onboard.fly(onboard.FlyConfig(policy=ckpt, tunnel="basic"), progress=False)
    act = load_actor(ckpt)
    assert Task(**act.meta["env"]["task"]).clearance_margin == 0.4
    stack = FrameStack(act.meta["env"]["frame_stack"], H, W)
    a = act(stack.push(flight["frames"][0])[None], np.zeros((1, 2)))
    assert a.shape == (1, 2) and np.all(np.abs(a) <= 1)

    # sitl: the launcher reads the metadata and starts the sim with the checkpoint's camera
    cmd = sim_command(Vehicle("1", 1, 0, 5760), LaunchConfig(policy=ckpt), meta, [], None)
    assert cmd[cmd.index("--size") + 1] == f"{W}x{H}"


def test_answered_frames_missing_from_the_recording_are_counted(flight: dict) -> None:
    """fly stacked every answered frame: one the recording lost (a damaged chunk) leaves an
    older frame in the stacked inputs after it, which analyse says (unrecorded_answers)."""
    from dataclasses import replace

    from bee_sitl.attention.analyse import unrecorded_answers

    rec = read(flight["rec"])
    assert unrecorded_answers(rec) == 0
    assert unrecorded_answers(replace(rec, frames=rec.frames[:4] + rec.frames[6:])) == 2
