"""Flight-record settings."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RecorderConfig:
    """Where and how each run is recorded (one directory per run under ``directory``).

    ``flush_interval_s``: the per-tick CSV, events and telemetry are flushed and fsync'ed at least this often, so a
    kill -9 loses at most this much.  ``record_camera``: also write the camera frames (``camera/<t_capture_s>.jpg``
    plus ``camera/frames.csv``), which ``companion dry-run --video RUN/camera --telemetry RUN/telemetry.csv
    --telemetry-offset-s 0`` replays; ``camera_record_every_n`` keeps every n-th frame.
    """

    directory: str = "runs"
    flush_interval_s: float = 0.1
    record_camera: bool = False
    camera_record_every_n: int = 1

    def validate(self) -> list[tuple[str, str]]:
        problems = []
        if self.flush_interval_s <= 0:
            problems.append(("flush_interval_s", "must be > 0"))
        if self.flush_interval_s > 0.1:
            problems.append(("flush_interval_s", "must be <= 0.1 (a kill -9 may lose at most 100 ms)"))
        if self.camera_record_every_n < 1:
            problems.append(("camera_record_every_n", "must be >= 1"))
        return problems
