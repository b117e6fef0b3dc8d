"""The flight record: one directory per run, crash-safe.

Layout of ``<recorder.directory>/<UTC time>-<name>/``:

- ``ticks.csv`` — one row per control tick (columns :data:`companion.core.RECORD_COLUMNS`): ``t_s`` (daemon monotonic
  seconds, the PlotJuggler time axis) and the FC's ``time_boot_ms``, vehicle state, deck pose, forecast, MPC terms,
  setpoint, phase (also as ``phase_code``), loop timing.  Plain CSV with a header: PlotJuggler's CSV loader opens it
  and offers ``t_s`` as the time column.
- ``events.log`` — one line per event: ``<t_s> <UTC wall time> <text>``.
- ``config.yaml`` — the configuration the run used; ``meta.json`` — command line, versions, clock origin.
- ``summary.json`` — written at the end (phases, touchdown, counters); absent after a crash.
- ``telemetry.csv`` — every vehicle state the FC sent (``t_s, fc_time_boot_ms, x_m, y_m, z_m, vx_m_s, vy_m_s,
  vz_m_s, qw, qx, qy, qz, ax_m_s2, ay_m_s2, az_m_s2, yaw_rate_rad_s``, NED, body FRD → NED quaternion; exact
  decimal representations): the telemetry file ``companion dry-run`` reads.
- optional camera recording (``recorder.record_camera``): ``camera/<t_capture_s>.jpg`` — one image per recorded
  frame named by its capture time (daemon monotonic seconds, zero-padded so that name order is time order), which
  ``companion dry-run``'s image-directory source uses as the frame time — and ``camera/frames.csv`` (``seq,
  t_capture_s, file, t_received_s``: when the frame reached the companion).  Replay a flight with
  ``companion dry-run --flight RUN`` (or ``--video RUN/camera --telemetry RUN/telemetry.csv --telemetry-offset-s
  0``).  Frames are encoded on a writer thread behind a bounded queue: when the disk cannot keep up frames are
  dropped (counted in ``camera_dropped``), the capture thread is never delayed — except with ``block=True``
  (lockstep simulation: nothing is real-time, nothing may be dropped); ``lossless=True`` writes PNG.

Crash safety: rows and events are written through line-buffered files, and a flush + ``os.fsync`` happens whenever
``flush_interval_s`` (≤ 0.1 s) has passed since the last one, so a kill -9 or power cut loses at most the last
``flush_interval_s`` of data (plus a partly written last line, which :func:`read_ticks` skips).  Each JPEG is
written to a temporary name and renamed, so a crash never leaves a torn image.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import threading
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable

from companion.core import RECORD_COLUMNS

TELEMETRY_COLUMNS = ("t_s", "fc_time_boot_ms", "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "qw", "qx", "qy",
                     "qz", "ax_m_s2", "ay_m_s2", "az_m_s2", "yaw_rate_rad_s")


def _utc_stamp() -> str:
    return datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")[:-4] + "Z"


class Recorder:
    """Writes one run directory.  Thread-safe (the control loop writes rows, other threads write events/frames)."""

    def __init__(self, root: str | Path, name: str = "run", flush_interval_s: float = 0.1,
                 columns: Iterable[str] = RECORD_COLUMNS, clock=time.monotonic, exact_dir: bool = False):
        """``exact_dir``: write into ``root`` itself (created if needed; ``companion dry-run --output``) instead of
        a new ``<UTC time>-<name>`` directory under it."""
        if exact_dir:
            self.dir = Path(root)
            self.dir.mkdir(parents=True, exist_ok=True)
        else:
            stamp = _utc_stamp()
            self.dir = Path(root) / f"{stamp}-{name}"
            suffix = 1
            while self.dir.exists():
                suffix += 1
                self.dir = Path(root) / f"{stamp}-{name}-{suffix}"
            self.dir.mkdir(parents=True)
        self.flush_interval_s = flush_interval_s
        self.columns = tuple(columns)
        self._clock = clock
        self._lock = threading.Lock()
        self._ticks = open(self.dir / "ticks.csv", "w", encoding="utf-8", newline="", buffering=1)
        self._writer = csv.DictWriter(self._ticks, fieldnames=self.columns, extrasaction="ignore", lineterminator="\n")
        self._writer.writeheader()
        self._events = open(self.dir / "events.log", "w", encoding="utf-8", buffering=1)
        self._telemetry = open(self.dir / "telemetry.csv", "w", encoding="utf-8", buffering=1)
        self._telemetry.write(",".join(TELEMETRY_COLUMNS) + "\n")
        self._frames = None
        self._cam_dir: Path | None = None
        self._cam_queue = None
        self._cam_thread = None
        self.camera_frames = 0
        self.camera_dropped = 0
        self._last_sync = self._clock()
        self._closed = False
        self.rows = 0
        self._sync_locked()

    # ------------------------------------------------------------------ writing
    def write_meta(self, meta: dict[str, Any]) -> None:
        _write_atomic(self.dir / "meta.json", json.dumps(meta, indent=2, default=str) + "\n")

    def write_config(self, text: str) -> None:
        _write_atomic(self.dir / "config.yaml", text)

    def row(self, row: dict[str, Any]) -> None:
        with self._lock:
            if self._closed:
                return
            self._writer.writerow(row)
            self.rows += 1
            self._maybe_sync_locked()

    def event(self, t_s: float, text: str) -> None:
        with self._lock:
            if self._closed:
                return
            stamp = datetime.now(timezone.utc).isoformat(timespec="milliseconds")
            self._events.write(f"{t_s:.3f} {stamp} {text}\n")
            self._maybe_sync_locked()

    def telemetry(self, state) -> None:
        """One vehicle state (companion.messages.VehicleState) into ``telemetry.csv``."""
        with self._lock:
            if self._closed:
                return
            boot = "" if state.fc_time_boot_ms is None else state.fc_time_boot_ms
            nums = (*state.position_ned_m, *state.velocity_ned_m_s, *state.attitude_q, *state.acceleration_ned_m_s2,
                    state.yaw_rate_rad_s)
            # Shortest exact representation: a replay (companion dry-run --flight) sees the same numbers.
            self._telemetry.write(f"{float(state.t_s)!r},{boot}," + ",".join(repr(float(x)) for x in nums) + "\n")
            self._maybe_sync_locked()

    def start_camera(self, queue_frames: int = 8, jpeg_quality: int = 90, lossless: bool = False,
                     block: bool = False) -> None:
        """Start recording camera frames (see the module docstring)."""
        import queue

        with self._lock:
            if self._cam_dir is not None:
                return
            self._cam_dir = self.dir / "camera"
            self._cam_dir.mkdir()
            self._frames = open(self._cam_dir / "frames.csv", "w", encoding="utf-8", buffering=1)
            self._frames.write("seq,t_capture_s,file,t_received_s\n")
            self._cam_queue = queue.Queue(maxsize=queue_frames)
            self._jpeg_quality = int(jpeg_quality)
            self._cam_suffix = ".png" if lossless else ".jpg"
            self._cam_block = bool(block)
            self._cam_thread = threading.Thread(target=self._camera_writer, name="recorder-camera", daemon=True)
            self._cam_thread.start()

    def frame(self, seq: int, t_capture_s: float, image, t_received_s: float | None = None) -> None:
        """Queue one frame for recording (never blocks unless ``block``: dropped and counted when the writer is
        behind).  ``t_received_s``: when it reached the companion (default: now, on the recorder's clock)."""
        import queue

        if self._cam_queue is None or self._closed:
            return
        item = (seq, t_capture_s, image, self._clock() if t_received_s is None else t_received_s)
        if self._cam_block:
            self._cam_queue.put(item)
            return
        try:
            self._cam_queue.put_nowait(item)
        except queue.Full:
            self.camera_dropped += 1

    def _camera_writer(self) -> None:
        import cv2

        while True:
            item = self._cam_queue.get()
            if item is None:
                return
            seq, t_cap, image, t_recv = item
            name = f"{t_cap:015.6f}{self._cam_suffix}"
            params = [cv2.IMWRITE_JPEG_QUALITY, self._jpeg_quality] if self._cam_suffix == ".jpg" else []
            ok, buf = cv2.imencode(self._cam_suffix, image, params)
            if not ok:
                self.camera_dropped += 1
                continue
            tmp = self._cam_dir / (name + ".tmp")
            tmp.write_bytes(buf.tobytes())
            os.replace(tmp, self._cam_dir / name)
            with self._lock:
                if self._closed:
                    return
                self._frames.write(f"{seq},{t_cap!r},{name},{t_recv!r}\n")  # exact: the replay feeds these times
                self.camera_frames += 1
                self._maybe_sync_locked()

    def write_summary(self, summary: dict[str, Any]) -> None:
        _write_atomic(self.dir / "summary.json", json.dumps(_jsonable(summary), indent=2) + "\n")

    # ------------------------------------------------------------------ durability
    def _maybe_sync_locked(self) -> None:
        if self._clock() - self._last_sync >= self.flush_interval_s:
            self._sync_locked()

    def _sync_locked(self) -> None:
        for fh in (self._ticks, self._events, self._telemetry, self._frames):
            if fh is not None:
                fh.flush()
                os.fsync(fh.fileno())
        self._last_sync = self._clock()

    def sync(self) -> None:
        """Flush and fsync now (the orchestrator also calls this from a 10 Hz timer, so an idle loop is covered)."""
        with self._lock:
            if not self._closed:
                self._sync_locked()

    def close(self) -> None:
        if self._cam_thread is not None:
            self._cam_queue.put(None)  # after the frames already queued
            self._cam_thread.join(5.0)
            self._cam_thread = None
        with self._lock:
            if self._closed:
                return
            self._sync_locked()
            self._closed = True
            for fh in (self._ticks, self._events, self._telemetry, self._frames):
                if fh is not None:
                    fh.close()


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if hasattr(x, "item") and callable(x.item):
        try:
            return _jsonable(x.item())
        except (TypeError, ValueError):
            return str(x)
    return x


# ---------------------------------------------------------------------- reading


def read_ticks(run_dir: str | Path) -> dict[str, list]:
    """Read ``ticks.csv`` into columns (floats where numeric, else strings; empty cells → NaN for numeric columns).

    A torn last line (crash mid-write) is skipped: a row must have every column."""
    path = Path(run_dir) / "ticks.csv"
    text = path.read_text(encoding="utf-8")
    lines = text.splitlines()
    if not lines:
        raise ValueError(f"{path}: empty (no header)")
    header = next(csv.reader([lines[0]]))
    cols: dict[str, list] = {h: [] for h in header}
    complete = text.endswith("\n")
    body = lines[1:]
    for i, line in enumerate(body):
        if i == len(body) - 1 and not complete:
            break
        fields = next(csv.reader(io.StringIO(line)), [])
        if len(fields) != len(header):
            continue
        for h, v in zip(header, fields):
            cols[h].append(v)
    out: dict[str, list] = {}
    for h, vals in cols.items():
        nums = []
        numeric = True
        for v in vals:
            if v == "":
                nums.append(float("nan"))
                continue
            try:
                nums.append(float(v))
            except ValueError:
                numeric = False
                break
        out[h] = nums if numeric else vals
    return out


def read_events(run_dir: str | Path) -> list[tuple[float, str]]:
    out = []
    for line in (Path(run_dir) / "events.log").read_text(encoding="utf-8").splitlines():
        parts = line.split(" ", 2)
        if len(parts) == 3:
            try:
                out.append((float(parts[0]), parts[2]))
            except ValueError:
                continue
    return out


def read_camera_index(run_dir: str | Path) -> list[tuple[int, float, str, float]]:
    """``camera/frames.csv`` of a run: (seq, t_capture_s, file name, t_received_s) in recording order (a file
    without ``t_received_s`` — older records — gives the capture time).  A torn last line is skipped."""
    out = []
    path = Path(run_dir) / "camera" / "frames.csv"
    with open(path, newline="", encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            try:
                t_cap = float(row["t_capture_s"])
                t_recv = float(row["t_received_s"]) if row.get("t_received_s") else t_cap
                out.append((int(row["seq"]), t_cap, row["file"], t_recv))
            except (KeyError, TypeError, ValueError):
                continue
    return out


def latest_run(root: str | Path) -> Path | None:
    runs = sorted(p for p in Path(root).iterdir() if p.is_dir() and (p / "ticks.csv").exists()) if Path(root).exists() else []
    return runs[-1] if runs else None
