"""`companion sim` (real time) ends when the daemon reports a final mission phase: a stand-down (after a link loss
or a pilot takeover nobody restarts the mission in a simulation) stops the daemon gracefully instead of waiting
out the timeout.  The daemon is a stand-in process that reports its phase the way the real one does (sd_notify
STATUS datagrams through companion.adapters.systemd_notify.Notifier) and answers SIGTERM with a result line."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from companion.commands.sim import PhaseWatch, finish_daemon

REPO = Path(__file__).resolve().parents[1]

FAKE_DAEMON = r'''
import json, signal, sys, threading
from companion.adapters.systemd_notify import Notifier
stop = threading.Event()
signal.signal(signal.SIGTERM, lambda *_: stop.set())
n = Notifier()
n.ready("landing daemon running")
for phase in sys.argv[1:]:
    n.status(f"phase {phase}")
stop.wait(120.0)
print("companion run: " + json.dumps({"exit_code": 0, "run_dir": "rd", "stopped_by": "SIGTERM" if stop.is_set() else "timeout"}), flush=True)
'''


def _fake(tmp_path: Path, watch: PhaseWatch, phases: list[str]) -> subprocess.Popen:
    env = watch.env()
    env["PYTHONPATH"] = str(REPO)
    p = subprocess.Popen([sys.executable, "-c", FAKE_DAEMON, *phases], stdout=subprocess.PIPE, text=True, env=env,
                         cwd=str(REPO))
    p._companion_log = open(tmp_path / "daemon.log", "w")
    return p


@pytest.mark.parametrize("phases", [["ALIGN", "WAIT", "STAND_DOWN"], ["LAND", "HANDED_BACK"]])
def test_final_phase_stops_the_daemon_before_the_timeout(tmp_path, capsys, phases):
    watch = PhaseWatch()
    try:
        p = _fake(tmp_path, watch, phases)
        code, result = finish_daemon(p, timeout_s=100.0, watch=watch, final_grace_s=0.2)
    finally:
        watch.close()
    assert watch.phase == phases[-1]
    assert f"mission ended in {phases[-1]}" in capsys.readouterr().err
    assert code == 0 and result["stopped_by"] == "SIGTERM"


def test_a_phase_that_is_not_final_waits_for_the_timeout(tmp_path, capsys):
    watch = PhaseWatch()
    try:
        p = _fake(tmp_path, watch, ["ALIGN", "WAIT"])
        code, result = finish_daemon(p, timeout_s=2.0, watch=watch, final_grace_s=0.2)
    finally:
        watch.close()
    assert watch.phase == "WAIT" and watch.final_for() == 0.0
    assert "stopping the daemon (timeout)" in capsys.readouterr().err
    assert result["stopped_by"] == "SIGTERM"
