"""Hardware and protocol adapters (camera, autopilot, systemd)."""
