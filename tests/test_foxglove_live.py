"""`bee-sitl view` live: a Zenoh publisher on loopback, the view's machinery in-process, and a
test client speaking Foxglove's WebSocket protocol (foxglove-sdk's subprotocol) with the
`websockets` package: advertise, subscribe, message data decoded with Foxglove's decoders."""

from __future__ import annotations

import base64
import json
import struct
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory
from websockets.sync.client import connect

from bee_sitl.flight.launch import free_port
from bee_sitl.frames import FlowFrame, encode_json, zenoh_config
from bee_sitl.recording.live import View, ViewConfig
from bee_sitl.recording.writer import Recorder

pytestmark = pytest.mark.timeout(60)
SUBPROTOCOL = "foxglove.sdk.v1"  # what foxglove-sdk's server accepts (its handshake.rs)


def frame(k: int) -> FlowFrame:
    obs = np.random.default_rng(k).standard_normal((3, 60, 80)).astype(np.float32)
    return FlowFrame(seq=k, t=2.0 + 0.05 * k, position=np.array([0.1 * k, 0.0, -1.5]),
                     velocity=np.array([1.0, 0.0, 0.0]), euler=np.zeros(3), obs=obs)


def state(k: int) -> bytes:
    f = frame(k)
    return encode_json({"seq": k, "t": f.t, "tunnel": "basic", "position": f.position.tolist(),
                        "velocity": f.velocity.tolist(), "euler": f.euler.tolist()})


def command(k: int) -> bytes:
    return encode_json({"seq": k, "t": frame(k).t, "action": [0.1, 0.0]})


class Publisher:
    """What the sim does: a listening Zenoh peer putting frames reliably with BLOCK."""

    def __init__(self) -> None:
        import zenoh

        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.session = zenoh.open(zenoh_config(listen=[self.endpoint]))
        kw = {"congestion_control": zenoh.CongestionControl.BLOCK,
              "reliability": zenoh.Reliability.RELIABLE}
        self.pubs = {k: self.session.declare_publisher(f"bee/t/{k}", **kw)
                     for k in ("flow", "state", "command")}

    def wait_for_subscriber(self, timeout: float = 20.0) -> None:
        deadline = time.monotonic() + timeout
        while not self.pubs["flow"].matching_status.matching:
            assert time.monotonic() < deadline, "the view never subscribed"
            time.sleep(0.05)

    def put(self, k: int) -> None:
        payload, att = frame(k).encode()
        self.pubs["flow"].put(payload, attachment=att)
        self.pubs["state"].put(state(k))
        self.pubs["command"].put(command(k))

    def close(self) -> None:
        for p in self.pubs.values():
            p.undeclare()
        self.session.close()


def recorded_channels(tmp: Path) -> set[tuple[str, str, str]]:
    """(topic, schema name, encoding) of a recording of the same samples."""
    from mcap.reader import make_reader

    rec = Recorder(tmp / "same.mcap")
    for k in range(3):
        rec.write("bee/t/flow", *frame(k).encode())
        rec.write("bee/t/state", state(k), None)
        rec.write("bee/t/command", command(k), None)
    rec.close()
    with (tmp / "same.mcap").open("rb") as fh:
        s = make_reader(fh).get_summary()
    return {(c.topic, s.schemas[c.schema_id].name, c.message_encoding)
            for c in s.channels.values()}


