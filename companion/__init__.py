"""Deck-landing companion daemon (MPC-NE after Gupta et al., RA-L 2022)."""

import os as _os

# Single-threaded BLAS/OpenMP unless the environment says otherwise.  Every matrix here is small (at most a few
# hundred by a few dozen) and a threaded BLAS on such products costs far more than it saves: AR(p) refits ran
# 25x slower with OpenBLAS's default threads on two busy cores (2.6 ms vs 0.1 ms per update on the buoy record),
# and the threads compete with the daemon's own (control loop, vision, forecaster).  This only takes effect if
# it runs before numpy is first imported, which is the case for the console scripts.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

__version__ = "0.1.0"
