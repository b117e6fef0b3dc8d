"""`companion bench forecast`: JSON shape, the --real option and bad arguments (figures are not asserted)."""

from __future__ import annotations

import json

from companion.cli import main as cli_main
from sitl.sea import camera_observations, irregular, write_deck_csv


def test_bench_json_shape_with_a_real_record(tmp_path, capsys):
    rec = tmp_path / "buoy_like.csv"
    write_deck_csv(str(rec), camera_observations(irregular(3), 36.0, seed=4, rate_hz=10.0))
    code = cli_main(["bench", "forecast", "--json", "--duration-s", "36", "--score-from-s", "30",
                     "--models", "persistence,ar", "--real", str(rec)])
    out = capsys.readouterr().out
    assert code == 0
    res = json.loads(out)
    assert set(res) == {"scenarios"}
    assert set(res["scenarios"]) == {"paper-harsh", "irregular", "buoy_like"}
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
