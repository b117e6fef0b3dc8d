"""`companion identify`: the FOPDT fit of the vehicle's answer to velocity / yaw-rate setpoints (issue 12, item 2)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from companion import cli
from companion.core import RECORD_COLUMNS
from companion.pipeline.identify import (
    AxisRecord, FitSettings, NotIdentifiable, Segment, fit_axis, identify,
)
from companion.schema.mpc import MpcConfig

ROOT = Path(__file__).resolve().parent.parent
PX4_CSV = ROOT.parent / "shared" / "data" / "px4-sih" / "px4_sih_velocity_steps.csv"


def exact_fopdt(ts, us, t, gain, tau, theta, v0=0.0):
    """Reference solution of τ·v̇ + v = K·u(t − θ) for a ZOH u, stepping exactly from breakpoint to breakpoint
    (an implementation independent of the module's grid simulation)."""
    bp = np.asarray(ts) + theta
    events = sorted([(float(b), 0, i) for i, b in enumerate(bp)] + [(float(x), 1, j) for j, x in enumerate(t)])
    out = np.empty(len(t))
    v, tc, u = v0, float(t[0]), 0.0
    for tt, kind, idx in events:
        if tt < t[0]:
            u = us[idx] if kind == 0 else u
            continue
        v = gain * u + (v - gain * u) * math.exp(-(tt - tc) / tau)
        tc = tt
        if kind == 0:
            u = us[idx]
        else:
            out[idx] = v
    return out


def step_schedule(rng, schedule, t_end, rate_hz=20.0):
    ts = np.arange(0.0, t_end, 1.0 / rate_hz) + rng.uniform(0.0, 0.01, int(round(t_end * rate_hz)))
    us = np.array([[v for (a, v) in schedule if a <= x][-1] for x in ts])
    return ts, us


SCHEDULE = [(0, 0.0), (3, 1.0), (9, 0.0), (15, -1.5), (21, 0.0), (27, 0.5), (31, 0.0)]


# ---------------------------------------------------------------------------------------------------- synthetic


@pytest.mark.parametrize("gain,tau,theta,noise", [(0.85, 0.62, 0.17, 0.01), (1.05, 0.25, 0.06, 0.02)])
def test_synthetic_fopdt_recovered(gain, tau, theta, noise):
    rng = np.random.default_rng(7)
    ts, us = step_schedule(rng, SCHEDULE, 36.0)
    t = np.cumsum(rng.uniform(0.018, 0.030, 1600))  # irregular telemetry, ~42 Hz like LOCAL_POSITION_NED
    t = t[t < 36.0]
    y = exact_fopdt(ts, us, t, gain, tau, theta, v0=0.05) + rng.normal(0.0, noise, len(t))
    fit = fit_axis(AxisRecord("x", ts, us, t, y, (Segment("flight", 1.0, 36.0),)))
    assert abs(fit.gain - gain) < 0.01 * gain
    assert abs(fit.time_constant_s - tau) < 0.03 * tau
    assert abs(fit.dead_time_s - theta) < 0.008
    assert fit.rmse < 1.2 * noise
    assert fit.r2 > 0.99
    assert fit.n_steps == 6
    assert abs(fit.noise_std - noise) < 0.3 * noise
    # fitting only the first 2 s after each step tells the same
    short = fit_axis(AxisRecord("x", ts, us, t, y, (Segment("flight", 1.0, 36.0),)),
                     FitSettings(response_window_s=2.0, per_segment=False, creep=False))
    assert short.n_samples < 0.5 * fit.n_samples
    assert abs(short.gain - gain) < 0.015 * gain and abs(short.time_constant_s - tau) < 0.04 * tau
    assert abs(short.dead_time_s - theta) < 0.01
    # the flight is cut at each step; every piece alone tells the same answer
    assert len(fit.segments) == 6
    for s in fit.segments:
        assert abs(s.time_constant_s - tau) < 0.1 * tau and abs(s.dead_time_s - theta) < 0.03


def test_glitches_do_not_pull_the_fit():
    rng = np.random.default_rng(11)
    ts, us = step_schedule(rng, SCHEDULE, 36.0)
    t = np.sort(rng.uniform(0.0, 36.0, 1500))
    y = exact_fopdt(ts, us, t, 0.9, 0.5, 0.15) + rng.normal(0.0, 0.01, len(t))
    bad = rng.choice(len(t), 15, replace=False)
    y[bad] += rng.choice([-1.0, 1.0], 15) * 0.8  # 1 % gross outliers (telemetry glitches)
    fit = fit_axis(AxisRecord("y", ts, us, t, y, (Segment("flight", 1.0, 36.0),)))
    assert abs(fit.gain - 0.9) < 0.015 and abs(fit.time_constant_s - 0.5) < 0.03 and abs(fit.dead_time_s - 0.15) < 0.01


def test_axis_without_excitation_is_refused():
    rng = np.random.default_rng(1)
    ts = np.arange(0.0, 20.0, 0.05)
    us = 0.05 * np.sin(ts)  # never moves by the 0.2 m/s a step needs
    t = np.arange(0.0, 20.0, 0.024)
    y = exact_fopdt(ts, us, t, 0.9, 0.5, 0.15) + rng.normal(0.0, 0.01, len(t))
    rec = AxisRecord("z", ts, us, t, y, (Segment("flight", 0.0, 20.0),))
    with pytest.raises(NotIdentifiable, match="not enough excitation"):
        fit_axis(rec)
    # a step too small for the noise
    ts2, us2 = step_schedule(rng, [(0, 0.0), (5, 0.25), (10, 0.0)], 20.0)
    y2 = exact_fopdt(ts2, us2, t, 0.1, 0.5, 0.15) + rng.normal(0.0, 0.05, len(t))
    with pytest.raises(NotIdentifiable):
        fit_axis(AxisRecord("z", ts2, us2, t, y2, (Segment("flight", 0.0, 20.0),)))
    out = identify({"z": rec})
    assert isinstance(out["z"], str) and "fly steps" in out["z"]


# ---------------------------------------------------------------------------------------------------- PX4 recording


def run_cli(argv, capsys):
    rc = cli.main(argv)
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


@pytest.fixture(scope="module")
def px4_json():
    assert PX4_CSV.exists(), f"shared data missing: {PX4_CSV}"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = cli.main(["identify", "--input", str(PX4_CSV), "--json"])
    return rc, json.loads(buf.getvalue())


def test_px4_recording_in_the_readmes_range(px4_json):
    rc, out = px4_json
    assert rc == 0 and not out["refused"]
    fits = out["fits"]
    for axis in ("x", "xy"):
        f = fits[axis]
        assert 0.75 <= f["gain"] <= 1.05 and 0.4 <= f["time_constant_s"] <= 0.9 and 0.1 <= f["dead_time_s"] <= 0.25, f
        assert f["r2"] > 0.95
    # y alone: one step up and one down, whose slow integral creep back to zero lengthens the single lag
    assert 0.75 <= fits["y"]["gain"] <= 1.05 and fits["y"]["time_constant_s"] < 1.5
    # every step up, fitted alone, matches the README's per-step figures
    segs = {s["name"]: s for s in fits["x"]["segments"]} | {s["name"]: s for s in fits["y"]["segments"]}
    for name in ("vx+1", "vx-2", "vy+1"):
        s = segs[name]
        assert 0.75 <= s["gain"] <= 1.05 and 0.4 <= s["time_constant_s"] <= 0.9 and 0.1 <= s["dead_time_s"] <= 0.25, s
    z, h = fits["z"], fits["heading"]
    assert 0.7 <= z["gain"] <= 1.1 and 0.15 <= z["time_constant_s"] <= 0.5 and z["dead_time_s"] <= 0.12, z
    assert 0.9 <= h["gain"] <= 1.02 and 0.25 <= h["time_constant_s"] <= 0.4 and 0.09 <= h["dead_time_s"] <= 0.16, h
    # the fast rise + slow creep: two lags fit the horizontal answer better than one
    assert fits["x"]["creep"]["rmse"] < 0.9 * fits["x"]["rmse"]
    assert fits["x"]["creep"]["creep_time_constant_s"] > 3 * fits["x"]["creep"]["fast_time_constant_s"]
    # only flight well above the ground is used (take-off and landing touch it)
    assert any("takeoff" in n for n in out["notes"]) and any("land" in n for n in out["notes"])


def test_shipped_defaults_are_the_px4_identification(px4_json):
    _, out = px4_json
    identified = out["config"]["mpc"]
    assert len(identified) == 9
    defaults = MpcConfig()
    for key, value in identified.items():
        assert getattr(defaults, key) == pytest.approx(value, abs=0.011), key


def test_printed_section_is_accepted_by_check_config(tmp_path, capsys, px4_json):
    rc, out, _ = run_cli(["identify", "--input", str(PX4_CSV), "--no-segments", "--axes", "x,y,heading"], capsys)
    assert rc == 0
    section = out[out.index("\nmpc:\n") + 1:]
    pasted = yaml.safe_load(section)["mpc"]
    assert set(pasted) == {k for k in px4_json[1]["config"]["mpc"] if not k.startswith("z_")}
    assert "z_response" not in section
    base = yaml.safe_load((ROOT / "config" / "companion.yaml").read_text(encoding="utf-8"))
    for key, value in pasted.items():
        assert key in base["mpc"]
        base["mpc"][key] = value
    path = tmp_path / "site.yaml"
    path.write_text(yaml.safe_dump(base, sort_keys=False), encoding="utf-8")
    rc, out, err = run_cli(["check-config", str(path)], capsys)
    assert rc == 0, err
    # the section alone under the version line (absent keys take the defaults) is a valid config file too
    alone = tmp_path / "section.yaml"
    alone.write_text("version: 1\n" + section, encoding="utf-8")
    rc, _, err = run_cli(["check-config", str(alone)], capsys)
    assert rc == 0, err


# ---------------------------------------------------------------------------------------------------- bad input


def test_bad_files_exit_2_naming_the_file(tmp_path, capsys):
    lines = PX4_CSV.read_text(encoding="utf-8").splitlines()[:400]
    header_no = next(i for i, line in enumerate(lines) if line.startswith("t_s,"))
    row_no = header_no + 5
    fields = lines[row_no].split(",")
    col = "vx_m_s" if fields[2] == "pos" else "yawspeed_rad_s"
    fields[lines[header_no].split(",").index(col)] = "abc"
    lines[row_no] = ",".join(fields)
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + "\n", encoding="utf-8")
    rc, _, err = run_cli(["identify", "--input", str(bad)], capsys)
    assert rc == 2 and f"{bad}:{row_no + 1}:" in err and col in err and "'abc'" in err

    short = tmp_path / "short.csv"
    short.write_text("\n".join(lines[:header_no + 3] + ["1.0,2.0,pos"] + lines[header_no + 3:header_no + 6]) + "\n",
                     encoding="utf-8")
    rc, _, err = run_cli(["identify", "--input", str(short)], capsys)
    assert rc == 2 and f"{short}:{header_no + 4}:" in err and "fields" in err

    other = tmp_path / "other.csv"
    other.write_text("a,b,c\n1,2,3\n", encoding="utf-8")
    rc, _, err = run_cli(["identify", "--input", str(other)], capsys)
    assert rc == 2 and f"{other}:1:" in err and "unrecognised header" in err

    tel = tmp_path / "telemetry.csv"
    tel.write_text("t_s,fc_time_boot_ms,x_m,y_m,z_m,vx_m_s,vy_m_s,vz_m_s,qw,qx,qy,qz\n", encoding="utf-8")
    rc, _, err = run_cli(["identify", "--input", str(tel)], capsys)
    assert rc == 2 and str(tel) in err and "no setpoints" in err

    rc, _, err = run_cli(["identify", "--input", str(tmp_path / "missing.csv")], capsys)
    assert rc == 2 and "missing.csv" in err
    rc, _, err = run_cli(["identify", "--input", str(tmp_path)], capsys)
    assert rc == 2 and "no ticks.csv" in err


