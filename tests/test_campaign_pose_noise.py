"""The pose-noise camera (companion.pose_noise): the fit to `companion bench vision` figures, the draws, and the
deck poses it hands the lockstep loop (capture-stamped, delivered after the camera latency, seeded)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.pose_noise import BUNDLED_BENCH, PoseNoiseModel, PoseNoiseSource, fit_abs_quantiles, model_for
from sitl.scenario import load_scenario
from sitl.world import World


def test_fit_of_gaussian_figures_is_gaussian():
    s, dof = fit_abs_quantiles(0.6744897501960817, 1.959963984540054)   # |N(0, 1)|: median, p95
    assert math.isinf(dof) and s == pytest.approx(1.0, rel=1e-9)


@pytest.mark.parametrize("dof", [1.0, 2.5, 6.0])
def test_fit_recovers_a_student_t(dof):
    from scipy.stats import t

    s, d = fit_abs_quantiles(0.3 * t.ppf(0.75, dof), 0.3 * t.ppf(0.975, dof))
    assert d == pytest.approx(dof, rel=1e-4) and s == pytest.approx(0.3, rel=1e-4)


def test_bundled_model_draws_reproduce_the_bench_figures():
    m = PoseNoiseModel.from_bench(BUNDLED_BENCH, fx_px=1100.0)   # the bench camera: no focal rescaling
    e = np.degrees(np.abs(np.array([m.draw(np.random.default_rng([3, i])) for i in range(40000)])))
    d = BUNDLED_BENCH["detectors"]["apriltag3"]
    for k, axis in enumerate(("roll", "pitch")):
        assert np.median(e[:, k]) == pytest.approx(d[f"{axis}_err_deg"]["median"], rel=0.03)
        assert np.percentile(e[:, k], 95) == pytest.approx(d[f"{axis}_err_deg"]["p95"], rel=0.05)
    half = PoseNoiseModel.from_bench(BUNDLED_BENCH, fx_px=2200.0)  # twice the focal length: half the angle error
    assert half.roll_scale_rad == pytest.approx(m.roll_scale_rad / 2) and half.roll_dof == m.roll_dof


def test_bad_bench_output_is_a_clear_error():
    with pytest.raises(ValueError, match="not companion bench vision output"):
        PoseNoiseModel.from_bench({"detectors": {}})


def test_detection_rate_by_height_band():
    m = dataclasses.replace(model_for(load_scenario("paper-harsh")),
                            detection_rate_by_height=(((1.0, 2.0), 0.9), ((2.0, 3.0), 0.5)))
    assert (m.detection_rate(0.5), m.detection_rate(1.5), m.detection_rate(2.5), m.detection_rate(9.0)) == \
        (0.9, 0.9, 0.5, 0.5)


def _poses(seed: int, hover: bool, model=None):
    sc = load_scenario("paper-harsh")
    if hover:
        sc = dataclasses.replace(sc, start=dataclasses.replace(sc.start, on_deck=False, position_ned_m=(0.0, 0.0, -5.0)))
    w = World(sc, seed=seed)
    src = PoseNoiseSource(model or model_for(w.scenario), seed)
    out = []
    for k in range(1, 41):
        t = round(k * 0.05, 6)
        w.step(t - w.t_s)
        out += [(t, p) for p in src(w, t)]
    return w, src, out


def test_source_stamps_at_capture_and_delivers_after_the_latency():
    w, src, out = _poses(1, hover=True)
    lat, fps = w.scenario.camera.latency_s, w.scenario.camera.fps
    assert src.frames == src.seen == 61                    # 0..2 s at 30 fps, the pad in view from 5 m
    assert len(out) == 59 and len(src.pending) == 2         # the captures at 1.967 s and 2.0 s are still in flight
    for t, p in out:
        assert p.t_s + lat <= t + 1e-9 < p.t_s + lat + 0.05 + 1e-9      # delivered at the first tick after
        assert round(p.t_s * fps) == pytest.approx(p.t_s * fps, abs=1e-9)
        d = w.deck.state(p.t_s)
        assert abs(p.roll_rad - d.roll_rad) < math.radians(2.0) and abs(p.pitch_rad - d.pitch_rad) < math.radians(2.0)
        assert p.position_ned_m == pytest.approx(tuple(d.centre_ned_m))
    errs = [p.roll_rad - w.deck.state(p.t_s).roll_rad for _, p in out]
    assert np.std(errs) > 0                                          # the errors are drawn
    _, _, again = _poses(1, hover=True)
    assert [(t, p.t_s, p.roll_rad, p.pitch_rad) for t, p in again] == [(t, p.t_s, p.roll_rad, p.pitch_rad) for t, p in out]


def test_no_pose_when_the_pad_is_out_of_view_or_undetected():
    _, src, out = _poses(1, hover=False)           # on the pad: the camera is too close to see a whole tag
    assert src.frames == 61 and out == []
    blind = dataclasses.replace(model_for(load_scenario("paper-harsh")), detection_rate_by_height=(((0.0, 99.0), 0.0),))
    _, src, out = _poses(1, hover=True, model=blind)
    assert src.frames == 61 and out == []


def test_a_pose_noise_landing_through_the_campaign_worker():
    """One lockstep landing with the pose-noise camera (seed 1, 45 s): the deck poses come only from the model."""
    from companion import campaign
    from companion.config import CompanionConfig

    model = model_for(load_scenario("paper-harsh"))
    spec = campaign.RunSpec("paper-harsh", 1, "mpc_ne", None, 45.0, "pose-noise", CompanionConfig(), model)
    row = campaign.run_one(spec)
    assert row["error"] is None, row["error"]
    assert row["landed"] and not row["failure"] and row["tilt_deg"] < 10.0 and row["attempts"] == 1


def test_in_view_test_matches_the_renderers_projection():
    """The vectorised in-view test gives the answer of projecting every tag with the renderer's own
    `project_tag_corners` (all four corners inside the image), over vehicle poses around and beside the pad."""
    from sitl.render import project_tag_corners

    world = World(load_scenario("paper-harsh"), seed=3)
    cam = world.camera()
    src = PoseNoiseSource(model_for(load_scenario("paper-harsh")), 3)
    rng = np.random.default_rng(7)
    deck = world.deck.state(0.0)
    w, h = cam.size
    answers = []
    for _ in range(300):
        veh = dataclasses.replace(world.vehicle_state,
                                  position_ned_m=tuple(np.asarray(deck.centre_ned_m) + rng.uniform([-6, -6, -12], [6, 6, -0.3])),
                                  yaw_rad=float(rng.uniform(-math.pi, math.pi)))
        R, t = cam.pad_in_camera(veh, deck)
        ref = any(np.all((c[:, 0] >= 0) & (c[:, 0] <= w - 1) & (c[:, 1] >= 0) & (c[:, 1] <= h - 1))
                  for c in project_tag_corners(cam.K, None, cam.tags, R, t).values())
        assert src._any_tag_in_view(cam, R, t) == ref
        answers.append(ref)
    assert 30 < sum(answers) < 270                      # both answers exercised
