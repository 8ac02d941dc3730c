"""Recordings under attack: flipped bits, cut and padded files, NaN frames, full disks.

The property: whatever is done to a small valid recording, `read` returns a Recording or raises
one ValueError line; it never returns a frame, state or command that differs from what was
written, and never loses one without saying so (``cut``; ``damaged`` for a skipped record).
CI runs 150 seeded examples; set ``BEE_FUZZ_EXAMPLES=20000`` for a long, random run.
"""

from __future__ import annotations

import errno
import functools
import io
import json
import os
import signal
import struct
import subprocess
import sys
import tempfile
import time
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bee_sitl.cli import main
from bee_sitl.flight.launch import free_port
from bee_sitl.frames import FlowFrame, encode_json, zenoh_config
from bee_sitl.recording import writer
from bee_sitl.recording.reader import read
from bee_sitl.recording.writer import Recorder

pytestmark = pytest.mark.timeout(300)
N = 12  # frames: with 8 KiB chunks, about one frame (and its images) per chunk
EXAMPLES = int(os.environ.get("BEE_FUZZ_EXAMPLES", "0"))


def frame(k: int, obs: np.ndarray | None = None) -> FlowFrame:
    rng = np.random.default_rng(100 + k)
    return FlowFrame(seq=k, t=0.05 * k, position=rng.standard_normal(3),
                     velocity=rng.standard_normal(3), euler=rng.standard_normal(3) * 0.1,
                     obs=rng.standard_normal((3, 12, 16)).astype(np.float32)
                     if obs is None else obs)


def state(k: int) -> dict[str, Any]:
    f = frame(k)
    return {"seq": k, "t": f.t, "tunnel": "basic", "position": f.position.tolist(),
            "velocity": f.velocity.tolist(), "euler": f.euler.tolist()}


def command(k: int) -> dict[str, Any]:
    return {"seq": k, "t": 0.05 * k, "action": [0.25, -0.5]}


def write_run(rec: Recorder, fs: list[FlowFrame]) -> None:
    for f in fs:
        rec.write("bee/1/flow", *f.encode())
        rec.write("bee/1/state", encode_json(state(f.seq)), None)
        rec.write("bee/1/command", encode_json(command(f.seq)), None)


