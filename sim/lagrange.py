"""The Lagrangian element scheme for a release on an empty plane (paper, appendix A).

After Wieland, Gray & Hutter (1999) as the paper's appendix A describes it: the mass is cut
into quadrilateral elements (35 x 35 by default) that move and deform with the flow, so dry
ground costs nothing and the front needs no wet/dry treatment.

Discretisation
--------------
* Nodes carry positions ``x_a`` and velocities ``u_a``; elements carry a constant volume
  ``V_e`` and their thickness is ``h_e = V_e / A_e`` with ``A_e`` the area of the
  straight-edged quadrilateral through the four current corner positions (appendix A, step
  ii). The total volume is the sum of the ``V_e`` and never changes: mass is conserved
  exactly, by construction.
* The pressure term ``-K g cos(theta) h grad h = -grad(K g cos(theta) h^2 / 2)`` of eq.
  (3.2) (per unit area, density divided out) is the Galerkin (bilinear finite-element)
  projection onto the nodal basis with a LUMPED mass matrix: with
  ``p_e = K g cos(theta) h_e^2 / 2`` constant on each element, the nodal force is
  ``F_a = sum_e p_e * integral_e grad N_a dA = sum_e p_e dA_e/dx_a`` (for a straight-edged
  quadrilateral the integral of grad N_a is exactly the derivative of the element's area
  with respect to the corner's position), and the lumped nodal mass is
  ``m_a = sum_e V_e / 4`` (constant). The node's thickness gradient is then
  ``grad h_a = -F_a / (K g cos(theta) m_a)``, the lumped projection of ``h grad h`` divided
  by the lumped projection of ``h``. This force is exactly minus the gradient of the
  discrete potential energy ``sum_e K g cos(theta) V_e^2 / (2 A_e)``, so the scheme
  conserves momentum under the pressure forces and has no odd-even decoupling of the
  element thicknesses along a mesh line (a point-wise gradient of a nodal reconstruction
  does); a two-dimensional checkerboard of element pressures on a parallelogram mesh exerts
  no nodal force (the Q1-P0 mode), but node motion cannot create one to first order either.
* The nodal thickness used by the friction law is the lumped (row-sum) projection of the
  element thickness: ``h_a = sum_e V_e / sum_e A_e`` over the (up to four) elements around
  the node, the mean thickness of the node's dual cell.
* Free edge: outside the mesh the thickness is zero. Integrating the Galerkin pressure term
  by parts, the boundary integral vanishes because ``h = 0`` there, and what is left is the
  outward push ``p_e * (outward normal) * (edge length) / 2`` that an edge element exerts on
  each of the two nodes of its free side: the pressure gradient at an edge node is the
  drop of ``p`` from its elements' value to zero across the free edge, i.e. the thickness
  falls from ``h_e`` to zero over the edge elements. No ghost values, no extrapolation.
  (For a linear ramp across the edge element this push is half the exact one, because the
  lumped edge node carries half the element's volume where a ramp has a quarter: the free
  edge converges at first order in the element size, like the rest.)
  For the output the bilinear reconstruction takes ``h = 0`` at the free-edge nodes.
* Mesh sides that lie on the domain boundary (a box release spanning the whole width) are
  lines of symmetry: the normal velocity is zero and the normal pressure force is taken by
  the mirror element, which is what the finite-volume solver's zero-gradient open boundary
  does with a state uniform along that side.
* Time stepping: appendix A's steps i)-iii) with the force of step iii) evaluated on the
  geometry of step i), i.e. the semi-implicit (symplectic) Euler scheme. It is written
  here velocity-first: all forces and the friction regime come from the state at the start
  of the step (``x^n, u^n``), then ``u^{n+1} = u^n + dt F^n`` and
  ``x^{n+1} = x^n + dt u^{n+1}``. ``alpha = 1`` (the material derivative has no
  profile coefficient). By default each step is 0.9 (``numerics.lagrange_cfl``) of the mesh's
  stability bound at its start, at most 0.9 of the initial mesh's, and shortened to end on the
  output times; a fixed step (appendix
  A's 5e-4 s: ``numerics.lagrange_dt_s = 5e-4``; also shortened to end on the output times
  and t_end, where it does not divide them) is checked against the bound
  ``dt <= min_e A_e / (d_e sqrt(K g cos(theta) h_e))`` (``d_e`` the longer diagonal), the
  limit of the symplectic scheme for the element's gravity waves, tightened where the
  viscosity acts to ``4 (w_e dt)^2 + 2 gam dt <= 4`` (``w_e`` the inverse of the bound above,
  ``gam`` the largest explicit damping rate of the element's corners), at the start (bad
  input) and at every step (blow-up).
* Numerical viscosity, in the weakening branch of the friction law only. Appendix A's scheme
  has no dissipation at all, and for ``Fr < beta`` the friction law of eqs 3.6-3.7 is
  velocity-weakening: it jumps from ``mu_start`` at rest to about ``mu_stop`` once moving
  (``gamma = 1e-3``), so the static/flowing interfaces of a spreading cap (the rear region
  that rests after its backward spread and restarts, the rear that stops) are resolved node
  by node: every stick or slip of one node is an impulse that leaves element-scale noise, no
  physical term damps it, and its slopes are of the order of the static margin
  ``mu_start - tan(theta)`` (0.025 at 23 deg) whatever the element size. Rear nodes then stop
  early on a noisy local gradient while thicker than ``h_stop(theta)``, and the static rule
  freezes the noise: the medium cap's rear at 23 deg rested 2-3 % thicker than the
  finite-volume deposit at 35, 70 and 140 elements alike, with one element of the second
  ring 8 % above it at 35 x 35 (first order in the element size); the time step played no
  part (the same figures from 1e-3 to 1.25e-4 s). The finite-volume scheme has the same
  switching but damps grid-scale noise through its upwind dissipation. So at the nodes with
  ``Fr < beta`` (at rest included) the scheme adds a viscosity ``nu = C c l``
  (``c = sqrt(K g cos(theta) h)``, ``l`` the local edge length, ``C = 1/2`` the first-order
  upwind value, :data:`VISCOSITY`): ``C c_a`` times the second difference of the velocity
  along each of the two mesh lines through the node, i.e. ``nu d2u/ds2``. It is consistent
  (``O(l)``, vanishing under refinement), zero for a velocity linear along a mesh line, zero
  when all nodes rest (so it cannot make a resting mass creep), and absent along a mesh line
  that ends at the node (at a free edge a one-sided difference would be a first derivative,
  an ``O(1)`` drag on a spreading front); the mirror node stands in on a line of symmetry.
  Where ``Fr >= beta`` and under Coulomb friction (no weakening branch, no switching noise)
  the scheme stays dissipation-free. With it the medium cap's deposit thickness agrees with
  the finite-volume one to 0.5 % along the centre line, and its largest thickness moves by
  1.3 % as C goes from 1/4 to 1 (2.79 to 2.75 mm, 35 x 35; measured). The viscous rate
  enters the stability bound below.
* Friction (section 3.2, ``sim.friction``): the regime is decided from the state at the start
  of the step. A node at rest (``u^n = 0`` exactly) stays exactly at rest while the driving
  acceleration ``|g cos(theta) (tan(theta) e_x - K grad h)|`` does not exceed
  ``mu_start(h) g cos(theta)`` (eq. 3.7); above it, it starts with ``mu_start``. A moving node
  gets ``mu(h, Fr)`` with ``Fr = |u^n| / sqrt(g h)`` (the paper's definition, no cos(theta)).
  Friction shrinks the provisional velocity along its own direction and stops the node if it
  would reverse it: it never reverses a velocity.
* Element inversion (an element whose area turns non-positive, whose quadrilateral twists
  into a bow-tie, or which collapses below 1e-3 of its initial area) stops the run with the
  time and the element named (``LagrangeBlowUp``, ``one_line = True``).
* Output: each element is cut into sub-quadrilaterals about one grid cell long along its
  (straight) iso-parametric lines; the element's volume is shared among them in proportion
  to a bounded reconstruction (the bilinear nodal thickness, zero at free-edge nodes, scaled
  to the element's volume and blended with the element's constant thickness so that it never
  exceeds the largest of the element's and its corners' values), and each
  sub-quadrilateral's volume is spread over the finite-volume grid cells by its exact
  polygon-cell overlap (Green's theorem on each cell). A dart (an element with one re-entrant
  corner, which the stepping allows: only two make a bow-tie) is the exception: its bilinear
  map folds over near that corner, so its iso-parametric sub-quadrilaterals overlap with
  areas of both signs (dropping the negative ones gained ~1e-6 of the total volume on
  strongly deformed meshes); it is cut along the diagonal from the re-entrant corner into
  two triangles that tile it exactly, and its constant thickness ``V_e / A_e`` is spread
  over sub-triangles about one cell long. Volume inside the domain is kept to round-off
  (~1e-15 relative, measured); velocities are rasterised as momentum / volume. Mass carried
  beyond the domain is not drawn (as mass leaves the finite-volume grid through an open
  boundary).

Kernels take plain arrays and numbers and know nothing of scenes, files or progress bars.
"""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass

import numpy as np
from numba import njit

from moire.movie import InputError
from sim.friction import G, mu_dynamic_nb, mu_start_nb
from sim.godunov import H_DRY

__all__ = [
    "G",
    "LagrangeBlowUp",
    "LagrangeMesh",
    "mesh_rectangle",
    "mesh_disc",
    "element_areas",
    "element_volumes",
    "stability_dt",
    "advance",
    "nodal_mass",
    "reconstruction_thickness",
    "rasterise",
    "run_mesh",
    "check_lagrange_scene",
    "build_mesh",
    "simulate_lagrange",
]


