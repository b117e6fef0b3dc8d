"""Vision worker threads: capture → detection threads → deck poses at capture time; bench smoke run."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest

from companion.adapters.calibration import Calibration
from companion.adapters.camera import CameraSource, Frame
from companion.cli import main as cli
from companion.messages import VehicleState
from companion.pipeline.geometry import matrix_to_quat, rpy_to_matrix
from companion.schema.camera import CameraConfig
from companion.schema.vision import DEFAULT_PAD, VisionConfig
from companion.vision_worker import VehicleHistory, VisionWorker
from sitl.render import R_DOWN_CAM, Tag, camera_from_pad, render_pad

K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
TAGS = [Tag(t.id, t.size_m, t.x_m, t.y_m) for t in DEFAULT_PAD]


class _PacedSource(CameraSource):
    """Rendered frames at a fixed rate (a camera), then exhausted."""

    def __init__(self, frames, period_s):
        super().__init__()
        self.frames = list(frames)
        self.period_s = period_s
        self.i = 0

    def read(self):
        if self.i >= len(self.frames):
            self.exhausted = True
            return None
        time.sleep(self.period_s)
        f = self.frames[self.i]
        self.i += 1
        self.stats.frames += 1
        return f


class _ScriptedSource(CameraSource):
    """Frames handed to the capture thread only when the test releases them (no clock involved).

    :meth:`release` lets the capture thread read frames up to ``last`` and returns once it has come back for the
    next one — i.e. once every released frame is in the worker's mailbox, each replacing the one before (counted
    as dropped) if the detection thread has not taken it.  After the last frame the source is exhausted.
    """

    def __init__(self, frames):
        super().__init__()
        self.frames = list(frames)
        self._cond = threading.Condition()
        self._next = 0  # index of the next frame read() returns
        self._asking = -1  # index the capture thread asked for in its latest read() call
        self._allowed = 0  # frames [0, _allowed) may be returned
        self._closed = False

    def read(self):
        with self._cond:
            self._asking = self._next  # the capture thread is back: the frame before is in the mailbox
            self._cond.notify_all()
            self._cond.wait_for(lambda: self._next < self._allowed or self._closed or self._next >= len(self.frames))
            if self._closed or self._next >= len(self.frames):
                self.exhausted = True
                return None
            f = self.frames[self._next]
            self._next += 1
            self.stats.frames += 1
            return f

    def release(self, last: int, timeout_s: float = 120.0) -> None:
        with self._cond:
            self._allowed = last + 1
            self._cond.notify_all()
            assert self._cond.wait_for(lambda: self._asking > last, timeout_s)  # hang guard only

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()


def _rolling_vehicle():
    """Vehicle 3 m up rolling 0 → 0.2 rad over 1 s (telemetry every 50 ms); eight frames t = 0.12 … 0.88 s of a
    deck rolled 0.1 rad, each rendered with the vehicle attitude at its capture time."""
    history = VehicleHistory()
    for t in np.arange(0.0, 1.01, 0.05):
        q = matrix_to_quat(rpy_to_matrix(0.2 * t, 0.0, 0.0))
        history.append(VehicleState(float(t), (0.0, 0.0, -3.0), (0.0, 0.0, 0.0), attitude_q=tuple(q)))
    R_wp = rpy_to_matrix(DECK_ROLL_RAD, -0.05, 0.2)
    frames = []
    for k, t in enumerate(np.linspace(0.12, 0.88, 8)):
        R_wb = rpy_to_matrix(0.2 * t, 0.0, 0.0)
        R_cp, t_cp = camera_from_pad(R_wp, np.zeros(3), R_wb @ R_DOWN_CAM,
                                     np.array([0, 0, -3.0]) + R_wb @ np.array([0, 0, 0.1]))
        frames.append(Frame(float(t), k, render_pad(K, None, (640, 480), TAGS, R_cp, t_cp)))
    return history, frames


DECK_ROLL_RAD = 0.1


def _assert_deck_poses(results):
    assert results and all(r.deck is not None for r in results)
    for r in results:
        # A bundle of the four big tags 3 m away gives the roll to ~0.05 deg; 0.3 deg leaves room for noise, not
        # for a pose from the wrong tags (degrees off) or from the attitude at another time (0.2 rad/s · 0.1 s).
        assert abs(r.deck.roll_rad - DECK_ROLL_RAD) < np.radians(0.3), (r.seq, r.deck.roll_rad, r.deck.tag_ids)
        assert r.observation.t_s == r.t_capture_s


def test_worker_produces_deck_poses_with_the_attitude_at_capture_time():
    # Free-running threads: the camera paces frames at 30 ms; however many the detection thread drops (none on
    # an idle machine, several under load), every pose it produces is right.
    history, frames = _rolling_vehicle()
    results = []
    lock = threading.Lock()
    last_done = threading.Event()

    def on_result(r):
        with lock:
            results.append(r)
        if r.seq == frames[-1].seq:  # the last frame is never dropped: nothing comes after it
            last_done.set()

    worker = VisionWorker(_PacedSource(frames, 0.03), VisionConfig(), CameraConfig(),
                          Calibration(K, np.zeros(5), 640, 480), history, on_result)
    worker.start()
    assert last_done.wait(120.0)  # hang guard only
    worker.stop()
    assert worker.stats.frames_in == len(frames)
    assert worker.stats.frames_processed + worker.stats.dropped_frames == len(frames)
    assert worker.stats.errors == 0, worker.stats.last_error
    _assert_deck_poses(results)
    assert not worker.running


@pytest.mark.parametrize("dropped", [(), (4,), (1, 2, 4, 6), (3, 4, 5, 6)])
def test_worker_poses_stay_right_whichever_frames_are_dropped(dropped):
    # The detection thread is held in the result callback while the next frames are put in the mailbox, so
    # exactly the frames in `dropped` are replaced before it takes them.  Dropping frame 4 is what made this
    # worker's tracker, searching frame 5 in crops placed from frame 3's pose, return a pose from one small
    # tag seen at a decimation too coarse for it, degrees off the true roll.
    history, frames = _rolling_vehicle()
    source = _ScriptedSource(frames)
    kept = [k for k in range(len(frames)) if k not in dropped]
    results = []
    errors = []
    done = threading.Event()

    def on_result(r):
        results.append(r)
        try:
            i = kept.index(r.seq)
            if i + 1 < len(kept):
                source.release(kept[i + 1])  # the frames before kept[i + 1] arrive and are replaced meanwhile
            else:
                done.set()
        except BaseException as e:  # surface a failure here in the test thread
            errors.append(e)
            done.set()

    worker = VisionWorker(source, VisionConfig(), CameraConfig(), Calibration(K, np.zeros(5), 640, 480), history,
                          on_result)
    worker.start()
    try:
        source.release(kept[0])
        assert done.wait(120.0)  # hang guard only
    finally:
        source.close()
        worker.stop()
    assert not errors, errors
    assert [r.seq for r in results] == kept
    assert worker.stats.dropped_frames == len(dropped)
    assert worker.stats.errors == 0, worker.stats.last_error
    _assert_deck_poses(results)
    assert not worker.running


def test_history_interpolates_and_rejects_out_of_order():
    h = VehicleHistory()
    h.append(VehicleState(1.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    h.append(VehicleState(0.5, (9.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    h.append(VehicleState(2.0, (2.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    assert len(h) == 2
    assert np.allclose(h.at(1.5).position_ned_m, (1.0, 0, 0))


def test_bench_vision_smoke(capsys):
    assert cli(["bench", "vision", "--json", "--frames", "2", "--empty-frames", "1"]) == 0
    out = json.loads(capsys.readouterr().out)
    for name in ("apriltag3", "aruco"):
        d = out["detectors"][name]
        assert set(d) >= {"detection_rate", "tilt_err_deg", "false_positives", "full_frame_ms", "tracking_ms"}
        assert 0.0 <= d["detection_rate"] <= 1.0
        assert d["full_frame_ms"]["median"] > 0