def small_recording(path: Path, fs: list[FlowFrame] | None = None) -> Path:
    """N frames, their states and commands, in 8 KiB chunks (many chunks, a small file)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(writer, "CHUNK_SIZE", 8 * 1024)
        rec = Recorder(path)
        write_run(rec, fs or [frame(k) for k in range(N)])
        rec.close()
    return path


def chunks(data: bytes) -> list[tuple[int, int, set[int], set[int]]]:
    """Each chunk: offset, length, the frame seqs and command seqs in it (parsed with the
    mcap library and struct, not with the reader under test)."""
    from mcap.data_stream import ReadDataStream
    from mcap.reader import make_reader
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    topics = {c.id: c.topic for c in make_reader(io.BytesIO(data)).get_summary().channels
              .values()}
    out, pos = [], 8
    while True:
        op, length = struct.unpack_from("<BQ", data, pos)
        if op == 0x0F:
            return out
        if op == 0x06:
            c = Chunk.read(ReadDataStream(io.BytesIO(data[pos + 9:pos + 9 + length])))
            ms = [m for m in breakup_chunk(c) if isinstance(m, Message)]
            out.append((pos, length, {m.sequence for m in ms if topics[m.channel_id]
                                      == "bee/1/flow"},
                        {json.loads(m.data)["seq"] for m in ms
                         if topics[m.channel_id] == "bee/1/command"}))
        pos += 9 + length


@functools.cache
def recorded() -> bytes:
    """The small recording's bytes (made once; a module-level cache, not a fixture, so that
    hypothesis does not print 100 kB with every example)."""
    with tempfile.TemporaryDirectory() as d:
        return small_recording(Path(d) / "run.mcap").read_bytes()


@pytest.fixture
def original() -> bytes:
    return recorded()


def assert_exact(r: Any) -> None:
    """Everything read is what was written, bit for bit."""
    for f in r.frames:
        w = frame(f.seq)
        assert f.obs.tobytes() == w.obs.tobytes() and f.t == w.t
        for a, b in ((f.position, w.position), (f.velocity, w.velocity), (f.euler, w.euler)):
            assert a.tobytes() == b.tobytes()
    for s in r.states:
        assert s == state(s["seq"])
    for c in r.commands:
        assert c == command(c["seq"])


def test_the_small_recording_reads_back_whole(original: bytes, tmp_path: Path) -> None:
    (tmp_path / "r.mcap").write_bytes(original)
    r = read(tmp_path / "r.mcap")
    assert r.cut is None and r.lost == 0
    assert [f.seq for f in r.frames] == list(range(N)) and len(r.commands) == N
    assert len(chunks(original)) >= 6  # the damage tests below need chunks to lose
    assert_exact(r)


def test_a_flipped_bit_costs_its_chunk_only(original: bytes, tmp_path: Path) -> None:
    cs = chunks(original)
    pos, length, lost_frames, lost_commands = cs[len(cs) // 2]
    assert lost_frames or lost_commands
    data = bytearray(original)
    data[pos + 9 + length - 100] ^= 0x04  # inside the compressed records
    (tmp_path / "r.mcap").write_bytes(data)
    r = read(tmp_path / "r.mcap")
    assert_exact(r)
    assert [f.seq for f in r.frames] == [k for k in range(N) if k not in lost_frames]
    assert [c["seq"] for c in r.commands] == [k for k in range(N) if k not in lost_commands]
    assert r.lost == len(lost_frames)
    assert len(r.damaged) == 1 and f"byte {pos}:" in r.damaged[0] and "CRC" in r.damaged[0]
    assert "1 damaged record(s) skipped" in r.cut


def test_a_damaged_length_resynchronises_at_the_next_chunk(original: bytes,
                                                           tmp_path: Path) -> None:
    cs = chunks(original)
    pos, _, lost_frames, lost_commands = cs[2]
    data = bytearray(original)
    data[pos + 3] ^= 0x01  # the chunk's length, 64 KiB longer: skipping by it would overrun
    (tmp_path / "r.mcap").write_bytes(data)
    r = read(tmp_path / "r.mcap")
    assert_exact(r)
    assert [f.seq for f in r.frames] == [k for k in range(N) if k not in lost_frames]
    assert [c["seq"] for c in r.commands] == [k for k in range(N) if k not in lost_commands]
    assert r.summary is not None  # read on to the recorder's summary after the last chunk
    assert len(r.damaged) == 1 and f"byte {pos}:" in r.damaged[0]


def test_a_damaged_first_chunk_keeps_the_channels_it_defined(original: bytes,
                                                             tmp_path: Path) -> None:
    pos, length, lost_frames, _ = chunks(original)[0]
    data = bytearray(original)
    data[pos + 9 + length // 2] ^= 0x80
    (tmp_path / "r.mcap").write_bytes(data)
    r = read(tmp_path / "r.mcap")  # the channels come from the summary, checked by its CRC
    assert_exact(r)
    assert [f.seq for f in r.frames] == [k for k in range(N) if k not in lost_frames]
    assert len(r.damaged) == 1


def mutate(data: bytes, ops: list[tuple[str, int, int]]) -> bytes:
    out = bytearray(data)
    for kind, where, what in ops:
        where %= max(1, len(out))
        if kind == "flip" and out:
            out[where] ^= 1 << (what % 8)
        elif kind == "cut":
            del out[where:]
        else:
            out[where:where] = bytes([what % 256]) * (1 + what % 7)
    return bytes(out)


OPS = st.lists(st.tuples(st.sampled_from(["flip", "flip", "cut", "insert"]),
                         st.integers(0, 1 << 20), st.integers(0, 255)), min_size=1, max_size=4)


@settings(max_examples=EXAMPLES or 150, derandomize=not EXAMPLES, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture,
                                 HealthCheck.too_slow])
@given(ops=OPS)
def test_read_never_returns_a_changed_frame(tmp_path: Path,
                                            ops: list[tuple[str, int, int]]) -> None:
    original = recorded()
    path = tmp_path / "fuzz.mcap"
    path.write_bytes(mutate(original, ops))
    try:
        r = read(path)
    except ValueError as exc:
        assert "\n" not in str(exc) and str(exc).startswith(str(path))
        return
    assert_exact(r)
    if (len(r.frames), len(r.states), len(r.commands)) != (N, N, N):
        assert r.cut, "messages went missing, and nothing was reported"
    if all(k == "flip" for k, *_ in ops) and r.cut:  # same length: nothing is cut short
        assert r.damaged


def test_the_crc_is_what_catches_a_flip(original: bytes) -> None:
    """The test above means something: the written chunks carry real CRCs."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk

    for pos, length, *_ in chunks(original):
        c = Chunk.read(ReadDataStream(io.BytesIO(original[pos + 9:pos + 9 + length])))
        import lz4.frame

        assert c.uncompressed_crc == zlib.crc32(lz4.frame.decompress(c.data)) != 0


