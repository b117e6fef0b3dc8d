"""The SITL downward camera: renders the pad on the deck from the vehicle pose (via :mod:`sitl.render`) and
serves frames with their capture times over TCP (wire format of notes/INTERFACES.md).

Camera pose: R_world_cam = R_world_body · R_body_cam, p_cam = p_body + R_world_body · t_body, with
R_body_cam = Rz(yaw)·Ry(pitch)·Rx(roll) of the scenario's ``extrinsic_rpy_deg`` (the default (0, 0, 90°) is
the camera looking straight down with image-up = forward) and t_body = ``extrinsic_translation_m`` (FRD).
Pad pose: R_world_pad, pad centre from the deck (:mod:`sitl.contact`).  X_cam = R_cam_pad X_pad + t_cam_pad.

Wire format: every frame is the header ``struct.pack("<4sHHIdIII", b"DKCF", 1, format, seq, capture_time_s,
width, height, payload_len)`` followed by the payload (format 0 = raw mono8 row-major, 1 = JPEG).  The
capture time is ``time.monotonic()`` of the host at capture in real time, simulation time in lockstep.  A client
that has not finished reading the previous frame misses the new one (frames are dropped, never queued).

Intrinsics: :meth:`CameraModel.intrinsics` (dict) and :meth:`CameraModel.write_calibration` (an OpenCV
FileStorage YAML with ``image_width``, ``image_height``, ``camera_matrix``, ``distortion_coefficients``,
``fps`` and the extrinsics) for the daemon.

This module is part of the SITL stub: it must never import ``companion``.
"""

from __future__ import annotations

import math
import socket
import struct

import cv2
import numpy as np

from sitl import render
from sitl.physics import rotation_matrix
from sitl.scenario import CameraConfig, DeckConfig

HEADER = struct.Struct("<4sHHIdIII")
MAGIC = b"DKCF"
VERSION = 1
FORMAT_MONO8 = 0
FORMAT_JPEG = 1


def pack_frame(seq: int, capture_time_s: float, image: np.ndarray, fmt: int = FORMAT_MONO8, jpeg_quality: int = 85) -> bytes:
    """One frame on the wire (header + payload)."""
    h, w = image.shape[:2]
    if fmt == FORMAT_JPEG:
        ok, enc = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        payload = enc.tobytes()
    else:
        payload = np.ascontiguousarray(image, dtype=np.uint8).tobytes()
    return HEADER.pack(MAGIC, VERSION, fmt, seq & 0xFFFFFFFF, float(capture_time_s), w, h, len(payload)) + payload


def read_frame(sock: socket.socket) -> tuple[int, float, np.ndarray]:
    """Read one frame from a blocking socket (the reference reader for tests): (seq, capture_time_s, image)."""

    def exact(n: int) -> bytes:
        buf = bytearray()
        while len(buf) < n:
            chunk = sock.recv(n - len(buf))
            if not chunk:
                raise ConnectionError("camera stream closed")
            buf += chunk
        return bytes(buf)

    magic, ver, fmt, seq, t, w, h, n = HEADER.unpack(exact(HEADER.size))
    if magic != MAGIC or ver != VERSION:
        raise ValueError(f"bad frame header {magic!r} v{ver}")
    payload = exact(n)
    if fmt == FORMAT_JPEG:
        img = cv2.imdecode(np.frombuffer(payload, np.uint8), cv2.IMREAD_GRAYSCALE)
    else:
        img = np.frombuffer(payload, np.uint8).reshape(h, w)
    return seq, t, img


