"""sd_notify datagrams over a real AF_UNIX socket (path and abstract namespace)."""

from __future__ import annotations

import os
import socket

from companion.adapters.systemd_notify import Notifier


def _server(addr):
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(addr)
    s.settimeout(2.0)
    return s


def test_ready_status_watchdog_reach_the_socket(tmp_path):
    path = str(tmp_path / "notify.sock")
    srv = _server(path)
    n = Notifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"})
    assert n.enabled and n.watchdog_interval_s() == 1.0
    assert n.ready("landing daemon up")
    assert srv.recv(4096) == b"READY=1\nSTATUS=landing daemon up"
    assert n.watchdog() and srv.recv(4096) == b"WATCHDOG=1"
    assert n.status("phase WAIT") and srv.recv(4096) == b"STATUS=phase WAIT"
    assert n.stopping() and srv.recv(4096) == b"STOPPING=1"
    n.close()
    srv.close()


def test_abstract_namespace_socket():
    name = f"companion-test-{os.getpid()}"
    srv = _server(b"\0" + name.encode())
    n = Notifier({"NOTIFY_SOCKET": "@" + name})
    assert n.watchdog()
    assert srv.recv(4096) == b"WATCHDOG=1"
    srv.close()


def test_without_systemd_every_call_is_a_noop():
    n = Notifier({})
    assert not n.enabled and n.watchdog_interval_s() is None
    assert not n.ready() and not n.watchdog() and n.sent == 0


def test_watchdog_for_another_pid_is_ignored():
    n = Notifier({"NOTIFY_SOCKET": "/nonexistent", "WATCHDOG_USEC": "1000000", "WATCHDOG_PID": "1"})
    assert n.watchdog_interval_s() is None
    assert not n.watchdog() and n.errors == 1


def test_systemd_unit_has_the_required_settings():
    import configparser
    from pathlib import Path

    unit = Path(__file__).resolve().parent.parent / "systemd" / "companion.service"
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    cp.optionxform = str
    cp.read_string(unit.read_text())
    s = cp["Service"]
    assert s["Type"] == "notify" and s["Restart"] == "on-failure"
    assert s["WatchdogSec"].rstrip("s").replace(".", "").isdigit()
    assert s["User"] not in ("", "root") and "video" in s["SupplementaryGroups"].split()
    for key, value in (("ProtectSystem", "strict"), ("NoNewPrivileges", "yes"), ("PrivateTmp", "yes")):
        assert s[key] == value, key
    assert s["ReadWritePaths"].startswith("/var/lib/companion")
    assert "companion run --config" in s["ExecStart"]
    assert set(s["RestartPreventExitStatus"].split()) == {"2", "3"}
