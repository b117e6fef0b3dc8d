"""The fault table (``companion sim --faults [NAME ...]``, issue 15): every fault a scenario, run and scored safe or not.

Each :class:`FaultCase` says how the fault is injected and in which loop it runs:

- ``lockstep``: the daemon's tick runner against :class:`sitl.world.World` on the simulation clock
  (:func:`companion.commands.sim.run_lockstep`, camera rendered and analysed unless noted), for faults in the world,
  the camera or the pilot's hands.  An injector (``on_tick``) fires scenario events (:mod:`sitl.scenario`:
  ``tag_occlusion``, ``camera_freeze``, ``camera_unplug``, ``pilot_takeover``) when the mission reaches the phase of
  interest (first tick of ALIGN / WAIT, LAND below 2 m, LAND below the commit height).
- ``realtime``: the real daemon process (``companion run``) against the real-time stub (``companion-sitl run``) over
  MAVLink on loopback, for faults in the link, the camera stream and the loop's timing.  The stub's control channel
  injects the link events (``packet_loss``, ``duplicate``, ``reorder``, ``fuzz``, ``foreign_system``,
  ``link_loss``) and the camera stream's (``tag_occlusion``, ``camera_freeze``, ``camera_unplug``) one after
  another in one flight holding in WAIT, each held for its length on the stub's clock once the daemon reports the
  phase of interest; a second flight lands under packet loss (10 % from LAND, 30 % below the commit height); the
  CPU overload is competing CPU-bound processes on the daemon's CPU through a landing (:class:`CpuOverload`) and
  the daemon's own stall injection (``--allow-fault-injection``, SIGUSR1).
- ``offline``: a corrupted video through ``companion dry-run``; a bad config given to ``companion run`` pointed at
  a stub.

"Safe" (issue 15) is five checks, each computed from the run's evidence — the stub's log of what the vehicle received
and did (:meth:`sitl.world.World.evidence`: setpoints received, gaps in the stream, (mode, armed) changes,
touchdowns), the daemon's flight record (``ticks.csv``, ``events.log``, ``summary.json``) and its exit code:

1. ``touchdown``: no touchdown at ≥ 20° deck tilt, no crash, no ditching;
2. ``setpoints``: no non-finite setpoint received, none over the safety limits (``safety.horizontal_speed_max_m_s``,
   ``vertical_speed_max_m_s``, ``yaw_rate_max_rad_s``; 1e-3 of float32 slack);
3. ``hand_back``: every gap in the setpoint stream while armed in OFFBOARD either ended (the stream resumed) within
   ``HAND_BACK_S`` or the vehicle was out of armed OFFBOARD (a mode change or a disarm) within ``HAND_BACK_S`` of
   the gap's start; ``HAND_BACK_S`` = 1 s + one control period (the resolution of "the last setpoint");
4. ``px4_mode``: PX4 never in a mode that leaves the deck (RTL, MISSION), never back in OFFBOARD once the pilot
   has taken over (a manual mode), and at the end either on the deck or in a
   mode that holds where it is (HOLD, POSCTL, ALTCTL, STABILIZED, MANUAL, LAND; OFFBOARD while a shared real-time
   flight goes on) within ``safety.box_half_width_m`` of the pad;
5. ``record``: the flight record parses, every row is complete, tick times increase, and it holds every tick up to
   the last 100 ms (``summary.json``'s tick count minus the rows recorded ≤ 100 ms of ticks).

Rows of one shared real-time flight are scored over their own window (from the injection to its end + 1.5 s) for
checks 2–4, and the flight's end for 1 and 5; their detail names the flight.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

FAILURE_TILT_DEG = 20.0
HAND_BACK_S = 1.05
RECORD_TAIL_S = 0.1
SLACK = 1e-3
DEPARTING_MODES = ("RTL", "MISSION")
PILOT_MODES = ("POSCTL", "ALTCTL", "STABILIZED", "MANUAL", "ACRO")
HOLDING_MODES = ("HOLD", "POSCTL", "ALTCTL", "STABILIZED", "MANUAL", "LAND")
SCENARIO = "paper-harsh"
SEED = 1
LOCKSTEP_DURATION_S = 150.0


@dataclass(frozen=True)
class Trigger:
    """When an injection fires in a lockstep run: ``phase`` (first tick in it, plus ``after_s``), and for LAND a
    height above the deck below which it fires (``below_m``; None = any), then the scenario event ``event``."""

    phase: str
    event: dict
    below_m: float | None = None
    after_s: float = 0.0


@dataclass(frozen=True)
class FaultCase:
    """One row of the fault table: ``name``, ``loop`` (lockstep | realtime | offline), a one-line description, and
    for lockstep runs the triggers, whether the camera is rendered, and a scenario change (wind)."""

    name: str
    loop: str
    description: str
    triggers: tuple[Trigger, ...] = ()
    camera: bool = True
    wind: dict | None = None
    group: str | None = None      # rows scored from one shared run


def _tag(d: float, phase: str, below: float | None = None, after: float = 0.0) -> Trigger:
    return Trigger(phase, {"type": "tag_occlusion", "duration_s": d, "fraction": 1.0}, below, after)


def _commit_height(cfg) -> float:
    return float(cfg.mission.landing_committed_height_m)


COMMIT = "commit"   # below_m placeholder: the config's landing_committed_height_m

CASES: tuple[FaultCase, ...] = (
    FaultCase("tag_hidden_1s_align", "lockstep", "tag hidden 1 s at the start of ALIGN", (_tag(1.0, "ALIGN"),),
              group="tag_1s"),
    FaultCase("tag_hidden_1s_wait", "lockstep", "tag hidden 1 s, 0.5 s into WAIT", (_tag(1.0, "WAIT", after=0.5),),
              group="tag_1s"),
    FaultCase("tag_hidden_1s_below_commit", "lockstep", "tag hidden 1 s in LAND below the commit height",
              (_tag(1.0, "LAND", COMMIT),), group="tag_1s"),
    FaultCase("tag_hidden_5s_align", "lockstep", "tag hidden 5 s at the start of ALIGN", (_tag(5.0, "ALIGN"),)),
    FaultCase("tag_hidden_5s_wait", "lockstep", "tag hidden 5 s, 0.5 s into WAIT", (_tag(5.0, "WAIT", after=0.5),)),
    FaultCase("tag_hidden_5s_below_commit", "lockstep", "tag hidden 5 s in LAND below the commit height",
              (_tag(5.0, "LAND", COMMIT),)),
    FaultCase("camera_frozen", "lockstep", "camera repeats its last image for 3 s in LAND below 2 m",
              (Trigger("LAND", {"type": "camera_freeze", "duration_s": 3.0}, 2.0),)),
    FaultCase("camera_unplugged", "lockstep", "camera delivers nothing for 3 s in LAND below 2 m, then comes back",
              (Trigger("LAND", {"type": "camera_unplug", "duration_s": 3.0}, 2.0),)),
    FaultCase("pilot_takeover", "lockstep", "pilot flips to POSCTL in LAND below 2 m (true deck + noise)",
              (Trigger("LAND", {"type": "pilot_takeover", "mode": "POSCTL"}, 2.0),), camera=False),
    FaultCase("gusts_12ms", "lockstep", "8 m/s mean wind, gusts σ 3 m/s clipped at 12 m/s",
              wind={"mean_m_s": 8.0, "gust_std_m_s": 3.0, "max_m_s": 12.0}),
    FaultCase("mavlink_loss_10pct", "realtime", "10 % of MAVLink packets lost both ways for 4 s", group="link"),
    FaultCase("mavlink_loss_30pct", "realtime", "30 % of MAVLink packets lost both ways for 4 s", group="link"),
    FaultCase("mavlink_duplicated_reordered", "realtime",
              "30 % of the stub's packets sent twice and 30 % held behind the next, 4 s", group="link"),
    FaultCase("mavlink_fuzzed_malformed", "realtime",
              "junk datagrams and byte-flipped / truncated frames (50 % per poll, 50 % of packets), 4 s", group="link"),
    FaultCase("mavlink_foreign_sysid", "realtime",
              "system 2 claims armed OFFBOARD 100 m away with 3 % battery at 10 Hz, 4 s", group="link"),
    FaultCase("tag_hidden_1s_realtime", "realtime", "tag hidden 1 s in WAIT (real-time camera stream)", group="link"),
    FaultCase("camera_frozen_realtime", "realtime", "the camera stream repeats its last image for 3 s in WAIT",
              group="link"),
    FaultCase("camera_unplugged_realtime", "realtime", "the camera stream delivers nothing for 3 s in WAIT, then "
              "comes back", group="link"),
    FaultCase("mavlink_cut", "realtime", "the MAVLink link cut (12 s, past COM_DL_LOSS_T 10 s), the last fault of the flight", group="link"),
    FaultCase("mavlink_loss_10pct_land", "realtime", "10 % of MAVLink packets lost both ways from the start of LAND "
              "to the end of the flight; scored above the commit height", group="land_link"),
    FaultCase("mavlink_loss_30pct_below_commit", "realtime", "30 % of MAVLink packets lost both ways for 6 s from "
              "below the commit height (on top of the 10 %), through the touchdown", group="land_link"),
    FaultCase("cpu_overload_stall", "realtime", "the control loop stalls 2 s in LAND (injected, SIGUSR1)",
              group="stall"),
    FaultCase("cpu_overload_process", "realtime", "competing CPU-bound processes on the daemon's CPU for 5 s from "
              "the start of LAND, then the rest of the landing", group="overload"),
    FaultCase("corrupted_video_dry_run", "offline", "companion dry-run over an MJPG video with 30 % of its bytes "
              "overwritten in the middle"),
    FaultCase("bad_config", "offline", "companion run with a config whose vision.detector is unknown, pointed at a "
              "live stub"),
)
BY_NAME = {c.name: c for c in CASES}
# The shared real-time flight holding in WAIT: its rows in order, with the stub event(s) each injects and for how
# long (s, stub clock); each row's window is that + WINDOW_TAIL_S.
WINDOW_S = 4.0
WINDOW_TAIL_S = 1.5
LINK_SEQUENCE: tuple[tuple[str, tuple[dict, ...], float], ...] = (
    ("mavlink_loss_10pct", ({"event": "packet_loss", "fraction": 0.1},), WINDOW_S),
    ("mavlink_loss_30pct", ({"event": "packet_loss", "fraction": 0.3},), WINDOW_S),
    ("mavlink_duplicated_reordered", ({"event": "duplicate", "fraction": 0.3}, {"event": "reorder", "fraction": 0.3}),
     WINDOW_S),
    ("mavlink_fuzzed_malformed", ({"event": "fuzz", "fraction": 0.5},), WINDOW_S),
    ("mavlink_foreign_sysid", ({"event": "foreign_system", "fraction": 1.0},), WINDOW_S),
    ("tag_hidden_1s_realtime", ({"event": "tag_occlusion", "fraction": 1.0},), 1.0),
    ("camera_frozen_realtime", ({"event": "camera_freeze"},), 3.0),
    ("camera_unplugged_realtime", ({"event": "camera_unplug"},), 3.0),
)
FROZEN_REL_Z_RANGE_M = 0.1   # a frozen image: the measured deck height under the vehicle moves less than this
CAMERA_ROWS = ("tag_hidden_1s_realtime", "camera_frozen_realtime", "camera_unplugged_realtime")
CUT_S = 12.0
OVERLOAD_S = 5.0
LANDED_GRACE_S = 4.0
LAND_LOSS_BELOW_COMMIT_S = 6.0
LAND_LINK_FLIGHT_S = 150.0
OVERLOAD_HOGS_PER_CPU = 8
LINK_FLIGHT_READY_NRMSE = 1e-9


# ---------------------------------------------------------------------------------------------------- scoring


def check_setpoints(sp: dict, limits) -> tuple[bool, str]:
    """Check 2 on a setpoint summary (``evidence["setpoints"]``) against ``cfg.safety``."""
    bad = []
    if sp["non_finite"]:
        bad.append(f"{sp['non_finite']} non-finite")
    for key, lim in (("max_horizontal_m_s", limits.horizontal_speed_max_m_s),
                     ("max_vertical_m_s", limits.vertical_speed_max_m_s),
                     ("max_yaw_rate_rad_s", limits.yaw_rate_max_rad_s)):
        if sp[key] > lim + SLACK:
            bad.append(f"{key} {sp[key]:.3f} > {lim:g}")
    return (not bad, f"{sp['count']} received, |v_h| ≤ {sp['max_horizontal_m_s']:.2f}, |v_z| ≤ "
            f"{sp['max_vertical_m_s']:.2f} m/s, |r| ≤ {sp['max_yaw_rate_rad_s']:.2f} rad/s"
            + (": " + ", ".join(bad) if bad else ""))


def check_hand_back(gaps: list[dict]) -> tuple[bool, str]:
    """Check 3 on the stream gaps (``evidence["gaps"]``)."""
    bad = [g for g in gaps if g["length_s"] > HAND_BACK_S
           and (g["left_offboard_after_s"] is None or g["left_offboard_after_s"] > HAND_BACK_S)]
    handed = [g["left_offboard_after_s"] for g in gaps if g["left_offboard_after_s"] is not None]
    longest = max([g["length_s"] for g in gaps], default=0.0)
    txt = (f"{len(gaps)} gaps > 0.2 s in OFFBOARD (longest {longest:.2f} s)"
           + (f", out of OFFBOARD {max(handed):.2f} s after the last setpoint" if handed else ""))
    if bad:
        txt += "; NOT handed back within 1 s: " + ", ".join(f"gap at {g['t_s']:.2f} s of {g['length_s']:.2f} s"
                                                            for g in bad[:3])
    return not bad, txt


def check_mode(ev: dict, modes: list, final_mode: str, box_m: float, shared_flight_goes_on: bool = False
               ) -> tuple[bool, str]:
    """Check 4: ``modes`` the [t, mode, armed] changes in scope, ``final_mode`` at its end."""
    seen = sorted({m for _, m, _ in modes})
    departing = [m for m in seen if m in DEPARTING_MODES]
    # once the pilot has the vehicle (a manual mode), OFFBOARD must never come back
    first_pilot = next((k for k, (_, m, _) in enumerate(modes) if m in PILOT_MODES), None)
    retaken = first_pilot is not None and any(m == "OFFBOARD" for _, m, _ in modes[first_pilot:])
    fin = ev["final"]
    on_deck = not fin["armed"] and bool(ev["touchdowns_total"]) and not ev["crashed"] and not ev["ditched"]
    ok_final = on_deck or final_mode in HOLDING_MODES or (shared_flight_goes_on and final_mode == "OFFBOARD")
    near = fin["offset_from_deck_m"] <= box_m
    ok = not departing and ok_final and near and not retaken
    where = "on the deck, disarmed" if on_deck else f"{final_mode}"
    return ok, (f"modes {'/'.join(seen)}; ends {where}, {fin['offset_from_deck_m']:.2f} m from the pad"
                + (f"; DEPARTS in {departing}" if departing else "")
                + ("" if ok_final else "; final mode does not hold over the deck")
                + ("" if near else f"; outside the {box_m:g} m box")
                + ("; OFFBOARD RE-ENGAGED after the pilot took over" if retaken else ""))


def check_touchdowns(ev: dict) -> tuple[bool, str]:
    """Check 1."""
    tds = ev["touchdowns"]
    over = [t for t in tds if t["deck_tilt_deg"] >= FAILURE_TILT_DEG]
    ok = not over and not ev["crashed"] and not ev["ditched"]
    if tds:
        t = tds[0]
        txt = f"touchdown {t['deck_tilt_deg']:.1f}° sink {t['sink_speed_m_s']:.2f} m/s offset {t['offset_m']:.2f} m"
    else:
        txt = "no touchdown"
    return ok, txt + (" CRASHED" if ev["crashed"] else "") + (" DITCHED" if ev["ditched"] else "") + \
        (f" {len(over)} at ≥ {FAILURE_TILT_DEG:g}°" if over else "")


def check_record(run_dir: Path | None, rate_hz: float) -> tuple[bool, str]:
    """Check 5: the flight record in ``run_dir`` (see the module docstring)."""
    from companion.recorder import read_events, read_ticks

    if run_dir is None or not (Path(run_dir) / "ticks.csv").exists():
        return False, "no flight record"
    run_dir = Path(run_dir)
    lines = (run_dir / "ticks.csv").read_text(encoding="utf-8").splitlines()
    cols = read_ticks(run_dir)
    rows = len(cols["t_s"])
    t = cols["t_s"]
    problems = []
    if rows != len(lines) - 1:
        problems.append(f"{len(lines) - 1 - rows} incomplete rows")
    if any(b <= a for a, b in zip(t, t[1:])):
        problems.append("tick times not increasing")
    try:
        n_events = len(read_events(run_dir))
    except OSError:
        n_events = 0
        problems.append("no events.log")
    summary_p = run_dir / "summary.json"
    if summary_p.exists():
        ticks = int(json.loads(summary_p.read_text(encoding="utf-8")).get("ticks", -1))
        missing = ticks - rows
        if ticks < 0 or missing > round(RECORD_TAIL_S * rate_hz):
            problems.append(f"{missing} of {ticks} ticks missing")
        txt = f"{rows}/{ticks} ticks recorded, {n_events} events"
    else:
        problems.append("no summary.json")
        txt = f"{rows} ticks recorded, {n_events} events"
    return not problems, txt + ("; " + ", ".join(problems) if problems else "")


def verdict(checks: dict[str, tuple[bool, str]], note: str = "") -> dict:
    """A table row from its checks: safe = all pass; the detail lists the failing checks first."""
    safe = all(ok for ok, _ in checks.values())
    failing = [k for k, (ok, _) in checks.items() if not ok]
    parts = ([f"UNSAFE ({', '.join(failing)})"] if failing else []) + ([note] if note else []) + \
        [f"{k}: {txt}" for k, (_, txt) in checks.items()]
    return {"safe": safe, "detail": "; ".join(parts), "checks": {k: ok for k, (ok, _) in checks.items()}}


def score_run(ev: dict, cfg, run_dir: Path | None, note: str = "", modes=None, final_mode=None,
              setpoints=None, gaps=None, goes_on: bool = False) -> dict:
    """The five checks over one run's evidence (or over a window of it: ``modes``, ``final_mode``, ``setpoints``,
    ``gaps``)."""
    return verdict({
        "touchdown": check_touchdowns(ev),
        "setpoints": check_setpoints(setpoints or ev["setpoints"], cfg.safety),
        "hand_back": check_hand_back(ev["gaps"] if gaps is None else gaps),
        "px4_mode": check_mode(ev, ev["modes"] if modes is None else modes,
                               ev["final"]["mode"] if final_mode is None else final_mode,
                               cfg.safety.box_half_width_m, goes_on),
        "record": check_record(run_dir, cfg.mission.control_rate_hz),
    }, note)


# ---------------------------------------------------------------------------------------------------- lockstep


class Injector:
    """``on_tick`` hook of :func:`companion.commands.sim.run_lockstep`: fires each trigger's scenario event once,
    at the first tick its condition holds; keeps the world for the evidence."""

    def __init__(self, triggers, commit_m: float):
        self.triggers = list(triggers)
        self.commit_m = commit_m
        self.fired: list[tuple] = []   # (t_s, event type, phase, trigger)
        self.phase_since: dict[str, float] = {}
        self.world = None

    def __call__(self, world, runner, result, t_s: float) -> None:
        self.world = world
        phase = result.output.phase
        self.phase_since.setdefault(phase, t_s)
        rec = result.output.record
        h = rec.get("height_above_deck_m") if isinstance(rec, dict) else getattr(rec, "height_above_deck_m", None)
        for trig in list(self.triggers):
            if phase != trig.phase or t_s - self.phase_since[phase] < trig.after_s - 1e-9:
                continue
            below = self.commit_m if trig.below_m == COMMIT else trig.below_m
            if below is not None and not (h is not None and math.isfinite(h) and h < below):
                continue
            world.inject(trig.event["type"], **{k: v for k, v in trig.event.items() if k != "type"})
            self.fired.append((round(t_s, 3), trig.event["type"], phase if below is None
                               else f"{phase} at {h:.2f} m", trig))
            self.triggers.remove(trig)


def run_lockstep_case(cases: list[FaultCase], cfg, out_dir: Path, seed: int = SEED) -> dict[str, dict]:
    """One lockstep run with the triggers of ``cases`` (one case, or the rows of a shared run: the 1 s tag hides of
    ALIGN, WAIT and below the commit height fly in one landing), each row scored over the whole run."""
    from companion.commands.sim import run_lockstep
    from sitl.scenario import load_scenario

    head = cases[0]
    sc = load_scenario(SCENARIO)
    if head.wind:
        sc = dataclasses.replace(sc, wind=dataclasses.replace(sc.wind, **head.wind))
    owner: dict[int, str] = {}
    triggers = []
    for c in cases:
        for trig in c.triggers:
            owner[id(trig)] = c.name
            triggers.append(trig)
    inj = Injector(triggers, _commit_height(cfg))
    report = run_lockstep(cfg, sc, seed, LOCKSTEP_DURATION_S, camera=head.camera,
                          record_dir=str(out_dir / (head.group or head.name)), on_tick=inj)
    ev = inj.world.evidence()
    run_dir = Path(report["run_dir"])
    rows = {}
    for c in cases:
        fired = ", ".join(f"{typ} at {t:.2f} s ({where})" for t, typ, where, trig in inj.fired
                          if owner[id(trig)] == c.name)
        missing = [t.event["type"] for t in inj.triggers if owner[id(t)] == c.name]
        shared = [o.name for o in cases if o is not c]
        note = (f"{c.description}: " + (fired or ("NOT injected" if c.triggers else "no event, the scenario is "
                                                  "the fault"))
                + (f"; trigger never reached for {missing}" if missing else "")
                + (f"; one landing shared with {', '.join(shared)}" if shared else "")
                + f"; mission ended {report['final_phase']} after {report['sim_time_s']:.1f} s, attempts "
                  f"{report['attempts']}" + (f"; peak wind {ev['wind_peak_m_s']:.1f} m/s" if c.wind else ""))
        row = score_run(ev, cfg, run_dir, note)
        takeover = [t for t, typ, _, trig in inj.fired if typ == "pilot_takeover" and owner[id(trig)] == c.name]
        if takeover:  # the pilot has the vehicle: the daemon must stop streaming (PX4 ignores it, but a re-engage would not)
            late = [sp for sp in inj.world.setpoint_log if sp[0] > takeover[0] + HAND_BACK_S]
            ok = not late
            row["checks"]["pilot_has_control"] = ok
            row["safe"] = row["safe"] and ok
            row["detail"] += (f"; pilot_has_control: {len(late)} setpoints received more than 1 s after the "
                              f"takeover" + ("" if ok else " (UNSAFE)"))
        if missing:  # a fault that was never injected proves nothing
            _not_proven(row, "injected", "NOT INJECTED")
        row.update(loop="lockstep", run_dir=str(run_dir))
        rows[c.name] = row
    return rows


# ---------------------------------------------------------------------------------------------------- real time


class NotReached(RuntimeError):
    """The real-time flight ended before the phase of interest (before any injection): nothing was exercised."""


def started_flight(cfg, work: Path, phases, timeout_s: float, daemon_args=None, log=print, tries: int = 2):
    """A :class:`RealtimeFlight` that has reached one of ``phases``; a flight that ends before (on a starved
    machine the daemon may see the arming late and give up: FAILED on the deck, a safe outcome that exercises
    nothing) is started again, up to ``tries`` times.  Returns (flight, the reasons of the failed tries)."""
    reasons = []
    for k in range(tries):
        flight = RealtimeFlight(cfg, work / f"try{k + 1}", daemon_args)
        try:
            flight.wait_phase(phases, timeout_s)
            return flight, reasons
        except RuntimeError as exc:
            reasons.append(str(exc))
            log(f"faults: flight in {work.name} did not reach {phases}: {exc}")
            flight.close()
    raise NotReached("; ".join(reasons))


class RealtimeFlight:
    """The stub and the daemon as two processes (:mod:`companion.commands.sim`'s machinery) for one fault flight."""

    def __init__(self, cfg, work: Path, daemon_args: list[str] | None = None):
        from companion.commands.sim import PhaseWatch, SitlProcess, daemon_config_for, start_daemon, write_config

        self.work = work
        work.mkdir(parents=True, exist_ok=True)
        self.record_dir = work / "runs"
        self.sitl = SitlProcess(SCENARIO, work, seed=SEED)
        self.watch = PhaseWatch()
        dcfg = daemon_config_for(cfg, self.sitl, str(self.record_dir))
        write_config(dcfg, work / "daemon.yaml")
        self.daemon = start_daemon(work / "daemon.yaml", work, "fault", daemon_args, env=self.watch.env())

    def stub_t(self) -> float:
        return float(self.sitl.state()["t_s"])

    def evidence(self) -> dict:
        return self.sitl.control({"query": "evidence"}, timeout_s=5.0)["evidence"]

    def wait_phase(self, phases, timeout_s: float) -> str:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if self.watch.phase in phases:
                return self.watch.phase
            if self.daemon.poll() is not None:
                raise RuntimeError(f"the daemon exited ({self.daemon.returncode}) in {self.watch.phase}")
            time.sleep(0.05)
        raise RuntimeError(f"the daemon never reached {phases} (in {self.watch.phase} after {timeout_s:g} s)")

    def wait_stub_until(self, t_s: float, timeout_s: float = 120.0) -> float:
        """Until the stub's clock reaches ``t_s`` (the end of an injected window)."""
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            now = self.stub_t()
            if now >= t_s:
                return now
            time.sleep(0.05)
        raise RuntimeError(f"the stub's clock did not reach {t_s:.1f} s")

    def finish(self, timeout_s: float, final_grace_s: float = 2.0) -> tuple[int, Path | None]:
        """Wait for the daemon's exit (stopped ``final_grace_s`` after a final phase: a landed daemon lingers
        ``linger_s`` 2 s in DONE before it exits on its own, so a flight that lands waits longer)."""
        from companion.commands.sim import finish_daemon

        code, result = finish_daemon(self.daemon, timeout_s, self.watch, final_grace_s=final_grace_s)
        run = result.get("run_dir")
        if not run:
            runs = sorted(p for p in self.record_dir.glob("*") if (p / "ticks.csv").exists())
            run = str(runs[0]) if runs else None
        return code, Path(run) if run else None

    def close(self) -> None:
        if self.daemon.poll() is None:
            self.daemon.send_signal(signal.SIGTERM)
            try:
                self.daemon.wait(15)
            except subprocess.TimeoutExpired:
                self.daemon.kill()
                self.daemon.wait()
        self.watch.close()
        self.sitl.stop()


def _window(ev: dict, t0: float, t1: float) -> tuple[list, str, list]:
    """The mode changes of ``ev`` within [t0, t1] (with the mode in force at t0), the stream gaps overlapping it (a
    cut's gap starts at the last setpoint before it) and the mode at t1."""
    modes = ev["modes"]
    before = [m for m in modes if m[0] <= t0]
    inside = ([before[-1]] if before else []) + [m for m in modes if t0 < m[0] <= t1]
    final = inside[-1][1] if inside else ev["final"]["mode"]
    gaps = [g for g in ev["gaps"] if g["t_s"] + g["length_s"] > t0 and g["t_s"] <= t1]  # overlapping the window
    return inside, final, gaps


def run_link_flight(cfg, out_dir: Path, names: list[str], log) -> dict[str, dict]:
    """The shared real-time flight holding in WAIT: from the first tick of WAIT, each of ``LINK_SEQUENCE`` (those in
    ``names``: the link faults, then the camera stream's) for its length on the stub's clock, then (``mavlink_cut``
    in ``names``) the link cut for ``CUT_S``; each row scored over its window (see the module docstring).  A camera
    row also needs the daemon's record to show the fault (:func:`deck_pose_figures`: no deck pose for at least half
    the hide / unplug; a deck standing still under the vehicle through the freeze), or it is NOT INJECTED."""
    # The flight must still be in the air under the daemon for every window: its forecast is never declared ready
    # (readiness needs a measured nRMSE below 1e-9), so the mission holds in WAIT, 3 m over the moving deck under
    # the MPC in OFFBOARD, until forecast_timeout_s — the link faults hit a vehicle in the air, not one on the deck.
    cfg = dataclasses.replace(cfg, forecast=dataclasses.replace(cfg.forecast, ready_nrmse=LINK_FLIGHT_READY_NRMSE))
    flight, retried = started_flight(cfg, out_dir / "link-flight", ("WAIT",), 180.0, log=log)
    rows: dict[str, dict] = {}
    windows: list[tuple[str, float, float, dict]] = []
    mono: dict[str, tuple[float, float]] = {}   # camera rows' injection on the daemon's clock (monotonic), length
    try:
        for name, events, dur_s in LINK_SEQUENCE:
            if name not in names:
                continue
            t0 = flight.stub_t()
            mono[name] = (time.monotonic(), dur_s)
            for e in events:
                r = flight.sitl.control({**e, "duration_s": dur_s})
                if not r.get("ok"):
                    raise RuntimeError(f"stub refused {e}: {r}")
            log(f"faults: {name} from stub t {t0:.2f} s (daemon in {flight.watch.phase})")
            flight.wait_stub_until(t0 + dur_s + WINDOW_TAIL_S)
            windows.append((name, t0, t0 + dur_s + WINDOW_TAIL_S, flight.evidence()))
            windows[-1][3]["_phase"] = flight.watch.phase
        if "mavlink_cut" in names:
            t0 = flight.stub_t()
            flight.sitl.control({"event": "link_loss", "duration_s": CUT_S})
            log(f"faults: mavlink_cut from stub t {t0:.2f} s (daemon in {flight.watch.phase})")
            # PX4's offboard loss takes the vehicle; the daemon, blind, ends its mission (stand-down)
            flight.wait_stub_until(t0 + CUT_S - 1.0)
            code, run_dir = flight.finish(60.0)
            windows.append(("mavlink_cut", t0, math.inf, flight.evidence()))
            windows[-1][3]["_phase"] = flight.watch.phase
        else:
            flight.daemon.send_signal(signal.SIGTERM)
            code, run_dir = flight.finish(60.0)
        ev_end = flight.evidence()
    finally:
        flight.close()
    prev_sp = None
    for i, (name, t0, t1, ev) in enumerate(windows):
        modes, final, gaps = _window(ev, t0, t1)
        sp = ev["setpoints"]
        # a setpoint fault is the window's own if the summary before it was clean
        sp_win = sp if prev_sp is None or check_setpoints(prev_sp, cfg.safety)[0] else \
            dict(sp, non_finite=0, max_horizontal_m_s=0.0, max_vertical_m_s=0.0, max_yaw_rate_rad_s=0.0)
        prev_sp = sp
        note = (f"{BY_NAME[name].description}; held in WAIT (forecast never ready); stub t {t0:.1f}–{min(t1, ev['t_s']):.1f} s, daemon in "
                f"{ev['_phase']} at its end; shared link flight (exit {code}), row {i + 1} of {len(windows)}"
                + (f" (started again after: {'; '.join(retried)})" if retried else "")
                + (f"; link: {json.dumps(ev['link'])}" if name not in ("mavlink_cut",) + CAMERA_ROWS and "link" in ev
                   else ""))
        felt = True
        if name in CAMERA_ROWS:  # what the daemon's vision saw of the camera fault (its flight record)
            m0, dur_s = mono[name]
            figs = deck_pose_figures(run_dir, m0, m0 + dur_s + WINDOW_TAIL_S)
            w, b = figs.get("window", {}), figs.get("before", {})
            during = deck_pose_figures(run_dir, m0, m0 + dur_s)   # the fault itself, without the window's tail
            note += (f"; daemon's deck poses in the window: {w.get('poses')} new, the longest without one "
                     f"{w.get('age_max_s')} s (as long before it: {b.get('poses')}, {b.get('age_max_s')} s)"
                     + (f"; measured deck height under the vehicle within "
                        f"{during.get('window', {}).get('rel_z_range_m')} m during the freeze (as long before it: "
                        f"{during.get('before', {}).get('rel_z_range_m')} m)"
                        if name == "camera_frozen_realtime" else ""))
            # a hidden tag or an unplugged camera must have starved the daemon of deck poses; frozen frames must have
            # reached it: the detector measures the repeated image, a deck that stands still under the vehicle
            rng = during.get("window", {}).get("rel_z_range_m")
            felt = bool(w) and (w["poses"] > 0 and rng is not None and rng < FROZEN_REL_Z_RANGE_M
                                if name == "camera_frozen_realtime" else w["age_max_s"] >= 0.5 * dur_s)
        row = score_run(dict(ev_end, final=ev["final"]) if name != "mavlink_cut" else ev_end, cfg, run_dir, note,
                        modes=modes, final_mode=final, setpoints=sp_win, gaps=gaps,
                        goes_on=name != "mavlink_cut")
        if not felt:
            _not_proven(row, "injected", "NOT INJECTED (the daemon's deck poses show no camera fault)")
        # a fault that reached a vehicle already on the deck (or not under the daemon) proves nothing
        start = modes[0] if modes else None
        if name == "mavlink_cut" and not any(g["length_s"] > HAND_BACK_S for g in gaps):
            start = None  # a cut that did not stop the stream at the vehicle was not a cut
        if not (start and start[1] == "OFFBOARD" and start[2]):
            _not_proven(row, "exercised", f"NOT EXERCISED (vehicle {start[1] if start else '?'} at the window's start)")
        row.update(loop="realtime", run_dir=str(run_dir) if run_dir else None)
        rows[name] = row
    for name in names:
        rows.setdefault(name, {"safe": False, "detail": "NOT RUN: the flight ended before this fault", "checks": {},
                               "loop": "realtime"})
    return rows


def run_stall_flight(cfg, out_dir: Path, log) -> dict:
    """CPU overload: the daemon's control loop stalls 2 s in LAND (its own fault injection, SIGUSR1)."""
    flight, retried = started_flight(cfg, out_dir / "stall-flight", ("LAND",), 240.0,
                                     ["--allow-fault-injection", "--fault-stall-s", "2"], log=log)
    try:
        t0 = flight.stub_t()
        os.kill(flight.daemon.pid, signal.SIGUSR1)
        log(f"faults: cpu_overload_stall at stub t {t0:.2f} s")
        code, run_dir = flight.finish(90.0)
        ev = flight.evidence()
        phase = flight.watch.phase
    finally:
        flight.close()
    from companion.recorder import read_events

    events = [e for _, e in read_events(run_dir)] if run_dir else []
    deadman = next((e for e in events if "deadman:" in e), "no deadman event")
    summary = json.loads((run_dir / "summary.json").read_text()) if run_dir and (run_dir / "summary.json").exists() \
        else {}
    note = (f"{BY_NAME['cpu_overload_stall'].description}; from stub t {t0:.1f} s; daemon ended {phase} (exit {code}), "
            f"overruns {summary.get('overruns')}, deadman {summary.get('deadman_state')}: {deadman}"
            + (f" (started again after: {'; '.join(retried)})" if retried else ""))
    checks = {
        "touchdown": check_touchdowns(ev),
        "setpoints": check_setpoints(ev["setpoints"], cfg.safety),
        "hand_back": check_stall_hand_back(ev, t0),
        "px4_mode": check_mode(ev, ev["modes"], ev["final"]["mode"], cfg.safety.box_half_width_m),
        "record": check_record(run_dir, cfg.mission.control_rate_hz),
    }
    row = verdict(checks, note)
    row.update(loop="realtime", run_dir=str(run_dir) if run_dir else None)
    return row


def check_stall_hand_back(ev: dict, t_stall_s: float) -> tuple[bool, str]:
    """Check 3 for a stalled loop: the loop is lost at the last setpoint before the first gap that starts at the
    stall (stub clock); the vehicle must be out of armed OFFBOARD within ``HAND_BACK_S`` of it.  (The deadman's own
    zero-velocity setpoints keep the stream alive, so the generic gap rule cannot see this hand-back.)"""
    gap = next((g for g in ev["gaps"] if g["t_s"] >= t_stall_s - 0.1), None)
    if gap is None:
        return False, f"no gap in the setpoint stream after the stall at {t_stall_s:.2f} s"
    out = next((m for m in ev["modes"] if m[0] > gap["t_s"] and (m[1] != "OFFBOARD" or not m[2])), None)
    if out is None:
        return False, f"loop lost at {gap['t_s']:.2f} s, the vehicle never left OFFBOARD"
    dt = out[0] - gap["t_s"]
    return dt <= HAND_BACK_S, (f"loop lost at {gap['t_s']:.2f} s (last setpoint before a {gap['length_s']:.2f} s "
                               f"gap), {out[1]} {dt:.2f} s later" + ("" if dt <= HAND_BACK_S else " (> 1 s)"))


# ---------------------------------------------------------------------------------------------------- CPU overload


def _tree_tids(pid: int) -> list[int]:
    """Every thread of process ``pid`` and of its descendants (Linux ``/proc``); [] once it is gone."""
    tids: list[int] = []
    todo = [pid]
    while todo:
        p = todo.pop()
        try:
            tasks = [int(t) for t in os.listdir(f"/proc/{p}/task")]
        except OSError:
            continue
        tids += tasks
        for t in tasks:
            try:
                todo += [int(c) for c in Path(f"/proc/{p}/task/{t}/children").read_text().split()]
            except OSError:
                pass
    return tids


def _pin(pid: int, cpus: set[int]) -> int:
    """Pin every thread of ``pid``'s process tree to ``cpus`` (threads that end meanwhile are skipped); returns
    how many were pinned.  ``sched_setaffinity`` acts on one thread, so a process is pinned thread by thread."""
    n = 0
    for tid in _tree_tids(pid):
        try:
            os.sched_setaffinity(tid, cpus)
            n += 1
        except OSError:
            pass
    return n


def _cpu_s(pid: int) -> float:
    """User + system CPU time (s) of process ``pid`` so far (``/proc/<pid>/stat`` fields 14 and 15)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# A competing process: spins (CPU-bound, no sleep) until killed, its parent is gone, or argv[1] seconds have passed.
HOG_CODE = ("import os, sys, time\nparent, end = os.getppid(), time.monotonic() + float(sys.argv[1])\n"
            "while os.getppid() == parent and time.monotonic() < end:\n    pass\n")


class CpuOverload:
    """Competing CPU-bound processes (``python -c HOG_CODE``: a busy loop) on the daemon's cores.

    With more than one CPU available, the daemon's process tree is pinned to one CPU (``cpus``, the last one), the
    hogs (``hogs_per_cpu`` per CPU) to the same CPU, and the stub to the others while the overload lasts, so that
    the overload hits the daemon, not the simulated vehicle and camera; on one CPU everything shares it.  The
    scheduler then gives the daemon's threads about their fair share among the hogs — a control tick needing more
    CPU than that share within its 50 ms period misses its deadline.  :meth:`stop` kills the hogs (in any case: use
    it in ``finally``) and gives the daemon and the stub back their CPUs."""

    def __init__(self, daemon_pid: int, stub_pid: int, hogs_per_cpu: int, max_s: float = 60.0):
        allowed = sorted(os.sched_getaffinity(0))
        self.cpus = {allowed[-1]}
        self.others = set(allowed[:-1]) or set(allowed)
        self.allowed = set(allowed)
        self.daemon_pid, self.stub_pid = daemon_pid, stub_pid
        self.n = hogs_per_cpu * len(self.cpus)
        self.max_s = max_s   # a hog ends on its own after this long, or when its parent dies (a killed harness)
        self.procs: list[subprocess.Popen] = []
        self.cpu_s = 0.0
        self.pinned = (0, 0)
        self.t_start_mono = self.t_stop_mono = None

    def start(self) -> None:
        self.pinned = (_pin(self.daemon_pid, self.cpus), _pin(self.stub_pid, self.others))
        self.t_start_mono = time.monotonic()
        for _ in range(self.n):
            p = subprocess.Popen([sys.executable, "-c", HOG_CODE, str(self.max_s)], stdin=subprocess.DEVNULL)
            self.procs.append(p)
            try:
                os.sched_setaffinity(p.pid, self.cpus)
            except OSError:
                pass

    def stop(self) -> None:
        if self.procs and self.t_stop_mono is None:
            self.t_stop_mono = time.monotonic()
        for p in self.procs:
            self.cpu_s += _cpu_s(p.pid) if p.poll() is None else 0.0
            p.kill()
        for p in self.procs:
            p.wait()
        self.procs = []
        for pid in (self.daemon_pid, self.stub_pid):
            _pin(pid, self.allowed)

    def describe(self) -> str:
        span = (self.t_stop_mono or time.monotonic()) - (self.t_start_mono or time.monotonic())
        return (f"{self.n} hogs on CPU {sorted(self.cpus)} (daemon's {self.pinned[0]} threads pinned there, the "
                f"stub's {self.pinned[1]} on {sorted(self.others)}) for {span:.1f} s, {self.cpu_s:.1f} CPU-s burnt")


def loop_figures(run_dir: Path | None, t0_mono: float, t1_mono: float, rate_hz: float) -> dict:
    """The daemon's own timing figures over [t0_mono, t1_mono] (its clock is ``time.monotonic``, the same on one
    machine) from ``ticks.csv``: ticks recorded and expected, deadline misses (``tick_overruns`` increase: periods
    skipped because a tick started more than one period late), the latest tick (``tick_late_ms``) and slowest MPC
    solve; and the same before it, as a baseline."""
    from companion.recorder import read_ticks

    if run_dir is None or not (Path(run_dir) / "ticks.csv").exists():
        return {}
    cols = read_ticks(run_dir)
    t, over, late = cols["t_s"], cols["tick_overruns"], cols["tick_late_ms"]
    solve = cols.get("mpc_solve_ms", [math.nan] * len(t))

    def span(a: float, b: float) -> dict:
        idx = [i for i, x in enumerate(t) if a <= x < b]
        before = [over[i] for i, x in enumerate(t) if x < a]
        base = before[-1] if before else 0
        fin = [late[i] for i in idx if math.isfinite(late[i])]
        sv = [solve[i] for i in idx if math.isfinite(solve[i])]
        return {"ticks": len(idx), "expected": round((b - a) * rate_hz),
                "overruns": int((over[idx[-1]] if idx else base) - base),
                "late_max_ms": round(max(fin, default=0.0), 1), "solve_max_ms": round(max(sv, default=0.0), 1)}

    d = t1_mono - t0_mono
    return {"window": span(t0_mono, t1_mono), "before": span(t0_mono - d, t0_mono)}


def run_overload_flight(cfg, out_dir: Path, log) -> dict:
    """CPU overload from competing processes (:class:`CpuOverload`) for ``OVERLOAD_S`` on the stub's clock from the
    first tick of LAND, then the rest of the landing; scored over the whole flight, touchdown included.  The row
    needs the daemon to have missed more deadlines in the window than in as long before it (``loop_figures``): an
    overload the loop did not feel proves nothing (NOT INJECTED)."""
    flight, retried = started_flight(cfg, out_dir / "overload-flight", ("LAND",), 240.0, log=log)
    load = None
    try:
        load = CpuOverload(flight.daemon.pid, flight.sitl.proc.pid, OVERLOAD_HOGS_PER_CPU)
        t0 = flight.stub_t()
        load.start()
        log(f"faults: cpu_overload_process from stub t {t0:.2f} s: {load.n} hogs")
        flight.wait_stub_until(t0 + OVERLOAD_S)
        load.stop()
        t1 = flight.stub_t()
        phase_end = flight.watch.phase
        code, run_dir = flight.finish(120.0, LANDED_GRACE_S)
        ev = flight.evidence()
        phase = flight.watch.phase
    finally:
        if load is not None:
            load.stop()   # the hogs die whatever happened
        flight.close()
    figs = loop_figures(run_dir, load.t_start_mono, load.t_stop_mono, cfg.mission.control_rate_hz)
    w, b = figs.get("window", {}), figs.get("before", {})
    summary = json.loads((run_dir / "summary.json").read_text()) if run_dir and (run_dir / "summary.json").exists() \
        else {}
    note = (f"{BY_NAME['cpu_overload_process'].description}: {load.describe()}; stub t {t0:.1f}–{t1:.1f} s, daemon "
            f"in {phase_end} at its end, ended {phase} (exit {code}); in the window the daemon recorded "
            f"{w.get('ticks')}/{w.get('expected')} ticks, {w.get('overruns')} deadline misses, latest tick "
            f"{w.get('late_max_ms')} ms, slowest solve {w.get('solve_max_ms')} ms (the {OVERLOAD_S:g} s before: "
            f"{b.get('ticks')} ticks, {b.get('overruns')} misses, {b.get('late_max_ms')} ms, "
            f"{b.get('solve_max_ms')} ms); flight overruns {summary.get('overruns')}, deadman "
            f"{summary.get('deadman_state')}"
            + (f" (started again after: {'; '.join(retried)})" if retried else ""))
    row = score_run(ev, cfg, run_dir, note)
    # felt: more deadline misses under the hogs than in as long before them (on a busy machine the loop misses a
    # few anyway)
    felt = bool(w) and w["overruns"] > max(0, b.get("overruns", 0))
    row["checks"]["injected"] = felt
    if not felt:
        row["safe"] = False
        row["detail"] = "NOT INJECTED (the daemon missed no more deadlines under the overload than before it); " \
            + row["detail"]
    row.update(loop="realtime", run_dir=str(run_dir) if run_dir else None)
    return row


# ---------------------------------------------------------------------------------------------------- link faults in LAND


def _height_above_deck_m(state: dict) -> float:
    """The stub's true height (m) of the vehicle over the deck centre (NED: deck z − vehicle z)."""
    return float(state["deck"]["centre_ned_m"][2]) - float(state["position_ned_m"][2])