# ---------------------------------------------------------------------------------------------------- flight records


def write_ticks(run_dir: Path, t, vel, yaw_rate, sp, sent, mode, landed):
    run_dir.mkdir(parents=True, exist_ok=True)
    with open(run_dir / "ticks.csv", "w", encoding="utf-8", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=RECORD_COLUMNS, lineterminator="\n")
        w.writeheader()
        for k in range(len(t)):
            row = {c: "" for c in RECORD_COLUMNS}
            row.update(t_s=round(t[k], 4), phase="IDENTIFY" if t[k] > 2.0 else "ENGAGING", fc_mode=mode[k],
                       fc_armed=1, fc_landed_state=landed[k], vx_m_s=vel[0][k], vy_m_s=vel[1][k], vz_m_s=vel[2][k],
                       yaw_rate_rad_s=yaw_rate[k], sp_sent=int(sent[k]))
            if sent[k]:
                row.update(sp_vx_m_s=sp[0][k], sp_vy_m_s=sp[1][k], sp_vz_m_s=sp[2][k], sp_yaw_rate_rad_s=sp[3][k])
            w.writerow(row)
        fh.write("40.0,123,LA")  # a torn last line, as a crash leaves it


def test_synthetic_flight_record_is_parsed_and_fitted(tmp_path, capsys):
    """A ticks.csv at 20 Hz with a known FOPDT per axis; ticks before OFFBOARD carry nonsense that must not be used,
    ticks without a setpoint sent keep the last one (PX4 holds it)."""
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 38.0, 0.05)
    truth = {"x": (0.85, 0.6, 0.15), "y": (0.8, 0.7, 0.2), "z": (0.95, 0.3, 0.05), "heading": (0.96, 0.3, 0.12)}
    sched = {"x": SCHEDULE, "y": [(0, 0.0), (5, -1.0), (12, 0.0), (20, 1.0), (27, 0.0)],
             "z": [(0, 0.0), (4, 0.5), (8, 0.0), (12, -0.5), (16, 0.0)], "heading": [(0, 0.0), (22, 0.5), (26, 0.0)]}
    sent = rng.uniform(size=len(t)) > 0.1
    sent[t < 1.0] = True
    sp, meas = {}, {}
    for axis, (k, tau, theta) in truth.items():
        u = np.array([[v for (a, v) in sched[axis] if a <= x][-1] for x in t])
        held_t, held_u = t[sent], u[sent]
        sp[axis] = u
        meas[axis] = exact_fopdt(held_t, held_u, t, k, tau, theta) + rng.normal(0.0, 0.005, len(t))
    mode = np.where(t < 1.0, "POSCTL", "OFFBOARD")
    landed = np.where(t < 1.0, 1, 2)
    for axis in truth:
        meas[axis][t < 1.0] = 5.0  # not in OFFBOARD: must be ignored
    write_ticks(tmp_path / "run", t, [meas["x"], meas["y"], meas["z"]], meas["heading"],
                [sp["x"], sp["y"], sp["z"], sp["heading"]], sent, mode, landed)
    (tmp_path / "run" / "telemetry.csv").write_text("t_s,fc_time_boot_ms,x_m,y_m,z_m,vx_m_s,vy_m_s,vz_m_s,qw,qx,qy,qz\n",
                                                    encoding="utf-8")
    rc, out, err = run_cli(["identify", "--input", str(tmp_path / "run"), "--json", "--no-segments"], capsys)
    assert rc == 0, err
    res = json.loads(out)
    assert res["format"] == "flight record" and not res["refused"]
    for axis, (k, tau, theta) in truth.items():
        f = res["fits"][axis]
        assert abs(f["gain"] - k) < 0.02 and abs(f["time_constant_s"] - tau) < 0.05 * tau + 0.01, (axis, f)
        assert abs(f["dead_time_s"] - theta) < 0.015, (axis, f)
    assert abs(res["config"]["mpc"]["heading_response_time_constant_s"] - 0.3) <= 0.02
    # the same through the file path; a tick-only record is read from the ticks
    rc2, out2, _ = run_cli(["identify", "--input", str(tmp_path / "run" / "ticks.csv"), "--json", "--no-segments",
                            "--axes", "z"], capsys)
    assert rc2 == 0 and json.loads(out2)["fits"]["z"]["gain"] == pytest.approx(res["fits"]["z"]["gain"])


