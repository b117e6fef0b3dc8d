"""`companion identify --input FILE [--json]`: fit the MPC's vehicle model from a flight record.

Per axis (x, y, z velocity, heading rate) the closed-loop answer to the setpoint as a first-order lag with dead
time, τ·v̇ + v = K·v_sp(t − θ) (:mod:`companion.pipeline.identify`), printed as a table with the fit quality and
a per-segment breakdown, then the ``mpc:`` config section to paste (``companion.schema.mpc`` keys
``xy_response_*``, ``z_response_*``, ``heading_response_*``).  The controller has one horizontal model: x and y
are fitted together as one least-squares problem (the pooled fit, shown as ``xy`` beside the separate x and y
fits).  ``--json`` prints the same as one JSON object (``fits``, ``refused``, ``config``, ``inputs``).

Inputs (the format is detected from the header):

- a step-response CSV like ``../shared/data/px4-sih/px4_sih_velocity_steps.csv``: ``#`` comment lines, then
  ``t_s,…,kind,…,segment`` with rows of kind ``pos`` (LOCAL_POSITION_NED: ``vx_m_s``… NED), ``att`` (ATTITUDE:
  ``yawspeed_rad_s``) and ``sp`` (a setpoint sent: ``sp_vx_m_s``…, ``sp_yaw_rate_rad_s``, ``segment`` label),
  one clock (PX4 boot time).  Segments are the runs of one ``segment`` label; only those flown at least
  ``--min-height-m`` above the first second's height are used (take-off and landing have ground contact);
- a run directory of this project's flight record, or its ``ticks.csv`` (columns
  :data:`companion.core.RECORD_COLUMNS`): setpoints from the rows with ``sp_sent`` = 1 (``sp_vx_m_s``…), held
  until the next; measured velocities from ``telemetry.csv`` beside it when it has rows (every LOCAL_POSITION_NED,
  on its measurement time), else from the ticks (the latest state at each tick, which reads up to one telemetry
  period late); yaw rate from the ticks.  Used: rows in OFFBOARD, armed and in the air (when those columns are
  filled); segments are the runs of one mission ``phase``.

Exit codes: 0 every requested axis identified, 1 some axis refused (the others are still printed), 2 bad input
(a missing or malformed file: the message names the file, line and column).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

from companion.pipeline.identify import (
    AXES, CONFIG_KEYS, DEFAULT_MIN_STEP, UNITS, AxisFit, AxisRecord, FitSettings, Segment, config_values, identify,
)

PX4_REQUIRED = ("t_s", "kind", "vx_m_s", "vy_m_s", "vz_m_s", "z_m", "yawspeed_rad_s", "sp_vx_m_s", "sp_vy_m_s",
                "sp_vz_m_s", "sp_yaw_rate_rad_s", "segment")
TICKS_REQUIRED = ("t_s", "vx_m_s", "vy_m_s", "vz_m_s", "yaw_rate_rad_s", "sp_sent", "sp_vx_m_s", "sp_vy_m_s",
                  "sp_vz_m_s", "sp_yaw_rate_rad_s")
TELEMETRY_HEADER = ("t_s", "fc_time_boot_ms", "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s")
MEASURED = {"x": "vx_m_s", "y": "vy_m_s", "z": "vz_m_s", "heading": None}
SETPOINT = {"x": "sp_vx_m_s", "y": "sp_vy_m_s", "z": "sp_vz_m_s", "heading": "sp_yaw_rate_rad_s"}
MAV_LANDED_STATE_IN_AIR = 2
#: A gap in the ticks longer than this (s) ends a segment.
TICK_GAP_S = 0.5


class RecordError(ValueError):
    """A malformed input file; ``str()`` names the file, line and column."""

    def __init__(self, path, line: int | None, message: str):
        where = f"{path}:{line}" if line is not None else f"{path}"
        super().__init__(f"{where}: {message}")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--input", required=True, metavar="FILE",
                        help="a step-response CSV (PX4 recording format), a run directory, or its ticks.csv")
    parser.add_argument("--json", action="store_true", help="print the fits and the config section as JSON")
    parser.add_argument("--axes", default=",".join(AXES),
                        help="axes to identify, comma separated (default: x,y,z,heading)")
    parser.add_argument("--min-step", type=float, default=DEFAULT_MIN_STEP["x"], metavar="V",
                        help="smallest velocity setpoint change that counts as excitation, m/s (default %(default)s)")
    parser.add_argument("--min-yaw-step", type=float, default=DEFAULT_MIN_STEP["heading"], metavar="R",
                        help="smallest yaw-rate setpoint change that counts as excitation, rad/s "
                             "(default %(default)s)")
    parser.add_argument("--min-height-m", type=float, default=1.0,
                        help="step-response CSV: segments flown below this height above the start are not used")
    parser.add_argument("--max-dead-time-s", type=float, default=0.6, help="dead-time search range (default 0.6)")
    parser.add_argument("--window-s", type=float, default=None, metavar="S",
                        help="fit only the first S seconds after each segment's start (the rise; the simulation "
                             "still runs through the whole segment); default: the whole segment")
    parser.add_argument("--no-segments", action="store_true", help="skip the per-segment fits (faster)")


# ---------------------------------------------------------------------------------------------------- reading


def _read_rows(path: Path):
    """(header, [(line_no, fields)]) of a CSV whose leading ``#`` lines are comments.  A torn last line (no
    newline at the end, fewer fields: a crash mid-write) is dropped; any other row with the wrong number of
    fields is an error."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise RecordError(path, None, f"not a text CSV file ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise RecordError(path, None, f"cannot read: {exc.strerror}") from None
    lines = text.splitlines()
    i = 0
    while i < len(lines) and (lines[i].startswith("#") or not lines[i].strip()):
        i += 1
    if i == len(lines):
        raise RecordError(path, None, "empty (no header line)")
    header = [h.strip() for h in next(csv.reader([lines[i]]))]
    rows = []
    for j in range(i + 1, len(lines)):
        if not lines[j].strip():
            continue
        fields = next(csv.reader([lines[j]]), [])
        if len(fields) != len(header):
            if j == len(lines) - 1 and not text.endswith("\n") and len(fields) < len(header):
                continue
            raise RecordError(path, j + 1, f"{len(fields)} fields, the header (line {i + 1}) has {len(header)}")
        rows.append((j + 1, fields))
    return header, i + 1, rows


