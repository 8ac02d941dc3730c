"""A recording as Foxglove reads it: decoded with Foxglove's own decoders and schemas only
(mcap-protobuf-support's DecoderFactory, jsonschema), every number derived by hand."""

from __future__ import annotations

import json
import math
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

import tunnels
from bee_sitl.frames import FLOW_HEADER, FlowFrame, encode_json
from bee_sitl.recording.foxglove import Converter
from bee_sitl.recording.reader import read
from bee_sitl.recording.writer import Recorder

T0 = 10.0  # s of sim time at frame 0
N = 30  # frames: 1.5 s of flight, so the scene and calibration go out twice (every 1 s)
W, H = 80, 60


def frame(k: int) -> FlowFrame:
    rng = np.random.default_rng(k)
    obs = rng.standard_normal((3, H, W)).astype(np.float32)
    # pixels with a colour derivable by hand (full scale 3 rad/s): rightward at full
    # brightness -> red; leftward at 0.6 rad/s -> cyan at 0.2 brightness (51); none -> black;
    # 60° (down-right) at full -> yellow
    obs[:, 0, 0], obs[:, 0, 1], obs[:, 0, 2] = (3.0, 1.0, 0.0), (0.6, -1.0, 0.0), (0, 0, 0)
    obs[:, 0, 3] = (3.0, 0.5, math.sqrt(3) / 2)
    euler = (0.0, 0.0, math.pi / 2) if k == 0 else (0.1, -0.2, 0.3 + 0.01 * k)
    return FlowFrame(seq=k, t=T0 + 0.05 * k, position=np.array([1.0 + 0.1 * k, 2.0, -1.5]),
                     velocity=np.array([3.0, 4.0, 0.0]), euler=np.array(euler), obs=obs)


def state(f: FlowFrame, tunnel: str = "basic") -> bytes:
    return encode_json({"seq": f.seq, "t": f.t, "tunnel": tunnel, "position": f.position.tolist(),
                        "velocity": f.velocity.tolist(), "euler": f.euler.tolist(),
                        "armed": True, "mode": "GUIDED", "phase": "flying", "crashed": None})


def record(path: Path, tunnel: str = "basic") -> Path:
    rec = Recorder(path)
    for k in range(N):
        f = frame(k)
        rec.write("bee/t/flow", *f.encode())
        if k == 5:
            rec.write("bee/t/flow", *f.encode())  # a lockstep re-send: recorded once
        rec.write("bee/t/state", state(f, tunnel), None)
        rec.write("bee/t/command", encode_json({"seq": k, "t": f.t, "action": [0.5, -0.25],
                                                "target": [1.0, 0.0]}), None)
    rec.close()
    return path


