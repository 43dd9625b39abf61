"""Batch measurement: ``moire process`` over many experiment folders on the sweep engine.

Layout (``moire batch ROOT... -o DIR``): every ROOT is an experiment folder
(it holds an ``experiment.toml``) or a folder of experiment folders::

    ROOT/
      experiment.toml          optional: defaults shared by every folder below
      23deg_medium/            one experiment per folder -> DIR/23deg_medium.h5
        experiment.toml        the options of ``moire process`` for this movie
        frames/                the camera frames (or a video file, see ``frames``)
        reference.png          the plane with the projected grid, no grains
        plate.png              the calibration plate (or geometry_mm)
      24deg_medium/
        ...

``experiment.toml`` holds the flags of ``moire process`` under their long
names with underscores (``pixel_size_mm = 0.5``, ``plate_roi = [x0, y0, x1,
y1]``, ``geometry_mm = [L, D]``, ``angle_deg = 23.0``, ...); ``frames``,
``reference`` and ``plate`` are paths relative to the file that names them.
Without ``frames``, the folder's ``frames/`` sub-folder or its only video
file is used. A folder's own file overrides ROOT's defaults.

Each experiment is one task on the engine of :mod:`moire.sweep` (Dask or
serial). A task runs ``python -m moire.cli process ...`` in a child process
with exactly those flags, so the batch measures exactly what ``moire process``
measures; its exit status and last line of standard error become the row's
``status`` and ``error``. ``DIR/results.csv`` and ``DIR/results.json`` hold a
row per experiment (frames written, the deposit figures of the last frame,
wall time). A finished experiment (complete movie, same options, same input
files) is skipped on a rerun.

Nothing but :mod:`moire.cli` imports this module; it never imports the CLI
(the child process runs it).
"""

from __future__ import annotations

import copy
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from moire.movie import InputError, read_toml
from moire.sweep import (
    FIGURE_KEYS,
    _figures_from_attrs,
    _jsonable,
    _one_line,
    _safe,
    _suggest,
    _write_json_atomic,
    check_output_folder,
    drive_tasks,
    write_csv,
)

__all__ = ["Experiment", "find_experiments", "run_experiment", "run_batch", "EXPERIMENT_FILE", "OPTION_KEYS"]

EXPERIMENT_FILE = "experiment.toml"
VIDEO_SUFFIXES = (".avi", ".mp4", ".mov", ".mkv", ".m4v", ".mj2", ".tif", ".tiff")

#: ``experiment.toml`` keys -> how they become ``moire process`` flags.
#: "path": a file relative to the toml; "paths": one or a list of those (flag repeated);
#: "box": a list joined by commas; "value": as text; "values": one or a list (flag repeated);
#: "flag": a boolean switch.
OPTION_KEYS: dict[str, str] = {
    "frames": "paths",
    "reference": "path",
    "reference_frame": "value",
    "reference_frames": "value",
    "plate": "paths",
    "plate_thickness_mm": "values",
    "plate_roi": "boxes",
    "projector_side": "value",
    "plate_cycles": "values",
    "geometry_mm": "box",
    "pixel_size_mm": "value",
    "roi": "box",
    "fps": "value",
    "angle_deg": "value",
    "origin_px": "box",
    "downslope": "value",
    "decimate": "value",
    "carrier": "box",
    "release_frame": "value",
    "release_threshold_mm": "value",
    "max_frequency_shift": "value",
    "bit_depth": "value",
    "no_defects": "flag",
}


@dataclass(frozen=True)
class Experiment:
    """One experiment folder, its options resolved.

    Parameters
    ----------
    index : int
    name : str
        Filesystem-safe stem of the output (the folder's name).
    folder : str
        Absolute path of the experiment folder.
    options : dict
        The merged ``experiment.toml`` options, paths made absolute.
    """

    index: int
    name: str
    folder: str
    options: dict = field(repr=False)

    def argv(self, output: str | os.PathLike) -> list[str]:
        """The ``moire process`` arguments of this experiment (after ``python -m moire.cli``)."""
        opts = self.options
        args = ["process", *[str(f) for f in _as_list(opts["frames"])]]
        for key, kind in OPTION_KEYS.items():
            if key == "frames" or key not in opts:
                continue
            flag = "--" + key.replace("_", "-")
            value = opts[key]
            if kind == "flag":
                if value:
                    args.append(flag)
            elif kind in ("paths", "values"):
                args += [f"{flag}={v}" for v in _as_list(value)]
            elif kind == "boxes":
                boxes = value if value and isinstance(value[0], list) else [value]
                args += [f"{flag}={','.join(_num_text(v) for v in b)}" for b in boxes]
            elif kind == "box":
                args.append(f"{flag}={','.join(_num_text(v) for v in _as_list(value))}")
            else:
                args.append(f"{flag}={_num_text(value)}")
        return args + ["--quiet", f"--output={output}"]


