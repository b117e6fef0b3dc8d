"""Geometry: camera → body → world chain, attitude interpolated at the frame's capture time."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings, strategies as st

from companion.messages import VehicleState
from companion.pipeline.detect import DetectorSettings, detect_full, make_backend
from companion.pipeline.geometry import (Extrinsics, deck_pose_world, interpolate_vehicle, matrix_to_quat,
                                         matrix_to_rpy, quat_to_matrix, rpy_to_matrix, slerp)
from companion.pipeline.pose import PadLayout, estimate_pad_pose
from sitl.render import Tag, camera_from_pad, render_pad

angle = st.floats(-0.6, 0.6)


@settings(max_examples=40, deadline=None)
@given(angle, angle, st.floats(-3.1, 3.1))
def test_rpy_round_trip_and_quaternions(r, p, y):
    R = rpy_to_matrix(r, p, y)
    assert np.allclose(matrix_to_rpy(R), (r, p, y), atol=1e-9)
    assert np.allclose(quat_to_matrix(matrix_to_quat(R)), R, atol=1e-9)


def test_slerp_halfway_about_one_axis():
    q0 = matrix_to_quat(rpy_to_matrix(0.0, 0.0, 0.0))
    q1 = matrix_to_quat(rpy_to_matrix(0.4, 0.0, 0.0))
    assert np.allclose(matrix_to_rpy(quat_to_matrix(slerp(q0, q1, 0.25))), (0.1, 0, 0), atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(angle, angle, st.floats(-3.1, 3.1), angle, angle, st.floats(-3.1, 3.1))
def test_chain_recovers_the_deck_pose(dr, dp, dy, vr, vp, vy):
    extr = Extrinsics.from_config((0.05, -0.02, 0.1), (2.0, -3.0, 90.0))
    R_wb = rpy_to_matrix(vr, vp, vy)
    p_wb = np.array([3.0, -2.0, -8.0])
    R_wp = rpy_to_matrix(dr, dp, dy)
    p_wp = np.array([3.5, -1.8, 0.2])
    R_wc = R_wb @ extr.R_body_cam
    p_wc = p_wb + R_wb @ extr.t_body_cam_m
    R_cp, t_cp = camera_from_pad(R_wp, p_wp, R_wc, p_wc)
    from companion.pipeline.geometry import VehiclePose
    d = deck_pose_world(1.0, R_cp, t_cp, extr, VehiclePose(1.0, p_wb, R_wb))
    assert np.allclose((d.roll_rad, d.pitch_rad), (dr, dp), atol=1e-9)
    assert abs(np.angle(np.exp(1j * (d.yaw_rad - dy)))) < 1e-9
    assert np.allclose(d.position_ned_m, p_wp, atol=1e-9)
    assert np.isclose(d.tilt_rad, np.arccos(np.cos(dr) * np.cos(dp)))


def _state(t, roll, pos=(0.0, 0.0, -3.0)):
    return VehicleState(t, pos, (0.0, 0.0, 0.0), attitude_q=tuple(matrix_to_quat(rpy_to_matrix(roll, 0.0, 0.0))))


def test_interpolation_and_extrapolation_limits():
    states = [_state(0.0, 0.0, (0, 0, 0)), _state(1.0, 0.2, (1.0, 0, 0))]
    v = interpolate_vehicle(states, 0.25)
    assert np.allclose(v.position_ned_m, (0.25, 0, 0))
    assert np.isclose(matrix_to_rpy(v.R_world_body)[0], 0.05)
    assert interpolate_vehicle(states, 1.1) is not None and interpolate_vehicle(states, 1.5) is None
    assert interpolate_vehicle([], 0.0) is None


def test_capture_time_path_on_a_rendered_frame():
    # The vehicle rolls at 1 rad/s.  The frame is captured at t_c = 10.02 s; telemetry has samples at 10.00 and
    # 10.05 s.  Rendering with the attitude at t_c, then using the attitude interpolated at t_c, must give the
    # deck roll; the latest sample (10.05 s) would put 1.7° of vehicle roll into the deck.
    K = np.array([[700.0, 0, 479.5], [0, 700.0, 359.5], [0, 0, 1]])
    tags = [Tag(0, 0.15, 0, 0), Tag(1, 0.45, 0.36, 0.36), Tag(2, 0.45, -0.36, -0.36), Tag(3, 0.45, 0.36, -0.36)]
    layout = PadLayout({t.id: (t.size_m, t.x_m, t.y_m) for t in tags})
    extr = Extrinsics.from_config((0.0, 0.0, 0.1), (0.0, 0.0, 90.0))
    roll_rate = 1.0
    t_c = 10.02
    states = [_state(10.0, 0.1 + roll_rate * 0.0), _state(10.05, 0.1 + roll_rate * 0.05)]
    R_wb_true = rpy_to_matrix(0.1 + roll_rate * 0.02, 0.0, 0.0)
    p_wb = np.array([0.0, 0.0, -3.0])
    deck_roll, deck_pitch = 0.12, -0.07
    R_wp = rpy_to_matrix(deck_roll, deck_pitch, 0.5)
    R_cp, t_cp = camera_from_pad(R_wp, np.zeros(3), R_wb_true @ extr.R_body_cam, p_wb + R_wb_true @ extr.t_body_cam_m)
    img = render_pad(K, None, (960, 720), tags, R_cp, t_cp)
    backend = make_backend(DetectorSettings(quad_decimate=1.0))
    pose = estimate_pad_pose(detect_full(backend, img, DetectorSettings(quad_decimate=1.0), layout.ids), layout, K, None)
    vehicle = interpolate_vehicle(states, t_c)
    d = deck_pose_world(t_c, pose.R_cam_pad, pose.t_cam_pad, extr, vehicle)
    assert d.t_s == t_c
    assert abs(d.roll_rad - deck_roll) < np.radians(0.2) and abs(d.pitch_rad - deck_pitch) < np.radians(0.2)
    latest = interpolate_vehicle(states, states[-1].t_s)
    d_latest = deck_pose_world(t_c, pose.R_cam_pad, pose.t_cam_pad, extr, latest)
    assert abs(d_latest.roll_rad - deck_roll) > np.radians(1.0)
    assert np.linalg.norm(np.array(d.position_ned_m)) < 0.05
