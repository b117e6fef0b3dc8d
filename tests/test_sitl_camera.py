"""SITL camera: a rendered frame gives back the true deck pose through OpenCV (detect tag corners, solvePnP),
the TCP stream carries capture times and drops frames for slow readers, the calibration YAML is OpenCV's."""

from __future__ import annotations

import dataclasses
import math
import socket
import threading
import time

import cv2
import numpy as np
import pytest

from sitl import render
from sitl.camera_server import read_frame
from sitl.physics import euler_from_matrix
from sitl.scenario import CameraConfig, Scenario, SeaConfig, StartConfig, WindConfig, load_scenario
from sitl.server import SitlServer
from sitl.world import World

pytestmark = pytest.mark.timeout(60)


def detect(img: np.ndarray) -> dict[int, np.ndarray]:
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11),
                                  cv2.aruco.DetectorParameters())
    corners, ids, _ = det.detectMarkers(img)
    if ids is None:
        return {}
    return {int(i): c.reshape(4, 2) for i, c in zip(ids.ravel(), corners)}


def deck_from_image(world: World, img: np.ndarray):
    """World-frame deck pose (R_world_pad, pad centre) from the image and the vehicle's true camera pose."""
    cam = world.camera()
    found = detect(img)
    tags = {t.id: t for t in cam.tags}
    obj, pix = [], []
    for i, c in found.items():
        obj.append(render.tag_corners_pad(tags[i]))
        pix.append(c)
    assert len(found) >= 2, f"only {sorted(found)} detected"
    ok, rvec, tvec = cv2.solvePnP(np.concatenate(obj), np.concatenate(pix).astype(np.float64), cam.K, None,
                                  flags=cv2.SOLVEPNP_ITERATIVE)
    assert ok
    R_cam_pad, _ = cv2.Rodrigues(rvec)
    R_wc, p_wc = cam.camera_pose(world.vehicle_state)
    return R_wc @ R_cam_pad, p_wc + R_wc @ tvec.ravel(), found


@pytest.mark.parametrize("seed, pos, yaw_deg", [(1, (0.2, -0.1, -3.0), 25.0), (2, (-0.3, 0.2, -5.0), -60.0)])
def test_rendered_frame_gives_true_deck_pose(seed, pos, yaw_deg):
    sc = dataclasses.replace(load_scenario("paper-harsh"), wind=WindConfig(),
                             start=StartConfig(on_deck=False, position_ned_m=pos, yaw_deg=yaw_deg))
    w = World(sc, seed=seed)
    w.run_until(3.0)
    d = w.deck_state
    assert d.tilt_rad > math.radians(3)                         # a genuinely tilted deck
    img = w.render_camera()
    assert img.shape == (sc.camera.height_px, sc.camera.width_px) and img.dtype == np.uint8
    R_wp, c_w, found = deck_from_image(w, img)
    roll, pitch, yaw = euler_from_matrix(R_wp)
    assert roll == pytest.approx(d.roll_rad, abs=math.radians(1.0))
    assert pitch == pytest.approx(d.pitch_rad, abs=math.radians(1.0))
    assert abs(math.remainder(yaw - math.radians(sc.deck.heading_deg), 2 * math.pi)) < math.radians(1.0)
    assert np.linalg.norm(c_w - d.centre_ned_m) < 0.03


def test_occlusion_event_hides_the_pad():
    sc = dataclasses.replace(load_scenario("tag-occlusion"), start=StartConfig(on_deck=False, position_ned_m=(0, 0, -3)))
    w = World(sc, seed=0)
    w.run_until(39.0, dt_s=0.5)
    assert len(detect(w.render_camera())) >= 2
    w.run_until(41.0, dt_s=0.5)
    assert w.occlusion_fraction() == 1.0
    assert detect(w.render_camera()) == {}


def test_calibration_yaml_is_opencv_filestorage(tmp_path):
    w = World(load_scenario("calm"))
    path = tmp_path / "cam.yaml"
    w.camera().write_calibration(str(path))
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    K = fs.getNode("camera_matrix").mat()
    assert np.allclose(K, w.camera().K)
    assert int(fs.getNode("image_width").real()) == 1280 and int(fs.getNode("image_height").real()) == 720
    assert fs.getNode("distortion_coefficients").mat().shape == (1, 5)
    fs.release()


