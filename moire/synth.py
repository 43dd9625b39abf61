"""Synthetic fringe-projection images from a known thickness field.

Used by the tests, the benchmarks and ``sample_frames/``. The model is the
paper's set-up (section 2.2): a camera on the normal of the plane, a grid of
lines projected at an angle, so that a layer of thickness ``h`` moves the
lines sideways along the projection direction.

Camera model, per pixel (image coordinates, pixels, ``[y, x]`` arrays)::

    I = Q( gamma_curve( blur( R * (ambient + lit * illum * P(phi)) ) ) + noise )

* ``P(phi)`` the projected line profile: a square wave of duty ``line_duty``
  softened by the projector's defocus, i.e. its Fourier series with
  harmonics attenuated by ``exp(-(n*line_softness)**2 / 2)`` - a real line
  grid is not a sinusoid, its 2nd and 3rd harmonics are strong;
* ``phi = 2 pi (kx x + ky y) + phase0 + phase_of_height(h_seen)``;
* ``illum`` a smooth non-uniform illumination (linear gradient + vignetting);
* ``R`` the reflectance: the rough plane's (with a fixed texture) or the
  grains' (another level, with a texture that changes from frame to frame);
* ``lit`` 0 in cast shadows: points whose ray towards the projector is
  blocked by a steeper part of the mass; there only ``ambient`` light is left;
* Gaussian defocus blur, a gamma curve, Gaussian sensor noise (read noise +
  shot noise), quantisation to 8 or 16 bits.

Projection model (pluggable)
----------------------------
``phase_of_height`` maps the thickness seen by a pixel (m) to its phase shift
(rad). The default is the linear crossed-axes small-height law of the paper,
``dphi = +k h`` with ``k = 2 pi tan(projector_angle) / (period_px *
pixel_size_m)``: the ray that reaches a point at height ``h`` left the
reference plane ``h tan(angle)`` further along the projection direction. Any
callable can be passed instead, e.g. the exact parallel-axes relation
``lambda h: -w0 * D * h / (L - h)``. ``lateral_shift(h, xpix, ypix) -> (dx,
dy)`` (pixels) says that the camera pixel at ``(x, y)`` sees the surface
point at ``(x + dx, y + dy)`` (parallel axes: ``dx = -(x - x_axis) h / L``);
the seen thickness is then found by fixed-point iteration. Shadows are cast
along the carrier direction (the projector lies on the ``-carrier`` side).
With ``FringeGeometry.chirp`` the projected grid is non-uniform (crossed
axes): ``phase_of_height / (2 pi f0)`` is then the sideways shift ``s`` (px)
of the ray, and the true phase shift is ``phi0(u + s) - phi0(u)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterator, Sequence

import numpy as np
from scipy import ndimage

__all__ = [
    "FringeGeometry",
    "CameraModel",
    "SynthFrame",
    "render",
    "render_movie",
    "linear_phase",
    "spreading_release",
    "cap_profile",
    "plate_profile",
]


@dataclass(frozen=True)
class FringeGeometry:
    """Geometry of the projected grid on the reference plane.

    Parameters
    ----------
    period_px : float
        Fringe period on the reference plane, pixels.
    direction_rad : float
        Direction of the carrier wave vector in the image (0: along +x, i.e.
        vertical lines whose phase grows with the column; pi/2: horizontal
        lines). The projector lies on the ``-direction`` side.
    pixel_size_m : float
        Size of one pixel on the plane, m.
    projector_angle_rad : float
        Angle of the projected rays from the camera axis (the plane normal), rad.
    phase0_rad : float
        Phase of the grid at pixel (0, 0), rad.
    chirp : float
        Relative change of the fringe frequency across the image along the
        carrier (crossed optical axes: the projected grid is not uniform on
        the plane). The local frequency is ``f0 (1 + chirp u / U)`` with ``u``
        the position along the carrier from the image centre and ``U`` the
        image's extent; 0 for a uniform grid (parallel axes).
    """

    period_px: float = 10.0
    direction_rad: float = 0.0
    pixel_size_m: float = 0.8e-3
    projector_angle_rad: float = float(np.arctan(0.7))
    phase0_rad: float = 0.3
    chirp: float = 0.0

    @property
    def phase_per_m(self) -> float:
        """Linear phase-to-thickness factor k (rad/m) of the default model."""
        return 2 * np.pi * np.tan(self.projector_angle_rad) / (self.period_px * self.pixel_size_m)

    @property
    def carrier_cycles_per_px(self) -> tuple[float, float]:
        """(kx, ky) of the carrier, cycles per pixel."""
        f = 1.0 / self.period_px
        return f * np.cos(self.direction_rad), f * np.sin(self.direction_rad)


@dataclass(frozen=True)
class CameraModel:
    """Illumination, surface and camera imperfections (all dimensionless).

    Parameters
    ----------
    line_duty : float
        Bright fraction of each projected line period.
    line_softness : float
        Defocus of the projected lines, in units of the fundamental's phase:
        harmonic n is attenuated by exp(-(n s)^2/2). 0.35 keeps a 2nd harmonic
        at ~80 % and a 3rd at ~58 % of a square wave's.
    n_harmonics : int
        Harmonics kept in the line profile.
    brightness : float
        Linear signal of a lit bright line on the plane (fraction of full scale).
    illumination_gradient : float
        Relative change of the illumination across the image along x (0.3:
        +-30 %); ``vignetting`` adds a radial fall-off.
    vignetting : float
    ambient : float
        Light that reaches shadows (fraction of the projector's).
    plane_reflectance, grain_reflectance : float
        Reflectances of the rough plane and of the granular material.
    plane_texture, grain_texture : float
        Relative RMS of the reflectance texture (plane: fixed; grains: new in
        every frame, they rearrange while flowing).
    grain_threshold_m : float
        Thickness above which a pixel shows grains, m.
    gamma : float
        Camera response exponent applied to the normalised signal.
    blur_px : float
        Gaussian sigma of the camera's defocus blur, pixels.
    read_noise : float
        Gaussian noise, fraction of full scale.
    shot_noise : float
        Signal-dependent noise: std = shot_noise * sqrt(signal).
    bits : {8, 16}
        Quantisation.
    """

    line_duty: float = 0.5
    line_softness: float = 0.35
    n_harmonics: int = 7
    brightness: float = 0.8
    illumination_gradient: float = 0.3
    vignetting: float = 0.15
    ambient: float = 0.06
    plane_reflectance: float = 1.0
    grain_reflectance: float = 0.8
    plane_texture: float = 0.05
    grain_texture: float = 0.05
    grain_threshold_m: float = 0.2e-3
    gamma: float = 0.9
    blur_px: float = 0.7
    read_noise: float = 0.006
    shot_noise: float = 0.006
    bits: int = 8


@dataclass
class SynthFrame:
    """One rendered image and its ground truth.

    Attributes
    ----------
    image : ndarray uint8 or uint16 (ny, nx)
    thickness : ndarray float64 (ny, nx)
        Thickness seen by each pixel, m (after any lateral shift).
    phase : ndarray float64 (ny, nx)
        True phase shift against the reference plane, rad.
    shadow : ndarray bool (ny, nx)
        Pixels the projector cannot reach.
    """

    image: np.ndarray
    thickness: np.ndarray
    phase: np.ndarray
    shadow: np.ndarray


def linear_phase(geometry: FringeGeometry) -> Callable[[np.ndarray], np.ndarray]:
    """The default projection model: ``dphi = k h`` (rad), k from the geometry."""
    k = geometry.phase_per_m
    return lambda h: k * np.asarray(h, dtype=np.float64)


def _line_profile(phi: np.ndarray, cam: CameraModel) -> np.ndarray:
    """Softened square wave in [0, 1] (Fourier series of a line grid)."""
    d = cam.line_duty
    out = np.full(phi.shape, d, dtype=np.float64)
    for n in range(1, cam.n_harmonics + 1):
        a = 2.0 / (n * np.pi) * np.sin(n * np.pi * d) * np.exp(-0.5 * (n * cam.line_softness) ** 2)
        out += a * np.cos(n * phi)
    return np.clip(out, 0.0, 1.0)


def _illumination(shape: tuple[int, int], cam: CameraModel) -> np.ndarray:
    ny, nx = shape
    yy, xx = np.mgrid[0:ny, 0:nx].astype(np.float64)
    u = (xx - (nx - 1) / 2) / max(nx, 1)
    v = (yy - (ny - 1) / 2) / max(ny, 1)
    return (1.0 + 2 * cam.illumination_gradient * u) * (1.0 - cam.vignetting * 2 * (u * u + v * v))


def _texture(shape: tuple[int, int], rms: float, rng: np.random.Generator) -> np.ndarray:
    """Multiplicative reflectance texture with ~1 px correlation (beads)."""
    if rms <= 0:
        return np.ones(shape)
    t = ndimage.gaussian_filter(rng.standard_normal(shape), 0.8)
    t *= rms / max(t.std(), 1e-12)
    return 1.0 + t


def _shadow_mask(h: np.ndarray, geometry: FringeGeometry) -> np.ndarray:
    """Pixels whose ray towards the projector is blocked by the surface.

    The ray from a point at height h(p) back towards the projector rises by
    ``s * pixel / tan(angle)`` over ``s`` pixels towards ``-direction``; the
    point is in shadow where the surface there is higher.
    """
    tan_a = np.tan(geometry.projector_angle_rad)
    span = float(np.nanmax(h) - np.nanmin(h))
    if span <= 0 or tan_a <= 0:
        return np.zeros(h.shape, dtype=bool)
    rise_per_px = geometry.pixel_size_m / tan_a
    smax = int(np.ceil(span / rise_per_px)) + 1
    ux, uy = np.cos(geometry.direction_rad), np.sin(geometry.direction_rad)
    ny, nx = h.shape
    yy, xx = np.mgrid[0:ny, 0:nx].astype(np.float64)
    shadow = np.zeros(h.shape, dtype=bool)
    for s in range(1, smax + 1):
        hs = ndimage.map_coordinates(h, [yy - s * uy, xx - s * ux], order=1, mode="nearest")
        shadow |= hs > h + s * rise_per_px
    return shadow


def _seen_thickness(h: np.ndarray, lateral_shift, max_iter: int = 4) -> np.ndarray:
    if lateral_shift is None:
        return h
    ny, nx = h.shape
    yy, xx = np.mgrid[0:ny, 0:nx].astype(np.float64)
    seen = h
    for _ in range(max_iter):
        dx, dy = lateral_shift(seen, xx, yy)
        seen = ndimage.map_coordinates(h, [yy + dy, xx + dx], order=1, mode="nearest")
    return seen


def render(
    h: np.ndarray | None,
    geometry: FringeGeometry = FringeGeometry(),
    camera: CameraModel = CameraModel(),
    *,
    shape: tuple[int, int] | None = None,
    seed: int = 0,
    frame_seed: int | None = None,
    phase_of_height: Callable[[np.ndarray], np.ndarray] | None = None,
    lateral_shift: Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]] | None = None,
    shadows: bool = True,
) -> SynthFrame:
    """Render one camera image of the plane carrying the thickness ``h``.

    Parameters
    ----------
    h : ndarray (ny, nx) or None
        Thickness normal to the plane at each pixel, m; None (or zeros) for
        the reference image of the flat plane.
    geometry : FringeGeometry
    camera : CameraModel
    shape : (ny, nx), optional
        Image shape when ``h`` is None.
    seed : int
        Seed of everything fixed in the set-up (the plane's texture); the
        reference and the frames of one movie must share it.
    frame_seed : int, optional
        Seed of what changes per frame (sensor noise, grain texture);
        default ``seed + 1``.
    phase_of_height : callable h -> dphi, optional
        Projection model (rad from m); default :func:`linear_phase`.
    lateral_shift : callable (h, xpix, ypix) -> (dx, dy), optional
        Pixel ``(x, y)`` sees the surface point ``(x + dx, y + dy)``.
    shadows : bool
        Cast shadows (set False to isolate other effects).

    Returns
    -------
    SynthFrame
    """
    if h is None:
        if shape is None:
            raise ValueError("give h or shape")
        h = np.zeros(shape)
    h = np.asarray(h, dtype=np.float64)
    shape = h.shape
    ny, nx = shape
    fixed = np.random.default_rng(seed)
    rng = np.random.default_rng(seed + 1 if frame_seed is None else frame_seed)
    seen = _seen_thickness(h, lateral_shift)
    model = phase_of_height or linear_phase(geometry)
    dphi = np.asarray(model(seen), dtype=np.float64)
    kx, ky = geometry.carrier_cycles_per_px
    yy, xx = np.mgrid[0:ny, 0:nx].astype(np.float64)
    if geometry.chirp == 0.0:
        phi = 2 * np.pi * (kx * xx + ky * yy) + geometry.phase0_rad + dphi
    else:
        # non-uniform grid: the ray reaching height h left the plane s = dphi / (2 pi f0) pixels further
        # along the carrier, where the grid's phase is phi0(u + s); the true shift is phi0(u + s) - phi0(u)
        ux, uy = np.cos(geometry.direction_rad), np.sin(geometry.direction_rad)
        u = (xx - (nx - 1) / 2) * ux + (yy - (ny - 1) / 2) * uy
        extent = abs(nx * ux) + abs(ny * uy)
        f0 = 1.0 / geometry.period_px

        def phi0(v):
            return 2 * np.pi * f0 * (v + geometry.chirp * v * v / (2 * extent)) + geometry.phase0_rad

        s = dphi / (2 * np.pi * f0)
        phi = phi0(u + s)
        dphi = phi - phi0(u)
    shadow = _shadow_mask(seen, geometry) if shadows else np.zeros(shape, dtype=bool)
    plane_tex = _texture(shape, camera.plane_texture, fixed)
    grains = seen > camera.grain_threshold_m
    refl = camera.plane_reflectance * plane_tex
    if grains.any():
        grain_tex = _texture(shape, camera.grain_texture, rng)
        refl = np.where(grains, camera.grain_reflectance * grain_tex, refl)
    light = camera.ambient + (~shadow) * _illumination(shape, camera) * _line_profile(phi, camera)
    signal = camera.brightness * refl * light
    if camera.blur_px > 0:
        signal = ndimage.gaussian_filter(signal, camera.blur_px, mode="nearest")
    signal = np.clip(signal, 0.0, None) ** camera.gamma
    noise = camera.read_noise * rng.standard_normal(shape) + camera.shot_noise * np.sqrt(signal) * rng.standard_normal(shape)
    signal = signal + noise
    if camera.bits == 8:
        dtype, top = np.uint8, 255
    elif camera.bits == 16:
        dtype, top = np.uint16, 65535
    else:
        raise ValueError(f"bits must be 8 or 16, got {camera.bits}")
    image = np.clip(np.rint(signal * top), 0, top).astype(dtype)
    return SynthFrame(image=image, thickness=seen, phase=dphi, shadow=shadow)


def render_movie(
    hs: Sequence[np.ndarray] | Iterator[np.ndarray],
    geometry: FringeGeometry = FringeGeometry(),
    camera: CameraModel = CameraModel(),
    *,
    seed: int = 0,
    **kw,
) -> Iterator[SynthFrame]:
    """Render a series of thickness fields lazily (one frame in memory)."""
    for i, h in enumerate(hs):
        yield render(h, geometry, camera, seed=seed, frame_seed=seed + 1000 + i, **kw)


def cap_profile(x_m: np.ndarray, y_m: np.ndarray, height_m: float, radius_m: float, x0_m: float = 0.0, y0_m: float = 0.0) -> np.ndarray:
    """Spherical cap of height ``height_m`` cut from a sphere of ``radius_m`` (m)."""
    X, Y = np.meshgrid(x_m, y_m)
    r2 = (X - x0_m) ** 2 + (Y - y0_m) ** 2
    z = np.sqrt(np.clip(radius_m**2 - r2, 0, None)) - (radius_m - height_m)
    return np.clip(z, 0.0, None)


def plate_profile(shape: tuple[int, int], box: tuple[int, int, int, int], thickness_m: float) -> np.ndarray:
    """A flat plate of ``thickness_m`` over pixels ``box = (x0, y0, x1, y1)`` (x1, y1 excluded)."""
    h = np.zeros(shape)
    x0, y0, x1, y1 = box
    h[y0:y1, x0:x1] = thickness_m
    return h


def spreading_release(
    x_m: np.ndarray,
    y_m: np.ndarray,
    tau: float,
    *,
    volume_m3: float = 30e-6,
    start_radius_m: float = 0.035,
    end_semi_axes_m: tuple[float, float] = (0.085, 0.055),
    travel_m: float = 0.04,
    power: float = 2.0,
) -> np.ndarray:
    """Paper-like release: a mound spreading and sliding downslope (m).

    ``h = H (1 - rho^2)^p`` on an ellipse of semi-axes (a, b) centred at
    ``xc``; ``tau`` in [0, 1] goes from the released cap (radius
    ``start_radius_m``) to the deposit (``end_semi_axes_m``), and the volume
    is conserved: ``H = (p + 1) V / (pi a b)``. With the defaults H goes from
    23 mm to 6 mm. The progression is eased (fast at first, slowing to rest),
    as in the paper's Fig. 5.
    """
    s = 1.0 - (1.0 - float(np.clip(tau, 0.0, 1.0))) ** 2
    a = start_radius_m + s * (end_semi_axes_m[0] - start_radius_m)
    b = start_radius_m + s * (end_semi_axes_m[1] - start_radius_m)
    xc = s * travel_m
    H = (power + 1) * volume_m3 / (np.pi * a * b)
    X, Y = np.meshgrid(x_m, y_m)
    rho2 = ((X - xc) / a) ** 2 + (Y / b) ** 2
    return H * np.clip(1.0 - rho2, 0.0, None) ** power
