"""The static Foxglove messages: the tunnel as a ``foxglove.SceneUpdate``, the camera's
``foxglove.CameraCalibration``.

The scene is drawn from the tunnel file the sim flew (``tunnels.load`` of the state's
``tunnel``), in the tunnel's own NED frame: walls and baffles are what the ray caster sees
(vertical pieces from the floor to ``wall_height``), columns are elliptic cylinders of their
own height, the floor is a thin slab under z = 0 and the goal a line across the tunnel.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from tunnels import Tunnel

if TYPE_CHECKING:
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.Color_pb2 import Color
    from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
    from foxglove_schemas_protobuf.Pose_pb2 import Pose
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from foxglove_schemas_protobuf.TriangleListPrimitive_pb2 import TriangleListPrimitive

WALL_THICKNESS = 0.05  # m, drawn; the ray caster's walls are infinitely thin
FLOOR_MARGIN = 1.0  # m of floor drawn beyond the walls' ends and sides


def _colour(r: float, g: float, b: float, a: float = 1.0) -> Color:
    from foxglove_schemas_protobuf.Color_pb2 import Color

    return Color(r=r, g=g, b=b, a=a)


WALL = (0.55, 0.62, 0.72, 0.55)
COLUMN = (0.85, 0.55, 0.25, 0.9)
BAFFLE = (0.65, 0.45, 0.75, 0.7)
FLOOR = (0.22, 0.24, 0.22, 1.0)
GOAL = (0.3, 0.85, 0.35, 1.0)


def _pose(x: float, y: float, z: float, yaw: float = 0.0) -> Pose:
    from foxglove_schemas_protobuf.Pose_pb2 import Pose
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

    return Pose(position=Vector3(x=x, y=y, z=z),
                orientation=Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))


def _box(a: np.ndarray, b: np.ndarray, height: float) -> CubePrimitive:
    """A wall piece from (x, y) a to b, standing on the floor (NED: its top at z = -height)."""
    from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

    d = b - a
    return CubePrimitive(pose=_pose(*(0.5 * (a + b)), -0.5 * height, math.atan2(d[1], d[0])),
                         size=Vector3(x=float(np.hypot(*d)), y=WALL_THICKNESS, z=height),
                         color=_colour(*WALL))


def _prism(poly: np.ndarray, height: float) -> TriangleListPrimitive:
    """A baffle: the polygon's sides from the floor to ``height`` and its top (a fan)."""
    from foxglove_schemas_protobuf.Point3_pb2 import Point3
    from foxglove_schemas_protobuf.TriangleListPrimitive_pb2 import TriangleListPrimitive

    pts: list[tuple[float, float, float]] = []
    n = len(poly)
    for i in range(n):
        (ax, ay), (bx, by) = poly[i, :2], poly[(i + 1) % n, :2]
        a0, b0, a1, b1 = (ax, ay, 0.0), (bx, by, 0.0), (ax, ay, -height), (bx, by, -height)
        pts += [a0, b0, b1, a0, b1, a1]
    for i in range(1, n - 1):
        pts += [(poly[0, 0], poly[0, 1], -height), (poly[i, 0], poly[i, 1], -height),
                (poly[i + 1, 0], poly[i + 1, 1], -height)]
    return TriangleListPrimitive(pose=_pose(0.0, 0.0, 0.0), color=_colour(*BAFFLE),
                                 points=[Point3(x=float(x), y=float(y), z=float(z))
                                         for x, y, z in pts])


def scene_update(tunnel: Tunnel, frame_id: str, ns: int) -> SceneUpdate:
    """Entities ``floor``, ``wall/port``, ``wall/starboard``, ``column/<k>``, ``baffle/<k>``,
    ``goal``, all in ``frame_id`` (the tunnel's NED frame), none expiring."""
    from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
    from foxglove_schemas_protobuf.CylinderPrimitive_pb2 import CylinderPrimitive
    from foxglove_schemas_protobuf.KeyValuePair_pb2 import KeyValuePair
    from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
    from foxglove_schemas_protobuf.Point3_pb2 import Point3
    from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
    from google.protobuf.timestamp_pb2 import Timestamp

    stamp = Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)

    def entity(id: str, name: str, **primitives) -> SceneEntity:
        return SceneEntity(timestamp=stamp, frame_id=frame_id, id=id, frame_locked=True,
                           metadata=[KeyValuePair(key="name", value=name),
                                     KeyValuePair(key="tunnel", value=tunnel.name)],
                           **primitives)

    h = float(tunnel.wall_height)
    x0 = min(float(tunnel.port[0, 0]), tunnel.bounds_x[0]) - FLOOR_MARGIN
    x1 = max(float(tunnel.port[-1, 0]), tunnel.bounds_x[1]) + FLOOR_MARGIN
    y0 = float(tunnel.port[:, 1].min()) - FLOOR_MARGIN
    y1 = float(tunnel.starboard[:, 1].max()) + FLOOR_MARGIN
    floor = CubePrimitive(pose=_pose(0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.01),
                          size=Vector3(x=x1 - x0, y=y1 - y0, z=0.02), color=_colour(*FLOOR))
    entities = [entity("floor", "floor", cubes=[floor])]
    for side, line in (("port", tunnel.port), ("starboard", tunnel.starboard)):
        entities.append(entity(f"wall/{side}", f"{side} wall",
                               cubes=[_box(line[i], line[i + 1], h)
                                      for i in range(len(line) - 1)]))
    for k, c in enumerate(tunnel.columns):
        cyl = CylinderPrimitive(pose=_pose(c.x, c.y, -0.5 * c.height),
                                size=Vector3(x=c.dx, y=c.dy, z=c.height),
                                bottom_scale=1.0, top_scale=1.0, color=_colour(*COLUMN))
        entities.append(entity(f"column/{k}", f"column {k}", cylinders=[cyl]))
    for k, poly in enumerate(tunnel.baffles):
        entities.append(entity(f"baffle/{k}", f"baffle {k}", triangles=[_prism(poly, h)]))
    gp, gs = (float(v) for v in tunnel.wall_y(tunnel.goal_x))
    goal = LinePrimitive(type=LinePrimitive.LINE_STRIP, pose=_pose(0.0, 0.0, 0.0),
                         thickness=0.06, color=_colour(*GOAL),
                         points=[Point3(x=tunnel.goal_x, y=gp, z=-0.02),
                                 Point3(x=tunnel.goal_x, y=gs, z=-0.02)])
    entities.append(entity("goal", "goal line", lines=[goal]))
    return SceneUpdate(entities=entities)


def camera_calibration(width: int, height: int, fov_deg: float, frame_id: str,
                       ns: int) -> CameraCalibration:
    """The pinhole model of ``bee_sitl.camera.FlowCamera``: no distortion, square pixels,
    f = W / (2 tan(fov/2)) from the horizontal field of view.

    The camera puts pixel k's centre at k + 0.5 - W/2 from the optical axis; Foxglove (as
    OpenCV and ROS) puts pixel centres at integer coordinates, so cx = (W - 1)/2 and
    cy = (H - 1)/2.
    """
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from google.protobuf.timestamp_pb2 import Timestamp

    f = width / (2.0 * math.tan(math.radians(fov_deg) / 2.0))
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    return CameraCalibration(
        timestamp=Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000),
        frame_id=frame_id, width=width, height=height, distortion_model="plumb_bob",
        D=[0.0] * 5, K=[f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0],
        R=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        P=[f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0])