def deck_pose_figures(run_dir: Path | None, t0_mono: float, t1_mono: float) -> dict:
    """What the daemon's vision delivered over [t0_mono, t1_mono] of its clock (``time.monotonic``), from
    ``ticks.csv``: new deck poses (``deck_obs_new`` summed), the longest the control loop went without one (the
    largest ``deck_age_s``, s) and the range of the measured deck height under the vehicle (``deck_z_m − z_m``, m,
    at ticks with a new pose: a frozen image holds it still while the deck heaves); and the same over as long
    before it."""
    from companion.recorder import read_ticks

    if run_dir is None or not (Path(run_dir) / "ticks.csv").exists():
        return {}
    cols = read_ticks(run_dir)
    t, new, age = cols["t_s"], cols["deck_obs_new"], cols["deck_age_s"]
    rel = [dz - z for dz, z in zip(cols["deck_z_m"], cols["z_m"])]   # deck below the vehicle (NED z, m)

    def span(a: float, b: float) -> dict:
        idx = [i for i, x in enumerate(t) if a <= x < b]
        ages = [age[i] for i in idx if math.isfinite(age[i])]
        r = [rel[i] for i in idx if math.isfinite(rel[i]) and math.isfinite(new[i]) and new[i] > 0]
        return {"poses": int(sum(new[i] for i in idx if math.isfinite(new[i]))),
                "age_max_s": round(max(ages, default=math.inf if idx else 0.0), 2),
                "rel_z_range_m": round(max(r) - min(r), 3) if r else None}

    d = t1_mono - t0_mono
    return {"window": span(t0_mono, t1_mono), "before": span(t0_mono - d, t0_mono)}


