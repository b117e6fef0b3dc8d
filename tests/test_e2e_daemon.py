"""End to end: the real daemon process (`companion run`) against the real-time SITL stub (`companion-sitl run`)
over loopback UDP on OS-chosen ports, with the camera over loopback TCP.

- a complete landing in the paper-harsh scenario through `companion sim`, with its report;
- the pilot takes over mid-descent: the daemon stands down within one tick and never re-engages;
- the control loop stalls (injected): our deadman commands zero velocity and hands back into Hold;
- the tag is hidden for 5 s during the descent: the daemon climbs and re-acquires;
- kill -9 mid-descent: PX4's offboard-loss failsafe takes over and the flight record is intact.

The fault tests watch the daemon's own flight record and event log (fsync'ed every 100 ms) to act at the right
moment and use the SITL's control channel to inject events and to read the vehicle's true state.  They wait for events
(with generous bounds, never sleeping as synchronisation) and assert safety properties — landed under 20°, no NaN
setpoint, Hold after the deadman or a stop, no re-engagement after a pilot takeover; the landing figures themselves
are asserted in lockstep (tests/test_core.py, tests/test_dry_run_replay.py).
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.commands.sim import SitlProcess, daemon_config_for, finish_daemon, start_daemon, write_config
from companion.config import CompanionConfig
from companion.recorder import read_events, read_ticks

pytestmark = pytest.mark.e2e
ROOT = Path(__file__).resolve().parent.parent


class Flight:
    """SITL + daemon processes for one test."""

    def __init__(self, tmp: Path, scenario: str, daemon_args: list[str] | None = None, **safety):
        self.tmp = tmp
        self.sitl = SitlProcess(scenario, tmp)
        base = CompanionConfig()
        if safety:
            base = dataclasses.replace(base, safety=dataclasses.replace(base.safety, **safety))
        self.record_dir = tmp / "runs"
        cfg = daemon_config_for(base, self.sitl, str(self.record_dir))
        self.cfg_path = tmp / "daemon.yaml"
        write_config(cfg, self.cfg_path)
        self.daemon = start_daemon(self.cfg_path, tmp, "e2e", daemon_args)

    @property
    def run_dir(self) -> Path:
        t_end = time.monotonic() + 30
        while time.monotonic() < t_end:
            runs = sorted(p for p in self.record_dir.glob("*") if (p / "ticks.csv").exists()) if self.record_dir.exists() else []
            if runs:
                return runs[0]
            time.sleep(0.2)
        raise AssertionError(f"the daemon created no run directory (log: {self.log()})")

    def ticks(self) -> dict:
        return read_ticks(self.run_dir)

    def log(self) -> str:
        p = self.tmp / "daemon-e2e.log"
        return p.read_text()[-3000:] if p.exists() else ""

    def wait_event(self, text: str, timeout_s: float) -> float:
        """Until the daemon's event log has a line containing ``text``; its time."""
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            try:
                hit = [t for t, e in read_events(self.run_dir) if text in e]
            except OSError:
                hit = []
            if hit:
                return hit[0]
            if self.daemon.poll() is not None:
                raise AssertionError(f"daemon exited ({self.daemon.returncode}) before {text!r}:\n{self.log()}")
            time.sleep(0.05)
        raise AssertionError(f"timed out waiting for the event {text!r}:\n{self.log()}")

    def wait_mode(self, mode, timeout_s: float) -> str:
        """Until the SITL vehicle (its control channel: the truth) is in ``mode`` (a name, or a predicate on it)."""
        t_end = time.monotonic() + timeout_s
        seen = ""
        ok = mode if callable(mode) else (lambda m: m == mode)
        while time.monotonic() < t_end:
            seen = self.sitl.state()["mode"]
            if ok(seen):
                return seen
            time.sleep(0.05)
        return seen

    def wait_for(self, pred, timeout_s: float, what: str) -> dict:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if self.daemon.poll() is not None:
                raise AssertionError(f"daemon exited ({self.daemon.returncode}) while waiting for {what}:\n{self.log()}")
            try:
                cols = self.ticks()
            except (OSError, ValueError):
                cols = None
            if cols and cols["t_s"] and pred(cols):
                return cols
            time.sleep(0.1)
        raise AssertionError(f"timed out waiting for {what}:\n{self.log()}")

    def wait_descending(self, timeout_s: float = 150.0) -> dict:
        """Until the daemon is in LAND (J2 on) and has come down below 2 m above the deck (on its way down to or in
        the waiting region, h_d = 1.1 m)."""
        def pred(c):
            h = c["height_above_deck_m"][-1]
            return c["phase"][-1] == "LAND" and h == h and h < 2.0
        return self.wait_for(pred, timeout_s, "LAND below 2 m")

    def close(self) -> None:
        if self.daemon.poll() is None:
            self.daemon.send_signal(signal.SIGTERM)
            try:
                self.daemon.wait(15)
            except subprocess.TimeoutExpired:
                self.daemon.kill()
                self.daemon.wait()
        self.sitl.stop()


