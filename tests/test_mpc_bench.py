"""The two MPC benchmarks run end to end on a tiny budget and print the documented JSON."""

from __future__ import annotations

import argparse
import json

import pytest

from companion.bench import landing_numeric, mpc as bench_mpc
from companion.bench.landing_numeric import RunResult, summarise


def _args(module, argv):
    parser = argparse.ArgumentParser()
    module.configure(parser)
    return parser.parse_args(argv)


def test_landing_numeric_json_and_plot(tmp_path, capsys):
    plot = tmp_path / "fig5.png"
    args = _args(landing_numeric, ["--runs", "2", "--seed", "3", "--json", "--jobs", "1", "--time-cap-s", "40",
                                   "--plot", str(plot)])
    assert landing_numeric.main(args) == 0
    out = json.loads(capsys.readouterr().out)
    for name in ("mpc_ne", "standard"):
        r = out[name]
        assert set(r["under_deg"]) == {"5", "10", "15", "20"}
        shares = [r["under_deg"][k] for k in ("5", "10", "15", "20")]
        assert all(0.0 <= s <= 1.0 for s in shares) and shares == sorted(shares)
        assert r["runs"] == 2 and 0 <= r["timeouts"] <= 2
        assert set(r["time_to_touchdown_s"]) == {"median", "p90"}
    assert out["mpc_ne"]["timeouts"] == 0  # MPC-NE lands well within 40 s on these seeds
    assert plot.exists() and plot.stat().st_size > 1000


def test_timeouts_count_as_misses():
    results = [RunResult(0, 5.0, 0.05, 0.8, 0.0, 100), RunResult(1, None, None, None, None, 3000)]
    s = summarise(results)
    assert s["under_deg"]["5"] == 0.5 and s["under_deg"]["20"] == 0.5
    assert s["timeouts"] == 1 and s["time_to_touchdown_s"]["median"] == 5.0


def test_landing_numeric_rejects_bad_arguments(capsys):
    assert landing_numeric.main(_args(landing_numeric, ["--runs", "0"])) == 2
    assert landing_numeric.main(_args(landing_numeric, ["--controllers", "shmpc"])) == 2
    assert landing_numeric.main(_args(landing_numeric, ["--lookahead-steps", "0"])) == 2


def test_bench_mpc_json(capsys):
    args = _args(bench_mpc, ["--json", "--seeds", "1", "--time-cap-s", "2.0", "--gap-every", "20"])
    assert bench_mpc.main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["solve_ms"]) == {"median", "p99", "max"}
    assert out["ticks"] >= 30 and out["gap_ticks"] >= 1
    assert 0.0 <= out["objective_gap"] <= out["objective_gap_max"]
    assert out["solve_ms"]["median"] > 0.0


@pytest.mark.parametrize("argv", [["--seeds", "0"], ["--gap-every", "0"]])
def test_bench_mpc_rejects_bad_arguments(argv):
    assert bench_mpc.main(_args(bench_mpc, argv)) == 2
