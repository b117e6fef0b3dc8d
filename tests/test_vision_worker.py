"""Vision worker threads: capture → detection threads → deck poses at capture time; bench smoke run."""

from __future__ import annotations

import json
import threading
import time

import numpy as np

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


def test_worker_produces_deck_poses_with_the_attitude_at_capture_time():
    # Vehicle rolls 0 → 0.2 rad over 1 s; the frame at t renders with the attitude at t.
    history = VehicleHistory()
    for t in np.arange(0.0, 1.01, 0.05):
        q = matrix_to_quat(rpy_to_matrix(0.2 * t, 0.0, 0.0))
        history.append(VehicleState(float(t), (0.0, 0.0, -3.0), (0.0, 0.0, 0.0), attitude_q=tuple(q)))
    deck_roll = 0.1
    R_wp = rpy_to_matrix(deck_roll, -0.05, 0.2)
    frames = []
    for k, t in enumerate(np.linspace(0.12, 0.88, 8)):
        R_wb = rpy_to_matrix(0.2 * t, 0.0, 0.0)
        R_cp, t_cp = camera_from_pad(R_wp, np.zeros(3), R_wb @ R_DOWN_CAM,
                                     np.array([0, 0, -3.0]) + R_wb @ np.array([0, 0, 0.1]))
        frames.append(Frame(float(t), k, render_pad(K, None, (640, 480), TAGS, R_cp, t_cp)))
    results = []
    lock = threading.Lock()

    def on_result(r):
        with lock:
            results.append(r)

    worker = VisionWorker(_PacedSource(frames, 0.03), VisionConfig(), CameraConfig(),
                          Calibration(K, np.zeros(5), 640, 480), history, on_result)
    worker.start()
    deadline = time.monotonic() + 20.0
    while worker.stats.frames_processed + worker.stats.dropped_frames < len(frames) and time.monotonic() < deadline:
        time.sleep(0.02)
    worker.stop()
    assert worker.stats.frames_in == len(frames)
    assert worker.stats.frames_processed + worker.stats.dropped_frames == len(frames)
    assert worker.stats.errors == 0, worker.stats.last_error
    assert results and all(r.deck is not None for r in results)
    for r in results:
        assert abs(r.deck.roll_rad - deck_roll) < np.radians(0.3)
        assert r.observation.t_s == r.t_capture_s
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
