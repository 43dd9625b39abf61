"""Depth-averaged simulation of a granular release on a rough incline.

Pouliquen & Forterre (2002) friction law; a Godunov/HLL finite-volume scheme
(:mod:`sim.godunov`) and a Lagrangian element scheme (:mod:`sim.lagrange`).
"""

import moire as _moire  # noqa: F401  (sets a writable NUMBA_CACHE_DIR before numba loads)
