"""Parameter sweeps on Dask distributed (``moire sweep``), and the engine ``moire batch`` shares.

A sweep file names a base scene and the values to vary (``DESIGN.md``)::

    base = "base.toml"                 # relative to the sweep file; or an inline [base] table
    experiment = "exp/{release.preset}_{plane.angle_deg}.h5"   # optional, one movie per case

    [set]                              # optional: overrides applied to every case
    "numerics.dx_m" = 3e-3

    [vary]                             # Cartesian product, in this order
    "plane.angle_deg" = [22.0, 23.0, 24.0, 25.0]
    "release.preset" = ["small", "medium", "large"]

    [[cases]]                          # optional explicit list (crossed with [vary] if both)
    "model.K" = 1.0
    name = "K1"                        # optional file stem
    experiment = "exp/k1.h5"           # optional

Everything is checked before any case runs: every override is applied to the
base scene with the scene loader (unknown keys get its near-miss suggestion),
lists must be non-empty, experiment movies must exist, the scheduler must
answer. Each case then runs as one Dask task (or in-process with
``serial=True``) and writes ``DIR/<name>.h5`` plus a small sidecar
``DIR/<name>.json`` holding its row; ``DIR/results.csv`` and
``DIR/results.json`` gather the rows.

A case whose movie is complete (``movie_info(path)["complete"] == 1``) and
whose sidecar records the same resolved scene (a release file's content
hash included) and the same experiment movie (path and content hash) is
skipped on a rerun; a
failing case is recorded with its error while the others finish; movies are
written under a temporary name and marked ``complete = 0`` until finished, so
an interrupt leaves the finished cases and nothing that looks finished but is
not. When the sweep varies the angle, ``DIR/L_W_vs_angle.png`` is the paper's
figure 7 (:func:`compare.figures.figure_length_width`).

This module sits at the command line's level: it imports :mod:`sim.scene`,
:mod:`sim.run`, :mod:`compare.report`, :mod:`compare.figures` and Dask
lazily; only :mod:`moire.cli` and :mod:`moire.batch` (batch measurement on
the same engine) import it.
"""

from __future__ import annotations

import copy
import csv
import difflib
import hashlib
import io
import itertools
import json
import math
import os
import platform
import re
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence

from moire.movie import InputError, read_toml

__all__ = [
    "Case",
    "Sweep",
    "load_sweep",
    "sweep_from_dict",
    "case_name",
    "open_engine",
    "add_engine_arguments",
    "engine_from_args",
    "SerialEngine",
    "DaskEngine",
    "run_case",
    "run_sweep",
    "write_results",
    "read_results",
    "machine_cores",
    "check_output_folder",
]

#: Top-level keys a sweep file may hold.
_SWEEP_KEYS = ("base", "set", "vary", "cases", "experiment")
#: Keys of a ``[[cases]]`` entry that are not scene overrides.
_CASE_META = ("name", "experiment")
#: Deposit figures of the contract, in the column order of results.csv.
FIGURE_KEYS = ("deposit_length_m", "deposit_width_m", "runout_m", "rear_m",
               "max_thickness_m", "volume_m3", "time_to_rest_s")
#: Run statistics the simulator stores beside the figures (sim.run), reused with them.
_EXTRA_FIGURE_KEYS = ("t_end_s", "n_steps")
#: Seconds between two rewrites of results.csv while a sweep runs.
_RESULTS_EVERY_S = 2.0


# ----------------------------------------------------------------------------------
# sweep file
# ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Case:
    """One simulation of a sweep.

    Parameters
    ----------
    index : int
        Position in the sweep (row order of results.csv).
    name : str
        Filesystem-safe stem of the case's outputs (``<name>.h5``, ``<name>.json``).
    values : tuple of (str, value)
        The overrides that define the case (dotted keys as in the sweep file).
    resolved : dict
        ``scene.to_dict()`` of the base scene with every override applied
        (JSON-able, relative paths resolved): what the worker rebuilds the
        scene from (``scene_from_dict(resolved)``), and what tells a finished
        case from a stale one on a rerun.
    experiment : str or None
        Absolute path of the experiment thickness movie to score against.
    experiment_sha256 : str or None
        SHA-256 of that movie's bytes when the sweep was loaded: a finished
        case is reused only while the movie under that path is the same file
        (a file release's hash is in ``resolved``, ``release.file_sha256``).
    """

    index: int
    name: str
    values: tuple
    resolved: dict = field(repr=False)
    experiment: str | None = None
    experiment_sha256: str | None = None


@dataclass(frozen=True)
class Sweep:
    """A validated sweep: its cases and the names of its columns.

    ``columns`` are the varied keys as the sweep file spells them, in the
    order they first appear; ``angle_key`` / ``group_keys`` name the columns
    of the figure-7 plot (L and W against the angle, one line per group),
    or are None when the sweep does not vary them.
    """

    path: str
    columns: tuple
    cases: tuple
    angle_key: str | None = None
    group_keys: tuple = ()


def _suggest(word: str, options: Iterable[str]) -> str:
    near = difflib.get_close_matches(word, list(options), n=1, cutoff=0.6)
    return f"; did you mean {near[0]!r}?" if near else ""


def _jsonable(obj: Any) -> Any:
    """Round-trip through JSON so that tuples/lists and numpy scalars compare equal."""
    from moire.movie import json_ready

    return json.loads(json.dumps(json_ready(obj), sort_keys=True))