@pytest.fixture(scope="module")
def decoded(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """topic -> (schema name, message encoding, [(log_time, publish_time, decoded)])."""
    path = record(tmp_path_factory.mktemp("fox") / "run.mcap")
    protobuf = DecoderFactory()
    out: dict = {}
    with path.open("rb") as fh:
        for schema, channel, m in make_reader(fh).iter_messages(log_time_order=False):
            if channel.message_encoding == "protobuf":
                msg = protobuf.decoder_for(channel.message_encoding, schema)(m.data)
            else:
                assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
                msg = json.loads(m.data)
                jsonschema.validate(msg, json.loads(schema.data))  # every JSON message
            entry = out.setdefault(channel.topic, (schema.name, channel.message_encoding, []))
            entry[2].append((m.log_time, m.publish_time, msg))
    out["path"] = path
    return out


def test_the_channels_are_foxglove_ones(decoded: dict) -> None:
    got = {t: (v[0], v[1]) for t, v in decoded.items() if t != "path"}
    raw = ("foxglove.RawImage", "protobuf")
    assert got == {
        "bee/t/flow": ("bee_sitl.FlowFrame", "protobuf"),
        "bee/t/flow/magnitude": raw, "bee/t/flow/direction_right": raw,
        "bee/t/flow/direction_down": raw, "bee/t/flow/colour": raw,
        "bee/t/tf": ("foxglove.FrameTransforms", "protobuf"),
        "bee/t/pose": ("foxglove.PoseInFrame", "protobuf"),
        "bee/t/camera/calibration": ("foxglove.CameraCalibration", "protobuf"),
        "bee/t/tunnel": ("foxglove.SceneUpdate", "protobuf"),
        "bee/t/kinematics": ("bee_sitl.Kinematics", "json"),
        "bee/t/state": ("bee_sitl.State", "json"),
        "bee/t/command": ("bee_sitl.Command", "json"),
    }
    # one per frame (the repeat dropped). Calibration with frames 0 (t = 10 s) and 20 (11 s);
    # the scene when the first state names the tunnel (after frame 0) and with frame 20
    counts = {t: len(decoded[t][2]) for t in got}
    assert counts["bee/t/flow"] == counts["bee/t/state"] == counts["bee/t/command"] == N
    assert counts["bee/t/camera/calibration"] == 2 and counts["bee/t/tunnel"] == 2


def foxglove_datatypes(schema: dict, where: str = "") -> None:
    """What Foxglove's JSON-schema reader (packages/mcap-support/src/parseJsonSchema.ts)
    throws on: a property without one supported type, an array without typed ``items``."""
    assert schema.get("type") == "object", f"{where}: not an object"
    for name, f in schema["properties"].items():
        kind = f.get("type")
        if kind == "object":
            foxglove_datatypes(f, f"{where}.{name}")
        elif kind == "array":
            assert isinstance(f.get("items"), dict), f"{where}.{name}: array without items"
            assert f["items"].get("type") in ("boolean", "string", "number", "integer",
                                              "object"), f"{where}.{name}: item type"
        else:
            assert kind in ("boolean", "string", "number", "integer"), f"{where}.{name}: {kind}"


def test_every_json_schema_is_one_foxglove_reads() -> None:
    from bee_sitl.recording.schemas import COMMAND_SCHEMA, KINEMATICS_SCHEMA, STATE_SCHEMA

    for s in (STATE_SCHEMA, COMMAND_SCHEMA, KINEMATICS_SCHEMA):
        foxglove_datatypes(s, s["title"])
        jsonschema.Draft202012Validator.check_schema(s)
    with pytest.raises(AssertionError, match="position: array without items"):
        foxglove_datatypes({"type": "object", "properties": {"position": {"type": "array"}}})


def test_the_state_schema_takes_a_camera_nodes_state_without_a_tunnel() -> None:
    from bee_sitl.recording.schemas import STATE_SCHEMA

    pose = {"seq": 3, "t": 0.2, "position": [0.0, 0.0, 0.0], "velocity": [0.0, 0.0, 0.0],
            "euler": [0.0, 0.0, 0.0]}
    node = {**pose, "source": "flow-node", "input": "camera 0", "frame": 4, "dt": 0.05,
            "derotated": True, "rates": [0.0, 0.0, 0.5], "rates_from": "ATTITUDE",
            "dropped": 0, "skipped": 1}  # what flow_node publishes (rates None: cleaned out)
    jsonschema.validate(node, STATE_SCHEMA)
    jsonschema.validate({**pose, "tunnel": "basic", "source": "pose-from"}, STATE_SCHEMA)
    for world in (pose, {**pose, "source": "ardupilot"}):  # a world process names its tunnel
        with pytest.raises(jsonschema.ValidationError, match="'tunnel' is a required"):
            jsonschema.validate(world, STATE_SCHEMA)
    with pytest.raises(jsonschema.ValidationError, match="'camera' is not one of"):
        jsonschema.validate({**node, "tunnel": "basic", "source": "camera"}, STATE_SCHEMA)


def test_images_are_the_observation_exactly(decoded: dict) -> None:
    for c, name in enumerate(("magnitude", "direction_right", "direction_down")):
        msgs = decoded[f"bee/t/flow/{name}"][2]
        for k, (log_time, publish_time, img) in enumerate(msgs):
            f = frame(k)  # one image per frame: the repeat of frame 5 was not recorded
            assert (img.width, img.height, img.encoding, img.step) == (80, 60, "32FC1", 320)
            assert len(img.data) == 80 * 60 * 4 and img.frame_id == "bee/t/camera"
            np.testing.assert_array_equal(np.frombuffer(img.data, "<f4").reshape(60, 80),
                                          f.obs[c])
            assert log_time == publish_time == round(f.t * 1e9)
            assert img.timestamp.seconds * 10**9 + img.timestamp.nanos == log_time
            assert abs(log_time - (10 * 10**9 + 50_000_000 * k)) <= 1  # 10 s + 50 ms per frame
    col = decoded["bee/t/flow/colour"][2][0][2]
    assert (col.width, col.height, col.encoding, col.step, len(col.data)) == \
        (80, 60, "rgb8", 240, 80 * 60 * 3)
    rgb = np.frombuffer(col.data, np.uint8).reshape(60, 80, 3)
    assert rgb[0, :4].tolist() == [[255, 0, 0], [0, 51, 51], [0, 0, 0], [255, 255, 0]]


def rotate(q, v: np.ndarray) -> np.ndarray:
    """v rotated by the unit quaternion q (x, y, z, w): v + 2w(u×v) + 2u×(u×v)."""
    u = np.array([q.x, q.y, q.z])
    return v + 2 * q.w * np.cross(u, v) + 2 * np.cross(u, np.cross(u, v))


def test_transforms_put_ned_and_the_camera_where_they_are(decoded: dict) -> None:
    tf = decoded["bee/t/tf"][2][0][2].transforms
    assert [(t.parent_frame_id, t.child_frame_id) for t in tf] == \
        [("world", "ned"), ("ned", "bee/t/body"), ("bee/t/body", "bee/t/camera")]
    # world -> ned: 180° about x, quaternion (1, 0, 0, 0); body -> camera: the cyclic
    # permutation x_cam = y_body, y_cam = z_body, z_cam = x_body, i.e. 120° about (1,1,1)/√3,
    # quaternion (sin 60°/√3 each, cos 60°) = (0.5, 0.5, 0.5, 0.5)
    q = tf[0].rotation
    assert (q.x, q.y, q.z, q.w) == pytest.approx((1.0, 0.0, 0.0, 0.0))
    q = tf[2].rotation
    assert (q.x, q.y, q.z, q.w) == pytest.approx((0.5, 0.5, 0.5, 0.5))
    # frame 0: at NED (1, 2, -1.5) (1.5 m up), yawed 90° (facing starboard, +y). A point 1 m
    # in front of the camera is NED (1, 3, -1.5), so world (1, -3, 1.5).
    p = np.array([0.0, 0.0, 1.0])
    for t in reversed(tf):
        p = rotate(t.rotation, p) + np.array([t.translation.x, t.translation.y, t.translation.z])
    np.testing.assert_allclose(p, [1.0, -3.0, 1.5], atol=1e-12)


def test_the_body_rotation_is_the_zyx_euler_one(decoded: dict) -> None:
    def rx(a): return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)],
                                [0, math.sin(a), math.cos(a)]])
    def ry(a): return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0],
                                [-math.sin(a), 0, math.cos(a)]])
    def rz(a): return np.array([[math.cos(a), -math.sin(a), 0],
                                [math.sin(a), math.cos(a), 0], [0, 0, 1]])

    for k in (1, 7, 29):
        f = frame(k)
        R = rz(f.euler[2]) @ ry(f.euler[1]) @ rx(f.euler[0])
        q = decoded["bee/t/tf"][2][k][2].transforms[1].rotation
        np.testing.assert_allclose(np.stack([rotate(q, e) for e in np.eye(3)], 1), R,
                                   atol=1e-12)
        pose = decoded["bee/t/pose"][2][k][2]
        assert pose.frame_id == "ned"
        assert (pose.pose.position.x, pose.pose.position.y, pose.pose.position.z) == \
            pytest.approx(tuple(f.position))
        kin = decoded["bee/t/kinematics"][2][k][2]
        assert (kin["speed"], kin["height"]) == pytest.approx((5.0, 1.5))  # |(3, 4, 0)|, -z