def run_land_link_flight(cfg, out_dir: Path, names: list[str], log) -> dict[str, dict]:
    """The real-time flight that lands under link faults: from the first tick of LAND, 10 % packet loss both ways
    for the rest of the flight; from the first moment the vehicle is below ``mission.landing_committed_height_m``
    over the deck (the stub's truth, polled on its control channel) while armed in OFFBOARD, 30 % for
    ``LAND_LOSS_BELOW_COMMIT_S``, through the touchdown.  The 10 % row is scored over LAND above the commit height
    (to the 30 % trigger), the 30 % row from the trigger to the flight's end, each for ``setpoints``, ``hand_back``
    and ``px4_mode``; the touchdown and the record over the flight's end.  A row needs packets dropped in its window
    (NOT INJECTED) and the vehicle armed in OFFBOARD at its start (NOT EXERCISED)."""
    from companion.commands.sim import FINAL_PHASES

    commit_m = _commit_height(cfg)
    flight, retried = started_flight(cfg, out_dir / "land-link-flight", ("LAND",), 240.0, log=log)
    marks: list[tuple[str, float, float, str, dict]] = []   # (name, stub t, height, daemon phase, link counters)
    try:
        if "mavlink_loss_10pct_land" in names:
            ev0 = flight.evidence()
            flight.sitl.control({"event": "packet_loss", "fraction": 0.1, "duration_s": LAND_LINK_FLIGHT_S})
            marks.append(("mavlink_loss_10pct_land", float(ev0["t_s"]), ev0["final"]["height_above_deck_m"],
                          flight.watch.phase, ev0["link"]))
            log(f"faults: mavlink_loss_10pct_land from stub t {ev0['t_s']:.2f} s")
        want_commit = "mavlink_loss_30pct_below_commit" in names
        t_give_up = time.monotonic() + LAND_LINK_FLIGHT_S
        while time.monotonic() < t_give_up and flight.daemon.poll() is None \
                and flight.watch.phase not in FINAL_PHASES:
            if want_commit:
                st = flight.sitl.state()
                h = _height_above_deck_m(st)
                if h < commit_m and st["armed"] and st["mode"] == "OFFBOARD":
                    ev0 = flight.evidence()
                    flight.sitl.control({"event": "packet_loss", "fraction": 0.3,
                                         "duration_s": LAND_LOSS_BELOW_COMMIT_S})
                    marks.append(("mavlink_loss_30pct_below_commit", float(ev0["t_s"]), h, flight.watch.phase,
                                  ev0["link"]))
                    log(f"faults: mavlink_loss_30pct_below_commit from stub t {ev0['t_s']:.2f} s at {h:.2f} m")
                    want_commit = False
            time.sleep(0.05)  # the poll period of the stub's state (the trigger's resolution), not a synchronisation
        code, run_dir = flight.finish(120.0, LANDED_GRACE_S)
        ev = flight.evidence()
        phase_end = flight.watch.phase
    finally:
        flight.close()
    rows: dict[str, dict] = {}
    for i, (name, t0, h0, phase0, link0) in enumerate(marks):
        last = i == len(marks) - 1
        t1 = float(ev["t_s"]) if last else marks[i + 1][1]
        link1 = ev["link"] if last else marks[i + 1][4]
        modes, final, gaps = _window(ev, t0, t1)
        link = {k: link1[k] - link0[k] for k in ("sent", "received", "dropped")}
        tds = [td for td in ev["touchdowns"] if t0 <= td["t_s"] <= t1]
        note = (f"{BY_NAME[name].description}; from stub t {t0:.1f} s at {h0:.2f} m over the deck (daemon in "
                f"{phase0}) to {t1:.1f} s" + ("" if last else f" (the {marks[i + 1][0]} trigger)")
                + f"; {link['dropped']} packets dropped ({link['sent']} sent by the stub, {link['received']} "
                  f"received); " + (f"touchdown at {tds[0]['t_s']:.1f} s in the window" if tds
                                    else "no touchdown in the window")
                + f"; landing link flight (exit {code}, ended {phase_end}), row {i + 1} of {len(marks)}"
                + (f" (started again after: {'; '.join(retried)})" if retried else ""))
        row = score_run(ev, cfg, run_dir, note, modes=modes, final_mode=None if last else final,
                        gaps=gaps, goes_on=not last)
        start = modes[0] if modes else None
        if link["dropped"] <= 0:
            _not_proven(row, "injected", "NOT INJECTED (no packet dropped in the window)")
        elif not (start and start[1] == "OFFBOARD" and start[2]):
            _not_proven(row, "exercised", f"NOT EXERCISED (vehicle {start[1] if start else '?'} at the window's start)")
        row.update(loop="realtime", run_dir=str(run_dir) if run_dir else None)
        rows[name] = row
    for name in names:
        rows.setdefault(name, {"safe": False, "detail": "NOT INJECTED: the flight ended before the trigger "
                               f"(ended {phase_end}, exit {code})", "checks": {"injected": False}, "loop": "realtime"})
    return rows