def _as_list(v: Any) -> list:
    return list(v) if isinstance(v, (list, tuple)) else [v]


def _num_text(v: Any) -> str:
    """A TOML value as command-line text (floats round-trip exactly)."""
    if isinstance(v, bool):
        raise InputError(f"expected a number or text, got {v!r}")
    return repr(v) if isinstance(v, float) else str(v)


def _read_options(path: Path) -> dict:
    data, _ = read_toml(path)
    for key, value in data.items():
        if key not in OPTION_KEYS:
            raise InputError(f"{path}: unknown key {key!r}{_suggest(key, OPTION_KEYS)}")
        kind = OPTION_KEYS[key]
        if kind == "flag" and not isinstance(value, bool):
            raise InputError(f"{path}: {key} must be true or false, got {value!r}")
        if kind in ("box", "boxes") and not isinstance(value, (list, str)):
            raise InputError(f"{path}: {key} must be a list of numbers, got {value!r}")
        if isinstance(value, Mapping):
            raise InputError(f"{path}: {key} must be a value, not a table")
    # paths are relative to the file that names them
    for key in ("frames", "reference", "plate"):
        if key in data:
            vals = [str((path.parent / v).resolve()) if isinstance(v, str) else v for v in _as_list(data[key])]
            bad = [v for v in vals if not isinstance(v, str)]
            if bad:
                raise InputError(f"{path}: {key} must be a path or a list of paths, got {bad[0]!r}")
            data[key] = vals if isinstance(data[key], list) else vals[0]
    return data


def _default_frames(folder: Path) -> str:
    if (folder / "frames").is_dir():
        return str((folder / "frames").resolve())
    videos = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in VIDEO_SUFFIXES)
    if len(videos) == 1:
        return str(videos[0].resolve())
    if not videos:
        raise InputError(f"{folder}: no frames: add a frames/ folder, a video file, or frames = ... in {EXPERIMENT_FILE}")
    raise InputError(f"{folder}: {len(videos)} video files; name one with frames = ... in {EXPERIMENT_FILE}")


def _experiment(folder: Path, defaults: Mapping, index: int) -> Experiment:
    opts = copy.deepcopy(dict(defaults))
    own = _read_options(folder / EXPERIMENT_FILE)
    if "plate" in own and "geometry_mm" in opts:  # a folder's calibration replaces the shared one
        opts.pop("geometry_mm")
    if "geometry_mm" in own:
        for k in ("plate", "plate_thickness_mm", "plate_roi"):
            opts.pop(k, None)
    opts.update(own)
    where = f"{folder / EXPERIMENT_FILE}"
    if "frames" not in opts:
        opts["frames"] = _default_frames(folder)
    refs = [k for k in ("reference", "reference_frame", "reference_frames") if k in opts]
    if len(refs) != 1:
        raise InputError(f"{where}: give exactly one of reference, reference_frame, reference_frames "
                         f"(got {', '.join(refs) or 'none'})")
    if ("plate" in opts) == ("geometry_mm" in opts):
        raise InputError(f"{where}: give one calibration: plate = \"plate.png\" or geometry_mm = [L, D]")
    if "pixel_size_mm" not in opts:
        raise InputError(f"{where}: pixel_size_mm is missing")
    for key in ("frames", "reference", "plate"):
        for p in _as_list(opts.get(key, [])):
            if not Path(p).exists():
                raise InputError(f"{where}: {key} not found: {p}")
    exp = Experiment(index=index, name=_safe(folder.name), folder=str(folder.resolve()), options=opts)
    try:
        # what `moire process` refuses at its start (the frames open, every value parses and lies in
        # range, plate lists match): refused before any run (QA: fps = -3, a 2-number roi, carrier =
        # "abc" were found only when the task ran, exit 1 after a whole batch)
        from moire.cli import check_process_argv

        check_process_argv(exp.argv(folder / f"{exp.name}.h5"))
    except InputError as exc:
        raise InputError(f"{where}: {str(exc).removeprefix('moire process: ')}") from None
    return exp


