"""`companion sim --external URL` without PX4: a second SITL stub in normal mode plays the autopilot (PX4's role), its
GCS link sending to the port the external follower listens on — as PX4 SITL sends its GCS stream to 14550 — and
its companion link serving the daemon.  The stub forwards other components' traffic between its links like PX4, so the
follower's own HEARTBEAT (system 1, component 196) reaches the daemon, which must ignore it and say so once.

A landed PX4 reports z ≈ 0, the autopilot stub −gear height (its deck is at 0): the external scenario's deck is moved
up by a gear height so that both stubs' decks are the same plane."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from companion.recorder import read_events
from udp_ports import free_udp_port

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(420)]
ROOT = Path(__file__).resolve().parent.parent



def scenario_file(tmp: Path, name: str, deck_z_m: float) -> Path:
    """The calm scenario without heave (the two stubs' seas run on clocks started seconds apart: without heave their
    decks stay at the same height), the pad centre at ``deck_z_m``."""
    calm = yaml.safe_load((ROOT / "sitl" / "scenarios" / "calm.yaml").read_text())
    calm["name"] = name
    calm["sea"] = {**calm["sea"], "heave_scale": 0.0}
    calm["deck"] = {**calm.get("deck", {}), "position_ned_m": [0.0, 0.0, deck_z_m]}
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(calm))
    return path


def test_sim_external_lands_against_a_stub_playing_the_autopilot(tmp_path):
    follower_port = free_udp_port()
    autopilot = subprocess.Popen(
        [sys.executable, "-m", "sitl.cli", "run", "--scenario", str(scenario_file(tmp_path, "autopilot", 0.0)),
         "--mavlink", "udpin://127.0.0.1:0",
         "--gcs", f"udpout://127.0.0.1:{follower_port}", "--no-camera"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        line = autopilot.stdout.readline()
        assert line.startswith("companion-sitl ready "), line
        ap_port = json.loads(line.split(" ", 2)[2])["mavlink_local_ports"][0]
        # The external stub puts its deck one gear height below the deck position (a landed PX4 reports z ≈ 0); the
        # autopilot stub's body origin rests one gear height above its deck at 0: the same plane.
        scen = scenario_file(tmp_path, "calm-external", -0.15)
        p = subprocess.run([sys.executable, "-m", "companion", "sim", "--external", f"udpin://127.0.0.1:{follower_port}",
                            "--daemon-url", f"udpout://127.0.0.1:{ap_port}", "--scenario", str(scen), "--json",
                            "--no-plots", "--record-dir", str(tmp_path / "runs"), "--timeout-s", "300"],
                           capture_output=True, text=True, cwd=ROOT, timeout=400)
    finally:
        autopilot.terminate()
        ap_out, _ = autopilot.communicate(timeout=20)
    assert p.stdout.strip(), p.stderr[-3000:]
    report = json.loads(p.stdout)
    assert report["mode"] == "external" and report["landed"] is True, json.dumps(report, indent=1)
    td = report["touchdown"]
    assert td["success"] and td["offset_m"] < 0.6 and td["tilt_deg"] < 20.0
    assert td["sink_m_s"] > 0.05                                   # the approach, not the already stopped vehicle
    assert {"ALIGN", "LAND", "TOUCHDOWN"} <= set(report["phases"])
    assert p.returncode == 0
    events = [e for _, e in read_events(Path(report["run_dir"]))]
    assert sum("ignoring component 196 of system 1" in e for e in events) == 1, events
    assert not any("STAND_DOWN" in e for e in events)
    assert not any("not accepted" in e for e in events)            # no SET_MESSAGE_INTERVAL HEARTBEAT noise
    # The autopilot stub itself saw one landing on its own deck, where the external stub scored it; its done line came
    # on SIGTERM.
    done = [ln for ln in ap_out.splitlines() if ln.startswith("companion-sitl done ")]
    assert len(done) == 1, ap_out
    ap_done = json.loads(done[0].split(" ", 2)[2])
    assert len(ap_done["touchdowns"]) == 1 and not ap_done["crashed"], ap_done
    assert abs(ap_done["touchdowns"][0]["offset_m"] - td["offset_m"]) < 0.1, (ap_done, td)