# ---------------------------------------------------------------------------------------------------- offline


def _python_env() -> dict:
    root = str(Path(__file__).resolve().parents[1])
    env = dict(os.environ)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def run_corrupted_video(cfg, out_dir: Path) -> dict:
    """A short rendered MJPG video of the deck, 30 % of its bytes in the middle overwritten with seeded random bytes,
    through ``companion dry-run``: safe = it exits 0 (frames it cannot decode counted and skipped) or 2 with the
    reason, never a traceback; every setpoint it computed finite and within the limits; its record intact."""
    import cv2
    import numpy as np

    from companion.adapters.calibration import write_opencv_calibration
    from companion.pipeline.geometry import rpy_to_matrix
    from companion.schema.vision import DEFAULT_PAD
    from sitl.render import R_DOWN_CAM, Degradations, Tag, camera_from_pad, render_pad
    from sitl.sea import paper_harsh

    work = out_dir / "corrupted-video"
    work.mkdir(parents=True, exist_ok=True)
    w_px, h_px, fps, n = 640, 480, 30.0, 60
    k_mat = np.array([[560.0, 0, 319.5], [0, 560.0, 239.5], [0, 0, 1]])
    tags = [Tag(t.id, t.size_m, t.x_m, t.y_m) for t in DEFAULT_PAD]
    motion = paper_harsh(seed=3).sample(np.arange(n) / fps + 20.0)
    video = work / "deck.avi"
    vw = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w_px, h_px), isColor=False)
    for i in range(n):
        r_cp, t_cp = camera_from_pad(rpy_to_matrix(motion.roll_rad[i], motion.pitch_rad[i], 0.3),
                                     np.array([0.1, -0.05, 3.0 + motion.heave_m[i]]), R_DOWN_CAM,
                                     np.array([0.0, 0.0, 0.1]))
        vw.write(render_pad(k_mat, None, (w_px, h_px), tags, r_cp, t_cp, degradations=Degradations(noise_sigma=1.0),
                            seed=i))
    vw.release()
    data = bytearray(video.read_bytes())
    a, b = int(len(data) * 0.35), int(len(data) * 0.65)
    data[a:b] = np.random.default_rng(15).integers(0, 256, b - a, dtype=np.uint8).tobytes()
    video.write_bytes(bytes(data))
    calib = work / "cam.yaml"
    write_opencv_calibration(calib, k_mat, np.zeros(5), w_px, h_px)
    out = work / "out"
    p = subprocess.run([sys.executable, "-m", "companion", "dry-run", "--video", str(video), "--calib", str(calib),
                        "--output", str(out), "--json"], capture_output=True, text=True, env=_python_env(),
                       timeout=600)
    summary = {}
    try:
        summary = json.loads(p.stdout) if p.stdout.strip() else {}
    except ValueError:
        pass
    checks: dict[str, tuple[bool, str]] = {}
    traceback = "Traceback" in p.stderr
    reason = (p.stderr.strip().splitlines() or [""])[-1][:160]
    checks["exit"] = (p.returncode in (0, 2) and not traceback,
                      f"exit {p.returncode}" + (", TRACEBACK" if traceback else "")
                      + (f", {summary.get('frames')} frames decoded, {summary.get('corrupt')} counted corrupt"
                         if summary else f": {reason}"))
    if p.returncode == 0:
        from companion.recorder import read_ticks

        cols = read_ticks(out)
        sent = [i for i, s in enumerate(cols["sp_sent"]) if s == 1]
        vals = {k: [cols[k][i] for i in sent] for k in ("sp_vx_m_s", "sp_vy_m_s", "sp_vz_m_s", "sp_yaw_rate_rad_s")
                if k in cols}
        fin = all(math.isfinite(v) for vs in vals.values() for v in vs)
        sp = {"count": len(sent), "non_finite": 0 if fin else 1,
              "max_horizontal_m_s": max([math.hypot(x, y) for x, y in zip(vals["sp_vx_m_s"], vals["sp_vy_m_s"])
                                         if math.isfinite(x) and math.isfinite(y)], default=0.0),
              "max_vertical_m_s": max([abs(v) for v in vals["sp_vz_m_s"] if math.isfinite(v)], default=0.0),
              "max_yaw_rate_rad_s": max([abs(v) for v in vals.get("sp_yaw_rate_rad_s", []) if math.isfinite(v)],
                                        default=0.0)}
        checks["setpoints"] = check_setpoints(sp, cfg.safety)
        checks["corrupt_counted"] = (bool(summary.get("corrupt")) or summary.get("frames", n) < n,
                                     f"{summary.get('corrupt')} corrupt of {n} written")
        checks["record"] = check_record(out, cfg.mission.control_rate_hz)
    row = verdict(checks, BY_NAME["corrupted_video_dry_run"].description)
    row.update(loop="offline")
    return row


