"""Hostile or careless command lines and checkpoints: one line, exit 2, never a traceback.

Each case is one a review found giving a traceback (or silently accepting nonsense); the
checkpoint cases doctor a copy of a shipped agent's metadata, so the network is real.
"""

from __future__ import annotations

import json
import shutil
import zipfile
from pathlib import Path

import pytest

from bee_sitl.cli import main
from bee_sitl.learning.checkpoint import shipped_agents

pytestmark = pytest.mark.timeout(120)


def one_line_error(capsys: pytest.CaptureFixture[str], argv: list[str]) -> str:
    """Run ``bee-sitl argv``; it must fail with status 2 and one error line (an option that
    does not parse is argparse's: its usage lines, then that one line)."""
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if ": error: " in line]
    assert code == 2 and len(errors) == 1 and "Traceback" not in "\n".join(err), (code, err)
    assert errors[0].startswith(f"bee-sitl {argv[0]}: error: ")
    assert err[-1] == errors[0]
    return errors[0]


@pytest.fixture
def agent(tmp_path: Path) -> tuple[Path, dict]:
    """A copy of shipped agent 0 and its metadata, to doctor."""
    src = shipped_agents()[0]
    zip_ = tmp_path / "agent.zip"
    shutil.copy(src, zip_)
    return zip_, json.loads(src.with_suffix(".json").read_text())


def doctored(agent: tuple[Path, dict], meta: object) -> str:
    zip_, _ = agent
    zip_.with_suffix(".json").write_text(json.dumps(meta))
    return str(zip_)


def test_metadata_that_is_a_list(agent, capsys) -> None:
    line = one_line_error(capsys, ["eval", "--policy", doctored(agent, [1, 2])])
    assert "not bee-sitl checkpoint metadata" in line


def test_metadata_without_the_task(agent, capsys) -> None:
    meta = json.loads(json.dumps(agent[1]))
    del meta["env"]["task"]
    assert "env.task" in one_line_error(capsys, ["eval", "--policy", doctored(agent, meta)])


@pytest.mark.parametrize("field, value", [("width", 33.5), ("height", True), ("width", 10**9)])
def test_metadata_with_a_camera_size_of_the_wrong_type_or_range(agent, capsys, field,
                                                               value) -> None:
    meta = json.loads(json.dumps(agent[1]))
    meta["env"]["camera"][field] = value
    line = one_line_error(capsys, ["eval", "--policy", doctored(agent, meta)])
    assert f"env.camera.{field} must be an integer in [2, 4096]" in line


def test_metadata_lying_about_the_camera_size(agent, capsys) -> None:
    """80x60 network, metadata says 33 wide: refused before any episode (3x60x33 vs 3x60x80)."""
    meta = json.loads(json.dumps(agent[1]))
    meta["env"]["camera"]["width"] = 33
    line = one_line_error(capsys, ["eval", "--policy", doctored(agent, meta)])
    assert "sees 3x60x33" in line and "takes 3x60x80" in line


def test_a_zip_that_holds_a_text_file(agent, capsys) -> None:
    zip_, meta = agent
    with zipfile.ZipFile(zip_, "w") as z:
        z.writestr("hello.txt", "hi")
    line = one_line_error(capsys, ["eval", "--policy", doctored(agent, meta)])
    assert "not a loadable PPO checkpoint" in line


@pytest.mark.parametrize("command", ["sim", "fly", "sitl"])
@pytest.mark.parametrize("vehicle", ["", "a/b", "**", "x$y"])
def test_a_vehicle_id_that_is_not_one_zenoh_key_chunk(capsys, command, vehicle) -> None:
    assert "--vehicle" in one_line_error(capsys, [command, "--vehicle", vehicle])


@pytest.mark.parametrize("argv", [["sim", "--duration", "-1"], ["sim", "--duration", "nan"],
                                  ["sim", "--speedup", "nan"], ["sitl", "--timeout", "nan"]])
