"""The asyncio daemon against the fake autopilot in real time: a landing, graceful stop, the deadman on a stalled
loop, absolute-deadline ticks, and the record it leaves.

Real time on a shared machine: the tests wait for events (the daemon's phase, its event log) with generous bounds and
assert safety properties and structure (every deadline either ticked or counted as an overrun), never speed."""

from __future__ import annotations

import asyncio
import dataclasses
import threading
import time

import numpy as np

from companion.adapters.autopilot import FakeAutopilot
from companion.config import CompanionConfig
from companion.core import Core
from companion.messages import deck_tilt_rad
from companion.mission import ENGAGED, Phase
from companion.orchestrator import Daemon
from companion.recorder import Recorder, read_events, read_ticks
from test_mission_harness import OracleForecaster, PController
from sitl.sea import paper_harsh


def _cfg():
    c = CompanionConfig()
    return dataclasses.replace(
        c, mission=dataclasses.replace(c.mission, search_height_m=2.0, align_height_m=2.0, abort_height_m=3.0,
                                       align_settle_s=0.5),
        autopilot=dataclasses.replace(c.autopilot, rate_measure_s=0.1))


class SyntheticDeck:
    """A 30 Hz worker thread producing perfect deck poses of the harsh sea (pad at (1, 0, 0))."""

    def __init__(self, sea, clock=time.monotonic):
        self.sea, self.clock = sea, clock
        self._stop = threading.Event()
        self.hidden = False

    def start(self, sink):
        from companion.messages import DeckPose

        def run():
            while not self._stop.wait(1 / 30):
                if self.hidden:
                    continue
                t = self.clock()
                m = self.sea.sample(np.array([t]))
                r, p = float(m.roll_rad[0]), float(m.pitch_rad[0])
                sink(DeckPose(t, (1.0, 0.0, 0.0), r, p, 0.0, deck_tilt_rad(r, p)))
        self._t = threading.Thread(target=run, daemon=True)
        self._t.start()

    def stop(self):
        self._stop.set()
        self._t.join(1.0)


def _daemon(tmp_path, notifier=None, **kw):
    cfg = _cfg()
    sea = paper_harsh(1)
    fc = FakeAutopilot()
    core = Core(cfg, OracleForecaster(sea, ready_after_n=30), PController(window_rad=0.2), autostart=True)
    rec = Recorder(tmp_path, "orch")
    d = Daemon(cfg, fc, SyntheticDeck(sea), rec, notifier=notifier, core=core, linger_s=0.3, log=lambda m: None, **kw)
    return d, fc, rec


class NotifyListener:
    """An sd_notify socket that timestamps every datagram (a thread)."""

    def __init__(self, path):
        import socket

        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.2)
        self.got: list[tuple[float, bytes]] = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self):
        while not self._stop.is_set():
            try:
                self.got.append((time.monotonic(), self.sock.recv(4096)))
            except OSError:
                continue

    def close(self):
        self._stop.set()
        self._t.join(1.0)
        self.sock.close()


async def _with_vehicle(d, fc, until=None, timeout_s=40.0):
    sim = asyncio.ensure_future(fc.run_realtime())
    task = asyncio.ensure_future(d.run())
    t_end = time.monotonic() + timeout_s
    while not task.done() and time.monotonic() < t_end:
        await asyncio.sleep(0.02)
        if until is not None and until(d):
            break
    return task, sim


def test_daemon_lands_on_the_fake_vehicle_and_records_the_run(tmp_path):
    d, fc, rec = _daemon(tmp_path)

    async def main():
        task, sim = await _with_vehicle(d, fc)
        code = await asyncio.wait_for(task, 5.0)
        sim.cancel()
        return code

    code = asyncio.run(main())
    assert code == 0 and d.core.phase.value == "DONE", d.summary()
    assert not fc.armed
    cols = read_ticks(rec.dir)
    t = np.array(cols["t_s"])
    # Absolute deadlines t_k = t_0 + k/rate: every deadline between the first and the last tick either ticked or was
    # counted as an overrun (skipped), whatever the load; each tick is less than a period late.
    skipped = cols["tick_overruns"][-1] - cols["tick_overruns"][0]
    assert abs((t[-1] - t[0]) / 0.05 - ((len(t) - 1) + skipped)) < 1.0
    assert max(cols["tick_late_ms"]) <= 50.001
    assert all(np.isfinite(v) for k in ("sp_vx_m_s", "sp_vy_m_s", "sp_vz_m_s") for v, s in zip(cols[k], cols["sp_sent"])
               if s == 1)
    assert {"PRESTREAM", "ENGAGING", "ALIGN", "LAND", "TOUCHDOWN", "DONE"} <= set(cols["phase"])
    summary = (rec.dir / "summary.json").read_text()
    assert '"final_phase": "DONE"' in summary
    assert any("touchdown" in e for _, e in read_events(rec.dir))


