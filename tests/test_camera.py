"""Camera sources: video file (and a truncated one), image sequence, unplugged V4L2 device, SITL TCP stream."""

from __future__ import annotations

import socket
import threading
import time

import cv2
import numpy as np
import pytest

from companion.adapters.camera import FileSource, SitlSource, V4L2Source, encode_sitl_frame, SITL_HEADER


def _frames(n, w=160, h=120):
    out = []
    for i in range(n):
        img = np.full((h, w), 40, np.uint8)
        cv2.putText(img, str(i), (20, 80), cv2.FONT_HERSHEY_SIMPLEX, 2.0, 220, 3)
        out.append(img)
    return out


def _write_avi(path, frames, fps=30.0):
    h, w = frames[0].shape
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h), isColor=False)
    assert vw.isOpened()
    for f in frames:
        vw.write(f)
    vw.release()


def test_video_file_frames_and_timestamps(tmp_path):
    p = tmp_path / "v.avi"
    _write_avi(p, _frames(20), fps=25.0)
    src = FileSource(p)
    got = []
    while (f := src.read()) is not None:
        got.append(f)
    assert len(got) == 20 and src.exhausted and src.stats.corrupt == 0
    t = np.array([f.t_capture_s for f in got])
    assert np.allclose(np.diff(t), 1 / 25.0, atol=1e-3)
    assert got[0].image.ndim == 2 and got[0].image.dtype == np.uint8


def test_truncated_video_counts_the_missing_frames_and_ends_cleanly(tmp_path):
    p = tmp_path / "v.avi"
    _write_avi(p, _frames(30))
    data = p.read_bytes()
    p.write_bytes(data[: int(len(data) * 0.5)])
    src = FileSource(p)
    n = 0
    while src.read() is not None:
        n += 1
    assert 0 < n < 30
    assert src.exhausted
    assert src.stats.corrupt >= 30 - n - 1 and src.stats.corrupt > 0


def test_image_sequence_with_times_in_names_and_a_corrupt_file(tmp_path):
    for i, img in enumerate(_frames(5)):
        cv2.imwrite(str(tmp_path / f"{100 + i * 0.04:.3f}.png"), img)
    (tmp_path / "100.050.png").write_bytes(b"not a png")
    src = FileSource(tmp_path)
    got = []
    while (f := src.read()) is not None:
        got.append(f)
    assert [round(f.t_capture_s, 3) for f in got] == [100.0, 100.04, 100.08, 100.12, 100.16]
    assert src.stats.corrupt == 1 and src.stats.frames == 5


def test_bad_paths_are_bad_input(tmp_path):
    with pytest.raises(FileNotFoundError):
        FileSource(tmp_path / "missing.avi")
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"\x00" * 100)
    with pytest.raises(ValueError):
        FileSource(junk)
    with pytest.raises(ValueError):
        FileSource(tmp_path / "*.png")


def test_unplugged_v4l2_camera_is_reported_and_retried(tmp_path):
    dev = str(tmp_path / "video9")
    src = V4L2Source(dev, 640, 480, 30.0, reopen_interval_s=0.01)
    assert src.read() is None
    assert not src.stats.connected and dev in src.stats.last_error
    time.sleep(0.03)
    assert src.read() is None
    assert src.stats.reopens >= 2


class _Server:
    def __init__(self, port=0):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", port))
        self.sock.listen(1)
        self.port = self.sock.getsockname()[1]

    def serve(self, chunks):
        def run():
            conn, _ = self.sock.accept()
            for c in chunks:
                conn.sendall(c)
            conn.close()
            self.sock.close()
        th = threading.Thread(target=run, daemon=True)
        th.start()
        return th


def test_sitl_stream_raw_jpeg_gaps_corrupt_and_reconnect():
    imgs = _frames(4)
    bad_jpeg = SITL_HEADER.pack(b"DKCF", 1, 1, 5, 0.5, 160, 120, 10) + b"\xff\xd8garbage!"
    srv = _Server()
    th = srv.serve([encode_sitl_frame(1, 0.1, imgs[0]), encode_sitl_frame(2, 0.2, imgs[1], jpeg_quality=90),
                    encode_sitl_frame(4, 0.4, imgs[2]), bad_jpeg])
    src = SitlSource("127.0.0.1", srv.port, reopen_interval_s=0.01, timeout_s=2.0)
    frames = [src.read() for _ in range(4)]
    assert [f.seq for f in frames[:3]] == [1, 2, 4] and frames[3] is None
    assert np.array_equal(frames[0].image, imgs[0])
    assert np.mean(np.abs(frames[1].image.astype(int) - imgs[1])) < 3
    assert frames[2].t_capture_s == 0.4
    assert src.stats.dropped == 1 and src.stats.corrupt == 1
    th.join(2.0)
    assert src.read() is None and not src.stats.connected  # stream closed: reported, no exception
    srv2 = _Server(srv.port)
    th2 = srv2.serve([encode_sitl_frame(9, 0.9, imgs[3])])
    deadline = time.monotonic() + 5.0
    f = None
    while f is None and time.monotonic() < deadline:
        f = src.read()
    assert f is not None and f.seq == 9 and src.stats.connected
    th2.join(2.0)
    src.close()