def _format_value(value: Any) -> str:
    """Short text of a varied value for a file name: 23.0 -> '23', 1e-3 -> '0.001'."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isfinite(value) and value == int(value) and abs(value) < 1e15:
            return str(int(value))
        short = f"{value:g}"
        return short if float(short) == value else repr(value)
    if isinstance(value, (list, tuple)):
        return "-".join(_format_value(v) for v in value)
    return str(value)


_UNSAFE = re.compile(r"[^A-Za-z0-9._=+-]+")


def _safe(text: str) -> str:
    """Filesystem-safe text: letters, digits and ``. _ = + -`` only, no leading dot."""
    out = _UNSAFE.sub("-", text).strip("-")
    return out.lstrip(".") or "case"


def case_name(values: Sequence[tuple[str, Any]], short_keys: Mapping[str, str] | None = None) -> str:
    """File stem of a case from its varied values, e.g. ``angle_deg=23__preset=medium``.

    Parameters
    ----------
    values : sequence of (dotted key, value)
    short_keys : mapping, optional
        Dotted key -> the name used in the stem (default: the last component).

    Returns
    -------
    str
        Filesystem-safe; long stems are cut and given a hash so they stay unique.
    """
    if not values:
        return "case"
    parts = []
    for key, value in values:
        short = (short_keys or {}).get(key, key.rsplit(".", 1)[-1])
        parts.append(f"{short}={_format_value(value)}")
    name = _safe("__".join(parts))
    if len(name) > 120:
        digest = hashlib.sha1(name.encode()).hexdigest()[:10]
        name = f"{name[:100]}__{digest}"
    return name


def _short_keys(keys: Sequence[str]) -> dict[str, str]:
    """Last component of each dotted key, or the whole key where two would clash."""
    last = [k.rsplit(".", 1)[-1] for k in keys]
    return {k: (s if last.count(s) == 1 else k) for k, s in zip(keys, last)}


def _flatten(table: Mapping, prefix: str = "") -> dict:
    """``{"plane": {"angle_deg": v}}`` -> ``{"plane.angle_deg": v}``.

    TOML reads an unquoted dotted key (``plane.angle_deg = [...]``) as nested
    tables and a quoted one (``"plane.angle_deg" = [...]``) as one key; both
    spellings mean the same here, and the column is named ``plane.angle_deg``.
    """
    out: dict[str, Any] = {}
    for key, value in table.items():
        full = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, Mapping):
            out.update(_flatten(value, full))
        else:
            out[full] = value
    return out


def _get_dotted(table: Mapping, key: str) -> Any:
    node: Any = table
    for part in key.split("."):
        if not isinstance(node, Mapping) or part not in node:
            raise KeyError(key)
        node = node[part]
    return node


def _render_template(template: str, values: Mapping[str, Any], where: str) -> str:
    """Fill ``{dotted.key}`` (or ``{dotted.key:fmt}``) fields of an experiment path."""

    def repl(m: re.Match) -> str:
        key, fmt = m.group(1), m.group(2)
        if key not in values:
            raise InputError(f"{where}: experiment template field {{{key}}} is not a varied key{_suggest(key, values)}")
        v = values[key]
        return format(v, fmt) if fmt else _format_value(v)

    return re.sub(r"\{([A-Za-z0-9_.]+)(?::([^}]*))?\}", repl, template)


def _check_experiment(path: Path, where: str, angle_deg: Any = None) -> str:
    """The experiment movie of a case, checked as ``moire compare`` would (kind, plane angle
    against the case's ``angle_deg``) before any case runs; its absolute path."""
    from compare.align import check_angles, check_kind
    from moire.movie import movie_info

    if not path.is_file():
        raise InputError(f"{where}: experiment movie not found: {path}")
    info = movie_info(path)  # InputError when not a thickness movie
    if int(info.get("complete", 1)) != 1:
        raise InputError(f"{where}: experiment movie is incomplete: {path}")
    check_kind(info.get("kind"), "experiment", f"{where}: {path}")
    if angle_deg is not None:
        check_angles(info.get("angle_deg"), angle_deg, f"{where}: {path.name}")
    return str(path.resolve())


def load_sweep(path: str | os.PathLike, overrides: Sequence[str] = ()) -> Sweep:
    """Read and validate a sweep file.

    Parameters
    ----------
    path : path-like
        Sweep file (TOML).
    overrides : sequence of str
        ``section.key=value`` applied to the base scene of every case (the
        value is read as TOML, bare words as strings), like ``moire simulate --set``.

    Returns
    -------
    Sweep

    Raises
    ------
    InputError
        Unreadable file, unknown key, empty list, a case the scene loader
        refuses, a missing experiment movie.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"no such sweep file: {p}")
    data, _ = read_toml(p)
    extra = {}
    for text in overrides:
        if "=" not in text:
            raise InputError(f"--set {text!r}: expected SECTION.KEY=VALUE")
        key, raw = (s.strip() for s in text.split("=", 1))
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        extra[key] = value
    if extra:
        data = copy.deepcopy(data)
        merged = dict(data.get("set", {}))
        merged.update(extra)
        data["set"] = merged
    return sweep_from_dict(data, base_dir=p.parent, name=str(p))


def sweep_from_dict(data: Mapping, base_dir: str | os.PathLike = ".", name: str = "sweep") -> Sweep:
    """Validate a sweep given as a mapping (the parsed TOML); see :func:`load_sweep`."""
    from sim.scene import apply_overrides, check_overrides_reach, scene_from_dict

    where = Path(name).name
    base_dir = Path(base_dir).resolve()
    for key in data:
        if key not in _SWEEP_KEYS:
            raise InputError(f"sweep {where}: unknown top-level key {key!r}{_suggest(key, _SWEEP_KEYS)}")
    if "base" not in data:
        raise InputError(f"sweep {where}: no base scene (base = \"scene.toml\" or a [base] table)")
    base = data["base"]
    if isinstance(base, str):
        base_path = (base_dir / base).resolve()
        if not base_path.is_file():
            raise InputError(f"sweep {where}: base scene not found: {base_path}")
        base_table, _ = read_toml(base_path)
        scene_dir = base_path.parent
    elif isinstance(base, Mapping):
        base_table, scene_dir = copy.deepcopy(dict(base)), base_dir
    else:
        raise InputError(f"sweep {where}: base must be a file name or a table, got {type(base).__name__}")

    common = data.get("set", {})
    if not isinstance(common, Mapping):
        raise InputError(f"sweep {where}: [set] must be a table of dotted keys")
    common = _flatten(common)
    vary = data.get("vary", {})
    if not isinstance(vary, Mapping):
        raise InputError(f"sweep {where}: [vary] must be a table of dotted keys -> lists")
    vary = _flatten(vary)
    for key, vals in vary.items():
        if not isinstance(vals, list):
            raise InputError(f"sweep {where}: [vary] {key!r} must be a list of values, got {vals!r}")
        if not vals:
            raise InputError(f"sweep {where}: [vary] {key!r} is an empty list")
        # numbers compared as numbers: 23 and 23.0 are the same angle (bools stay apart from 1 and 0)
        seen = [json.dumps(float(v) if isinstance(v, int) and not isinstance(v, bool) else v, sort_keys=True)
                for v in vals]
        dup = next((v for v, s in zip(vals, seen) if seen.count(s) > 1), None)
        if dup is not None:
            raise InputError(f"sweep {where}: [vary] {key!r} lists {dup!r} twice")
    explicit = data.get("cases", None)
    if explicit is not None:
        if not isinstance(explicit, list) or not all(isinstance(c, Mapping) for c in explicit):
            raise InputError(f"sweep {where}: cases must be a list of tables ([[cases]])")
        if not explicit:
            raise InputError(f"sweep {where}: cases is an empty list")
    template = data.get("experiment")
    if template is not None and not isinstance(template, str):
        raise InputError(f"sweep {where}: experiment must be a path (template), got {template!r}")

    # the combinations: every explicit case crossed with the product of [vary]
    vary_keys = list(vary)
    combos = [tuple(zip(vary_keys, vals)) for vals in itertools.product(*(vary[k] for k in vary_keys))]
    entries: list[tuple[dict, tuple]] = []
    for entry in (explicit if explicit is not None else [{}]):
        meta = {k: entry[k] for k in _CASE_META if k in entry}
        own = tuple(_flatten({k: v for k, v in entry.items() if k not in _CASE_META}).items())
        for k in ("name", "experiment"):
            if k in meta and not isinstance(meta[k], str):
                raise InputError(f"sweep {where}: [[cases]] {k} must be a string, got {meta[k]!r}")
        for combo in combos:
            clash = {k for k, _ in own} & {k for k, _ in combo}
            if clash:
                raise InputError(f"sweep {where}: {sorted(clash)[0]!r} is both in [vary] and in a [[cases]] entry")
            entries.append((meta, own + combo))

    columns: list[str] = []
    for _, values in entries:
        for k, _ in values:
            if k not in columns:
                columns.append(k)
    shorts = _short_keys(columns)

    # validate each case by applying its overrides to the base scene
    base_checked: dict | None = None
    hashes: dict[str, str] = {}  # experiment movie -> sha256, each file read once
    cases: list[Case] = []
    names: dict[str, int] = {}
    for index, (meta, values) in enumerate(entries):
        label = meta.get("name") or case_name(values, shorts)
        cwhere = f"sweep {where}, case {label}"
        # the rule of --set (a preset replaces the cap's sizes), the [set] values first, then the case's
        table = apply_overrides(apply_overrides(copy.deepcopy(base_table), common, where=f"sweep {where}, [set]"),
                                dict(values), where=cwhere)
        try:
            scene = scene_from_dict(table, base_dir=scene_dir)
        except InputError as exc:
            if base_checked is None:  # blame the base scene when it is the one at fault
                try:
                    scene_from_dict(copy.deepcopy(base_table), base_dir=scene_dir)
                except InputError as exc0:
                    raise InputError(f"sweep {where}: base scene: {exc0}") from None
                base_checked = {}
            raise InputError(f"{cwhere}: {exc}") from None
        resolved = _jsonable(scene.to_dict())
        both = sorted(set(common) & {k for k, _ in values})
        if both:
            raise InputError(f"{cwhere}: {both[0]} is set in [set] and varied too: keep one")
        # e.g. a key the loader reads but derives (layer.thickness_m), or a preset of a box release
        check_overrides_reach(scene, {**common, **dict(values)}, cwhere)
        stem = _safe(str(meta["name"])) if "name" in meta else case_name(values, shorts)
        if stem in names:
            names[stem] += 1
            stem = f"{stem}__{names[stem]}"
        names.setdefault(stem, 1)
        exp = meta.get("experiment") or (
            _render_template(template, dict(values), cwhere) if template is not None else None
        )
        exp_path = _check_experiment((base_dir / exp), cwhere, _maybe(resolved, "plane.angle_deg")) if exp else None
        if exp_path is not None and exp_path not in hashes:
            from sim.scene import file_sha256

            hashes[exp_path] = file_sha256(exp_path)
        cases.append(Case(index=index, name=stem, values=values, resolved=resolved, experiment=exp_path,
                          experiment_sha256=hashes.get(exp_path) if exp_path is not None else None))
    if len({c.name for c in cases}) != len(cases):  # a [[cases]] name equal to a generated one
        raise InputError(f"sweep {where}: two cases share an output name; give them distinct name = ...")

    angle_key = next((k for k in columns if k.endswith("angle_deg")), None)
    group_keys = tuple(k for k in columns if k != angle_key) if angle_key is not None else ()
    return Sweep(path=str(name), columns=tuple(columns), cases=tuple(cases),
                 angle_key=angle_key, group_keys=group_keys)


# ----------------------------------------------------------------------------------
# one case (runs on a worker)
# ----------------------------------------------------------------------------------
def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    msg = text[0] if text else ""
    return f"{type(exc).__name__}: {msg}" if msg else type(exc).__name__


def _write_json_atomic(path: Path, obj: Any) -> None:
    tmp = path.with_name(path.name + ".partial")
    with open(tmp, "w") as fh:
        json.dump(_nan_to_none(obj), fh, indent=1, sort_keys=True, allow_nan=False)
        fh.write("\n")
    os.replace(tmp, path)


def _nan_to_none(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, Mapping):
        return {str(k): _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_nan_to_none(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item):  # numpy scalar
        return _nan_to_none(obj.item())
    return obj


def _figures_from_attrs(info: Mapping) -> dict:
    out = {}
    for k in FIGURE_KEYS + tuple(k for k in _EXTRA_FIGURE_KEYS if k in info):
        v = info.get(k)
        if isinstance(v, int) and not isinstance(v, bool):  # a count (n_steps) stays a count
            out[k] = v
            continue
        try:
            out[k] = float(v) if v is not None and v != "null" else float("nan")
        except (TypeError, ValueError):
            out[k] = float("nan")
    return out


def _reusable_movie(movie: Path, resolved: Mapping) -> dict | None:
    """Attributes of a complete movie made from the same resolved scene by this software version, else None."""
    from moire.movie import SOFTWARE_VERSION, movie_info

    if not movie.is_file():
        return None
    try:
        info = movie_info(movie)
    except InputError:
        return None
    if int(info.get("complete", 0)) != 1:
        return None
    if _jsonable(info.get("parameters")) != _jsonable(resolved):
        return None
    if info.get("software_version") != SOFTWARE_VERSION:  # made by another release of the simulator
        return None
    return info


def run_case(task: Mapping) -> dict:
    """Run one case of a sweep and return its row; never raises for a failing case.

    Runs on a Dask worker (or in-process). Simulates the scene into the
    case's movie, scores it against the experiment when one is given, and
    writes the case's sidecar ``<name>.json`` atomically once all of that
    succeeded. A complete movie of the same resolved scene (a run interrupted
    after the movie but before the sidecar) is reused, not recomputed.

    Parameters
    ----------
    task : mapping
        ``index``, ``name``, ``values`` (list of [key, value]), ``resolved``
        (the scene's ``to_dict()``), ``experiment`` (path or None) and
        ``experiment_sha256`` (its content hash, stored in the sidecar),
        ``movie`` and ``sidecar`` (absolute paths), ``threads`` (Numba threads
        for this case, or None to leave them).

    Returns
    -------
    dict
        The row: ``index``, ``name``, varied values, ``status`` (``ok`` or
        ``failed``), ``error``, ``wall_time_s``, ``scheme``, the deposit
        figures, ``scores`` (dict or None), ``movie``, ``cached`` (False),
        ``worker`` (host:pid).
    """
    t0, c0 = time.perf_counter(), time.process_time()
    row: dict[str, Any] = {
        "index": task["index"], "name": task["name"], "values": [list(kv) for kv in task["values"]],
        "status": "failed", "error": "", "wall_time_s": float("nan"), "scheme": "",
        "figures": {k: float("nan") for k in FIGURE_KEYS}, "scores": None,
        "movie": task["movie"], "experiment": task.get("experiment"), "cached": False,
        "worker": f"{platform.node()}:{os.getpid()}",
    }
    previous_threads = None
    try:
        threads = task.get("threads")
        if threads:
            import numba

            previous_threads = numba.get_num_threads()
            numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))
        movie = Path(task["movie"])
        info = _reusable_movie(movie, task["resolved"])
        if info is not None:
            row["figures"] = _figures_from_attrs(info)
            row["scheme"] = str(info.get("scheme", ""))
        else:
            from sim.run import run_to_file
            from sim.scene import scene_from_dict

            scene = scene_from_dict(copy.deepcopy(task["resolved"]))
            result = run_to_file(scene, movie)
            row["figures"] = {k: float(result.figures.get(k, float("nan"))) for k in FIGURE_KEYS}
            row["figures"].update({k: v for k, v in result.figures.items() if k not in row["figures"]})
            row["scheme"] = str(getattr(result, "scheme", ""))
        if task.get("experiment"):
            from compare.report import compare_movies, summary
            from moire.movie import read_movie

            scores = compare_movies(read_movie(task["experiment"]), read_movie(movie))
            row["scores"] = _jsonable(_nan_to_none(scores))
            row["score_summary"] = _jsonable(_nan_to_none(summary(scores)))
        row["status"] = "ok"
    except Exception as exc:  # recorded in the row; the other cases go on
        row["error"] = _one_line(exc)
        row["bad_input"] = isinstance(exc, InputError)
    finally:
        if previous_threads is not None:
            import numba

            numba.set_num_threads(previous_threads)
    row["wall_time_s"] = time.perf_counter() - t0
    # CPU time of the worker process (all its threads): far below the wall time when other
    # processes share the cores
    row["cpu_time_s"] = time.process_time() - c0
    if row["status"] == "ok":
        _write_json_atomic(Path(task["sidecar"]), {"row": row, "resolved": task["resolved"],
                                                  "experiment": task.get("experiment"),
                                                  "experiment_sha256": task.get("experiment_sha256")})
    return row


def _cached_row(case: Case, movie: Path, sidecar: Path) -> dict | None:
    """The recorded row of a finished case, or None when it must (re)run."""
    if not sidecar.is_file():
        return None
    try:
        with open(sidecar) as fh:
            side = json.load(fh)
        row = side["row"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    # the resolved scene holds a file release's content hash (release.file_sha256), the sidecar the
    # experiment movie's: a file changed under the same path is a changed case
    if side.get("resolved") != _jsonable(case.resolved) or side.get("experiment") != case.experiment \
            or side.get("experiment_sha256") != case.experiment_sha256:
        return None
    if _reusable_movie(movie, case.resolved) is None:
        return None
    row = dict(row)
    row["figures"] = {k: (float("nan") if v is None else v) for k, v in row.get("figures", {}).items()}
    row.update(index=case.index, name=case.name, cached=True, movie=str(movie))
    return row


# ----------------------------------------------------------------------------------
# engines
# ----------------------------------------------------------------------------------
def check_output_folder(path: str | os.PathLike) -> Path:
    """The output folder of a sweep or batch: a folder, or a path where one can be made.

    Raises
    ------
    InputError
        The path is an existing file, or lies under one.
    """
    p = Path(path)
    for q in (p, *p.parents):
        if q.exists():
            if not q.is_dir():
                raise InputError(f"output {p} is not a folder ({q} is a file)")
            if not os.access(q, os.W_OK):
                raise InputError(f"output folder {q} is not writable")
            break
    return p


def machine_cores() -> int:
    """Cores this process may use (affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


class SerialEngine:
    """Run tasks one after another in this process (``--serial``: debugging, profiling)."""

    description = "serial (in-process)"
    n_workers = 1

    def map_unordered(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        for i, item in enumerate(items):
            yield i, fn(item)

    def check_folder(self, folder: Path) -> None:  # the folder is local by construction
        return None

    def close(self) -> None:
        return None

    def __enter__(self) -> "SerialEngine":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class DaskEngine:
    """Tasks on a Dask distributed cluster: one task per case, results as they finish.

    Use :func:`open_engine` to build one. A ``LocalCluster`` started here is
    closed by :meth:`close`; an existing cluster is only disconnected from.
    """

    def __init__(self, client: Any, cluster: Any = None, description: str = "") -> None:
        self.client = client
        self.cluster = cluster
        self.description = description
        self._futures: list = []

    @property
    def n_workers(self) -> int:
        return len(self.client.scheduler_info(n_workers=-1)["workers"])

    def map_unordered(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        """Submit ``fn(item)`` for every item; yield ``(i, result)`` as each finishes.

        A task that raises on the worker side (a worker killed by memory
        limits, a lost connection) yields ``(i, exception)``, so the caller
        records it like any failure.
        """
        from distributed import as_completed

        if not items:
            return
        token = hashlib.sha1(f"{time.time_ns()}-{os.getpid()}".encode()).hexdigest()[:8]
        futures = [self.client.submit(fn, item, key=f"moire-{i}-{token}", pure=False, priority=-i)
                   for i, item in enumerate(items)]
        self._futures = futures
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for fut in as_completed(futures):
                i = index[fut.key]
                try:
                    yield i, fut.result()
                except Exception as exc:
                    yield i, exc
                fut.release()
        finally:
            pending = [f for f in futures if not f.done()]
            if pending:
                self.client.cancel(pending)
            self._futures = []

    def check_folder(self, folder: Path) -> None:
        """Every worker must see the output folder (a shared filesystem on a cluster)."""
        path = str(folder)
        seen = self.client.run(os.path.isdir, path)
        blind = sorted(w for w, ok in seen.items() if not ok)
        if blind:
            raise InputError(f"Dask worker {blind[0]} cannot see the output folder {path} (use a shared filesystem)")

    def close(self) -> None:
        """Disconnect; close the cluster if it was started here. Safe to call twice."""
        if getattr(self, "_closed", False):
            return
        self._closed = True
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()

    def __enter__(self) -> "DaskEngine":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def open_engine(
    *,
    serial: bool = False,
    scheduler: str | None = None,
    scheduler_file: str | os.PathLike | None = None,
    n_workers: int | None = None,
    timeout_s: float = 10.0,
    numba_threads: int = 1,
    local_kwargs: Mapping | None = None,
) -> SerialEngine | DaskEngine:
    """The engine that runs a sweep's tasks.

    Parameters
    ----------
    serial : bool
        Run in this process, one case after the other.
    scheduler : str, optional
        Address of a running scheduler, ``tcp://HOST:8786``.
    scheduler_file : path-like, optional
        Scheduler file written by ``dask-scheduler --scheduler-file`` (or dask-jobqueue).
    n_workers : int, optional
        Workers of the default ``LocalCluster`` (default: the machine's cores
        divided by ``numba_threads``). Each is a process running one task at
        a time with ``NUMBA_NUM_THREADS=numba_threads``, so that the cases do
        not oversubscribe the cores.
    timeout_s : float
        How long to wait for an existing scheduler, s.
    numba_threads : int
        Numba threads each local worker may use (the tasks' ``threads``).
    local_kwargs : mapping, optional
        Extra keyword arguments of ``LocalCluster`` (tests: ``host="127.0.0.1"``).

    Raises
    ------
    InputError
        An unreachable scheduler, a missing scheduler file, contradictory options.
    """
    if sum(bool(v) for v in (serial, scheduler, scheduler_file)) > 1:
        raise InputError("give at most one of --serial, --scheduler, --scheduler-file")
    if n_workers is not None and n_workers < 1:
        raise InputError(f"--workers must be at least 1, got {n_workers}")
    if serial:
        return SerialEngine()
    import logging

    from distributed import Client

    if scheduler or scheduler_file:
        if scheduler_file and not Path(scheduler_file).is_file():
            raise InputError(f"no such scheduler file: {scheduler_file}")
        target = scheduler or f"file {scheduler_file}"
        try:
            if scheduler:
                client = Client(scheduler, timeout=f"{timeout_s}s")
            else:
                client = Client(scheduler_file=str(scheduler_file), timeout=f"{timeout_s}s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise InputError(f"cannot reach the Dask scheduler at {target}: {_one_line(exc)}") from None
        # wait (up to timeout_s) for the workers a job system may still be starting: for the
        # number asked for, or at least one, without which every case would wait forever
        try:
            client.wait_for_workers(n_workers or 1, timeout=timeout_s)
        except TimeoutError:
            if not client.scheduler_info(n_workers=-1)["workers"]:
                client.close()
                raise InputError(f"no Dask worker joined the scheduler at {target} within {timeout_s:g} s "
                                 f"(start dask-worker, or raise --timeout-s)") from None
        return DaskEngine(client, None, f"scheduler {client.scheduler.address}, "
                                        f"{len(client.scheduler_info(n_workers=-1)['workers'])} worker(s)")

    from distributed import LocalCluster

    if numba_threads < 1:
        raise InputError(f"Numba threads per task must be at least 1, got {numba_threads}")
    n = n_workers or max(1, machine_cores() // numba_threads)
    nt = str(int(numba_threads))
    # dashboard on a free port: a fixed 8787 clashes with other clusters on a shared machine
    kw = dict(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
              silence_logs=logging.ERROR, env={"NUMBA_NUM_THREADS": nt, "OMP_NUM_THREADS": nt})
    kw.update(local_kwargs or {})
    cluster = LocalCluster(**kw)
    client = Client(cluster)
    return DaskEngine(client, cluster, f"LocalCluster, {n} worker process(es), one task and "
                                       f"{nt} Numba thread(s) each")


def add_engine_arguments(parser: Any) -> None:
    """Add the engine options shared by ``moire sweep`` and ``moire batch`` to an argparse parser."""
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--scheduler", help="address of an existing Dask scheduler (tcp://HOST:8786)")
    where.add_argument("--scheduler-file", help="scheduler file of an existing cluster "
                       "(dask-scheduler --scheduler-file, dask-jobqueue)")
    where.add_argument("--serial", action="store_true", help="run the tasks one by one in this process (debugging)")
    parser.add_argument("--workers", type=int, help="worker processes of the local cluster (default: the "
                        "machine's cores); with --scheduler*, wait up to --timeout-s for this many workers")
    parser.add_argument("--timeout-s", type=float, default=10.0, help="how long to wait for a scheduler, s (default 10)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on standard error")


def engine_from_args(args: Any) -> "SerialEngine | DaskEngine":
    """The engine that :func:`add_engine_arguments`' options describe (see :func:`open_engine`)."""
    threads = getattr(args, "threads_per_case", None) or getattr(args, "threads_per_task", None) or 1
    return open_engine(serial=bool(args.serial), scheduler=args.scheduler, scheduler_file=args.scheduler_file,
                       n_workers=args.workers, timeout_s=args.timeout_s, numba_threads=threads)


# ----------------------------------------------------------------------------------
# the sweep
# ----------------------------------------------------------------------------------
def _flatten_scores(headline: Mapping | None) -> dict:
    """The headline scores (``compare.report.summary``) as ``score.<key>`` columns.

    The full scores (every contour level, every matched time) stay in results.json.
    """
    out: dict[str, Any] = {}

    def walk(prefix: str, node: Any) -> None:
        if isinstance(node, Mapping):
            for k, v in node.items():
                walk(f"{prefix}.{k}", v)
        elif node is None or isinstance(node, (int, float, str, bool)):
            out[prefix] = node

    for k, v in (headline or {}).items():
        walk(f"score.{k}", v)
    return out


def _table_rows(sweep: Sweep, rows: Sequence[Mapping]) -> tuple[list[str], list[dict]]:
    """Flat rows for results.csv and the column order."""
    flat_rows = []
    figure_cols: list[str] = list(FIGURE_KEYS)
    score_cols: list[str] = []
    for case, row in zip(sweep.cases, rows):
        values = dict(case.values)
        flat: dict[str, Any] = {"case": case.index, "name": case.name}
        for col in sweep.columns:
            flat[col] = values.get(col, _maybe(case.resolved, col))
        flat.update(status=row.get("status", "pending"), error=row.get("error", ""),
                    wall_time_s=row.get("wall_time_s", float("nan")),
                    cpu_time_s=row.get("cpu_time_s", float("nan")), cached=int(bool(row.get("cached"))),
                    scheme=row.get("scheme", ""))
        for k, v in (row.get("figures") or {}).items():
            flat[k] = v
            if k not in figure_cols:
                figure_cols.append(k)
        for k, v in _flatten_scores(row.get("score_summary")).items():
            flat[k] = v
            if k not in score_cols:
                score_cols.append(k)
        flat["movie"] = os.path.basename(str(row.get("movie", f"{case.name}.h5")))
        flat["experiment"] = case.experiment or ""
        flat_rows.append(flat)
    # fixed order whatever order the rows come in (fresh, or reused from a sorted sidecar)
    figure_cols = list(FIGURE_KEYS) + sorted(set(figure_cols) - set(FIGURE_KEYS))
    cols = (["case", "name", *sweep.columns, "status", "error", "wall_time_s", "cpu_time_s", "cached", "scheme"]
            + figure_cols + score_cols + ["movie", "experiment"])
    return cols, flat_rows


def _maybe(table: Mapping, key: str) -> Any:
    try:
        return _get_dotted(table, key)
    except KeyError:
        return None


def _csv_cell(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(v)
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v)
    return v


def write_csv(path: str | os.PathLike, columns: Sequence[str], rows: Iterable[Mapping]) -> Path:
    """Write a table atomically (temporary name, then rename); floats with ``repr``, NaN as ``nan``."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({c: _csv_cell(r.get(c)) for c in columns})
    p = Path(path)
    tmp = p.with_name(p.name + ".partial")
    tmp.write_text(buf.getvalue())
    os.replace(tmp, p)
    return p


def write_results(sweep: Sweep, rows: Sequence[Mapping], out_dir: str | os.PathLike) -> tuple[Path, Path]:
    """Write ``results.csv`` and ``results.json`` atomically (a row per case).

    Columns: ``case``, ``name``, the varied keys as the sweep file spells
    them, ``status`` (``ok`` | ``failed`` | ``pending`` | ``interrupted``),
    ``error``, ``wall_time_s``, ``cpu_time_s`` (of the worker process),
    ``cached`` (1 when reused from a previous run), ``scheme``, the deposit figures (m, m3, s), ``score.*`` when an
    experiment is given, ``movie``, ``experiment``. Floats are written with
    ``repr`` (round-trip exact), NaN as ``nan``.
    """
    out = Path(out_dir)
    cols, flat = _table_rows(sweep, rows)
    csv_path = write_csv(out / "results.csv", cols, flat)
    json_rows = []
    for case, row, fr in zip(sweep.cases, rows, flat):
        j = {c: fr.get(c) for c in cols if not c.startswith("score.")}
        j["values"] = {k: v for k, v in case.values}
        j["scores"] = row.get("scores")
        j["worker"] = row.get("worker", "")
        json_rows.append(j)
    json_path = out / "results.json"
    _write_json_atomic(json_path, {"sweep": sweep.path, "varied": list(sweep.columns), "rows": json_rows})
    return csv_path, json_path


def read_results(path: str | os.PathLike) -> list[dict]:
    """Rows of a ``results.csv`` with numbers parsed back (``nan`` -> NaN, '' -> None)."""
    out = []
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            row = {}
            for k, v in r.items():
                if v == "":
                    row[k] = None
                    continue
                try:
                    row[k] = int(v)
                except ValueError:
                    try:
                        row[k] = float(v)
                    except ValueError:
                        row[k] = v
            out.append(row)
    return out


def _row_for_failure(case: Case, movie: Path, error: str, status: str = "failed") -> dict:
    return {"index": case.index, "name": case.name, "status": status, "error": error,
            "wall_time_s": float("nan"), "scheme": "", "figures": {k: float("nan") for k in FIGURE_KEYS},
            "scores": None, "movie": str(movie), "cached": False}


def _task(case: Case, out: Path, threads: int | None) -> dict:
    return {"index": case.index, "name": case.name, "values": [list(kv) for kv in case.values],
            "resolved": case.resolved, "experiment": case.experiment,
            "experiment_sha256": case.experiment_sha256, "movie": str(out / f"{case.name}.h5"),
            "sidecar": str(out / f"{case.name}.json"), "threads": threads}


def drive_tasks(
    engine: "SerialEngine | DaskEngine",
    fn: Callable[[Any], dict],
    tasks: Sequence[Any],
    rows: list[dict],
    record: Callable[[int, Any], None],
    checkpoint: Callable[[], Any],
    *,
    desc: str,
    unit: str,
    progress: bool,
) -> None:
    """Run ``fn`` over ``tasks`` on an engine, keeping ``rows`` and the tables on disk current.

    ``record(i, result)`` stores task i's result (an exception when the
    task died on its worker) in ``rows``; ``checkpoint()`` rewrites the
    tables, at most every few seconds while tasks finish, at the start and
    at the end. On an interrupt every row still ``pending`` becomes
    ``interrupted``, the engine is closed (``engine.close()``; callers may
    close it again), the tables are written with every task that finished
    meanwhile, and the interrupt propagates.
    A tqdm bar on standard error counts the rows done (those not pending).
    """
    checkpoint()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(rows), initial=len(rows) - len(tasks), unit=unit, desc=desc,
                   file=sys.stderr, dynamic_ncols=True)
    last_write = time.monotonic()
    try:
        for i, result in engine.map_unordered(fn, tasks):
            record(i, result)
            if bar is not None:
                bar.update(1)
                failed = sum(r.get("status") == "failed" for r in rows)
                if failed:
                    bar.set_postfix(failed=failed)
            if time.monotonic() - last_write > _RESULTS_EVERY_S:
                checkpoint()
                last_write = time.monotonic()
    except BaseException:  # KeyboardInterrupt and friends: record what finished, then stop
        for r in rows:
            if r.get("status") == "pending":
                r["status"] = "interrupted"
        # stop the engine first (a local cluster's workers end; a remote cluster is only left), so
        # that the checkpoint sees every case that finished meanwhile
        try:
            engine.close()
        finally:
            checkpoint()
        raise
    finally:
        if bar is not None:
            bar.close()


def run_sweep(
    sweep: Sweep,
    out_dir: str | os.PathLike,
    engine: SerialEngine | DaskEngine,
    *,
    threads_per_case: int | None = 1,
    progress: bool = True,
    plot: bool = True,
) -> list[dict]:
    """Run every case of a validated sweep on an engine; write the outputs.

    Parameters
    ----------
    sweep : Sweep
        From :func:`load_sweep`.
    out_dir : path-like
        Output folder (created). On a cluster it must be on a filesystem
        the workers share.
    engine : SerialEngine or DaskEngine
        From :func:`open_engine`.
    threads_per_case : int or None
        Numba threads each case may use (1: one core per case, as the
        workers are sized; None leaves Numba's setting).
    progress : bool
        A tqdm bar on standard error counting cases.
    plot : bool
        Draw the figure-7 plot (``L_W_vs_angle.png``) when the sweep varies an
        angle.

    Returns
    -------
    list of dict
        One row per case in sweep order (see :func:`run_case`).
    """
    out = check_output_folder(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    engine.check_folder(out.resolve())
    out = out.resolve()
    rows: list[dict] = []
    todo: list[Case] = []
    for case in sweep.cases:
        movie, side = out / f"{case.name}.h5", out / f"{case.name}.json"
        cached = _cached_row(case, movie, side)
        if cached is None:
            rows.append(_row_for_failure(case, movie, "", status="pending"))
            todo.append(case)
            partial = movie.with_name(movie.name + ".partial")
            if partial.is_file():  # left by an interrupted run; never looks complete, but tidy up
                partial.unlink()
        else:
            rows.append(cached)
    tasks = [_task(c, out, threads_per_case) for c in todo]

    def record(i: int, result: Any) -> None:
        case = todo[i]
        if isinstance(result, BaseException):
            result = _row_for_failure(case, out / f"{case.name}.h5", _one_line(result))
        rows[case.index] = result

    def checkpoint() -> None:
        for r in rows:  # a case that finished on a worker after the interrupt is finished
            if r.get("status") == "interrupted":
                case = sweep.cases[r["index"]]
                done = _cached_row(case, out / f"{case.name}.h5", out / f"{case.name}.json")
                if done is not None:
                    rows[case.index] = dict(done, cached=False)
        write_results(sweep, rows, out)

    drive_tasks(engine, run_case, tasks, rows, record, checkpoint, desc="sweep", unit="case", progress=progress)
    write_results(sweep, rows, out)
    if plot and sweep.angle_key is not None:
        plot_sweep(sweep, rows, out / "L_W_vs_angle.png")
    return rows


def plot_sweep(sweep: Sweep, rows: Sequence[Mapping], path: str | os.PathLike) -> Path | None:
    """The figure-7 plot of a sweep: deposit L and W against the angle, a line per group.

    Drawn by :func:`compare.figures.figure_length_width` (the comparison
    package owns the figures): the model's L and W as lines, one per value of
    the group column (the cap preset, or another varied ``release.*`` key),
    and the experiments' L and W as markers when the cases were scored.

    Returns
    -------
    Path or None
        The PNG written, or None when no case finished.
    """
    runs = _fig7_runs(sweep, rows)
    if not runs:
        return None
    from compare.figures import figure_length_width

    p = Path(path)
    fig = figure_length_width(runs)
    tmp = p.with_name(p.stem + ".partial" + p.suffix)
    fig.savefig(tmp, dpi=130)
    os.replace(tmp, p)
    return p


def _group_label(keys: Sequence[str], values: Mapping[str, Any]) -> str:
    """Label of a line of the figure-7 plot: the cap preset alone as the paper's (small,
    medium, large, drawn in its styles), else every other varied value (``K=0.5, gamma=0.01``)."""
    if tuple(keys) == ("release.preset",):
        return _format_value(values.get("release.preset", ""))
    shorts = _short_keys(list(keys))
    return ", ".join(f"{shorts[k]}={_format_value(values[k])}" for k in keys if k in values)


def _fig7_runs(sweep: Sweep, rows: Sequence[Mapping]) -> list[dict]:
    """Runs for :func:`compare.figures.draw_length_width` from the finished cases."""
    runs: list[dict] = []
    seen_exp: set = set()
    for case, row in zip(sweep.cases, rows):
        if row.get("status") != "ok" or sweep.angle_key is None:
            continue
        values = dict(case.values)
        angle = _num(values.get(sweep.angle_key, _maybe(case.resolved, sweep.angle_key)))
        group = _group_label(sweep.group_keys, values)
        fig = row.get("figures") or {}
        runs.append({"angle_deg": angle, "cap": group, "kind": "simulation",
                     "length_m": _num(fig.get("deposit_length_m")), "width_m": _num(fig.get("deposit_width_m"))})
        exp = ((row.get("scores") or {}).get("deposit") or {}).get("experiment") or {}
        if exp and case.experiment not in seen_exp:  # one marker per experiment movie
            seen_exp.add(case.experiment)
            runs.append({"angle_deg": angle, "cap": group, "kind": "experiment",
                         "length_m": _num(exp.get("deposit_length_m")), "width_m": _num(exp.get("deposit_width_m"))})
    return runs


def _num(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")