def test_sigterm_style_stop_while_flying_goes_to_hold(tmp_path):
    d, fc, rec = _daemon(tmp_path)

    async def main():
        task, sim = await _with_vehicle(d, fc, until=lambda d: d.core.phase in ENGAGED - {Phase.TOUCHDOWN},
                                        timeout_s=40)
        assert d.core.phase in ENGAGED - {Phase.TOUCHDOWN}
        d.request_stop("SIGTERM: stopping")
        code = await asyncio.wait_for(task, 5.0)
        sim.cancel()
        return code

    assert asyncio.run(main()) == 0
    assert fc.mode == "HOLD"
    assert fc.sent[-1].velocity_ned_m_s == (0.0, 0.0, 0.0)
    assert any("offboard stop into Hold" in e for _, e in read_events(rec.dir))


def test_stalled_loop_trips_the_deadman_which_zeroes_and_hands_back(tmp_path):
    from companion.adapters.systemd_notify import Notifier

    listener = NotifyListener(tmp_path / "notify.sock")
    d, fc, rec = _daemon(tmp_path, notifier=Notifier({"NOTIFY_SOCKET": str(tmp_path / "notify.sock")}),
                         allow_fault_injection=True, fault_stall_s=2.0)
    stall = {}

    async def main():
        task, sim = await _with_vehicle(d, fc, until=lambda d: d.core.phase in ENGAGED - {Phase.TOUCHDOWN},
                                        timeout_s=40)
        stall["t0"] = time.monotonic()
        d._stall_pending = True
        code = await asyncio.wait_for(task, 15.0)
        sim.cancel()
        return code

    asyncio.run(main())
    listener.close()
    # READY once; WATCHDOG from the healthy loop before the stall, none while stalled or after the deadman acted.
    msgs = [(t, m) for t, m in listener.got]
    assert sum(m.startswith(b"READY=1") for _, m in msgs) == 1
    pets = [t for t, m in msgs if m == b"WATCHDOG=1"]
    t_fault = next(t for t, e in read_events(rec.dir) if "FAULT INJECTION" in e)
    assert pets and min(pets) < stall["t0"]
    assert not [t for t in pets if t > t_fault], "watchdog petted by an unhealthy loop"
    assert d.deadman.state == "handed_back" and d.core.phase.value == "STAND_DOWN"
    assert fc.mode == "HOLD"
    ev = [e for _, e in read_events(rec.dir)]
    i_stall = next(i for i, e in enumerate(ev) if "FAULT INJECTION" in e)
    assert any("deadman: control loop stalled" in e for e in ev[i_stall:])
    # Zero velocity was commanded by the deadman while the loop was stalled.
    assert fc.sent[-1].velocity_ned_m_s == (0.0, 0.0, 0.0)
    assert d.summary()["overruns"] >= 1


def test_refused_audit_never_touches_the_vehicle(tmp_path):
    d, fc, rec = _daemon(tmp_path)
    fc.params.COM_OBL_RC_ACT = 3.0

    async def main():
        return await asyncio.wait_for(d.run(), 10.0)

    assert asyncio.run(main()) == 3
    assert fc.commands == [] and fc.sent == []
    assert any("Return" in e and "REFUSE" in e for _, e in read_events(rec.dir))


def test_run_with_a_bad_config_exits_2_before_touching_the_vehicle(tmp_path):
    import subprocess
    import sys

    bad = tmp_path / "bad.yaml"
    bad.write_text("version: 1\nsafety:\n  deadman_s: -1\nmission:\n  unknown_key: 3\n")
    p = subprocess.run([sys.executable, "-m", "companion", "run", "--config", str(bad), "--record-dir", str(tmp_path / "r")],
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert "safety.deadman_s" in p.stderr and "mission.unknown_key" in p.stderr and ":3:" in p.stderr
    assert not (tmp_path / "r").exists(), "a run directory was created for a bad config"


def test_sigterm_while_connecting_to_a_missing_autopilot_exits_cleanly(tmp_path):
    """No vehicle on the port: `companion run` waits for it; SIGTERM ends it at once, exit 0, nothing commanded."""
    import signal
    import socket
    import subprocess
    import sys

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    cfg = tmp_path / "c.yaml"
    cfg.write_text(f"version: 1\nautopilot:\n  connection_url: udpin://127.0.0.1:{port}\n  connect_timeout_s: 60.0\n"
                   f"recorder:\n  directory: {tmp_path / 'runs'}\n")
    p = subprocess.Popen([sys.executable, "-m", "companion", "run", "--config", str(cfg)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    # Wait for the daemon's own event "connecting" (its signal handlers are installed by then).
    t_end = time.monotonic() + 60
    connecting = False
    while time.monotonic() < t_end and not connecting and p.poll() is None:
        runs = list((tmp_path / "runs").glob("*/events.log")) if (tmp_path / "runs").exists() else []
        connecting = bool(runs) and any("connecting to the autopilot" in e for _, e in read_events(runs[0].parent))
        time.sleep(0.05)
    assert connecting, "the daemon never reported connecting"
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=20)
    assert p.returncode == 0, err[-2000:]  # although connect_timeout_s is 60: SIGTERM ended the wait
    run = next((tmp_path / "runs").iterdir())
    assert any("SIGTERM" in e for _, e in read_events(run))
