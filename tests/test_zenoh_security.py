"""--zenoh-config with the shipped example files: a forged flow frame must not reach fly.

Real Zenoh sessions on 127.0.0.1, built by ``bee_sitl.frames.zenoh_config`` from copies of
docs/zenoh-secure*.json5 (their dictionary path made absolute). The same scenario without the
files is the control: there the forged frame arrives, so these tests can fail.
"""

from __future__ import annotations

import json
import shutil
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from test_hostile_cli import one_line_error

from bee_sitl.flight.launch import free_port
from bee_sitl.frames import zenoh_config

zenoh = pytest.importorskip("zenoh")
pytestmark = pytest.mark.timeout(120)
DOCS = Path(__file__).resolve().parents[1] / "docs"
QUIET_S = 1.0  # after a real frame arrived, how long a forged one gets to arrive too


class Received:
    """(key, payload) of every sample a subscriber got, thread-safe."""

    def __init__(self) -> None:
        self.items: list[tuple[str, bytes]] = []
        self.lock = threading.Lock()

    def __call__(self, sample: Any) -> None:
        with self.lock:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes()))

    def has(self, key: str, payload: bytes) -> bool:
        with self.lock:
            return (key, payload) in self.items


def until(check: Callable[[], bool], put: Callable[[], None], timeout: float = 10.0) -> bool:
    """Put again until ``check`` holds: a subscription takes a moment to reach the sim."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        put()
        time.sleep(0.1)
        if check():
            return True
    return False


@pytest.fixture
def files(tmp_path: Path) -> dict[str, str]:
    """The example files, copied, with the sim's dictionary path absolute."""
    shutil.copy(DOCS / "zenoh-users.txt", tmp_path / "zenoh-users.txt")
    out = {}
    for role, name in (("sim", "zenoh-secure.json5"), ("fly", "zenoh-secure-fly.json5"),
                       ("record", "zenoh-secure-record.json5")):
        text = (DOCS / name).read_text()
        text = text.replace('"docs/zenoh-users.txt"', f'"{tmp_path / "zenoh-users.txt"}"')
        (tmp_path / name).write_text(text)
        out[role] = str(tmp_path / name)
    # an attacker who stole fly's password and joins as a peer rather than a client
    peer = (tmp_path / "zenoh-secure-fly.json5").read_text().replace('"client"', '"peer"')
    (tmp_path / "fly-as-peer.json5").write_text(peer)
    out["fly-as-peer"] = str(tmp_path / "fly-as-peer.json5")
    return out


@pytest.fixture
def sessions() -> Iterator[Callable[..., Any]]:
    """zenoh.open on our config; every session opened is closed, newest first."""
    opened: list[Any] = []

    def open_(**kw: Any) -> Any:
        opened.append(zenoh.open(zenoh_config(**kw)))
        return opened[-1]

    yield open_
    for s in reversed(opened):
        s.close()


def forged_arrives(open_: Callable[..., Any], files: dict[str, str] | None,
                   forger: str | None, key: str = "bee/1/flow") -> bool:
    """The sim, fly (subscribed to bee/1/**) and a forger putting on ``key``: whether fly got
    the forgery, once a real frame proved the path works."""
    f = files or {}
    ep = f"tcp/127.0.0.1:{free_port()}"
    sim = open_(listen=[ep], config_file=f.get("sim"))
    fly = open_(connect=[ep], config_file=f.get("fly"))
    got = Received()
    sub = fly.declare_subscriber("bee/1/**", got)
    assert until(lambda: got.has("bee/1/flow", b"real-0"), lambda: sim.put("bee/1/flow", b"real-0"))
    bad = open_(connect=[ep], config_file=f.get(forger) if forger else None)
    time.sleep(0.5)  # its link up (or refused)
    bad.put(key, b"forged")
    assert until(lambda: got.has("bee/1/flow", b"real-1"), lambda: sim.put("bee/1/flow", b"real-1"))
    time.sleep(QUIET_S)
    sub.undeclare()
    return got.has(key, b"forged")