class _Columns:
    def __init__(self, path: Path, header: list[str], rows):
        self.path, self.header, self.rows = path, header, rows
        self.index = {h: k for k, h in enumerate(header)}

    def num(self, row, name: str, allow_empty: bool = True) -> float:
        line, fields = row
        v = fields[self.index[name]].strip()
        if v == "":
            if allow_empty:
                return math.nan
            raise RecordError(self.path, line, f"column '{name}': empty")
        try:
            x = float(v)
        except ValueError:
            raise RecordError(self.path, line, f"column '{name}': '{v}' is not a number") from None
        if math.isinf(x) or (math.isnan(x) and not allow_empty):
            raise RecordError(self.path, line, f"column '{name}': '{v}' is not a finite number")
        return x

    def text(self, row, name: str) -> str:
        return row[1][self.index[name]].strip() if name in self.index else ""


def _missing(header, required) -> list[str]:
    return [c for c in required if c not in header]


def _segments_from_labels(times: np.ndarray, labels: list[str], t_end: float) -> list[Segment]:
    segs = []
    k = 0
    while k < len(labels):
        m = k
        while m + 1 < len(labels) and labels[m + 1] == labels[k]:
            m += 1
        end = times[m + 1] if m + 1 < len(labels) else t_end
        segs.append(Segment(labels[k] or "unnamed", float(times[k]), float(end)))
        k = m + 1
    return segs


