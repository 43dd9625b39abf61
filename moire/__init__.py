"""Fringe-projection measurement of granular thickness fields.

The package also owns the thickness-movie container (:mod:`moire.movie`) that
the simulator and the comparison stage read and write, and the command line
(:mod:`moire.cli`).
"""

import os as _os
import tempfile as _tempfile

__version__ = "0.1.0"


def _ensure_numba_cache_dir() -> None:
    """Point Numba's on-disk cache somewhere writable.

    ``cache=True`` kernels write next to their source by default; where the
    installed package is read-only (system site-packages, containers) Numba
    would fall back silently or warn. Respect a user's NUMBA_CACHE_DIR.
    """
    if "NUMBA_CACHE_DIR" in _os.environ:
        return
    here = _os.path.dirname(_os.path.abspath(__file__))
    if _os.access(here, _os.W_OK):
        return
    base = _os.environ.get("XDG_CACHE_HOME") or _os.path.join(_os.path.expanduser("~"), ".cache")
    if not _os.access(_os.path.dirname(base) if not _os.path.isdir(base) else base, _os.W_OK):
        base = _tempfile.gettempdir()
    _os.environ["NUMBA_CACHE_DIR"] = _os.path.join(base, "moire-numba")


_ensure_numba_cache_dir()
