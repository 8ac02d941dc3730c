"""Frames for the camera node (``bee-sitl flow-node``): a live camera or a video, timed.

Why a module of its own: the two sources differ exactly where the flow depends on them, in
*when* a frame was taken. A video's frame time is its own timestamp (or its index over the
frame rate). A live camera's is its driver's timestamp (CAP_PROP_POS_MSEC: V4L2's buffer time,
taken at capture) while that advances with every frame, else the wall time it was read, whose
jitter would scale the flow through dt (``CameraSource``). A live camera is read by a thread
that keeps only the newest frame, so a slow estimator never works through a stale queue; each
frame it overwrites unread is counted as dropped, never lost silently.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

READ_FAILURES = 50  # consecutive failed reads of a live camera: it has stopped
STAMP_SLACK_S = 0.5  # a driver stamp may lead the read times by this much, not more
CLOSE_JOIN_S = 2.0  # s close() waits for the reader thread (it releases the camera if later)
IMAGE_SEQUENCE_FPS = 25.0  # what FFmpeg assumes of an image sequence that states none


@dataclass
class Captured:
    """One frame as read: the image, its frame time, when it was read, its source index."""

    image: np.ndarray
    t: float  # s: the video's timestamp, or a live camera's since its first frame
    wall: float  # time.monotonic() when read: latency counts from here
    index: int  # frames the source gave before this one (gaps are drops)
    dropped: int = 0  # frames the source had dropped when this one was taken


class VideoSource:
    """A video file or an image sequence (``frames/%04d.png``), read in order, none dropped."""

    def __init__(self, path: str, fps: float | None = None, realtime: bool = False) -> None:
        """``fps``: the frame rate (required in spirit for an image sequence, which has none);
        ``realtime``: hand frames out at that rate, as a camera would, not as fast as read."""
        import cv2

        self._cv2 = cv2
        sequence = "%" in path
        if not sequence and not Path(path).is_file():
            raise ValueError(f"--video {path}: no such file")
        self.cap = cv2.VideoCapture(path, cv2.CAP_ANY)
        try:
            self._open(path, fps, realtime)
        except BaseException:
            self.cap.release()  # a file refused here is not kept open
            raise

    def _open(self, path: str, fps: float | None, realtime: bool) -> None:
        """The rest of the constructor, once ``self.cap`` exists (released if this raises)."""
        cv2 = self._cv2
        sequence = "%" in path
        if not self.cap.isOpened():
            raise ValueError(f"--video {path}: OpenCV cannot open it (a video file, or an "
                             "image sequence such as frames/%04d.png)")
        own = float(self.cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.warning: str | None = None
        if fps is None and sequence:
            self.warning = (f"--video {path}: an image sequence states no frame rate; taking "
                            f"{IMAGE_SEQUENCE_FPS:g} frames/s (give --video-fps)")
            fps = IMAGE_SEQUENCE_FPS
        self.fixed = fps is not None  # times from index / fps, not the container's stamps
        self.fps = float(fps if fps is not None else own)
        if not (self.fps > 0.0 and math.isfinite(self.fps)):
            raise ValueError(f"--video {path}: no frame rate in the file; give --video-fps")
        self.description = f"video {path}"
        self.realtime = realtime
        self.index = -1
        self.dropped = 0  # a file waits for its reader: nothing is ever dropped
        self._last_t = -math.inf
        self._start: float | None = None
        first = self._grab()
        if first is None:
            raise ValueError(f"--video {path}: no frame in it")
        self._pending: Captured | None = first
        self.size = (first.image.shape[1], first.image.shape[0])

    def _grab(self) -> Captured | None:
        ok, image = self.cap.read()
        if not ok or image is None:
            return None
        self.index += 1
        t = self.index / self.fps
        if not self.fixed:
            stamp = self.cap.get(self._cv2.CAP_PROP_POS_MSEC) / 1000.0
            t = stamp if stamp > self._last_t else t  # a container without stamps: index/fps
        self._last_t = t
        return Captured(image, t, time.monotonic(), self.index)

    def read(self) -> Captured | None:
        """The next frame, or None at the end of the video."""
        frame, self._pending = self._pending, None
        if frame is None:
            frame = self._grab()
        if frame is None:
            return None
        if self.realtime:
            if self._start is None:
                self._start = time.monotonic() - frame.t
            time.sleep(max(0.0, self._start + frame.t - time.monotonic()))
        frame.wall = time.monotonic()
        return frame

    def close(self) -> None:
        self.cap.release()


class CameraSource:
    """A live camera (``cv2.VideoCapture(index)``) read by a thread; the newest frame wins.

    A frame's time is the driver's stamp (CAP_PROP_POS_MSEC) since the first frame's while the
    stamps advance monotonically (each later than the last, and never further ahead than the
    read times allow, ``STAMP_SLACK_S``): they are taken at capture, free of the reading's
    jitter. A driver that gives no stamps (0, -1), repeats one or leaps is timed by the wall
    time each frame was read from then on (the second frame decides for a driver without
    stamps), continuing from the last stamped time; ``clock`` says which is in use ("driver",
    or "read")."""

    def __init__(self, index: int, timeout: float = 10.0) -> None:
        import cv2

        self.cap = cv2.VideoCapture(index)
        if not self.cap.isOpened():
            self.cap.release()
            raise OSError(f"--camera {index}: OpenCV cannot open camera {index}")
        self._pos_msec = cv2.CAP_PROP_POS_MSEC
        self.description = f"camera {index}"
        self.fps = float(self.cap.get(cv2.CAP_PROP_FPS) or 0.0)  # what the driver claims
        self.warning: str | None = None
        self.dropped = 0  # frames overwritten before the node took them
        self.missed = 0  # frames the driver skipped, by the frame times against its rate
        self.failed = 0  # reads that gave no frame
        self.index = -1
        self.clock = "driver"  # until a stamp fails to advance: "read"
        self._cond = threading.Condition()
        self._latest: Captured | None = None
        self._stop = threading.Event()
        self._error: str | None = None
        self._last: tuple[float, float, float] | None = None  # (t, stamp, wall) of the last
        self._ended = False  # the reader thread has returned (under _cond)
        self._release_pending = False  # close() gave up waiting: the thread releases the camera
        self._thread = threading.Thread(target=self._run, name="camera", daemon=True)
        self._thread.start()
        with self._cond:
            self._cond.wait_for(lambda: self._latest is not None or self._error is not None,
                                timeout)
            first = self._latest
        if first is None:
            self.close()
            raise OSError(self._error or f"--camera {index}: no frame in {timeout:g} s")
        self.size = (first.image.shape[1], first.image.shape[0])

    def _frame_time(self, wall: float) -> float:
        """This frame's time since the first one: the driver's stamp while it advances, else
        the read time's advance (from the last frame's time, so t never jumps back)."""
        stamp = float(self.cap.get(self._pos_msec) or 0.0) / 1000.0
        if self._last is None:
            self._last = (0.0, stamp, wall)
            return 0.0
        t0, stamp0, wall0 = self._last
        if self.clock == "driver" and not (
                math.isfinite(stamp) and 0.0 < stamp - stamp0 <= wall - wall0 + STAMP_SLACK_S):
            self.clock = "read"  # not a clock to trust again: a stamp that failed once may again
        t = t0 + (stamp - stamp0 if self.clock == "driver" else wall - wall0)
        self._last = (t, stamp, wall)
        return t

    def _run(self) -> None:
        try:
            self._read()
        finally:
            with self._cond:
                self._ended = True
                if self._release_pending:
                    self.cap.release()  # close() did not wait this long

    def _read(self) -> None:
        failures = 0
        while not self._stop.is_set():
            ok, image = self.cap.read()
            wall = time.monotonic()
            if not ok or image is None:
                self.failed += 1
                failures += 1
                if failures >= READ_FAILURES:
                    with self._cond:
                        self._error = (f"{self.description}: {failures} reads in a row gave "
                                       "no frame (unplugged?)")
                        self._cond.notify_all()
                    return
                time.sleep(0.01)
                continue
            failures = 0
            before = self._last[0] if self._last is not None else None
            t = self._frame_time(wall)
            if before is not None and self.fps > 0.0:
                self.missed += max(0, round((t - before) * self.fps) - 1)
            with self._cond:
                self.index += 1
                if self._latest is not None:
                    self.dropped += 1  # the node never took the one before
                self._latest = Captured(image, t, wall, self.index)
                self._cond.notify_all()

    def read(self, timeout: float = 2.0) -> Captured:
        """The newest frame not yet taken (waits for one); OSError once the camera stopped."""
        with self._cond:
            self._cond.wait_for(lambda: self._latest is not None or self._error is not None,
                                timeout)
            frame, self._latest = self._latest, None
            if frame is not None:
                frame.dropped = self.dropped
        if frame is None:
            raise OSError(self._error or f"{self.description}: no frame for {timeout:g} s")
        return frame

    def close(self) -> None:
        """Stop the reader; the camera is released once it has ended (by the thread itself if
        a read outlasts ``CLOSE_JOIN_S``: never under a read in progress)."""
        self._stop.set()
        self._thread.join(CLOSE_JOIN_S)
        with self._cond:
            if self._ended:
                self.cap.release()
            else:
                self._release_pending = True
