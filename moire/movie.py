"""The thickness movie: h(x, y, t) on a regular grid, and its HDF5 file.

Both producers (fringe analysis and simulation) write this container and the
comparison stage reads only this. The file layout is the contract of
``DESIGN.md``:

=========================  ============================  =====  ==================================
dataset                    type, shape                   units  notes
=========================  ============================  =====  ==================================
``thickness``              float32 ``[time, y, x]``      m      NaN where not measured
``time``                   float64 ``[time]``            s      0 at release
``x``, ``y``               float64                       m      plane coordinates, dimension scales
``valid``                  uint8 ``[time, y, x]``        1      experiments: 1 where phase trusted
``velocity_x``/``_y``      float32 ``[time, y, x]``      m/s    simulations
=========================  ============================  =====  ==================================

Extra per-frame fields (for instance the mass outline estimated inside
shadows) may be added with their own units. Root attributes: ``kind``,
``angle_deg``, ``software_version``, ``parameters`` (JSON), ``complete``, plus
any figures a producer attaches (deposit length, ...).

Files are written frame by frame under a temporary name, one frame per chunk,
gzip + shuffle, along a resizable time axis; the temporary file is renamed to
the requested name only when complete. The file opens with
``xarray.open_dataset(path, engine="h5netcdf")``.

This module imports nothing of the project, so that every other package can
depend on it.
"""

from __future__ import annotations

import json
import math
import os
import queue
import threading
import tomllib
import zlib
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import h5py
import numpy as np

__all__ = [
    "InputError",
    "read_toml",
    "ThicknessMovie",
    "MovieWriter",
    "FIELD_SPECS",
    "read_movie",
    "write_movie",
    "movie_info",
    "deposit_figures",
    "deposit_region",
    "json_ready",
    "DEFAULT_CONTOUR_M",
    "MAX_THICKNESS_M",
    "thickness_limit_m",
]

SOFTWARE_VERSION = "0.1.0"

#: gzip level for frames. Level 1 keeps most of the gain of higher levels on
#: noisy float32 frames at a fraction of the cost (benchmarks/movie_io.py).
DEFAULT_GZIP_LEVEL = 1

try:  # Intel's ISA-L deflate (python-isal): the same zlib stream, about 9x faster than zlib at level 1
    from isal import isal_zlib as _fast_deflate
except ImportError:  # pragma: no cover - isal is a dependency; stdlib zlib still writes the same format
    _fast_deflate = None
#: Compressing levels ISA-L has (1-3); level 0 and higher levels go to the standard library's zlib.
_FAST_LEVELS = range(1, 4)


class InputError(ValueError):
    """Bad input from the user: a one-line reason, exit status 2 on the CLI.

    Raised by every package for missing or corrupt files, wrong shapes and
    impossible parameters. Lives here because this module is the one piece all
    packages may import.
    """


def read_toml(path: str | os.PathLike) -> tuple[dict, str]:
    """Parse a TOML file (a scene, a sweep, batch options).

    Parameters
    ----------
    path : path-like

    Returns
    -------
    (dict, str)
        The parsed table and the file's text (a UTF-8 byte-order mark, which Windows editors
        write, removed).

    Raises
    ------
    InputError
        Not valid TOML or not UTF-8 text, with the parser's first line.
    """
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
        return tomllib.loads(text), text
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a valid TOML file: {str(exc).splitlines()[0]}") from None


#: No granular layer in a laboratory is thicker than this (m): the friction law's L is 0.65 mm,
#: the paper's largest cap 4 cm high, and a thickness written in mm and read as m reaches it
#: from 1 mm up.
MAX_THICKNESS_M = 1.0
#: ... nor thicker than this share of its plane's longer side: a layer as thick as half its
#: plane is long is no shallow (depth-averaged) layer. A cap never reaches it: its height is at
#: most its footprint's radius.
MAX_THICKNESS_EXTENT_SHARE = 0.5


def thickness_limit_m(extent_m: float | None) -> float:
    """Largest thickness (m) a layer on a plane whose longer side is ``extent_m`` (m) can have.

    ``min(MAX_THICKNESS_M, MAX_THICKNESS_EXTENT_SHARE * extent_m)``; MAX_THICKNESS_M when the
    plane is unbounded (``None``: a periodic domain is one period of a layer). A larger value is
    a unit slip (mm read as m), which scenes and movie readers refuse.
    """
    if extent_m is None:
        return MAX_THICKNESS_M
    return min(MAX_THICKNESS_M, MAX_THICKNESS_EXTENT_SHARE * extent_m)


def check_output_file(path: str | os.PathLike, inputs: Sequence[str | os.PathLike] = ()) -> Path:
    """The path of an output file to be written, checked before any work starts.

    Raises :class:`InputError` when its folder does not exist, the path is a folder (the
    final rename onto it would fail after the whole run) or it is one of ``inputs`` (the
    rename would replace that file).
    """
    p = Path(path)
    if p.is_dir():
        raise InputError(f"output path is a folder, not a file: {p}")
    parent = p.absolute().parent
    if not parent.is_dir():
        raise InputError(f"output folder does not exist: {parent}")
    if p.exists() and any(q and Path(q).exists() and p.samefile(q) for q in inputs):
        raise InputError(f"the output {p} is one of the inputs: give another -o")
    return p


