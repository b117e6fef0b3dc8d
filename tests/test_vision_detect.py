"""Detection on rendered frames: corner convention and order, border rule, id filter, tracking crops."""

from __future__ import annotations

import numpy as np
import pytest

from companion.pipeline.detect import (DetectorSettings, detect_full, detect_tracked, make_backend,
                                       touches_border, tracking_crops)
from sitl.render import Degradations, Tag, look_down_pose, project_tag_corners, render_pad

K = np.array([[600.0, 0, 399.5], [0, 600.0, 299.5], [0, 0, 1]])
SIZE = (800, 600)


@pytest.fixture(scope="module")
def backends():
    # One detector object per kind for the whole module (pupil-apriltags must not be recreated per frame).
    return {k: make_backend(DetectorSettings(kind=k, quad_decimate=1.0)) for k in ("apriltag3", "aruco")}


@pytest.mark.parametrize("yaw", [0.0, np.pi / 2, np.pi, -np.pi / 2, 0.7])
def test_apriltag3_corners_match_opencv_convention_and_order(backends, yaw):
    tags = [Tag(5, 0.3, 0.0, 0.0)]
    R, t = look_down_pose(1.5, 0.2, -0.15, yaw)
    img = render_pad(K, None, SIZE, tags, R, t)
    dets = detect_full(backends["apriltag3"], img, DetectorSettings(quad_decimate=1.0), [5])
    assert [d.tag_id for d in dets] == [5]
    truth = project_tag_corners(K, None, tags, R, t)[5]
    err = np.linalg.norm(dets[0].corners_px - truth, axis=1)
    assert err.max() < 0.3, err  # without the −0.5 px shift or with another order this is ≥ 0.5 px


@pytest.mark.parametrize("yaw", [0.0, 2.0])
def test_aruco_corners_in_the_same_order(backends, yaw):
    tags = [Tag(11, 0.3, 0.0, 0.0)]
    R, t = look_down_pose(1.5, 0.1, 0.1, yaw)
    img = render_pad(K, None, SIZE, tags, R, t)
    dets = detect_full(backends["aruco"], img, DetectorSettings(kind="aruco", quad_decimate=1.0), [11])
    assert [d.tag_id for d in dets] == [11]
    truth = project_tag_corners(K, None, tags, R, t)[11]
    assert np.linalg.norm(dets[0].corners_px - truth, axis=1).max() < 1.0


def test_border_rule_rejects_tags_touching_the_image_edge(backends):
    settings = DetectorSettings(quad_decimate=1.0, border_margin_px=3.0)
    tags = [Tag(3, 0.3, 0.0, 0.0)]
    inside = look_down_pose(1.5, 0.0, 0.0, 0.0, cam_offset_ne_m=(0.0, 0.0))
    R, t = inside
    assert len(detect_full(backends["apriltag3"], render_pad(K, None, SIZE, tags, R, t), settings, [3])) == 1
    # Move the camera so that the tag's black border lies 1 px from the left image edge.
    c = project_tag_corners(K, None, tags, R, t)[3]
    dx_px = c[:, 0].min() - 1.0
    R2, t2 = look_down_pose(1.5, 0.0, 0.0, 0.0, cam_offset_ne_m=(0.0, dx_px * 1.5 / 600.0))
    c2 = project_tag_corners(K, None, tags, R2, t2)[3]
    assert 0.0 < c2[:, 0].min() < 3.0
    img = render_pad(K, None, SIZE, tags, R2, t2)
    raw = backends["apriltag3"].detect(img, 1.0)
    assert [d.tag_id for d in raw] == [3]  # the detector does see it ...
    assert detect_full(backends["apriltag3"], img, settings, [3]) == []  # ... the border rule drops it
    assert touches_border(c2, SIZE[0], SIZE[1], 3.0) and not touches_border(c, SIZE[0], SIZE[1], 3.0)


def test_unknown_ids_and_tag_free_frames_give_nothing(backends):
    tags = [Tag(9, 0.3, 0.0, 0.0)]
    R, t = look_down_pose(1.5)
    img = render_pad(K, None, SIZE, tags, R, t, degradations=Degradations(noise_sigma=3.0), seed=4)
    assert detect_full(backends["apriltag3"], img, DetectorSettings(quad_decimate=1.0), [1, 2]) == []
    empty = render_pad(K, None, SIZE, [], R, t, degradations=Degradations(noise_sigma=3.0, glare=80.0), seed=5)
    for kind in ("apriltag3", "aruco"):
        assert detect_full(backends[kind], empty, DetectorSettings(kind=kind, quad_decimate=1.0), range(587)) == []