def read_px4_csv(path: Path, header, header_line: int, rows, min_height_m: float = 1.0):
    """The step-response CSV (PX4 recording format) → ({axis: AxisRecord}, notes)."""
    cols = _Columns(path, header, rows)
    pos_t, pos_v, pos_z, att_t, att_r, sp_t, sp_u, sp_lab = [], [], [], [], [], [], [], []
    for row in rows:
        kind = cols.text(row, "kind")
        t = cols.num(row, "t_s", allow_empty=False)
        if kind == "pos":
            pos_t.append(t)
            pos_v.append([cols.num(row, c, False) for c in ("vx_m_s", "vy_m_s", "vz_m_s")])
            pos_z.append(cols.num(row, "z_m", False))
        elif kind == "att":
            att_t.append(t)
            att_r.append(cols.num(row, "yawspeed_rad_s", False))
        elif kind == "sp":
            sp_t.append(t)
            sp_u.append([cols.num(row, c, False) for c in ("sp_vx_m_s", "sp_vy_m_s", "sp_vz_m_s", "sp_yaw_rate_rad_s")])
            sp_lab.append(cols.text(row, "segment"))
        else:
            raise RecordError(path, row[0], f"column 'kind': '{kind}' is not pos, att or sp")
    if not pos_t or not sp_t:
        raise RecordError(path, None, f"no {'pos' if not pos_t else 'sp'} rows")
    pos_t, pos_v, pos_z = np.array(pos_t), np.array(pos_v), np.array(pos_z)
    sp_t, sp_u = np.array(sp_t), np.array(sp_u)
    order = np.argsort(sp_t, kind="stable")
    sp_t, sp_u, sp_lab = sp_t[order], sp_u[order], [sp_lab[i] for i in order]
    t_end = float(max(pos_t.max(), max(att_t) if att_t else -np.inf))
    ground_z = float(np.median(pos_z[pos_t <= pos_t.min() + 1.0]))
    segs, notes = [], []
    for s in _segments_from_labels(sp_t, sp_lab, t_end):
        inside = (pos_t >= s.t_start_s) & (pos_t < s.t_end_s)
        if not np.any(inside):
            continue
        height = -(pos_z[inside] - ground_z)
        if float(height.min()) < min_height_m:
            notes.append(f"segment '{s.name}' at {s.t_start_s:.1f} s not used: {float(height.min()):.2f} m above "
                         f"the start height (< {min_height_m:g} m)")
            continue
        segs.append(s)
    recs = {}
    for k, axis in enumerate(("x", "y", "z")):
        recs[axis] = AxisRecord(axis, sp_t, sp_u[:, k], pos_t, pos_v[:, k], tuple(segs))
    if att_t:
        recs["heading"] = AxisRecord("heading", sp_t, sp_u[:, 3], np.array(att_t), np.array(att_r), tuple(segs))
    return recs, notes


def read_run(ticks_path: Path, header, header_line: int, rows):
    """A flight record's ``ticks.csv`` (+ ``telemetry.csv`` beside it) → ({axis: AxisRecord}, notes)."""
    cols = _Columns(ticks_path, header, rows)
    t, meas, sp_t, sp_u, usable, phases = [], [], [], [], [], []
    for row in rows:
        ti = cols.num(row, "t_s", allow_empty=False)
        v = [cols.num(row, c) for c in ("vx_m_s", "vy_m_s", "vz_m_s", "yaw_rate_rad_s")]
        ok = all(math.isfinite(x) for x in v)
        mode = cols.text(row, "fc_mode")
        if mode and mode != "OFFBOARD":
            ok = False
        armed = cols.num(row, "fc_armed") if "fc_armed" in cols.index else math.nan
        if math.isfinite(armed) and armed != 1:
            ok = False
        landed = cols.num(row, "fc_landed_state") if "fc_landed_state" in cols.index else math.nan
        if math.isfinite(landed) and landed != MAV_LANDED_STATE_IN_AIR:
            ok = False
        sent = cols.num(row, "sp_sent")
        if sent == 1:
            u = [cols.num(row, c, allow_empty=False) for c in ("sp_vx_m_s", "sp_vy_m_s", "sp_vz_m_s", "sp_yaw_rate_rad_s")]
            if all(math.isfinite(x) for x in u):
                sp_t.append(ti)
                sp_u.append(u)
        t.append(ti)
        meas.append(v)
        usable.append(ok)
        phases.append(cols.text(row, "phase"))
    notes = []
    if not sp_t:
        raise RecordError(ticks_path, None, "no setpoint was sent (no row with sp_sent = 1)")
    t, meas, usable = np.array(t), np.array(meas), np.array(usable, bool)
    sp_t, sp_u = np.array(sp_t), np.array(sp_u)
    segs = []
    k = 0
    while k < len(t):
        if not usable[k]:
            k += 1
            continue
        m = k
        while m + 1 < len(t) and usable[m + 1] and phases[m + 1] == phases[k] and t[m + 1] - t[m] <= TICK_GAP_S:
            m += 1
        end = t[m + 1] if m + 1 < len(t) and t[m + 1] - t[m] <= TICK_GAP_S else t[m]
        segs.append(Segment(phases[k] or "flight", float(t[k]), float(end)))
        k = m + 1
    if not segs:
        notes.append("no tick in OFFBOARD, armed and in the air")
    vel_t, vel = t[usable], meas[usable, :3]
    tel = ticks_path.parent / "telemetry.csv"
    if tel.exists():
        th, _, trows = _read_rows(tel)
        miss = _missing(th, TELEMETRY_HEADER)
        if miss:
            raise RecordError(tel, 1, f"not a telemetry.csv: missing column(s) {', '.join(miss)}")
        tc = _Columns(tel, th, trows)
        if trows:
            vel_t = np.array([tc.num(r, "t_s", False) for r in trows])
            vel = np.array([[tc.num(r, c, False) for c in ("vx_m_s", "vy_m_s", "vz_m_s")] for r in trows])
            notes.append(f"velocities from {tel} ({len(trows)} samples)")
    recs = {axis: AxisRecord(axis, sp_t, sp_u[:, k], vel_t, vel[:, k], tuple(segs)) for k, axis in enumerate(("x", "y", "z"))}
    recs["heading"] = AxisRecord("heading", sp_t, sp_u[:, 3], t[usable], meas[usable, 3], tuple(segs))
    return recs, notes