# Status codes returned by the stepping kernel.
_RUNNING, _AT_REST, _INVERTED, _UNSTABLE, _NONFINITE = 0, 1, 2, 3, 4

#: An element whose area falls below this fraction of its initial area has collapsed
#: (its thickness has grown 1000-fold): reported as an inversion.
COLLAPSE_FRACTION = 1e-3

#: Coefficient C of the scheme's numerical viscosity ``nu = C c l`` (``c = sqrt(K g cos(theta)
#: h)``, ``l`` the length of a mesh edge): 1/2 is the viscosity of a first-order upwind scheme
#: for waves of speed ``c`` on cells of size ``l`` (the finite-volume solver's own order of
#: dissipation). 0 gives the dissipation-free scheme of appendix A.
VISCOSITY = 0.5


class LagrangeBlowUp(RuntimeError):
    """Numerical failure of the Lagrangian scheme: element inversion or broken stability.

    Attributes
    ----------
    one_line : bool
        Always True: the CLI prints the message on one line and exits with status 1.
    time_s : float
        Simulated time at which the failure was detected, s.
    element : tuple of int
        (row, column) of the element in the mesh (row along y, column along x).
    reason : str
        ``"inverted"``, ``"collapsed"``, ``"twisted"``, ``"unstable"`` or ``"non-finite"``.
    """

    one_line = True

    def __init__(self, message: str, time_s: float, element: tuple[int, int], reason: str):
        super().__init__(message)
        self.time_s = float(time_s)
        self.element = (int(element[0]), int(element[1]))
        self.reason = reason