def test_tcp_stream_capture_times_and_slow_reader_drops():
    cam = CameraConfig(width_px=320, height_px=240, fx_px=250, fy_px=250, cx_px=159.5, cy_px=119.5, fps=30.0,
                       jitter_s=0.002, latency_s=0.05, noise_std=1.0)
    sc = Scenario(name="cam-test", sea=SeaConfig(model="calm"), camera=cam,
                  start=StartConfig(on_deck=False, position_ned_m=(0.0, 0.0, -2.0)))
    srv = SitlServer(sc, mavlink_url="udpin://127.0.0.1:0", gcs_url=None, camera_port=0).start()
    try:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 32768)     # a reader with a small kernel buffer
        s.connect(("127.0.0.1", srv.camera_port))
        s.settimeout(5.0)
        frames = []
        for _ in range(20):
            seq, t_cap, img = read_frame(s)
            frames.append((seq, t_cap, time.monotonic()))
            assert img.shape == (240, 320)
        seqs = [f[0] for f in frames]
        caps = np.array([f[1] for f in frames])
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
        assert np.all(np.diff(caps) > 0)
        assert np.median(np.diff(caps)) == pytest.approx(1 / 30, rel=0.15)
        # capture times are on this host's CLOCK_MONOTONIC and precede delivery by at least the latency
        ages = np.array([f[2] - f[1] for f in frames])
        assert np.all(ages >= cam.latency_s - 1e-3) and np.all(ages < 2.0)
        assert len(detect(img)) >= 1
        time.sleep(1.0)                                          # a slow reader ...
        later = [read_frame(s)[0] for _ in range(6)]   # what the kernel buffers held, then the newest
        assert later == sorted(later)
        assert later[-1] - frames[-1][0] >= 10                    # ... misses frames instead of queueing them
        assert srv.camera_server.dropped_frames > 0
        s.close()
    finally:
        srv.stop()
    assert srv.error is None


def test_lockstep_camera_schedule_fps_jitter_latency_and_determinism():
    sc = dataclasses.replace(load_scenario("calm"), wind=WindConfig(),
                             camera=CameraConfig(width_px=160, height_px=120, fx_px=120, fy_px=120, cx_px=79.5,
                                                 cy_px=59.5, fps=20.0, jitter_s=0.003, latency_s=0.06),
                             start=StartConfig(on_deck=False, position_ned_m=(0.0, 0.0, -2.0)))

    def run():
        w = World(sc, seed=3)
        w.enable_camera()
        got = []
        for _ in range(40):
            w.step(0.05)
            for t_cap, seq, img in w.camera_frames():
                assert w.t_s - t_cap >= 0.06 - 1e-9              # delivered after the latency, not before
                got.append((t_cap, seq, img))
        return got

    a, b = run(), run()
    caps = np.array([f[0] for f in a])
    assert len(a) == pytest.approx(2.0 * 20, abs=3)
    assert np.median(np.diff(caps)) == pytest.approx(0.05, abs=0.006)
    assert np.std(np.diff(caps)) > 0.0005                             # jittered
    assert [f[1] for f in a] == list(range(1, len(a) + 1))
    assert all(np.array_equal(x[2], y[2]) and x[0] == y[0] for x, y in zip(a, b))


def test_jpeg_frames_round_trip_and_extreme_camera_still_sees_the_pad():
    from sitl.camera_server import FORMAT_JPEG, HEADER, pack_frame

    sc = dataclasses.replace(load_scenario("extreme"), wind=WindConfig(),
                             start=StartConfig(on_deck=False, position_ned_m=(0.0, 0.0, -4.0)))
    w = World(sc, seed=0)
    w.run_until(1.0)
    img = w.render_camera()                                   # noise 4, blur 2 px
    assert len(detect(img)) >= 2
    buf = pack_frame(7, 12.5, img, FORMAT_JPEG, 80)
    magic, ver, fmt, seq, t, width, height, n = HEADER.unpack(buf[:HEADER.size])
    assert (magic, ver, fmt, seq, t, width, height) == (b"DKCF", 1, FORMAT_JPEG, 7, 12.5, 1280, 720)
    assert n == len(buf) - HEADER.size and n < img.size / 3
    a, b = socket.socketpair()
    sender = threading.Thread(target=a.sendall, args=(buf,), daemon=True)   # the payload may exceed the buffer
    sender.start()
    try:
        seq2, t2, img2 = read_frame(b)
        sender.join(5.0)
    finally:
        a.close()
        b.close()
    assert (seq2, t2) == (7, 12.5) and img2.shape == img.shape
    assert np.mean(np.abs(img2.astype(int) - img.astype(int))) < 6.0
