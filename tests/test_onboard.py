"""fly's reading of the world's state channel: a crash the world reports ends the flight."""

from __future__ import annotations

from bee_sitl.flight.onboard import _note_crash


def test_a_reported_crash_is_kept_and_the_rest_ignored() -> None:
    crashes: list[str] = []
    for payload in (b'{"seq": 1, "crashed": null}', b"not json", b"[1, 2]", b'{"crashed": ""}'):
        _note_crash(payload, crashes)
    assert crashes == []  # nothing crashed, and no bad message is taken for a crash
    _note_crash(b'{"seq": 9, "crashed": "column 0", "source": "pose-from"}', crashes)
    _note_crash(b'{"seq": 10, "crashed": "port wall"}', crashes)
    assert crashes == ["column 0"]  # the first one is what the flight ended on


class _Autopilot:
    """Answers COMMAND_LONG arming as a real ArduCopter does before its EKF is ready."""

    def __init__(self, refusals: int) -> None:
        self.refusals = refusals
        self.asked = 0

    def command(self, cmd: int, *params: float, wait: float = 5.0) -> int:
        self.asked += 1
        return 4 if self.asked <= self.refusals else 0  # MAV_RESULT_FAILED, then ACCEPTED


def _link(refusals: int):
    from pymavlink import mavutil

    from bee_sitl.flight.onboard import Link

    link = object.__new__(Link)  # no socket: only the arming logic is under test
    ap = _Autopilot(refusals)
    link.mavutil, link.command, link.pump = mavutil, ap.command, lambda: None
    link.statustext = ["Arm: Need Position Estimate"]
    return link, ap


def test_arming_is_retried_while_the_autopilot_refuses(capsys) -> None:
    link, ap = _link(refusals=3)
    link.arm(patience=5.0, retry=0.01)
    assert ap.asked == 4  # three refusals, then accepted
    assert capsys.readouterr().err.count("retrying") == 1  # said once, not per try


def test_arming_refused_for_too_long_ends_with_the_autopilots_reason() -> None:
    import pytest

    from bee_sitl.flight.onboard import FlyError

    link, _ = _link(refusals=10**6)
    with pytest.raises(FlyError, match=r"refused .* for 0\.05 s; the autopilot said: Arm: Need"):
        link.arm(patience=0.05, retry=0.01)


def test_fly_notes_flow_of_another_kind_than_the_policy_learnt_on(capsys) -> None:
    import numpy as np

    from bee_sitl.flight.onboard import _note_source
    from bee_sitl.frames import SOURCE_CODES, FlowFrame

    def frame(source: str) -> FlowFrame:
        z = np.zeros(3)
        return FlowFrame(0, 0.0, z, z, z, np.zeros((3, 2, 2), np.float32),
                         SOURCE_CODES[source])

    for trained, made, noted in [("geometric", "geometric", False), ("geometric", "image", True),
                                 ("geometric", "camera", True), ("image", "camera", False),
                                 ("image", "image", False), ("image", "geometric", True)]:
        _note_source(frame(made), trained)
        err = capsys.readouterr().err
        assert bool(err) is noted, (trained, made)
        if noted:
            assert f"trained on {trained} flow" in err and f"carry {made} flow" in err


def test_the_launcher_flies_the_camera_a_checkpoint_was_trained_on() -> None:
    """The sim's camera options from a checkpoint's stored camera parse back to that camera,
    estimator and all: a policy trained on DIS fast at 2× is not flown on the defaults."""
    import argparse
    from dataclasses import asdict

    from bee_sitl.camera import CameraConfig
    from bee_sitl.cli.options import add_camera_options, camera_from_args
    from bee_sitl.flight.procs import camera_args

    trained = CameraConfig(width=64, height=48, log_magnitude=True, source="image",
                           estimator={"method": "dis", "preset": "fast", "scale": 2,
                                      "patch_stride": 3, "iterations": 0})
    parser = argparse.ArgumentParser()
    add_camera_options(parser)
    args = parser.parse_args(camera_args(asdict(trained)))
    assert camera_from_args(args, CameraConfig()) == trained