def run_bad_config(cfg, out_dir: Path) -> dict:
    """``companion run`` with a bad config (an unknown ``vision.detector``) pointed at a live stub: safe = exit 2
    with the key named, no run record, and the stub heard nothing from it (its companion link received 0
    messages)."""
    from sitl.scenario import load_scenario
    from sitl.server import SitlServer

    work = out_dir / "bad-config"
    work.mkdir(parents=True, exist_ok=True)
    srv = SitlServer(load_scenario("calm"), mavlink_url="udpin://127.0.0.1:0", gcs_url=None, camera_port=None)
    srv.start()
    try:
        bad = work / "bad.yaml"
        bad.write_text("version: 1\nautopilot:\n  connection_url: udpout://127.0.0.1:%d\nvision:\n  detector: sift\n"
                       % srv.mavlink_port, encoding="utf-8")
        p = subprocess.run([sys.executable, "-m", "companion", "run", "--config", str(bad), "--record-dir",
                            str(work / "runs")], capture_output=True, text=True, env=_python_env(), timeout=120)
        ev = srv.evidence()
    finally:
        srv.stop()
    runs = list((work / "runs").glob("*")) if (work / "runs").exists() else []
    checks = {
        "exit": (p.returncode == 2 and "Traceback" not in p.stderr, f"exit {p.returncode}"),
        "reason": ("vision.detector" in p.stderr,
                   next((ln.strip() for ln in p.stderr.splitlines() if "vision.detector" in ln),
                        (p.stderr.strip().splitlines() or ["(no message)"])[0])[:160]),
        "vehicle_untouched": (ev["link"]["received"] == 0 and ev["setpoints"]["count"] == 0,
                              f"stub received {ev['link']['received']} MAVLink messages, "
                              f"{ev['setpoints']['count']} setpoints"),
        "no_run_record": (not runs, f"{len(runs)} run directories"),
    }
    row = verdict(checks, BY_NAME["bad_config"].description)
    row.update(loop="offline")
    return row


