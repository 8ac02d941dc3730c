"""Ray as a back end: the option, its one-line errors, a local instance that listens on
loopback only and leaves no process behind, training that gives the local checkpoints bit for
bit, many-checkpoint evaluation.

The Ray tests skip where ray is not installed (a plain `make test`), but fail in CI (CI set),
which installs the [cluster] extra: there a missing ray is a broken install, not a skip.
"""

from __future__ import annotations

import contextlib
import csv
import io
import ipaddress
import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

from bee_sitl.cli import _parser, main
from bee_sitl.config import build, parse_ray_address
from bee_sitl.learning.train import TrainConfig, agent_job

pytestmark = pytest.mark.timeout(300)


def need_ray():
    """The ray module: skipped without it locally; in CI its absence is a failure."""
    if os.environ.get("CI", "").lower() not in ("", "0", "false"):
        import ray  # CI installs bee-sitl[cluster]: an ImportError here fails the test

        return ray
    return pytest.importorskip("ray")


# ---- the option and its errors: no Ray needed ---------------------------------------------

@pytest.mark.parametrize("argv, ray", [([], None), (["--ray"], "auto"),
                                       (["--ray", "local"], "local"),
                                       (["--ray", "10.0.0.5:6379"], "10.0.0.5:6379"),
                                       (["--ray", "--epochs", "2"], "auto")])
def test_the_ray_option_alone_means_auto(argv, ray) -> None:
    args = _parser("train").parse_args(["train", *argv])
    assert build(TrainConfig, args).ray == ray


@pytest.mark.parametrize("text", ["", "nonsense", "sweeps/example.toml", "host:", "host:0",
                                  "host:65536", ":6379x"])
def test_a_ray_address_that_is_not_one(text) -> None:
    with pytest.raises(ValueError, match="expected auto, local or a cluster's HOST:PORT"):
        parse_ray_address(text)


def test_ray_and_storage_are_not_part_of_a_runs_identity(tmp_path) -> None:
    """A run trained locally resumes on Ray (and the other way round)."""
    here = TrainConfig(out="run")
    there = TrainConfig(out="run", ray="auto", storage=str(tmp_path))
    assert here.identity() == there.identity()
    assert there.folder == tmp_path / "run" and here.folder == Path("run")


def test_without_ray_installed_it_is_one_line_and_nothing_is_written(
        tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    assert main(["train", "--ray", "--out", str(tmp_path / "run"), "--epochs", "1"]) == 2
    assert capsys.readouterr().err.strip() == (
        "bee-sitl train: error: --ray: Ray is not installed; pip install 'bee-sitl[cluster]'")
    assert not (tmp_path / "run").exists()


def test_a_node_without_the_run_folder_says_so(tmp_path) -> None:
    """What a worker on a node that does not share the run folder reports, before training."""
    cfg = TrainConfig(out=str(tmp_path / "not-shared"))
    with pytest.raises(FileNotFoundError, match=r"not-shared: not found on .*--storage"):
        agent_job(cfg, 0, 0, None)


# ---- a local Ray instance -----------------------------------------------------------------

def _descendants(pid: int) -> set[int]:
    parent: dict[int, int] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError, IndexError, ValueError):
            parent[int(stat.parent.name)] = int(stat.read_text().rsplit(")", 1)[1].split()[1])
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parent.items() if pp == p and c not in out]
        out.update(kids)
        todo += kids
    return out


def _command(pid: int) -> str:
    """The process's executable name (its command line's first word, without the folder)."""
    try:
        argv0 = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0", 1)[0]
    except OSError:
        return ""
    return Path(argv0.decode(errors="replace")).name


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _listening(pids: set[int]) -> list[tuple[int, ipaddress.IPv4Address | ipaddress.IPv6Address]]:
    """(pid, address) of every TCP socket those processes listen on, read from /proc."""
    owner: dict[int, int] = {}
    for pid in pids:
        with contextlib.suppress(OSError):
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                with contextlib.suppress(OSError):
                    link = os.readlink(fd)
                    if link.startswith("socket:["):
                        owner[int(link[8:-1])] = pid
    out = []
    for table in ("tcp", "tcp6"):
        for line in Path(f"/proc/net/{table}").read_text().splitlines()[1:]:
            f = line.split()
            if f[3] != "0A" or int(f[9]) not in owner:  # 0A: LISTEN
                continue
            raw = bytes.fromhex(f[1].split(":")[0])  # 32-bit words, each little-endian
            raw = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
            addr = ipaddress.ip_address(raw)
            out.append((owner[int(f[9])], addr))
    return out