def test_the_scene_is_the_tunnel(decoded: dict) -> None:
    basic = tunnels.load("basic")
    scene = decoded["bee/t/tunnel"][2][0][2]
    ids = [e.id for e in scene.entities]
    assert {e.frame_id for e in scene.entities} == {"ned"}
    assert len([i for i in ids if i.startswith("column/")]) == len(basic.columns) == 2
    assert {"floor", "wall/port", "wall/starboard", "goal"} <= set(ids)
    port = next(e for e in scene.entities if e.id == "wall/port")
    assert len(port.cubes) == len(basic.port) - 1
    # walls stand on the floor, 3 m high: their centre is 1.5 m up, z = -1.5 in NED
    assert {(c.size.z, c.pose.position.z) for c in port.cubes} == {(3.0, -1.5)}
    col = next(e for e in scene.entities if e.id == "column/0").cylinders[0]
    c0 = basic.columns[0]
    assert (col.pose.position.x, col.pose.position.y, col.size.x, col.size.y) == \
        (c0.x, c0.y, c0.dx, c0.dy)


def test_baffles_are_closed_prisms() -> None:
    from bee_sitl.recording.foxglove_scene import scene_update

    t = tunnels.load("baffles")
    baffles = [e for e in scene_update(t, "ned", 0).entities if e.id.startswith("baffle/")]
    assert len(baffles) == len(t.baffles) == 3
    # a triangle: 3 sides of 2 triangles + a top of 1, 3 points each
    assert [len(b.triangles[0].points) for b in baffles] == [21, 21, 21]


