"""Fringe-projection measurement of granular thickness fields.

The package also owns the thickness-movie container (:mod:`moire.movie`) that
the simulator and the comparison stage read and write, and the command line
(:mod:`moire.cli`).
"""

import os as _os
import tempfile as _tempfile

__version__ = "0.1.0"


def numba_cache_dir(package_dir: str, environ, writable=None) -> str | None:
    """Where Numba should cache compiled kernels, or None to keep its default.

    ``cache=True`` kernels write next to their source by default; where the
    installed package is read-only (system site-packages, containers) Numba
    cannot, so the cache goes to ``$XDG_CACHE_HOME/moire-numba`` (or
    ``~/.cache/moire-numba``, or the temporary folder). A user's own
    ``NUMBA_CACHE_DIR`` always wins.
    """
    writable = writable or (lambda path: _os.access(path, _os.W_OK))
    if "NUMBA_CACHE_DIR" in environ or writable(package_dir):
        return None
    home = environ.get("HOME") or _os.path.expanduser("~")
    base = environ.get("XDG_CACHE_HOME") or _os.path.join(home, ".cache")
    probe = base if _os.path.isdir(base) else _os.path.dirname(base)
    if not writable(probe):
        base = _tempfile.gettempdir()
    return _os.path.join(base, "moire-numba")


#: Spins (``pause`` loops, tens of microseconds here) an idle GNU OpenMP thread waits for work
#: before it sleeps: see :func:`openmp_wait_defaults`.
OMP_SPIN_COUNT = 2000


def openmp_wait_defaults(environ) -> dict:
    """Environment defaults for how idle OpenMP threads wait (Numba's "omp" threading layer).

    GNU OpenMP lets an idle thread spin for 300 000 ``pause`` loops before it sleeps: where
    the other core is busy (a shared machine), the spinning thread takes the core its partner
    needs, and a 2-thread step of a 256^2 grid ran at half the 1-thread rate. Sleeping at
    once (``OMP_WAIT_POLICY=passive``) costs a wake-up of about 60 us per parallel launch on
    this kind of virtual machine, 12 % of a 256^2 step on 2 cores. A short spin keeps most of
    both: ``benchmarks/omp_spin.py`` measures the trade-off. A user's own
    ``OMP_WAIT_POLICY`` or ``GOMP_SPINCOUNT`` always wins. Returns the variables to set; they
    act only if set before the OpenMP runtime starts (the first parallel launch), hence here.
    """
    if "OMP_WAIT_POLICY" in environ or "GOMP_SPINCOUNT" in environ:
        return {}
    return {"GOMP_SPINCOUNT": str(OMP_SPIN_COUNT)}


_os.environ.update(openmp_wait_defaults(_os.environ))

_cache = numba_cache_dir(_os.path.dirname(_os.path.abspath(__file__)), _os.environ)
if _cache is not None:
    _os.environ["NUMBA_CACHE_DIR"] = _cache
del _cache
