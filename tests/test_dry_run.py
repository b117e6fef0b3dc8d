"""`companion dry-run` over a short rendered video of a deck moving with sitl.sea.paper_harsh."""

from __future__ import annotations

import csv
import json
import struct

import cv2
import numpy as np
import pytest

from companion.adapters.calibration import write_opencv_calibration
from companion.cli import main as cli
from companion.recorder import read_ticks
from companion.pipeline.geometry import matrix_to_quat, rpy_to_matrix
from companion.schema.vision import DEFAULT_PAD
from sitl.render import R_DOWN_CAM, Degradations, Tag, camera_from_pad, render_pad
from sitl.sea import paper_harsh

W, H, FPS = 640, 480, 30.0
K = np.array([[560.0, 0, 319.5], [0, 560.0, 239.5], [0, 0, 1]])
TAGS = [Tag(t.id, t.size_m, t.x_m, t.y_m) for t in DEFAULT_PAD]
N = 75
VEH_ROLL = 0.08


def _render_video(path, vehicle_roll=0.0, n=N):
    sea = paper_harsh(seed=3)
    t = np.arange(n) / FPS + 20.0
    motion = sea.sample(t)
    R_wb = rpy_to_matrix(vehicle_roll, 0.0, 0.0)
    # Camera: body FRD at NED origin (extrinsics: 0.1 m below the body origin, looking down, image-up forward).
    R_wc = R_wb @ R_DOWN_CAM
    p_wc = R_wb @ np.array([0.0, 0.0, 0.1])
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), FPS, (W, H), isColor=False)
    for k in range(n):
        R_wp = rpy_to_matrix(motion.roll_rad[k], motion.pitch_rad[k], 0.3)
        R_cp, t_cp = camera_from_pad(R_wp, np.array([0.1, -0.05, 3.0 + motion.heave_m[k]]), R_wc, p_wc)
        vw.write(render_pad(K, None, (W, H), TAGS, R_cp, t_cp, degradations=Degradations(noise_sigma=1.0), seed=k))
    vw.release()
    return motion


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    d = tmp_path_factory.mktemp("dry")
    p = d / "deck.avi"
    motion = _render_video(p)
    calib = d / "cam.yaml"
    write_opencv_calibration(calib, K, np.zeros(5), W, H)
    return p, calib, motion


def _read_rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_dry_run_json_csv_and_report(video, tmp_path, capsys):
    p, calib, motion = video
    out = tmp_path / "out"
    rc = cli(["dry-run", "--video", str(p), "--calib", str(calib), "--output", str(out), "--json"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    summary = json.loads(captured.out)
    assert summary["frames"] == N and summary["detected"] >= N - 2 and summary["corrupt"] == 0
    true_tilt = np.degrees(motion.tilt_rad)
    assert abs(summary["tilt_deg"]["max"] - true_tilt.max()) < 0.5
    assert abs(summary["tilt_deg"]["median"] - np.median(true_tilt)) < 0.5
    assert "dry-run [" in captured.err  # progress bar on stderr
    rows = _read_rows(out / "frames.csv")
    assert len(rows) == N
    roll = np.array([float(r["deck_roll_rad"]) for r in rows if r["deck_roll_rad"]])
    assert np.max(np.abs(roll - motion.roll_rad[: len(roll)])) < np.radians(0.5)
    for key in ("forecast_tilt_0.25s_rad", "forecast_tilt_1s_rad", "setpoint_vn_m_s", "setpoint_yaw_rate_rad_s",
                "tag_ids", "reprojection_error_px"):
        assert key in rows[0]
    # The daemon's own tick ran: the mission's gates (arming, pre-stream, offboard entry acknowledged by the replay
    # port), then the MPC toward the pad; from the first setpoint on, every frame carries a finite one.
    first = next(i for i, r in enumerate(rows) if r["setpoint_vd_m_s"] != "")
    assert first < 10 and all(np.isfinite(float(r["setpoint_vd_m_s"])) for r in rows[first:])
    ticks = read_ticks(out)
    assert {"PRESTREAM", "ENGAGING", "ALIGN"} <= set(ticks["phase"]) and "start_offboard" in ticks["actions"]
    mpc = [i for i, p in enumerate(ticks["phase"]) if p == "ALIGN"]
    assert all(ticks["mpc_status"][i] != "" and ticks["sp_sent"][i] == 1 for i in mpc)
    assert summary["setpoints"] == sum(ticks["sp_sent"]) and summary["ticks"] == len(ticks["t_s"])
    assert (out / "report.png").stat().st_size > 10_000


def test_truncated_video_is_processed_and_counted(video, tmp_path, capsys):
    p, calib, _ = video
    cut = tmp_path / "cut.avi"
    data = p.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])
    rc = cli(["dry-run", "--video", str(cut), "--calib", str(calib), "--output", str(tmp_path / "o"), "--json",
              "--no-mpc"])
    summary = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert 0 < summary["frames"] < N and summary["corrupt"] > 0
    assert summary["frames"] + summary["corrupt"] == N