class CameraModel:
    """Pinhole camera on the vehicle (scenario intrinsics/extrinsics) rendering the deck's tag pad."""

    def __init__(self, cfg: CameraConfig, deck: DeckConfig, rng: np.random.Generator):
        self.cfg = cfg
        self.deck_cfg = deck
        self.rng = rng
        self.K = np.array([[cfg.fx_px, 0.0, cfg.cx_px], [0.0, cfg.fy_px, cfg.cy_px], [0.0, 0.0, 1.0]])
        self.dist = np.zeros(5)
        self.size = (cfg.width_px, cfg.height_px)
        r, p, y = (math.radians(a) for a in cfg.extrinsic_rpy_deg)
        self.R_body_cam = render.rpy_matrix(r, p, y)
        self.t_body_cam = np.asarray(cfg.extrinsic_translation_m, float)
        self.tags = [render.Tag(int(i), float(s), float(x), float(yy)) for i, s, x, yy in deck.tags]
        self.frames = 0

    def intrinsics(self) -> dict:
        c = self.cfg
        return {"width_px": c.width_px, "height_px": c.height_px, "fx_px": c.fx_px, "fy_px": c.fy_px,
                "cx_px": c.cx_px, "cy_px": c.cy_px, "distortion": [0.0] * 5, "fps": c.fps,
                "extrinsic_translation_m": list(c.extrinsic_translation_m),
                "extrinsic_rpy_deg": list(c.extrinsic_rpy_deg),
                "tags": [list(t) for t in self.deck_cfg.tags]}

    def write_calibration(self, path: str) -> None:
        """OpenCV FileStorage YAML calibration (camera_matrix, distortion_coefficients, image size, fps,
        extrinsics) at ``path``."""
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
        try:
            fs.write("image_width", int(self.cfg.width_px))
            fs.write("image_height", int(self.cfg.height_px))
            fs.write("camera_matrix", self.K)
            fs.write("distortion_coefficients", self.dist.reshape(1, 5))
            fs.write("fps", float(self.cfg.fps))
            fs.write("extrinsic_translation_m", np.asarray(self.cfg.extrinsic_translation_m, float).reshape(1, 3))
            fs.write("extrinsic_rpy_deg", np.asarray(self.cfg.extrinsic_rpy_deg, float).reshape(1, 3))
        finally:
            fs.release()

    def camera_pose(self, vehicle) -> tuple[np.ndarray, np.ndarray]:
        """(R_world_cam, p_world_cam) from a vehicle state (position NED, ZYX Euler)."""
        R_wb = rotation_matrix(vehicle.roll_rad, vehicle.pitch_rad, vehicle.yaw_rad)
        return R_wb @ self.R_body_cam, np.asarray(vehicle.position_ned_m, float) + R_wb @ self.t_body_cam

    def pad_in_camera(self, vehicle, deck) -> tuple[np.ndarray, np.ndarray]:
        """(R_cam_pad, t_cam_pad): the true pad pose in the camera frame."""
        R_wc, p_wc = self.camera_pose(vehicle)
        return render.camera_from_pad(deck.rotation, deck.centre_ned_m, R_wc, p_wc)

    def _occlusion_rect(self, R: np.ndarray, t: np.ndarray, fraction: float):
        if fraction <= 0:
            return None
        h = self.deck_cfg.pad_size_m / 2.0
        pts = np.array([[h, h, 0], [h, -h, 0], [-h, h, 0], [-h, -h, 0]]) @ R.T + t
        if np.any(pts[:, 2] <= 1e-3):
            return None
        uv = (pts @ self.K.T)[:, :2] / pts[:, 2:3]
        w, hh = self.size
        x0, y0 = uv.min(axis=0)
        x1, y1 = uv.max(axis=0)
        x1 = x0 + (x1 - x0) * fraction
        return (float(np.clip(x0 / w, 0, 1)), float(np.clip(y0 / hh, 0, 1)),
                float(np.clip(x1 / w, 0, 1)), float(np.clip(y1 / hh, 0, 1)))

    def render(self, vehicle, deck, occlusion_fraction: float = 0.0, seed: int | None = None) -> np.ndarray:
        """Render the current view (uint8 grey, height × width) with the scenario's noise/blur and occlusion."""
        R, t = self.pad_in_camera(vehicle, deck)
        c = self.cfg
        occl = self._occlusion_rect(R, t, occlusion_fraction)
        degr = None
        if c.noise_std > 0 or c.blur_px > 0 or occl is not None:
            degr = render.Degradations(motion_blur_px=c.blur_px, noise_sigma=c.noise_std, occlusion_rect_frac=occl)
        self.frames += 1
        s = int(self.rng.integers(0, 2**31 - 1)) if seed is None else seed
        return render.render_pad(self.K, None, self.size, self.tags, R, t, quality="fast", degradations=degr,
                                 seed=s, pad_size_m=self.deck_cfg.pad_size_m)


class CameraStreamServer:
    """Non-blocking TCP server of camera frames (drops frames for a client still busy with the previous one)."""

    def __init__(self, port: int = 5600, host: str = "127.0.0.1", sndbuf_bytes: int = 1 << 20):
        self.sndbuf_bytes = int(sndbuf_bytes)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((host, port))
        self.sock.listen(4)
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.clients: dict[socket.socket, list] = {}   # sock -> [buffer, offset]
        self.sent_frames = 0
        self.dropped_frames = 0

    def fileno(self) -> int:
        return self.sock.fileno()

    @property
    def has_clients(self) -> bool:
        return bool(self.clients)

    def accept(self) -> None:
        while True:
            try:
                c, _ = self.sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            c.setblocking(False)
            c.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            c.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, self.sndbuf_bytes)  # bound the kernel queue too
            self.clients[c] = [b"", 0]

    def publish(self, frame: bytes) -> None:
        for c, st in list(self.clients.items()):
            if st[1] < len(st[0]):
                self.dropped_frames += 1
                if st[1] == 0:          # not started yet: replace the stale frame by the newest one
                    st[0] = frame
                continue
            st[0], st[1] = frame, 0
            self.sent_frames += 1
        self.flush()

    def pending(self) -> list[socket.socket]:
        return [c for c, st in self.clients.items() if st[1] < len(st[0])]

    def flush(self) -> None:
        for c, st in list(self.clients.items()):
            buf, off = st
            while off < len(buf):
                try:
                    n = c.send(memoryview(buf)[off:off + (1 << 20)])
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    self._drop_client(c)
                    break
                off += n
            st[1] = off
            if off >= len(buf) and buf:
                st[0], st[1] = b"", 0

    def service_reads(self, readable) -> None:
        """Clients only ever close: a readable client socket that returns EOF is dropped."""
        for c in readable:
            if c not in self.clients:
                continue
            try:
                data = c.recv(4096)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                data = b""
            if not data:
                self._drop_client(c)

    def _drop_client(self, c: socket.socket) -> None:
        self.clients.pop(c, None)
        try:
            c.close()
        except OSError:
            pass

    def close(self) -> None:
        for c in list(self.clients):
            self._drop_client(c)
        self.sock.close()