def test_lockstep_flight_record_is_parsed_and_fitted(tmp_path, capsys):
    from companion.commands.sim import run_lockstep
    from companion.config import CompanionConfig

    report = run_lockstep(CompanionConfig(), "calm", seed=1, duration_s=25.0, camera=False, record_dir=str(tmp_path))
    run_dir = Path(report["run_dir"])
    assert (run_dir / "ticks.csv").exists()
    rc, out, err = run_cli(["identify", "--input", str(run_dir), "--json", "--no-segments"], capsys)
    assert rc in (0, 1), err
    res = json.loads(out)
    assert res["format"] == "flight record"
    # the climb to the working height is a vertical step: z is identified; an axis the mission did not move is
    # refused with the reason, never fitted from noise
    z = res["fits"]["z"]
    assert 0.5 < z["gain"] < 1.5 and 0.02 < z["time_constant_s"] < 2.0 and z["r2"] > 0.8, z
    assert set(res["fits"]) | set(res["refused"]) == {"x", "y", "z", "heading", "xy"}
    for axis, msg in res["refused"].items():
        assert msg.startswith(axis) and "fly" in msg
    for axis, f in res["fits"].items():
        assert all(math.isfinite(f[k]) for k in ("gain", "time_constant_s", "dead_time_s", "rmse")), axis