def _loopback(addr: ipaddress.IPv4Address | ipaddress.IPv6Address) -> bool:
    mapped = getattr(addr, "ipv4_mapped", None)
    return addr.is_loopback or bool(mapped and mapped.is_loopback)


def _echo(n: int, fail: bool, queue) -> int:
    """A call for run_calls: n progress messages, then n * 10 (or an error)."""
    for k in range(n):
        queue.put((0, k + 1, None))
    if fail:
        raise ValueError(f"boom {n}")
    return n * 10


@pytest.mark.slow
@pytest.mark.ray
def test_a_local_instance_listens_on_loopback_only_and_leaves_nothing_behind() -> None:
    ray = need_ray()
    from ray import cloudpickle

    from bee_sitl.learning import cluster

    cloudpickle.register_pickle_by_value(sys.modules[__name__])  # tests/ is not importable
    messages, results = [], {}
    before = _descendants(os.getpid())  # earlier tests' (multiprocessing's resource tracker)
    with cluster.session("local", num_cpus=2):
        errors = cluster.run_calls(_echo, [(2, False), (3, True), (1, False)], "auto",
                                   on_message=messages.append,
                                   on_result=results.__setitem__)
        ours = _descendants(os.getpid()) - before
        sockets = _listening(ours | {os.getpid()})
        names = {Path(f"/proc/{p}/comm").read_text().strip() for p in ours if _alive(p)}
    assert not ray.is_initialized()
    assert results == {0: 20, 2: 10} and errors == {1: "ValueError: boom 3"}
    assert sorted(messages) == sorted([(0, 1, None), (0, 2, None), (0, 1, None), (0, 2, None),
                                       (0, 3, None), (0, 1, None)])
    assert {"raylet", "gcs_server"} <= names  # what was looked at is Ray's
    assert sockets, "Ray's servers listen on TCP; none was found"
    wide = [(p, str(a)) for p, a in sockets if not _loopback(a)]
    assert not wide, f"Ray processes listening beyond loopback: {wide}"
    deadline = time.monotonic() + 15
    while [p for p in ours if _alive(p)] and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not [p for p in ours if _alive(p)], "Ray processes left after ray.shutdown()"


def _weights(path: Path) -> dict:
    import torch

    with zipfile.ZipFile(path) as z:
        return torch.load(io.BytesIO(z.read("policy.pth")), map_location="cpu")


TINY = ["--agents", "2", "--epochs", "2", "--steps-per-epoch", "64", "--tunnels", "basic",
        "--eval-episodes", "1"]


