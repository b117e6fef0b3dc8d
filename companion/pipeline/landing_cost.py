"""Landing cost J2 of MPC-NE (paper §III-D, eq. 17–18; DESIGN.md §4).

    g(z̃, b4, b5) = f(z̃) · (b4² + b5²)                                                  (eq. 17)
    J2 = α_L Σ_{m=1..Mp} g(z̃_m, b4,m, b5,m),   α_L = 1200                             (eq. 16)

with z̃ the height of the vehicle above the deck (metres, ≥ 0 above it; NED: z̃ = z_deck − z), b4 and b5
the deck roll and pitch (radians) forecast at the same instant, and the piecewise sigmoid of eq. 18,
written as in the paper (note its double negatives):

    f(z̃) = (1 + exp(−(z̃ − h_d)/(−0.15)))⁻¹    if z̃ ≥ 0.16
           (1 + exp((z̃ − 0.1)/(−0.01)))⁻¹       otherwise

i.e. f(z̃) = σ(−(z̃ − h_d)/0.15) above 0.16 m and σ((z̃ − 0.1)/0.01) below, σ(s) = 1/(1 + e^(−s)).
f ≈ 1 between 0.1 m and h_d (the barrier), drops to 0 above the waiting height h_d = 1.1 m and below
0.1 m (on the deck).  At the switch z̃ = 0.16 m the two branches differ by ~6·10⁻⁴ (paper's form, kept).

σ is evaluated with :func:`scipy.special.expit` (no overflow for any height); the derivatives are
σ' = σ(1 − σ)·ds/dz̃.
"""

from __future__ import annotations

import numpy as np
from scipy.special import expit

UPPER_SCALE_M = 0.15
"""Width of the upper sigmoid (paper eq. 18: 0.15)."""
LOWER_CENTRE_M = 0.1
"""Centre of the lower sigmoid (paper eq. 18: 0.1 m)."""
LOWER_SCALE_M = 0.01
"""Width of the lower sigmoid (paper eq. 18: 0.01)."""
SWITCH_HEIGHT_M = 0.16
"""Height at which eq. 18 switches branch (paper: 0.16 m)."""


def landing_weight(height_m: np.ndarray, wait_height_m: float = 1.1) -> np.ndarray:
    """f(z̃) of eq. 18 for heights above the deck ``height_m`` (m); ``wait_height_m`` is h_d."""
    h = np.asarray(height_m, dtype=float)
    upper = expit(-(h - wait_height_m) / UPPER_SCALE_M)
    lower = expit((h - LOWER_CENTRE_M) / LOWER_SCALE_M)
    return np.where(h >= SWITCH_HEIGHT_M, upper, lower)


def landing_weight_and_slope(height_m: np.ndarray, wait_height_m: float = 1.1) -> tuple[np.ndarray, np.ndarray]:
    """f(z̃) of eq. 18 and its derivative df/dz̃ (per metre), elementwise (one-sided at the 0.16 m switch)."""
    h = np.asarray(height_m, dtype=float)
    upper_branch = h >= SWITCH_HEIGHT_M
    scale = np.where(upper_branch, -1.0 / UPPER_SCALE_M, 1.0 / LOWER_SCALE_M)
    centre = np.where(upper_branch, wait_height_m, LOWER_CENTRE_M)
    f = expit((h - centre) * scale)
    return f, f * (1.0 - f) * scale


def landing_cost_g(height_m: np.ndarray, roll_rad: np.ndarray, pitch_rad: np.ndarray, wait_height_m: float = 1.1) -> np.ndarray:
    """g(z̃, b4, b5) = f(z̃)·(b4² + b5²) of eq. 17, elementwise (rad²)."""
    return landing_weight(height_m, wait_height_m) * (np.square(roll_rad) + np.square(pitch_rad))


def tilt_weight(roll_rad: np.ndarray, pitch_rad: np.ndarray) -> np.ndarray:
    """b4² + b5² (rad²), the tilt factor of eq. 17."""
    return np.square(np.asarray(roll_rad, float)) + np.square(np.asarray(pitch_rad, float))


def landing_cost_j2(height_m: np.ndarray, roll_rad: np.ndarray, pitch_rad: np.ndarray, alpha_landing: float = 1200.0,
                    wait_height_m: float = 1.1) -> float:
    """J2 = α_L Σ_m f(z̃_m)(b4,m² + b5,m²) over the given predicted heights and forecast tilts (eq. 16–17)."""
    return float(alpha_landing * np.sum(landing_cost_g(height_m, roll_rad, pitch_rad, wait_height_m)))