def find_experiments(roots: Sequence[str | os.PathLike]) -> list[Experiment]:
    """The experiment folders under ``roots``, validated (see the module's layout).

    Raises
    ------
    InputError
        A missing root, a root without experiment folders, an unknown key
        (with the near miss), missing files, two experiments with one name.
    """
    found: list[tuple[Path, dict]] = []
    for root in roots:
        r = Path(root)
        if not r.is_dir():
            raise InputError(f"not a folder: {r} (give experiment folders, or a folder that holds them)" if r.exists()
                             else f"no such experiment folder: {r}")
        subs = sorted(p for p in r.iterdir() if p.is_dir() and (p / EXPERIMENT_FILE).is_file())
        if subs:
            defaults = _read_options(r / EXPERIMENT_FILE) if (r / EXPERIMENT_FILE).is_file() else {}
            found += [(p, defaults) for p in subs]
        elif (r / EXPERIMENT_FILE).is_file():
            found.append((r, {}))
        else:
            raise InputError(f"{r}: no {EXPERIMENT_FILE} in it or in its sub-folders")
    exps = [_experiment(folder, defaults, i) for i, (folder, defaults) in enumerate(found)]
    names: dict[str, str] = {}
    for e in exps:
        if e.name in names:
            raise InputError(f"two experiments would write {e.name}.h5: {names[e.name]} and {e.folder}")
        names[e.name] = e.folder
    return exps


def _inputs_stamp(options: Mapping) -> list:
    """Size and modification time of every input file, to tell a finished run from a stale one."""
    stamp = []
    for key in ("frames", "reference", "plate"):
        for p in _as_list(options.get(key, [])):
            path = Path(p)
            files = sorted(q for q in path.iterdir() if q.is_file()) if path.is_dir() else [path]
            for q in files:
                st = q.stat()
                stamp.append([str(q), st.st_size, st.st_mtime_ns])
    return stamp


def _project_pythonpath() -> str:
    """PYTHONPATH for the child process: the folder holding this package, then the caller's."""
    here = str(Path(__file__).resolve().parents[1])
    rest = os.environ.get("PYTHONPATH", "")
    return os.pathsep.join([here, rest]) if rest else here


def run_experiment(task: Mapping) -> dict:
    """Measure one experiment with ``moire process`` in a child process; return its row.

    Parameters
    ----------
    task : mapping
        ``index``, ``name``, ``folder``, ``argv`` (the ``moire process``
        arguments), ``movie`` and ``sidecar`` (absolute paths), ``stamp``
        (see :func:`_inputs_stamp`), ``threads`` (Numba threads of the child).

    Returns
    -------
    dict
        ``status`` (``ok`` | ``failed``), ``error`` (the child's last line
        of standard error), ``wall_time_s``, ``n_frames``, ``figures`` (of
        the last frame), ``movie``, ``cached`` (False), ``worker``.
    """
    t0 = time.perf_counter()
    row: dict[str, Any] = {"index": task["index"], "name": task["name"], "folder": task["folder"],
                           "status": "failed", "error": "", "wall_time_s": float("nan"), "n_frames": 0,
                           "figures": {k: float("nan") for k in FIGURE_KEYS}, "movie": task["movie"],
                           "cached": False, "worker": f"{platform.node()}:{os.getpid()}"}
    env = dict(os.environ, PYTHONPATH=_project_pythonpath())
    if task.get("threads"):
        n = str(int(task["threads"]))
        env.update(NUMBA_NUM_THREADS=n, OMP_NUM_THREADS=n)
    try:
        proc = subprocess.run([sys.executable, "-m", "moire.cli", *task["argv"]], env=env,
                              capture_output=True, text=True)
        if proc.returncode != 0:
            lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
            last = lines[-1] if lines else f"exit status {proc.returncode}"
            row["error"] = last.removeprefix("moire: error: ").strip()
            row["bad_input"] = proc.returncode == 2  # moire process's status for bad input
        else:
            row.update(_movie_summary(Path(task["movie"])))
            row["status"] = "ok"
    except Exception as exc:  # recorded; the other experiments go on
        row["error"] = _one_line(exc)
    row["wall_time_s"] = time.perf_counter() - t0
    if row["status"] == "ok":
        _write_json_atomic(Path(task["sidecar"]), {"row": row, "argv": task["argv"], "stamp": task["stamp"]})
    return row