def load_records(path_arg: str, min_height_m: float = 1.0):
    """Detect the format of ``path_arg`` and read it → ({axis: AxisRecord}, format, files read, notes)."""
    path = Path(path_arg)
    if path.is_dir():
        if not (path / "ticks.csv").exists():
            raise RecordError(path, None, "not a run directory (no ticks.csv)")
        path = path / "ticks.csv"
    if not path.exists():
        raise RecordError(path, None, "no such file or directory")
    header, header_line, rows = _read_rows(path)
    if "kind" in header and "segment" in header:
        miss = _missing(header, PX4_REQUIRED)
        if miss:
            raise RecordError(path, header_line, f"step-response CSV without column(s) {', '.join(miss)}")
        recs, notes = read_px4_csv(path, header, header_line, rows, min_height_m)
        return recs, "step-response csv", [str(path)], notes
    if "sp_sent" in header:
        miss = _missing(header, TICKS_REQUIRED)
        if miss:
            raise RecordError(path, header_line, f"ticks.csv without column(s) {', '.join(miss)}")
        recs, notes = read_run(path, header, header_line, rows)
        files = [str(path)] + ([str(path.parent / "telemetry.csv")] if any("telemetry" in n for n in notes) else [])
        return recs, "flight record", files, notes
    if all(c in header for c in TELEMETRY_HEADER):
        raise RecordError(path, header_line, "a telemetry.csv holds no setpoints: give the run directory or its ticks.csv")
    raise RecordError(path, header_line, "unrecognised header: expected a step-response CSV (t_s, kind, …, segment) "
                                         "or a flight record's ticks.csv (t_s, …, sp_sent, sp_vx_m_s, …)")


# ---------------------------------------------------------------------------------------------------- output


def config_section(fits: dict) -> str:
    """The ``mpc:`` section to paste (YAML), with comments on refused models."""
    values = config_values(fits)
    lines = ["mpc:"]
    for model, keys in CONFIG_KEYS.items():
        f = fits.get(model)
        if isinstance(f, AxisFit):
            lines += [f"  {k}: {values[k]}" for k in keys]
        elif model in fits:
            lines.append(f"  # {model}: not identified, keep your current {keys[0][:-4]}* values ({fits[model]})")
    return "\n".join(lines) + "\n"