def test_without_the_files_a_forged_frame_reaches_fly(sessions) -> None:
    """The control: what the security review found."""
    assert forged_arrives(sessions, None, None)


@pytest.mark.parametrize("forger", [None, "fly", "fly-as-peer", "record"])
def test_with_the_files_only_the_sim_puts_flow(sessions, files, forger) -> None:
    """Anonymous (refused at connect), fly's or record's credentials (ACL: they may not put
    flow), or fly's credentials in peer mode: the forged frame never reaches fly."""
    assert not forged_arrives(sessions, files, forger)


def test_with_the_files_state_is_the_sims_too(sessions, files) -> None:
    assert not forged_arrives(sessions, files, "fly", key="bee/1/state")


def test_fly_alone_puts_commands(sessions, files) -> None:
    """Fly's command reaches the recorder through the sim; record's own attempt does not
    reach fly."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    sessions(listen=[ep], config_file=files["sim"])
    fly = sessions(connect=[ep], config_file=files["fly"])
    rec = sessions(connect=[ep], config_file=files["record"])
    fly_got, rec_got = Received(), Received()
    subs = [fly.declare_subscriber("bee/1/command", fly_got),
            rec.declare_subscriber("bee/1/command", rec_got)]
    assert until(lambda: rec_got.has("bee/1/command", b"from-fly"),
                 lambda: fly.put("bee/1/command", b"from-fly"))
    rec.put("bee/1/command", b"from-record")
    time.sleep(QUIET_S)
    assert not fly_got.has("bee/1/command", b"from-record")
    for s in subs:
        s.undeclare()


def test_without_a_file_the_config_is_unchanged() -> None:
    """No --zenoh-config: exactly the session config bee-sitl always used."""
    old = zenoh.Config()
    old.insert_json5("mode", '"peer"')
    old.insert_json5("scouting/multicast/enabled", "false")
    old.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    old.insert_json5("connect/endpoints", '["tcp/127.0.0.1:7447"]')
    assert str(zenoh_config(connect=["tcp/127.0.0.1:7447"])) == str(old)


def test_the_command_line_sets_the_endpoints(files) -> None:
    cfg = zenoh_config(connect=["tcp/127.0.0.1:7999"], config_file=files["fly"])
    def get(key: str) -> Any:
        return json.loads(cfg.get_json(key))

    assert get("connect/endpoints") == ["tcp/127.0.0.1:7999"]
    assert get("scouting/multicast/enabled") is False
    assert get("mode") == "client"  # the file's
    assert get("transport/auth/usrpwd/user") == "fly"


@pytest.mark.parametrize("command", ["sim", "sitl"])
def test_a_missing_file_is_one_line_error(capsys, command) -> None:
    line = one_line_error(capsys, [command, "--zenoh-config", "nope.json5"])
    assert line.startswith(f"bee-sitl {command}: error: ") and "'nope.json5'" in line


def test_a_bad_file_is_one_line_error(capsys, tmp_path) -> None:
    bad = tmp_path / "bad.json5"
    bad.write_text("{mode: ")
    assert "bad.json5" in one_line_error(capsys, ["sim", "--zenoh-config", str(bad)])
    bad.write_text('{transport: {auth: {usrpwd: {dictionary_file: "no-such-users.txt"}}}}')
    assert "no-such-users.txt" in one_line_error(capsys, ["sim", "--zenoh-config", str(bad)])


def test_the_sims_publisher_uses_the_file(sessions, files) -> None:
    """FramePublisher (what sim opens) with --zenoh-config: fly's client gets its frames."""
    import numpy as np

    from bee_sitl.flight.publisher import FramePublisher

    ep = f"tcp/127.0.0.1:{free_port()}"
    pub = FramePublisher("1", [ep], files["sim"])
    try:
        fly = sessions(connect=[ep], config_file=files["fly"])
        got = Received()
        sub = fly.declare_subscriber("bee/1/flow", got)
        z = np.zeros(3)
        assert until(lambda: bool(got.items),
                     lambda: pub.publish(0.0, z, z, z, np.zeros((3, 2, 2), "f4"), {}))
        sub.undeclare()
    finally:
        pub.close()
