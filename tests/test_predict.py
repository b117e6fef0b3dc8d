"""`companion predict`: input parsing and its error paths, JSON shape, causal replay and scoring."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from companion.cli import main as cli_main
from companion.commands.predict import InputError, read_deck_csv, replay
from companion.schema.forecast import ForecastConfig
from sitl.sea import camera_observations, paper_harsh, write_deck_csv


@pytest.fixture(scope="module")
def deck_csv(tmp_path_factory):
    path = tmp_path_factory.mktemp("deck") / "deck.csv"
    write_deck_csv(str(path), camera_observations(paper_harsh(0), 40.0, seed=1), comment="harsh sea, 40 s")
    return path


def write(tmp_path, text, name="in.csv"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def run(argv, capsys):
    code = cli_main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_json_shape_counts_and_readiness(deck_csv, capsys):
    code, out, err = run(["predict", "--input", str(deck_csv), "--json"], capsys)
    assert code == 0, err
    res = json.loads(out)
    assert set(res) == {"axes", "window", "landing_mode_share", "observations", "missing", "model"}
    assert set(res["axes"]) == {"roll", "pitch"}
    for axis in res["axes"].values():
        assert set(axis) == {"nrmse", "coverage_1sigma", "coverage_2sigma", "ready_s", "ready_share"}
        assert set(axis["nrmse"]) == {"0.25", "0.5", "1.0"}
        assert all(isinstance(v, float) and 0 <= v < 0.2 for v in axis["nrmse"].values())
        assert set(axis["coverage_1sigma"]) == set(axis["coverage_2sigma"]) == {"0.25", "0.5", "1.0"}
        for h in ("0.25", "0.5", "1.0"):
            assert 0 <= axis["coverage_1sigma"][h] <= axis["coverage_2sigma"][h] <= 1
        assert 0 < axis["ready_s"] <= 20.0
        assert 0.3 < axis["ready_share"] <= 1.0  # ready within 20 s of a 40 s log
    w = res["window"]
    assert w["threshold_deg"] == pytest.approx(math.degrees(ForecastConfig().window_tilt_threshold_rad), abs=0.01)
    assert w["horizon_s"] == ForecastConfig().touchdown_horizon_s
    assert w["precision"] is None or 0 <= w["precision"] <= 1
    assert w["scored"] > 0 and w["predicted"] <= w["scored"] and w["true"] <= w["scored"]
    assert set(res["landing_mode_share"]) <= {"forecast", "window", "tilt_agnostic", "abort"}
    assert sum(res["landing_mode_share"].values()) == pytest.approx(1.0)
    log = read_deck_csv(str(deck_csv))
    assert res["observations"] == len(log.t_s) == 1200
    assert res["missing"] == log.missing > 0
    assert res["model"] == "auto"  # the default


def test_horizons_model_and_output_options(deck_csv, tmp_path, capsys):
    out_csv = tmp_path / "preds.csv"
    code, out, err = run(["predict", "--input", str(deck_csv), "--json", "--horizons", "0.1,0.75", "--model", "ar",
                          "--output", str(out_csv), "--score", "all"], capsys)
    assert code == 0, err
    res = json.loads(out)
    assert set(res["axes"]["roll"]["nrmse"]) == {"0.1", "0.75"} and res["model"] == "ar"
    lines = out_csv.read_text().splitlines()
    assert lines[0].split(",") == ["t_s", "ready", "roll_rad_at_0.1s", "roll_rad_at_0.75s", "pitch_rad_at_0.1s",
                                   "pitch_rad_at_0.75s"]
    assert len(lines) == 1201


def test_text_report(deck_csv, capsys):
    code, out, _ = run(["predict", "--input", str(deck_csv), "--model", "persistence"], capsys)
    assert code == 0
    assert "model persistence" in out and "roll" in out and "cost: update" in out
    assert "inside 1σ/2σ" in out and "landing window (tilt < 8" in out and "landing mode:" in out
    assert "of the time" in out  # the ready share


def test_coverage_and_window_figures_match_their_definition(deck_csv):
    """The replay's coverage and window figures recomputed from its own per-forecast records."""
    log = read_deck_csv(str(deck_csv))
    cfg = ForecastConfig()
    res = replay(log, cfg, (0.5,), model="ar", score="all")
    from companion.commands.predict import _interp_valid
    use = log.t_s - log.t_s[0] >= 1.0
    e = res.predictions[:, 0, 0] - _interp_valid(log.t_s, log.roll_rad, log.t_s + 0.5)
    ok = use & np.isfinite(e) & np.isfinite(res.sigmas[:, 0, 0])
    assert res.coverage_1sigma["roll"][0.5] == pytest.approx(np.mean(np.abs(e[ok]) <= res.sigmas[ok, 0, 0]))
    assert res.ready_share["roll"] == pytest.approx(np.mean(res.axis_ready_flags[use, 0]))
    w = res.window
    assert w["predicted"] <= w["scored"] and (w["precision"] is None or 0 <= w["precision"] <= 1)