def test_tracking_searches_crops_around_the_prediction(backends):
    tags = [Tag(0, 0.1, 0.0, 0.0), Tag(1, 0.3, 0.35, 0.35)]
    R, t = look_down_pose(2.0, 0.1, 0.05, 0.3)
    img = render_pad(K, None, SIZE, tags, R, t)
    truth = project_tag_corners(K, None, tags, R, t)
    settings = DetectorSettings(quad_decimate=2.0)
    shifted = {k: v + np.array([6.0, -4.0]) for k, v in truth.items()}  # prediction a few pixels off
    crops = tracking_crops(shifted, SIZE[0], SIZE[1], settings)
    assert {c[5] for c in crops} == {0, 1}
    assert all((c[2] - c[0]) * (c[3] - c[1]) < SIZE[0] * SIZE[1] / 4 for c in crops)
    dets = detect_tracked(backends["apriltag3"], img, shifted, settings, [0, 1])
    assert sorted(d.tag_id for d in dets) == [0, 1]
    for d in dets:
        assert np.linalg.norm(d.corners_px - truth[d.tag_id], axis=1).max() < 0.4
    # A prediction far from the tags finds nothing (the caller then searches the full frame).
    wrong = {k: v + np.array([300.0, 0.0]) for k, v in truth.items() if k == 0}
    assert detect_tracked(backends["apriltag3"], img, wrong, settings, [0, 1]) == []


def test_decode_sharpening_survives_the_binding(backends):
    # pupil-apriltags 1.0.4 stores int(decode_sharpening) = 0; the backend writes the real value back.
    assert backends["apriltag3"]._det.tag_detector_ptr.contents.decode_sharpening == pytest.approx(0.25)


def test_vision_config_rules():
    from companion.config import ConfigError, loads_config

    with pytest.raises(ConfigError) as e:
        loads_config("version: 1\nvision:\n  pad_tags:\n    - {id: 1, size_m: 0.2}\n    - {id: 1, size_m: -0.1}\n"
                     "  track_skip_small_ratio: 1.5\n  family: tag25h9\n")
    msg = str(e.value)
    for key in ("pad_tags", "pad_tags[1].size_m", "track_skip_small_ratio", "family"):
        assert key in msg


def test_a_tag_caught_in_another_tags_crop_is_kept_only_at_a_resolution_fit_for_it():
    # Default pad 3 m below a 640x480 camera (fx 500 px) on a vehicle rolling at 0.2 rad/s; the crops are placed
    # from the tags' positions 0.22 s earlier (a dropped frame in between).  The big tags (75 px) moved past their
    # crop margins; small tag 6 (20 px, skipped by the tracking rule) lies inside a big tag's crop.
    from companion.pipeline.geometry import rpy_to_matrix
    from companion.schema.vision import DEFAULT_PAD, VisionConfig
    from sitl.render import R_DOWN_CAM, camera_from_pad

    K_vga = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    tags = [Tag(t.id, t.size_m, t.x_m, t.y_m) for t in DEFAULT_PAD]

    def view(t_s):
        R_wb = rpy_to_matrix(0.2 * t_s, 0.0, 0.0)
        return camera_from_pad(rpy_to_matrix(0.1, -0.05, 0.2), np.zeros(3), R_wb @ R_DOWN_CAM,
                               np.array([0, 0, -3.0]) + R_wb @ np.array([0, 0, 0.1]))

    before, now = view(0.446), view(0.663)
    img = render_pad(K_vga, None, (640, 480), tags, *now)
    truth = project_tag_corners(K_vga, None, tags, *now)
    predicted = project_tag_corners(K_vga, None, tags, *before)
    settings = DetectorSettings.from_config(VisionConfig())
    ids = [t.id for t in DEFAULT_PAD]
    crops = tracking_crops(predicted, 640, 480, settings)
    assert sorted(c[5] for c in crops) == [1, 2, 3, 4] and all(c[4] == 3.0 for c in crops)
    # 3x decimation leaves tag 6 under one pixel per cell (its corners come out up to 2 px off): not returned.
    assert detect_tracked(_default_backend(), img, predicted, settings, ids) == []
    # At full resolution (crops not decimated) the small tags caught in the big tags' crops are kept, accurately.
    fine = DetectorSettings.from_config(VisionConfig(track_px_per_cell=100.0))
    assert all(c[4] == 1.0 for c in tracking_crops(predicted, 640, 480, fine))
    dets = detect_tracked(_default_backend(), img, predicted, fine, ids)
    assert 6 in {d.tag_id for d in dets} and not {d.tag_id for d in dets} & {1, 2, 3, 4}
    for d in dets:
        assert np.linalg.norm(d.corners_px - truth[d.tag_id], axis=1).max() < 0.4


def _default_backend():
    from companion.pipeline.detect import cached_backend
    from companion.schema.vision import VisionConfig

    return cached_backend(DetectorSettings.from_config(VisionConfig()), "test-vision-detect-tracking")
