"""`companion bench hover`: the mission holds its WAIT hover (the forecaster never reports ready) and the bench
measures it; bad arguments exit 2.  Figures are the bench's to print; this checks that they are measured."""

from __future__ import annotations

import json
import math

from companion.cli import main


def test_hover_bench_holds_wait_and_measures(capsys):
    rc = main(["bench", "hover", "--no-camera", "--wind-m-s", "6", "--gust-m-s", "1.5", "--seconds", "4",
               "--settle-s", "1", "--seed", "1", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    (run,) = out["runs"]
    assert run["reached_wait"] and run["measured_s"] >= 3.9
    assert run["phases"] == {"WAIT": 1.0}                 # never LAND: the forecaster is held not ready
    for key in ("xy_rms_m", "xy_max_m", "z_rms_m", "rms_3d_m"):
        assert math.isfinite(run["ref"][key]) and run["ref"][key] >= 0.0, key
    assert run["ref"]["xy_rms_m"] <= run["ref"]["xy_max_m"]
    assert math.isfinite(run["pad"]["reference_shift_mean_m"]) and run["pad"]["xy_rms_m"] <= run["pad"]["xy_max_m"]
    assert run["ref"]["rms_3d_m"] < 1.0                   # a hover, not a drift (the figure itself is the bench's)
    assert run["tag_in_view"] is None                     # no camera: not measured
    assert 4.0 < run["wind"]["mean_speed_m_s"] < 8.0
    assert out["config"]["height_m"] == 3.0 and out["median"]["ref_xy_rms_m"] == run["ref"]["xy_rms_m"]


def test_hover_bench_rejects_bad_arguments(capsys):
    assert main(["bench", "hover", "--seconds", "0"]) == 2
    assert "--seconds" in capsys.readouterr().err
    assert main(["bench", "hover", "--wind-m-s", "13", "--wind-max-m-s", "12"]) == 2
    assert "wind" in capsys.readouterr().err
    assert main(["bench", "hover", "--sea", "nonsense"]) == 2
    assert "nonsense" in capsys.readouterr().err
    assert main(["bench", "hover", "--vehicle", "no_such_key=1"]) == 2
    assert "vehicle.no_such_key" in capsys.readouterr().err
    assert main(["bench", "hover", "--vehicle", "response_time_scale=fast"]) == 2
    assert "response_time_scale=fast" in capsys.readouterr().err


def test_hover_bench_holds_wait_where_a_landing_mode_would_allow_a_landing(capsys):
    """In still air over the paper-harsh deck the forecaster measures a landing mode that lets WAIT enter LAND
    without readiness (``window``); the bench hides it as well as readiness, so the whole hover is measured."""
    rc = main(["bench", "hover", "--no-camera", "--wind-m-s", "0", "--gust-m-s", "1", "--gust-tau-s", "2.5",
               "--wind-max-m-s", "4", "--seconds", "60", "--seed", "0", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    (run,) = out["runs"]
    assert run["phases"] == {"WAIT": 1.0} and run["measured_s"] >= 59.9


def test_hover_bench_margin_flies_every_variant_with_its_vehicle(capsys):
    from companion.bench.hover import MARGIN_VARIANTS

    rc = main(["bench", "hover", "--margin", "--no-camera", "--wind-m-s", "0", "--gust-m-s", "0.5", "--seconds", "4",
               "--settle-s", "1", "--seed", "1", "--vehicle", "mass_kg=2.0", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and set(out["margin"]) == set(MARGIN_VARIANTS)
    assert out["config"]["vehicle"] == {"mass_kg": 2.0}
    for name, m in out["margin"].items():
        assert m["vehicle"] == MARGIN_VARIANTS[name]
        (run,) = m["runs"]
        assert run["phases"] == {"WAIT": 1.0}, name
        first, second = run["ref"]["xy_rms_first_half_m"], run["ref"]["xy_rms_second_half_m"]
        assert math.isfinite(first) and math.isfinite(second)
        assert min(first, second) <= run["ref"]["xy_rms_m"] <= max(first, second) + 1e-12