def test_degrees_comments_extra_columns_and_missing_cells(tmp_path):
    text = "# a comment\nextra,t_s,pitch_deg,roll_deg\n" + "".join(
        f"x,{k * 0.1:.1f},{'' if k == 3 else 2.0},{'NaN' if k == 5 else 1.0}\n" for k in range(10))
    text += "# trailing comment\n"
    log = read_deck_csv(write(tmp_path, text))
    assert len(log.t_s) == 10 and log.missing == 2
    assert log.roll_rad[0] == pytest.approx(math.radians(1.0)) and log.pitch_rad[0] == pytest.approx(math.radians(2.0))
    assert math.isnan(log.pitch_rad[3]) and math.isnan(log.roll_rad[5])


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("t_s,roll_rad\n0,1\n", ":1: header needs 'roll_rad' and 'pitch_rad'"),
        ("time,roll_rad,pitch_rad\n0,1,2\n", ":1: header has no 't_s' column"),
        ("# c\nt_s,roll_rad,pitch_rad\n0,0.1,0.2\n0.1,abc,0.2\n", ":4: column 'roll_rad': not a number: 'abc'"),
        ("t_s,roll_rad,pitch_rad\n0,0.1,0.2\n0.2,0.1,0.2\n0.1,0.1,0.2\n", ":4: time goes backwards"),
        ("t_s,roll_rad,pitch_rad\n0,0.1,0.2\n0.1,0.1\n", ":3: 2 cells, the header has 3"),
        ("t_s,roll_rad,pitch_rad\n,0.1,0.2\n", ":2: column 't_s': empty time"),
        ("t_s,roll_rad,pitch_rad\n0,inf,0.2\n", ":2: column 'roll_rad': not a finite number"),
        ("# only a comment\n", "empty file"),
        ("t_s,roll_rad,pitch_rad\n", "no data rows"),
    ],
)
def test_bad_input_exits_2_naming_the_line(tmp_path, capsys, text, fragment):
    path = write(tmp_path, text)
    with pytest.raises(InputError, match=None) as exc:
        read_deck_csv(path)
    assert fragment in str(exc.value) and path in str(exc.value)
    code, out, err = run(["predict", "--input", path], capsys)
    assert code == 2 and fragment in err and out == ""


def test_missing_file_bad_horizons_and_bad_config(tmp_path, deck_csv, capsys):
    code, _, err = run(["predict", "--input", str(tmp_path / "nope.csv")], capsys)
    assert code == 2 and "nope.csv" in err
    code, _, err = run(["predict", "--input", str(deck_csv), "--horizons", "0.5,2.0"], capsys)
    assert code == 2 and "--horizons" in err
    cfg = write(tmp_path, "version: 1\nforecast:\n  horizon_s: -1\n", "bad.yaml")
    code, _, err = run(["predict", "--input", str(deck_csv), "--config", cfg], capsys)
    assert code == 2 and "forecast.horizon_s" in err


def test_cli_entry_point_exit_code(tmp_path):
    path = write(tmp_path, "t_s,roll_rad,pitch_rad\n0,0.1,0.2\n0.1,x,0.2\n")
    res = subprocess.run([sys.executable, "-m", "companion", "predict", "--input", path],
                         capture_output=True, text=True)
    assert res.returncode == 2 and ":3:" in res.stderr


def test_replay_is_causal(deck_csv):
    """Changing the log after time T changes no forecast made before T."""
    log = read_deck_csv(str(deck_csv))
    cfg = ForecastConfig()
    a = replay(log, cfg, (0.5,), score="all")
    cut = int(np.searchsorted(log.t_s, 25.0))
    log.roll_rad[cut:] = 0.0
    log.pitch_rad[cut:] = 0.0
    b = replay(log, cfg, (0.5,), score="all")
    assert np.array_equal(a.predictions[:cut], b.predictions[:cut])
    assert not np.array_equal(a.predictions[cut + 10:], b.predictions[cut + 10:])