@pytest.mark.slow
@pytest.mark.ray
def test_training_on_ray_gives_the_local_checkpoints_bit_for_bit(tmp_path) -> None:
    import torch

    need_ray()
    from bee_sitl.learning.checkpoint import read_meta

    assert main(["train", "--out", str(tmp_path / "local"), *TINY]) == 0
    before = _descendants(os.getpid())  # multiprocessing's resource tracker stays: not Ray's
    assert main(["train", "--ray", "--out", str(tmp_path / "ray"), *TINY]) == 0  # starts Ray
    for a in range(2):
        mine, theirs = tmp_path / "local" / f"agent{a}", tmp_path / "ray" / f"agent{a}"
        x, y = _weights(mine / "last.zip"), _weights(theirs / "last.zip")
        assert x.keys() == y.keys() and all(torch.equal(x[k], y[k]) for k in x)
        assert read_meta(theirs / "last.zip")["seed"] == a  # agent i: 1000 * seed + i
        assert read_meta(theirs / "last.zip")["command"] == read_meta(mine / "last.zip")["command"]
        assert (theirs / "tb").is_dir() and (theirs / "best.zip").is_file()
    # resumed on Ray from last.zip: epoch 3 follows epoch 2, 64 steps on
    assert main(["train", "--ray", "--out", str(tmp_path / "ray"), *TINY[:2], "--epochs", "3",
                 *TINY[4:]]) == 0
    with (tmp_path / "ray" / "agent1" / "eval.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [(int(r["epoch"]), int(r["timesteps"])) for r in rows] == [(1, 64), (2, 128), (3, 192)]
    deadline = time.monotonic() + 15
    while [p for p in _descendants(os.getpid()) - before if _alive(p)] and \
            time.monotonic() < deadline:
        time.sleep(0.2)
    assert not [p for p in _descendants(os.getpid()) - before if _alive(p)]


@pytest.mark.slow
@pytest.mark.ray
def test_sigterm_stops_ray_and_its_tasks(tmp_path) -> None:
    need_ray()
    proc = subprocess.Popen(
        [sys.executable, "-m", "bee_sitl.cli", "train", "--ray", "local", "--out",
         str(tmp_path), "--agents", "2", "--epochs", "50", "--steps-per-epoch", "64",
         "--tunnels", "basic"], stderr=subprocess.PIPE, text=True)
    ours: set[int] = set()
    try:
        deadline = time.monotonic() + 90
        while not (tmp_path / "agent1" / "eval.csv").is_file() and time.monotonic() < deadline:
            time.sleep(0.2)
        ours = _descendants(proc.pid)
        assert len(ours) >= 4  # gcs_server, raylet, two workers training
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 130
        assert "interrupted" in proc.stderr.read()
        assert not _still_alive(ours)
    finally:
        _kill(proc, ours)


def _still_alive(pids: set[int], within: float = 15.0) -> list[int]:
    """The processes of ``pids`` still alive after waiting up to ``within`` s for them to end."""
    deadline = time.monotonic() + within
    while [p for p in pids if _alive(p)] and time.monotonic() < deadline:
        time.sleep(0.2)
    return [p for p in pids if _alive(p)]


def _kill(proc: subprocess.Popen, pids: set[int]) -> None:
    """Never leave one behind, even when the test fails."""
    proc.kill()
    proc.wait()
    for p in pids:
        with contextlib.suppress(OSError):
            os.kill(p, signal.SIGKILL)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_head_that_does_not_answer_is_one_line(tmp_path, capsys) -> None:
    need_ray()
    port = _free_port()
    assert main(["train", "--ray", f"127.0.0.1:{port}", "--out", str(tmp_path / "run")]) == 2
    assert capsys.readouterr().err.strip() == (
        f"bee-sitl train: error: --ray 127.0.0.1:{port}: no Ray head answers there; start one "
        "with `ray start --head --port PORT` (docs/cluster.md)")
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
@pytest.mark.ray
def test_joining_a_head_started_with_ray_start_leaves_it_running(tmp_path) -> None:
    """The cluster path: `ray start --head` (on loopback, as docs/cluster.md has it for one
    machine), `bee-sitl eval --ray HOST:PORT` joins it, and leaves it up when done."""
    import socket

    need_ray()
    from bee_sitl.learning.cluster import LOCAL_ONLY

    port = _free_port()
    head = subprocess.Popen(
        [str(Path(sys.executable).with_name("ray")), "start", "--head", "--block",
         "--disable-usage-stats", "--include-dashboard=false", "--node-ip-address=127.0.0.1",
         f"--port={port}", "--num-cpus=2"], env={**os.environ, LOCAL_ONLY[0]: LOCAL_ONLY[1]},
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    ours: set[int] = set()
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 1):
                break
            time.sleep(0.5)
        time.sleep(2)  # the raylet registers after the GCS listens
        rows = {}
        for extra in ([], ["--ray", f"127.0.0.1:{port}"]):
            out = tmp_path / f"rows{len(extra)}.csv"
            assert main(["eval", "--policy", "bee-law:centring", "--tunnel", "basic",
                         "--episodes", "2", "--csv", str(out), *extra]) == 0
            rows[len(extra)] = out.read_text()
        assert rows[0] == rows[2]
        ours = _descendants(head.pid)
        # joined, not started: the head's GCS and raylet still up (a worker process of the
        # head may come and go meanwhile, as Ray's pool prestarts and retires them)
        core = {p for p in ours if _command(p) in ("gcs_server", "raylet")}
        assert {_command(p) for p in core} == {"gcs_server", "raylet"}
        assert head.poll() is None and all(_alive(p) for p in core)
        assert not [(p, str(a)) for p, a in _listening(ours) if not _loopback(a)]
        head.send_signal(signal.SIGTERM)
        head.wait(timeout=60)
        assert not _still_alive(ours)
    finally:
        _kill(head, ours)
        current = Path("/tmp/ray/ray_current_cluster")  # `ray stop` would clear it: a stale
        with contextlib.suppress(OSError):  # address makes a later ray.init() wait minutes
            if current.read_text().strip() == f"127.0.0.1:{port}":
                current.unlink()


# ---- many checkpoints ---------------------------------------------------------------------

def _evals(tmp_path: Path, extra: list[str]) -> list[dict[str, str]]:
    from bee_sitl.learning.checkpoint import shipped_agents

    a, b = (str(p) for p in shipped_agents()[:2])
    out = tmp_path / f"many{len(extra)}.csv"
    assert main(["eval", "--policy", f"{a},bee-law:centring,{b}", "--tunnel", "basic,narrow",
                 "--episodes", "3", "--csv", str(out), *extra]) == 0
    with out.open() as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow
def test_many_checkpoints_give_the_rows_of_their_own_evals(tmp_path) -> None:
    import json

    from bee_sitl.learning.checkpoint import shipped_agents

    rows = _evals(tmp_path, ["--jobs", "2"])
    a = str(shipped_agents()[0])
    assert [(r["checkpoint"], r["tunnel"]) for r in rows] == [
        (p, t) for p in (a, "bee-law:centring", str(shipped_agents()[1]))
        for t in ("basic", "narrow")]
    single = tmp_path / "single"
    assert main(["eval", "--policy", a, "--tunnel", "basic,narrow", "--episodes", "3",
                 "--out", str(single)]) == 0
    summary = json.loads((single / "eval.json").read_text())["summary"]
    for r in rows[:2]:
        s = summary[r["tunnel"]]
        assert int(r["episodes"]) == 3
        for k in ("success_rate", "crash_rate", "out_of_bounds_rate", "timeout_rate",
                  "mean_progress"):
            assert float(r[k]) == round(s[k], 4), k
    assert all(sum(float(r[k]) for k in ("success_rate", "crash_rate", "out_of_bounds_rate",
                                         "timeout_rate")) == pytest.approx(1) for r in rows)


@pytest.mark.slow
@pytest.mark.ray
def test_many_checkpoints_on_ray_give_the_local_rows(tmp_path) -> None:
    need_ray()
    assert _evals(tmp_path, ["--ray", "local"]) == _evals(tmp_path, [])


def test_a_glob_that_matches_nothing_is_one_line(capsys, tmp_path) -> None:
    assert main(["eval", "--policy", f"{tmp_path}/*/best.zip", "--csv",
                 str(tmp_path / "x.csv")]) == 2
    assert capsys.readouterr().err.strip() == (
        f"bee-sitl eval: error: --policy {tmp_path}/*/best.zip: no checkpoint matches")


def test_policy_lists_keep_a_laws_parameters(tmp_path) -> None:
    from bee_sitl.learning.evaluate_many import expand_policies

    for name in ("b", "a"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "best.zip").touch()
    assert expand_policies(f"bee-law:centring,k=1,g=2, {tmp_path}/*/best.zip,x.zip") == [
        "bee-law:centring,k=1,g=2", f"{tmp_path}/a/best.zip", f"{tmp_path}/b/best.zip",
        "x.zip"]