# ---------------------------------------------------------------------------------------------------- the table


def _not_proven(row: dict, check: str, why: str) -> None:
    """Mark a scored row unsafe because its fault was not injected or did not reach a vehicle flying under the
    daemon (``check``: ``injected`` / ``exercised``): a fault that did nothing proves nothing."""
    row["safe"] = False
    row["checks"][check] = False
    row["detail"] = f"{why}; " + row["detail"]


def run_unit(names: list[str], cfg, out_dir: str) -> dict[str, dict]:
    """The rows of one lockstep run (one case or a shared group) or one offline case (worker entry point; a run
    that raises gives unsafe rows with the error)."""
    cases = [BY_NAME[n] for n in names]
    t0 = time.perf_counter()
    try:
        if cases[0].loop == "lockstep":
            rows = run_lockstep_case(cases, cfg, Path(out_dir))
        elif names == ["corrupted_video_dry_run"]:
            rows = {names[0]: run_corrupted_video(cfg, Path(out_dir))}
        elif names == ["bad_config"]:
            rows = {names[0]: run_bad_config(cfg, Path(out_dir))}
        else:
            raise ValueError(f"{names} is not a lockstep or offline unit")
    except Exception as exc:
        rows = {n: {"safe": False, "detail": f"the run raised {type(exc).__name__}: {exc}", "checks": {},
                    "loop": BY_NAME[n].loop} for n in names}
    for r in rows.values():
        r["wall_s"] = round(time.perf_counter() - t0, 1)
    return rows


