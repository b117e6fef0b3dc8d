"""Calibration files: OpenCV FileStorage YAML and ROS camera_info YAML; malformed files name the field."""

from __future__ import annotations

import numpy as np
import pytest

from companion.adapters.calibration import (CalibrationError, default_calibration, load_calibration,
                                            write_opencv_calibration)

K = np.array([[1100.0, 0, 959.5], [0, 1105.0, 541.0], [0, 0, 1]])
D = np.array([-0.05, 0.01, 0.001, -0.002, 0.0])

ROS = """image_width: 1920
image_height: 1080
camera_name: down
camera_matrix:
  rows: 3
  cols: 3
  data: [1100.0, 0.0, 959.5, 0.0, 1105.0, 541.0, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.05, 0.01, 0.001, -0.002, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
"""


def test_opencv_round_trip(tmp_path):
    p = tmp_path / "cam.yaml"
    write_opencv_calibration(p, K, D, 1920, 1080)
    assert p.read_text().startswith("%YAML")  # "%YAML:1.0" before OpenCV 5, "%YAML 1.2" since
    c = load_calibration(p)
    assert np.allclose(c.K, K) and np.allclose(c.dist, D) and (c.width_px, c.height_px) == (1920, 1080)
    assert c.source == "opencv"


def test_ros_camera_info(tmp_path):
    p = tmp_path / "ost.yaml"
    p.write_text(ROS)
    c = load_calibration(p)
    assert np.allclose(c.K, K) and np.allclose(c.dist, D) and c.source == "ros"


def test_scaling_and_default():
    c = default_calibration(640, 480)
    assert c.K[0, 0] == 640 and c.K[0, 2] == 319.5
    s = c.scaled_to(1280, 960)
    assert s.K[0, 0] == 1280 and s.K[0, 2] == 639.5


@pytest.mark.parametrize("text,field", [
    (ROS.replace("  data: [1100.0, 0.0, 959.5, 0.0, 1105.0, 541.0, 0.0, 0.0, 1.0]", "  data: [1100.0, 0.0, 959.5]"),
     "camera_matrix"),
    (ROS.replace("distortion_coefficients:", "distortion_coeffs:"), "distortion_coefficients"),
    (ROS.replace("data: [-0.05, 0.01, 0.001, -0.002, 0.0]", "data: [-0.05, oops, 0.001, -0.002, 0.0]"),
     "distortion_coefficients.data"),
    (ROS.replace("image_width: 1920", "image_width: wide"), "image_width"),
    (ROS.replace("distortion_model: plumb_bob", "distortion_model: fisheye"), "distortion_model"),
    (ROS.replace("1105.0", "-3.0"), "fx and fy"),
    ("camera_matrix: [1, 2\n", "line"),
])
def test_malformed_ros_names_the_field(tmp_path, text, field):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(CalibrationError) as e:
        load_calibration(p)
    assert field in str(e.value) and str(p) in str(e.value)


def test_malformed_opencv_names_the_field(tmp_path):
    p = tmp_path / "cam.yaml"
    write_opencv_calibration(p, K, D, 1920, 1080)
    good = p.read_text()
    p.write_text(good.replace("camera_matrix", "camera_matrx"))
    with pytest.raises(CalibrationError, match="camera_matrix: missing"):
        load_calibration(p)
    p.write_text(good.replace("distortion_coefficients", "dist"))
    with pytest.raises(CalibrationError, match="distortion_coefficients: missing"):
        load_calibration(p)
    p.write_text(good[: len(good) // 2])  # truncated mid-matrix
    with pytest.raises(CalibrationError) as e:
        load_calibration(p)
    assert str(p) in str(e.value)


def test_missing_file(tmp_path):
    with pytest.raises(CalibrationError, match="cannot read"):
        load_calibration(tmp_path / "nope.yaml")


def test_pre_opencv5_header_is_read(tmp_path):
    p = tmp_path / "old.yaml"
    p.write_text("%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n"
                 "   rows: 3\n   cols: 3\n   dt: d\n   data: [ 500., 0., 319.5, 0., 500., 239.5, 0., 0., 1. ]\n"
                 "distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n"
                 "   data: [ -0.1, 0.01, 0., 0., 0. ]\n")
    c = load_calibration(p)
    assert c.K[0, 0] == 500.0 and c.dist[0] == -0.1 and c.width_px == 640
