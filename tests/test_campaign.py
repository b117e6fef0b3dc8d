"""The landing campaign (companion.campaign): its statistics on given rows, and a short campaign through the CLI
whose per-seed figures do not depend on the number of worker processes."""

from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path

import pytest

from companion import campaign
from companion.cli import main as cli_main

REPO = Path(__file__).resolve().parents[1]


def _wilson_closed_form(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson (1927) score interval: (p + z²/2n ± z·sqrt(p(1−p)/n + z²/4n²)) / (1 + z²/n)."""
    p = k / n
    centre = p + z * z / (2 * n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (centre - half) / (1 + z * z / n), (centre + half) / (1 + z * z / n)


@pytest.mark.parametrize("k,n,low,high", [
    # Newcombe (1998), Stat. Med. 17:857, Table I, method 3 (Wilson score without continuity correction)
    (81, 263, 0.2553, 0.3662), (15, 148, 0.0624, 0.1605), (0, 20, 0.0, 0.1611), (1, 29, 0.0061, 0.1718)])
def test_wilson_interval_matches_published_values(k, n, low, high):
    lo, hi = campaign.wilson_interval(k, n)
    assert lo == pytest.approx(low, abs=6e-5) and hi == pytest.approx(high, abs=6e-5)
    c_lo, c_hi = _wilson_closed_form(k, n)
    assert lo == pytest.approx(c_lo, abs=6e-5) and hi == pytest.approx(c_hi, abs=6e-5)


def test_wilson_interval_of_no_runs_is_none():
    assert campaign.wilson_interval(0, 0) is None


def _row(controller="mpc_ne", landed=True, tilt=3.0, sink=0.5, offset=0.1, ready=10.0, land=5.0, attempts=1,
         crashed=False, ditched=False, seed=1, reacquire=0.0):
    failure = crashed or ditched or (tilt is not None and tilt >= 20.0)
    return {"scenario": "x", "seed": seed, "controller": controller, "wind_m_s": None, "landed": landed,
            "final_phase": "DONE" if landed else "FAILED", "attempts": attempts, "tilt_deg": tilt if landed else None,
            "sink_m_s": sink if landed else None, "offset_m": offset if landed else None,
            "ready_s": ready if landed else None, "land_phase_s": land, "crashed": crashed, "ditched": ditched,
            "failure": failure, "sim_time_s": 40.0, "wall_s": 10.0, "cpu_s": 5.0, "reacquire_s": reacquire,
            "error": None}


def test_group_stats_on_given_rows():
    rows = [_row(tilt=3.0, sink=0.2, offset=0.1, ready=10.0, land=4.0),
            _row(tilt=7.0, sink=0.4, offset=0.2, ready=20.0, land=6.0, attempts=2),
            _row(tilt=12.0, sink=0.6, offset=0.3, ready=60.0, land=8.0),
            _row(tilt=25.0, sink=0.8, offset=0.4, ready=30.0, land=10.0, crashed=True),   # tipped over: a failure
            _row(landed=False, tilt=None, land=None, ditched=True)]                       # ditched: a failure
    s = campaign.group_stats(rows)
    assert s["runs"] == 5
    assert s["landed"] == pytest.approx(4 / 5)
    assert s["under_deg"] == {"5": pytest.approx(1 / 5), "10": pytest.approx(2 / 5), "15": pytest.approx(3 / 5),
                              "20": pytest.approx(3 / 5)}
    assert s["failures"] == 2
    assert s["landed_within_50s"] == pytest.approx(3 / 5)      # 10, 20, 30 s; 60 s is too late
    assert s["first_attempt"] == pytest.approx(3 / 5)
    # medians / p95 over the landed runs (numpy linear interpolation): sink 0.2 0.4 0.6 0.8
    assert s["sink_m_s"] == {"median": pytest.approx(0.5), "p95": pytest.approx(0.77)}
    assert s["offset_m"] == {"median": pytest.approx(0.25), "p95": pytest.approx(0.385)}
    assert s["ready_s"] == {"median": pytest.approx(25.0), "p95": pytest.approx(55.5)}
    assert s["land_phase_s"] == {"median": pytest.approx(7.0)}
    assert tuple(s["wilson_95"]["under_deg"]["10"]) == campaign.wilson_interval(2, 5)
    assert tuple(s["wilson_95"]["failures"]) == campaign.wilson_interval(2, 5)


def test_summarise_splits_controllers_and_winds():
    rows = [dict(_row(seed=1), wind_m_s=0.0), dict(_row(seed=1, tilt=14.0), wind_m_s=9.0),
            dict(_row(controller="standard", seed=1, tilt=18.0), wind_m_s=0.0),
            dict(_row(controller="standard", seed=1, landed=False), wind_m_s=9.0)]
    s = campaign.summarise(rows)
    assert s["mpc_ne"]["runs"] == 2 and s["standard"]["runs"] == 2
    assert s["mpc_ne"]["under_deg"]["10"] == pytest.approx(0.5)
    assert set(s["wind_sweep"]) == {"0", "9"}
    assert s["wind_sweep"]["9"]["standard"]["landed"] == 0.0
    assert s["wind_sweep"]["0"]["mpc_ne"]["under_deg"]["10"] == 1.0
    assert s["realtime_factor"] == pytest.approx(8.0) and s["realtime_factor_wall"] == pytest.approx(4.0)
    assert s["mpc_ne"]["tag_lost"] == 0.0
    assert campaign.summarise([_row(reacquire=3.5), _row(seed=2)])["mpc_ne"]["tag_lost"] == pytest.approx(0.5)
    line = campaign.progress_line(rows, 8)
    assert line.startswith("campaign 4/8") and "mpc_ne: landed 2/2, <10° 1/2" in line and "standard: landed 1/2" in line


def test_wind_override_replaces_only_the_mean_wind():
    base = campaign.scenario_for("paper-harsh", None)
    sc = campaign.scenario_for("paper-harsh", 9.0)
    assert sc.wind.mean_m_s == 9.0 and base.wind.mean_m_s != 9.0
    assert sc.wind.gust_std_m_s == base.wind.gust_std_m_s and sc.sea == base.sea


def test_yaml_path_is_named_by_its_stem(tmp_path):
    from companion.commands.sim import scenario_label

    assert scenario_label(str(tmp_path / "some" / "dir" / "x.yaml")) == "x"
    assert scenario_label("paper-harsh") == "paper-harsh"
    assert campaign.default_output(str(tmp_path), "some/dir/x.yaml").parent == tmp_path
    assert campaign.default_output(str(tmp_path), "some/dir/x.yaml").name.endswith("-campaign-x")


@pytest.mark.parametrize("argv", [["--seeds", "2"],                               # a campaign needs --lockstep
                                  ["--lockstep", "--seeds", "2", "--wind-m-s", "13"],
                                  ["--lockstep", "--seeds", "2", "--jobs", "-1"],
                                  ["--lockstep", "--seeds", "2", "--truth-deck", "--camera", "pose-noise"],
                                  ["--lockstep", "--seeds", "2", "--camera", "pose-noise", "--pose-noise-fit", "nope.json"],
                                  ["--lockstep", "--controller", "both"],              # one run, one controller
                                  ["--lockstep", "--wind-m-s", "6", "9"],              # one run, one wind
                                  ["--lockstep", "--camera", "pose-noise", "--pose-noise-fit", "nope.json"]])
def test_bad_campaign_options_exit_2(argv, tmp_path):
    assert cli_main(["sim", "--record-dir", str(tmp_path), *argv]) == 2
    assert not any(tmp_path.glob("*campaign*"))


_FIGURES = ("seed", "controller", "wind_m_s", "landed", "final_phase", "attempts", "tilt_deg", "sink_m_s", "offset_m",
            "ready_s", "land_phase_s", "crashed", "ditched", "failure", "sim_time_s")


def test_short_campaign_writes_the_run_directory_and_does_not_depend_on_jobs(tmp_path, capsys):
    """2 seeds, truth deck, 45 s, scenario given as a YAML path, J=2 through the CLI; then the same runs with J=1."""
    sc = tmp_path / "scenarios" / "my-sea.yaml"
    sc.parent.mkdir()
    shutil.copy(REPO / "sitl" / "scenarios" / "paper-harsh.yaml", sc)
    out = tmp_path / "campaign"
    code = cli_main(["sim", "--lockstep", "--truth-deck", "--scenario", str(sc), "--seeds", "2", "--jobs", "2",
                     "--duration-s", "45", "--wind-m-s", "6", "--output", str(out), "--record-dir", str(tmp_path),
                     "--json"])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    assert "campaign 2/2 | mpc_ne: landed" in captured.err       # the progress line
    for name in ("summary.json", "summary.md", "runs.csv", *campaign.PLOTS):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    assert json.loads(captured.out) == summary
    s = summary["mpc_ne"]
    assert set(s) >= {"runs", "landed", "under_deg", "failures", "landed_within_50s", "first_attempt", "ready_s",
                      "sink_m_s", "offset_m", "land_phase_s"}
    assert set(s["under_deg"]) == {"5", "10", "15", "20"}
    assert set(s["sink_m_s"]) == {"median", "p95"} and set(s["offset_m"]) == {"median", "p95"}
    assert s["runs"] == 2 and s["failures"] == 0 and s["landed"] == 1.0   # both seeds land well within 45 s
    assert summary["realtime_factor"] > 0 and "standard" not in summary
    assert summary["campaign"]["scenario"] == "my-sea"
    md = (out / "summary.md").read_text()
    assert "# Landing campaign — my-sea" in md and "| under 10° |" in md and "[" in md
    with open(out / "runs.csv", newline="") as f:
        csv_rows = list(csv.DictReader(f))
    assert [r["seed"] for r in csv_rows] == ["1", "2"] and {r["wind_m_s"] for r in csv_rows} == {"6.0"}
    assert all(r["scenario"] == "my-sea" for r in csv_rows)

    from companion.config import default_config_path, load_config

    specs = campaign.campaign_specs(str(sc), [1, 2], ["mpc_ne"], [6.0], 45.0, "truth-deck",
                                    load_config(str(default_config_path())))
    serial = campaign.run_campaign(specs, jobs=1)
    for r, c in zip(serial, csv_rows):
        for k in _FIGURES:
            assert ("" if r[k] is None else str(r[k])) == c[k], (r["seed"], k)   # runs.csv holds the exact (repr) float of every figure


def test_one_lockstep_run_with_a_campaigns_options_flies_that_campaigns_run(tmp_path, capsys):
    """`companion sim --lockstep --seed S` with the campaign's --camera pose-noise, --controller and --wind-m-s
    flies exactly the campaign's run S (same touchdown figures; seed 2 lands within the 60 s), recorded in --record-dir."""
    opts = ["--scenario", "paper-harsh", "--camera", "pose-noise", "--controller", "standard", "--wind-m-s", "9",
            "--duration-s", "60"]
    out = tmp_path / "campaign"
    assert cli_main(["sim", "--lockstep", *opts, "--seeds", "1", "--seed-from", "2", "--jobs", "1",
                     "--output", str(out), "--record-dir", str(tmp_path)]) == 0
    with open(out / "runs.csv", newline="") as f:
        (row,) = list(csv.DictReader(f))
    capsys.readouterr()
    code = cli_main(["sim", "--lockstep", *opts, "--seed", "2", "--record-dir", str(tmp_path / "one"), "--json"])
    report = json.loads(capsys.readouterr().out)
    assert code == (0 if row["landed"] == "True" else 1)
    assert report["attempts"] == int(row["attempts"]) and report["final_phase"] == row["final_phase"]
    td = report["touchdown"]
    assert repr(td["tilt_deg"]) == row["tilt_deg"] and repr(td["sink_m_s"]) == row["sink_m_s"]
    assert len(list((tmp_path / "one").glob("*lockstep-paper-harsh/ticks.csv"))) == 1


def test_a_second_contact_over_the_failure_tilt_is_a_failure_even_when_the_first_was_not():
    """The touchdown record is the first contact; a lift-off and a second contact at ≥ 20° is a tip-over."""
    from companion.campaign import group_stats, row_from_report

    base = {"landed": True, "final_phase": "DONE", "attempts": 1, "crashed": False, "ditched": False,
            "phases": {"LAND": 12.0}, "sim_time_s": 40.0}
    once = row_from_report(dict(base, touchdown={"tilt_deg": 12.9, "sink_m_s": 0.4, "offset_m": 0.1,
                                                 "time_since_ready_s": 8.0, "contacts": 1, "worst_tilt_deg": 12.9}))
    twice = row_from_report(dict(base, touchdown={"tilt_deg": 12.9, "sink_m_s": 0.4, "offset_m": 0.1,
                                                  "time_since_ready_s": 8.0, "contacts": 2, "worst_tilt_deg": 24.3}))
    assert not once["failure"] and once["contacts"] == 1
    assert twice["failure"] and twice["contacts"] == 2 and twice["worst_tilt_deg"] == 24.3
    s = group_stats([once, twice])
    assert s["failures"] == 1 and s["more_than_one_contact"] == 0.5


def test_within_50_s_counts_from_the_first_time_the_forecast_was_ready():
    """The paper: "within 50 seconds of reaching its FFT accuracy threshold".  A readiness that lapsed and came back
    does not restart the clock: a touchdown 2 s into a late ready streak but 61 s after the first ready is late."""
    from companion.campaign import group_stats, row_from_report

    base = {"landed": True, "final_phase": "DONE", "attempts": 1, "crashed": False, "ditched": False,
            "phases": {"LAND": 60.0}, "sim_time_s": 90.0}
    late = row_from_report(dict(base, touchdown={"tilt_deg": 4.0, "sink_m_s": 0.4, "offset_m": 0.1,
                                                 "time_since_ready_s": 2.0, "time_since_first_ready_s": 61.0,
                                                 "contacts": 1, "worst_tilt_deg": 4.0}))
    soon = row_from_report(dict(base, touchdown={"tilt_deg": 4.0, "sink_m_s": 0.4, "offset_m": 0.1,
                                                 "time_since_ready_s": 2.0, "time_since_first_ready_s": 12.0,
                                                 "contacts": 1, "worst_tilt_deg": 4.0}))
    assert (late["ready_s"], late["ready_streak_s"]) == (61.0, 2.0)
    s = group_stats([late, soon])
    assert s["landed_within_50s"] == 0.5 and s["ready_s"]["median"] == 36.5


def test_the_forecast_tracking_guard_trips_are_counted_per_run_and_over_the_campaign():
    from companion.campaign import group_stats, row_from_report, summary_markdown

    base = {"landed": True, "final_phase": "DONE", "attempts": 1, "crashed": False, "ditched": False,
            "phases": {"LAND": 12.0}, "sim_time_s": 40.0,
            "touchdown": {"tilt_deg": 4.0, "sink_m_s": 0.4, "offset_m": 0.1, "time_since_ready_s": 8.0,
                          "contacts": 1, "worst_tilt_deg": 4.0}}
    rows = [row_from_report(dict(base, forecast_off_track_trips=n)) for n in (0, 0, 3, 1)]
    assert [r["off_track_trips"] for r in rows] == [0, 0, 3, 1]
    s = group_stats(rows)
    assert s["forecast_off_track"] == 0.5 and s["counts"]["off_track"] == 2
    assert s["off_track_trips"]["median"] == 0.5 and s["off_track_trips"]["p95"] == 2.7
    md = summary_markdown({"mpc_ne": s})
    assert "| forecast off track at least once (trips median / p95) | 50.0 % (0.5 / 2.7) |" in md