@dataclass(frozen=True)
class FieldSpec:
    dtype: str
    units: str
    long_name: str


#: The per-frame datasets the contract knows. Others may be added through
#: ``MovieWriter(extra_fields=...)``.
FIELD_SPECS: dict[str, FieldSpec] = {
    "thickness": FieldSpec("float32", "m", "thickness normal to the plane"),
    "valid": FieldSpec("uint8", "1", "1 where the measured phase was trusted"),
    "velocity_x": FieldSpec("float32", "m/s", "depth-averaged velocity downslope"),
    "velocity_y": FieldSpec("float32", "m/s", "depth-averaged velocity across the slope"),
    "outline": FieldSpec("uint8", "1", "1 inside the mass outline estimated from intensity (shadows included)"),
}

_KINDS = ("experiment", "simulation")


@dataclass
class ThicknessMovie:
    """A thickness movie held in memory.

    Parameters
    ----------
    thickness : ndarray, float32, shape (nt, ny, nx)
        Thickness normal to the plane in m; NaN where not measured.
    time : ndarray, shape (nt,)
        Time in s, 0 at release.
    x, y : ndarray, shape (nx,), (ny,)
        Plane coordinates of cell centres / pixels in m (x downslope).
    kind : {"experiment", "simulation"}
    angle_deg : float
        Plane inclination in degrees.
    parameters : dict
        The calibration or the resolved scene; stored as JSON.
    fields : dict of str -> ndarray (nt, ny, nx)
        Optional per-frame fields: ``valid``, ``velocity_x``, ``velocity_y``,
        ``outline``, or others registered in ``field_specs``.
    attrs : dict
        Extra root attributes (numbers or strings), e.g. deposit figures.
    """

    thickness: np.ndarray
    time: np.ndarray
    x: np.ndarray
    y: np.ndarray
    kind: str
    angle_deg: float
    parameters: dict = field(default_factory=dict)
    fields: dict = field(default_factory=dict)
    attrs: dict = field(default_factory=dict)
    field_specs: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.thickness = np.asarray(self.thickness, dtype=np.float32)
        self.time = np.asarray(self.time, dtype=np.float64)
        self.x = np.asarray(self.x, dtype=np.float64)
        self.y = np.asarray(self.y, dtype=np.float64)
        if self.thickness.ndim != 3:
            raise InputError(f"thickness must be [time, y, x], got shape {self.thickness.shape}")
        nt, ny, nx = self.thickness.shape
        if self.time.shape != (nt,) or self.y.shape != (ny,) or self.x.shape != (nx,):
            raise InputError(
                f"coordinates do not match thickness {self.thickness.shape}: "
                f"time {self.time.shape}, y {self.y.shape}, x {self.x.shape}"
            )
        if self.kind not in _KINDS:
            raise InputError(f"kind must be one of {_KINDS}, got {self.kind!r}")
        for name, arr in self.fields.items():
            if np.shape(arr) != self.thickness.shape:
                raise InputError(f"field {name!r} has shape {np.shape(arr)}, expected {self.thickness.shape}")

    # convenience -----------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int, int]:
        return self.thickness.shape

    @property
    def dx(self) -> float:
        """Grid spacing along x in m (assumes a regular grid)."""
        return float(self.x[1] - self.x[0]) if self.x.size > 1 else float("nan")

    @property
    def dy(self) -> float:
        return float(self.y[1] - self.y[0]) if self.y.size > 1 else float("nan")

    @property
    def valid(self) -> np.ndarray:
        """Boolean mask of trusted values (finite thickness and ``valid`` if present)."""
        ok = np.isfinite(self.thickness)
        if "valid" in self.fields:
            ok &= np.asarray(self.fields["valid"]).astype(bool)
        return ok

    def frame(self, index: int) -> np.ndarray:
        return self.thickness[index]

    def save(self, path: str | os.PathLike, **writer_kw: Any) -> Path:
        return write_movie(self, path, **writer_kw)


#: Contour that outlines a deposit (DESIGN.md, "Figures of a deposit"), m.
DEFAULT_CONTOUR_M = 0.5e-3

#: Smallest part of a deposit (fraction of the area above the contour, and cells) that counts.
DEPOSIT_MIN_REGION_FRACTION = 0.01
DEPOSIT_MIN_REGION_CELLS = 4