def test_camera_calibration_is_the_cameras_pinhole(decoded: dict) -> None:
    cal = decoded["bee/t/camera/calibration"][2][0][2]
    f = 40 / math.sqrt(3)  # W/2 / tan(120°/2) = 40 / √3 = 23.094 px
    assert (cal.width, cal.height, cal.frame_id) == (80, 60, "bee/t/camera")
    # pixel k's centre sits at k + 0.5 - W/2 from the axis: at integer pixel coordinates
    # (Foxglove, OpenCV) the principal point is (W - 1)/2, (H - 1)/2
    assert list(cal.K) == pytest.approx([f, 0, 39.5, 0, f, 29.5, 0, 0, 1])
    assert list(cal.P) == pytest.approx([f, 0, 39.5, 0, 0, f, 29.5, 0, 0, 0, 1, 0])


def test_the_analyser_reads_the_frames_back_bit_identical(decoded: dict) -> None:
    r = read(decoded["path"])
    assert r.cut is None and r.lost == 0 and r.tunnel == "basic"
    assert [f.seq for f in r.frames] == list(range(N))
    for f in r.frames:
        g = frame(f.seq)
        np.testing.assert_array_equal(f.obs, g.obs)
        np.testing.assert_array_equal(f.euler, g.euler)
        assert f.t == g.t
    assert len(r.states) == len(r.commands) == N and "crashed" not in r.states[0]  # null
    assert r.commands[3] == {"seq": 3, "t": T0 + 0.15, "action": [0.5, -0.25],
                             "target": [1.0, 0.0]}
    assert r.summary["repeats_dropped"] == 1 and r.summary["lost"] == {"bee/t/flow": 0}
    assert r.summary["channels"]["bee/t/flow/colour"] == N


def test_an_unknown_tunnel_gives_no_scene_and_one_warning() -> None:
    warned: list[str] = []
    c = Converter(warn=warned.append)
    f = frame(0)
    out = c.convert("bee/t/state", state(f, "no-such-tunnel"), None)
    out += c.convert("bee/t/state", state(frame(1), "no-such-tunnel"), None)
    assert [m.topic for m in out] == ["bee/t/state", "bee/t/state"]
    assert len(warned) == 1 and "no scene for tunnel 'no-such-tunnel'" in warned[0]
    assert c.convert("bee/t/flow", b"\0" * 8, b"short") == [] and c.malformed == 1


