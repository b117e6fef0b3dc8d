"""sd_notify(3) without a dependency: one datagram per message to the socket in ``$NOTIFY_SOCKET``.

The protocol (systemd's ``sd_notify``): send ``KEY=VALUE`` lines (``READY=1``, ``STATUS=...``, ``WATCHDOG=1``,
``STOPPING=1``) as one datagram to the AF_UNIX socket named by ``$NOTIFY_SOCKET``; a leading ``@`` means the
Linux abstract namespace (replace it by a NUL byte).  No socket (not started by systemd) → every call is a no-op.
``$WATCHDOG_USEC`` (set by systemd for ``WatchdogSec=``) gives the watchdog period; keep-alives should be sent at
least twice per period — :meth:`Notifier.watchdog_interval_s` returns half of it.

The orchestrator sends WATCHDOG=1 only from a healthy control loop (a tick that ran on time with fresh telemetry),
so a hung loop lets systemd's watchdog kill and restart the daemon (PX4's offboard-loss failsafe and our deadman
cover the vehicle meanwhile).
"""

from __future__ import annotations

import os
import socket


class Notifier:
    def __init__(self, environ: dict[str, str] | None = None):
        env = os.environ if environ is None else environ
        addr = env.get("NOTIFY_SOCKET", "")
        self._addr: str | bytes | None = None
        if addr:
            self._addr = b"\0" + addr[1:].encode() if addr.startswith("@") else addr
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        self.watchdog_usec = int(usec) if usec.isdigit() and (not pid or pid == str(os.getpid())) else 0
        self._sock: socket.socket | None = None
        self.sent: int = 0
        self.errors: int = 0

    @property
    def enabled(self) -> bool:
        return self._addr is not None

    def watchdog_interval_s(self) -> float | None:
        return self.watchdog_usec / 2e6 if self.watchdog_usec > 0 else None

    def notify(self, *lines: str) -> bool:
        """Send one datagram with ``lines`` joined by newlines; False if not under systemd or on error."""
        if self._addr is None:
            return False
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.sendto("\n".join(lines).encode("utf-8"), self._addr)
            self.sent += 1
            return True
        except OSError:
            self.errors += 1
            return False

    def ready(self, status: str = "") -> bool:
        return self.notify("READY=1", *([f"STATUS={status}"] if status else []))

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text}")

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def stopping(self, status: str = "") -> bool:
        return self.notify("STOPPING=1", *([f"STATUS={status}"] if status else []))

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
