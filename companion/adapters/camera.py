"""Camera sources behind one interface: V4L2 device, video file / image sequence, SITL TCP stream.

Every source yields :class:`Frame` objects (capture time on the daemon's monotonic clock — or the file's /
simulation's clock for recordings and lockstep — a sequence number and a grey uint8 image) from
``read()``, which never raises for a device problem:

- ``read()`` returns a Frame, or None when no frame is available now (device unplugged, stream down, timeout);
  the caller simply calls again.  ``exhausted`` becomes True at the end of a file.
- :class:`CameraStats` counts frames, corrupt frames (undecodable, wrong size, unreadable file entries, frames a
  truncated video declares but does not hold), dropped frames (sequence gaps in the SITL stream), reopen
  attempts, and keeps the last error and whether the source is connected.
- An unplugged V4L2 camera or a lost SITL stream is reported (``stats.connected`` False, ``stats.last_error``,
  a log warning) and reopened every ``reopen_interval_s``.

SITL wire format (INTERFACES.md): TCP; per frame a header ``struct "<4sHHIdIII"`` = (b"DKCF", version 1,
format, seq, capture_time_s, width, height, payload_len) then ``payload_len`` bytes; format 0 = raw mono8
(row-major), 1 = JPEG (grey).
"""

from __future__ import annotations

import glob
import logging
import os
import socket
import struct
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

log = logging.getLogger(__name__)

SITL_HEADER = struct.Struct("<4sHHIdIII")
SITL_MAGIC = b"DKCF"
SITL_VERSION = 1
FORMAT_MONO8 = 0
FORMAT_JPEG = 1
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".pgm", ".tif", ".tiff")


@dataclass(frozen=True)
class Frame:
    """One grey frame: ``t_capture_s`` (seconds, the clock of the source — monotonic for live cameras), ``seq``
    (frame counter of the source) and ``image`` (H×W uint8)."""

    t_capture_s: float
    seq: int
    image: np.ndarray


@dataclass
class CameraStats:
    frames: int = 0
    corrupt: int = 0
    dropped: int = 0
    reopens: int = 0
    connected: bool = False
    last_error: str = ""


def to_gray(img: np.ndarray) -> np.ndarray:
    if img.ndim == 2:
        return img if img.dtype == np.uint8 else cv2.convertScaleAbs(img)
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


class CameraSource:
    """Common interface.  Subclasses implement ``read``; ``close`` releases the device."""

    def __init__(self) -> None:
        self.stats = CameraStats()
        self.exhausted = False

    def read(self) -> Frame | None:  # pragma: no cover - interface
        raise TypeError(f"{type(self).__name__} does not implement read()")

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _report(self, message: str) -> None:
        if message != self.stats.last_error:
            log.warning("camera: %s", message)
        self.stats.last_error = message


class _VideoCaptureSource(CameraSource):
    """A source backed by a ``cv2.VideoCapture`` (``self._cap``, None while closed)."""

    _cap = None

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
        self.stats.connected = False


class FileSource(_VideoCaptureSource):
    """A video file (whatever OpenCV opens), a directory of images or a glob pattern of images.

    Timestamps: for videos, the container's presentation time (``CAP_PROP_POS_MSEC``) when it increases,
    else ``seq / fps`` (fps of the container, or ``fps`` given); for images, the file name's stem when it is a
    number (seconds, or nanoseconds when it has ≥ 16 digits), else ``seq / fps``.
    Raises FileNotFoundError / ValueError at construction for a path that is not a readable video or holds
    no image: a bad file is bad input, reported by the caller (exit 2).
    """

    def __init__(self, path: str | os.PathLike, fps: float = 30.0):
        super().__init__()
        self.path = str(path)
        self.fps = float(fps)
        self._seq = 0
        self._cap = None
        self._images: list[str] = []
        self.declared_frames = 0
        p = Path(self.path)
        if p.is_dir():
            self._images = sorted(str(q) for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES)
        elif any(ch in self.path for ch in "*?["):
            self._images = sorted(q for q in glob.glob(self.path) if Path(q).suffix.lower() in IMAGE_SUFFIXES)
        elif not p.exists():
            raise FileNotFoundError(f"{self.path}: no such file")
        elif p.suffix.lower() in IMAGE_SUFFIXES:
            self._images = [self.path]
        if self._images:
            self.declared_frames = len(self._images)
        elif p.is_dir() or any(ch in self.path for ch in "*?["):
            raise ValueError(f"{self.path}: no images ({', '.join(IMAGE_SUFFIXES)}) found")
        else:
            cap = cv2.VideoCapture(self.path)
            if not cap.isOpened():
                raise ValueError(f"{self.path}: OpenCV cannot open it as a video")
            self._cap = cap
            container_fps = cap.get(cv2.CAP_PROP_FPS)
            if container_fps and np.isfinite(container_fps) and container_fps > 0:
                self.fps = float(container_fps)
            self.declared_frames = max(int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0), 0)
        self.stats.connected = True
        self._last_t = -np.inf

    def _image_time(self, name: str, seq: int) -> float:
        stem = Path(name).stem
        try:
            v = float(stem)
        except ValueError:
            return seq / self.fps
        digits = sum(c.isdigit() for c in stem)
        return v * 1e-9 if digits >= 16 else v

    def read(self) -> Frame | None:
        if self.exhausted:
            return None
        if self._images:
            while self._seq < len(self._images):
                name = self._images[self._seq]
                seq = self._seq
                self._seq += 1
                img = cv2.imread(name, cv2.IMREAD_UNCHANGED)
                if img is None or img.size == 0:
                    self.stats.corrupt += 1
                    self._report(f"{name}: unreadable image")
                    continue
                self.stats.frames += 1
                return Frame(self._image_time(name, seq), seq, to_gray(img))
            self.exhausted = True
            return None
        cap = self._cap
        failures = 0
        while True:
            ok, img = cap.read()
            if ok and img is not None and img.size > 0:
                seq = self._seq
                self._seq += 1
                t_ms = cap.get(cv2.CAP_PROP_POS_MSEC)
                t = t_ms / 1000.0 if t_ms is not None and np.isfinite(t_ms) else -np.inf
                if not t > self._last_t:
                    t = seq / self.fps
                self._last_t = t
                self.stats.frames += 1
                return Frame(t, seq, to_gray(img))
            # A failed read: either the end, or a frame that does not decode.  Skip ahead a few frames.
            pos = int(cap.get(cv2.CAP_PROP_POS_FRAMES) or 0)
            failures += 1
            if self.declared_frames and pos < self.declared_frames - 1 and failures <= 3:
                self.stats.corrupt += 1
                self._seq += 1
                cap.set(cv2.CAP_PROP_POS_FRAMES, pos + 1)
                continue
            missing = self.declared_frames - (self.stats.frames + self.stats.corrupt)
            if missing > 0:
                self.stats.corrupt += missing
                self._report(f"{self.path}: video ends after {self.stats.frames} readable frames, "
                             f"{self.declared_frames} declared (truncated or corrupt)")
            self.exhausted = True
            return None


