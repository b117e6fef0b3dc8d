"""Camera source, calibration and camera-to-body extrinsics (DESIGN.md §2)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class CameraConfig:
    """Where frames come from and how the camera sits on the airframe.

    Extrinsics: the camera frame (OpenCV: x right, y down, z out of the lens) relative to the body FRD frame,
    as a translation in body FRD metres and roll/pitch/yaw in degrees (body → camera, ZYX: the columns of
    R_body_cam = Rz(yaw)·Ry(pitch)·Rx(roll) are the camera axes in body coordinates).  The default is a
    camera looking straight down with image-up pointing forward.

    Sources: ``v4l2`` (``device``; ``width_px``/``height_px``/``fps``; ``exposure`` < 0 = auto, else the V4L2
    absolute exposure value), ``file`` (``video_path``: a video file, a directory of images or a glob pattern;
    ``fps`` stamps images whose names carry no time), ``sitl`` (TCP ``sitl_host``:``sitl_port``, the wire format
    of INTERFACES.md).  A lost device or stream is reopened every ``reopen_interval_s``.
    ``calibration_file``: OpenCV calibration YAML or ROS camera_info YAML; empty = fx = fy = width, centred.
    """

    source: Literal["v4l2", "file", "sitl"] = "sitl"
    device: str = "/dev/video0"
    width_px: int = 1920
    height_px: int = 1080
    fps: float = 30.0
    exposure: float = -1.0
    video_path: str = ""
    sitl_host: str = "127.0.0.1"
    sitl_port: int = 5600
    reopen_interval_s: float = 1.0
    read_timeout_s: float = 1.0
    calibration_file: str = ""
    extrinsic_translation_m: tuple[float, float, float] = (0.0, 0.0, 0.1)
    extrinsic_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 90.0)

    def validate(self) -> list[tuple[str, str]]:
        problems = []
        if self.width_px <= 0 or self.height_px <= 0:
            problems.append(("width_px", "image size must be > 0"))
        if self.fps <= 0:
            problems.append(("fps", "must be > 0"))
        if not 0 <= self.sitl_port <= 65535:
            problems.append(("sitl_port", "must be a TCP port 0..65535"))
        if self.reopen_interval_s <= 0:
            problems.append(("reopen_interval_s", "must be > 0"))
        if self.read_timeout_s <= 0:
            problems.append(("read_timeout_s", "must be > 0"))
        if self.source == "file" and not self.video_path:
            problems.append(("video_path", "source 'file' needs a video_path"))
        return problems
