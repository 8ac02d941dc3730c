"""Zenoh messages as Foxglove channels: one conversion, used by the recorder and the live view.

``Converter.convert(key, payload, attachment)`` turns one Zenoh sample into the messages of
every channel it feeds, each a (topic, schema, encoded bytes, log time) ``Message``; the
recorder (``writer``) writes them to MCAP, the live view (``live``) logs them to foxglove-sdk
channels, so a recording and a live flight show exactly the same channels. Standard messages
are Foxglove's own protobuf types (``foxglove_schemas_protobuf``); ours are in ``schemas``.

Frames (docs/recording.md): Foxglove draws z up, our world is NED (z down). The root frame
``world`` is the tunnel in Foxglove's convention (x along the tunnel, y to port, z up); a fixed
transform puts ``ned``, the sim's own world frame, under it (180° about x); ``bee/<v>/body``
(FRD) hangs under ``ned`` at the vehicle's pose, and ``bee/<v>/camera`` (optical: x right,
y down, z forward, as Foxglove's images and calibrations expect) under the body. The tunnel's
scene entities and the pose are in ``ned``, so nothing is converted by hand twice.

Every message's log time (and MCAP publish time) is the **simulation time** of the frame or
message, in ns: a flight starts near 1970-01-01 in Foxglove's clock, and a lockstep flight
plays back at the speed it would have flown.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from bee_sitl.frames import FlowFrame, GapCounter
from bee_sitl.recording import schemas
from bee_sitl.recording.schemas import Schema

if TYPE_CHECKING:
    from google.protobuf.timestamp_pb2 import Timestamp

WORLD, NED = "world", "ned"
IMAGE_NAMES = ("magnitude", "direction_right", "direction_down")  # the observation's channels
FLOW_FULL_SCALE = 3.0  # |flow|/f (rad/s) drawn at full brightness in the colour picture
STATIC_PERIOD = 1.0  # s of sim time between re-sends of the scene and the calibration


@dataclass(frozen=True)
class Message:
    """One message on one Foxglove channel."""

    topic: str
    schema: Schema
    data: bytes
    log_time: int  # ns of simulation time
    sequence: int = 0


def quaternion(R: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (Shepperd's method), as Foxglove's Quaternion."""
    t = R[0, 0] + R[1, 1] + R[2, 2]
    if t > 0:
        s = 2.0 * math.sqrt(1.0 + t)
        q = ((R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, s / 4)
    elif R[0, 0] >= R[1, 1] and R[0, 0] >= R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = (s / 4, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s)
    elif R[1, 1] >= R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = ((R[0, 1] + R[1, 0]) / s, s / 4, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = ((R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, s / 4, (R[1, 0] - R[0, 1]) / s)
    return tuple(float(v) for v in q)  # type: ignore[return-value]


def euler_matrix(euler: np.ndarray) -> np.ndarray:
    """R_ned_from_body of ZYX Euler angles (roll, pitch, yaw), as the airframe reports them."""
    r, p, y = (float(a) for a in euler)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), \
        math.cos(y), math.sin(y)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


R_WORLD_FROM_NED = np.diag([1.0, -1.0, -1.0])  # 180° about x: z up, y to port


def colour_picture(obs: np.ndarray, full_scale: float = FLOW_FULL_SCALE) -> np.ndarray:
    """(H, W, 3) uint8: brightness = |flow| (full at ``full_scale``), hue = flow direction.

    Hue follows the image axes (u right, v down): red = rightward, yellow-green = down-right,
    cyan = leftward, violet = upward; no flow (sky) is black.
    """
    h = (np.arctan2(obs[2], obs[1]) / (2 * np.pi)) % 1.0 * 6.0
    v = np.clip(obs[0] / full_scale, 0.0, 1.0)
    i = np.floor(h).astype(np.int64) % 6
    f = h - np.floor(h)
    q, t, z = v * (1 - f), v * f, np.zeros_like(v)
    rgb = np.select([i[..., None] == k for k in range(6)],
                    [np.stack(c, -1) for c in ((v, t, z), (q, v, z), (z, v, t), (z, q, v),
                                               (t, z, v), (v, z, q))])
    return np.round(rgb * 255.0).astype(np.uint8)


class Converter:
    """Zenoh samples -> Foxglove messages; drops lockstep repeats, counts gaps per flow key.

    ``fov_deg`` is the camera's horizontal field of view (the frames carry only the size);
    ``warn`` hears, once per tunnel, that a tunnel's scene cannot be drawn.
    """

    def __init__(self, fov_deg: float | None = None,
                 warn: Callable[[str], None] | None = None) -> None:
        if fov_deg is None:
            from bee_sitl.camera import CameraConfig

            fov_deg = CameraConfig.fov_deg
        self.fov_deg = fov_deg
        self.warn = warn or (lambda text: print(text, file=sys.stderr, flush=True))
        self.gaps: dict[str, GapCounter] = {}
        self.repeats = 0
        self.malformed = 0
        self.ignored: dict[str, int] = {}
        self._tunnel: dict[str, str] = {}  # vehicle prefix -> tunnel name
        self._scene: dict[str, bytes | None] = {}  # vehicle prefix -> SceneUpdate bytes
        self._static: dict[str, tuple[float, tuple[int, int]]] = {}  # last re-send, size
        self._t: dict[str, float] = {}  # last sim time seen per prefix

    def convert(self, key: str, payload: bytes, attachment: bytes | None) -> list[Message]:
        """The messages one sample feeds; [] for a repeat, a malformed or an unknown sample."""
        prefix, _, kind = key.rpartition("/")
        try:
            if kind == "flow":
                return self._flow(key, prefix, payload, attachment)
            if kind in ("state", "command"):
                return self._json(prefix, kind, payload)
        except ValueError:
            self.malformed += 1
            return []
        self.ignored[key] = self.ignored.get(key, 0) + 1
        return []

    # ---- flow frames -------------------------------------------------------------------------
    def _flow(self, key: str, prefix: str, payload: bytes,
              attachment: bytes | None) -> list[Message]:
        f = FlowFrame.decode(payload, attachment or b"")
        gaps = self.gaps.setdefault(key, GapCounter())
        if gaps.last is not None and f.seq <= gaps.last:
            self.repeats += 1
            return []
        gaps.see(f.seq)
        self._t[prefix] = f.t
        out = frame_messages(prefix, f)
        size = (f.obs.shape[2], f.obs.shape[1])
        last = self._static.get(prefix)
        if last is None or last[1] != size or not 0 <= f.t - last[0] < STATIC_PERIOD:
            self._static[prefix] = (f.t, size)
            out += self._statics(prefix, f.seq, f.t, size)
        return out

    def _statics(self, prefix: str, seq: int, t: float, size: tuple[int, int]) -> list[Message]:
        """The camera calibration and the tunnel's scene, re-sent every STATIC_PERIOD so a
        viewer that joins late (or seeks in a file whose start was cut) still gets them."""
        from bee_sitl.recording.foxglove_scene import camera_calibration

        ns = _ns(t)
        cal = camera_calibration(size[0], size[1], self.fov_deg, f"{prefix}/camera", ns)
        out = [Message(f"{prefix}/camera/calibration", schemas.proto_schema(type(cal)),
                       cal.SerializeToString(), ns, seq)]
        scene = self._scene.get(prefix)
        if scene is not None:
            out.append(Message(f"{prefix}/tunnel", _scene_schema(), scene, ns, seq))
        return out

    # ---- state and command -------------------------------------------------------------------
    def _json(self, prefix: str, kind: str, payload: bytes) -> list[Message]:
        msg = schemas.clean_json(payload)
        t = msg.get("t")
        t = float(t) if isinstance(t, int | float) else self._t.get(prefix, 0.0)
        seq = msg.get("seq")
        seq = seq if isinstance(seq, int) and seq >= 0 else 0
        title = schemas.STATE_TYPE if kind == "state" else schemas.COMMAND_TYPE
        out = [Message(f"{prefix}/{kind}", schemas.json_schema(title), schemas.encode_json(msg),
                       _ns(t), seq)]
        name = msg.get("tunnel")
        if kind == "state" and isinstance(name, str) and self._tunnel.get(prefix) != name:
            self._tunnel[prefix] = name
            self._scene[prefix] = self._load_scene(name, _ns(t))
            if self._scene[prefix] is not None:
                out.append(Message(f"{prefix}/tunnel", _scene_schema(), self._scene[prefix],
                                   _ns(t), seq))
        return out

    def _load_scene(self, name: str, ns: int) -> bytes | None:
        import tunnels
        from bee_sitl.recording.foxglove_scene import scene_update

        try:
            tunnel = tunnels.load(name)
        except ValueError as exc:  # a tunnel file the sim had and we do not: no scene
            self.warn(f"foxglove: no scene for tunnel {name!r} ({exc})")
            return None
        return scene_update(tunnel, NED, ns).SerializeToString()


def _scene_schema() -> Schema:
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    return schemas.proto_schema(SceneUpdate)


def _ns(t: float) -> int:
    return max(0, round(t * 1e9))


def _stamp(ns: int) -> Timestamp:
    from google.protobuf.timestamp_pb2 import Timestamp

    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


def frame_messages(prefix: str, f: FlowFrame) -> list[Message]:
    """Everything one flow frame shows: the raw frame, its images, the pose, kinematics."""
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.Pose_pb2 import Pose
    from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

    from bee_sitl.camera import R_BODY_FROM_CAM

    ns, seq = _ns(f.t), f.seq
    obs = np.ascontiguousarray(f.obs, dtype="<f4")
    c, h, w = obs.shape
    body, camera = f"{prefix}/body", f"{prefix}/camera"
    flow_cls = schemas.flow_frame_class()
    raw = flow_cls(seq=seq, t=f.t, position=list(map(float, f.position)),
                   velocity=list(map(float, f.velocity)), euler=list(map(float, f.euler)),
                   channels=c, height=h, width=w, obs=obs.tobytes(),
                   source=f.source)
    out = [Message(f"{prefix}/flow", schemas.proto_schema(flow_cls), raw.SerializeToString(),
                   ns, seq)]

    def image(topic: str, data: np.ndarray, encoding: str, step: int) -> None:
        img = RawImage(timestamp=_stamp(ns), frame_id=camera, width=w, height=h,
                       encoding=encoding, step=step, data=data.tobytes())
        out.append(Message(topic, schemas.proto_schema(RawImage), img.SerializeToString(),
                           ns, seq))

    for k in range(c):
        name = IMAGE_NAMES[k] if c == len(IMAGE_NAMES) else f"channel_{k}"
        image(f"{prefix}/flow/{name}", obs[k], "32FC1", 4 * w)
    if c == len(IMAGE_NAMES):
        image(f"{prefix}/flow/colour", colour_picture(obs), "rgb8", 3 * w)

    def transform(parent: str, child: str, xyz, R: np.ndarray) -> FrameTransform:
        x, y, z, qw = quaternion(R)
        return FrameTransform(timestamp=_stamp(ns), parent_frame_id=parent, child_frame_id=child,
                              translation=Vector3(x=xyz[0], y=xyz[1], z=xyz[2]),
                              rotation=Quaternion(x=x, y=y, z=z, w=qw))

    R_body = euler_matrix(f.euler)
    p = [float(v) for v in f.position]
    tf = FrameTransforms(transforms=[transform(WORLD, NED, (0.0, 0.0, 0.0), R_WORLD_FROM_NED),
                                     transform(NED, body, p, R_body),
                                     transform(body, camera, (0.0, 0.0, 0.0), R_BODY_FROM_CAM)])
    out.append(Message(f"{prefix}/tf", schemas.proto_schema(FrameTransforms),
                       tf.SerializeToString(), ns, seq))
    pose = tf.transforms[1]
    pif = PoseInFrame(timestamp=_stamp(ns), frame_id=NED,
                      pose=Pose(position=pose.translation, orientation=pose.rotation))
    out.append(Message(f"{prefix}/pose", schemas.proto_schema(PoseInFrame),
                       pif.SerializeToString(), ns, seq))
    kin = {"seq": seq, "t": f.t, "speed": float(np.linalg.norm(f.velocity)),
           "height": -p[2], "yaw_deg": math.degrees(float(f.euler[2]))}
    out.append(Message(f"{prefix}/kinematics", schemas.json_schema(schemas.KINEMATICS_TYPE),
                       schemas.encode_json(kin), ns, seq))
    return out
