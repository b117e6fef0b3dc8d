"""Camera calibration files: OpenCV calibration YAML and ROS ``camera_info`` YAML.

- OpenCV: what ``cv2.FileStorage`` writes (and OpenCV's calibration sample/tools produce): a ``%YAML:1.0``
  (OpenCV ≤ 4) or ``%YAML 1.2`` (OpenCV 5) header, ``camera_matrix`` and ``distortion_coefficients`` as ``!!opencv-matrix`` (rows, cols, dt, data),
  optional ``image_width`` / ``image_height``.  Read with ``cv2.FileStorage``.
- ROS: ``camera_info`` YAML (camera_calibration / camera_info_manager): ``image_width``, ``image_height``,
  ``camera_matrix: {rows: 3, cols: 3, data: [...]}``, ``distortion_model`` (plumb_bob / rational_polynomial),
  ``distortion_coefficients: {rows: 1, cols: N, data: [...]}``.  Read with PyYAML.

A malformed file raises :class:`CalibrationError` whose message names the file and the field.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml


class CalibrationError(ValueError):
    """A calibration file that cannot be used; the message names the file and the field."""


@dataclass(frozen=True)
class Calibration:
    """Pinhole intrinsics ``K`` (3×3, pixels), OpenCV distortion coefficients and the image size they were
    calibrated at (0 when the file does not say)."""

    K: np.ndarray
    dist: np.ndarray
    width_px: int = 0
    height_px: int = 0
    source: str = ""

    def scaled_to(self, width_px: int, height_px: int) -> "Calibration":
        """The same lens at another resolution (same aspect ratio): fx, fy, cx, cy scaled (pixel centres kept)."""
        if not self.width_px or (self.width_px, self.height_px) == (width_px, height_px):
            return Calibration(self.K, self.dist, width_px, height_px, self.source)
        sx, sy = width_px / self.width_px, height_px / self.height_px
        K = self.K.copy()
        K[0, 0] *= sx
        K[1, 1] *= sy
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        return Calibration(K, self.dist, width_px, height_px, self.source)


def default_calibration(width_px: int, height_px: int) -> Calibration:
    """No calibration file: fx = fy = width (≈ 53° horizontal field of view), principal point at the centre."""
    K = np.array([[float(width_px), 0.0, (width_px - 1) / 2.0], [0.0, float(width_px), (height_px - 1) / 2.0],
                  [0.0, 0.0, 1.0]])
    return Calibration(K, np.zeros(5), width_px, height_px, "default")


def _check_K(K: np.ndarray, where: str) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise CalibrationError(f"{where}: camera_matrix must be 3x3, got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise CalibrationError(f"{where}: camera_matrix has non-finite values")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise CalibrationError(f"{where}: camera_matrix fx and fy must be > 0, got {K[0, 0]}, {K[1, 1]}")
    if abs(K[2, 2] - 1.0) > 1e-9 or K[2, 0] != 0 or K[2, 1] != 0:
        raise CalibrationError(f"{where}: camera_matrix last row must be [0, 0, 1], got {K[2].tolist()}")
    return K


def _check_dist(d: np.ndarray, where: str) -> np.ndarray:
    d = np.asarray(d, dtype=np.float64).ravel()
    if d.size not in (0, 4, 5, 8, 12, 14):
        raise CalibrationError(f"{where}: distortion_coefficients must have 4, 5, 8, 12 or 14 values, got {d.size}")
    if not np.all(np.isfinite(d)):
        raise CalibrationError(f"{where}: distortion_coefficients has non-finite values")
    return d if d.size else np.zeros(5)


def _load_opencv(path: Path) -> Calibration:
    where = str(path)
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_FORMAT_YAML)
    except (cv2.error, SystemError) as e:
        cause = e.__cause__ or e.__context__ or e
        msg = str(cause).strip().splitlines()[-1] if str(cause).strip() else "parse error"
        raise CalibrationError(f"{where}: not a readable OpenCV YAML file ({msg})") from None
    try:
        if not fs.isOpened():
            raise CalibrationError(f"{where}: cannot open as OpenCV FileStorage")
        node = fs.getNode("camera_matrix")
        if node.empty():
            raise CalibrationError(f"{where}: camera_matrix: missing")
        K = node.mat()
        if K is None:
            raise CalibrationError(f"{where}: camera_matrix: not an !!opencv-matrix")
        K = _check_K(K, where)
        dn = fs.getNode("distortion_coefficients")
        if dn.empty():
            raise CalibrationError(f"{where}: distortion_coefficients: missing")
        d = dn.mat()
        if d is None:
            raise CalibrationError(f"{where}: distortion_coefficients: not an !!opencv-matrix")
        d = _check_dist(d, where)
        w = fs.getNode("image_width")
        h = fs.getNode("image_height")
        width = int(w.real()) if not w.empty() else 0
        height = int(h.real()) if not h.empty() else 0
        return Calibration(K, d, width, height, "opencv")
    finally:
        fs.release()


def _matrix_field(doc: dict, key: str, where: str) -> np.ndarray:
    if key not in doc:
        raise CalibrationError(f"{where}: {key}: missing")
    node = doc[key]
    if not isinstance(node, dict) or "data" not in node:
        raise CalibrationError(f"{where}: {key}: must be a mapping with rows, cols, data")
    data = node["data"]
    if not isinstance(data, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in data):
        raise CalibrationError(f"{where}: {key}.data: must be a list of numbers")
    rows, cols = node.get("rows"), node.get("cols")
    if not isinstance(rows, int) or not isinstance(cols, int) or rows * cols != len(data):
        raise CalibrationError(f"{where}: {key}: rows x cols ({rows} x {cols}) does not match {len(data)} data values")
    return np.array(data, dtype=np.float64).reshape(rows, cols)


def _load_ros(path: Path, text: str) -> Calibration:
    where = str(path)
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        line = f" line {mark.line + 1}" if mark is not None else ""
        raise CalibrationError(f"{where}:{line} not valid YAML ({getattr(e, 'problem', e)})") from None
    if not isinstance(doc, dict):
        raise CalibrationError(f"{where}: expected a mapping with camera_matrix and distortion_coefficients")
    K = _check_K(_matrix_field(doc, "camera_matrix", where), where)
    model = doc.get("distortion_model", "plumb_bob")
    if model not in ("plumb_bob", "rational_polynomial", None):
        raise CalibrationError(f"{where}: distortion_model: unsupported {model!r} (plumb_bob or rational_polynomial)")
    d = _check_dist(_matrix_field(doc, "distortion_coefficients", where), where)
    width, height = doc.get("image_width", 0), doc.get("image_height", 0)
    for key, v in (("image_width", width), ("image_height", height)):
        if not isinstance(v, int) or v < 0:
            raise CalibrationError(f"{where}: {key}: must be a non-negative integer, got {v!r}")
    return Calibration(K, d, int(width), int(height), "ros")


def load_calibration(path: str | Path) -> Calibration:
    """Read an OpenCV or ROS calibration YAML (format detected from the content)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise CalibrationError(f"{path}: cannot read ({e.strerror or e})") from None
    if text.lstrip().startswith("%YAML") or "!!opencv-matrix" in text:
        return _load_opencv(path)
    return _load_ros(path, text)


def write_opencv_calibration(path: str | Path, K: np.ndarray, dist: np.ndarray, width_px: int, height_px: int) -> None:
    """Write an OpenCV calibration YAML the way cv2.FileStorage does (what :func:`load_calibration` reads)."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML)
    try:
        fs.write("image_width", int(width_px))
        fs.write("image_height", int(height_px))
        fs.write("camera_matrix", np.asarray(K, np.float64))
        fs.write("distortion_coefficients", np.asarray(dist, np.float64).reshape(1, -1))
    finally:
        fs.release()