def test_a_v1_recording_still_reads(tmp_path: Path) -> None:
    """The format before the Foxglove channels: header + payload in one custom-encoded message."""
    from mcap.writer import Writer

    path = tmp_path / "v1.mcap"
    with path.open("wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="bee-sitl")
        flow = w.register_channel("bee/1/flow", "bee-sitl-flow-v1", w.register_schema(
            "bee_sitl.FlowFrame", "bee-sitl-flow-v1", b"v1 layout"))
        st = w.register_channel("bee/1/state", "json", w.register_schema(
            "bee_sitl.State", "jsonschema", b'{"type":"object"}'))
        cmd = w.register_channel("bee/1/command", "json", w.register_schema(
            "bee_sitl.Command", "jsonschema", b'{"type":"object"}'))
        for k in (0, 1, 3):  # frame 2 lost
            payload, att = frame(k).encode()
            w.add_message(flow, log_time=k, data=att + payload, publish_time=k, sequence=k)
            w.add_message(st, log_time=k, data=encode_json({"seq": k, "tunnel": "three"}),
                          publish_time=k)
            w.add_message(cmd, log_time=k, data=encode_json({"seq": k, "action": [0, 0]}),
                          publish_time=k)
        w.finish()
    assert FLOW_HEADER.size == 104
    r = read(path)
    assert [f.seq for f in r.frames] == [0, 1, 3] and r.lost == 1 and r.tunnel == "three"
    np.testing.assert_array_equal(r.frames[2].obs, frame(3).obs)
    assert len(r.commands) == 3 and r.cut is None


def _strings(value: object) -> list[str]:
    if isinstance(value, dict):
        return [s for k, v in value.items() for s in (*_strings(k), *_strings(v))]
    if isinstance(value, list):
        return [s for v in value for s in _strings(v)]
    return [value] if isinstance(value, str) else []


def test_the_layout_file_shows_channels_that_exist() -> None:
    from bee_sitl.recording.layout import layout

    doc = Path(__file__).resolve().parents[1] / "docs" / "foxglove-layout.json"
    assert json.loads(doc.read_text()) == layout("1"), \
        "docs/foxglove-layout.json is stale: python -m bee_sitl.recording.layout"
    c = Converter()
    f = frame(0)
    topics = {m.topic for key, payload, att in (("bee/1/flow", *f.encode()),
                                                ("bee/1/state", state(f), None),
                                                ("bee/1/command", encode_json(
                                                    {"seq": 0, "t": f.t, "action": [0, 0]}),
                                                 None))
              for m in c.convert(key, payload, att)}
    named = {s.split(".")[0] for s in _strings(layout("1")) if s.startswith("bee/1/")}
    frames = {"bee/1/body"}  # the 3D panel follows a frame, not a topic
    # 4 images, the scene, the pose, the calibration, kinematics and command
    assert named - frames <= topics and len(named - frames) == 9, sorted(named)
    tree = json.dumps(layout("1")["layout"])
    assert all(f'"{panel}"' in tree for panel in layout("1")["configById"])


def test_the_preview_figure_draws_from_the_decoded_file(decoded: dict, tmp_path: Path) -> None:
    from bee_sitl.recording.preview import decode, draw

    d = decode(decoded["path"])
    assert len(d["bee/t/pose"]) == N and d["bee/t/pose"][0][0] == pytest.approx(T0)
    out = draw(decoded["path"], tmp_path / "view.png", vehicle="t")
    assert out.stat().st_size > 20_000


def test_the_flow_source_survives_the_recording(tmp_path: Path) -> None:
    """A frame of estimated flow (source 1, image; 2, a camera node) reads back as such; the
    protobuf field is new, so a geometric frame (0) is the default and old files read as it."""
    rec = Recorder(tmp_path / "src.mcap")
    sources = [0, 1, 2]
    for k, src in enumerate(sources):
        f = frame(k)
        f.source = src
        rec.write("bee/t/flow", *f.encode())
        rec.write("bee/t/state", state(f), None)
    rec.close()
    frames_read = read(tmp_path / "src.mcap").frames
    assert [f.source for f in frames_read] == sources
    assert [f.source_name for f in frames_read] == ["geometric", "image", "camera"]
