"""Renderer: geometry of the rendered tags matches the pinhole projection; degradations are seeded."""

from __future__ import annotations

import numpy as np
import pytest

from sitl.render import (Degradations, Tag, look_down_pose, project_tag_corners, random_degradations,
                         render_pad, rpy_matrix, tag_bitmap)

K = np.array([[600.0, 0, 399.5], [0, 600.0, 299.5], [0, 0, 1]])
SIZE = (800, 600)


def test_rpy_matrix_is_rotation_and_zyx():
    R = rpy_matrix(0.1, -0.2, 0.3)
    assert np.allclose(R @ R.T, np.eye(3))
    assert np.isclose(R[2, 2], np.cos(0.1) * np.cos(-0.2))
    assert np.allclose(rpy_matrix(0, 0, np.pi / 2) @ [1, 0, 0], [0, 1, 0])


def test_tag_bitmap_has_black_border_and_quiet_zone():
    b = tag_bitmap(3)
    assert b.shape == (10, 10)
    assert np.all(b[0] == 255) and np.all(b[:, -1] == 255)
    assert np.all(b[1, 1:9] == 0) and np.all(b[1:9, 1] == 0)
    assert not np.array_equal(tag_bitmap(3), tag_bitmap(4))


def test_level_tag_straight_below_is_centred_with_expected_size():
    tags = [Tag(0, 0.4, 0.0, 0.0)]
    R, t = look_down_pose(2.0)
    img = render_pad(K, None, SIZE, tags, R, t)
    # 0.4 m at 2 m and f = 600 px: 120 px black square centred on (399.5, 299.5).
    row = img[300, :].astype(int)
    dark = np.flatnonzero(row < 30)  # black cells only (the deck is ~90 grey)
    assert abs(dark.min() - (399.5 - 60)) <= 1.0 and abs(dark.max() - (399.5 + 60)) <= 1.0
    # Forward (pad +x) is image-up: the tag's top-left corner projects above and left of the centre.
    c = project_tag_corners(K, None, tags, R, t)[0]
    assert c[0, 0] < 399.5 and c[0, 1] < 299.5


def test_render_is_deterministic_per_seed_and_changes_with_seed():
    tags = [Tag(0, 0.3, 0, 0)]
    R, t = look_down_pose(1.5, 0.2, -0.1)
    d = random_degradations(np.random.default_rng(5), 1.0)
    a = render_pad(K, None, SIZE, tags, R, t, degradations=d, seed=1)
    b = render_pad(K, None, SIZE, tags, R, t, degradations=d, seed=1)
    c = render_pad(K, None, SIZE, tags, R, t, degradations=Degradations(noise_sigma=3.0), seed=2)
    e = render_pad(K, None, SIZE, tags, R, t, degradations=Degradations(noise_sigma=3.0), seed=3)
    assert np.array_equal(a, b)
    assert not np.array_equal(c, e)


@pytest.mark.parametrize("kind", ["blur", "jpeg", "glare", "shadow", "occlusion"])
def test_each_degradation_changes_the_image(kind):
    tags = [Tag(0, 0.3, 0, 0)]
    R, t = look_down_pose(1.5)
    clean = render_pad(K, None, SIZE, tags, R, t)
    d = {"blur": Degradations(motion_blur_px=5.0), "jpeg": Degradations(jpeg_quality=30),
         "glare": Degradations(glare=100.0), "shadow": Degradations(shadow=0.5),
         "occlusion": Degradations(occlusion_rect_frac=(0.4, 0.4, 0.6, 0.6))}[kind]
    out = render_pad(K, None, SIZE, tags, R, t, degradations=d)
    assert out.shape == clean.shape and out.dtype == np.uint8
    assert np.mean(np.abs(out.astype(int) - clean.astype(int))) > 0.2


def test_distortion_moves_corners_like_project_points():
    tags = [Tag(0, 0.3, 0.4, 0.5)]
    R, t = look_down_pose(1.5)
    dist = (-0.2, 0.05, 0.0, 0.0, 0.0)
    img = render_pad(K, dist, SIZE, tags, R, t)
    c = project_tag_corners(K, dist, tags, R, t)[0]
    c0 = project_tag_corners(K, None, tags, R, t)[0]
    assert np.max(np.linalg.norm(c - c0, axis=1)) > 5.0  # the distortion is visible
    # Just inside the distorted black border corner it is dark, just outside (towards the quiet zone) bright.
    centre = c.mean(axis=0)
    for p in c:
        inside = p + (centre - p) * 0.06
        outside = p - (centre - p) * 0.06
        assert img[int(round(inside[1])), int(round(inside[0]))] < 100
        assert img[int(round(outside[1])), int(round(outside[0]))] > 150
