"""The Foxglove layout for a flight: ``docs/foxglove-layout.json`` is ``layout("1")``.

In the layout format Foxglove exports and imports (and Lichtblick reads): ``configById`` (one
panel config per id ``Type!name``), the ``layout`` tree of row/column splits, global variables
and user scripts. The panels' configs are built with foxglove-sdk's own layout types
(``foxglove.layouts``), so their keys are Foxglove's.

The 3D panel follows ``bee/<v>/body`` by position only: the body frame is FRD (z down), so
following its whole pose would turn the world upside down; the view stays upright in
``world`` (z up) and centred on the vehicle, seen from behind (``thetaOffset`` 90°: Foxglove
puts its camera at (-sin θ, -cos θ) around the target, i.e. on the -x side) and 55° from above.

    python -m bee_sitl.recording.layout [--vehicle 1] docs/foxglove-layout.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from bee_sitl.frames import DEFAULT_VEHICLE


def _config(panel: Any) -> dict[str, Any]:
    return json.loads(panel.to_json())["config"]


def layout(vehicle: str = DEFAULT_VEHICLE) -> dict[str, Any]:
    """The layout of vehicle ``vehicle``'s channels (topics ``bee/<vehicle>/...``)."""
    import foxglove.layouts as fl

    v = f"bee/{vehicle}"
    three = fl.ThreeDeePanel(config=fl.ThreeDeeConfig(
        follow_tf=f"{v}/body", follow_mode="follow-position",
        camera_state=fl.ThreeDeeCameraState(
            distance=12.0, perspective=True, phi=55.0, theta_offset=90.0, fovy=45.0,
            target=(0.0, 0.0, 0.0), target_offset=(0.0, 0.0, 0.0),
            target_orientation=(0.0, 0.0, 0.0, 1.0), near=0.05, far=500.0),
        scene=fl.BaseRendererSceneSettings(
            background_color="#15151a",
            transforms=fl.BaseRendererTransforms(show_label=True, axis_size=0.4)),
        topics={
            f"{v}/tunnel": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
            f"{v}/pose": fl.BaseRendererPoseTopicSettings(visible=True, type="arrow",
                                                          color="#ffd24a"),
            f"{v}/camera/calibration": fl.BaseRendererCameraTopicSettings(visible=True,
                                                                          distance=1.0),
        },
        layers={"grid": fl.BaseRendererGridLayerSettings(
            visible=True, instance_id="grid", label="Grid", frame_id="world", size=40.0,
            divisions=40, color="#ffffff30")}))

    def image(name: str, lo: float | None = None, hi: float | None = None) -> dict[str, Any]:
        return _config(fl.ImagePanel(config=fl.ImageConfig(image_mode=fl.ImageModeConfig(
            image_topic=f"{v}/flow/{name}", min_value=lo, max_value=hi))))

    def plot(*series: tuple[str, str]) -> dict[str, Any]:
        return _config(fl.PlotPanel(config=fl.PlotConfig(
            paths=[fl.PlotSeries(value=path, label=label, enabled=True,
                                 timestamp_method="receiveTime") for path, label in series],
            show_legend=True, legend_display="floating", show_x_axis_labels=True,
            show_y_axis_labels=True, is_synced=True, x_axis_val="timestamp")))

    panels = {
        "3D!tunnel": _config(three),
        "Image!colour": image("colour"),
        "Image!magnitude": image("magnitude", 0.0, 3.0),
        "Image!direction_right": image("direction_right", -1.0, 1.0),
        "Image!direction_down": image("direction_down", -1.0, 1.0),
        "Plot!speed": plot((f"{v}/kinematics.speed", "speed, m/s")),
        "Plot!height": plot((f"{v}/kinematics.height", "height, m")),
        "Plot!action": plot((f"{v}/command.action[0]", "action[0], forward"),
                            (f"{v}/command.action[1]", "action[1], lateral")),
    }

    def split(direction: str, first: Any, second: Any, percent: float) -> dict[str, Any]:
        return {"direction": direction, "first": first, "second": second,
                "splitPercentage": percent}

    images = split("column", split("row", "Image!colour", "Image!magnitude", 50),
                   split("row", "Image!direction_right", "Image!direction_down", 50), 50)
    plots = split("row", "Plot!speed", split("row", "Plot!height", "Plot!action", 40), 30)
    return {"configById": panels, "globalVariables": {}, "userNodes": {},
            "playbackConfig": {"speed": 1.0},
            "layout": split("column", split("row", "3D!tunnel", images, 55), plots, 66)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bee_sitl.recording.layout",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("out", nargs="?", default="docs/foxglove-layout.json")
    ap.add_argument("--vehicle", default=DEFAULT_VEHICLE)
    args = ap.parse_args(argv)
    Path(args.out).write_text(json.dumps(layout(args.vehicle), indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