def test_a_nan_frame_is_refused_by_analyse(tmp_path: Path,
                                           capsys: pytest.CaptureFixture) -> None:
    from bee_sitl.learning.checkpoint import shipped_agents

    fs = []
    for k in range(20):
        f = frame(k, obs=np.random.default_rng(k).standard_normal((3, 60, 80))
                  .astype(np.float32))
        f.position[2] = -1.5  # airborne
        if k == 17:
            f.obs[1, 30, 40] = np.nan
        fs.append(f)
    path = tmp_path / "run.mcap"
    rec = Recorder(path)
    with np.errstate(invalid="ignore"):  # the colour image of a NaN pixel: a cast warning
        write_run(rec, fs)
    rec.close()
    agent = str(shipped_agents()[0])
    code = main(["analyse", str(path), "--policy", agent, "--out", str(tmp_path / "fig"),
                 "--background", "1", "--jobs", "1", "--no-animation"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err == (f"bee-sitl analyse: error: {path}: frame 17 (seq 17) holds NaN; "
                   "the recording is corrupt")


class FullDisk(io.RawIOBase):
    """A file on a disk that fills up after ``room`` bytes: the write that crosses it stores
    what fits and raises ENOSPC, as write(2) does; so do all later writes."""

    def __init__(self, path: Path, room: int) -> None:
        self.fh, self.room = path.open("wb"), room

    def writable(self) -> bool:
        return True

    def tell(self) -> int:
        return self.fh.tell()

    def write(self, b: Any) -> int:
        b = bytes(b)
        n = min(len(b), self.room)
        if n:
            self.fh.write(b[:n])
            self.fh.flush()
            self.room -= n
            return n
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def close(self) -> None:
        self.fh.close()
        super().close()


def test_a_full_disk_stops_the_recording_and_leaves_a_readable_file(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    rec = Recorder(path, opener=lambda p: io.BufferedWriter(FullDisk(p, 2_000_000)))
    fs = [frame(k, obs=np.random.default_rng(k).standard_normal((3, 60, 80))
                .astype(np.float32)) for k in range(80)]
    write_run(rec, fs)  # about 5 MB: the disk fills a third of the way; no exception escapes
    assert rec.failed is not None and rec.failed.errno == errno.ENOSPC and rec.done.is_set()
    assert 10 < rec.frames < 60
    s = rec.close()
    assert sum(s["messages"].values()) < 3 * 80
    r = read(path)
    assert r.damaged == [] and "without its closing records" in r.cut
    assert len(r.frames) >= rec.frames - 3  # all but the open chunk's (about 2 frames)
    assert [f.seq for f in r.frames] == list(range(len(r.frames)))
    for f in r.frames:
        assert f.obs.tobytes() == fs[f.seq].obs.tobytes()


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_record_onto_a_full_disk_is_one_line_and_exit_3(tmp_path: Path) -> None:
    import zenoh

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(zenoh_config(listen=[endpoint]))
    pub = session.declare_publisher("bee/1/flow", reliability=zenoh.Reliability.RELIABLE)
    proc = subprocess.Popen([sys.executable, "-m", "bee_sitl.cli", "record", "--out",
                             "/dev/full", "--zenoh-connect", endpoint, "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while not pub.matching_status.matching:
            assert time.monotonic() < deadline, "the recorder never subscribed"
            time.sleep(0.05)
        for k in range(5):
            pub.put(frame(k).encode()[0], attachment=frame(k).encode()[1])
        code = proc.wait(20)  # it stops by itself: no Ctrl-C
        err = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
        pub.undeclare()
        session.close()
    lines = err.strip().splitlines()
    assert code == 3 and "Traceback" not in err
    assert lines[0].startswith("record: writing /dev/full failed after ")
    assert lines[0].endswith(" frames: [Errno 28] No space left on device; "
                             "the file so far is readable")
    assert lines[1].startswith("record: ") and len(lines) == 2


@pytest.mark.parametrize("key", ["", "bee//flow"])
def test_a_key_zenoh_refuses_is_one_line_and_exit_2(tmp_path: Path, key: str,
                                                    capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "run.mcap"
    assert main(["record", "--out", str(out), "--key", key, "--zenoh-connect",
                 f"tcp/127.0.0.1:{free_port()}", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(
        f"bee-sitl record: error: --key {key!r}: not a Zenoh key expression (")
    assert not out.exists()
