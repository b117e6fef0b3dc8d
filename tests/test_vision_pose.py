"""Pad pose from rendered frames of known pose: single tag, bundle, IPPE ambiguity, outliers, uncertainty."""

from __future__ import annotations

import numpy as np
import pytest

from companion.messages import TagDetection
from companion.pipeline.detect import DetectorSettings, detect_full, make_backend
from companion.pipeline.geometry import Extrinsics, deck_pose_world, VehiclePose
from companion.pipeline.pose import PadLayout, PadTracker, estimate_pad_pose
from companion.schema.vision import DEFAULT_PAD, VisionConfig
from sitl.render import R_DOWN_CAM, Degradations, Tag, look_down_pose, project_tag_corners, render_pad, rpy_matrix

K = np.array([[700.0, 0, 479.5], [0, 700.0, 359.5], [0, 0, 1]])
SIZE = (960, 720)
LAYOUT = PadLayout.from_specs(DEFAULT_PAD)
TAGS = [Tag(t.id, t.size_m, t.x_m, t.y_m) for t in DEFAULT_PAD]
DOWN = Extrinsics(R_DOWN_CAM, np.zeros(3))


@pytest.fixture(scope="module")
def backend():
    return make_backend(DetectorSettings(quad_decimate=1.0))


def _deck_rp(pose):
    """Deck roll/pitch (world) from a camera-frame pose when the camera is level, looking down (R_DOWN_CAM)."""
    d = deck_pose_world(0.0, pose.R_cam_pad, pose.t_cam_pad, DOWN, VehiclePose(0.0, np.zeros(3), np.eye(3)))
    return d.roll_rad, d.pitch_rad


@pytest.mark.parametrize("roll,pitch", [(0.3, -0.2), (-0.4, 0.1), (0.05, 0.25)])
def test_single_tag_roll_and_pitch(backend, roll, pitch):
    layout = PadLayout({0: (0.3, 0.0, 0.0)})
    R, t = look_down_pose(1.2, roll, pitch, 0.4)
    img = render_pad(K, None, SIZE, [Tag(0, 0.3)], R, t, degradations=Degradations(noise_sigma=1.5), seed=1)
    dets = detect_full(backend, img, DetectorSettings(quad_decimate=1.0), [0])
    pose = estimate_pad_pose(dets, layout, K, None)
    assert pose is not None and pose.tag_ids == (0,)
    r, p = _deck_rp(pose)
    assert abs(r - roll) < np.radians(0.5) and abs(p - pitch) < np.radians(0.5)
    assert np.linalg.norm(pose.t_cam_pad - t) < 0.01


def test_bundle_beats_a_single_small_tag_and_uses_every_visible_tag(backend):
    R, t = look_down_pose(3.0, 0.2, -0.3, 1.0)
    img = render_pad(K, None, SIZE, TAGS, R, t, degradations=Degradations(noise_sigma=2.0), seed=2)
    dets = detect_full(backend, img, DetectorSettings(quad_decimate=1.0), LAYOUT.ids)
    assert len(dets) == len(TAGS)
    pose = estimate_pad_pose(dets, LAYOUT, K, None)
    err_bundle = np.degrees(np.arccos(np.clip(pose.normal_cam @ R[:, 2], -1, 1)))
    single = estimate_pad_pose([d for d in dets if d.tag_id == 0], LAYOUT, K, None)
    err_single = np.degrees(np.arccos(np.clip(single.normal_cam @ R[:, 2], -1, 1)))
    assert err_bundle < 0.1
    assert pose.sigma_tilt_rad < single.sigma_tilt_rad  # the uncertainty knows it too
    assert err_bundle < err_single
    assert np.all(np.isfinite(pose.cov_rvec_tvec)) and pose.sigma_position_m > 0