def test_a_live_flight_reaches_a_foxglove_client(tmp_path: Path) -> None:
    pub = Publisher()
    view = None
    try:
        view = View(ViewConfig(port=0, key="bee/t/**", zenoh_connect=(pub.endpoint,)))
        pub.wait_for_subscriber()
        pub.put(0)  # the channels come into being with the first frame, state and command
        deadline = time.monotonic() + 10
        while len(view.live.channels) < 12:
            assert time.monotonic() < deadline, sorted(view.live.channels)
            time.sleep(0.02)
        with connect(f"ws://127.0.0.1:{view.port}", subprotocols=[SUBPROTOCOL],
                     open_timeout=5, max_size=None) as ws:
            assert ws.subprotocol == SUBPROTOCOL
            info = json.loads(ws.recv(timeout=5))
            assert info["op"] == "serverInfo" and "time" in info["capabilities"]
            channels: dict[int, dict] = {}
            while len(channels) < 12:
                msg = json.loads(ws.recv(timeout=5))
                if msg["op"] == "advertise":
                    channels.update({c["id"]: c for c in msg["channels"]})
            # the live channels are the recording's, one for one
            assert {(c["topic"], c["schemaName"], c["encoding"]) for c in channels.values()} \
                == recorded_channels(tmp_path)
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 100 + cid, "channelId": cid} for cid in channels]}))
            time.sleep(0.3)  # the server handles the subscription before the next frames
            for k in (1, 2):
                pub.put(k)
            got: dict[str, list[tuple[int, bytes]]] = {}
            times: list[int] = []
            deadline = time.monotonic() + 10
            while len(got.get("bee/t/flow", [])) < 2 or len(got.get("bee/t/command", [])) < 2:
                assert time.monotonic() < deadline, sorted(got)
                data = ws.recv(timeout=5)
                if isinstance(data, str):
                    continue
                if data[0] == 2:  # time: the sim's clock
                    times.append(struct.unpack_from("<Q", data, 1)[0])
                    continue
                assert data[0] == 1  # message data: opcode, subscription id, log time, payload
                sub, log_time = struct.unpack_from("<IQ", data, 1)
                got.setdefault(channels[sub - 100]["topic"], []).append((log_time, data[13:]))
    finally:
        if view is not None:
            view.close()
        pub.close()

    by_topic = {c["topic"]: c for c in channels.values()}

    def decoder(topic: str):
        c = by_topic[topic]
        assert c["schemaEncoding"] == "protobuf"  # schema: a base64 FileDescriptorSet
        return DecoderFactory().decoder_for(c["encoding"], Schema(
            id=c["id"], name=c["schemaName"], encoding="protobuf",
            data=base64.b64decode(c["schema"])))

    (t1, _), (t2, raw2) = got["bee/t/flow"][:2]
    f2 = decoder("bee/t/flow")(raw2)
    assert (f2.seq, f2.channels, f2.height, f2.width) == (2, 3, 60, 80)
    np.testing.assert_array_equal(np.frombuffer(f2.obs, "<f4").reshape(3, 60, 80),
                                  frame(2).obs)
    assert (t1, t2) == (round(2.05e9), round(2.1e9))  # log time = sim time, ns
    assert round(2.1e9) in times
    img = decoder("bee/t/flow/magnitude")(got["bee/t/flow/magnitude"][-1][1])
    assert (img.width, img.height, img.encoding, img.step) == (80, 60, "32FC1", 320)
    np.testing.assert_array_equal(np.frombuffer(img.data, "<f4").reshape(60, 80),
                                  frame(2).obs[0])
    assert json.loads(got["bee/t/command"][-1][1]) == {"seq": 2, "t": 2.1, "action": [0.1, 0.0]}


def test_view_command_serves_and_stops(capsys: pytest.CaptureFixture) -> None:
    from bee_sitl.cli import main

    pub = Publisher()
    try:
        code = main(["view", "--port", "0", "--duration", "0.5", "--zenoh-connect",
                     pub.endpoint, "--quiet"])
    finally:
        pub.close()
    err = capsys.readouterr().err
    assert code == 0 and "view: ws://127.0.0.1:" in err and "view: 0 frames, 0 lost" in err


def test_a_taken_port_is_one_clear_error() -> None:
    from bee_sitl.recording.live import LiveServer

    first = LiveServer(0)
    try:
        with pytest.raises(OSError, match=rf"127\.0\.0\.1:{first.port}: .*--port"):
            LiveServer(first.port)
    finally:
        first.close()
