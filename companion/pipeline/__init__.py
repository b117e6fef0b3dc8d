"""Pure algorithms: one stage per module. No asyncio, sockets, threads, MAVLink or clock reads."""
