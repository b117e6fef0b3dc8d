"""How the core's forecaster is driven: one update rule, run on a worker thread (daemon) or inline (lockstep,
dry-run).

The rule (:class:`ForecastDriver`): every deck observation is fed to the wrapped forecaster in order; after each
batch a forecast is computed from the *newest observation time* with ``extra_horizon_s`` more horizon than
configured, so that the core, which resamples it at its own tick time (``DeckTilt.from_forecast(f, t_s)``), still
has the full configured horizon.  With no new observation (tag hidden, camera gap) the model keeps being
extrapolated from "now" once the last forecast is ``refresh_s`` old, so short gaps do not starve J2.  A forecaster
exception is counted (``errors``, ``last_error``), never raised into the loop.

- :class:`ThreadedForecaster` (the daemon): the rule on its own thread, woken by each observation, so that mode
  re-identification (tens of ms, more on a loaded CPU) never delays a control tick; "now" is the daemon's
  monotonic clock.  :meth:`forecast` returns the latest forecast computed (its ``t0_s`` tells its age; the core
  rejects stale ones).
- :class:`InlineForecaster` (lockstep, dry-run): the same rule, run synchronously when the core asks for the
  forecast, "now" being the tick time.  Deterministic: it is what the threaded forecaster computes when its
  thread keeps up (the thread may hand the core the previous batch's forecast when it is late).

Both satisfy :class:`companion.core.Forecaster`.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from typing import Callable

from companion.mailbox import BoundedLog, Mailbox


class ForecastDriver:
    """The update rule shared by both drivers (see the module docstring).  Not thread-safe by itself."""

    def __init__(self, make, forecast_cfg, extra_horizon_s: float = 0.5, refresh_s: float = 0.1):
        self.inner = make(dataclasses.replace(forecast_cfg, horizon_s=forecast_cfg.horizon_s + extra_horizon_s))
        self.refresh_s = refresh_s
        self.latest = None  # (forecast, t0_s)
        self.ready = False
        self.model_name = getattr(self.inner, "model_name", "")
        self.errors = 0
        self.last_error = ""

    def run(self, batch: list, now_s: float) -> None:
        """Feed ``batch`` (oldest first) and compute the forecast, or refresh it when it is ``refresh_s`` old."""
        if not batch and (self.latest is None or now_s - self.latest[1] < self.refresh_s):
            return
        try:
            for obs in batch:
                self.inner.update(obs)
            t0 = batch[-1].t_s if batch else now_s
            f = self.inner.forecast(t0)
            self.ready = bool(self.inner.ready)
            self.model_name = getattr(self.inner, "model_name", self.model_name)
            self.latest = (f, t0)
        except Exception as exc:  # a forecaster bug must not stop the loop; counted and recorded
            self.errors += 1
            self.last_error = repr(exc)


class _DriverView:
    """What the core reads of a driven forecaster: readiness, model name and error count of its driver."""

    driver: ForecastDriver

    @property
    def errors(self) -> int:
        return self.driver.errors

    @property
    def ready(self) -> bool:
        return self.driver.ready

    @property
    def model_name(self) -> str:
        return self.driver.model_name


class InlineForecaster(_DriverView):
    """:class:`ForecastDriver` run synchronously at each :meth:`forecast` call (tick time = "now")."""

    def __init__(self, make, forecast_cfg, extra_horizon_s: float = 0.5, refresh_s: float = 0.1):
        self.driver = ForecastDriver(make, forecast_cfg, extra_horizon_s, refresh_s)
        self._batch: list = []
        self.dropped = 0

    def update(self, obs) -> None:
        self._batch.append(obs)

    def forecast(self, t_s: float):
        batch, self._batch = self._batch, []
        self.driver.run(batch, t_s)
        if self.driver.latest is None:
            raise LookupError("no forecast computed yet")
        return self.driver.latest[0]

    def stop(self) -> None:
        return None


class ThreadedForecaster(_DriverView):
    """:class:`ForecastDriver` on its own worker thread.  :meth:`update` only queues the observation (bounded:
    oldest dropped and counted in ``dropped``)."""

    def __init__(self, make, forecast_cfg, extra_horizon_s: float = 0.5, capacity: int = 1024,
                 clock: Callable[[], float] = time.monotonic, refresh_s: float = 0.1):
        self._clock = clock
        self.driver = ForecastDriver(make, forecast_cfg, extra_horizon_s, refresh_s)
        self._queue: BoundedLog = BoundedLog(capacity, "forecaster_in")
        self._latest: Mailbox = Mailbox("forecast")
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="forecaster", daemon=True)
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

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(self.driver.refresh_s)
            self._wake.clear()
            before = self.driver.latest
            self.driver.run(self._queue.drain(), self._clock())
            if self.driver.latest is not before:
                self._latest.put(self.driver.latest[0], self.driver.latest[1])

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        self._thread.join(2.0)