def test_nonsense_durations_and_speeds(capsys, argv) -> None:
    one_line_error(capsys, argv)


def test_render_size_beyond_the_limit(capsys, tmp_path) -> None:
    line = one_line_error(capsys, ["render", "--size", "30000x30000", "--pose", "0,0,-1.5,0",
                                   "--out", str(tmp_path / "f")])
    assert "at most 4096 px a side" in line


def test_render_reports_the_file_it_wrote(capsys, tmp_path) -> None:
    assert main(["render", "--size", "8x6", "--pose", "0,0,-1.5,0", "--out",
                 str(tmp_path / "frame")]) == 0
    out = capsys.readouterr().out
    assert (tmp_path / "frame.npz").is_file() and f"{tmp_path / 'frame.npz'}" in out


@pytest.mark.parametrize("url", ["garbage", "", "tcp:x:99999", "tcp:127.0.0.1:0",
                                 "tcp::5760", "ftp:host:21"])
def test_fly_refuses_a_mavlink_url_it_cannot_use(capsys, url) -> None:
    assert "--mavlink" in one_line_error(capsys, ["fly", "--mavlink", url])


@pytest.mark.parametrize("command", ["view", "record"])
def test_a_zenoh_key_zenoh_refuses(capsys, command, tmp_path) -> None:
    extra = ["--out", str(tmp_path / "r.mcap")] if command == "record" else []
    assert "--key ''" in one_line_error(capsys, [command, "--key", "", *extra])


def test_a_zenoh_endpoint_that_is_not_one(capsys) -> None:
    line = one_line_error(capsys, ["sim", "--zenoh-listen", "garbage", "--duration", "0.1"])
    assert "--zenoh-listen garbage: Endpoints must be of the form" in line


def test_a_busy_zenoh_port(capsys) -> None:
    from bee_sitl.flight.launch import free_port
    from bee_sitl.frames import open_session, zenoh_config

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    taken = open_session(zenoh_config(listen=[endpoint]))
    try:
        line = one_line_error(capsys, ["sim", "--zenoh-listen", endpoint, "--mavlink",
                                       "tcpin:127.0.0.1:0", "--duration", "0.1"])
    finally:
        taken.close()
    assert "Address already in use" in line and ".rs:" not in line


@pytest.mark.parametrize("payload", [b"[1, 2]", b'"text"', b"null", b"\xff\xfe", b"{"])
def test_a_state_message_that_is_not_an_object_is_counted_not_recorded(tmp_path,
                                                                       payload) -> None:
    from bee_sitl.recording.reader import read
    from bee_sitl.recording.writer import Recorder

    rec = Recorder(tmp_path / "r.mcap")
    rec.write("bee/1/state", payload, None)
    rec.write("bee/1/command", payload, None)
    summary = rec.close()
    assert summary["malformed"] == 2 and summary["messages"] == {}
    assert read(tmp_path / "r.mcap").states == []


def test_fly_refuses_a_lying_checkpoint_before_it_connects(agent, capsys) -> None:
    """The network takes 80 px, the metadata says 33: refused before any link is opened (the
    default --mavlink has no autopilot behind it here), so never in the air."""
    meta = json.loads(json.dumps(agent[1]))
    meta["env"]["camera"]["width"] = 33
    line = one_line_error(capsys, ["fly", "--policy", doctored(agent, meta)])
    assert "takes 3x60x80" in line


@pytest.mark.parametrize("field", ["frame_stack", "task.dt"])
def test_metadata_with_nan_where_it_is_flown(agent, capsys, field) -> None:
    meta = json.loads(json.dumps(agent[1]))
    where = meta["env"] if field == "frame_stack" else meta["env"]["task"]
    where[field.split(".")[-1]] = float("nan")
    line = one_line_error(capsys, ["eval", "--policy", doctored(agent, meta)])
    assert f"env.{field} must be" in line
