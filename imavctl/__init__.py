"""imavctl: decentralized quadrotor swarm missions (IMAV 2013 re-implementation)."""

import os as _os

# Every matrix in imavctl is small (EKF states of 6-150); multi-threaded BLAS only adds
# contention: measured 109 ms vs 1.8 ms for a 150-state EKF update on a busy 2-core machine.
# Parallelism comes from processes (sweep --jobs, one process per agent in `run`). Set before
# numpy is imported; a user's explicit setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

__version__ = "0.1.0"  # the only place the version is written (pyproject reads it)