class V4L2Source(_VideoCaptureSource):
    """A V4L2 camera through ``cv2.VideoCapture(device, CAP_V4L2)``; reopened when it goes away.

    Capture time: the driver's buffer timestamp (``CAP_PROP_POS_MSEC``, CLOCK_MONOTONIC on V4L2) when it lies
    within 1 s of ``time.monotonic()``, else the monotonic time at which ``read`` returned.
    ``exposure`` < 0 leaves auto exposure on; otherwise manual exposure with that absolute value.
    """

    def __init__(self, device: str, width_px: int, height_px: int, fps: float, exposure: float = -1.0,
                 reopen_interval_s: float = 1.0, open_now: bool = True):
        super().__init__()
        self.device = device
        self.width_px, self.height_px, self.fps = int(width_px), int(height_px), float(fps)
        self.exposure = float(exposure)
        self.reopen_interval_s = float(reopen_interval_s)
        self._cap = None
        self._seq = 0
        self._next_open_s = 0.0
        if open_now:
            self._open()

    def _open(self) -> bool:
        self._next_open_s = time.monotonic() + self.reopen_interval_s
        self.stats.reopens += 1
        if not str(self.device).isdigit() and not os.path.exists(self.device):
            self._report(f"{self.device}: no such device (unplugged?)")
            self.stats.connected = False
            return False
        dev = int(self.device) if str(self.device).isdigit() else self.device
        cap = cv2.VideoCapture(dev, cv2.CAP_V4L2)
        if not cap.isOpened():
            cap.release()
            self._report(f"{self.device}: cannot open")
            self.stats.connected = False
            return False
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width_px)
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height_px)
        cap.set(cv2.CAP_PROP_FPS, self.fps)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        if self.exposure >= 0:
            cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1)  # V4L2 manual mode
            cap.set(cv2.CAP_PROP_EXPOSURE, self.exposure)
        else:
            cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 3)  # V4L2 aperture-priority auto
        self._cap = cap
        self.stats.connected = True
        self.stats.last_error = ""
        log.info("camera: %s opened", self.device)
        return True

    def read(self) -> Frame | None:
        if self._cap is None:
            if time.monotonic() < self._next_open_s or not self._open():
                return None
        ok, img = self._cap.read()
        now = time.monotonic()
        if not ok or img is None or img.size == 0:
            self._report(f"{self.device}: read failed, camera lost; reopening every {self.reopen_interval_s:g} s")
            self._cap.release()
            self._cap = None
            self.stats.connected = False
            self._next_open_s = now + self.reopen_interval_s
            return None
        t_ms = self._cap.get(cv2.CAP_PROP_POS_MSEC)
        t = t_ms / 1000.0 if t_ms and abs(t_ms / 1000.0 - now) < 1.0 else now
        seq = self._seq
        self._seq += 1
        self.stats.frames += 1
        return Frame(t, seq, to_gray(img))


