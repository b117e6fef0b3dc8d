"""Margin of the closed loop against a vehicle that differs from the controller's response model (issue 12,
item 3): the lockstep simulation (daemon core + SITL stub with its PX4-like velocity loop, truth deck, still
air) for the nominal vehicle and for time constant ×0.5 and ×2, dead time +100 ms, gain ×0.7 and ×1.3.
Asserted: no limit cycle in the hover 3 m above the pad (horizontal position RMS ≤ 0.1 m, the second half of the
hover not oscillating more than the first) and a landing that completes."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from companion.bench.hover import MARGIN_VARIANTS
from companion.commands.sim import run_lockstep
from companion.config import CompanionConfig

ROOT = Path(__file__).resolve().parent.parent

# the variants (the same set as ``companion bench hover --margin``, which flies them in gusts too)
VARIANTS = MARGIN_VARIANTS


def _scenario(tmp_path: Path, knobs: dict) -> str:
    sc = yaml.safe_load((ROOT / "sitl" / "scenarios" / "paper-harsh.yaml").read_text())
    sc["name"] = "margin"
    sc["wind"] = {"mean_m_s": 0.0, "from_deg": 0.0, "gust_std_m_s": 0.0, "gust_tau_s": 2.5, "max_m_s": 0.0}
    sc["vehicle"] = dict(knobs)
    path = tmp_path / "margin.yaml"
    path.write_text(yaml.safe_dump(sc))
    return str(path)


def _hover_errors(run_dir: Path, skip_s: float = 3.0) -> np.ndarray:
    """Horizontal distance (m) from the reference over the WAIT phase (3 m above the pad), after ``skip_s``."""
    rows = [r for r in csv.DictReader((run_dir / "ticks.csv").open()) if r["phase"] == "WAIT"]
    assert rows, "no WAIT phase recorded"
    t0 = float(rows[0]["t_s"])
    err = [math.hypot(float(r["x_m"]) - float(r["ref_x_m"]), float(r["y_m"]) - float(r["ref_y_m"]))
           for r in rows if float(r["t_s"]) >= t0 + skip_s]
    return np.array(err)


@pytest.mark.parametrize("name", list(VARIANTS))
def test_hover_has_no_limit_cycle_and_the_landing_completes(tmp_path, name):
    report = run_lockstep(CompanionConfig(), _scenario(tmp_path, VARIANTS[name]), seed=1, duration_s=240.0,
                          camera=False, record_dir=str(tmp_path / "runs"))
    err = _hover_errors(Path(report["run_dir"]))
    assert err.size >= 100
    rms = float(np.sqrt(np.mean(err**2)))
    half = err.size // 2
    early, late = float(np.sqrt(np.mean(err[:half] ** 2))), float(np.sqrt(np.mean(err[half:] ** 2)))
    print(f"{name}: hover xy RMS {rms:.3f} m (early {early:.3f}, late {late:.3f}), final phase "
          f"{report['final_phase']}, attempts {report['attempts']}, world touchdown {report['touchdown']}")
    assert rms <= 0.1
    assert late <= 1.5 * early + 0.02  # not growing
    # The mission's touchdown → disarm on the deck.  (The lockstep report's "landed" also needs the world to
    # have registered the contact, which a soft touchdown may reach only after the loop has stopped at DONE.)
    assert report["final_phase"] == "DONE", report