def test_mission_flies_the_identification_steps_and_identify_fits_them(tmp_path, capsys):
    """`mission.identify_steps`: once aligned, the mission climbs to identify_height_m and flies the step sequence
    (phase IDENTIFY, velocity setpoints), staying above identify_min_height_m and near where it started; then it
    re-aligns.  `companion identify` on that record fits every axis, close to the stub's PX4-like response (the
    shipped defaults come from the PX4 recording the stub is built to match)."""
    import dataclasses

    from companion.commands.sim import run_lockstep
    from companion.config import CompanionConfig
    from companion.recorder import read_events, read_ticks

    from sitl.scenario import WindConfig, load_scenario

    base = CompanionConfig()
    cfg = dataclasses.replace(base, mission=dataclasses.replace(base.mission, identify_steps=True))
    still = dataclasses.replace(load_scenario("calm"), wind=WindConfig(mean_m_s=0.0, gust_std_m_s=0.0))  # still air
    report = run_lockstep(cfg, still, seed=1, duration_s=130.0, camera=False, record_dir=str(tmp_path))
    run_dir = Path(report["run_dir"])
    events = [e for _, e in read_events(run_dir)]
    assert any("-> IDENTIFY" in e for e in events) and any("IDENTIFY -> ALIGN" in e for e in events), events
    ticks = read_ticks(run_dir)
    phase = np.array(ticks["phase"])
    ident = phase == "IDENTIFY"
    height = np.asarray(ticks["height_above_deck_m"], float)[ident]
    steps = np.argmax(height > cfg.mission.identify_height_m - cfg.mission.align_height_tolerance_m)
    assert steps > 0 and np.nanmin(height[steps:]) > cfg.mission.identify_min_height_m - 0.5  # climbed, then stayed up
    x, y = (np.asarray(ticks[k], float)[ident][steps:] for k in ("x_m", "y_m"))
    assert np.max(np.hypot(x - x[0], y - y[0])) < cfg.mission.identify_max_excursion_m + 2.0
    sp = np.asarray(ticks["sp_vx_m_s"], float)[ident]
    assert np.isclose(np.nanmax(sp), cfg.mission.identify_horizontal_m_s)        # the steps were flown unguarded
    rc, out, err = run_cli(["identify", "--input", str(run_dir), "--json", "--no-segments"], capsys)
    assert rc == 0, err
    fits = json.loads(out)["fits"]
    for axis in ("xy", "z", "heading"):
        f = fits[axis]
        assert f["r2"] > 0.9 and 0.7 < f["gain"] < 1.2, (axis, f)
    assert 0.3 < fits["xy"]["time_constant_s"] < 1.2 and fits["xy"]["dead_time_s"] < 0.4, fits["xy"]