class SitlSource(CameraSource):
    """Client of the SITL camera stream (TCP, INTERFACES.md wire format); reconnects when the stream drops.

    ``capture_time_s`` of the header is used as is (host monotonic time in real-time mode, simulation time in
    lockstep).  Sequence gaps count as dropped frames; a bad magic/version, a size mismatch or an undecodable
    JPEG counts as corrupt (the connection is re-established after a bad header, since framing is lost).
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 5600, reopen_interval_s: float = 1.0,
                 timeout_s: float = 1.0):
        super().__init__()
        self.host, self.port = host, int(port)
        self.reopen_interval_s = float(reopen_interval_s)
        self.timeout_s = float(timeout_s)
        self._sock: socket.socket | None = None
        self._buf = bytearray()
        self._next_open_s = 0.0
        self._last_seq: int | None = None

    def _connect(self) -> bool:
        self._next_open_s = time.monotonic() + self.reopen_interval_s
        self.stats.reopens += 1
        try:
            s = socket.create_connection((self.host, self.port), timeout=self.timeout_s)
        except OSError as e:
            self._report(f"SITL camera {self.host}:{self.port}: {e.strerror or e}")
            self.stats.connected = False
            return False
        s.settimeout(self.timeout_s)
        self._sock = s
        self._buf.clear()
        self.stats.connected = True
        self.stats.last_error = ""
        return True

    def _drop(self, why: str) -> None:
        self._report(f"SITL camera {self.host}:{self.port}: {why}; reconnecting")
        if self._sock is not None:
            try:
                self._sock.close()
            except OSError:
                pass
        self._sock = None
        self.stats.connected = False
        self._next_open_s = time.monotonic() + self.reopen_interval_s

    def _fill(self, n: int) -> bool:
        """Buffer at least ``n`` bytes; False on timeout (what arrived stays buffered) or a dropped stream."""
        while len(self._buf) < n:
            try:
                chunk = self._sock.recv(max(65536, n - len(self._buf)))
            except socket.timeout:
                return False
            except OSError as e:
                self._drop(str(e.strerror or e))
                return False
            if not chunk:
                self._drop("stream closed")
                return False
            self._buf += chunk
        return True

    def read(self) -> Frame | None:
        if self._sock is None:
            if time.monotonic() < self._next_open_s or not self._connect():
                return None
        if not self._fill(SITL_HEADER.size):
            return None
        magic, version, fmt, seq, t_cap, w, h, n = SITL_HEADER.unpack(bytes(self._buf[:SITL_HEADER.size]))
        if magic != SITL_MAGIC or version != SITL_VERSION or n > 64 * 1024 * 1024:
            self.stats.corrupt += 1
            self._drop(f"bad frame header (magic {magic!r}, version {version})")
            return None
        if not self._fill(SITL_HEADER.size + n):
            return None
        frame_bytes = bytes(self._buf[:SITL_HEADER.size + n])
        del self._buf[:SITL_HEADER.size + n]
        payload = frame_bytes[SITL_HEADER.size:]
        if self._last_seq is not None and seq > self._last_seq + 1:
            self.stats.dropped += seq - self._last_seq - 1
        self._last_seq = seq
        img = None
        if fmt == FORMAT_MONO8 and len(payload) == w * h:
            img = np.frombuffer(payload, np.uint8).reshape(h, w).copy()
        elif fmt == FORMAT_JPEG:
            dec = cv2.imdecode(np.frombuffer(payload, np.uint8), cv2.IMREAD_GRAYSCALE)
            if dec is not None and dec.shape == (h, w):
                img = dec
        if img is None:
            self.stats.corrupt += 1
            self._report(f"SITL camera: corrupt frame {seq} (format {fmt}, {len(payload)} bytes, {w}x{h})")
            return None
        self.stats.frames += 1
        return Frame(float(t_cap), int(seq), img)

    def close(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            except OSError:
                pass
            self._sock = None
        self.stats.connected = False


def encode_sitl_frame(seq: int, capture_time_s: float, image: np.ndarray, jpeg_quality: int = 0) -> bytes:
    """One frame in the SITL wire format (used by tests; the SITL has its own writer)."""
    h, w = image.shape[:2]
    if jpeg_quality > 0:
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        payload, fmt = buf.tobytes(), FORMAT_JPEG
    else:
        payload, fmt = np.ascontiguousarray(image, np.uint8).tobytes(), FORMAT_MONO8
    return SITL_HEADER.pack(SITL_MAGIC, SITL_VERSION, fmt, seq, capture_time_s, w, h, len(payload)) + payload


def make_camera(cfg, video_path: str | None = None) -> CameraSource:
    """The source the camera config asks for (``video_path`` overrides to a file source)."""
    if video_path or cfg.source == "file":
        return FileSource(video_path or cfg.video_path, cfg.fps)
    if cfg.source == "v4l2":
        return V4L2Source(cfg.device, cfg.width_px, cfg.height_px, cfg.fps, cfg.exposure, cfg.reopen_interval_s)
    return SitlSource(cfg.sitl_host, cfg.sitl_port, cfg.reopen_interval_s, cfg.read_timeout_s)