def test_telemetry_csv_moves_the_camera(tmp_path, capsys):
    p = tmp_path / "tilted.avi"
    motion = _render_video(p, vehicle_roll=VEH_ROLL, n=12)
    calib = tmp_path / "cam.yaml"
    write_opencv_calibration(calib, K, np.zeros(5), W, H)
    tel = tmp_path / "tel.csv"
    q = matrix_to_quat(rpy_to_matrix(VEH_ROLL, 0.0, 0.0))
    with open(tel, "w") as f:
        f.write("t_s,x_m,y_m,z_m,qw,qx,qy,qz\n")
        for t in np.arange(-0.5, 1.5, 0.02):
            f.write(f"{t:.3f},0,0,0,{q[0]},{q[1]},{q[2]},{q[3]}\n")
    for args, expect_ok in ((["--telemetry", str(tel)], True), ([], False)):
        out = tmp_path / ("with" if args else "without")
        assert cli(["dry-run", "--video", str(p), "--calib", str(calib), "--output", str(out), "--no-mpc"] + args) == 0
        rows = _read_rows(out / "frames.csv")
        roll = np.array([float(r["deck_roll_rad"]) for r in rows])
        err = np.max(np.abs(roll - motion.roll_rad[: len(roll)]))
        assert (err < np.radians(0.5)) == expect_ok, err
    capsys.readouterr()


def test_tlog_telemetry(tmp_path, capsys):
    from pymavlink.dialects.v20 import common as mavlink2

    p = tmp_path / "tilted.avi"
    motion = _render_video(p, vehicle_roll=VEH_ROLL, n=8)
    calib = tmp_path / "cam.yaml"
    write_opencv_calibration(calib, K, np.zeros(5), W, H)
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    q = matrix_to_quat(rpy_to_matrix(VEH_ROLL, 0.0, 0.0))
    tlog = tmp_path / "flight.tlog"
    with open(tlog, "wb") as f:
        for k in range(60):
            boot_ms = 5000 + 20 * k
            for msg in (mavlink2.MAVLink_attitude_quaternion_message(boot_ms, *q, 0, 0, 0),
                        mavlink2.MAVLink_local_position_ned_message(boot_ms, 0, 0, 0, 0, 0, 0)):
                f.write(struct.pack(">Q", int(1.7e15) + boot_ms * 1000) + msg.pack(mav))
    out = tmp_path / "o"
    # The first telemetry message is aligned with the first frame (video t = 0).
    assert cli(["dry-run", "--video", str(p), "--calib", str(calib), "--telemetry", str(tlog), "--output", str(out),
                "--no-mpc"]) == 0
    rows = _read_rows(out / "frames.csv")
    roll = np.array([float(r["deck_roll_rad"]) for r in rows])
    assert np.max(np.abs(roll - motion.roll_rad[: len(roll)])) < np.radians(0.5)
    capsys.readouterr()


@pytest.mark.parametrize("case", ["missing_video", "junk_video", "bad_calib", "bad_telemetry", "junk_tlog",
                                  "bad_config"])
def test_unreadable_input_exits_2_with_the_reason(video, tmp_path, capsys, case):
    p, calib, _ = video
    args = ["dry-run", "--video", str(p), "--calib", str(calib), "--output", str(tmp_path / "o")]
    if case == "missing_video":
        args[2] = str(tmp_path / "nope.avi")
        reason = "no such file"
    elif case == "junk_video":
        junk = tmp_path / "junk.avi"
        junk.write_bytes(b"RIFF" + b"\x00" * 200)
        args[2] = str(junk)
        reason = "cannot open"
    elif case == "bad_calib":
        bad = tmp_path / "c.yaml"
        bad.write_text("camera_matrix: {rows: 3, cols: 3, data: [1, 2]}\ndistortion_coefficients: {rows: 1, cols: 5, "
                       "data: [0, 0, 0, 0, 0]}\n")
        args[4] = str(bad)
        reason = "camera_matrix"
    elif case == "bad_telemetry":
        tel = tmp_path / "t.csv"
        tel.write_text("t_s,x_m,y_m,z_m,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n0.1,0,zero,0,1,0,0,0\n")
        args += ["--telemetry", str(tel)]
        reason = "t.csv:3"
    elif case == "junk_tlog":
        tl = tmp_path / "x.tlog"
        tl.write_bytes(b"\x01\x02" * 50)
        args += ["--telemetry", str(tl)]
        reason = "x.tlog"
    else:
        cfgf = tmp_path / "site.yaml"
        cfgf.write_text("version: 1\nvision:\n  detector: sift\n")
        args += ["--config", str(cfgf)]
        reason = "vision.detector"
    assert cli(args) == 2
    assert reason in capsys.readouterr().err
