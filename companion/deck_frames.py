"""Synchronous deck-pose intake from camera frames, for the loops that process frames in order on one thread
(``companion sim --lockstep``, ``companion dry-run``).  The daemon does the same in its vision worker threads
(:class:`companion.vision_worker.VisionWorker`) with the same :func:`~companion.vision_worker.analyse_frame`.

The vehicle pose at a frame's capture time is interpolated from the telemetry received so far
(:class:`~companion.vision_worker.VehicleHistory`): what the daemon knows when it processes the frame.
"""

from __future__ import annotations

from companion.vision_worker import VehicleHistory, analyse_frame


class FrameAnalyser:
    """Detect (tracking) → pad pose → deck pose in NED at the capture time, one frame at a time, in order."""

    def __init__(self, cfg, calibration, owner: object = "deck_frames"):
        from companion.pipeline.detect import DetectorSettings, cached_backend
        from companion.pipeline.geometry import Extrinsics
        from companion.pipeline.pose import PadTracker

        self.backend = cached_backend(DetectorSettings.from_config(cfg.vision), owner)
        self.tracker = PadTracker.from_config(cfg.vision, calibration.K, calibration.dist)
        self.extrinsics = Extrinsics.from_config(cfg.camera.extrinsic_translation_m, cfg.camera.extrinsic_rpy_deg)
        self.history = VehicleHistory()

    def analyse(self, frame, vehicle=None):
        """``(track result, DeckPose or None, DeckObservation)`` of ``frame``; ``vehicle``: the vehicle pose at the
        capture time (default: interpolated from :attr:`history`)."""
        pose = vehicle if vehicle is not None else self.history.at(frame.t_capture_s)
        return analyse_frame(self.tracker, self.backend, frame, self.extrinsics, pose)
