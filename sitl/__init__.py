"""SITL stub: a PX4-like MAVLink vehicle, airframe physics, sea and camera.

It must never import ``companion.pipeline``: sharing the controller's model would hide its errors.

Modules:
- ``scenario``: YAML scenarios (``scenarios/*.yaml``) as validated frozen dataclasses.
- ``sea``: deck roll/pitch/heave generators (multi-sine, JONSWAP, a slowly drifting spectrum).
- ``physics``: the vehicle as PX4 flies it — PX4's velocity loop, attitude/rate loops and estimator delay on PX4's SIH
  quadrotor (drag, thrust, tilt limits), wind, battery; mismatch knobs for margin tests.
- ``contact``: the rolling deck, landing-gear contact, touchdown records (DESIGN.md §7).
- ``vehicle``: PX4-like flight logic (modes, arming, OFFBOARD rules, failsafes, parameters, land detector).
- ``world``: the lockstep ``World(scenario, seed).step(dt_s)`` (and the external-autopilot mode).
- ``mavlink_px4``: the MAVLink endpoint (pymavlink, UDP) that MAVSDK 4 flies unchanged.
- ``camera_server``: camera model over ``render`` and the TCP frame stream.
- ``server``: the real-time loop (``companion-sitl run``), control channel, external follower.
"""

import os as _os

# Single-threaded BLAS/OpenMP unless the environment says otherwise (small matrices only; see companion/__init__.py).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")