def test_ambiguity_near_zero_tilt_is_resolved_by_continuity(backend):
    # A tag far away and nearly face-on: IPPE's two solutions both fit the corners to a fraction of a pixel
    # and mirror the small tilt.  With the error test disabled (ratio huge), the continuity prior decides.
    layout = PadLayout({0: (0.3, 0.0, 0.0)})
    roll = 0.03
    R, t = look_down_pose(5.0, roll, 0.0, 0.6, cam_offset_ne_m=(0.3, 0.2))
    img = render_pad(K, None, SIZE, [Tag(0, 0.3)], R, t, degradations=Degradations(noise_sigma=0.3), seed=3)
    dets = detect_full(backend, img, DetectorSettings(quad_decimate=1.0), [0])
    assert len(dets) == 1
    true_n = R[:, 2]
    good = estimate_pad_pose(dets, layout, K, None, prior_normal_cam=true_n, ambiguity_ratio=1e6)
    assert good.ambiguous
    assert good.reprojection_error_px < 0.3 and good.alternative_error_px < 0.3  # both candidates fit
    r_good, p_good = _deck_rp(good)
    assert abs(r_good - roll) < np.radians(2.0) and abs(p_good) < np.radians(2.0)
    # The mirrored prior selects the other candidate: the flip is real and it is the prior that decides.
    ray = t / np.linalg.norm(t)
    flipped = 2 * (true_n @ ray) * ray - true_n
    bad = estimate_pad_pose(dets, layout, K, None, prior_normal_cam=flipped, ambiguity_ratio=1e6)
    assert np.degrees(np.arccos(np.clip(bad.normal_cam @ good.normal_cam, -1, 1))) > 5.0
    r_bad, p_bad = _deck_rp(bad)
    assert abs(r_bad - roll) > np.radians(1.0) or abs(p_bad) > np.radians(3.0)  # the wrong sign/tilt


def test_tracker_keeps_the_sign_of_a_small_tilt_through_a_sequence(backend):
    # A lone far tag: the error ratio is an unreliable judge here, so only a large one overrides continuity.
    cfg = VisionConfig(pad_tags=(DEFAULT_PAD[0].__class__(0, 0.3, 0.0, 0.0),), quad_decimate=1.0,
                       ambiguity_ratio=8.0)
    tracker = PadTracker.from_config(cfg, K, None)
    errs = []
    for k, roll in enumerate(np.linspace(0.08, 0.0, 6)):
        R, t = look_down_pose(5.0, roll, 0.01, 0.6, cam_offset_ne_m=(0.3, 0.2))
        img = render_pad(K, None, SIZE, [Tag(0, 0.3)], R, t, degradations=Degradations(noise_sigma=0.3), seed=k)
        # First frame: the prior is the normal of an earlier, unambiguous pose; then only continuity.
        res = tracker.process(backend, img, prior_normal_cam=R[:, 2] if k == 0 else None)
        assert res.pose is not None
        r, _ = _deck_rp(res.pose)
        errs.append(abs(r - roll))
        if k > 0:
            assert res.mode == "track"
    assert max(errs) < np.radians(2.5), np.degrees(errs)


def test_outlier_tag_is_dropped_from_the_joint_fit():
    R, t = look_down_pose(2.0, 0.1, 0.2, 0.0)
    truth = project_tag_corners(K, None, TAGS, R, t)
    dets = [TagDetection(i, c.copy(), 50.0) for i, c in truth.items()]
    dets[3] = TagDetection(dets[3].tag_id, dets[3].corners_px + np.array([[9.0, 0], [9.0, 2], [0, 7], [3, 0]]), 50.0)
    pose = estimate_pad_pose(dets, LAYOUT, K, None)
    assert pose.rejected_ids == (dets[3].tag_id,)
    assert pose.reprojection_error_px < 0.01
    assert np.degrees(np.arccos(np.clip(pose.normal_cam @ R[:, 2], -1, 1))) < 0.01


def test_no_known_tag_gives_no_pose():
    assert estimate_pad_pose([TagDetection(99, np.zeros((4, 2)))], LAYOUT, K, None) is None
    assert estimate_pad_pose([], LAYOUT, K, None) is None


def test_distortion_is_handled(backend):
    dist = np.array([-0.15, 0.03, 0.0, 0.0, 0.0])
    R, t = look_down_pose(2.5, -0.25, 0.15, 0.0, cam_offset_ne_m=(0.6, -0.8))
    img = render_pad(K, dist, SIZE, TAGS, R, t)
    dets = detect_full(backend, img, DetectorSettings(quad_decimate=1.0), LAYOUT.ids)
    pose = estimate_pad_pose(dets, LAYOUT, K, dist)
    assert np.degrees(np.arccos(np.clip(pose.normal_cam @ R[:, 2], -1, 1))) < 0.2
    assert rpy_matrix(0, 0, 0).shape == (3, 3)