def _movie_summary(path: Path) -> dict:
    """Frames written and the deposit figures of a measured movie: its root attributes, which
    ``moire process`` takes from the last frame that shows fringes (lights switched off before
    the camera stopped left a dark last frame: QA qa11 F8); the last frame's own for a file
    without them."""
    import numpy as np

    from moire.movie import deposit_figures, movie_info, read_movie

    info = movie_info(path)
    n = int(info["shape"][0])
    if all(k in info for k in FIGURE_KEYS if k != "time_to_rest_s"):
        fig = _figures_from_attrs(info)  # as moire sweep reads a simulation's
    else:
        last = read_movie(path, frames=[n - 1])
        h = np.where(last.valid[0], last.thickness[0], np.nan)
        fig = deposit_figures(h, last.x, last.y)
    return {"n_frames": n, "figures": {k: fig.get(k, float("nan")) for k in FIGURE_KEYS},
            "angle_deg": float(info.get("angle_deg", float("nan")))}


def _cached(exp: Experiment, task: Mapping) -> dict | None:
    import json

    from moire.movie import movie_info

    side, movie = Path(task["sidecar"]), Path(task["movie"])
    if not side.is_file() or not movie.is_file():
        return None
    try:
        with open(side) as fh:
            doc = json.load(fh)
        if doc["argv"] != _jsonable(task["argv"]) or doc["stamp"] != _jsonable(task["stamp"]):
            return None
        if int(movie_info(movie).get("complete", 0)) != 1:
            return None
        row = dict(doc["row"])
    except (OSError, ValueError, KeyError, TypeError, InputError):
        return None
    row["figures"] = {k: (float("nan") if v is None else v) for k, v in row.get("figures", {}).items()}
    row.update(index=exp.index, cached=True, movie=str(movie))
    return row


_COLUMNS = ("case", "name", "folder", "status", "error", "wall_time_s", "cached", "n_frames", "angle_deg",
            *FIGURE_KEYS, "movie")


def _write_tables(exps: Sequence[Experiment], rows: Sequence[Mapping], out: Path) -> None:
    flat = []
    for e, r in zip(exps, rows):
        f = {"case": e.index, "name": e.name, "folder": e.folder, "status": r.get("status"),
             "error": r.get("error", ""), "wall_time_s": r.get("wall_time_s"), "cached": int(bool(r.get("cached"))),
             "n_frames": r.get("n_frames"), "angle_deg": r.get("angle_deg", e.options.get("angle_deg")),
             "movie": os.path.basename(str(r.get("movie", "")))}
        f.update(r.get("figures") or {})
        flat.append(f)
    write_csv(out / "results.csv", _COLUMNS, flat)
    _write_json_atomic(out / "results.json", {"batch": [e.folder for e in exps],
                                              "rows": [dict(f, options=e.options) for f, e in zip(flat, exps)]})


def run_batch(
    experiments: Sequence[Experiment],
    out_dir: str | os.PathLike,
    engine: Any,
    *,
    threads_per_task: int | None = 1,
    progress: bool = True,
) -> list[dict]:
    """Measure every experiment on an engine (see :func:`moire.sweep.open_engine`).

    Writes ``DIR/<name>.h5`` (a thickness movie each, by ``moire process``),
    ``DIR/<name>.json`` (the row, once finished) and ``DIR/results.csv`` /
    ``results.json``. Returns the rows in the experiments' order.
    """
    out = check_output_folder(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    engine.check_folder(out.resolve())
    out = out.resolve()
    rows: list[dict] = []
    todo: list[tuple[Experiment, dict]] = []
    for e in experiments:
        movie = out / f"{e.name}.h5"
        task = {"index": e.index, "name": e.name, "folder": e.folder, "argv": e.argv(movie), "movie": str(movie),
                "sidecar": str(out / f"{e.name}.json"), "stamp": _inputs_stamp(e.options),
                "threads": threads_per_task}
        cached = _cached(e, task)
        if cached is None:
            rows.append({"index": e.index, "name": e.name, "status": "pending", "error": "", "movie": str(movie),
                         "figures": {k: float("nan") for k in FIGURE_KEYS}, "cached": False})
            todo.append((e, task))
        else:
            rows.append(cached)

    def record(i: int, result: Any) -> None:
        e = todo[i][0]
        if isinstance(result, BaseException):
            result = dict(rows[e.index], status="failed", error=_one_line(result))
        rows[e.index] = result

    tasks = {e.index: t for e, t in todo}

    def checkpoint() -> None:
        for r in rows:  # an experiment that finished on a worker after the interrupt is finished
            if r.get("status") == "interrupted":
                done = _cached(experiments[r["index"]], tasks[r["index"]])
                if done is not None:
                    rows[r["index"]] = dict(done, cached=False)
        _write_tables(experiments, rows, out)

    drive_tasks(engine, run_experiment, [t for _, t in todo], rows, record, checkpoint,
                desc="batch", unit="movie", progress=progress)
    _write_tables(experiments, rows, out)
    return rows
