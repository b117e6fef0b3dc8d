"""Vision worker threads: camera capture → tag detection → pad pose → deck pose in NED, off the control loop.

Threads (all daemon threads, stopped by :meth:`VisionWorker.stop`):

- one capture thread reads the :class:`companion.adapters.camera.CameraSource` into a one-slot "latest frame"
  mailbox; a frame not yet taken when the next arrives is replaced and counted in ``stats.dropped_frames``
  (the detectors always work on the newest frame, never on a backlog);
- ``vision.worker_threads`` detection threads.  Each creates its own detector object once, at thread start, and
  keeps it for the thread's life (pupil-apriltags crashes when Detector objects are created and destroyed
  repeatedly) together with its own :class:`companion.pipeline.pose.PadTracker`.

For every processed frame the callback ``on_result(VisionResult)`` is called from the detection thread.  The
deck pose uses the vehicle pose interpolated at the frame's capture time from a :class:`VehicleHistory`
(fed by the autopilot adapter); with several detection threads results may arrive slightly out of order —
each carries its capture time.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from companion.adapters.camera import CameraSource, Frame
from companion.messages import DeckObservation, DeckPose, VehicleState
from companion.pipeline.detect import DetectorSettings, make_backend
from companion.pipeline.geometry import (Extrinsics, VehiclePose, deck_pose_world, interpolate_vehicle,
                                         level_pad_normal_cam, still_level_vehicle)
from companion.pipeline.pose import PadTracker, TrackResult

log = logging.getLogger(__name__)


class VehicleHistory:
    """Thread-safe, time-ordered ring buffer of vehicle states; :meth:`at` interpolates at a capture time."""

    def __init__(self, maxlen: int = 2000, max_extrapolation_s: float = 0.2):
        self._states: collections.deque[VehicleState] = collections.deque(maxlen=maxlen)
        self._lock = threading.Lock()
        self.max_extrapolation_s = max_extrapolation_s

    def append(self, state: VehicleState) -> None:
        with self._lock:
            if self._states and state.t_s <= self._states[-1].t_s:
                return  # out-of-order or duplicate sample: keep the series monotonic
            self._states.append(state)

    def at(self, t_s: float) -> VehiclePose | None:
        with self._lock:
            states = list(self._states)
        return interpolate_vehicle(states, t_s, self.max_extrapolation_s)

    def __len__(self) -> int:
        with self._lock:
            return len(self._states)


@dataclass(frozen=True)
class VisionResult:
    """One processed frame: capture time and seq, the deck pose (None when the pad was not found or no vehicle
    pose covers the capture time), the observation for the forecaster (NaN roll/pitch when missing), how the
    frame was searched and the processing latency (s)."""

    t_capture_s: float
    seq: int
    deck: DeckPose | None
    observation: DeckObservation
    track: TrackResult
    processing_s: float = 0.0


def analyse_frame(tracker: PadTracker, backend, frame: Frame, extr: Extrinsics,
                  vehicle: VehiclePose | None) -> tuple[TrackResult, DeckPose | None, DeckObservation]:
    """Detect → pose → world for one frame.  ``vehicle`` is the vehicle pose at the frame's capture time
    (None: the pose in the camera frame is kept for tracking but no deck pose is produced)."""
    prior = level_pad_normal_cam(extr, vehicle.R_world_body) if vehicle is not None else None
    res = tracker.process(backend, frame.image, prior_normal_cam=prior)
    deck = None
    if res.pose is not None and vehicle is not None:
        deck = deck_pose_world(frame.t_capture_s, res.pose.R_cam_pad, res.pose.t_cam_pad, extr, vehicle,
                               reprojection_error_px=res.pose.reprojection_error_px,
                               sigma_tilt_rad=res.pose.sigma_tilt_rad, sigma_position_m=res.pose.sigma_position_m,
                               tag_ids=res.pose.tag_ids)
    if deck is not None:
        obs = DeckObservation(frame.t_capture_s, deck.roll_rad, deck.pitch_rad, deck.position_ned_m[2])
    else:
        obs = DeckObservation(frame.t_capture_s, float("nan"), float("nan"))
    return res, deck, obs


@dataclass
class WorkerStats:
    frames_in: int = 0
    frames_processed: int = 0
    dropped_frames: int = 0
    detections: int = 0
    errors: int = 0
    last_error: str = ""
    processing_s: collections.deque = field(default_factory=lambda: collections.deque(maxlen=300))


class VisionWorker:
    """Capture thread + detection threads around one camera source (see the module docstring)."""

    def __init__(self, source: CameraSource, vision_cfg, camera_cfg, calibration, history: VehicleHistory | None,
                 on_result: Callable[[VisionResult], None], assume_level_without_telemetry: bool = False):
        self.source = source
        self.vision_cfg = vision_cfg
        self.extr = Extrinsics.from_config(camera_cfg.extrinsic_translation_m, camera_cfg.extrinsic_rpy_deg)
        self.calibration = calibration
        self.history = history
        self.on_result = on_result
        self.assume_level = assume_level_without_telemetry
        self.stats = WorkerStats()
        self._stats_lock = threading.Lock()  # detection threads update the same counters
        self._cond = threading.Condition()
        self._latest: Frame | None = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    def start(self) -> None:
        self._stop.clear()
        self._threads = [threading.Thread(target=self._capture_loop, name="vision-capture", daemon=True)]
        for i in range(int(self.vision_cfg.worker_threads)):
            self._threads.append(threading.Thread(target=self._detect_loop, name=f"vision-detect-{i}", daemon=True))
        for t in self._threads:
            t.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        for t in self._threads:
            t.join(timeout_s)
        self._threads = []

    @property
    def running(self) -> bool:
        return any(t.is_alive() for t in self._threads)

    def _capture_loop(self) -> None:
        while not self._stop.is_set():
            try:
                frame = self.source.read()
            except Exception as e:  # a source bug must not kill the daemon; report and keep going
                self._count_error(f"camera: {e!r}")
                log.exception("camera read failed")
                frame = None
            if frame is None:
                if getattr(self.source, "exhausted", False):
                    break
                self._stop.wait(0.005)
                continue
            with self._cond:
                if self._latest is not None:
                    self.stats.dropped_frames += 1
                self._latest = frame
                self.stats.frames_in += 1
                self._cond.notify()

    def _detect_loop(self) -> None:
        backend = make_backend(DetectorSettings.from_config(self.vision_cfg))  # once per thread, kept
        tracker = PadTracker.from_config(self.vision_cfg, self.calibration.K, self.calibration.dist)
        while not self._stop.is_set():
            with self._cond:
                while self._latest is None and not self._stop.is_set():
                    self._cond.wait(0.1)
                frame, self._latest = self._latest, None
            if frame is None:
                continue
            t0 = time.perf_counter()
            try:
                vehicle = self.history.at(frame.t_capture_s) if self.history is not None else None
                if vehicle is None and self.assume_level:
                    vehicle = still_level_vehicle(frame.t_capture_s)
                res, deck, obs = analyse_frame(tracker, backend, frame, self.extr, vehicle)
            except Exception as e:
                self._count_error(f"detection: {e!r}")
                log.exception("vision processing failed")
                continue
            dt = time.perf_counter() - t0
            with self._stats_lock:
                self.stats.frames_processed += 1
                self.stats.processing_s.append(dt)
                if deck is not None:
                    self.stats.detections += 1
            try:
                self.on_result(VisionResult(frame.t_capture_s, frame.seq, deck, obs, res, dt))
            except Exception as e:
                self._count_error(f"on_result: {e!r}")
                log.exception("vision result callback failed")

    def _count_error(self, message: str) -> None:
        with self._stats_lock:
            self.stats.errors += 1
            self.stats.last_error = message

    def median_processing_ms(self) -> float:
        with self._stats_lock:
            d = list(self.stats.processing_s)
        return float(np.median(d) * 1e3) if d else float("nan")
