"""The core's side of the controller interface (companion.core.Controller): every MPC tick gets a typed
MpcReference, a DeckTilt (or None), the tick time and the state's measurement time; a new landing attempt
resets the controller."""

from __future__ import annotations

import numpy as np

from companion.pipeline.mpc import DeckTilt, MpcReference
from test_mission_harness import Harness, PController


class RecordingController(PController):
    def __init__(self):
        super().__init__()
        self.seen: list[tuple] = []
        self.resets = 0

    def reset(self) -> None:
        super().reset()
        self.resets += 1

    def solve(self, state, reference, deck, landing, t_s=None, state_t_s=None):
        self.seen.append((type(reference), None if deck is None else type(deck), t_s, state_t_s, landing))
        return super().solve(state, reference, deck, landing, t_s, state_t_s)


def test_core_passes_typed_inputs_and_times_and_resets_on_a_new_attempt():
    ctrl = RecordingController()
    h = Harness(controller=ctrl, ready_after_n=30)
    h.run(40.0, until_phase="LAND")
    assert ctrl.seen, "no MPC tick"
    assert all(r is MpcReference for r, _, _, _, _ in ctrl.seen)
    assert all(d in (None, DeckTilt) for _, d, _, _, _ in ctrl.seen)
    assert any(d is DeckTilt and landing for _, d, _, _, landing in ctrl.seen)
    assert all(t is not None and ts is not None and ts <= t + 1e-9 for _, _, t, ts, _ in ctrl.seen)
    assert ctrl.resets == 1  # the first attempt's first MPC tick
    times = np.array([t for _, _, t, _, _ in ctrl.seen])
    assert np.all(np.diff(times) > 0)