def _fmt(v, spec: str) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def print_table(fits: dict, out=None) -> None:
    out = sys.stdout if out is None else out  # resolved per call: a default bound at import outlives a redirect
    print(f"{'axis':<8}{'K':>7}{'tau_s':>8}{'theta_s':>9}{'RMSE':>9}{'R2':>7}{'samples':>9}{'steps':>7}  unit",
          file=out)
    for axis in (*AXES, "xy"):
        if axis not in fits:
            continue
        f = fits[axis]
        if isinstance(f, AxisFit):
            print(f"{axis:<8}{f.gain:>7.3f}{f.time_constant_s:>8.3f}{f.dead_time_s:>9.3f}{f.rmse:>9.4f}{f.r2:>7.3f}"
                  f"{f.n_samples:>9d}{f.n_steps:>7d}  {UNITS[axis]}", file=out)
        else:
            print(f"{axis:<8}  refused: {f}", file=out)
    for axis in (*AXES, "xy"):
        f = fits.get(axis)
        if not isinstance(f, AxisFit):
            continue
        print(f"\n{axis}: ±1σ K {_fmt(f.gain_stderr, '.3f')}, τ {_fmt(f.time_constant_stderr_s, '.3f')} s, "
              f"θ {_fmt(f.dead_time_stderr_s, '.3f')} s; noise σ {f.noise_std:.4f} {UNITS[axis]}; "
              f"setpoint range {f.setpoint_range:.2f}; {f.duration_s:.1f} s of flight", file=out)
        if f.creep is not None:
            c = f.creep
            gain = 100.0 * (1.0 - c.rmse / f.rmse) if f.rmse > 0 else 0.0
            print(f"  two-part model (information only, no config key): fast τ {c.fast_time_constant_s:.2f} s, "
                  f"creep τ {c.creep_time_constant_s:.1f} s, creep share {c.creep_share:.2f}, K {c.gain:.3f}, "
                  f"RMSE {c.rmse:.4f} ({gain:.0f} % below the FOPDT's), R2 {c.r2:.3f}", file=out)
        for w in f.warnings:
            print(f"  warning: {w}", file=out)
        if f.segments:
            print(f"  {'segment':<16}{'t_s':>8}{'dur_s':>7}{'range':>7}{'n':>6}{'RMSE':>9}{'R2':>7}   "
                  f"{'own K':>6}{'tau_s':>7}{'theta_s':>8}{'R2':>7}", file=out)
            for s in f.segments:
                own = (f"{_fmt(s.gain, '6.3f')}{_fmt(s.time_constant_s, '7.3f')}{_fmt(s.dead_time_s, '8.3f')}"
                       f"{_fmt(s.r2_own, '7.3f')}") if s.gain is not None else f"  ({s.note or 'not fitted alone'})"
                print(f"  {s.name:<16}{s.t_start_s:>8.1f}{s.t_end_s - s.t_start_s:>7.1f}{s.setpoint_range:>7.2f}"
                      f"{s.n_samples:>6d}{s.rmse:>9.4f}{_fmt(s.r2, '7.3f')}   {own}", file=out)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def main(args: argparse.Namespace) -> int:
    for name, v in (("--window-s", args.window_s), ("--min-step", args.min_step), ("--min-yaw-step", args.min_yaw_step),
                    ("--max-dead-time-s", args.max_dead_time_s)):
        if v is not None and not v > 0:
            print(f"identify: {name} must be > 0", file=sys.stderr)
            return 2
    axes = [a.strip() for a in args.axes.split(",") if a.strip()]
    bad = [a for a in axes if a not in AXES]
    if bad or not axes:
        print(f"identify: --axes: unknown axis {', '.join(bad) or '(none)'}; choose from {', '.join(AXES)}",
              file=sys.stderr)
        return 2
    try:
        records, fmt, files, notes = load_records(args.input, args.min_height_m)
    except RecordError as exc:
        print(f"identify: {exc}", file=sys.stderr)
        return 2
    settings = {}
    for a in (*AXES, "xy"):
        step = args.min_yaw_step if a == "heading" else args.min_step
        settings[a] = FitSettings(min_step=step, dead_time_max_s=args.max_dead_time_s, per_segment=not args.no_segments,
                                  response_window_s=args.window_s)
    records = {a: r for a, r in records.items() if a in axes}
    fits = identify(records, settings)
    if not ("x" in axes or "y" in axes):
        fits.pop("xy", None)
    refused = {a: f for a, f in fits.items() if not isinstance(f, AxisFit)}
    if args.json:
        print(json.dumps(_jsonable({"input": args.input, "format": fmt, "files": files, "notes": notes,
                                    "fits": {a: f.as_dict() for a, f in fits.items() if isinstance(f, AxisFit)},
                                    "refused": refused, "config": {"mpc": config_values(fits)},
                                    "xy_model": "x and y pooled into one least-squares fit"}), indent=2))
    else:
        print(f"companion identify: {args.input} ({fmt}: {', '.join(files)})")
        for n in notes:
            print(f"  note: {n}")
        print()
        print_table(fits)
        print("\n# Config section (companion.schema.mpc): the controller's vehicle model; x and y are pooled into one")
        print("# least-squares fit (the 'xy' row). Paste into the mpc: section of your config.")
        print(config_section(fits), end="")
    for a, msg in refused.items():
        print(f"identify: {msg}", file=sys.stderr)
    return 1 if refused else 0