def test_default_pad_keeps_a_pose_from_10_m_to_half_a_metre(backend):
    # 1920x1080, fx = 1100 px: the big tags carry the pose high up, the centre and small tags at the end.
    K1 = np.array([[1100.0, 0, 959.5], [0, 1100.0, 539.5], [0, 0, 1]])
    cfg = VisionConfig()
    tracker = PadTracker.from_config(cfg, K1, None)
    from companion.pipeline.detect import DetectorSettings as DS, cached_backend

    be = cached_backend(DS.from_config(cfg), "test-descent")
    used = {}
    for k, h in enumerate((10.0, 7.0, 4.0, 2.0, 1.2, 0.8, 0.6, 0.5)):
        R, t = look_down_pose(h, 0.15, -0.1, 0.7)
        img = render_pad(K1, None, (1920, 1080), TAGS, R, t, degradations=Degradations(noise_sigma=1.5), seed=k)
        res = tracker.process(be, img)
        assert res.pose is not None, h
        err = np.degrees(np.arccos(np.clip(res.pose.normal_cam @ R[:, 2], -1, 1)))
        assert err < 0.5, (h, err)
        used[h] = res.pose.tag_ids
    assert set(used[10.0]) >= {1, 2, 3, 4}
    assert 0 in used[0.5] and not set(used[0.5]) & {1, 2, 3, 4}  # only the centre/small tags are left


# A camera 0.1 m below a vehicle 3 m above a deck rolled 0.1 rad, pitched -0.05 rad, yawed 0.2 rad; the vehicle
# rolls (and pitches) at a constant rate, so the pad moves across a 640x480 image (fx 500 px) from frame to frame.
K_VGA = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
FRAME_TIMES_S = np.linspace(0.12, 0.88, 8)


def _rolling_view(t_s, roll_rate_rad_s=0.2, pitch_rate_rad_s=0.0, t0_s=0.0, height_m=3.0):
    """(R_cam_pad, image) at time t_s: vehicle roll/pitch = rate · (t_s − t0_s)."""
    from companion.pipeline.geometry import rpy_to_matrix
    from sitl.render import camera_from_pad

    R_wp = rpy_to_matrix(0.1, -0.05, 0.2)
    R_wb = rpy_to_matrix(roll_rate_rad_s * (t_s - t0_s), pitch_rate_rad_s * (t_s - t0_s), 0.0)
    R_cp, t_cp = camera_from_pad(R_wp, np.zeros(3), R_wb @ R_DOWN_CAM,
                                 np.array([0, 0, -height_m]) + R_wb @ np.array([0, 0, 0.1]))
    return R_cp, render_pad(K_VGA, None, (640, 480), TAGS, R_cp, t_cp)


def _normal_err_deg(pose, R_cam_pad):
    return float(np.degrees(np.arccos(np.clip(pose.normal_cam @ R_cam_pad[:, 2], -1, 1))))


def test_tracker_after_a_dropped_frame_keeps_the_bundle():
    # Frame 4 never reaches the tracker (the vision worker dropped it): frame 5's crops, placed from frame 3's pose,
    # miss the big tags (they moved past the crop margins) but a 3x-decimated crop of a big tag holds small tag 6,
    # whose corners come out pixels off at that decimation, and a pose from it alone is degrees off.  The crop
    # rule drops it, the tracker searches the full frame and the pose keeps the whole bundle.
    tracker = PadTracker.from_config(VisionConfig(), K_VGA, None)
    be = _default_backend()
    for k in (0, 1, 2, 3, 5, 6, 7):
        R, img = _rolling_view(FRAME_TIMES_S[k])
        res = tracker.process(be, img)
        assert res.pose is not None, k
        assert set(res.pose.tag_ids) >= {1, 2, 3, 4}, (k, res.pose.tag_ids)
        assert _normal_err_deg(res.pose, R) < 0.3, (k, _normal_err_deg(res.pose, R), res.pose.tag_ids)


def test_tracker_completes_a_bundle_when_its_crops_caught_only_part_of_it():
    # A long gap (frames 1-6 dropped) while the vehicle rolls and pitches fast, 2 m up: frame 7's crops from
    # frame 0's pose catch only tag 4 (inside another tag's crop), a pose good to 0.5 deg.  The tracker predicts
    # every tag again from that pose, searches the crops of the missing ones and refits on all of them.
    tracker = PadTracker.from_config(VisionConfig(), K_VGA, None)
    be = _default_backend()
    view = dict(roll_rate_rad_s=0.5, pitch_rate_rad_s=-0.4, t0_s=0.5, height_m=2.0)
    R0, img0 = _rolling_view(FRAME_TIMES_S[0], **view)
    assert tracker.process(be, img0).pose is not None
    R7, img7 = _rolling_view(FRAME_TIMES_S[7], **view)
    res = tracker.process(be, img7)
    assert res.mode == "track"
    assert set(res.pose.tag_ids) >= {3, 4}, res.pose.tag_ids
    assert _normal_err_deg(res.pose, R7) < 0.1, _normal_err_deg(res.pose, R7)


def _default_backend():
    from companion.pipeline.detect import cached_backend

    return cached_backend(DetectorSettings.from_config(VisionConfig()), "test-vision-pose-tracking")
