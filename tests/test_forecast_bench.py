"""`companion bench forecast`: JSON shape, the --real option and bad arguments (figures are not asserted)."""

from __future__ import annotations

import json

import pytest

from companion.cli import main as cli_main
from sitl.sea import camera_observations, irregular, write_deck_csv


def test_bench_json_shape_with_a_real_record(tmp_path, capsys):
    rec = tmp_path / "buoy_like.csv"
    write_deck_csv(str(rec), camera_observations(irregular(3), 75.0, seed=4, rate_hz=10.0))
    code = cli_main(["bench", "forecast", "--json", "--duration-s", "36", "--score-from-s", "30",
                     "--models", "persistence,ar", "--real", str(rec)])
    out = capsys.readouterr().out
    assert code == 0
    res = json.loads(out)
    assert set(res) == {"scenarios"}
    assert set(res["scenarios"]) == {"paper-harsh", "irregular", "buoy_like"}
    # a real record carries the bench's own sliding-window least-squares AR beside the models
    base = res["scenarios"]["buoy_like"].pop("sliding_ar")
    assert set(base["nrmse_axes"]) == {"roll", "pitch"}
    assert all(0 < v < 1 for a in base["nrmse_axes"].values() for v in a.values())
    for models in res["scenarios"].values():
        assert set(models) == {"persistence", "ar"}
        for entry in models.values():
            assert set(entry["nrmse"]) == {"0.25", "0.5", "1.0"}
            assert all(v is None or v >= 0 for v in entry["nrmse"].values())
            assert entry["update_us"] > 0
            assert 0 < entry["update_us_median"] <= entry["update_us_p99"]
            assert "ready_s" in entry


def test_bench_bad_arguments(tmp_path, capsys):
    assert cli_main(["bench", "forecast", "--models", "oracle"]) == 2
    assert cli_main(["bench", "forecast", "--duration-s", "20"]) == 2
    assert cli_main(["bench", "forecast", "--no-synthetic", "--real", str(tmp_path / "nope.csv")]) == 2
    assert "nope.csv" in capsys.readouterr().err


def test_bench_sliding_baseline_matches_its_definition():
    """The baseline on a pure AR(2) process at 10 Hz: the fitted recursion is the process' own."""
    import numpy as np

    from companion.bench.forecast import origin_indices, origin_nrmse, sliding_ar_baseline

    rng = np.random.default_rng(1)
    n = 1500
    w, r = 2 * np.pi * 0.1 / 10.0, 0.98
    a1, a2 = 2 * r * np.cos(w), -r * r
    z = np.zeros(n)
    for k in range(2, n):
        z[k] = a1 * z[k - 1] + a2 * z[k - 2] + rng.normal()
    t = np.arange(n) * 0.1
    origins = origin_indices(t, 62.0, 1.0, 1.0)
    assert t[origins[0]] == 62.0 and np.all(np.diff(t[origins]) == pytest.approx(1.0))
    pred = sliding_ar_baseline(t, z, origins, (0.1,))
    # one step ahead, the ideal forecast is a1 z_k + a2 z_{k-1}: the baseline (20 lags fitted on 600 samples) is
    # close to it -- within 0.3 innovation σ (persistence would be off by more than one)
    ideal = a1 * z[origins] + a2 * z[origins - 1]
    assert np.sqrt(np.mean((pred[:, 0] - ideal) ** 2)) < 0.3 * np.std(z[origins + 1] - ideal)
    nr = origin_nrmse(t, z, origins, pred, (0.1,))[0.1]
    assert nr == pytest.approx(np.sqrt(np.mean((pred[:, 0] - z[origins + 1]) ** 2)) / np.std(z[origins + 1]))


def test_bench_default_real_record_missing_is_a_clear_error(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # no ../shared beside it
    assert cli_main(["bench", "forecast", "--no-synthetic", "--real"]) == 2
    err = capsys.readouterr().err
    assert "real_buoy_humboldt_z05_10hz.csv" in err and "no such file" in err
