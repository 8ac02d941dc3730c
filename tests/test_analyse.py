"""`bee-sitl analyse` on a small recording: checks, figures, the finding as JSON."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from bee_sitl.cli import main
from bee_sitl.env import BeeTunnelEnv
from bee_sitl.frames import FlowFrame, encode_json
from bee_sitl.learning.actors import model_actor
from bee_sitl.learning.checkpoint import load_model, shipped_agents
from bee_sitl.recording.writer import Recorder


def write_recording(path: Path, env: BeeTunnelEnv, seed: int, steps: int,
                    act: Callable[[int, np.ndarray], np.ndarray]) -> Path:
    """A recording as the sim + fly would write it: ``env`` reset with ``seed`` and flown
    ``steps`` steps, each frame (flow, state) answered by the command ``act(k, obs)``."""
    obs, _ = env.reset(seed=seed)
    rec = Recorder(path)
    for k in range(steps):
        s = env.quad.state
        payload, att = FlowFrame(k, s.t, s.position, s.velocity, s.euler, obs).encode()
        rec.write("bee/1/flow", payload, att)
        rec.write("bee/1/state", encode_json({
            "seq": k, "t": s.t, "tunnel": "basic", "position": s.position.tolist(),
            "velocity": s.velocity.tolist(), "euler": s.euler.tolist()}), None)
        a = act(k, obs)
        rec.write("bee/1/command", encode_json({"seq": k, "t": s.t, "action": a.tolist()}),
                  None)
        obs, *_ = env.step(a)
    rec.close()
    return path


def record_flight(path: Path, steps: int, size: tuple[int, int] = (80, 60)) -> Path:
    """A recording as the sim + fly would write it, of an in-process flight of agent 0."""

    agent = model_actor(load_model(shipped_agents()[0]))

    def act(k: int, o: np.ndarray) -> np.ndarray:  # the agents only see 80x60; elsewhere hover
        return agent(o[None])[0] if o.shape[-2:] == (60, 80) else np.zeros(2, np.float32)

    env = BeeTunnelEnv(tunnels="basic", spawn="test", camera={"width": size[0],
                                                              "height": size[1]})
    return write_recording(path, env, 2, steps, act)


def test_mismatched_checkpoint_is_a_clear_error(tmp_path: Path,
                                                capsys: pytest.CaptureFixture) -> None:
    rec = record_flight(tmp_path / "big.mcap", 3, size=(320, 240))
    agent = str(shipped_agents()[0])
    assert main(["analyse", str(rec), "--policy", agent, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"bee-sitl analyse: error: {agent}: trained on 80x60 frames with 3 channels, "
                   f"but {rec} has 320x240 with 3; analyse it with agents trained on this "
                   "camera (or record with theirs)")


@pytest.mark.slow
def test_analyse_writes_the_papers_figures_and_the_finding(tmp_path: Path) -> None:
    rec = record_flight(tmp_path / "run.mcap", 40)
    agents = [str(p) for p in shipped_agents()[:2]]
    out = tmp_path / "fig"
    assert main(["analyse", str(rec), "--policy", agents[0], "--policy", agents[1],
                 "--out", str(out), "--background", "4", "--jobs", "1"]) == 0
    res = json.loads((out / "attention.json").read_text())
    assert res["frames"] == 40 and res["background"] == 4 and res["tunnel"] == "basic"
    assert max(res["additivity_error"]) < 1e-4
    f = res["finding"]
    for who in ("agent0", "agent1", "mean"):
        assert np.isfinite(f[who]["edge_ratio"]) and -1 <= f[who]["magnitude_corr"] <= 1
    assert f["agent0"] != f["agent1"]  # two agents, explained separately
    for name in ("attention_frame.png", "attention_agents.png", "attention.gif"):
        assert (out / name).stat().st_size > 5_000


def test_analyse_takes_a_flow_law_and_maps_its_weights(tmp_path: Path) -> None:
    rec = record_flight(tmp_path / "run.mcap", 12)
    out = tmp_path / "law"
    assert main(["analyse", str(rec), "--policy", "bee-law:centring", "--out", str(out),
                 "--no-animation", "--jobs", "1"]) == 0
    res = json.loads((out / "attention.json").read_text())
    assert res["policies"] == ["bee-law:centring"] and res["additivity_error"] == [0.0]
    assert np.isfinite(res["finding"]["agent0"]["edge_ratio"])
    assert (out / "attention_agents.png").is_file()