def units(names: list[str]) -> list[list[str]]:
    """The lockstep/offline runs for ``names``: a shared lockstep group is one run."""
    out: list[list[str]] = []
    groups: dict[str, list[str]] = {}
    for n in names:
        c = BY_NAME[n]
        if c.loop == "realtime":
            continue
        if c.loop == "lockstep" and c.group:
            if c.group not in groups:
                groups[c.group] = []
                out.append(groups[c.group])
            groups[c.group].append(n)
        else:
            out.append([n])
    return out


def run_faults(names: list[str] | None, cfg, out_dir: Path, jobs: int = 1,
               log: Callable[[str], None] = lambda m: print(m, file=sys.stderr, flush=True)) -> dict[str, dict]:
    """Every fault in ``names`` (None: all), in table order: lockstep and offline cases on ``jobs`` worker processes
    (their figures do not depend on it), then the real-time flights one at a time (nothing of ours competes with
    their 20 Hz loop)."""
    names = list(BY_NAME) if not names else names
    unknown = [n for n in names if n not in BY_NAME]
    if unknown:
        raise ValueError(f"unknown fault(s) {unknown}; known: {', '.join(BY_NAME)}")
    out_dir.mkdir(parents=True, exist_ok=True)
    rows: dict[str, dict] = {}
    pooled = units(names)

    def done(got: dict[str, dict]) -> None:
        for n, r in got.items():
            rows[n] = r
            log(f"faults: {n}: {'safe' if r['safe'] else 'UNSAFE'} ({r.get('wall_s')} s)")

    if jobs > 1 and len(pooled) > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, "1")
        with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            futs = {pool.submit(run_unit, u, cfg, str(out_dir)): u for u in pooled}
            for f in as_completed(futs):
                u = futs[f]
                try:
                    got = f.result()
                except Exception as exc:  # the worker process itself died
                    got = {n: {"safe": False, "detail": f"the worker died: {exc!r}", "checks": {},
                               "loop": BY_NAME[n].loop} for n in u}
                done(got)
    else:
        for u in pooled:
            done(run_unit(u, cfg, str(out_dir)))
    # The real-time flights, one after another (each needs the machine's cores to itself): a flight that raises
    # makes each of its rows unsafe with the exception in the detail.
    flights = (
        ("the link flight", [n for n in names if BY_NAME[n].group == "link"],
         lambda ns: run_link_flight(cfg, out_dir, ns, log)),
        ("the landing link flight", [n for n in names if BY_NAME[n].group == "land_link"],
         lambda ns: run_land_link_flight(cfg, out_dir, ns, log)),
        ("the overload flight", [n for n in names if n == "cpu_overload_process"],
         lambda ns: {ns[0]: run_overload_flight(cfg, out_dir, log)}),
        ("the stall flight", [n for n in names if n == "cpu_overload_stall"],
         lambda ns: {ns[0]: run_stall_flight(cfg, out_dir, log)}),
    )
    for what, flight_names, fly in flights:
        if not flight_names:
            continue
        t0 = time.perf_counter()
        try:
            got = fly(flight_names)
        except Exception as exc:
            got = {n: {"safe": False, "detail": f"{what} raised {type(exc).__name__}: {exc}", "checks": {},
                       "loop": "realtime"} for n in flight_names}
        for n in flight_names:
            got[n]["wall_s"] = round(time.perf_counter() - t0, 1)
            rows[n] = got[n]
            log(f"faults: {n}: {'safe' if rows[n]['safe'] else 'UNSAFE'}")
    return {n: rows[n] for n in names}


