"""The real-time daemon: asyncio orchestration around the synchronous core (DESIGN.md §1, §5-6).

Threads and tasks:

- MAVSDK's own threads deliver telemetry straight into latest-value mailboxes (:mod:`companion.adapters.autopilot`).
- Capture and detection run in worker threads owned by the deck source (``companion.vision_worker``); every deck
  pose lands in a bounded log (the forecaster must see each one) and a mailbox.
- The asyncio event loop runs the 20 Hz control loop on *absolute* deadlines ``t_k = t_0 + k/rate``: a late tick
  is counted as an overrun and the loop skips to the next future deadline (never a burst of catch-up ticks, never
  drift).  Each tick hands the inputs to :meth:`companion.core.Core.step` on a single dedicated worker thread (the
  MPC solve must not freeze the loop), sends the setpoint, performs actions as tasks, kicks the deadman, writes the
  flight-record row and — only if the tick was healthy — pets the systemd watchdog.
- The deadman thread (:class:`companion.safety.Deadman`) watches the setpoints the loop produces.
- A 10 Hz task fsyncs the record so that even an idle loop loses at most 100 ms on kill -9.

Signals: SIGTERM/SIGINT → graceful stop (if we were flying: zero velocity, offboard stop into Hold; flush and close
the record; exit 0).  SIGUSR2 → operator ``start`` command (a new command; the only way out of STAND_DOWN).
SIGHUP → operator ``abort``.  SIGUSR1 → with ``allow_fault_injection`` only: stall the control loop (the event
loop thread itself, blocking) for ``fault_stall_s`` — the e2e test of the deadman.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import dataclasses
import math
import os
import signal
import sys
import time
from typing import Any, Callable, Protocol

from companion.adapters.autopilot import AUDIT_PARAMS
from companion.adapters.systemd_notify import Notifier
from companion.core import Core, CoreInputs
from companion.mailbox import BoundedLog, Mailbox
from companion.messages import DeckPose, Setpoint
from companion.mission import ENGAGED, TERMINAL, Phase
from companion.recorder import Recorder
from companion.safety import AuditResult, Deadman, audit_parameters

ZERO = Setpoint(0.0, (0.0, 0.0, 0.0), 0.0)
EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_REFUSED = 0, 1, 2, 3


class ThreadedForecaster:
    """Runs a :class:`DeckForecaster` on its own worker thread so that mode re-identification (tens of ms, more on a
    loaded CPU) never delays a control tick.

    Same protocol as the forecaster: :meth:`update` only queues the observation (bounded: oldest dropped and
    counted); the thread feeds every observation to the wrapped forecaster and after each batch computes a forecast
    from the newest observation time with ``extra_horizon_s`` more horizon than configured, so that the core, which
    resamples it at its own tick time (``DeckTilt.from_forecast(f, t_s)``), still has the full configured horizon.
    :meth:`forecast` returns that latest forecast (its ``t0_s`` tells its age; the core rejects stale ones)."""

    def __init__(self, make, forecast_cfg, extra_horizon_s: float = 0.5, capacity: int = 1024,
                 clock: Callable[[], float] = time.monotonic, refresh_s: float = 0.1):
        import threading

        self._clock = clock
        self._refresh_s = refresh_s

        self.inner = make(dataclasses.replace(forecast_cfg, horizon_s=forecast_cfg.horizon_s + extra_horizon_s))
        self._queue: BoundedLog = BoundedLog(capacity, "forecaster_in")
        self._latest: Mailbox = Mailbox("forecast")
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="forecaster", daemon=True)
        self._ready = False
        self._model = getattr(self.inner, "model_name", "")
        self.errors = 0
        self.last_error = ""
        self._thread.start()

    @property
    def dropped(self) -> int:
        return self._queue.dropped

    def update(self, obs) -> None:
        self._queue.push(obs)
        self._wake.set()

    def forecast(self, t_s: float):
        letter = self._latest.get()
        if letter is None:
            raise LookupError("no forecast computed yet")
        return letter.value

    @property
    def ready(self) -> bool:
        return self._ready

    @property
    def model_name(self) -> str:
        return self._model

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(self._refresh_s)
            self._wake.clear()
            batch = self._queue.drain()
            last = self._latest.get()
            if not batch:
                # No new observation (tag hidden, camera gap): keep extrapolating from the model (the forecaster's
                # forecast(t) may be asked past its last observation), so that short gaps do not starve J2.
                if last is None or self._clock() - last.t_s < self._refresh_s:
                    continue
            try:
                for obs in batch:
                    self.inner.update(obs)
                t0 = batch[-1].t_s if batch else self._clock()
                f = self.inner.forecast(t0)
                self._ready = bool(self.inner.ready)
                self._model = getattr(self.inner, "model_name", self._model)
                self._latest.put(f, t0)
            except Exception as exc:  # a forecaster bug must not kill the thread; counted and recorded
                self.errors += 1
                self.last_error = repr(exc)

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(2.0)


class DeckSource(Protocol):
    """Produces deck poses from worker threads: ``start(sink)`` calls ``sink(pose)`` for every pose measured."""

    def start(self, sink: Callable[[DeckPose], None]) -> None: ...
    def stop(self) -> None: ...


@dataclasses.dataclass
class LoopStats:
    ticks: int = 0
    overruns: int = 0
    late_max_ms: float = 0.0
    step_ms_max: float = 0.0
    watchdog_pets: int = 0
    setpoints_sent: int = 0
    send_errors: int = 0


class Daemon:
    """One run of the landing daemon.  ``run()`` returns the process exit code."""

    def __init__(self, cfg, autopilot, deck_source: DeckSource | None, recorder: Recorder | None,
                 notifier: Notifier | None = None, core: Core | None = None, clock: Callable[[], float] = time.monotonic,
                 autostart: bool = False, allow_fault_injection: bool = False, fault_stall_s: float = 3.0,
                 linger_s: float = 2.0, max_duration_s: float | None = None, log: Callable[[str], None] | None = None):
        self.cfg = cfg
        self.ap = autopilot
        self.deck_source = deck_source
        self.rec = recorder
        self.notifier = notifier or Notifier({})
        self.clock = clock
        if core is None:
            from companion.pipeline.forecaster import make_forecaster
            from companion.pipeline.mpc import make_controller

            self.threaded_forecaster = ThreadedForecaster(make_forecaster, cfg.forecast)
            core = Core(cfg, self.threaded_forecaster, make_controller(cfg.mpc), autostart=autostart,
                        clock_for_solve=time.perf_counter)
        else:
            self.threaded_forecaster = None
        self.core = core
        self.allow_fault_injection = allow_fault_injection
        self.fault_stall_s = fault_stall_s
        self.linger_s = linger_s
        self.max_duration_s = max_duration_s
        self._log = log or (lambda m: print(m, file=sys.stderr, flush=True))
        self.deck_log: BoundedLog[DeckPose] = BoundedLog(512, "deck_poses")
        self.deck_latest: Mailbox[DeckPose] = Mailbox("deck_pose")
        self.stats = LoopStats()
        self.audit: AuditResult | None = None
        self._stop = asyncio.Event()
        self._commands: list[str] = []
        self._stall_pending = False
        self._tasks: set[asyncio.Task] = set()
        self._executor = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="core")
        self._last_phase = ""
        self.deadman = Deadman(cfg.safety, self._deadman_zero, self._deadman_hold, clock=clock,
                               on_event=lambda m: self.event(m))
        self.exit_reason = ""

    # ------------------------------------------------------------------ events & commands
    def event(self, text: str) -> None:
        t = self.clock()
        self._log(f"[{t:10.3f}] {text}")
        if self.rec is not None:
            self.rec.event(t, text)

    def command(self, name: str) -> None:
        """Queue an operator command (``start``/``abort``) for the next tick (thread-safe via the loop)."""
        self._commands.append(name)

    def request_stop(self, why: str = "stop requested") -> None:
        if not self._stop.is_set():
            self.exit_reason = why
            self.event(why)
            self._stop.set()

    def _deadman_zero(self) -> None:
        self.ap.send_setpoint_threadsafe(Setpoint(self.clock(), (0.0, 0.0, 0.0), 0.0))

    def _deadman_hold(self) -> None:
        self.ap.hold_threadsafe()

    def _install_signals(self, loop: asyncio.AbstractEventLoop) -> None:
        def on_usr1():
            if self.allow_fault_injection:
                self._stall_pending = True
            else:
                self.event("SIGUSR1 ignored (fault injection not allowed)")
        handlers = {
            signal.SIGTERM: lambda: self.request_stop("SIGTERM: stopping"),
            signal.SIGINT: lambda: self.request_stop("SIGINT: stopping"),
            signal.SIGUSR2: lambda: (self.event("SIGUSR2: operator start command"), self.command("start")),
            signal.SIGHUP: lambda: (self.event("SIGHUP: operator abort command"), self.command("abort")),
            signal.SIGUSR1: on_usr1,
        }
        for sig, fn in handlers.items():
            try:
                loop.add_signal_handler(sig, fn)
            except (NotImplementedError, RuntimeError, ValueError):
                pass

    def _spawn(self, coro) -> None:
        task = asyncio.ensure_future(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    # ------------------------------------------------------------------ preflight
    async def preflight(self) -> bool:
        self.notifier.status("connecting to the autopilot")
        await self.ap.connect()
        await self.ap.wait_healthy(self.cfg.autopilot.healthy_timeout_s)
        await self.ap.request_rates()
        rates = await self.ap.measure_rates(self.cfg.autopilot.rate_measure_s)
        params = await self.ap.read_params(AUDIT_PARAMS)
        self.audit = audit_parameters(params, rates, self.cfg.safety)
        for f in self.audit.findings:
            self.event(f"preflight audit: {f}")
        if not self.audit.ok:
            self.event("preflight audit REFUSED the mission: fix the parameters above (or set safety.param_audit: warn)")
            return False
        if self.audit.refusals:
            self.event("preflight audit: refusals above only WARNED (safety.param_audit: warn)")
        return True

    # ------------------------------------------------------------------ main
    async def run(self) -> int:
        loop = asyncio.get_running_loop()
        self._install_signals(loop)
        code = EXIT_OK
        try:
            pre = asyncio.ensure_future(self.preflight())
            stop = asyncio.ensure_future(self._stop.wait())
            await asyncio.wait({pre, stop}, return_when=asyncio.FIRST_COMPLETED)
            if not pre.done():  # SIGTERM/SIGINT while connecting: nothing was commanded yet
                pre.cancel()
                self.notifier.stopping("stopped before the mission started")
                return EXIT_OK
            stop.cancel()
            try:
                ok = pre.result()
            except Exception as exc:
                self.event(f"preflight failed: {exc}")
                self.notifier.stopping(f"preflight failed: {exc}")
                return EXIT_FAILED
            if not ok:
                self.notifier.stopping("preflight audit refused the mission")
                return EXIT_REFUSED
            if self.rec is not None and hasattr(self.ap, "vehicle_listeners"):
                self.ap.vehicle_listeners.append(self.rec.telemetry)
            if self.deck_source is not None:
                self.deck_source.start(self._on_pose)
            self.deadman.start()
            self.notifier.ready("landing daemon running")
            self._spawn(self._sync_record())
            code = await self._control_loop()
        finally:
            await self._shutdown()
        return code

    def _on_pose(self, pose: DeckPose) -> None:
        """Called from the vision worker thread for every deck pose."""
        self.deck_log.push(pose)
        self.deck_latest.put(pose, pose.t_s)

    async def _sync_record(self) -> None:
        while not self._stop.is_set():
            await asyncio.sleep(0.05)
            if self.rec is not None:
                self.rec.sync()

    async def _control_loop(self) -> int:
        period = 1.0 / self.cfg.mission.control_rate_hz
        t0 = self.clock()
        k = 0
        terminal_since: float | None = None
        while not self._stop.is_set():
            k += 1
            deadline = t0 + k * period
            now = self.clock()
            if deadline > now:
                try:
                    await asyncio.wait_for(self._stop.wait(), deadline - now)
                    break
                except asyncio.TimeoutError:
                    pass
            now = self.clock()
            late = now - deadline
            if late > period:
                skipped = int(late // period)
                self.stats.overruns += skipped
                k += skipped
                deadline = t0 + k * period
                late = now - deadline
            self.stats.late_max_ms = max(self.stats.late_max_ms, late * 1e3)
            if self._stall_pending:
                self._stall_pending = False
                self.event(f"FAULT INJECTION: control loop stalls for {self.fault_stall_s:g} s")
                time.sleep(self.fault_stall_s)  # deliberately blocks the event loop: a hung loop
            healthy = await self._tick(now, late)
            if healthy:
                self.notifier.watchdog()
                self.stats.watchdog_pets += 1
            phase = self.core.phase
            if phase.value != self._last_phase:
                self.notifier.status(f"phase {phase.value}")
                self._last_phase = phase.value
            if phase in TERMINAL or (phase == Phase.STAND_DOWN and self.deadman.state == "handed_back"):
                terminal_since = terminal_since or now
                if now - terminal_since >= self.linger_s:
                    self.exit_reason = f"mission ended in {phase.value}"
                    break
            else:
                terminal_since = None
            if self.max_duration_s is not None and now - t0 > self.max_duration_s:
                self.request_stop(f"max duration {self.max_duration_s:g} s reached")
        phase = self.core.phase
        return EXIT_OK if phase in (Phase.DONE, Phase.STAND_DOWN, Phase.HANDED_BACK, Phase.IDLE) or self._stop.is_set() \
            else EXIT_FAILED

    async def _tick(self, now: float, late_s: float) -> bool:
        self.stats.ticks += 1
        vehicle = self.ap.vehicle.get()
        status = self.ap.status.get()
        poses = tuple(self.deck_log.drain())
        cmd = self._commands.pop(0) if self._commands else None
        if cmd == "start" and self.deadman.tripped:
            self.event("operator start command: the deadman is re-armed")
            self.deadman.reset()
        inputs = CoreInputs(vehicle.value if vehicle else None, status.value if status else None, poses, cmd,
                            self.deadman.tripped, self.audit.ok if self.audit else False)
        self.core.tick_late_ms = late_s * 1e3
        self.core.tick_overruns = self.stats.overruns
        t_step = time.perf_counter()
        out = await asyncio.get_running_loop().run_in_executor(self._executor, self.core.step, inputs, now)
        self.stats.step_ms_max = max(self.stats.step_ms_max, (time.perf_counter() - t_step) * 1e3)
        for e in out.events:
            self.event(e)
        sent = False
        if out.setpoint is not None and not self.deadman.tripped:
            try:
                await self.ap.send_setpoint(out.setpoint)
                self.stats.setpoints_sent += 1
                sent = True
                self.deadman.kick()
            except Exception as exc:
                self.stats.send_errors += 1
                self.event(f"setpoint send failed: {exc!r}")
        elif out.setpoint is None:
            self.deadman.disarm()
        for a in out.actions:
            self._spawn(self._action(a))
        if self.rec is not None:
            self.rec.row(out.record)
        fresh = vehicle is not None and (now - vehicle.t_s) < 0.5
        return bool(fresh and late_s < 1.0 / self.cfg.mission.control_rate_hz and not self.deadman.tripped
                    and (sent or out.setpoint is None))

    async def _action(self, action: str) -> None:
        self.event(f"action: {action}")
        try:
            if action == "arm":
                ok = await self.ap.arm()
            elif action == "disarm":
                ok = await self.ap.disarm(force=self.cfg.autopilot.force_disarm_on_touchdown)
            elif action == "start_offboard":
                ok = await self.ap.start_offboard()
            elif action == "hand_back":
                self.deadman.disarm()
                try:
                    await self.ap.send_setpoint(Setpoint(self.clock(), (0.0, 0.0, 0.0), 0.0))
                except Exception:
                    pass
                ok = await self.ap.hold()
            else:
                self.event(f"unknown action {action!r}")
                return
        except Exception as exc:
            ok = False
            self.event(f"action {action} raised {exc!r}")
        self.event(f"action {action}: {'accepted' if ok else 'NOT accepted'}")

    async def _shutdown(self) -> None:
        phase = self.core.phase
        flying = phase in ENGAGED and phase != Phase.TOUCHDOWN and not self.deadman.tripped
        if flying:
            self.event(f"shutdown in {phase.value}: zero velocity, offboard stop into Hold")
            self.deadman.disarm()
            try:
                await self.ap.send_setpoint(Setpoint(self.clock(), (0.0, 0.0, 0.0), 0.0))
                await asyncio.wait_for(self.ap.hold(), self.cfg.autopilot.command_timeout_s + 1.0)
            except Exception as exc:
                self.event(f"hold on shutdown failed: {exc!r} (PX4 offboard-loss failsafe will act)")
        self._stop.set()
        for t in list(self._tasks):
            if not t.done():
                try:
                    await asyncio.wait_for(asyncio.shield(t), 2.0)
                except Exception:
                    t.cancel()
        self.deadman.stop()
        if self.deck_source is not None:
            try:
                self.deck_source.stop()
            except Exception as exc:
                self.event(f"deck source stop failed: {exc!r}")
        self._executor.shutdown(wait=False)
        if self.threaded_forecaster is not None:
            self.threaded_forecaster.stop()
        if self.rec is not None:
            self.rec.write_summary(self.summary())
            self.rec.close()
        self.notifier.stopping(self.exit_reason or "stopped")
        try:
            await self.ap.close()
        except Exception:
            pass

    def summary(self) -> dict[str, Any]:
        phases: dict[str, float] = {}
        log = self.core.mission.phase_log
        for (t, p), nxt in zip(log, log[1:] + [(self.clock(), "")]):
            phases[p] = phases.get(p, 0.0) + max(0.0, nxt[0] - t)
        return {
            "final_phase": self.core.phase.value,
            "phase_log": [[round(t, 3), p] for t, p in log],
            "phase_durations_s": {k: round(v, 3) for k, v in phases.items()},
            "touchdown": self.core.touchdown_summary(),
            "attempts": self.core.mission.attempt,
            "ticks": self.stats.ticks, "overruns": self.stats.overruns,
            "late_max_ms": round(self.stats.late_max_ms, 3), "step_ms_max": round(self.stats.step_ms_max, 3),
            "setpoints_sent": self.stats.setpoints_sent, "watchdog_pets": self.stats.watchdog_pets,
            "deadman_state": self.deadman.state, "deadman_trips": self.deadman.trips,
            "deck_poses": self.core.observations, "deck_poses_dropped": self.deck_log.dropped,
            "mpc_fallbacks": self.core.mpc_fallbacks,
            "forecaster_errors": self.threaded_forecaster.errors if self.threaded_forecaster else 0,
            "forecaster_dropped": self.threaded_forecaster.dropped if self.threaded_forecaster else 0,
            "audit": [str(f) for f in self.audit.findings] if self.audit else [],
            "exit_reason": self.exit_reason,
        }


class RecordingSource:
    """Camera source proxy that hands every ``every_n``-th frame to the flight record (JPEG per frame, named by its
    capture time; encoded on the recorder's writer thread, never delaying capture)."""

    def __init__(self, source, recorder: Recorder, every_n: int = 1):
        self.source, self.recorder, self.every_n = source, recorder, max(1, int(every_n))
        self._n = 0
        recorder.start_camera()

    def __getattr__(self, name):
        return getattr(self.source, name)

    def read(self):
        frame = self.source.read()
        if frame is not None:
            if self._n % self.every_n == 0:
                self.recorder.frame(frame.seq, frame.t_capture_s, frame.image)
            self._n += 1
        return frame

    def close(self) -> None:
        self.source.close()


class VisionDeckSource:
    """The deck source of the real daemon: :class:`companion.vision_worker.VisionWorker` threads (capture → detect →
    pose → NED at the capture time, vehicle pose interpolated from telemetry)."""

    def __init__(self, cfg, autopilot, recorder: Recorder | None = None, camera=None, log=None):
        from companion.adapters.calibration import default_calibration, load_calibration
        from companion.adapters.camera import make_camera
        from companion.vision_worker import VehicleHistory

        self.cfg = cfg
        cam = cfg.camera
        self.calibration = load_calibration(cam.calibration_file) if cam.calibration_file else \
            default_calibration(cam.width_px, cam.height_px)
        self.source = camera if camera is not None else make_camera(cam)
        if recorder is not None and cfg.recorder.record_camera:
            self.source = RecordingSource(self.source, recorder, cfg.recorder.camera_record_every_n)
        self.history = VehicleHistory()
        autopilot.vehicle_listeners.append(self.history.append)
        self.worker = None
        self._log = log or (lambda m: None)

    def start(self, sink: Callable[[DeckPose], None]) -> None:
        from companion.vision_worker import VisionWorker

        def on_result(res):
            if res.deck is not None:
                sink(res.deck)

        self.worker = VisionWorker(self.source, self.cfg.vision, self.cfg.camera, self.calibration, self.history,
                                   on_result)
        self.worker.start()

    def stop(self) -> None:
        if self.worker is not None:
            st = self.worker.stats
            self._log(f"vision: {st.frames_in} frames in, {st.frames_processed} processed, {st.detections} poses, "
                      f"{st.dropped_frames} dropped, {st.errors} errors; median "
                      f"{self.worker.median_processing_ms():.1f} ms/frame")
            self.worker.stop()
        try:
            self.source.close()
        except Exception:
            pass


def run_daemon(daemon: Daemon) -> int:
    return asyncio.run(daemon.run())