def deposit_figures(
    thickness: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    *,
    contour_m: float = DEFAULT_CONTOUR_M,
    time_to_rest_s: float | None = None,
) -> dict:
    """Figures of a thickness field, as the contract defines them.

    The deposit is where ``h > contour_m``, without its small islands: the
    connected regions (8-connectivity) that hold at least
    ``DEPOSIT_MIN_REGION_FRACTION`` of that area (and ``DEPOSIT_MIN_REGION_CELLS``
    cells), so that isolated noisy pixels of a measurement do not stretch it
    while a deposit in two parts is measured whole (the largest region alone
    was taken before: two separate cones gave a runout of 0.025 m for 0.325,
    QA). Extents are measured between outer cell edges.

    Parameters
    ----------
    thickness : ndarray (ny, nx)
        Thickness in m; NaN where not measured (ignored).
    x, y : ndarray
        Cell-centre coordinates in m (regular grid).
    contour_m : float
        Thickness that outlines the deposit, m.
    time_to_rest_s : float, optional
        Passed through (NaN when not known).

    Returns
    -------
    dict
        ``deposit_length_m``, ``deposit_width_m`` (extent along x, y),
        ``runout_m`` (furthest downslope edge), ``rear_m``, ``max_thickness_m``,
        ``volume_m3`` (of the whole field), ``time_to_rest_s``. Extents are NaN
        when no cell exceeds the contour. A grid of one row (or column) has square
        cells of the other axis's spacing.
    """
    h = np.asarray(thickness, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    dx = abs(float(x[1] - x[0])) if x.size > 1 else 0.0
    dy = abs(float(y[1] - y[0])) if y.size > 1 else 0.0
    # a strip of one row or column (a 1-D run): its cells are square like every other grid's
    # (QA: a one-row dam break reported volume 0 and width 0)
    dx, dy = (dx or dy), (dy or dx)
    finite = np.isfinite(h)
    out = {
        "max_thickness_m": float(np.max(h[finite])) if finite.any() else float("nan"),
        "volume_m3": float(np.sum(h[finite]) * dx * dy),
        "time_to_rest_s": float("nan") if time_to_rest_s is None else float(time_to_rest_s),
    }
    region = deposit_region(h, contour_m)
    if region is None:
        out.update(deposit_length_m=float("nan"), deposit_width_m=float("nan"),
                   runout_m=float("nan"), rear_m=float("nan"))
        return out
    cols = np.flatnonzero(region.any(axis=0))
    rows = np.flatnonzero(region.any(axis=1))
    x_lo, x_hi = sorted((x[cols[0]], x[cols[-1]]))
    y_lo, y_hi = sorted((y[rows[0]], y[rows[-1]]))
    out.update(
        deposit_length_m=float(x_hi - x_lo + dx),
        deposit_width_m=float(y_hi - y_lo + dy),
        runout_m=float(x_hi + dx / 2),
        rear_m=float(x_lo - dx / 2),
    )
    return out


def deposit_region(thickness: np.ndarray, contour_m: float = DEFAULT_CONTOUR_M) -> np.ndarray | None:
    """The cells of a deposit, as :func:`deposit_figures` measures it (None when no cell exceeds the contour).

    The connected regions (8-connectivity) of ``h > contour_m`` that hold at least
    ``DEPOSIT_MIN_REGION_FRACTION`` of that area and ``DEPOSIT_MIN_REGION_CELLS`` cells, and the
    largest always; NaN cells (not measured) are outside.
    """
    from scipy import ndimage

    h = np.asarray(thickness, dtype=np.float64)
    finite = np.isfinite(h)
    labels, n = ndimage.label(finite & (np.where(finite, h, 0.0) > contour_m), structure=np.ones((3, 3), dtype=bool))
    if n == 0:
        return None
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    keep = sizes >= max(DEPOSIT_MIN_REGION_CELLS, DEPOSIT_MIN_REGION_FRACTION * sizes.sum())
    keep[int(np.argmax(sizes))] = True  # the largest region always (a deposit of a few cells)
    return keep[labels]


def json_ready(obj: Any) -> Any:
    """``obj`` as strict JSON values, recursively: NaN/inf -> None, NumPy scalars and arrays ->
    Python numbers and lists, paths -> str; raises TypeError for anything else JSON cannot hold."""
    if isinstance(obj, dict):
        return {str(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.ndarray):
        return json_ready(obj.tolist())
    if isinstance(obj, Path):
        return str(obj)
    if obj is None or isinstance(obj, (str, int)):
        return obj
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _attr_value(value: Any) -> Any:
    if isinstance(value, (dict, list, tuple)):
        return json.dumps(json_ready(value), allow_nan=False)
    if value is None:
        return "null"
    if isinstance(value, (bool, np.bool_)):
        return np.uint8(value)
    return value


def encode_chunk(frame: np.ndarray, level: int) -> bytes:
    """Encode one frame as an HDF5 chunk filtered by shuffle then deflate.

    What HDF5's own shuffle + gzip filters store (a zlib stream of the
    shuffled bytes), so any HDF5 reader decodes it; done here because the
    compressors release the GIL while h5py's filter pipeline does not, so
    frames compress in parallel with the producer's next frame. Levels 1-3
    use ISA-L's deflate (python-isal), which on a noisy 2048^2 float32 frame
    took 24 ms against zlib's 219 ms at level 1, for a slightly smaller
    chunk; its streams decode with zlib like any other.
    """
    a = np.ascontiguousarray(frame)
    if a.itemsize > 1:  # shuffle: byte k of every element, then byte k+1, ...
        a = a.view(np.uint8).reshape(-1, a.itemsize).T
    data = np.ascontiguousarray(a).data
    if _fast_deflate is not None and level in _FAST_LEVELS:
        return _fast_deflate.compress(data, level)
    return zlib.compress(data, level)


class MovieWriter:
    """Write a thickness movie frame by frame.

    The file is created as ``<path>.partial`` and renamed to ``path`` by
    :meth:`close` once complete, so an interrupted run never leaves a file
    that looks finished. Used as a context manager: an exception inside the
    block removes the partial file (or, with ``keep_on_error=True``, keeps the
    frames written so far at ``path`` with root attribute ``complete = 0``).

    Parameters
    ----------
    path : path-like
        Final file name.
    x, y : ndarray
        Plane coordinates in m.
    kind : {"experiment", "simulation"}
    angle_deg : float
    parameters : dict
        Calibration or resolved scene, stored as a JSON string.
    fields : sequence of str
        Per-frame fields besides ``thickness`` (e.g. ``("valid",)`` or
        ``("velocity_x", "velocity_y")``).
    extra_specs : dict of str -> (dtype, units, long_name)
        Specifications of fields not in :data:`FIELD_SPECS`.
    gzip_level : int
        gzip compression level (with shuffle); 0 disables compression.
    background : bool
        Compress frames in worker threads and write them from a writer thread,
        so that the producer's next frame overlaps this one's compression.
    attrs : dict
        Extra root attributes.
    keep_on_error : bool
        Keep a partial movie (marked incomplete) when the block raises.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        x: np.ndarray,
        y: np.ndarray,
        *,
        kind: str,
        angle_deg: float,
        parameters: Mapping | None = None,
        fields: tuple[str, ...] | list[str] = (),
        extra_specs: Mapping[str, tuple[str, str, str]] | None = None,
        gzip_level: int = DEFAULT_GZIP_LEVEL,
        background: bool = False,
        attrs: Mapping | None = None,
        keep_on_error: bool = False,
    ) -> None:
        if kind not in _KINDS:
            raise InputError(f"kind must be one of {_KINDS}, got {kind!r}")
        self.path = Path(path)
        self.tmp_path = self.path.with_name(self.path.name + ".partial")
        self.keep_on_error = keep_on_error
        self._specs = dict(FIELD_SPECS)
        for name, spec in (extra_specs or {}).items():
            self._specs[name] = FieldSpec(*spec)
        self.field_names = ("thickness",) + tuple(f for f in fields if f != "thickness")
        for name in self.field_names:
            if name not in self._specs:
                raise InputError(f"unknown movie field {name!r}: give its spec in extra_specs")
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        self.ny, self.nx = y.size, x.size
        check_output_file(self.path)
        self.n_frames = 0
        self._closed = False
        self._error: BaseException | None = None
        self._level = int(gzip_level)
        self._file = h5py.File(self.tmp_path, "w")
        f = self._file
        f.attrs["kind"] = kind
        f.attrs["angle_deg"] = float(angle_deg)
        f.attrs["software_version"] = SOFTWARE_VERSION
        # strict JSON (NaN as null: a plate's undecided shadow width was written as NaN, QA)
        f.attrs["parameters"] = json.dumps(json_ready(dict(parameters or {})), allow_nan=False)
        f.attrs["complete"] = np.uint8(0)
        for key, value in (attrs or {}).items():
            f.attrs[key] = _attr_value(value)
        t = f.create_dataset("time", shape=(0,), maxshape=(None,), dtype="f8", chunks=(1024,))
        t.attrs["units"] = "s"
        t.attrs["long_name"] = "time since release"
        t.make_scale("time")
        for name, vals, long_name in (("y", y, "across-slope coordinate"), ("x", x, "downslope coordinate")):
            d = f.create_dataset(name, data=vals)
            d.attrs["units"] = "m"
            d.attrs["long_name"] = long_name
            d.make_scale(name)
        comp = dict(compression="gzip", compression_opts=int(gzip_level), shuffle=True) if gzip_level > 0 else {}
        for name in self.field_names:
            spec = self._specs[name]
            fill = np.float32(np.nan) if spec.dtype.startswith("float") else None
            d = f.create_dataset(
                name,
                shape=(0, self.ny, self.nx),
                maxshape=(None, self.ny, self.nx),
                dtype=spec.dtype,
                chunks=(1, self.ny, self.nx),
                fillvalue=fill,
                **comp,
            )
            d.attrs["units"] = spec.units
            d.attrs["long_name"] = spec.long_name
            d.dims[0].attach_scale(t)
            d.dims[1].attach_scale(f["y"])
            d.dims[2].attach_scale(f["x"])
        self._queue: queue.Queue | None = None
        self._thread: threading.Thread | None = None
        self._pool: ThreadPoolExecutor | None = None
        if background:
            # at most a few frames in flight: memory stays bounded whatever the movie length
            self._queue = queue.Queue(maxsize=3)
            self._pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="movie-gzip")
            self._thread = threading.Thread(target=self._drain, name="movie-writer", daemon=True)
            self._thread.start()

    # writing ----------------------------------------------------------------------
    def append(self, time: float, thickness: np.ndarray, **fields: np.ndarray) -> None:
        """Append one frame at ``time`` (s). Every declared field must be given."""
        if self._closed:
            raise RuntimeError("writer is closed")
        missing = set(self.field_names) - {"thickness"} - set(fields)
        unknown = set(fields) - set(self.field_names)
        if missing or unknown:
            raise ValueError(f"frame fields mismatch: missing {sorted(missing)}, unknown {sorted(unknown)}")
        frame = {"thickness": thickness, **fields}
        for name, arr in frame.items():
            if np.shape(arr) != (self.ny, self.nx):
                raise InputError(f"frame field {name!r} has shape {np.shape(arr)}, expected {(self.ny, self.nx)}")
        # copies in the declared dtype: the producer may reuse its buffers
        frame = {k: np.array(v, dtype=self._specs[k].dtype, order="C") for k, v in frame.items()}
        if self._queue is not None:
            if self._error is not None:
                raise RuntimeError("background writer failed") from self._error
            assert self._pool is not None
            if self._level > 0:
                frame = {k: self._pool.submit(encode_chunk, v, self._level) for k, v in frame.items()}
            self._queue.put((float(time), frame))
        else:
            if self._level > 0:
                frame = {k: encode_chunk(v, self._level) for k, v in frame.items()}
            self._write(float(time), frame)

    def _write(self, time: float, frame: dict[str, np.ndarray | bytes | Future]) -> None:
        f = self._file
        i = self.n_frames
        f["time"].resize((i + 1,))
        f["time"][i] = time
        for name, data in frame.items():
            d = f[name]
            d.resize((i + 1, self.ny, self.nx))
            if isinstance(data, Future):
                data = data.result()
            if isinstance(data, bytes):
                d.id.write_direct_chunk((i, 0, 0), data, filter_mask=0)
            else:
                d[i] = data
        self.n_frames = i + 1

    def _drain(self) -> None:
        assert self._queue is not None
        while True:
            item = self._queue.get()
            if item is None:
                return
            if self._error is None:
                try:
                    self._write(*item)
                except BaseException as exc:  # reported on the next append / close
                    self._error = exc

    def set_attrs(self, **attrs: Any) -> None:
        """Set root attributes (e.g. deposit figures once known)."""
        self._flush()
        for key, value in attrs.items():
            self._file.attrs[key] = _attr_value(value)

    def _flush(self) -> None:
        if self._thread is not None and self._thread.is_alive():
            assert self._queue is not None
            self._queue.put(None)
            self._thread.join()
            self._thread = None
            self._queue = None
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        if self._error is not None:
            raise RuntimeError("background writer failed") from self._error

    # finishing --------------------------------------------------------------------
    def close(self) -> Path:
        """Finish the file: mark it complete and rename it to its final name."""
        if self._closed:
            return self.path
        self._flush()
        self._file.attrs["complete"] = np.uint8(1)
        self._file.close()
        self._closed = True
        os.replace(self.tmp_path, self.path)
        return self.path

    def abort(self, reason: str = "", keep: bool | None = None) -> Path | None:
        """Stop writing after a failure.

        With ``keep`` (default: the writer's ``keep_on_error``) the frames
        written so far are kept at the final name, marked ``complete = 0``
        with an ``error`` attribute; otherwise the partial file is removed.
        """
        if self._closed:
            return None
        keep = self.keep_on_error if keep is None else keep
        try:
            self._flush()
        except RuntimeError:
            pass
        try:
            if keep:
                self._file.attrs["complete"] = np.uint8(0)
                self._file.attrs["error"] = reason
            self._file.close()
        finally:
            self._closed = True
        if keep:
            os.replace(self.tmp_path, self.path)
            return self.path
        self.tmp_path.unlink(missing_ok=True)
        return None

    def __enter__(self) -> "MovieWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort(f"{exc_type.__name__}: {exc}")


def write_movie(movie: ThicknessMovie, path: str | os.PathLike, **writer_kw: Any) -> Path:
    """Write a whole in-memory movie; see :class:`MovieWriter` for options."""
    specs = {k: (v.dtype, v.units, v.long_name) for k, v in movie.field_specs.items()}
    with MovieWriter(
        path,
        movie.x,
        movie.y,
        kind=movie.kind,
        angle_deg=movie.angle_deg,
        parameters=movie.parameters,
        fields=tuple(movie.fields),
        extra_specs=specs or None,
        attrs=movie.attrs,
        **writer_kw,
    ) as w:
        for i, t in enumerate(movie.time):
            w.append(t, movie.thickness[i], **{k: v[i] for k, v in movie.fields.items()})
    return Path(path)


def _open(path: str | os.PathLike) -> h5py.File:
    p = Path(path)
    if not p.exists():
        raise InputError(f"no such file: {p}")
    try:
        f = h5py.File(p, "r")
    except OSError as exc:
        raise InputError(f"not an HDF5 file (or corrupt): {p}") from exc
    if "thickness" not in f or "time" not in f or "x" not in f or "y" not in f:
        f.close()
        raise InputError(f"not a thickness movie (needs thickness, time, x, y): {p}")
    return f


#: Units a file may give its datasets, as factors to SI (QA qa9 F4: a thickness in mm read as m).
_LENGTH_UNITS = {"m": 1.0, "meter": 1.0, "metre": 1.0, "meters": 1.0, "metres": 1.0,
                 "cm": 1e-2, "mm": 1e-3, "um": 1e-6, "\u00b5m": 1e-6, "\u03bcm": 1e-6, "micron": 1e-6,
                 "microns": 1e-6, "micrometer": 1e-6, "micrometre": 1e-6, "micrometers": 1e-6,
                 "micrometres": 1e-6, "centimeter": 1e-2, "centimetre": 1e-2, "centimeters": 1e-2,
                 "centimetres": 1e-2, "millimeter": 1e-3, "millimetre": 1e-3, "millimeters": 1e-3,
                 "millimetres": 1e-3}  # spelled out (UDUNITS' names; QA qa11: "millimetre" was refused)
_TIME_UNITS = {"s": 1.0, "sec": 1.0, "second": 1.0, "seconds": 1.0, "ms": 1e-3, "millisecond": 1e-3,
               "milliseconds": 1e-3}
_VELOCITY_UNITS = {"m/s": 1.0, "m s-1": 1.0, "m.s-1": 1.0, "cm/s": 1e-2, "mm/s": 1e-3}
_DATASET_UNITS = {"thickness": (_LENGTH_UNITS, "length", "m, cm, mm, um"), "x": (_LENGTH_UNITS, "length", "m, cm, mm, um"),
                  "y": (_LENGTH_UNITS, "length", "m, cm, mm, um"), "time": (_TIME_UNITS, "time", "s, ms"),
                  "velocity_x": (_VELOCITY_UNITS, "velocity", "m/s, cm/s, mm/s"),
                  "velocity_y": (_VELOCITY_UNITS, "velocity", "m/s, cm/s, mm/s")}


def _to_si(d: Any, name: str, path: str | os.PathLike) -> float:
    """Factor that turns dataset ``name``'s values into SI units from its ``units`` attribute (1 when it
    has none: the contract's units); InputError for units this reader does not know."""
    table, what, known = _DATASET_UNITS[name]
    u = _decode_attr(d.attrs.get("units")) if "units" in d.attrs else None
    packed = _packing_factor(d, name, path)
    if u is None:
        return packed
    key = u.strip().lower() if isinstance(u, str) else None
    if key not in table:
        raise InputError(f"{name} has units {u!r}, not a {what} unit this reader converts ({known}): {path}")
    return table[key] * packed


def _packing_factor(d: Any, name: str, path: str | os.PathLike) -> float:
    """The CF ``scale_factor`` of dataset ``name`` (1 when it has none): a thickness stored packed as
    integers (xarray's ``encoding={"dtype": "int16", "scale_factor": ...}``) is ``stored * scale_factor``,
    its ``_FillValue`` compared before unpacking (QA qa11 F5: 1e-5 m steps read as 2210 m, refused as
    "in mm?"). InputError for a nonzero ``add_offset``, or packing of a dataset other than the thickness
    and the coordinates."""
    keys = [k for k in ("scale_factor", "add_offset") if k in d.attrs]
    if not keys:
        return 1.0
    try:
        scale = float(_decode_attr(d.attrs["scale_factor"])) if "scale_factor" in d.attrs else 1.0
        offset = float(_decode_attr(d.attrs["add_offset"])) if "add_offset" in d.attrs else 0.0
    except (TypeError, ValueError):
        raise InputError(f"{name} is packed (CF {' and '.join(keys)}) with values that are not one number "
                         f"each: {path}") from None
    if name not in ("thickness", "time", "x", "y") or offset != 0.0 or not (math.isfinite(scale) and scale != 0.0):
        raise InputError(f"{name} is packed (CF scale_factor {scale:g}, add_offset {offset:g}): this reader unpacks "
                         f"only a thickness or coordinate with a finite nonzero scale_factor and add_offset 0; "
                         f"store it unpacked (float32, m): {path}")
    return scale


def _fill_values(d: h5py.Dataset) -> list[float]:
    """The values dataset ``d`` declares as "not measured": its ``_FillValue`` and ``missing_value``
    attributes (the netCDF/CF way, which xarray honours), NaN ones dropped (NaN is the contract's own)."""
    out = []
    for key in ("_FillValue", "missing_value"):
        if key in d.attrs:
            for v in np.ravel(np.asarray(d.attrs[key], dtype=np.float64)):
                if np.isfinite(v):
                    out.append(float(v))
    return out


def _unmeasured_to_nan(h: np.ndarray, fills: list[float]) -> np.ndarray:
    """``h`` with the samples equal to a declared fill value set to NaN (in place; ``h`` is float32)."""
    for v in fills:
        h[h == np.float32(v)] = np.nan
    return h


def _dataset(f: h5py.File, name: str, path: str | os.PathLike) -> h5py.Dataset:
    """``f[name]``, refused (InputError) when it is not a dataset (a group, a link to nothing)."""
    try:
        d = f[name]
    except (KeyError, OSError) as exc:
        raise InputError(f"corrupt thickness movie: {path} ({name}: {exc})") from None
    if not isinstance(d, h5py.Dataset):
        raise InputError(f"not a thickness movie ({name} is a {type(d).__name__.lower()}, not a dataset): {path}")
    return d


def _complete(value: Any, path: str | os.PathLike) -> bool:
    """The root attribute ``complete`` (1 or 0, as the writer stores it; true/false accepted)."""
    v = _decode_attr(value)
    if isinstance(v, str):
        v = {"1": 1, "0": 0, "true": 1, "false": 0}.get(v.strip().lower(), v)
    if isinstance(v, (bool, int, float)) and v in (0, 1):
        return bool(v)
    raise InputError(f"root attribute complete = {v!r} is not 1 or 0: {path}")


def _decode_attr(value: Any) -> Any:
    """An HDF5 attribute as a Python value: bytes decoded, NumPy scalars and 1-element arrays as their
    value (netCDF tools, h5netcdf under xarray among them, store a number as a 1-element array:
    ``angle_deg = array([23.])`` was refused as missing, QA qa11 F5)."""
    if isinstance(value, np.ndarray) and value.size == 1:
        value = value.reshape(()).item()
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bytes):
        value = value.decode()
    return value


def movie_info(path: str | os.PathLike) -> dict:
    """Root attributes and shape of a movie file, without reading frames."""
    with _open(path) as f:
        info = {k: _decode_attr(v) for k, v in f.attrs.items()}
        info["shape"] = tuple(_dataset(f, "thickness", path).shape)
        info["fields"] = [k for k in f if k not in ("time", "x", "y")]
    if isinstance(info.get("parameters"), str):
        try:
            info["parameters"] = json.loads(info["parameters"])
        except json.JSONDecodeError:
            pass
    return info


def read_movie(
    path: str | os.PathLike,
    *,
    frames: slice | list[int] | None = None,
    allow_incomplete: bool = False,
) -> ThicknessMovie:
    """Read a thickness movie file.

    Parameters
    ----------
    path : path-like
    frames : slice or list of int, optional
        Subset of frames to read (all by default).
    allow_incomplete : bool
        Accept a file marked ``complete = 0`` (a run that stopped early).

    Returns
    -------
    ThicknessMovie
        In SI units: ``thickness``, ``x``, ``y`` (m), ``time`` (s) and the velocities (m/s) are
        converted from their datasets' ``units`` attribute (m, cm, mm, um; s, ms; m/s, cm/s, mm/s;
        a dataset without one is taken to be in the contract's units). Thickness samples equal
        to the dataset's ``_FillValue`` or ``missing_value`` attribute are NaN (not measured).

    Raises
    ------
    InputError
        Missing, corrupt, not a thickness movie (a required name that is not a dataset), empty,
        incomplete (``complete`` 0; a value other than 1 or 0 is refused), units it does not know,
        or a thickness no layer on its plane can have, above or below 0 (:func:`thickness_limit_m`:
        mm stored as m, or an undeclared fill value such as -9999).
    """
    with _open(path) as f:
        attrs = {k: _decode_attr(v) for k, v in f.attrs.items()}
        if not allow_incomplete and not _complete(attrs.get("complete", 1), path):
            raise InputError(f"movie is incomplete ({attrs.get('error', 'run did not finish')}): {path}")
        kind = attrs.pop("kind", None)
        if kind not in _KINDS:
            raise InputError(f"not a thickness movie (root attribute kind={kind!r}): {path}")
        try:
            angle = float(attrs.pop("angle_deg"))
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"thickness movie without angle_deg: {path}") from exc
        params = attrs.pop("parameters", "{}")
        try:
            params = json.loads(params) if isinstance(params, str) else {}
        except json.JSONDecodeError:
            params = {}
        sel = slice(None) if frames is None else frames
        main = {k: _dataset(f, k, path) for k in ("time", "thickness", "x", "y")}
        # the datasets' own units, converted to SI (the contract's m and s)
        scale = {k: _to_si(d, k, path) for k, d in main.items()}
        try:
            time = np.asarray(main["time"][sel], dtype=np.float64)
            thickness = _unmeasured_to_nan(np.array(main["thickness"][sel], dtype=np.float32),
                                           _fill_values(main["thickness"]))
            x = np.asarray(main["x"][()], dtype=np.float64)
            y = np.asarray(main["y"][()], dtype=np.float64)
            fields = {}
            specs = {}
            grid_shape = tuple(main["thickness"].shape)
            for name, d in f.items():
                if name in ("time", "x", "y", "thickness") or not isinstance(d, h5py.Dataset):
                    continue
                if name == "valid" and tuple(d.shape) == grid_shape[1:]:
                    # one mask for the whole movie (a camera's dust, a bolt): it holds in every frame
                    fields[name] = np.broadcast_to(np.asarray(d[()]), thickness.shape).copy()
                    continue
                if name not in FIELD_SPECS and tuple(d.shape) != grid_shape:
                    continue  # another tool's data beside the movie (the raw camera frames): not a field of it
                if d.ndim != 3:
                    if name in FIELD_SPECS:
                        raise InputError(f"field {name!r} has shape {tuple(d.shape)}, expected {grid_shape} "
                                         f"[time, y, x]{' or [y, x]' if name == 'valid' else ''}: {path}")
                    continue
                fields[name] = np.asarray(d[sel])
                if name in _DATASET_UNITS:
                    k = _to_si(d, name, path)
                    if k != 1.0:
                        fields[name] = (fields[name] * k).astype(fields[name].dtype)
                if name not in FIELD_SPECS:
                    specs[name] = FieldSpec(
                        str(d.dtype), _decode_attr(d.attrs.get("units", "1")), _decode_attr(d.attrs.get("long_name", name))
                    )
        except (OSError, KeyError, TypeError, ValueError) as exc:
            raise InputError(f"corrupt thickness movie: {path} ({exc})") from exc
    for k, v in (("time", time), ("x", x), ("y", y)):
        if v.ndim != 1:  # 2-D (meshgrid) coordinates gave a traceback below (QA qa11 F8)
            raise InputError(f"{k} must be a 1-D coordinate dataset, got shape {tuple(v.shape)}: {path}")
        if scale[k] != 1.0:
            v *= scale[k]
    if scale["thickness"] != 1.0:
        thickness *= np.float32(scale["thickness"])
    if thickness.shape[0] == 0:
        raise InputError(f"empty thickness movie (no frames): {path}")
    num = params.get("numerics") if isinstance(params, dict) else None
    periodic = isinstance(num, dict) and "periodic" in (num.get("boundary_x"), num.get("boundary_y"))
    _refuse_implausible_thickness(thickness, fields.get("valid"), x, y, path, periodic)
    return ThicknessMovie(
        thickness=thickness, time=time, x=x, y=y, kind=kind, angle_deg=angle,
        parameters=params, fields=fields, attrs=attrs, field_specs=specs,
    )


def _refuse_implausible_thickness(thickness: np.ndarray, valid: np.ndarray | None, x: np.ndarray, y: np.ndarray,
                                  path, periodic: bool) -> None:
    """InputError when a movie's |thickness| (m, after its units) exceeds :func:`thickness_limit_m` of its field.

    The field's longer side counts its pixels whole (n times the spacing; unbounded for a model
    run with a periodic boundary, as its scene was checked). A thickness stored in mm under
    ``units = "m"`` (or with no units) is 1000 times too large and lands here instead of in
    every figure downstream. Samples the movie's ``valid`` field marks untrusted (0) are not
    looked at: every reader leaves them out.
    """
    finite = np.isfinite(thickness)
    if valid is not None and valid.shape == thickness.shape:
        finite &= valid != 0
    top = float(np.max(thickness, initial=-np.inf, where=finite))
    bottom = float(np.min(thickness, initial=np.inf, where=finite))
    extents = [abs(float(c[-1] - c[0])) * c.size / (c.size - 1) for c in (x, y) if c.size > 1]
    extent = max(extents) if extents and not periodic else None
    limit = thickness_limit_m(extent)
    if bottom < -limit:
        # a measurement's error below the plane is at most what a layer could be above it; a value
        # beyond that is a fill value standing for "not measured" (-9999, -1), not a thickness
        raise InputError(f"thickness movie {path} holds a thickness of {bottom:.5g} m, below -{limit:.3g} m: "
                         f"a fill value for unmeasured pixels? store them as NaN, or declare the value in the "
                         f"thickness dataset's _FillValue attribute")
    if top > limit:
        side = f", half its field's longer side of {extent:.3g} m" if extent is not None and limit < MAX_THICKNESS_M else ""
        raise InputError(f"thickness movie {path} holds a thickness of {top:.3g} m, more than a granular layer on "
                         f"its plane can have (at most {limit:.3g} m{side}): is it in mm? the thickness dataset's "
                         f"units attribute must say so (m, cm, mm, um)")


def iter_frames(path: str | os.PathLike) -> Iterator[tuple[float, np.ndarray]]:
    """Yield ``(time, thickness)`` frame by frame without loading the movie."""
    with _open(path) as f:
        d_t, d_h = _dataset(f, "time", path), _dataset(f, "thickness", path)
        kt, kh = _to_si(d_t, "time", path), np.float32(_to_si(d_h, "thickness", path))
        fills = _fill_values(d_h)
        times = d_t[()]
        for i, t in enumerate(times):
            h = _unmeasured_to_nan(np.array(d_h[i], dtype=np.float32), fills)
            yield float(t) * kt, (h * kh if kh != 1 else h)
