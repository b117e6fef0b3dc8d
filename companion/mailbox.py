"""Latest-value mailboxes between the daemon's stages (no unbounded queues).

A :class:`Mailbox` holds only the newest value together with the time it *describes* (``t_s``, the daemon's
monotonic clock, seconds) and a sequence number; a reader asks for the value and how stale it is at its own
``now_s``.  Writers and readers may live on different threads (camera/detection workers, the asyncio loop, the
deadman thread): every access takes a lock held for a few instructions only.

A :class:`BoundedLog` keeps the last ``capacity`` items for a consumer that must see *every* item (the
forecaster is fed each deck observation, not only the newest); when the consumer falls behind the oldest items
are dropped and counted, never queued without bound.
"""

from __future__ import annotations

import collections
import math
import threading
from dataclasses import dataclass
from typing import Generic, TypeVar

T = TypeVar("T")


@dataclass(frozen=True)
class Letter(Generic[T]):
    """One value as read from a mailbox: the value, the time it describes (s), its sequence number (1, 2, ...)."""

    value: T
    t_s: float
    seq: int

    def age_s(self, now_s: float) -> float:
        """How old the value is at ``now_s`` (seconds; never negative)."""
        return max(0.0, now_s - self.t_s)


class Mailbox(Generic[T]):
    """Thread-safe latest-value slot that knows staleness."""

    def __init__(self, name: str = ""):
        self.name = name
        self._lock = threading.Lock()
        self._letter: Letter[T] | None = None
        self._seq = 0

    def put(self, value: T, t_s: float) -> int:
        """Replace the value; ``t_s`` is the time the value describes.  Returns its sequence number."""
        if not math.isfinite(t_s):
            raise ValueError(f"mailbox {self.name!r}: time must be finite, got {t_s}")
        with self._lock:
            self._seq += 1
            self._letter = Letter(value, float(t_s), self._seq)
            return self._seq

    def get(self) -> Letter[T] | None:
        """The newest letter, or None if nothing was ever put."""
        with self._lock:
            return self._letter

    def fresh(self, now_s: float, max_age_s: float) -> T | None:
        """The value if it is at most ``max_age_s`` old at ``now_s``, else None."""
        letter = self.get()
        if letter is None or letter.age_s(now_s) > max_age_s:
            return None
        return letter.value

    @property
    def seq(self) -> int:
        with self._lock:
            return self._seq


class BoundedLog(Generic[T]):
    """Thread-safe bounded FIFO: ``push`` never blocks; when full the oldest item is dropped (and counted)."""

    def __init__(self, capacity: int, name: str = ""):
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self.name = name
        self._lock = threading.Lock()
        self._items: collections.deque[T] = collections.deque()
        self._capacity = capacity
        self.dropped = 0

    def push(self, item: T) -> None:
        with self._lock:
            if len(self._items) >= self._capacity:
                self._items.popleft()
                self.dropped += 1
            self._items.append(item)

    def drain(self) -> list[T]:
        """Every item pushed since the last drain, oldest first."""
        with self._lock:
            items = list(self._items)
            self._items.clear()
            return items

    def __len__(self) -> int:
        with self._lock:
            return len(self._items)