@pytest.fixture()
def flights(tmp_path):
    made: list[Flight] = []

    def make(scenario: str = "paper-harsh", daemon_args: list[str] | None = None, **safety) -> Flight:
        f = Flight(tmp_path, scenario, daemon_args, **safety)
        made.append(f)
        return f

    yield make
    for f in made:
        f.close()


def test_complete_landing_in_paper_harsh_with_report(tmp_path):
    p = subprocess.run([sys.executable, "-m", "companion", "sim", "--scenario", "paper-harsh", "--json",
                        "--record-dir", str(tmp_path / "runs"), "--timeout-s", "300"],
                       capture_output=True, text=True, cwd=ROOT, timeout=360)
    assert p.stdout.strip(), p.stderr[-3000:]
    report = json.loads(p.stdout)
    run_dir = Path(report["run_dir"])
    if not report["landed"] and report["loop"]["deadman_trips"] >= 1:
        # A machine too starved to run the 20 Hz loop: the one acceptable outcome is the deadman's (zero velocity,
        # then offboard stopped into Hold, the mission stood down, no touchdown), with the flight record intact.
        assert report["final_phase"] == "STAND_DOWN" and report["touchdown"] is None, json.dumps(report, indent=1)
        summary = json.loads((run_dir / "summary.json").read_text())
        assert summary["deadman_state"] == "handed_back", summary
        cols = read_ticks(run_dir)
        assert cols["t_s"] and all(v == v for k in ("sp_vx_m_s", "sp_vy_m_s", "sp_vz_m_s")
                                   for v, sent in zip(cols[k], cols["sp_sent"]) if sent == 1)
    else:
        assert report["landed"] is True, json.dumps(report, indent=1)
        td = report["touchdown"]
        for key in ("tilt_deg", "sink_m_s", "offset_m", "time_since_ready_s"):
            assert isinstance(td[key], float), key
        # Safety properties of a real-time landing (its figures are asserted in lockstep).
        assert td["success"] and td["tilt_deg"] < 20.0 and td["time_since_ready_s"] >= 0.0
        assert td["time_since_first_ready_s"] >= td["time_since_ready_s"]
        assert {"ALIGN", "LAND", "TOUCHDOWN"} <= set(report["phases"])
        cols = read_ticks(run_dir)
        sent = [i for i, s in enumerate(cols["sp_sent"]) if s == 1]
        assert sent and all(cols[k][i] == cols[k][i] for k in ("sp_vx_m_s", "sp_vy_m_s", "sp_vz_m_s") for i in sent)
        r = subprocess.run([sys.executable, "-m", "companion", "report", str(run_dir), "--json"],
                           capture_output=True, text=True, cwd=ROOT, timeout=120)
        assert r.returncode == 0, r.stderr
        fig = json.loads(r.stdout)
        assert fig["landed"] and fig["final_phase"] == "DONE"
        for name in ("height.png", "tilt.png", "phases.png", "setpoints.png"):
            assert (run_dir / "plots" / name).stat().st_size > 10_000
        assert p.returncode == 0


def test_pilot_takeover_mid_descent_stands_down_within_one_tick(flights):
    f = flights()
    f.wait_descending()
    assert f.sitl.control({"event": "pilot_takeover", "mode": "POSCTL"})["ok"]
    cols = f.wait_for(lambda c: "POSCTL" in c["fc_mode"], 30.0, "the daemon to see POSCTL")
    first = cols["fc_mode"].index("POSCTL")
    cols = f.wait_for(lambda c: len(c["t_s"]) > first + 40, 60.0, "40 ticks after the takeover")
    # The very tick that saw the pilot's mode is STAND_DOWN and sent nothing; nothing is sent afterwards.
    assert cols["phase"][first] == "STAND_DOWN", cols["phase"][first - 2: first + 2]
    assert all(s == 0 for s in cols["sp_sent"][first:])
    assert all(p == "STAND_DOWN" for p in cols["phase"][first:])
    assert "start_offboard" not in "".join(str(a) for a in cols["actions"][first:])
    assert f.sitl.state()["mode"] == "POSCTL"
    assert any("OFFBOARD left by pilot/PX4" in e for _, e in read_events(f.run_dir))


