"""The real-time daemon: asyncio orchestration around the synchronous core (DESIGN.md §1, §5-6).

Threads and tasks:

- MAVSDK's own threads deliver telemetry straight into latest-value mailboxes (:mod:`companion.adapters.autopilot`).
- Capture and detection run in worker threads owned by the deck source (``companion.vision_worker``); every deck
  pose lands in a bounded log (the forecaster must see each one).
- The asyncio event loop runs the 20 Hz control loop on *absolute* deadlines ``t_k = t_0 + k/rate``: a late tick
  is counted as an overrun and the loop skips to the next future deadline (never a burst of catch-up ticks, never
  drift).  Each tick runs :meth:`companion.runner.TickRunner.tick` (snapshot, pose intake, ``Core.step``, setpoint,
  record row — the same tick as the lockstep simulation and the dry-run) on a single dedicated worker thread (the
  MPC solve must not freeze the loop); the runner performs the mission's actions on their own worker thread (an
  ACK may take seconds); the loop then kicks or disarms the deadman and — only if the tick was healthy — pets the
  systemd watchdog.  The exit rule is the runner's.
- The forecaster runs on its own thread (:class:`companion.forecast_driver.ThreadedForecaster`).
- The deadman thread (:class:`companion.safety.Deadman`) watches the setpoints the loop produces; when it acts it
  zeroes the velocity through the vehicle port and hands back through the runner's one action dispatch, from its
  own thread, independently of the loop it is guarding.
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
import signal
import sys
import time
from typing import Any, Callable, Protocol

from companion.adapters.autopilot import AUDIT_PARAMS
from companion.adapters.systemd_notify import Notifier
from companion.core import Core
from companion.forecast_driver import ThreadedForecaster
from companion.mailbox import BoundedLog
from companion.messages import DeckPose, Setpoint
from companion.mission import ENGAGED, Phase
from companion.recorder import Recorder
from companion.runner import TickInputs, TickRunner
from companion.safety import AuditResult, Deadman, audit_parameters
from companion.vehicle_port import Action

#: A vehicle state older than this (s) makes the tick unhealthy (no watchdog pet).
HEALTHY_VEHICLE_AGE_S = 0.5
EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_REFUSED = 0, 1, 2, 3


class DeckSource(Protocol):
    """Produces deck poses from worker threads: ``start(sink)`` calls ``sink(pose)`` for every pose measured."""

    def start(self, sink: Callable[[DeckPose], None]) -> None: ...
    def stop(self) -> None: ...


@dataclasses.dataclass
class LoopStats:
    """Real-time counters of the loop (the per-tick ones — ticks, setpoints — are copied from the runner)."""

    ticks: int = 0
    overruns: int = 0
    watchdog_pets: int = 0
    setpoints_sent: int = 0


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

            self.threaded_forecaster = ThreadedForecaster(make_forecaster, cfg.forecast, clock=clock)
            core = Core.from_config(cfg, autostart=autostart, clock_for_solve=time.perf_counter,
                                    forecaster=self.threaded_forecaster)
        else:
            self.threaded_forecaster = None
        self.core = core
        self.allow_fault_injection = allow_fault_injection
        self.fault_stall_s = fault_stall_s
        self._log = log or (lambda m: print(m, file=sys.stderr, flush=True))
        self.deck_log: BoundedLog[DeckPose] = BoundedLog(512, "deck_poses")
        self.stats = LoopStats()
        self.audit: AuditResult | None = None
        self._stop = asyncio.Event()
        self._commands: list[str] = []
        self._stall_pending = False
        self._tasks: set[asyncio.Task] = set()
        self._executor = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="core")
        self._action_executor = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="action")
        # Telemetry is recorded by the adapter's listener (every sample), not per tick.
        self.runner = TickRunner(cfg, core, autopilot, recorder, on_event=lambda _t, m: self.event(m),
                                 action_executor=self._action_executor, linger_s=linger_s,
                                 max_duration_s=max_duration_s)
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
        self.ap.apply_setpoint(Setpoint(self.clock(), (0.0, 0.0, 0.0), 0.0))

    def _deadman_hold(self) -> None:
        self.runner.perform(Action.HAND_BACK, self.clock())  # from the deadman thread: zero velocity, then Hold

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
        self.event("preflight: connecting to the autopilot")
        await self.ap.connect()
        await self.ap.wait_healthy(self.cfg.autopilot.healthy_timeout_s)
        await self.ap.request_rates()
        rates = await self.ap.measure_rates(self.cfg.autopilot.rate_measure_s)
        params = await self.ap.read_params(AUDIT_PARAMS)
        self.audit = audit_parameters(params, rates, self.cfg.safety, rc_present=getattr(self.ap, "rc_present", None))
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

    async def _sync_record(self) -> None:
        while not self._stop.is_set():
            await asyncio.sleep(0.05)
            if self.rec is not None:
                self.rec.sync()

    async def _control_loop(self) -> int:
        period = 1.0 / self.cfg.mission.control_rate_hz
        t0 = self.clock()
        k = 0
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
            ex = self.runner.exit_reason(now, stand_down_final=self.deadman.state == "handed_back")
            if ex is not None and ex.mission_over:
                self.exit_reason = ex.reason
                break
            if ex is not None:
                self.request_stop(ex.reason)
        phase = self.core.phase
        return EXIT_OK if phase in (Phase.DONE, Phase.STAND_DOWN, Phase.HANDED_BACK, Phase.IDLE) or self._stop.is_set() \
            else EXIT_FAILED

    async def _tick(self, now: float, late_s: float) -> bool:
        poses = tuple(self.deck_log.drain())
        cmd = self._commands.pop(0) if self._commands else None
        if cmd == "start" and self.deadman.tripped:
            self.event("operator start command: the deadman is re-armed")
            self.deadman.reset()
        inputs = TickInputs(now, poses, cmd, self.deadman.tripped, self.audit.ok if self.audit else False, late_s,
                            self.stats.overruns)
        res = await asyncio.get_running_loop().run_in_executor(self._executor, self.runner.tick, inputs)
        self.stats.ticks, self.stats.setpoints_sent = self.runner.ticks, self.runner.setpoints_sent
        out = res.output
        if res.sent:
            self.deadman.kick()
        elif out.setpoint is None:
            self.deadman.disarm()  # nothing to guard: the mission itself stopped streaming
        if Action.HAND_BACK in out.actions:
            self.deadman.disarm()  # the hand-back (zero velocity, Hold) is on its way: no deadman trip on the gap
        v = res.snapshot.vehicle
        fresh = v is not None and (now - v.t_s) < HEALTHY_VEHICLE_AGE_S
        return bool(fresh and late_s < 1.0 / self.cfg.mission.control_rate_hz and not self.deadman.tripped
                    and (res.sent or out.setpoint is None))

    async def _shutdown(self) -> None:
        phase = self.core.phase
        flying = phase in ENGAGED and phase != Phase.TOUCHDOWN and not self.deadman.tripped
        loop = asyncio.get_running_loop()
        if flying:
            self.event(f"shutdown in {phase.value}: zero velocity, offboard stop into Hold")
            self.deadman.disarm()
            try:
                res = await asyncio.wait_for(
                    loop.run_in_executor(self._action_executor, self.runner.perform, Action.HAND_BACK, self.clock()),
                    self.cfg.autopilot.command_timeout_s + 1.0)
                if not res.accepted:
                    self.event("hold on shutdown not accepted (PX4 offboard-loss failsafe will act)")
            except Exception as exc:
                self.event(f"hold on shutdown failed: {exc!r} (PX4 offboard-loss failsafe will act)")
        self._stop.set()
        for t in list(self._tasks):
            if not t.done():
                try:
                    await asyncio.wait_for(asyncio.shield(t), 2.0)
                except Exception:
                    t.cancel()
        for f in list(self.runner.pending_actions):
            try:
                await asyncio.wait_for(asyncio.wrap_future(f), self.cfg.autopilot.command_timeout_s + 1.0)
            except Exception as exc:
                self.event(f"action still pending at shutdown: {exc!r}")
        self.deadman.stop()
        if self.deck_source is not None:
            try:
                self.deck_source.stop()
            except Exception as exc:
                self.event(f"deck source stop failed: {exc!r}")
        self._executor.shutdown(wait=False)
        self._action_executor.shutdown(wait=False)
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
        """The runner's summary plus the real-time counters."""
        return {**self.runner.summary(),
                "watchdog_pets": self.stats.watchdog_pets, "deadman_state": self.deadman.state,
                "deadman_trips": self.deadman.trips, "deck_poses_dropped": self.deck_log.dropped,
                "audit": [str(f) for f in self.audit.findings] if self.audit else [],
                "exit_reason": self.exit_reason}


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
