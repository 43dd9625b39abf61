"""Scenes: the TOML scene file of DESIGN.md as frozen dataclasses, validated.

A scene fixes everything a run needs: the plane and its domain, the basal
friction (:class:`sim.friction.Material`), the model coefficients alpha and K
of eq. 3.2, the release (a spherical cap, a box behind a gate, a thickness
array or movie frame, or none), a uniform layer, and the numerics.

Bad input raises :class:`moire.movie.InputError` with a one-line reason.

Plane coordinates (m) have their origin at the release's reference point: the
centre of a cap's footprint, or the downslope edge (the gate) of a box.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from moire.movie import MAX_THICKNESS_M, InputError, read_toml, thickness_limit_m
from sim.friction import FRICTION_KINDS, G, Material, h_stop

__all__ = [
    "CAP_PRESETS",
    "Plane",
    "Material",
    "Model",
    "Release",
    "Layer",
    "Numerics",
    "Scene",
    "load_scene",
    "scene_from_dict",
    "parse_overrides",
    "apply_overrides",
    "check_overrides_reach",
    "frame_cell_means",
    "CAP_SIZE_KEYS",
    "grid",
    "initial_thickness",
    "release_thickness_at",
    "release_bbox",
    "layer_thickness",
    "cap_volume",
    "MIN_CELLS_ACROSS_RELEASE",
    "fill_unmeasured",
    "file_sha256",
    "release_notes",
    "FILL_MAX_VOLUME_SHARE",
    "DT_MIN_S",
    "MAX_FIXED_STEPS",
    "MAX_FRAMES",
]

#: The paper's caps (sec. 2.1): cap height, sphere radius (m), mass of beads (kg).
CAP_PRESETS: dict[str, dict[str, float]] = {
    "small": {"height_m": 0.021, "sphere_radius_m": 0.037, "mass_kg": 0.062},
    "medium": {"height_m": 0.031, "sphere_radius_m": 0.060, "mass_kg": 0.231},
    "large": {"height_m": 0.040, "sphere_radius_m": 0.080, "mass_kg": 0.524},
}

#: A release narrower than this many cells is refused (not resolved).
MIN_CELLS_ACROSS_RELEASE = 10

#: The friction law's L (m) is of the order of the grain size (Pouliquen & Forterre: 0.65 mm for
#: 0.5 mm glass beads): above this, the law is Coulomb friction at delta2 for every lab thickness,
#: and a value in mm read as m (0.65) lands here.
MAX_L_M = 0.05
#: Bulk densities of granular materials, kg/m^3: from expanded-polystyrene beads (about 10-20)
#: to tungsten powder packs (about 12000); a mass in g read as kg (x 1000) or a density in
#: g/cm^3 (x 1/1000) falls outside.
BULK_DENSITY_RANGE = (10.0, 25_000.0)

#: A file release whose unmeasured (NaN) cells, once filled, hold more than this share of its
#: volume is refused: most of the mass would be the fill's guess, not the measurement.
FILL_MAX_VOLUME_SHARE = 0.5
#: More unmeasured cells than this next to the mass are refused (the biharmonic fill's sparse
#: solve grows as n^1.6: about 3 s for 1e5 cells, 12 s for 2e5).
_FILL_MAX_CELLS = 200_000
#: A file release's negative values down to this (m) are a measurement's noise about the bare
#: plane (the shipped sample's frames: std 0.025-0.075 mm, minimum -0.33 mm) and are clipped to 0
#: (counted in the resolved scene); a value below it is refused.
NEGATIVE_NOISE_M = -1e-3
#: A movie release with more than this share of its measured volume outside the scene's domain
#: is refused (as a cap or a box across the edge is); below it, round-off specks and the tail of
#: a cell straddling the domain's edge are let go.
OUTSIDE_VOLUME_TOLERANCE = 1e-3

#: A CFL step below this (s) is a time-step collapse (sim.run reports it as a blow-up); a fixed
#: step below it is refused: near t ~ 1 s, t + 1e-14 s == t in float64, and such a run never ends.
DT_MIN_S = 1e-7
#: A fixed step that needs more steps than this to reach t_end_s is refused (days of run time).
MAX_FIXED_STEPS = 1e8

#: A run asking for more frames than this (t_end_s / output_every_s) is refused: every frame is
#: written (and ends a step), and the project's movies hold tens to hundreds of frames.
MAX_FRAMES = 100_000
#: ... or for a movie larger than this before compression (3 float32 fields per cell and frame).
MAX_MOVIE_BYTES = 100e9

#: The keys that give a cap its size (and mass); a preset set over a scene replaces them.
CAP_SIZE_KEYS = ("height_m", "sphere_radius_m", "mass_kg", "bulk_density")

#: The keys of each release shape; the resolved scene keeps only its shape's (a key of another
#: shape, left from a file that --set changed, would be stored as if it had been used).
_RELEASE_KEYS = {"cap": ("preset", *CAP_SIZE_KEYS),
                 "box": ("length_m", "thickness_m", "width_m"), "file": ("path", "frame"), "none": ()}
RELEASE_SHAPES = tuple(_RELEASE_KEYS)
SCHEMES = ("auto", "godunov", "lagrange")
BOUNDARIES = ("open", "periodic")


@dataclass(frozen=True)
class Plane:
    """Inclined plane and simulated domain (m, relative to the release's reference point)."""

    angle_deg: float = 23.0
    x_min_m: float = -0.12
    x_max_m: float = 0.72
    y_min_m: float = -0.21
    y_max_m: float = 0.21

    @property
    def angle_rad(self) -> float:
        return math.radians(self.angle_deg)


@dataclass(frozen=True)
class Model:
    """Coefficients of eq. 3.2: alpha (velocity profile; 1 plug, 4/3 linear) and K (pressure)."""

    alpha: float = 1.0
    K: float = 1.0


@dataclass(frozen=True)
class Release:
    """The released mass.

    ``shape = "cap"``: a spherical cap of height ``height_m`` cut from a sphere
    of radius ``sphere_radius_m``, its footprint centred on the origin (from a
    ``preset``: small, medium, large); ``mass_kg`` and ``bulk_density``
    (kg/m3; derived from each other through the cap volume) are informative.
    ``shape = "box"``: thickness ``thickness_m`` over ``-length_m <= x <= 0``
    (the gate at x = 0) and ``|y| <= width_m / 2`` (default: the whole domain
    width). ``shape = "file"``: ``path`` to an .npy array [ny, nx] on the
    scene's grid (m), or a thickness movie (.h5) whose frame ``frame``'s
    cell means are taken on the grid (:func:`frame_cell_means`); its unmeasured (NaN) cells touching the mass are
    filled and its noise below 0 (down to -1 mm) clipped, as the resolved
    scene's ``file_*`` keys record (:func:`_file_release_and_info`).
    ``shape = "none"``: nothing released.
    """

    shape: str = "cap"
    preset: str | None = "medium"
    height_m: float | None = None
    sphere_radius_m: float | None = None
    mass_kg: float | None = None
    bulk_density: float | None = None
    length_m: float | None = None
    thickness_m: float | None = None
    width_m: float | None = None
    path: str | None = None
    frame: int | None = None


@dataclass(frozen=True)
class Layer:
    """Uniform layer on the plane: "none", "hstop" (h_stop(angle) of the friction law) or m."""

    thickness: Any = "none"


@dataclass(frozen=True)
class Numerics:
    """Numerical options.

    ``dt_s = None`` selects the adaptive step ``dt = cfl dx / max(s_x + s_y)``
    (s the largest HLL wave speed of a cell in each direction); a fixed
    ``dt_s`` is refused when it breaks that condition. ``n_elements`` and
    ``lagrange_dt_s`` are the Lagrangian scheme's (35 x 35 elements as in
    appendix A). ``lagrange_dt_s = None`` makes each step ``lagrange_cfl`` (0.9)
    of the mesh's stability bound at its start, at most that of the initial
    mesh, shortened to end on the output times; a fixed ``lagrange_dt_s`` (the
    paper's 5e-4 s) is refused above the initial bound.
    The error of the element scheme does not fall with the step below its bound
    (measured in ``moire bench``), so a smaller fixed step only costs time.
    ``order`` is 1 (first-order Godunov, the paper's) or 2 (MUSCL-Hancock, :mod:`sim.muscl`).
    """

    scheme: str = "auto"
    dx_m: float = 1.5e-3
    cfl: float = 0.45
    dt_s: float | None = None
    t_end_s: float = 20.0
    stop_at_rest: bool = True
    output_every_s: float = 0.1
    boundary_x: str = "open"
    boundary_y: str = "open"
    n_elements: int = 35
    lagrange_dt_s: float | None = None
    lagrange_cfl: float = 0.9
    order: int = 1


@dataclass(frozen=True)
class Scene:
    """A complete, validated scene (build with :func:`load_scene` or :func:`scene_from_dict`)."""

    plane: Plane = field(default_factory=Plane)
    material: Material = field(default_factory=Material)
    model: Model = field(default_factory=Model)
    release: Release = field(default_factory=Release)
    layer: Layer = field(default_factory=Layer)
    numerics: Numerics = field(default_factory=Numerics)
    base_dir: str | None = None
    #: What the loader measured of a file release ((key, value) pairs, written into the
    #: resolved scene's [release] by to_dict; recomputed, not read, when a scene is loaded).
    release_info: tuple = field(default=(), repr=False)

    @property
    def nx(self) -> int:
        return int(round((self.plane.x_max_m - self.plane.x_min_m) / self.numerics.dx_m))

    @property
    def ny(self) -> int:
        return int(round((self.plane.y_max_m - self.plane.y_min_m) / self.numerics.dx_m))

    def to_dict(self) -> dict:
        """The resolved scene as a JSON-able dict (presets and the layer resolved).

        ``scene_from_dict(scene.to_dict())`` rebuilds an equal scene.
        """
        out = {name: asdict(getattr(self, name)) for name in _SECTIONS}
        out["layer"]["thickness_m"] = layer_thickness(self)
        out["release"].update(dict(self.release_info))
        if self.base_dir is not None:
            out["base_dir"] = self.base_dir
        return out


_SECTIONS: dict[str, type] = {
    "plane": Plane,
    "material": Material,
    "model": Model,
    "release": Release,
    "layer": Layer,
    "numerics": Numerics,
}
# Keys written by to_dict for information, accepted (and ignored) on reading; a file_sha256
# that is not the file's (it changed since) is refused by scene_from_dict.
_DERIVED_KEYS = {"layer": {"thickness_m"},
                 "release": {"file_sha256", "file_unmeasured_fraction", "file_filled_volume_share",
                             "file_measured_volume_m3", "file_volume_m3", "file_negative_cells",
                             "file_negative_min_m"}}


def _suggest(word: str, options) -> str:
    """`` (did you mean 'x'?)`` for the nearest option, compared without case ("Periodic"), or ""."""
    options = list(options)
    lower = {o.lower(): o for o in options}
    close = difflib.get_close_matches(word.lower(), list(lower), n=1, cutoff=0.6)
    return f" (did you mean {lower[close[0]]!r}?)" if close else ""


def _as_float(section: str, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{section}.{key} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"{section}.{key} must be finite, got {value!r}")
    return v


def _coerce(section: str, cls: type, raw: Mapping[str, Any]) -> Any:
    """Check keys and types of one section and build its dataclass."""
    known = {f.name: f for f in fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in raw.items():
        if key in _DERIVED_KEYS.get(section, ()):
            continue
        if key not in known:
            raise InputError(f"unknown key {section}.{key}{_suggest(key, known)}")
        default = known[key].default
        if value is None:
            kwargs[key] = None
        elif isinstance(default, bool):
            if not isinstance(value, bool):
                raise InputError(f"{section}.{key} must be true or false, got {value!r}")
            kwargs[key] = value
        elif isinstance(default, int) and not isinstance(default, bool):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or float(value) != int(value):
                raise InputError(f"{section}.{key} must be an integer, got {value!r}")
            kwargs[key] = int(value)
        elif isinstance(default, float) or (default is None and key.endswith(("_m", "_s", "_kg")))\
                or key in ("bulk_density",):
            kwargs[key] = _as_float(section, key, value)
        elif key == "thickness" and section == "layer":
            kwargs[key] = value if isinstance(value, str) else _as_float(section, key, value)
        elif key == "frame":
            if isinstance(value, bool) or not isinstance(value, int):
                raise InputError(f"{section}.{key} must be an integer, got {value!r}")
            kwargs[key] = value
        else:
            if not isinstance(value, str):
                raise InputError(f"{section}.{key} must be a string, got {value!r}")
            kwargs[key] = value
    return cls(**kwargs)


def _cells(lo: float, hi: float, dx: float, axis: str) -> int:
    n = (hi - lo) / dx
    k = round(n)
    if n < 1.0 - 1e-6:
        # no bound to suggest: one cell is already longer than the domain (a dx in mm read as m)
        raise InputError(f"dx_m = {dx:g} is larger than the domain ({hi - lo:g} m along {axis}): dx_m is in m")
    if abs(n - k) > 1e-6 * max(1.0, abs(n)):
        a = lo + math.floor(n) * dx
        b = lo + math.ceil(n) * dx
        raise InputError(
            f"the domain {axis}_min_m..{axis}_max_m = {lo:g}..{hi:g} m is not a whole number of cells of "
            f"dx_m = {dx:g} ({n:.4f}): use {axis}_max_m = {a:.6g} or {b:.6g}")
    return int(k)


def cap_volume(height_m: float, sphere_radius_m: float) -> float:
    """Volume of a spherical cap, m^3: pi H^2 (3R - H) / 3."""
    H, R = height_m, sphere_radius_m
    return math.pi * H * H * (3.0 * R - H) / 3.0


def _check_thickness(name: str, value: float, plane: Plane, num: Numerics) -> None:
    """InputError when ``value`` (m) cannot be a granular layer on the plane (a unit slip, mm for m).

    At most MAX_THICKNESS_M, and MAX_THICKNESS_DOMAIN_SHARE of the domain's longer side unless a
    boundary is periodic (the domain is then one period of an unbounded layer).
    """
    extent = max(plane.x_max_m - plane.x_min_m, plane.y_max_m - plane.y_min_m)
    periodic = "periodic" in (num.boundary_x, num.boundary_y)
    limit = thickness_limit_m(None if periodic else extent)
    if value > limit:
        why = f"{MAX_THICKNESS_M:g} m" + ("" if periodic else f", and half the domain's {extent:g} m")
        raise InputError(f"{name} = {value:.3g} m is no granular layer on this plane (at most {limit:.3g} m: "
                         f"{why}): thicknesses are in m")


def _only_its_keys(rel: Release) -> Release:
    keep = _RELEASE_KEYS[rel.shape]
    return replace(rel, **{k: None for ks in _RELEASE_KEYS.values() for k in ks if k not in keep})


def _resolve_release(rel: Release, plane: Plane, num: Numerics) -> Release:
    if rel.shape not in RELEASE_SHAPES:
        raise InputError(f"release.shape must be one of {RELEASE_SHAPES}, got {rel.shape!r}"
                         f"{_suggest(str(rel.shape), RELEASE_SHAPES)}")
    rel = _only_its_keys(rel)
    if rel.shape == "cap":
        vals = {}
        if rel.preset is not None:
            if rel.preset not in CAP_PRESETS:
                raise InputError(f"release.preset must be one of {tuple(CAP_PRESETS)}, got {rel.preset!r}"
                                 f"{_suggest(str(rel.preset), CAP_PRESETS)}")
            vals = dict(CAP_PRESETS[rel.preset])
        for key in ("height_m", "sphere_radius_m"):
            if getattr(rel, key) is not None:
                vals[key] = getattr(rel, key)
            if key not in vals:
                raise InputError(f"release.shape = 'cap' needs release.preset or release.{key}")
            if vals[key] <= 0:
                raise InputError(f"release.{key} must be > 0, got {vals[key]:g}")
        H, R = vals["height_m"], vals["sphere_radius_m"]
        if H > R:
            raise InputError(f"release.height_m = {H:g} exceeds sphere_radius_m = {R:g}: not a cap")
        vol = cap_volume(H, R)
        if rel.mass_kg is not None:
            mass = rel.mass_kg
        elif rel.bulk_density is not None:
            mass = rel.bulk_density * vol
        elif rel.preset is not None and (H, R) == (CAP_PRESETS[rel.preset]["height_m"],
                                              CAP_PRESETS[rel.preset]["sphere_radius_m"]):
            mass = vals["mass_kg"]
        else:
            mass = None  # a cap of its own size: the preset's mass does not apply
        if mass is not None and mass <= 0:
            raise InputError(f"release.mass_kg must be > 0, got {mass:g}")
        rho = mass / vol if mass is not None else rel.bulk_density
        if rho is not None and rho <= 0:
            raise InputError(f"release.bulk_density must be > 0, got {rho:g}")
        lo, hi = BULK_DENSITY_RANGE
        if rho is not None and not (lo <= rho <= hi):
            given = (f"release.mass_kg = {mass:g} kg gives a bulk density of {rho:.4g} kg/m^3 for this cap "
                     f"({vol:.4g} m^3)" if rel.mass_kg is not None else f"release.bulk_density = {rho:g} kg/m^3")
            raise InputError(f"{given}, outside the range of granular materials ({lo:g}..{hi:g} kg/m^3): "
                             f"mass is in kg and bulk_density in kg/m^3")
        _check_thickness("release.height_m", H, plane, num)
        return replace(rel, height_m=H, sphere_radius_m=R, mass_kg=mass, bulk_density=rho)
    if rel.shape == "box":
        for key in ("length_m", "thickness_m"):
            v = getattr(rel, key)
            if v is None:
                raise InputError(f"release.shape = 'box' needs release.{key}")
            if v <= 0:
                raise InputError(f"release.{key} must be > 0, got {v:g}")
        _check_thickness("release.thickness_m", rel.thickness_m, plane, num)
        width = rel.width_m if rel.width_m is not None else plane.y_max_m - plane.y_min_m
        if width <= 0:
            raise InputError(f"release.width_m must be > 0, got {width:g}")
        return replace(rel, width_m=width)
    if rel.shape == "file" and not rel.path:
        raise InputError("release.shape = 'file' needs release.path (.npy array or thickness movie .h5)")
    return rel


def _validate(scene: Scene) -> Scene:
    p, m, mo, num = scene.plane, scene.material, scene.model, scene.numerics
    if not (0.0 <= p.angle_deg < 90.0):
        raise InputError(f"plane.angle_deg must be in [0, 90), got {p.angle_deg:g}")
    if p.x_max_m <= p.x_min_m or p.y_max_m <= p.y_min_m:
        raise InputError("the domain must have x_max_m > x_min_m and y_max_m > y_min_m")
    if m.friction not in FRICTION_KINDS:
        raise InputError(f"material.friction must be one of {FRICTION_KINDS}, got {m.friction!r}"
                         f"{_suggest(str(m.friction), FRICTION_KINDS)}")
    for key in ("L_m", "beta", "gamma"):
        if getattr(m, key) <= 0:
            raise InputError(f"material.{key} must be > 0, got {getattr(m, key):g}")
    if m.L_m > MAX_L_M:
        raise InputError(f"material.L_m = {m.L_m:g} m: L is a grain-scale length (the paper's beads: 0.65e-3 m), at "
                         f"most {MAX_L_M:g} m; it is in m, not mm")
    for key in ("delta1_deg", "delta2_deg", "delta3_deg", "coulomb_deg"):
        if not (0.0 <= getattr(m, key) < 90.0):
            raise InputError(f"material.{key} must be in [0, 90), got {getattr(m, key):g}")
    if m.friction == "pouliquen":
        if not m.delta1_deg < m.delta2_deg:
            raise InputError("material.delta1_deg must be smaller than delta2_deg")
        if m.delta3_deg < m.delta1_deg:
            raise InputError("material.delta3_deg must be >= delta1_deg (mu_start >= mu_stop)")
    if mo.alpha < 1.0:
        raise InputError(f"model.alpha must be >= 1 (1 plug flow, 4/3 linear profile), got {mo.alpha:g}")
    if mo.K <= 0:
        raise InputError(f"model.K must be > 0, got {mo.K:g}")
    if num.scheme not in SCHEMES:
        raise InputError(f"numerics.scheme must be one of {SCHEMES}, got {num.scheme!r}"
                         f"{_suggest(str(num.scheme), SCHEMES)}")
    for key in ("boundary_x", "boundary_y"):
        if getattr(num, key) not in BOUNDARIES:
            raise InputError(f"numerics.{key} must be one of {BOUNDARIES}, got {getattr(num, key)!r}"
                             f"{_suggest(str(getattr(num, key)), BOUNDARIES)}")
    for key in ("dx_m", "t_end_s", "output_every_s"):
        if getattr(num, key) <= 0:
            raise InputError(f"numerics.{key} must be > 0, got {getattr(num, key):g}")
    if not (0.0 < num.cfl <= 1.0):
        raise InputError(f"numerics.cfl must be in (0, 1], got {num.cfl:g}")
    for key in ("dt_s", "lagrange_dt_s"):
        dt = getattr(num, key)
        if dt is None:
            continue
        if dt <= 0:
            raise InputError(f"numerics.{key} must be > 0, got {dt:g}")
        if dt < DT_MIN_S:
            raise InputError(f"numerics.{key} = {dt:g} s is below the smallest step {DT_MIN_S:g} s "
                             f"(the adaptive step's collapse limit): use a larger {key} or drop it")
        if num.t_end_s / dt > MAX_FIXED_STEPS:
            raise InputError(f"numerics.{key} = {dt:g} s needs {num.t_end_s / dt:.3g} steps to reach t_end_s = "
                             f"{num.t_end_s:g} s, more than {MAX_FIXED_STEPS:.0e}: use a larger {key} or drop it")
    if not (0.0 < num.lagrange_cfl <= 1.0):
        raise InputError(f"numerics.lagrange_cfl must be in (0, 1], got {num.lagrange_cfl:g}")
    if num.n_elements < 2:
        raise InputError(f"numerics.n_elements must be >= 2, got {num.n_elements}")
    if num.order not in (1, 2) or isinstance(num.order, bool):
        raise InputError(f"numerics.order must be 1 (first-order Godunov) or 2 (MUSCL-Hancock), got {num.order!r}")
    nx = _cells(p.x_min_m, p.x_max_m, num.dx_m, "x")
    ny = _cells(p.y_min_m, p.y_max_m, num.dx_m, "y")
    if nx * ny > 50_000_000:
        raise InputError(f"the grid has {nx} x {ny} cells: too many (dx_m = {num.dx_m:g} is too fine)")
    if num.output_every_s < DT_MIN_S:
        raise InputError(f"numerics.output_every_s = {num.output_every_s:g} s is below the smallest step "
                         f"{DT_MIN_S:g} s: use a larger output_every_s")
    frames = num.t_end_s / num.output_every_s + 1
    size = frames * nx * ny * 12.0
    if frames > MAX_FRAMES or size > MAX_MOVIE_BYTES:
        raise InputError(
            f"numerics.output_every_s = {num.output_every_s:g} s asks for {frames:.3g} frames of {nx} x {ny} cells "
            f"up to t_end_s = {num.t_end_s:g} s ({size / 1e9:.3g} GB before compression), more than "
            f"{MAX_FRAMES:.0e} frames or {MAX_MOVIE_BYTES / 1e9:g} GB: use a larger output_every_s")

    rel = _resolve_release(scene.release, p, num)
    scene = replace(scene, release=rel)
    if rel.shape in ("cap", "box"):
        x0, x1, y0, y1 = release_bbox(scene)
        tol = 1e-9
        if x0 < p.x_min_m - tol or x1 > p.x_max_m + tol or y0 < p.y_min_m - tol or y1 > p.y_max_m + tol:
            raise InputError(
                f"the release ({x0:g}..{x1:g} m along x, {y0:g}..{y1:g} m along y) is outside the domain "
                f"({p.x_min_m:g}..{p.x_max_m:g}, {p.y_min_m:g}..{p.y_max_m:g})")
        # an extent spanning the whole domain (a box across a strip) is not a size to resolve
        spans = [x1 - x0]
        if (y1 - y0) < (p.y_max_m - p.y_min_m) - 1e-9:
            spans.append(y1 - y0)
        across = min(spans) / num.dx_m
        if across < MIN_CELLS_ACROSS_RELEASE - 1e-9:
            raise InputError(
                f"dx_m = {num.dx_m:g} is too coarse for the release: {across:.1f} cells across it, "
                f"at least {MIN_CELLS_ACROSS_RELEASE} needed")
    elif rel.shape == "file":
        h, info = _file_release_and_info(scene)  # reads, fills unmeasured cells, checks
        scene = replace(scene, release_info=tuple(info.items()))
        if not np.any(h > 0):
            raise InputError(f"release file {rel.path} holds no positive thickness")
        _check_thickness(f"the thickest cell of release file {rel.path}", float(h.max()), p, num)
        # its extent in cells (an extent spanning the whole domain, a layer, is not a size to resolve)
        extents = [int(n) for n, full in (((h > 0).any(axis=0).sum(), scene.nx), ((h > 0).any(axis=1).sum(), scene.ny))
                   if n < full]
        if extents and min(extents) < MIN_CELLS_ACROSS_RELEASE:
            raise InputError(
                f"release file {rel.path} holds a mass {min(extents)} cells across, at least "
                f"{MIN_CELLS_ACROSS_RELEASE} needed to resolve it (a finer grid, or a larger release)")

    lay = scene.layer.thickness
    if isinstance(lay, str):
        if lay not in ("none", "hstop"):
            raise InputError(f"layer.thickness must be 'none', 'hstop' or a thickness in m, got {lay!r}"
                             f"{_suggest(lay, ('none', 'hstop'))}")
        if lay == "hstop":
            hs = float(h_stop(p.angle_rad, m))
            if not math.isfinite(hs):
                # at or below delta1 (or the Coulomb angle) every layer is static: no thickness marks the limit
                raise InputError(f"layer.thickness = 'hstop': h_stop({p.angle_deg:g} deg) is {hs:g}: every layer is "
                                 f"static at this angle with this material (give the layer's thickness in m)")
            if hs <= 0:
                raise InputError(f"layer.thickness = 'hstop': h_stop({p.angle_deg:g} deg) is {hs:g} "
                                 f"(no static layer at this angle with this material)")
    elif lay <= 0:
        raise InputError(f"layer.thickness must be > 0 (or 'none'), got {lay:g}")
    else:
        _check_thickness("layer.thickness", lay, p, num)

    if num.dt_s is not None:
        # CFL at the initial state (velocities zero): dt (s_x + s_y) / dx <= 1, s = sqrt(K g cos h).
        h0max = float(np.max(initial_thickness(scene)))
        c = math.sqrt(mo.K * G * math.cos(p.angle_rad) * max(h0max, 0.0))
        limit = num.dx_m / (2.0 * c) if c > 0 else math.inf
        if num.dt_s > limit:
            raise InputError(
                f"numerics.dt_s = {num.dt_s:g} breaks the CFL condition: at most {limit:.6g} s at dx_m = "
                f"{num.dx_m:g} for the initial thickness {h0max:.3g} m (use a smaller dt_s or drop it)")
    return scene


def scene_from_dict(d: Mapping[str, Any], base_dir: str | Path | None = None) -> Scene:
    """Build and validate a scene from a nested dict (the TOML layout).

    Parameters
    ----------
    d : mapping
        ``{"plane": {...}, "material": {...}, ...}``; missing sections and keys
        take the defaults (the paper's glass beads and medium cap at 23 deg).
    base_dir : path, optional
        Folder against which a relative ``release.path`` is resolved.

    Returns
    -------
    Scene

    Raises
    ------
    InputError
        Unknown sections or keys (with the near miss suggested), wrong types,
        sizes <= 0, an angle outside [0, 90), a domain that is not a whole
        number of cells, a release outside the domain or under-resolved, a
        fixed dt breaking the CFL condition.
    """
    if not isinstance(d, Mapping):
        raise InputError("a scene must be a table of sections")
    d = dict(d)
    if base_dir is None and isinstance(d.get("base_dir"), str):
        base_dir = d["base_dir"]
    d.pop("base_dir", None)
    parts = {}
    for section, raw in d.items():
        if section not in _SECTIONS:
            raise InputError(f"unknown section [{section}]{_suggest(section, _SECTIONS)}")
        if not isinstance(raw, Mapping):
            raise InputError(f"[{section}] must be a table")
        parts[section] = _coerce(section, _SECTIONS[section], raw)
    scene = Scene(**parts, base_dir=str(base_dir) if base_dir is not None else None)
    scene = _validate(scene)
    given = d.get("release", {}).get("file_sha256") if isinstance(d.get("release"), Mapping) else None
    now = dict(scene.release_info).get("file_sha256")
    if given is not None and now is not None and given != now:
        # a resolved scene (a sweep's case, a movie's parameters) names the file by its path; the
        # file there is no longer the one it was resolved with
        raise InputError(f"release file {scene.release.path} changed since this scene was resolved (sha256 "
                         f"{str(given)[:12]}... then, {now[:12]}... now): resolve the scene again, or drop "
                         f"release.file_sha256 to run the file as it is")
    return scene


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word: a string (e.g. release.preset=small)


def parse_overrides(overrides: Sequence[str]) -> dict[str, dict[str, Any]]:
    """``["section.key=value", ...]`` -> ``{section: {key: value}}`` (values read as TOML)."""
    out: dict[str, dict[str, Any]] = {}
    for item in overrides:
        if "=" not in item:
            raise InputError(f"--set expects section.key=value, got {item!r}")
        name, text = item.split("=", 1)
        if "." not in name:
            raise InputError(f"--set expects section.key=value, got {item!r}")
        section, key = name.strip().split(".", 1)
        out.setdefault(section, {})[key.strip()] = _parse_value(text.strip())
    return out


def apply_overrides(table: Mapping[str, Any], overrides: Mapping[str, Any], where: str = "--set") -> dict:
    """A scene table with dotted-key overrides applied (the rule of --set and of sweeps).

    Parameters
    ----------
    table : mapping
        Scene table ``{section: {key: value}}`` (not modified).
    overrides : mapping
        ``{"section.key": value}``, all applied together.
    where : str
        Where the overrides come from, for the one-line reason of a bad key.

    Returns
    -------
    dict
        A new table. Setting ``release.preset`` replaces the cap of ``table``,
        not only its name: the table's ``height_m``, ``sphere_radius_m``,
        ``mass_kg`` and ``bulk_density`` are dropped (whether or not the table
        names a preset), except those that ``overrides`` sets itself.
    """
    out = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in table.items()}
    if "release.preset" in overrides and isinstance(out.get("release"), dict):
        for k in CAP_SIZE_KEYS:
            out["release"].pop(k, None)
    for key, value in overrides.items():
        parts = key.split(".")
        if len(parts) != 2 or not all(p.strip() for p in parts):
            raise InputError(f"{where}: key {key!r} is not section.key (e.g. plane.angle_deg)")
        section, name = parts
        node = out.setdefault(section, {})
        if not isinstance(node, dict):
            raise InputError(f"{where}: key {key!r}: {section!r} is a value in the scene, not a section")
        if _unsets(section, name, value):
            node.pop(name, None)  # back to "not given" (a file's fixed dt_s, for the adaptive step)
        else:
            node[name] = value
    return out


def _unsets(section: str, name: str, value: Any) -> bool:
    """True for ``none`` given to a key whose default is "not given" (None: numerics.dt_s,
    lagrange_dt_s, release.frame, ...); TOML has no null, so a file's value is unset this way."""
    cls = _SECTIONS.get(section)
    if not (isinstance(value, str) and value.strip().lower() == "none") or cls is None:
        return False
    return any(f.name == name and f.default is None for f in fields(cls))


def load_scene(path: str | Path, overrides: Sequence[str] = ()) -> Scene:
    """Read a TOML scene file, apply ``section.key=value`` overrides, validate.

    Parameters
    ----------
    path : path-like
        The scene file.
    overrides : sequence of str
        ``"section.key=value"`` items (values parsed as TOML; bare words are strings).

    Returns
    -------
    Scene
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"no such scene file: {p}")
    d, text = read_toml(p)
    if not text.strip():
        # every key has a default, but an empty file is a mistake more often than a choice
        raise InputError(f"scene file {p} is empty: give at least one section (a comment line alone runs the defaults)")
    dotted = {}
    for section, kv in parse_overrides(overrides).items():
        if section not in _SECTIONS:
            raise InputError(f"unknown section [{section}] in --set{_suggest(section, _SECTIONS)}")
        dotted.update({f"{section}.{k}": v for k, v in kv.items()})
    if isinstance(dotted.get("release.path"), str) and not Path(dotted["release.path"]).is_absolute():
        # a path typed on the command line is relative to the working folder, not the scene's
        dotted["release.path"] = str(Path(dotted["release.path"]).resolve())
    scene = scene_from_dict(apply_overrides(d, dotted), base_dir=p.parent.resolve())
    check_overrides_reach(scene, dotted, "--set")
    return scene


def check_overrides_reach(scene: Scene, overrides: Mapping[str, Any], where: str) -> None:
    """InputError unless every ``section.key`` override holds its value in the resolved scene.

    A key the scene's release shape does not use (``release.preset`` of a box) is dropped by the
    loader and would run another scene than the one asked for; so is a key the loader derives
    (``layer.thickness_m``). Numbers compare after the loader's coercion (1 for 1.0).
    """
    from moire.movie import json_ready

    resolved = json_ready(scene.to_dict())  # JSON values: lists for tuples, None for NaN
    for key, value in overrides.items():
        section, _, name = key.partition(".")
        if _unsets(section, name, value):
            value = None  # unset: the key's default, "not given"
        node = resolved.get(section)
        if not isinstance(node, Mapping) or name not in node:
            hint = (f" (release.shape = {scene.release.shape!r} does not use it)" if section == "release"
                    else _suggest(key, [f"{section}.{k}" for k in node] if isinstance(node, Mapping) else []))
            raise InputError(f"{where}: {key} = {value!r} does not reach the scene{hint}")
        got = node[name]
        want = json_ready(value)
        same_number = (isinstance(got, (int, float)) and isinstance(want, (int, float)) and not isinstance(got, bool)
                       and not isinstance(want, bool) and float(got) == float(want))
        if got != want and not same_number:
            hint = (f"; release.shape = {scene.release.shape!r} does not use it" if section == "release" and got is None
                    else "")
            raise InputError(f"{where}: {key} = {value!r} does not reach the scene (it resolves to {got!r}{hint})")


# ----------------------------------------------------------------------------------
# geometry
def grid(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Cell centres ``(x, y)`` in m: ``x_min_m + (i + 1/2) dx_m``."""
    # written about the domain's centre so that a symmetric domain has exactly
    # antisymmetric centres (y -> -y symmetry of a run holds to round-off)
    dx = scene.numerics.dx_m
    p = scene.plane
    x = 0.5 * (p.x_min_m + p.x_max_m) + (np.arange(scene.nx) - 0.5 * (scene.nx - 1)) * dx
    y = 0.5 * (p.y_min_m + p.y_max_m) + (np.arange(scene.ny) - 0.5 * (scene.ny - 1)) * dx
    return x, y


def _cap_radius(rel: Release) -> float:
    H, R = rel.height_m, rel.sphere_radius_m
    return math.sqrt(2.0 * R * H - H * H)


def release_bbox(scene: Scene) -> tuple[float, float, float, float]:
    """Bounding box ``(x0, x1, y0, y1)`` of the release, m (the domain for a file, empty for none)."""
    rel = scene.release
    if rel.shape == "cap":
        a = _cap_radius(rel)
        return (-a, a, -a, a)
    if rel.shape == "box":
        return (-rel.length_m, 0.0, -rel.width_m / 2.0, rel.width_m / 2.0)
    if rel.shape == "file":
        h = _file_release(scene)
        x, y = grid(scene)
        dx = scene.numerics.dx_m
        cols = np.flatnonzero((h > 0).any(axis=0))
        rows = np.flatnonzero((h > 0).any(axis=1))
        return (x[cols[0]] - dx / 2, x[cols[-1]] + dx / 2, y[rows[0]] - dx / 2, y[rows[-1]] + dx / 2)
    return (0.0, 0.0, 0.0, 0.0)


def _noise_floor(h: np.ndarray) -> float:
    """Three standard deviations of a measurement's noise about the bare plane, m (0 for a clean field).

    Estimated from the negative values (noise about 0 is symmetric; a thickness is not negative):
    sigma = sqrt(mean(h^2 over h < 0)).
    """
    neg = h[np.isfinite(h) & (h < 0)]
    return 3.0 * float(np.sqrt(np.mean(neg * neg))) if neg.size else 0.0


def fill_unmeasured(h: np.ndarray) -> tuple[np.ndarray, dict]:
    """Fill the unmeasured (NaN) cells of a release that border its mass.

    Parameters
    ----------
    h : ndarray [ny, nx]
        Thickness, m; NaN where not measured (a measured release frame is NaN
        on the fresh mass's steep flanks, where the fringes are lost).

    Returns
    -------
    filled : ndarray [ny, nx]
        ``h`` with every connected region of NaN cells (8-neighbours) that
        touches a measured cell with h > 0 filled by biharmonic inpainting
        (:func:`skimage.restoration.inpaint_biharmonic`, a smooth surface
        through the measured rim) and clipped at 0; a NaN region bordered only
        by bare plane (h <= 0) or the array's edge is bare plane (0).
    info : dict
        ``unmeasured_cells`` (NaN cells filled by inpainting: those touching a measured
        cell above 1 % of the thickest measured one and above three standard deviations of the
        noise, estimated from the negative cells), ``bare_cells``
        (NaN cells set to 0), ``footprint_fraction`` (share of the release's
        footprint, the cells above 1 % of its maximum, that was unmeasured),
        ``measured_sum`` and ``filled_sum`` (sums of the thickness over the
        grid, m, before (measured cells only) and after filling) and
        ``filled_share`` (the share of the filled sum lying in filled cells).

    Notes
    -----
    Measured on the medium cap (1 mm cells): NaN flanks between 40 and 45.5 mm from the centre
    and a 2 x 2 cm NaN top are filled to -0.1 % of its volume; the filled share of the volume
    against the error of the filled volume, for a NaN ring from r0 to the bare plane beyond
    the footprint: 0.19 / -1.6 %, 0.31 / -5 %, 0.43 / -10 %, 0.56 / -15 %; a NaN ring
    reaching 12 mm past the footprint overshoots instead (+7 to +9 % at shares 0.27-0.52).
    """
    from scipy import ndimage

    h = np.asarray(h, dtype=np.float64)
    bad = ~np.isfinite(h)
    measured = np.where(bad, 0.0, h)
    info = {"unmeasured_cells": 0, "bare_cells": 0, "footprint_fraction": 0.0,
            "measured_sum": float(np.maximum(measured, 0.0).sum()), "filled_sum": 0.0, "filled_share": 0.0}
    if not bad.any():
        info["filled_sum"] = info["measured_sum"]
        return measured, info
    labels, n = ndimage.label(bad, structure=np.ones((3, 3), dtype=bool))
    # the mass: above 1 % of the thickest measured cell and above the noise (:func:`_noise_floor`),
    # so that a measurement's noise about the bare plane (half of it positive) is not mass
    top_measured = float(measured.max()) if measured.size else 0.0
    mass = ~bad & (h > max(0.0, 0.01 * top_measured, _noise_floor(h)))
    # NaN regions with a measured cell of the mass among their 8 neighbours
    touching = np.unique(labels[ndimage.binary_dilation(mass, structure=np.ones((3, 3), dtype=bool)) & bad])
    hole = np.isin(labels, touching[touching > 0])
    info["unmeasured_cells"] = int(hole.sum())
    info["bare_cells"] = int(bad.sum() - hole.sum())
    filled = measured.copy()
    if hole.any():
        if hole.sum() > _FILL_MAX_CELLS:
            raise InputError(
                f"{int(hole.sum())} unmeasured (NaN) cells border the release's mass, more than {_FILL_MAX_CELLS} "
                f"can be filled: use a frame measured more fully (or a coarser grid)")
        from skimage.restoration import inpaint_biharmonic

        filled = np.maximum(inpaint_biharmonic(measured, hole, split_into_regions=True), 0.0)
        filled[~hole] = measured[~hole]
    total = float(np.maximum(filled, 0.0).sum())
    info["filled_sum"] = total
    info["filled_share"] = float(filled[hole].sum() / total) if total > 0 else 0.0
    top = float(np.max(filled)) if filled.size else 0.0
    footprint = filled > 0.01 * top if top > 0 else np.zeros_like(bad)
    info["footprint_fraction"] = float((footprint & hole).sum() / footprint.sum()) if footprint.any() else 0.0
    return filled, info


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes (hex): what a resolved scene knows of a release file besides its path."""
    import hashlib

    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _file_path(scene: Scene) -> Path:
    path = Path(scene.release.path)
    if not path.is_absolute() and scene.base_dir is not None:
        path = Path(scene.base_dir) / path
    return path


#: The last file release read (key: the file's path, size and modification time, the frame and the
#: grid) and what _read_file_release made of it: loading a scene, choosing its scheme, its release's
#: box and its initial field each ask for it, and each read (a movie frame, a biharmonic fill of up
#: to seconds, the file's SHA-256) was done again.
_LAST_FILE_RELEASE: dict = {}


def _file_release_and_info(scene: Scene) -> tuple[np.ndarray, dict]:
    """:func:`_read_file_release`, read once per file, frame and grid (the array is read-only)."""
    path = _file_path(scene)
    if not path.is_file():
        raise InputError(f"release file not found: {path}")
    st = path.stat()
    p = scene.plane
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns, st.st_ino, scene.release.frame, scene.ny, scene.nx,
           p.x_min_m, p.x_max_m, p.y_min_m, p.y_max_m, scene.numerics.dx_m)
    if _LAST_FILE_RELEASE.get("key") != key:
        h, info = _read_file_release(scene)
        h.setflags(write=False)
        _LAST_FILE_RELEASE.clear()
        _LAST_FILE_RELEASE.update(key=key, h=h, info=info)
    return _LAST_FILE_RELEASE["h"], dict(_LAST_FILE_RELEASE["info"])


def _read_file_release(scene: Scene) -> tuple[np.ndarray, dict]:
    """The release of ``shape = "file"`` on the scene's grid (m), and what was done to it.

    An .npy array is the grid itself; a movie frame's cell means are taken on the grid
    (:func:`frame_cell_means`: the frame's volume inside the domain is kept), NaN in a cell that
    overlaps an unmeasured pixel (NaN, or ``valid`` 0). Either way the NaN
    cells are then filled by :func:`fill_unmeasured` (the same rule for both): a file release
    never takes an unmeasured cell in or next to the mass for bare plane. The info dict holds the
    keys the resolved scene stores (``file_...``).
    """
    rel = scene.release
    path = _file_path(scene)
    if not path.is_file():
        raise InputError(f"release file not found: {path}")
    ny, nx = scene.ny, scene.nx
    if path.suffix == ".npy":
        try:
            h = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise InputError(f"release file {path}: not a readable .npy array ({exc})") from None
        if h.shape != (ny, nx):
            raise InputError(f"release file {path} has shape {h.shape}, the scene's grid is {(ny, nx)} [ny, nx]")
        if h.dtype.kind not in "iuf":
            raise InputError(f"release file {path} holds {h.dtype} values, not real thicknesses in m")
        if rel.frame is not None:
            raise InputError(f"release.frame = {rel.frame} picks a frame of a thickness movie, but release file "
                             f"{path} is an .npy array: drop release.frame")
        h = np.asarray(h, dtype=np.float64)
        if np.any(np.isinf(h)):
            raise InputError(f"release file {path} holds infinite thickness")
        _refuse_far_below_zero(path, h, *grid(scene))
    else:
        from moire.movie import movie_info, read_movie

        shape = movie_info(path).get("shape", ())
        n = int(shape[0]) if len(shape) == 3 else 0
        k = 0 if rel.frame is None else rel.frame
        if not (-n <= k < n):
            raise InputError(f"release.frame = {k} but {path} has {n} frames")
        mv = read_movie(path, frames=[k % n])  # that frame only, not the whole movie
        src = np.asarray(mv.thickness[0], dtype=np.float64)
        if "valid" in mv.fields:  # a pixel the phase did not trust is unmeasured, whatever it holds
            src = np.where(np.asarray(mv.fields["valid"][0]) == 0, np.nan, src)
        src = np.where(np.isinf(src), np.nan, src)
        _refuse_far_below_zero(path, src, np.asarray(mv.x, dtype=np.float64), np.asarray(mv.y, dtype=np.float64))
        _refuse_mass_outside(scene, path, src, np.asarray(mv.x, dtype=np.float64), np.asarray(mv.y, dtype=np.float64))
        x, y = grid(scene)
        h = frame_cell_means(src, np.asarray(mv.x, dtype=np.float64), np.asarray(mv.y, dtype=np.float64), x, y,
                             scene.numerics.dx_m)
    h, fill = fill_unmeasured(h)
    area = scene.numerics.dx_m ** 2
    info = {"file_sha256": file_sha256(path), "file_unmeasured_fraction": fill["footprint_fraction"],
            "file_filled_volume_share": fill["filled_share"],
            "file_measured_volume_m3": fill["measured_sum"] * area,
            "file_volume_m3": fill["filled_sum"] * area}
    if fill["filled_share"] > FILL_MAX_VOLUME_SHARE:
        raise InputError(
            f"release file {path}: {100 * fill['filled_share']:.0f} % of its volume would be filled into unmeasured "
            f"(NaN) cells ({100 * fill['footprint_fraction']:.0f} % of its footprint), more than "
            f"{100 * FILL_MAX_VOLUME_SHARE:.0f} %: use a frame measured more fully")
    info["file_negative_cells"] = int(np.count_nonzero(h < 0))
    info["file_negative_min_m"] = float(min(h.min(), 0.0))
    # a measurement's noise about the bare plane: clipped (its positive half stays, a film far
    # thinner than h_stop that the friction holds)
    h = np.maximum(h, 0.0)
    return h, info


def _refuse_far_below_zero(path: Path, src: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> None:
    """InputError naming the value and place when a release file's minimum is below NEGATIVE_NOISE_M.

    Checked on the file's own pixels (before a movie frame is resampled onto the grid, which
    could step over a single pixel).
    """
    finite = np.isfinite(src)
    if not finite.any():
        return
    lo = float(np.min(src[finite]))
    if lo < NEGATIVE_NOISE_M:
        j, i = np.unravel_index(int(np.argmin(np.where(finite, src, np.inf))), src.shape)
        raise InputError(
            f"release file {path} holds a thickness of {lo:.3g} m at x = {xs[i]:.4g}, y = {ys[j]:.4g} m, below "
            f"{NEGATIVE_NOISE_M:g} m: more than a measurement's noise (thicknesses are in m, >= 0)")


def _refuse_mass_outside(scene: Scene, path: Path, src: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> None:
    """InputError when a movie frame holds more than OUTSIDE_VOLUME_TOLERANCE of its volume outside the domain.

    The frame's pixels are cells of the spacing of its coordinates; the share of each inside
    the domain is its exact overlap (:func:`_overlap`), so a pixel across the edge counts in part.
    Pixels within the noise (:func:`_noise_floor`) are not counted.
    """
    p = scene.plane
    # the mass only: a measurement's noise over a field of view larger than the domain is no mass
    h = np.where(np.isfinite(src), src, 0.0)
    h = np.where(h > _noise_floor(src), h, 0.0)
    total = float(h.sum())
    if total <= 0 or xs.size < 2 or ys.size < 2:
        return
    dxs, dys = float(np.median(np.abs(np.diff(xs)))), float(np.median(np.abs(np.diff(ys))))
    inside = float((_overlap(ys, dys, p.y_min_m, p.y_max_m)[:, None]
                    * _overlap(xs, dxs, p.x_min_m, p.x_max_m)[None, :] * h).sum())
    share = 1.0 - inside / total
    if share > OUTSIDE_VOLUME_TOLERANCE:
        mass = h > 0.01 * h.max()
        cols, rows = np.flatnonzero(mass.any(axis=0)), np.flatnonzero(mass.any(axis=1))
        x0, x1 = sorted((xs[cols[0]], xs[cols[-1]]))
        y0, y1 = sorted((ys[rows[0]], ys[rows[-1]]))
        raise InputError(
            f"release file {path}: {100 * share:.3g} % of its volume lies outside the domain "
            f"({p.x_min_m:g}..{p.x_max_m:g}, {p.y_min_m:g}..{p.y_max_m:g}); its mass spans {x0 - dxs / 2:.4g}..{x1 + dxs / 2:.4g} m "
            f"along x, {y0 - dys / 2:.4g}..{y1 + dys / 2:.4g} m along y")


def _file_release(scene: Scene) -> np.ndarray:
    """The release of ``shape = "file"`` on the scene's grid, m (see :func:`_file_release_and_info`)."""
    return _file_release_and_info(scene)[0]


def release_notes(scene: Scene) -> list[str]:
    """One-line notes on what loading did to the release (for standard error), possibly none.

    A file release whose unmeasured cells were filled gets a line giving the filled share of
    its footprint and its volume before and after; one with negative cells (noise, clipped to 0)
    a line giving their count and minimum.
    """
    info = dict(scene.release_info)
    if scene.release.shape != "file":
        return []
    notes = []
    if info.get("file_negative_cells"):
        notes.append(f"release file {scene.release.path}: {info['file_negative_cells']} cells below 0 (down to "
                     f"{1e3 * info['file_negative_min_m']:.3g} mm, a measurement's noise) are taken as 0")
    if not info.get("file_unmeasured_fraction"):
        return notes
    return notes + [f"release file {scene.release.path}: {100 * info['file_unmeasured_fraction']:.3g} % of its footprint was "
            f"unmeasured (NaN), filled by biharmonic inpainting: volume {info['file_measured_volume_m3']:.4g} m^3 "
            f"measured, {info['file_volume_m3']:.4g} m^3 with the fill ({100 * info['file_filled_volume_share']:.3g} % "
            f"of it in the filled cells)"]


def release_thickness_at(scene: Scene, X, Y) -> np.ndarray:
    """Thickness of the release alone at arbitrary points, m.

    Parameters
    ----------
    scene : Scene
    X, Y : array_like
        Plane coordinates in m (broadcast together).

    Returns
    -------
    ndarray
        Analytic for a cap (``sqrt(R^2 - r^2) - (R - H)`` inside the footprint)
        and a box; bilinear interpolation of the grid for a file; 0 for none.
    """
    X, Y = np.broadcast_arrays(np.asarray(X, dtype=np.float64), np.asarray(Y, dtype=np.float64))
    rel = scene.release
    if rel.shape == "cap":
        R, H = rel.sphere_radius_m, rel.height_m
        r2 = X * X + Y * Y
        h = np.sqrt(np.maximum(R * R - r2, 0.0)) - (R - H)
        return np.maximum(h, 0.0)
    if rel.shape == "box":
        inside = (X >= -rel.length_m) & (X <= 0.0) & (np.abs(Y) <= rel.width_m / 2.0)
        return np.where(inside, rel.thickness_m, 0.0)
    if rel.shape == "file":
        from scipy.interpolate import RegularGridInterpolator

        x, y = grid(scene)
        interp = RegularGridInterpolator((y, x), _file_release(scene), bounds_error=False, fill_value=0.0)
        h = interp(np.stack([Y.ravel(), X.ravel()], axis=1)).reshape(X.shape)
        return np.maximum(h, 0.0)
    return np.zeros(X.shape)


def layer_thickness(scene: Scene) -> float:
    """Thickness of the uniform layer, m (0 for none; h_stop(angle) for "hstop")."""
    lay = scene.layer.thickness
    if isinstance(lay, str):
        if lay == "hstop":
            return float(h_stop(scene.plane.angle_rad, scene.material))
        return 0.0
    return float(lay)


def _overlap_matrix(c_cells: np.ndarray, d_cells: float, c_pix: np.ndarray, d_pix: float) -> np.ndarray:
    """Share of each cell (rows) covered by each pixel (columns) along one axis, [n_cells, n_pix].

    Cells ``[c - d/2, c + d/2]`` of both sets; a row sums to the cell's share inside the pixels' span.
    """
    lo = np.maximum(c_cells[:, None] - d_cells / 2, c_pix[None, :] - d_pix / 2)
    hi = np.minimum(c_cells[:, None] + d_cells / 2, c_pix[None, :] + d_pix / 2)
    return np.clip(hi - lo, 0.0, None) / d_cells


def frame_cell_means(src: np.ndarray, xs: np.ndarray, ys: np.ndarray, x: np.ndarray, y: np.ndarray,
                     dx: float) -> np.ndarray:
    """Mean of a thickness frame over each cell of a grid (exact pixel-cell overlaps), m.

    Parameters
    ----------
    src : ndarray [nys, nxs]
        The frame's thickness, m, NaN where unmeasured; its pixels are cells of the spacing of
        ``xs``, ``ys`` (m, pixel centres, either order) centred on them.
    x, y : ndarray
        Centres of the grid's cells, m; ``dx`` their size, m.

    Returns
    -------
    h : ndarray [y.size, x.size]
        Each cell's mean over the pixels it overlaps, weighted by the overlap's area (the plane
        beyond the frame's field of view counts as bare, 0), so that ``h.sum() dx^2`` is the
        frame's volume inside the grid whatever the two spacings (point sampling of a frame finer
        than the cells was off by the rim's share). NaN where a cell overlaps an unmeasured pixel.
    """
    src = np.asarray(src, dtype=np.float64)
    dxs = float(np.median(np.abs(np.diff(xs)))) if xs.size > 1 else dx
    dys = float(np.median(np.abs(np.diff(ys)))) if ys.size > 1 else dx
    ax = _overlap_matrix(np.asarray(x, dtype=np.float64), dx, np.asarray(xs, dtype=np.float64), dxs)
    ay = _overlap_matrix(np.asarray(y, dtype=np.float64), dx, np.asarray(ys, dtype=np.float64), dys)
    bad = ~np.isfinite(src)
    h = ay @ np.where(bad, 0.0, src) @ ax.T
    if bad.any():
        h[(ay @ bad.astype(np.float64) @ ax.T) > 0.0] = np.nan
    return h


def _overlap(c: np.ndarray, d: float, lo: float, hi: float) -> np.ndarray:
    """Fraction of each cell ``[c - d/2, c + d/2]`` inside ``[lo, hi]`` (whole cells exactly 1)."""
    f = np.clip(np.minimum(c + d / 2, hi) - np.maximum(c - d / 2, lo), 0.0, d) / d
    return np.where(f > 1.0 - 1e-9, 1.0, np.where(f < 1e-9, 0.0, f))


#: Sub-samples per cell side of a cap's cell means (8 x 8 midpoints per cell).
_CAP_SUBSAMPLES = 8


def _cap_cell_means(x: np.ndarray, y: np.ndarray, dx: float, R: float, H: float) -> np.ndarray:
    """Mean thickness of a spherical cap over each cell, [ny, nx] in m.

    Each cell's mean is that of 8 x 8 midpoints (the cap's rim is a kink, where centre
    sampling put whole cells in or out). The midpoints are symmetric about the cell's centre and
    each cell's squared sub-sample coordinates are sorted, and the sum is taken over M + M^T, so
    mirror cells (x -> -x, y -> -y) and transposed cells (x <-> y on a square grid) get the same
    mean to the last bit, as centre sampling gave them. The rim's slivers are then folded
    inwards (:func:`_fold_rim_slivers`), which keeps the volume.
    """
    s = _CAP_SUBSAMPLES
    half = (np.arange(s // 2) + 0.5) / s * dx
    o = np.concatenate([-half[::-1], half])  # exactly antisymmetric
    a = math.sqrt(2.0 * R * H - H * H)
    h = np.zeros((y.size, x.size))
    cols = np.flatnonzero(np.abs(x) < a + dx)
    rows = np.flatnonzero(np.abs(y) < a + dx)
    if cols.size == 0 or rows.size == 0:
        return h
    X2 = np.sort((x[cols, None] + o[None, :]) ** 2, axis=1)  # [ncols, s]
    Y2 = np.sort((y[rows, None] + o[None, :]) ** 2, axis=1)  # [nrows, s]
    chunk = max(1, 2_000_000 // (cols.size * s * s))  # rows per block: bounded memory
    for j0 in range(0, rows.size, chunk):
        r2 = Y2[j0:j0 + chunk, None, :, None] + X2[None, :, None, :]  # [rows, cols, s (y), s (x)]
        f = np.maximum(np.sqrt(np.maximum(R * R - r2, 0.0)) - (R - H), 0.0)
        f = f + f.swapaxes(-1, -2)
        h[rows[j0:j0 + chunk, None], cols[None, :]] = f.sum(axis=(-2, -1)) / (2.0 * s * s)
    return _fold_rim_slivers(h, x, y, dx, a)


def _fold_rim_slivers(h: np.ndarray, x: np.ndarray, y: np.ndarray, dx: float, a: float) -> np.ndarray:
    """Move the mass of cells whose centre lies outside the footprint (radius ``a``) inwards.

    The footprint's edge clips slivers off cells whose centre is outside it: a sliver holds a
    thickness down to 1e-7 m next to a cell a thousand times thicker, and the finite-volume
    scheme's pressure through their face (g (h_in^2 - h_out^2) / (2 dx h_sliver), per unit
    mass) started a pile far below threshold (the flat pile of tests/test_godunov.py). Each such
    cell's mass goes one cell towards the centre (diagonally; along the axis from the rows and
    columns next to it), outermost first, until it reaches a cell whose centre is inside: the
    volume stays exact, the footprint is that of centre sampling, and every cell at the rim
    holds at least its own mean. The order (by radius, then |y|, |x|) and the single source per
    step keep mirror and transposed cells bit-identical.
    """
    h = h.copy()
    jj, ii = np.nonzero(h > 0)
    X, Y = x[ii], y[jj]
    r2 = X * X + Y * Y
    out = r2 >= a * a
    if not out.any():
        return h
    jj, ii, X, Y, r2 = jj[out], ii[out], X[out], Y[out], r2[out]
    # one step towards the centre in each coordinate that is more than half a cell off its axis
    tol = 0.5 * dx * (1.0 + 1e-9)
    sx = np.where(np.abs(X) > tol, -np.sign(X), 0.0).astype(int)
    sy = np.where(np.abs(Y) > tol, -np.sign(Y), 0.0).astype(int)
    # x runs along the columns (i), y along the rows (j); grid() has increasing coordinates
    for k in np.lexsort((np.abs(X), np.abs(Y), -r2)):  # outermost first
        j, i = jj[k], ii[k]
        if sx[k] == 0 and sy[k] == 0:  # the centre cell itself (cannot be outside); keep
            continue
        h[j + sy[k], i + sx[k]] += h[j, i]
        h[j, i] = 0.0
    return h


def initial_thickness(scene: Scene) -> np.ndarray:
    """Initial thickness on the grid, [ny, nx] in m: release plus layer.

    Every cell holds the release's mean over the cell, so that the grid holds the release's
    volume. A box: the fraction of the cell it covers times its thickness, exact (sampled at the
    centres, a box whose faces fell between centres gained 2.5-3.8 %, QA). A cap: the mean of
    8 x 8 midpoints per cell, the slivers of cells whose centre lies outside the footprint moved
    into the cells inside (:func:`_fold_rim_slivers`; the footprint is that of centre sampling);
    measured on the paper's three caps over grid offsets, its volume is
    within 0.004 % of pi H^2 (3R - H) / 3 down to the coarsest grid accepted (10 cells across),
    within 0.0004 % from 3 mm cells down and 0.0001 % from 1.5 mm (sampled at the centres, as it
    was: up to 1.3 % off at 10 cells across, 0.55 % for the small cap at 6 mm, 0.014 % at 1.5 mm).
    A file is the grid (:func:`_file_release_and_info`).
    """
    rel = scene.release
    if rel.shape == "file":
        h = _file_release(scene).copy()
    elif rel.shape == "box":
        x, y = grid(scene)
        dx = scene.numerics.dx_m
        h = rel.thickness_m * (_overlap(y, dx, -rel.width_m / 2, rel.width_m / 2)[:, None]
                               * _overlap(x, dx, -rel.length_m, 0.0)[None, :])
    elif rel.shape == "cap":
        x, y = grid(scene)
        h = _cap_cell_means(x, y, scene.numerics.dx_m, rel.sphere_radius_m, rel.height_m)
    else:
        x, y = grid(scene)
        h = np.zeros((y.size, x.size))
    return h + layer_thickness(scene)
