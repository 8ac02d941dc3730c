"""MCAP recording over a real Zenoh link: bit-identical frames, complete sequences, kill-safe."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bee_sitl.flight.launch import free_port
from bee_sitl.frames import FlowFrame, encode_json, zenoh_config
from bee_sitl.recording.reader import read, topic_counts

pytestmark = pytest.mark.timeout(120)


def frames(n: int, skip: tuple[int, ...] = ()) -> list[FlowFrame]:
    rng = np.random.default_rng(5)
    return [FlowFrame(seq=k, t=0.05 * k, position=rng.standard_normal(3),
                      velocity=rng.standard_normal(3), euler=rng.standard_normal(3),
                      obs=rng.standard_normal((3, 60, 80)).astype(np.float32))
            for k in range(n) if k not in skip]


class Publisher:
    """What the sim does: a listening Zenoh peer putting frames reliably with BLOCK."""

    def __init__(self) -> None:
        import zenoh

        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.session = zenoh.open(zenoh_config(listen=[self.endpoint]))
        self.flow = self.session.declare_publisher(
            "bee/t/flow", congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE)
        self.state = self.session.declare_publisher(
            "bee/t/state", congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE)

    def wait_for_subscriber(self, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        while not self.flow.matching_status.matching:
            assert time.monotonic() < deadline, "the recorder never subscribed"
            time.sleep(0.05)

    def put(self, fs: list[FlowFrame]) -> None:
        for f in fs:
            payload, att = f.encode()
            self.flow.put(payload, attachment=att)
            self.state.put(encode_json({
                "seq": f.seq, "t": f.t, "tunnel": "basic", "position": f.position.tolist(),
                "velocity": f.velocity.tolist(), "euler": f.euler.tolist()}))

    def close(self) -> None:
        self.flow.undeclare()
        self.state.undeclare()
        self.session.close()


def start_recorder(out: Path, endpoint: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "bee_sitl.cli", "record", "--out", str(out),
                             "--zenoh-connect", endpoint, "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


# The open chunk (writer.CHUNK_SIZE: about two flow frames) is all a live file does not show yet.
OPEN_CHUNK_FRAMES = 2


def wait_written(out: Path, n: int, timeout: float = 60.0) -> None:
    """Until the recorder's file shows all but the open chunk of ``n`` frames (each finished
    chunk is flushed as it closes; topic_counts reads the file as it grows), then half a
    second for those last few: what follows on the link was sent before the wait began and
    takes the recorder milliseconds. A fixed sleep from the last put instead fails on a busy
    machine: after 1 s the recorder had written 247 of 300 frames."""
    deadline, have = time.monotonic() + timeout, 0
    while have < n - OPEN_CHUNK_FRAMES:
        assert time.monotonic() < deadline, f"the recorder wrote {have} of {n} frames"
        time.sleep(0.05)
        # topic_counts lets lz4 fail on a chunk still being written (RuntimeError): count again
        with contextlib.suppress(RuntimeError):
            have = topic_counts(out).get("bee/t/flow", 0)
    time.sleep(0.5)


def test_frames_read_back_bit_identical_with_complete_sequence(tmp_path: Path) -> None:
    pub, out = Publisher(), tmp_path / "run.mcap"
    rec = start_recorder(out, pub.endpoint)
    try:
        pub.wait_for_subscriber()
        sent = frames(300)
        pub.put(sent)
        pub.put(sent[-1:])  # a lockstep re-send: recorded once
        wait_written(out, 300)
        rec.send_signal(signal.SIGTERM)
        assert rec.wait(30) == 0
        err = rec.stderr.read()
    finally:
        if rec.poll() is None:
            rec.kill()
        pub.close()
    assert "300 frames" in err and "0 frames lost" in err and "1 repeats dropped" in err
    r = read(out)
    assert r.cut is None and r.lost == 0
    assert [f.seq for f in r.frames] == list(range(300))
    for a, b in zip(sent, r.frames, strict=True):
        np.testing.assert_array_equal(a.obs, b.obs)
        np.testing.assert_array_equal(a.position, b.position)
        assert a.t == b.t
    assert len(r.states) == 301 and r.tunnel == "basic"
    assert r.summary["lost"] == {"bee/t/flow": 0}


def test_a_sequence_gap_is_counted_and_reported(tmp_path: Path) -> None:
    pub, out = Publisher(), tmp_path / "gap.mcap"
    rec = start_recorder(out, pub.endpoint)
    try:
        pub.wait_for_subscriber()
        pub.put(frames(50, skip=(10, 11, 30)))
        wait_written(out, 47)
        rec.send_signal(signal.SIGINT)
        code = rec.wait(30)
        err = rec.stderr.read()
    finally:
        if rec.poll() is None:
            rec.kill()
        pub.close()
    assert code == 1 and "3 frames lost (sequence gaps)" in err
    assert read(out).lost == 3


def test_a_killed_recorder_leaves_a_readable_file(tmp_path: Path) -> None:
    pub, out = Publisher(), tmp_path / "killed.mcap"
    rec = start_recorder(out, pub.endpoint)
    sent = frames(200)
    try:
        pub.wait_for_subscriber()
        pub.put(sent)
        wait_written(out, 200)
        rec.send_signal(signal.SIGKILL)
        rec.wait(10)
    finally:
        if rec.poll() is None:  # a failed wait: never leave the recorder running
            rec.kill()
            rec.wait()
        pub.close()
    r = read(out)
    assert r.cut is not None and "recorder killed" in r.cut
    # everything but the open chunk (256 KiB: at most 2 frames with their images) is there,
    # and exact
    assert 195 <= len(r.frames) <= 200
    for f in r.frames:
        np.testing.assert_array_equal(f.obs, sent[f.seq].obs)
    assert [f.seq for f in r.frames] == list(range(len(r.frames)))


def test_not_a_recording_is_one_clear_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not mcap at all")
    with pytest.raises(ValueError, match=r"bad\.mcap: not a readable MCAP recording"):
        read(bad)
    with pytest.raises(ValueError, match="no such recording"):
        read(tmp_path / "missing.mcap")