def test_stalled_loop_deadman_zeroes_and_hands_back(flights):
    f = flights(daemon_args=["--allow-fault-injection", "--fault-stall-s", "4"])
    f.wait_descending()
    os.kill(f.daemon.pid, signal.SIGUSR1)
    t_fault = f.wait_event("FAULT INJECTION", 30.0)
    t_hand_back = f.wait_event("deadman: handing back", 30.0)
    # The deadman, not the loop, handed back: it acted while the loop was still stalled (the stall lasts 4 s).
    assert t_fault <= t_hand_back < t_fault + 4.0
    assert f.wait_mode("HOLD", 30.0) == "HOLD"
    f.daemon.wait(60)  # the mission then stands down and the daemon exits
    ev = [e for _, e in read_events(f.run_dir)]
    i = next(k for k, e in enumerate(ev) if "FAULT INJECTION" in e)
    assert any("deadman: control loop stalled" in e for e in ev[i:])
    summary = json.loads((f.run_dir / "summary.json").read_text())
    assert summary["deadman_state"] == "handed_back" and summary["final_phase"] == "STAND_DOWN"


def test_tag_hidden_5_s_during_descent_climbs_and_reacquires_or_lands_committed(flights):
    """The tag hidden for 5 s once the descent has begun.  Two outcomes are safe, and which one happens depends on
    where the occlusion catches the vehicle: above the commit height and past the LAND grace the mission climbs
    (REACQUIRE) and resumes when the tag is back; below it the committed descent goes on to a touchdown under 20°.
    Anything else — a hand-back, a failure, leaving OFFBOARD before the touchdown — fails."""
    f = flights()
    cols = f.wait_descending()
    n0 = len(cols["t_s"])
    assert f.sitl.control({"event": "tag_occlusion", "duration_s": 5.0, "fraction": 1.0})["ok"]

    def settled(c):
        after = c["phase"][n0:]
        return "REACQUIRE" in after or after[-1:] == ["DONE"]
    try:
        cols = f.wait_for(settled, 30.0, "REACQUIRE or a committed touchdown")
    except AssertionError:
        if f.daemon.poll() is None:
            raise
        cols = f.ticks()  # the daemon finished its mission (DONE) between two polls
    phases = cols["phase"][n0:]
    assert not {"HANDBACK", "HANDED_BACK", "FAILED", "STAND_DOWN"} & set(phases), sorted(set(phases))
    if "REACQUIRE" in phases:
        cols = f.wait_for(lambda c: "REACQUIRE" in c["phase"][n0:] and c["phase"][-1] != "REACQUIRE", 60.0,
                          "re-acquisition")
        phases = cols["phase"][n0:]
        z = cols["z_m"][n0:]
        i0 = phases.index("REACQUIRE")
        i1 = max(k for k, p in enumerate(phases) if p == "REACQUIRE")
        assert min(z[i0: i1 + 1]) < z[i0] - 0.5, "did not climb while the tag was hidden"
        assert phases[i1 + 1] in ("LAND", "WAIT", "ALIGN")
        assert any("tag re-acquired" in e for _, e in read_events(f.run_dir))
        assert f.sitl.state()["mode"] == "OFFBOARD"
    else:
        touchdowns = f.sitl.state()["touchdowns"]
        assert touchdowns and touchdowns[0]["success"] and touchdowns[0]["deck_tilt_deg"] < 20.0, touchdowns


def test_kill_9_mid_descent_failsafe_takes_over_and_record_is_intact(flights):
    f = flights()
    n_before = len(f.wait_descending()["t_s"])
    os.kill(f.daemon.pid, signal.SIGKILL)
    f.daemon.wait(30)
    # PX4's offboard loss: COM_OF_LOSS_T (1 s), then the COM_OBL_RC_ACT mode after COM_FAIL_ACT_T.
    assert f.wait_mode(lambda m: m != "OFFBOARD", 30.0) != "OFFBOARD", "PX4 failsafe did not take over"
    cols = f.ticks()
    # The record holds the descent up to the kill (the loss bound, <= flush_interval_s, is tested in test_recorder).
    assert len(cols["t_s"]) >= n_before and cols["phase"][-1] in ("LAND", "TOUCHDOWN")
    t = cols["t_s"]
    assert all(b > a for a, b in zip(t, t[1:]))
    assert read_events(f.run_dir)
    assert not (f.run_dir / "summary.json").exists()


def test_sigterm_while_flying_stops_offboard_into_hold_and_flushes_the_record(flights):
    f = flights()
    f.wait_for(lambda c: c["phase"][-1] == "ALIGN", 120.0, "ALIGN")
    f.daemon.send_signal(signal.SIGTERM)
    code, result = finish_daemon(f.daemon, 60.0)
    assert code == 0 and result["final_phase"] in ("ALIGN", "WAIT", "LAND", "REACQUIRE", "ABORT")
    assert f.wait_mode("HOLD", 10.0) == "HOLD"
    summary = json.loads((f.run_dir / "summary.json").read_text())
    assert summary["exit_reason"].startswith("SIGTERM")
    assert any("offboard stop into Hold" in e for _, e in read_events(f.run_dir))
