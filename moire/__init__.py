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


_cache = numba_cache_dir(_os.path.dirname(_os.path.abspath(__file__)), _os.environ)
if _cache is not None:
    _os.environ["NUMBA_CACHE_DIR"] = _cache
del _cache