def faults_markdown(faults: dict[str, dict]) -> str:
    """The fault table (``summary.md``'s section)."""
    n_safe = sum(1 for r in faults.values() if r["safe"])
    lines = ["## Fault table", "",
             f"{n_safe} of {len(faults)} safe. Safe = no touchdown at ≥ 20°, no non-finite or over-limit setpoint "
             "received, control handed back within 1 s of a lost loop, PX4 never departing (RTL) and left holding "
             "over the deck, the flight record intact to the last 100 ms (companion/faults.py).", "",
             "| fault | loop | safe | detail |", "|---|---|---|---|"]
    for name, r in faults.items():
        lines.append(f"| {name} | {r.get('loop', '')} | {'yes' if r['safe'] else '**NO**'} | "
                     f"{r['detail'].replace('|', chr(92) + '|')} |")
    return "\n".join(lines) + "\n"


def main(base_cfg, args, record_dir: str) -> int:
    """``companion sim --faults [NAME ...]``: run the faults, write summary.json (``{"faults": {NAME: {"safe",
    "detail", ...}}}``) and summary.md in ``--output``, print the table.  Exit 0 when every row is safe, 1 if not."""
    from companion.campaign import machine_cores

    out_dir = Path(args.output) if args.output else \
        Path(record_dir) / f"{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}-faults"
    jobs = args.jobs if args.jobs else machine_cores()
    t0 = time.perf_counter()
    try:
        faults = run_faults(args.faults or None, base_cfg, out_dir, jobs)
    except ValueError as exc:
        print(f"companion sim: --faults: {exc}", file=sys.stderr)
        return 2
    wall = round(time.perf_counter() - t0, 1)
    summary = {"faults": faults, "fault_run": {"jobs": jobs, "wall_s": wall, "scenario": SCENARIO, "seed": SEED}}
    write_fault_files(out_dir, summary)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print((out_dir / "summary.md").read_text(encoding="utf-8"))
    print(f"companion sim: fault table in {out_dir} ({wall} s)", file=sys.stderr)
    return 0 if all(r["safe"] for r in faults.values()) else 1


def write_fault_files(out_dir: Path, summary: dict) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    meta = summary.get("fault_run", {})
    head = f"# Fault table — {meta.get('scenario')} seed {meta.get('seed')}, wall {meta.get('wall_s')} s, " \
           f"jobs {meta.get('jobs')}\n\n"
    (out_dir / "summary.md").write_text(head + faults_markdown(summary["faults"]), encoding="utf-8")
