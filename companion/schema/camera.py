"""Camera source, calibration and camera-to-body extrinsics (DESIGN.md §2)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class CameraConfig:
    """Where frames come from and how the camera sits on the airframe.

    Extrinsics: the camera frame (OpenCV: x right, y down, z out of the lens) relative to the body FRD frame,
    as a translation in body FRD metres and roll/pitch/yaw in degrees (body → camera, ZYX).  The default is a
    camera looking straight down with image-up pointing forward.
    """

    source: Literal["v4l2", "file", "sitl"] = "sitl"
    device: str = "/dev/video0"
    width_px: int = 1920
    height_px: int = 1080
    fps: float = 30.0
    calibration_file: str = ""
    extrinsic_translation_m: tuple[float, float, float] = (0.0, 0.0, 0.1)
    extrinsic_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 90.0)

    def validate(self) -> list[tuple[str, str]]:
        problems = []
        if self.width_px <= 0 or self.height_px <= 0:
            problems.append(("width_px", "image size must be > 0"))
        if self.fps <= 0:
            problems.append(("fps", "must be > 0"))
        return problems