@dataclass(frozen=True)
class LagrangeMesh:
    """A quadrilateral element mesh laid over a release.

    Parameters
    ----------
    x, y : ndarray (nny, nnx)
        Initial node positions, m (row index along y, column index along x).
    volume : ndarray (nny - 1, nnx - 1)
        Element volumes, m^3 (constant during the flow).
    symmetric : tuple of 4 bool
        Whether the mesh side lies on a line of symmetry (domain boundary) instead of being a
        free edge, in the order (x_lo side = column 0, x_hi = last column, y_lo = row 0,
        y_hi = last row).
    """

    x: np.ndarray
    y: np.ndarray
    volume: np.ndarray
    symmetric: tuple = (False, False, False, False)

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns) of elements."""
        return self.volume.shape


# ----------------------------------------------------------------------------- meshes
def mesh_rectangle(x0: float, x1: float, y0: float, y1: float, nx: int, ny: int):
    """Nodes of a regular nx x ny element mesh over a rectangle.

    Parameters
    ----------
    x0, x1, y0, y1 : float
        Rectangle bounds, m.
    nx, ny : int
        Elements along x and y.

    Returns
    -------
    xn, yn : ndarray (ny + 1, nx + 1)
        Node positions, m.
    """
    xs = np.linspace(x0, x1, nx + 1)
    ys = np.linspace(y0, y1, ny + 1)
    xn, yn = np.meshgrid(xs, ys)
    return xn.copy(), yn.copy()


def mesh_disc(cx: float, cy: float, radius, n: int):
    """Nodes of an n x n element mesh over a disc (or a star-shaped footprint).

    The square [-1, 1]^2 is mapped onto the unit disc by the elliptical grid map
    ``X = u sqrt(1 - v^2/2), Y = v sqrt(1 - u^2/2)``: smooth inside (mesh lines bend gently,
    no kinks along the diagonals, no singular centre), the four mesh corners land on the
    circle at +-45 deg. The disc is then scaled by ``radius`` (a function of the polar
    angle for a star-shaped footprint).

    Parameters
    ----------
    cx, cy : float
        Centre, m.
    radius : float or callable
        Disc radius in m, or ``radius(phi) -> r`` (vectorised, phi in rad) for a
        star-shaped footprint.
    n : int
        Elements along each mesh direction.

    Returns
    -------
    xn, yn : ndarray (n + 1, n + 1)
        Node positions, m.
    """
    s = np.linspace(-1.0, 1.0, n + 1)
    u, v = np.meshgrid(s, s)
    X = u * np.sqrt(1.0 - 0.5 * v * v)
    Y = v * np.sqrt(1.0 - 0.5 * u * u)
    if callable(radius):
        r = radius(np.arctan2(Y, X))
    else:
        r = float(radius)
    return cx + r * X, cy + r * Y


@njit(cache=True)
def _quad_area(x0, y0, x1, y1, x2, y2, x3, y3):
    # Shoelace for a quadrilateral with corners 0-1-2-3 counter-clockwise: half the cross
    # product of the diagonals.
    return 0.5 * ((x2 - x0) * (y3 - y1) - (x3 - x1) * (y2 - y0))


@njit(cache=True)
def element_areas(xn, yn):
    """Signed areas of the straight-edged quadrilateral elements.

    Parameters
    ----------
    xn, yn : ndarray (nny, nnx)
        Node positions, m.

    Returns
    -------
    ndarray (nny - 1, nnx - 1)
        Areas, m^2 (positive for counter-clockwise corners (j,i), (j,i+1), (j+1,i+1), (j+1,i)).
    """
    ny, nx = xn.shape[0] - 1, xn.shape[1] - 1
    a = np.empty((ny, nx))
    for j in range(ny):
        for i in range(nx):
            a[j, i] = _quad_area(xn[j, i], yn[j, i], xn[j, i + 1], yn[j, i + 1],
                                 xn[j + 1, i + 1], yn[j + 1, i + 1], xn[j + 1, i], yn[j + 1, i])
    return a


def _gauss(order: int):
    g, w = np.polynomial.legendre.leggauss(order)
    return g, w


def element_volumes(xn: np.ndarray, yn: np.ndarray, thickness_at, order: int = 6) -> np.ndarray:
    """Volumes of the elements under a thickness field, by Gauss quadrature.

    The element is the bilinear image of the reference square; the integral of ``h0`` over it
    uses ``order x order`` Gauss-Legendre points with the bilinear Jacobian.

    Parameters
    ----------
    xn, yn : ndarray (nny, nnx)
        Node positions, m.
    thickness_at : callable
        ``thickness_at(X, Y) -> h`` in m at arbitrary points (vectorised).
    order : int
        Gauss points per direction.

    Returns
    -------
    ndarray (nny - 1, nnx - 1)
        Element volumes, m^3.
    """
    g, w = _gauss(order)
    # corners: 0 (j,i), 1 (j,i+1), 2 (j+1,i+1), 3 (j+1,i)
    cx = np.stack([xn[:-1, :-1], xn[:-1, 1:], xn[1:, 1:], xn[1:, :-1]], axis=-1)
    cy = np.stack([yn[:-1, :-1], yn[:-1, 1:], yn[1:, 1:], yn[1:, :-1]], axis=-1)
    vol = np.zeros((xn.shape[0] - 1, xn.shape[1] - 1))
    xis = np.array([-1.0, 1.0, 1.0, -1.0])
    etas = np.array([-1.0, -1.0, 1.0, 1.0])
    for a, wa in zip(g, w):
        for b, wb in zip(g, w):
            N = 0.25 * (1 + xis * a) * (1 + etas * b)
            dNdxi = 0.25 * xis * (1 + etas * b)
            dNdeta = 0.25 * etas * (1 + xis * a)
            X = cx @ N
            Y = cy @ N
            J = (cx @ dNdxi) * (cy @ dNdeta) - (cx @ dNdeta) * (cy @ dNdxi)
            vol += wa * wb * np.asarray(thickness_at(X, Y), dtype=np.float64) * J
    return vol


@njit(cache=True)
def _line_term(xa, ya, xp, yp, xm, ym, ua, up, um, va, vp, vm, cc):
    # C c times the second difference of the velocity along one mesh line through a node
    # (neighbours p ahead, m behind): C c ((u_p - u_a)/l_p + (u_m - u_a)/l_m), i.e.
    # nu d2u/ds2 with nu = C c (l_p + l_m)/2; it vanishes for a velocity linear along the line
    lp = math.hypot(xp - xa, yp - ya)
    lm = math.hypot(xm - xa, ym - ya)
    ax = cc * ((up - ua) / lp + (um - ua) / lm)
    ay = cc * ((vp - va) / lp + (vm - va) / lm)
    return ax, ay, cc * (1.0 / lp + 1.0 / lm)


@njit(cache=True)
def _viscous_forces(xn, yn, un, vn, mass, anode, sym, c2, visc, fric, g, fx, fy, rate):
    # The scheme's numerical viscosity (see the module docstring), added to the nodal forces
    # ``fx, fy`` (N per unit density: m_a times the acceleration); ``rate`` receives the node's
    # largest damping rate sum C c / l (the stability bound's). At a node with both
    # neighbours along a mesh line, C c_a times the second difference of u along that line;
    # none along a line that ends at the node (a free edge: a one-sided difference there
    # would be a first derivative, an O(1) drag on a spreading front that no refinement
    # removes). On a line of symmetry the mirror node stands in for the missing one.
    nny, nnx = xn.shape
    weakening = fric[0] == 0.0  # Pouliquen's law; Coulomb friction has no weakening branch
    beta = fric[5]
    for j in range(nny):
        for i in range(nnx):
            rate[j, i] = 0.0
            hn = mass[j, i] / anode[j, i]
            if not (weakening and math.hypot(un[j, i], vn[j, i]) < beta * math.sqrt(g * hn)):
                continue  # Fr >= beta (or Coulomb friction): no viscosity at this node
            cc = visc * math.sqrt(c2 * hn)
            ax = 0.0
            ay = 0.0
            r = 0.0
            xa, ya, ua, va = xn[j, i], yn[j, i], un[j, i], vn[j, i]
            # along the mesh line of constant row j (index i)
            if 0 < i < nnx - 1:
                tx, ty, tr = _line_term(xa, ya, xn[j, i + 1], yn[j, i + 1], xn[j, i - 1], yn[j, i - 1],
                                        ua, un[j, i + 1], un[j, i - 1], va, vn[j, i + 1], vn[j, i - 1], cc)
                ax += tx
                ay += ty
                r += tr
            elif nnx > 1 and ((i == 0 and sym[0] != 0) or (i == nnx - 1 and sym[1] != 0)):
                ib = 1 if i == 0 else nnx - 2
                # mirror across a side x = const: x mirrored, u_x reversed, u_y kept
                tx, ty, tr = _line_term(xa, ya, xn[j, ib], yn[j, ib], 2 * xa - xn[j, ib], yn[j, ib],
                                        ua, un[j, ib], -un[j, ib], va, vn[j, ib], vn[j, ib], cc)
                ax += tx
                ay += ty
                r += tr
            # along the mesh line of constant column i (index j)
            if 0 < j < nny - 1:
                tx, ty, tr = _line_term(xa, ya, xn[j + 1, i], yn[j + 1, i], xn[j - 1, i], yn[j - 1, i],
                                        ua, un[j + 1, i], un[j - 1, i], va, vn[j + 1, i], vn[j - 1, i], cc)
                ax += tx
                ay += ty
                r += tr
            elif nny > 1 and ((j == 0 and sym[2] != 0) or (j == nny - 1 and sym[3] != 0)):
                jb = 1 if j == 0 else nny - 2
                # mirror across a side y = const: y mirrored, u_x kept, u_y reversed
                tx, ty, tr = _line_term(xa, ya, xn[jb, i], yn[jb, i], xn[jb, i], 2 * ya - yn[jb, i],
                                        ua, un[jb, i], un[jb, i], va, vn[jb, i], -vn[jb, i], cc)
                ax += tx
                ay += ty
                r += tr
            fx[j, i] += mass[j, i] * ax
            fy[j, i] += mass[j, i] * ay
            rate[j, i] = r


@njit(cache=True)
def _element_dt(w, gam):
    # largest dt with 4 (w dt)^2 + 2 gam dt <= 4: the symplectic Euler bound of an oscillator of
    # frequency 2 w damped (explicitly) at the rate gam; 1 / w without damping
    return 4.0 / (gam + math.sqrt(gam * gam + 16.0 * w * w))


@njit(cache=True)
def _stability_dt(xn, yn, vol, sym, c2, visc, fric, g):
    # per element: w = d_e sqrt(c2 h_e) / A_e (d_e the longer diagonal), gam the largest
    # viscous damping rate 2 sum C c / l of its corners
    ny, nx = vol.shape
    mass = np.zeros((ny + 1, nx + 1))
    anode = np.zeros((ny + 1, nx + 1))
    for j in range(ny):
        for i in range(nx):
            a = _quad_area(xn[j, i], yn[j, i], xn[j, i + 1], yn[j, i + 1],
                           xn[j + 1, i + 1], yn[j + 1, i + 1], xn[j + 1, i], yn[j + 1, i])
            for dj in range(2):
                for di in range(2):
                    mass[j + dj, i + di] += 0.25 * vol[j, i]
                    anode[j + dj, i + di] += 0.25 * abs(a)
    rate = np.zeros((ny + 1, nx + 1))
    if visc > 0.0:
        z = np.zeros((ny + 1, nx + 1))
        _viscous_forces(xn, yn, z, z, mass, anode, sym, c2, visc, fric, g, z.copy(), z.copy(), rate)
    best = np.inf
    bj, bi = -1, -1
    for j in range(ny):
        for i in range(nx):
            x0, y0 = xn[j, i], yn[j, i]
            x1, y1 = xn[j, i + 1], yn[j, i + 1]
            x2, y2 = xn[j + 1, i + 1], yn[j + 1, i + 1]
            x3, y3 = xn[j + 1, i], yn[j + 1, i]
            a = _quad_area(x0, y0, x1, y1, x2, y2, x3, y3)
            if a <= 0.0 or vol[j, i] <= 0.0:
                continue
            d = max(math.hypot(x2 - x0, y2 - y0), math.hypot(x3 - x1, y3 - y1))
            w = d * math.sqrt(c2 * vol[j, i] / a) / a
            gam = 0.0
            for dj in range(2):
                for di in range(2):
                    gam = max(gam, 2.0 * rate[j + dj, i + di])
            dt = _element_dt(w, gam)
            if dt < best:
                best = dt
                bj, bi = j, i
    return best, bj, bi


def stability_dt(xn, yn, volume, angle_rad: float, K: float = 1.0, g: float = G, visc: float = VISCOSITY,
                 symmetric=(False, False, False, False), fric=None):
    """The largest stable time step of the current mesh.

    Without viscosity ``dt <= min_e A_e / (d_e sqrt(K g cos(theta) h_e))``: the symplectic
    Euler limit ``omega dt <= 2`` for the fastest gravity wave an element carries (``d_e`` its
    longer diagonal, ``h_e = V_e / A_e``, ``omega = 2 w_e``, ``w_e = d_e c_e / A_e``). With the
    numerical viscosity (at the nodes in the weakening branch ``Fr < beta`` of Pouliquen's law, see
    the module docstring), whose fastest (explicit) damping rate at a node is
    ``gam_a = 2 sum C c_a / l`` (over the node's mesh-line neighbours), the element's step must
    satisfy
    ``4 (w_e dt)^2 + 2 gam dt <= 4`` (the bound of the damped oscillator under this
    scheme; ``gam`` the largest of the element's corners), i.e.
    ``dt <= 4 / (gam + sqrt(gam^2 + 16 w_e^2))``.

    Parameters
    ----------
    xn, yn : ndarray (nny, nnx)
        Node positions, m.
    volume : ndarray (nny - 1, nnx - 1)
        Element volumes, m^3.
    angle_rad : float
        Plane inclination, rad.
    K : float
        Earth-pressure coefficient.
    g : float
        Gravity, m/s^2.
    visc : float
        Coefficient C of the numerical viscosity (:data:`VISCOSITY`; 0 for none).
    symmetric : tuple of 4 bool
        Mesh sides on lines of symmetry (see :class:`LagrangeMesh`).
    fric : ndarray, optional
        ``sim.friction.friction_params``: the viscosity where that law puts it for nodes at
        rest (everywhere for Pouliquen's law, nowhere for Coulomb friction). Without it, the
        viscosity is on at every node (the smallest bound).

    Returns
    -------
    dt_max : float
        s.
    element : tuple of int
        (row, column) of the element that sets it.
    """
    if fric is None:
        # a weakening law with an infinite beta: the viscosity on at every node (its largest)
        fr = np.zeros(8)
        fr[5] = np.inf
    else:
        fr = np.ascontiguousarray(fric, dtype=np.float64)
    dt, j, i = _stability_dt(np.ascontiguousarray(xn, dtype=np.float64),
                             np.ascontiguousarray(yn, dtype=np.float64),
                             np.ascontiguousarray(volume, dtype=np.float64),
                             np.array([1 if v else 0 for v in symmetric], dtype=np.int64),
                             K * g * math.cos(angle_rad), float(visc), fr, g)
    return float(dt), (int(j), int(i))


# ----------------------------------------------------------------------------- stepping
@njit(cache=True)
def _corner_test(xa, ya, xb, yb, xc, yc):
    # cross product (b - a) x (c - a) at corner a between its neighbours b (next) and c (prev)
    return (xb - xa) * (yc - ya) - (yb - ya) * (xc - xa)


@njit(cache=True)
def advance(xn, yn, un, vn, vol, area0, mass, sym, fric, angle_rad, K, g, dt, n_steps, stop_at_rest,
            visc=VISCOSITY, fraction=0.0, t_span=0.0, clock=None):
    """Advance the element mesh by up to ``n_steps`` explicit steps, in place.

    Parameters
    ----------
    xn, yn : ndarray (nny, nnx)
        Node positions, m (updated in place).
    un, vn : ndarray (nny, nnx)
        Node velocities along x (downslope) and y, m/s (updated in place).
    vol : ndarray (nny - 1, nnx - 1)
        Element volumes, m^3 (constant).
    area0 : ndarray (nny - 1, nnx - 1)
        Initial element areas, m^2 (collapse test).
    mass : ndarray (nny, nnx)
        Lumped nodal volumes ``sum_e V_e / 4``, m^3.
    sym : ndarray of 4 int
        1 where a mesh side is a line of symmetry: (column 0, last column, row 0, last row).
    fric : ndarray
        Friction parameters of ``sim.friction.friction_params``.
    angle_rad, K, g, dt : float
        Inclination (rad), pressure coefficient, gravity (m/s^2), time step (s).
    n_steps : int
        Steps to take.
    stop_at_rest : bool
        Return as soon as every node is at rest after a step.
    visc : float
        Coefficient C of the numerical viscosity ``nu = C c l`` (:data:`VISCOSITY`; 0 for the
        dissipation-free scheme).
    fraction : float
        ``> 0``: an adaptive step, ``fraction`` of the current mesh's stability bound at the
        start of each step, no larger than ``dt`` (then only a cap) and than what is left of
        ``t_span``.
    t_span : float
        ``> 0``: stop once ``t_span`` seconds have passed (or after ``n_steps`` steps).
    clock : ndarray (2,), optional
        Receives the time advanced (s) and the last step (s).

    Returns
    -------
    status : int
        0 ran all steps, 1 every node at rest, 2 element inverted or collapsed,
        3 stability bound broken, 4 non-finite velocity.
    steps : int
        Steps completed (the failure, if any, was detected at the start of step ``steps``).
    ej, ei : int
        Element (row, column) of a failure, -1 otherwise.
    """
    nny, nnx = xn.shape
    ney, nex = nny - 1, nnx - 1
    gc = g * math.cos(angle_rad)
    gs = g * math.sin(angle_rad)
    c2 = K * gc
    fx = np.empty((nny, nnx))
    fy = np.empty((nny, nnx))
    anode = np.empty((nny, nnx))
    gk = np.empty((nny, nnx))
    wel = np.empty((ney, nex))
    cap = dt
    elapsed = 0.0
    for step in range(n_steps):
        if t_span > 0.0 and t_span - elapsed <= 1e-12 * t_span:
            return _RUNNING, step, -1, -1
        fx[:, :] = 0.0
        fy[:, :] = 0.0
        anode[:, :] = 0.0
        gk[:, :] = 0.0
        # --- element pass: areas, thickness, validity, stability, pressure forces --------
        for j in range(ney):
            for i in range(nex):
                x0 = xn[j, i]
                y0 = yn[j, i]
                x1 = xn[j, i + 1]
                y1 = yn[j, i + 1]
                x2 = xn[j + 1, i + 1]
                y2 = yn[j + 1, i + 1]
                x3 = xn[j + 1, i]
                y3 = yn[j + 1, i]
                a = 0.5 * ((x2 - x0) * (y3 - y1) - (x3 - x1) * (y2 - y0))
                if not (a > COLLAPSE_FRACTION * area0[j, i]):
                    return _INVERTED, step, j, i
                # a bow-tie has two re-entrant corners; one (a dart) keeps a valid area
                neg = 0
                if _corner_test(x0, y0, x1, y1, x3, y3) <= 0.0:
                    neg += 1
                if _corner_test(x1, y1, x2, y2, x0, y0) <= 0.0:
                    neg += 1
                if _corner_test(x2, y2, x3, y3, x1, y1) <= 0.0:
                    neg += 1
                if _corner_test(x3, y3, x0, y0, x2, y2) <= 0.0:
                    neg += 1
                if neg >= 2:
                    return _INVERTED, step, j, i
                h = vol[j, i] / a
                d = max(math.hypot(x2 - x0, y2 - y0), math.hypot(x3 - x1, y3 - y1))
                wel[j, i] = d * math.sqrt(c2 * h) / a  # checked below, with the viscous rate
                # nodal force p_e dA_e/dx_a (Galerkin pressure term), p = K g cos h^2 / 2
                p = 0.5 * c2 * h * h
                fx[j, i] += p * 0.5 * (y1 - y3)
                fy[j, i] += p * 0.5 * (x3 - x1)
                fx[j, i + 1] += p * 0.5 * (y2 - y0)
                fy[j, i + 1] += p * 0.5 * (x0 - x2)
                fx[j + 1, i + 1] += p * 0.5 * (y3 - y1)
                fy[j + 1, i + 1] += p * 0.5 * (x1 - x3)
                fx[j + 1, i] += p * 0.5 * (y0 - y2)
                fy[j + 1, i] += p * 0.5 * (x2 - x0)
                q = 0.25 * a
                anode[j, i] += q
                anode[j, i + 1] += q
                anode[j + 1, i + 1] += q
                anode[j + 1, i] += q
        # --- numerical viscosity (velocities at the start of the step) and the stability bound
        if visc > 0.0:
            _viscous_forces(xn, yn, un, vn, mass, anode, sym, c2, visc, fric, g, fx, fy, gk)
        bound = np.inf
        for j in range(ney):
            for i in range(nex):
                gam = 0.0
                if visc > 0.0:
                    gam = 2.0 * max(max(gk[j, i], gk[j, i + 1]), max(gk[j + 1, i], gk[j + 1, i + 1]))
                if fraction > 0.0:
                    bound = min(bound, _element_dt(wel[j, i], gam))
                    continue
                w = wel[j, i] * dt
                if 4.0 * w * w + 2.0 * gam * dt > 4.0:
                    return _UNSTABLE, step, j, i
        if fraction > 0.0:
            # within the bound at this step's geometry and velocities by construction
            dt = min(cap, fraction * bound, t_span - elapsed)
        elif t_span > 0.0:
            dt = min(cap, t_span - elapsed)  # a fixed step, the last one shortened to end on the span
        # --- node pass: gravity + pressure + viscosity, friction (regime from the start of the step)
        moving = 0
        for j in range(nny):
            for i in range(nnx):
                m = mass[j, i]
                hn = m / anode[j, i]  # lumped nodal thickness
                ax = gs + fx[j, i] / m
                ay = fy[j, i] / m
                symx = (i == 0 and sym[0] != 0) or (i == nex and sym[1] != 0)
                symy = (j == 0 and sym[2] != 0) or (j == ney and sym[3] != 0)
                if symx:
                    ax = 0.0
                if symy:
                    ay = 0.0
                u0 = un[j, i]
                v0 = vn[j, i]
                if u0 == 0.0 and v0 == 0.0:
                    # Fr = 0 (eq. 3.7): friction balances the driving force up to mu_start
                    drive = math.hypot(ax, ay)
                    fmax = mu_start_nb(hn, fric) * gc
                    if drive <= fmax:
                        continue
                    s = dt * (drive - fmax) / drive
                    un[j, i] = ax * s
                    vn[j, i] = ay * s
                else:
                    speed0 = math.hypot(u0, v0)
                    fr = speed0 / math.sqrt(g * hn)  # the paper's Fr, no cos(theta)
                    f = mu_dynamic_nb(hn, fr, fric) * gc
                    us = u0 + dt * ax
                    vs = v0 + dt * ay
                    sp = math.hypot(us, vs)
                    if sp <= dt * f:
                        un[j, i] = 0.0  # friction stops the node, never reverses it
                        vn[j, i] = 0.0
                        continue
                    s = 1.0 - dt * f / sp
                    un[j, i] = us * s
                    vn[j, i] = vs * s
                if symx:
                    un[j, i] = 0.0
                if symy:
                    vn[j, i] = 0.0
                if not (math.isfinite(un[j, i]) and math.isfinite(vn[j, i])):
                    jj = min(j, ney - 1)
                    ii = min(i, nex - 1)
                    return _NONFINITE, step, jj, ii
                if un[j, i] != 0.0 or vn[j, i] != 0.0:
                    moving += 1
        # --- move the nodes with the new velocities (symplectic Euler) ---------------------
        for j in range(nny):
            for i in range(nnx):
                xn[j, i] += dt * un[j, i]
                yn[j, i] += dt * vn[j, i]
        elapsed += dt
        if clock is not None:
            clock[0] = elapsed
            clock[1] = dt
        if stop_at_rest and moving == 0:
            return _AT_REST, step + 1, -1, -1
    return _RUNNING, n_steps, -1, -1


#: Largest node displacement over an output interval, relative to the mesh's extent, of a frozen
#: deposit (with every node slower than sim.run.U_CREEP): a node creeping at 1e-15 m/s moves
#: 1e-14 of a 0.1 m mesh in a second; a mass sliding at 1 um/s, 1e-6 of it.
POSITION_FROZEN_REL = 1e-13
#: Node speed (m/s) at round-off: a frozen deposit whose nodes are all slower than this is at rest
#: whatever their speeds do (1e-12 m/s is a millimetre in 30 years).
U_ROUNDOFF = 1e-12


def nodal_mass(volume: np.ndarray) -> np.ndarray:
    """Lumped nodal volumes ``m_a = sum_e V_e / 4`` over the elements around each node, m^3."""
    ny, nx = volume.shape
    m = np.zeros((ny + 1, nx + 1))
    q = 0.25 * volume
    m[:-1, :-1] += q
    m[:-1, 1:] += q
    m[1:, 1:] += q
    m[1:, :-1] += q
    return m


# ----------------------------------------------------------------------------- output
@njit(cache=True, inline="always")
def _clamped_integral(xa, xb, x0, y0, slope, islope, ylo, hgt):
    # integral over [xa, xb] of clamp(y(x) - ylo, 0, hgt) with y(x) = y0 + slope (x - x0);
    # islope = 1 / slope (0 when slope is 0), computed once per edge by the caller
    if xb <= xa:
        return 0.0
    ga = y0 + slope * (xa - x0) - ylo
    gb = y0 + slope * (xb - x0) - ylo
    if slope == 0.0:
        return (xb - xa) * min(max(ga, 0.0), hgt)
    # breakpoints where g crosses 0 and hgt, kept inside [xa, xb]
    t0 = xa - ga * islope
    t1 = xa + (hgt - ga) * islope
    lo_b = min(t0, t1)
    hi_b = max(t0, t1)
    p0 = min(max(lo_b, xa), xb)
    p1 = min(max(hi_b, xa), xb)
    total = 0.0
    # [xa, p0]: constant 0 or hgt (g is outside [0, hgt] there, on the side of ga)
    total += (p0 - xa) * min(max(ga, 0.0), hgt)
    # [p0, p1]: linear part inside [0, hgt]
    if p1 > p0:
        gp0 = ga + slope * (p0 - xa)
        gp1 = ga + slope * (p1 - xa)
        total += 0.5 * (min(max(gp0, 0.0), hgt) + min(max(gp1, 0.0), hgt)) * (p1 - p0)
    # [p1, xb]: constant, the side of gb
    total += (xb - p1) * min(max(gb, 0.0), hgt)
    return total


@njit(cache=True, inline="always")
def _edges(px, py, ex):
    # per edge k of the polygon: x0, y0, slope, 1 / slope, x range, orientation (rows of ex);
    # the orientation is 0 for a vertical edge, which adds nothing to the boundary integral
    for k in range(4):
        x0 = px[k]
        y0 = py[k]
        x1 = px[(k + 1) % 4]
        y1 = py[(k + 1) % 4]
        ex[k, 0] = x0
        ex[k, 1] = y0
        ex[k, 4] = min(x0, x1)
        ex[k, 5] = max(x0, x1)
        if x1 == x0:
            ex[k, 2] = 0.0
            ex[k, 3] = 0.0
            ex[k, 6] = 0.0
            continue
        slope = (y1 - y0) / (x1 - x0)
        ex[k, 2] = slope
        ex[k, 3] = 1.0 / slope if slope != 0.0 else 0.0
        ex[k, 6] = -1.0 if x1 > x0 else 1.0


@njit(cache=True, inline="always")
def _cell_overlap(ex, xlo, xhi, ylo, yhi):
    # Exact area of the simple, counter-clockwise quadrilateral whose edges are ``ex``
    # (:func:`_edges`) inside the rectangle [xlo, xhi] x [ylo, yhi], by Green's theorem: the
    # area is the boundary integral of -F(y) dx restricted to xlo < x < xhi,
    # F(y) = clamp(y - ylo, 0, yhi - ylo).
    hgt = yhi - ylo
    area = 0.0
    for k in range(4):
        if ex[k, 6] == 0.0:
            continue
        xa = max(ex[k, 4], xlo)
        xb = min(ex[k, 5], xhi)
        area += ex[k, 6] * _clamped_integral(xa, xb, ex[k, 0], ex[k, 1], ex[k, 2], ex[k, 3], ylo, hgt)
    return area


@njit(cache=True)
def _raster_element(j, i, xn, yn, un, vn, vol, hnode, xe0, ye0, dx, nx, ny, max_sub, h, mx, my, px, py, ex):
    X = (xn[j, i], xn[j, i + 1], xn[j + 1, i + 1], xn[j + 1, i])
    Y = (yn[j, i], yn[j, i + 1], yn[j + 1, i + 1], yn[j + 1, i])
    H = (hnode[j, i], hnode[j, i + 1], hnode[j + 1, i + 1], hnode[j + 1, i])
    U = (un[j, i], un[j, i + 1], un[j + 1, i + 1], un[j + 1, i])
    V = (vn[j, i], vn[j, i + 1], vn[j + 1, i + 1], vn[j + 1, i])
    # an element off the grid adds nothing (its bilinear image lies in its corners' convex hull):
    # skipped before it is cut into cell-sized pieces (a cap leaving the domain at 30 deg spent
    # 90 % of its run cutting up the stretched elements beyond the downslope edge)
    if (max(max(X[0], X[1]), max(X[2], X[3])) <= xe0 or min(min(X[0], X[1]), min(X[2], X[3])) >= xe0 + nx * dx
            or max(max(Y[0], Y[1]), max(Y[2], Y[3])) <= ye0 or min(min(Y[0], Y[1]), min(Y[2], Y[3])) >= ye0 + ny * dx):
        return
    for k in range(4):
        if _corner_test(X[k], Y[k], X[(k + 1) % 4], Y[(k + 1) % 4], X[(k + 3) % 4], Y[(k + 3) % 4]) <= 0.0:
            _raster_dart(X, Y, U, V, k, vol[j, i], xe0, ye0, dx, nx, ny, max_sub, h, mx, my, px, py, ex)
            return
    # sub-quads about one cell long in each mesh direction (xi: corners 0-1 and 3-2, eta:
    # corners 0-3 and 1-2)
    len_a = max(math.hypot(X[1] - X[0], Y[1] - Y[0]), math.hypot(X[2] - X[3], Y[2] - Y[3]))
    len_b = max(math.hypot(X[3] - X[0], Y[3] - Y[0]), math.hypot(X[2] - X[1], Y[2] - Y[1]))
    na = min(max_sub, max(1, int(math.ceil(len_a / dx))))
    nb = min(max_sub, max(1, int(math.ceil(len_b / dx))))
    # pass 1: weights of the sub-quads (bilinear nodal thickness at the centre x area)
    wsum = 0.0
    asum = 0.0
    for b in range(nb):
        for a in range(na):
            s0 = a / na
            s1 = (a + 1) / na
            t0 = b / nb
            t1 = (b + 1) / nb
            _subquad(X, Y, s0, s1, t0, t1, px, py)
            ar = 0.5 * ((px[2] - px[0]) * (py[3] - py[1]) - (px[3] - px[1]) * (py[2] - py[0]))
            sc = 0.5 * (s0 + s1)
            tc = 0.5 * (t0 + t1)
            hc = ((1 - sc) * (1 - tc) * H[0] + sc * (1 - tc) * H[1] + sc * tc * H[2]
                  + (1 - sc) * tc * H[3])
            wsum += hc * ar
            asum += ar
    # the bilinear shape scaled to the element's volume, blended with the element's constant
    # thickness so that it never exceeds the largest of the element's and its corners'
    # thickness (a bounded reconstruction: a thin rim element next to a thick one would
    # otherwise peak at twice the corner value); any blend keeps V_e
    area = _quad_area(X[0], Y[0], X[1], Y[1], X[2], Y[2], X[3], Y[3])
    phi = 0.0
    if wsum > 0.0 and area > 0.0:
        he = vol[j, i] / area
        scale = vol[j, i] / wsum
        hmax = max(max(H[0], H[1]), max(H[2], H[3]))
        top = scale * hmax
        cap = max(he, hmax)
        phi = 1.0 if top <= cap else (cap - he) / (top - he)
    # pass 2: share the element's volume and spread each share by exact overlap
    for b in range(nb):
        for a in range(na):
            s0 = a / na
            s1 = (a + 1) / na
            t0 = b / nb
            t1 = (b + 1) / nb
            _subquad(X, Y, s0, s1, t0, t1, px, py)
            ar = 0.5 * ((px[2] - px[0]) * (py[3] - py[1]) - (px[3] - px[1]) * (py[2] - py[0]))
            if ar <= 0.0:
                continue
            sc = 0.5 * (s0 + s1)
            tc = 0.5 * (t0 + t1)
            w00 = (1 - sc) * (1 - tc)
            w10 = sc * (1 - tc)
            w11 = sc * tc
            w01 = (1 - sc) * tc
            hc = w00 * H[0] + w10 * H[1] + w11 * H[2] + w01 * H[3]
            # share: (1 - phi) of the constant field + phi of the scaled bilinear one
            vsub = vol[j, i] * ((1.0 - phi) * ar / asum + (phi * hc * ar / wsum if phi > 0.0 else 0.0))
            if vsub == 0.0:
                continue
            uc = w00 * U[0] + w10 * U[1] + w11 * U[2] + w01 * U[3]
            vc = w00 * V[0] + w10 * V[1] + w11 * V[2] + w01 * V[3]
            _spread(px, py, ex, ar, vsub, uc, vc, xe0, ye0, dx, nx, ny, h, mx, my)


@njit(cache=True)
def _spread(px, py, ex, ar, vsub, uc, vc, xe0, ye0, dx, nx, ny, h, mx, my):
    # spread the volume vsub of the simple, counter-clockwise polygon (px, py) of area ar over
    # the grid cells by exact overlap; its momentum goes with it at velocity (uc, vc)
    xmin = min(min(px[0], px[1]), min(px[2], px[3]))
    xmax = max(max(px[0], px[1]), max(px[2], px[3]))
    ymin = min(min(py[0], py[1]), min(py[2], py[3]))
    ymax = max(max(py[0], py[1]), max(py[2], py[3]))
    i0 = int(math.floor((xmin - xe0) / dx))
    i1 = int(math.floor((xmax - xe0) / dx))
    j0 = int(math.floor((ymin - ye0) / dx))
    j1 = int(math.floor((ymax - ye0) / dx))
    if i0 == i1 and j0 == j1:
        if 0 <= i0 < nx and 0 <= j0 < ny:
            h[j0, i0] += vsub
            mx[j0, i0] += vsub * uc
            my[j0, i0] += vsub * vc
        return
    _edges(px, py, ex)
    for jj in range(max(j0, 0), min(j1, ny - 1) + 1):
        ylo = ye0 + jj * dx
        for ii in range(max(i0, 0), min(i1, nx - 1) + 1):
            xlo = xe0 + ii * dx
            ov = _cell_overlap(ex, xlo, xlo + dx, ylo, ylo + dx)
            if ov > 0.0:
                dv = vsub * ov / ar
                h[jj, ii] += dv
                mx[jj, ii] += dv * uc
                my[jj, ii] += dv * vc


@njit(cache=True)
def _raster_dart(X, Y, U, V, k, volume, xe0, ye0, dx, nx, ny, max_sub, h, mx, my, px, py, ex):
    # A dart (corner k re-entrant, the other three convex): its bilinear map folds over near
    # corner k (the Jacobian there has the sign of the corner test), so the iso-parametric
    # sub-quadrilaterals overlap with areas of both signs and no positive sharing of the volume
    # tiles it. The diagonal from corner k to corner k + 2 lies inside a dart: cut it into the
    # two triangles (k, k+1, k+2) and (k, k+2, k+3), which tile the straight-edged
    # quadrilateral exactly, and spread the element's constant thickness V_e / A_e over
    # sub-triangles about one cell long (velocities linear over each triangle).
    a0 = 0.0
    for tri in range(2):
        ia, ib, ic = k, (k + 1 + tri) % 4, (k + 2 + tri) % 4
        a0 += 0.5 * ((X[ib] - X[ia]) * (Y[ic] - Y[ia]) - (X[ic] - X[ia]) * (Y[ib] - Y[ia]))
    if not a0 > 0.0:
        return
    for tri in range(2):
        ia, ib, ic = k, (k + 1 + tri) % 4, (k + 2 + tri) % 4
        lmax = max(max(math.hypot(X[ib] - X[ia], Y[ib] - Y[ia]), math.hypot(X[ic] - X[ib], Y[ic] - Y[ib])),
                   math.hypot(X[ia] - X[ic], Y[ia] - Y[ic]))
        n = min(max_sub, max(1, int(math.ceil(lmax / dx))))
        for p in range(n):
            for q in range(n - p):
                for up in range(2):
                    if up == 1 and q >= n - p - 1:
                        continue
                    # barycentric grid points (p, q) = A + p/n (B - A) + q/n (C - A)
                    if up == 0:
                        pp = (p, p + 1, p)
                        qq = (q, q, q + 1)
                    else:
                        pp = (p + 1, p + 1, p)
                        qq = (q, q + 1, q + 1)
                    uc = 0.0
                    vc = 0.0
                    for c in range(3):
                        sb = pp[c] / n
                        sc = qq[c] / n
                        sa = 1.0 - sb - sc
                        px[c] = sa * X[ia] + sb * X[ib] + sc * X[ic]
                        py[c] = sa * Y[ia] + sb * Y[ib] + sc * Y[ic]
                        uc += (sa * U[ia] + sb * U[ib] + sc * U[ic]) / 3.0
                        vc += (sa * V[ia] + sb * V[ib] + sc * V[ic]) / 3.0
                    px[3] = px[2]  # a triangle as a quadrilateral with a repeated corner
                    py[3] = py[2]
                    ar = 0.5 * ((px[1] - px[0]) * (py[2] - py[0]) - (px[2] - px[0]) * (py[1] - py[0]))
                    if ar <= 0.0:
                        continue
                    _spread(px, py, ex, ar, volume * ar / a0, uc, vc, xe0, ye0, dx, nx, ny, h, mx, my)


@njit(cache=True)
def _rasterise(xn, yn, un, vn, vol, hnode, xe0, ye0, dx, nx, ny, max_sub):
    # Serial on purpose: a frame is a few milliseconds of work, and on a shared two-core
    # machine a parallel region cost 3-7 times more CPU than the work itself (measured).
    ney, nex = vol.shape
    h = np.zeros((ny, nx))
    mx = np.zeros((ny, nx))
    my = np.zeros((ny, nx))
    px = np.empty(4)
    py = np.empty(4)
    ex = np.empty((4, 7))
    for j in range(ney):
        for i in range(nex):
            _raster_element(j, i, xn, yn, un, vn, vol, hnode, xe0, ye0, dx, nx, ny, max_sub, h, mx, my, px, py, ex)
    cell = dx * dx
    for jj in range(ny):
        for ii in range(nx):
            # velocity only where the cell is wet (the finite-volume scheme's H_DRY): slivers of
            # 1e-20 m left by the overlaps carried element velocities, with no mirror partner
            if h[jj, ii] > H_DRY * cell:
                mx[jj, ii] /= h[jj, ii]
                my[jj, ii] /= h[jj, ii]
            else:
                mx[jj, ii] = 0.0
                my[jj, ii] = 0.0
            h[jj, ii] /= cell
    return h, mx, my


@njit(cache=True)
def _subquad(X, Y, s0, s1, t0, t1, px, py):
    # corners of the sub-quadrilateral [s0, s1] x [t0, t1] of the bilinear map (its edges lie
    # on iso-parametric lines, which are straight for a bilinear map: the sub-quads tile the
    # element exactly)
    ss = (s0, s1, s1, s0)
    tt = (t0, t0, t1, t1)
    for k in range(4):
        s = ss[k]
        t = tt[k]
        px[k] = (1 - s) * (1 - t) * X[0] + s * (1 - t) * X[1] + s * t * X[2] + (1 - s) * t * X[3]
        py[k] = (1 - s) * (1 - t) * Y[0] + s * (1 - t) * Y[1] + s * t * Y[2] + (1 - s) * t * Y[3]


def reconstruction_thickness(xn, yn, volume, symmetric=(False, False, False, False)) -> np.ndarray:
    """Nodal thickness of the output's bilinear reconstruction, m.

    The lumped projection ``sum_e V_e / sum_e A_e`` at interior nodes and on lines of
    symmetry; zero at the nodes of a free edge (the mass ends there).

    Parameters
    ----------
    xn, yn : ndarray (nny, nnx)
        Node positions, m.
    volume : ndarray (nny - 1, nnx - 1)
        Element volumes, m^3.
    symmetric : tuple of 4 bool
        As in :class:`LagrangeMesh`.

    Returns
    -------
    ndarray (nny, nnx)
    """
    a = element_areas(np.ascontiguousarray(xn), np.ascontiguousarray(yn))
    hn = nodal_mass(volume) / nodal_mass(a)
    free = np.zeros(hn.shape, dtype=bool)
    if not symmetric[0]:
        free[:, 0] = True
    if not symmetric[1]:
        free[:, -1] = True
    if not symmetric[2]:
        free[0, :] = True
    if not symmetric[3]:
        free[-1, :] = True
    # a corner node between a free side and a line of symmetry is on the free edge
    hn[free] = 0.0
    return hn


def rasterise(xn, yn, un, vn, volume, x, y, symmetric=(False, False, False, False), max_sub: int = 64):
    """Element field -> thickness and velocity on a regular grid, conserving volume.

    Parameters
    ----------
    xn, yn : ndarray (nny, nnx)
        Node positions, m.
    un, vn : ndarray (nny, nnx)
        Node velocities, m/s.
    volume : ndarray (nny - 1, nnx - 1)
        Element volumes, m^3.
    x, y : ndarray
        Cell-centre coordinates of the grid, m (square cells).
    symmetric : tuple of 4 bool
        Mesh sides on lines of symmetry (see :class:`LagrangeMesh`).
    max_sub : int
        Cap on the sub-quadrilaterals per element side.

    Returns
    -------
    h : ndarray (ny, nx)
        Thickness, m; ``h.sum() * dx**2`` equals the volume of the elements inside the grid
        to round-off.
    u, v : ndarray (ny, nx)
        Velocities, m/s (volume-weighted means; 0 where dry).
    """
    dx = float(x[1] - x[0])
    nx, ny = len(x), len(y)
    xe0 = float(x[0]) - 0.5 * dx
    ye0 = float(y[0]) - 0.5 * dx
    h = np.zeros((ny, nx))
    u = np.zeros((ny, nx))
    v = np.zeros((ny, nx))
    # work on the cells under the mesh only (a small mass on a large plane costs what it needs)
    i0 = max(0, int(math.floor((float(np.min(xn)) - xe0) / dx)))
    i1 = min(nx, int(math.floor((float(np.max(xn)) - xe0) / dx)) + 1)
    j0 = max(0, int(math.floor((float(np.min(yn)) - ye0) / dx)))
    j1 = min(ny, int(math.floor((float(np.max(yn)) - ye0) / dx)) + 1)
    if i1 <= i0 or j1 <= j0:
        return h, u, v
    hn = reconstruction_thickness(xn, yn, volume, symmetric)
    hb, ub, vb = _rasterise(np.ascontiguousarray(xn, dtype=np.float64), np.ascontiguousarray(yn, dtype=np.float64),
                            np.ascontiguousarray(un, dtype=np.float64), np.ascontiguousarray(vn, dtype=np.float64),
                            np.ascontiguousarray(volume, dtype=np.float64), hn,
                            xe0 + i0 * dx, ye0 + j0 * dx, dx, i1 - i0, j1 - j0, int(max_sub))
    h[j0:j1, i0:i1] = hb
    u[j0:j1, i0:i1] = ub
    v[j0:j1, i0:i1] = vb
    return h, u, v


# ----------------------------------------------------------------------------- driver
_FAIL_WORDS = {_INVERTED: "inverted", _UNSTABLE: "unstable", _NONFINITE: "non-finite"}


def _failure(status, t, ej, ei, xn, yn, vol, area0, dt, angle_rad, K, visc=VISCOSITY,
             symmetric=(False, False, False, False), fric=None):
    """The exception of a failed step, naming the time, the element and where it is."""
    xc = 0.25 * (xn[ej, ei] + xn[ej, ei + 1] + xn[ej + 1, ei + 1] + xn[ej + 1, ei])
    yc = 0.25 * (yn[ej, ei] + yn[ej, ei + 1] + yn[ej + 1, ei + 1] + yn[ej + 1, ei])
    a = float(element_areas(np.ascontiguousarray(xn[ej:ej + 2, ei:ei + 2]),
                            np.ascontiguousarray(yn[ej:ej + 2, ei:ei + 2]))[0, 0])
    where = f"element (row {ej}, column {ei}) at x = {xc:.4g} m, y = {yc:.4g} m"
    if status == _INVERTED:
        if a <= 0:
            reason, what = "inverted", "inverted (area <= 0)"
        elif a <= COLLAPSE_FRACTION * area0[ej, ei]:
            reason, what = "collapsed", f"collapsed (area below {COLLAPSE_FRACTION:g} of its initial area)"
        else:
            reason, what = "twisted", "twisted into a bow-tie (two re-entrant corners)"
        msg = (f"Lagrangian scheme: element {what} at t = {t:.4f} s: {where}, area {a:.3g} m^2 "
               f"(initially {area0[ej, ei]:.3g} m^2); the mesh cannot follow this flow (numerics.scheme = "
               f"'godunov' can)")
    elif status == _UNSTABLE:
        reason = "unstable"
        bound, _ = stability_dt(xn, yn, vol, angle_rad, K, visc=visc, symmetric=symmetric, fric=fric)
        msg = (f"Lagrangian scheme: time step {dt:g} s broke the stability bound at t = {t:.4f} s "
               f"({bound:.3g} s for {where}); use a smaller numerics.lagrange_dt_s")
    else:
        reason = "non-finite"
        msg = f"Lagrangian scheme: non-finite velocity at t = {t:.4f} s near {where}"
    return LagrangeBlowUp(msg, t, (ej, ei), reason)


def _call_progress(progress, t, t_end):
    if progress is None:
        return
    if hasattr(progress, "update") and hasattr(progress, "n"):
        # a tqdm bar counting simulated seconds
        progress.update(max(0.0, min(t, t_end) - progress.n))
    else:
        progress(t)


def run_mesh(mesh: LagrangeMesh, *, angle_rad: float, K: float, fric: np.ndarray, dt: float,
             t_end: float, x: np.ndarray | None = None, y: np.ndarray | None = None,
             output_every: float | None = None, stop_at_rest: bool = True, writer=None,
             progress=None, g: float = G, visc: float = VISCOSITY, fraction: float = 0.0) -> dict:
    """Run the element scheme from rest until ``t_end`` or rest.

    Parameters
    ----------
    mesh : LagrangeMesh
        Initial mesh (nodes at rest).
    angle_rad : float
        Plane inclination, rad.
    K : float
        Pressure coefficient.
    fric : ndarray
        ``sim.friction.friction_params(material)``.
    dt : float
        Time step, s (with ``fraction``: the largest step).
    t_end : float
        End time, s.
    x, y : ndarray, optional
        Cell centres of the output grid, m. Without them no frames are made.
    output_every : float, optional
        Interval between frames, s.
    stop_at_rest : bool
        End when every node is at rest.
    writer : object, optional
        ``writer.append(t, h, velocity_x=u, velocity_y=v)`` receives the frames; without
        one the frames are returned.
    progress : callable or tqdm, optional
        Told the simulated time.
    g : float
        Gravity, m/s^2.
    visc : float
        Coefficient C of the numerical viscosity ``nu = C c l`` (:data:`VISCOSITY`; 0 for the
        dissipation-free scheme of appendix A).
    fraction : float
        ``> 0``: each step is ``fraction`` of the mesh's stability bound at its start (and ends
        on the output times) instead of ``dt``.

    Returns
    -------
    dict
        ``xn, yn, un, vn`` (final nodes), ``t`` (final time, s), ``time_to_rest_s``
        (None if not at rest), ``steps``, ``frames`` (list of (t, h, u, v) when no writer),
        ``compile_s`` (time of the first call, including Numba compilation, s).

    Raises
    ------
    LagrangeBlowUp
        Element inversion or collapse, broken stability bound, non-finite velocity.
    """
    xn = np.array(mesh.x, dtype=np.float64, order="C")
    yn = np.array(mesh.y, dtype=np.float64, order="C")
    un = np.zeros_like(xn)
    vn = np.zeros_like(xn)
    vol = np.ascontiguousarray(mesh.volume, dtype=np.float64)
    area0 = element_areas(xn, yn)
    mass = nodal_mass(vol)
    sym = np.array([1 if s else 0 for s in mesh.symmetric], dtype=np.int64)
    fric = np.ascontiguousarray(fric, dtype=np.float64)
    frames = []
    make_frames = x is not None and y is not None
    # fixed or adaptive steps, the last step of each interval is shortened to end on its output
    # time (frames at the output times, the run's end at t_end, as the finite-volume scheme's)
    interval = output_every if (make_frames and output_every) else t_end
    t_stop = t_end

    def emit(t, frame=None):
        # ``frame``: an already rasterised (h, u, v) of the current state
        h, u, v = rasterise(xn, yn, un, vn, vol, x, y, mesh.symmetric) if frame is None else frame
        if writer is not None:
            writer.append(t, h, velocity_x=u, velocity_y=v)
        else:
            frames.append((t, h, u, v))
        return h, u, v

    from sim.run import Q_FROZEN_REL, U_CREEP

    # the nodes at the last output when every node was slower than U_CREEP: a deposit frozen on a
    # fixed point of the update (drive = mu(h, Fr) on the low-Froude branch, nodes creeping at
    # 1e-15 m/s: QA, gamma = 1) counts as at rest from there, as in sim.run (its module doc):
    # the nodes in place, and the velocities unchanged (to Q_FROZEN_REL of the largest) or all
    # at round-off (their own round-off varies them by a fair part of themselves). A mass
    # speeding up from rest over a short output interval (QA: 1e-7 s frames) fails the second
    creep = None
    extent = max(float(np.ptp(xn)), float(np.ptp(yn)), 1e-300)

    def frozen(speed: float) -> bool:
        moved = max(float(np.max(np.abs(xn - creep[1]))), float(np.max(np.abs(yn - creep[2]))))
        dv = max(float(np.max(np.abs(un - creep[3]))), float(np.max(np.abs(vn - creep[4]))))
        return moved <= POSITION_FROZEN_REL * extent and (speed <= U_ROUNDOFF or dv <= Q_FROZEN_REL * speed)

    last = emit(0.0) if make_frames else None
    clock = np.zeros(2)
    t, k, steps, rest_t, compile_s = 0.0, 0, 0, None, None
    wall0 = _time.perf_counter()
    while t < t_stop * (1 - 1e-12):
        target = min((k + 1) * interval, t_stop)
        n, span = 2 ** 62, target - t  # steps until the interval has passed
        clock[:] = 0.0
        t0 = _time.perf_counter()
        status, done, ej, ei = advance(xn, yn, un, vn, vol, area0, mass, sym, fric, angle_rad, K, g, dt,
                                       n, True, float(visc), float(fraction), span, clock)
        if compile_s is None:
            compile_s = _time.perf_counter() - t0
        if status in _FAIL_WORDS:
            raise _failure(status, t + clock[0], ej, ei, xn, yn, vol, area0, dt if fraction <= 0.0 else clock[1], angle_rad,
                           K, visc, mesh.symmetric, fric)
        steps += done
        if status == _AT_REST:
            # the last step moved nothing (every new velocity is 0): the state has not changed
            # since the start of that step, which is the time to rest (as in sim.run)
            steps -= 1
            rest_t = t + clock[0] - clock[1]
            t = rest_t
            break
        t = target
        speed = max(float(np.max(np.abs(un))), float(np.max(np.abs(vn))))
        if speed < U_CREEP and creep is not None and frozen(speed):
            rest_t = creep[0]  # at rest from the last output, which showed this state already
            break
        creep = (t, xn.copy(), yn.copy(), un.copy(), vn.copy()) if speed < U_CREEP else None
        k += 1
        _call_progress(progress, t, t_end)
        if make_frames:
            last = emit(t)
    wall = _time.perf_counter() - wall0
    if make_frames and rest_t is not None:
        rest_frame = rasterise(xn, yn, un, vn, vol, x, y, mesh.symmetric)
        if not stop_at_rest:
            # at rest for good: the remaining frames are this state. The static rule keeps every
            # velocity exactly 0, so the nodes cannot move again: rasterise the resting state
            # once and hand the same arrays to every remaining frame (re-rasterising it for each
            # frame made the same frames at 4x the cost of the run). Not the frame made at the
            # rest time itself: its velocities are those from before the last step.
            k = int(math.floor(rest_t / interval + 1e-9)) + 1
            t_out = None
            while k * interval <= t_stop * (1 + 1e-12):
                t_out = k * interval
                emit(t_out, rest_frame)
                k += 1
            if t_out is None or t_out < t_stop * (1 - 1e-12):
                emit(t_stop, rest_frame)  # the run's last state, at t_end also where the interval does not divide it
            t = t_stop
        elif rest_t > k * interval * (1 + 1e-12):  # not already the frame of the last output time
            emit(rest_t, rest_frame)
        # the final state is the resting one even when no frame fell after the rest time
        last = rest_frame
    if rest_t is not None:
        _call_progress(progress, t_end, t_end)
    out = dict(xn=xn, yn=yn, un=un, vn=vn, t=t, time_to_rest_s=rest_t, steps=steps, frames=frames,
               compile_s=compile_s or 0.0, wall_s=wall, volume=vol, symmetric=mesh.symmetric,
               n_frames=len(frames) if writer is None else None)
    if last is not None:
        out["h"], out["u"], out["v"] = last
    return out


# ----------------------------------------------------------------------------- scenes
def _n_elements(scene) -> tuple[int, int]:
    n = scene.numerics.n_elements
    if isinstance(n, (tuple, list)):
        return int(n[0]), int(n[1])
    return int(n), int(n)


def check_lagrange_scene(scene) -> None:
    """Refuse, with a one-line reason, a scene the Lagrangian scheme cannot run.

    Raises
    ------
    InputError
        No release, a layer on the plane, alpha != 1, periodic boundaries that the mass
        would wrap through, a file release that reaches the domain boundary.
    """
    from sim.scene import layer_thickness, release_bbox

    rel, p, num = scene.release, scene.plane, scene.numerics
    if rel.shape == "none":
        raise InputError("the Lagrangian scheme meshes a released mass and release.shape = 'none' has none "
                         "(use numerics.scheme = 'godunov')")
    if layer_thickness(scene) > 0:
        raise InputError(f"the Lagrangian scheme cannot carry a layer on the plane (layer.thickness = "
                         f"{scene.layer.thickness!r}): use numerics.scheme = 'godunov' or 'auto'")
    if scene.model.alpha != 1.0:
        raise InputError(f"the Lagrangian scheme implies alpha = 1 (model.alpha = {scene.model.alpha:g}): "
                         f"use numerics.scheme = 'godunov' for other velocity profiles")
    x0, x1, y0, y1 = release_bbox(scene)
    tol = 1e-9 * max(p.x_max_m - p.x_min_m, p.y_max_m - p.y_min_m)
    full_width = y0 <= p.y_min_m + tol and y1 >= p.y_max_m - tol
    if rel.shape == "file":
        touches = (x0 <= p.x_min_m + tol or x1 >= p.x_max_m - tol or y0 <= p.y_min_m + tol
                   or y1 >= p.y_max_m - tol)
        if touches:
            raise InputError(
                f"the file release reaches the domain boundary ({x0:.4g}..{x1:.4g} m along x, {y0:.4g}..{y1:.4g} m "
                f"along y): the Lagrangian scheme needs a mass with a free edge all round (use numerics.scheme = "
                f"'godunov')")
    if num.boundary_x == "periodic":
        raise InputError("numerics.boundary_x = 'periodic' would wrap the mass downslope, which the Lagrangian "
                         "mesh cannot do: use numerics.scheme = 'godunov'")
    if num.boundary_y == "periodic" and not (rel.shape == "box" and full_width):
        raise InputError("numerics.boundary_y = 'periodic' with a release that does not span the width: the "
                         "Lagrangian mesh cannot wrap across; use numerics.scheme = 'godunov'")


def initial_time_step(scene, mesh=None) -> tuple[float, float, float]:
    """The first step of the scene's run (s), the fraction of the stability bound it is (0 for a
    fixed step) and that bound (s).

    ``numerics.lagrange_dt_s`` when given (fraction 0: fixed), else ``numerics.lagrange_cfl`` of
    the initial mesh's bound (:func:`stability_dt`). ``mesh``: :func:`build_mesh` of the scene,
    built here if not given.

    Raises
    ------
    InputError
        A fixed step above the bound of the initial mesh.
    """
    from sim.friction import friction_params

    mesh = build_mesh(scene) if mesh is None else mesh
    num = scene.numerics
    bound, (bj, bi) = stability_dt(mesh.x, mesh.y, mesh.volume, scene.plane.angle_rad, scene.model.K,
                                   symmetric=mesh.symmetric, fric=friction_params(scene.material))
    dt = num.lagrange_dt_s
    if dt is None:
        # at most the fraction of the initial bound: the bound grows as the mass thins, and
        # steps beyond it start to show in the deposit (2.3x that on a 16 x 16 cap: L -0.7 %)
        return num.lagrange_cfl * bound, num.lagrange_cfl, bound
    if dt > bound:
        raise InputError(f"numerics.lagrange_dt_s = {dt:g} breaks the stability bound of the initial mesh: at most "
                         f"{bound:.3g} s (element row {bj}, column {bi}; {num.n_elements} elements per side)")
    return dt, 0.0, bound


def _star_radius(scene, cx: float, cy: float, n_rays: int):
    """Radius of a star-shaped file footprint about (cx, cy) as a function of angle."""
    from sim.scene import release_thickness_at

    p = scene.plane
    dx = scene.numerics.dx_m
    rmax = math.hypot(p.x_max_m - p.x_min_m, p.y_max_m - p.y_min_m)
    r = np.arange(1, int(rmax / (0.25 * dx)) + 1) * (0.25 * dx)
    phi = np.linspace(0.0, 2 * np.pi, n_rays, endpoint=False)
    X = cx + np.cos(phi)[:, None] * r[None, :]
    Y = cy + np.sin(phi)[:, None] * r[None, :]
    inside = (X >= p.x_min_m) & (X <= p.x_max_m) & (Y >= p.y_min_m) & (Y <= p.y_max_m)
    h = np.where(inside, release_thickness_at(scene, X, Y), 0.0) > 0
    radius = np.empty(n_rays)
    for k in range(n_rays):
        pos = np.flatnonzero(h[k])
        if pos.size == 0:
            raise InputError(f"the file release has no thickness along a ray from its centroid "
                             f"({cx:.4g}, {cy:.4g}) m: it is not star-shaped, the Lagrangian scheme cannot mesh it")
        last = pos[-1]
        if not h[k, :last + 1].all():
            raise InputError(f"the file release is not star-shaped about its centroid ({cx:.4g}, {cy:.4g}) m "
                             f"(a gap along the ray at {np.degrees(phi[k]):.0f} deg): the Lagrangian scheme "
                             f"cannot mesh it (use numerics.scheme = 'godunov')")
        radius[k] = r[last]

    def radius_fn(ph):
        return np.interp(np.mod(ph, 2 * np.pi), np.append(phi, 2 * np.pi), np.append(radius, radius[0]))

    return radius_fn


def build_mesh(scene) -> LagrangeMesh:
    """The element mesh of a scene's release (``numerics.n_elements`` per side).

    A cap gets the concentric disc mesh of :func:`mesh_disc` over its footprint, a box a
    regular mesh, a file release a disc mesh stretched to its (star-shaped) footprint about
    the volume centroid. Element volumes are the release thickness integrated over each
    element (6 x 6 Gauss points; exact for a box). Box sides on the domain boundary are lines
    of symmetry.

    Raises
    ------
    InputError
        As :func:`check_lagrange_scene`; also an element holding no volume.
    """
    from sim.scene import grid, release_bbox, release_thickness_at

    check_lagrange_scene(scene)
    rel, p = scene.release, scene.plane
    nx_e, ny_e = _n_elements(scene)
    x0, x1, y0, y1 = release_bbox(scene)
    sym = (False, False, False, False)
    if rel.shape == "cap":
        xn, yn = mesh_disc(0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.5 * (x1 - x0), nx_e)
        vol = element_volumes(xn, yn, lambda X, Y: release_thickness_at(scene, X, Y))
    elif rel.shape == "box":
        xn, yn = mesh_rectangle(x0, x1, y0, y1, nx_e, ny_e)
        vol = rel.thickness_m * element_areas(xn, yn)
        tol = 1e-9 * max(p.x_max_m - p.x_min_m, p.y_max_m - p.y_min_m)
        sym = (x0 <= p.x_min_m + tol, x1 >= p.x_max_m - tol, y0 <= p.y_min_m + tol, y1 >= p.y_max_m - tol)
    else:  # file
        from sim.scene import initial_thickness

        h0 = initial_thickness(scene)
        x, y = grid(scene)
        w = h0.sum()
        cx = float((h0.sum(axis=0) * x).sum() / w)
        cy = float((h0.sum(axis=1) * y).sum() / w)
        radius = _star_radius(scene, cx, cy, 16 * nx_e)
        xn, yn = mesh_disc(cx, cy, radius, nx_e)
        vol = element_volumes(xn, yn, lambda X, Y: release_thickness_at(scene, X, Y))
    if not np.all(vol > 0):
        j, i = np.unravel_index(int(np.argmin(vol)), vol.shape)
        raise InputError(f"the release leaves element (row {j}, column {i}) of the Lagrangian mesh empty: "
                         f"the scheme cannot mesh this footprint (use numerics.scheme = 'godunov')")
    return LagrangeMesh(x=xn, y=yn, volume=vol, symmetric=tuple(bool(s) for s in sym))


def simulate_lagrange(scene, writer=None, progress=None):
    """Run a scene with the Lagrangian element scheme.

    Parameters
    ----------
    scene : sim.scene.Scene
        A release on an empty plane (see :func:`check_lagrange_scene`).
    writer : object, optional
        ``writer.append(t, h, velocity_x=u, velocity_y=v)`` receives the frames (every
        ``numerics.output_every_s`` and the last state); without one the movie is returned.
    progress : callable or tqdm, optional
        Told the simulated time, s.

    Returns
    -------
    sim.run.SimulationResult
        ``movie`` (None when a writer was given), ``figures`` (``deposit_figures`` of the last
        frame with ``time_to_rest_s``), ``scheme = "lagrange"``, ``final_h/u/v``, ``x``, ``y``.

    Raises
    ------
    InputError
        A scene the scheme cannot mesh or a time step above the stability bound.
    LagrangeBlowUp
        Element inversion or a broken stability bound during the run (``one_line = True``).
    """
    from moire.movie import ThicknessMovie, deposit_figures
    from sim.friction import friction_params
    from sim.scene import grid

    mesh = build_mesh(scene)
    num = scene.numerics
    angle = scene.plane.angle_rad
    K = scene.model.K
    fric = friction_params(scene.material)
    dt, fraction, bound = initial_time_step(scene, mesh)
    x, y = grid(scene)
    res = run_mesh(mesh, angle_rad=angle, K=K, fric=fric, dt=dt,
                   t_end=num.t_end_s, x=x, y=y, output_every=num.output_every_s,
                   stop_at_rest=num.stop_at_rest, writer=writer, progress=progress, fraction=fraction)
    h, u, v = res["h"], res["u"], res["v"]
    rest = res["time_to_rest_s"]
    figures = deposit_figures(h, x, y, time_to_rest_s=rest)
    figures.update(t_end_s=res["t"], n_steps=res["steps"])
    from sim.run import SimulationResult, choose_scheme

    try:
        chosen, reason = choose_scheme(scene)
    except InputError:
        chosen, reason = "lagrange", ""
    if chosen != "lagrange":
        reason = "sim.lagrange.simulate_lagrange called directly"
    movie = None
    if writer is None:
        fr = res["frames"]

        def stacked(k):
            # straight into float32 (a float64 stack of a long run's frames is 2x the memory
            # and most of the time of making the movie)
            out = np.empty((len(fr),) + fr[0][k].shape, dtype=np.float32)
            for n, f in enumerate(fr):
                out[n] = f[k]
            return out

        movie = ThicknessMovie(
            thickness=stacked(1),
            time=np.array([f[0] for f in fr]), x=x, y=y, kind="simulation",
            angle_deg=scene.plane.angle_deg, parameters=scene.to_dict(),
            fields={"velocity_x": stacked(2), "velocity_y": stacked(3)},
            attrs={**figures, "scheme": "lagrange", "scheme_reason": reason})
    stats = {"n_steps": res["steps"], "wall_s": res["wall_s"], "first_call_s": res["compile_s"],
             "n_elements": int(mesh.volume.size), "stability_dt_s": bound,
             # the adaptive step's mean
             "dt_s": dt if fraction == 0.0 else res["t"] / max(res["steps"], 1)}
    return SimulationResult(movie=movie, figures=figures, scheme="lagrange", scheme_reason=reason,
                            final_h=h, final_u=u, final_v=v, x=x, y=y, stats=stats)
