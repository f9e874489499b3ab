"""Growth factors from geodesic distance to the growth sources (SPEC section 1, stages 1-2).

Three pieces:

* :func:`growth_factor` and :func:`normalised_closeness` -- the map from geodesic distance ``d``
  to the growth factor ``g`` in [0, 1];
* :class:`GeodesicSolver` -- heat-method geodesic distance (Crane, Weischedel & Wardetzky,
  "Geodesics in Heat", ACM TOG 2013) to a set of source vertices, through potpourri3d or an
  own scipy implementation; both work on non-orientable meshes (the Moebius band);
* :class:`GeodesicCache` -- the policy that decides in which simulation steps the distance is
  recomputed (geodesics are the costliest stage on large meshes).

Conventions follow ``docs/architecture.md``: ``V`` (n, 3) float64, ``F`` (m, 3) int64, every
index array int64.  Distances are in the units of ``V`` (``L0`` inside the simulation).
"""

from __future__ import annotations

import math
import time
from typing import Literal

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import connected_components

from cabbage.errors import MeshError, ParameterError

Backend = Literal["auto", "potpourri3d", "scipy"]

# Largest distance from the sources, in units of sqrt(t), that each backend resolves in float64.
# The backward-Euler heat kernel decays like exp(-d / sqrt(t)).  potpourri3d normalises the raw
# gradient, whose squared norm underflows near 350 sqrt(t) (its Poisson solve also drifts
# slowly on long meshes); the own solver rescales each face first and lasts until u itself
# underflows near 720 sqrt(t) (docs/geodesics.md).  A result reaching past these limits is
# solved again with a larger t.
_MAX_SQRT_T = {"potpourri3d": 250.0, "scipy": 600.0}
# Faces are given at least this area, as a fraction of the sum of their squared edge lengths
# (an equilateral triangle has 0.144): caps |cot| near 2.5e5, so no NaN or inf on degenerate faces.
_AREA_FLOOR = 1e-6


# --------------------------------------------------------------------------- growth factor


def growth_factor(x: np.ndarray, cutoff: float, steepness: float) -> np.ndarray:
    """Growth factor ``g`` from normalised closeness ``x`` (SPEC section 1, stage 2).

    With ``p = cutoff``, ``s = steepness`` and ``c = 2 / (1 - s) - 1``::

        g = p * (x / p) ** c                        if x <= p
        g = 1 - (1 - p) * ((1 - x) / (1 - p)) ** c  otherwise

    ``s = 0`` gives ``g = x``; as ``s -> 1`` it tends to a step from 0 to 1 at ``x = p``.

    Parameters
    ----------
    x : (n,) float array
        Normalised closeness in [0, 1] (1 at the sources, see :func:`normalised_closeness`);
        values outside [0, 1] are clipped.
    cutoff : float
        ``p``, in the open interval (0, 1).
    steepness : float
        ``s``, in [0, 1).

    Returns
    -------
    g : (n,) float64 array
        Growth factors in [0, 1], non-decreasing in ``x``, ``g(0) = 0``, ``g(p) = p``,
        ``g(1) = 1``.
    """
    p = float(cutoff)
    s = float(steepness)
    if not (0.0 < p < 1.0):
        raise ParameterError(f"growth cutoff = {cutoff!r}: must lie in the open interval (0, 1)")
    if not (0.0 <= s < 1.0):
        raise ParameterError(f"growth steepness = {steepness!r}: must lie in [0, 1)")
    x = np.asarray(x, dtype=np.float64)
    if not np.all(np.isfinite(x)):
        raise ParameterError("growth_factor: x contains NaN or inf; expected values in [0, 1]")
    x = np.clip(x, 0.0, 1.0)
    c = 2.0 / (1.0 - s) - 1.0
    low = x <= p
    # Both bases are in [0, 1], so the powers never overflow; they may underflow to 0 as s -> 1.
    g_low = p * np.power(np.where(low, x, p) / p, c)
    g_high = 1.0 - (1.0 - p) * np.power((1.0 - np.where(low, p, x)) / (1.0 - p), c)
    return np.where(low, g_low, g_high)


def normalised_closeness(d: np.ndarray) -> np.ndarray:
    """Closeness ``x = 1 - d / max(d)`` (SPEC section 1, stage 2): 1 at the sources.

    Parameters
    ----------
    d : (n,) float array
        Non-negative distances to the nearest source, finite (as :meth:`GeodesicSolver.distance`
        returns them).

    Returns
    -------
    x : (n,) float64 array
        In [0, 1]; all ones when ``max(d) == 0`` (every vertex is a source, or ``n == 0``).
    """
    d = np.asarray(d, dtype=np.float64)
    if d.ndim != 1:
        raise ParameterError(f"normalised_closeness: d has shape {d.shape}; expected (n,)")
    if not np.all(np.isfinite(d)):
        raise ParameterError("normalised_closeness: d contains NaN or inf; expected finite")
    if d.size == 0:
        return np.ones(0)
    dmax = float(d.max())
    if dmax <= 0.0:
        return np.ones_like(d)
    return np.clip(1.0 - d / dmax, 0.0, 1.0)


# --------------------------------------------------------------------------- input checks


def _check_mesh(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    V = np.asarray(V)
    F = np.asarray(F)
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshError(f"vertices have shape {V.shape}; expected (n, 3)")
    if F.ndim != 2 or F.shape[1] != 3:
        raise MeshError(f"faces have shape {F.shape}; expected (m, 3) triangles")
    if not np.issubdtype(F.dtype, np.integer):
        raise MeshError(f"faces have dtype {F.dtype}; expected an integer dtype")
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    if not np.all(np.isfinite(V)):
        raise MeshError("vertex positions contain NaN or inf")
    n = V.shape[0]
    if F.size and (F.min() < 0 or F.max() >= n):
        raise MeshError(f"face indices range over [{F.min()}, {F.max()}]; allowed [0, {n - 1}]")
    if F.size and np.any(
        (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0])
    ):
        raise MeshError("a face repeats a vertex index; faces need three distinct vertices")
    return V, F


def source_indices(sources: np.ndarray, n_vertices: int) -> np.ndarray:
    """Sorted unique source indices from an index array or a boolean mask.

    Parameters
    ----------
    sources : (k,) integer array or (n,) bool array
        Source vertex indices in [0, n), or a mask over the vertices.
    n_vertices : int
        ``n``.

    Returns
    -------
    idx : (k',) int64 array
        Sorted, without repeats; at least one entry.
    """
    s = np.asarray(sources)
    if s.dtype == np.bool_:
        if s.shape != (n_vertices,):
            raise ParameterError(
                f"source mask has shape {s.shape}; expected ({n_vertices},) to match the vertices"
            )
        idx = np.flatnonzero(s).astype(np.int64)
    else:
        if s.ndim == 0:
            s = s.reshape(1)
        if s.ndim != 1 or not (s.size == 0 or np.issubdtype(s.dtype, np.integer)):
            raise ParameterError(
                f"sources have shape {s.shape} and dtype {s.dtype}; expected a (k,) integer "
                f"index array or a ({n_vertices},) bool mask"
            )
        idx = np.unique(s.astype(np.int64))
        if idx.size and (idx[0] < 0 or idx[-1] >= n_vertices):
            raise ParameterError(
                f"source indices range over [{idx[0]}, {idx[-1]}]; allowed [0, {n_vertices - 1}]"
            )
    if idx.size == 0:
        raise ParameterError("no growth sources: pick at least one source vertex")
    return idx


# --------------------------------------------------------------------------- own heat method


def face_gradients(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gradients of the piecewise-linear hat functions, one local frame per face.

    For face ``f = (a, b, c)`` with edge vectors ``u1 = V[b] - V[a]``, ``u2 = V[c] - V[a]`` and
    Gram matrix ``G = [[u1.u1, u1.u2], [u1.u2, u2.u2]]``, the gradient of the linear
    interpolant of values ``(fa, fb, fc)`` is ``[u1 u2] G^-1 [fb - fa, fc - fa]``.  No normal
    enters, so the result does not depend on the face's winding and serves non-orientable
    meshes.  ``det G = 4 A^2`` is floored at ``(2 * 1e-6 * sum of squared edge lengths)^2``
    so that degenerate faces give large but finite gradients.

    Parameters
    ----------
    V : (n, 3) float64 array
    F : (m, 3) int64 array

    Returns
    -------
    grad : (m, 3, 3) float64 array
        ``grad[f, k]`` is the gradient (1/length) of the hat function of vertex ``F[f, k]``
        on face ``f``; the three rows sum to zero.
    area : (m,) float64 array
        Face areas (length^2), floored as above.
    """
    pa = V[F[:, 0]]
    u1 = V[F[:, 1]] - pa
    u2 = V[F[:, 2]] - pa
    g11 = np.einsum("ij,ij->i", u1, u1)
    g12 = np.einsum("ij,ij->i", u1, u2)
    g22 = np.einsum("ij,ij->i", u2, u2)
    g33 = g11 + g22 - 2.0 * g12  # |V[c] - V[b]|^2
    det = g11 * g22 - g12 * g12
    floor = (2.0 * _AREA_FLOOR * (g11 + g22 + g33)) ** 2
    det = np.maximum(det, np.maximum(floor, np.finfo(np.float64).tiny))
    grad_b = (g22[:, None] * u1 - g12[:, None] * u2) / det[:, None]
    grad_c = (g11[:, None] * u2 - g12[:, None] * u1) / det[:, None]
    grad = np.stack([-grad_b - grad_c, grad_b, grad_c], axis=1)
    return grad, 0.5 * np.sqrt(det)


def cotan_stiffness(V: np.ndarray, F: np.ndarray, n_vertices: int | None = None) -> sp.csc_matrix:
    """Cotangent stiffness matrix ``L`` (positive semi-definite, rows sum to zero).

    ``L[i, j] = -(cot alpha_ij + cot beta_ij) / 2`` off the diagonal, assembled per face as
    ``area * grad_i . grad_j`` from :func:`face_gradients` (a Gram matrix, so ``L`` stays
    positive semi-definite even on floored degenerate faces).  Orientation-independent.

    Parameters
    ----------
    V : (n, 3) float64 array
    F : (m, 3) int64 array
    n_vertices : int, optional
        Matrix size; defaults to ``len(V)``.

    Returns
    -------
    L : (n, n) scipy.sparse.csc_matrix, dimensionless
    """
    n = V.shape[0] if n_vertices is None else n_vertices
    grad, area = face_gradients(V, F)
    return _stiffness(grad, area, F, n)


def _stiffness(grad, area, F, n):
    K = area[:, None, None] * np.einsum("fid,fjd->fij", grad, grad)
    rows = np.repeat(F, 3, axis=1).ravel()
    cols = np.tile(F, (1, 3)).ravel()
    return sp.csc_matrix((K.ravel(), (rows, cols)), shape=(n, n))


def lumped_mass(V: np.ndarray, F: np.ndarray, n_vertices: int | None = None) -> np.ndarray:
    """Barycentric lumped mass: a third of the (floored) area of each incident face.

    Returns
    -------
    mass : (n,) float64 array, length^2; zero at vertices no face uses.
    """
    n = V.shape[0] if n_vertices is None else n_vertices
    _, area = face_gradients(V, F)
    return np.bincount(F.ravel(), weights=np.repeat(area / 3.0, 3), minlength=n)


def _factor_spd(A: sp.csc_matrix):
    """SuperLU of a symmetric positive definite matrix: minimum degree on A + A^T, no pivoting
    (about half the time of the default partial pivoting, docs/geodesics.md)."""
    return spla.splu(
        A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True}
    )


class _ScipyHeat:
    """The heat method on sparse matrices (Crane et al. 2013, Algorithm 1, Neumann boundary).

    1. ``(M + t L) u = delta_sources``                (one backward-Euler heat step)
    2. ``X = -grad u / |grad u|`` per face            (unit field pointing away from sources)
    3. ``L phi = b``, ``b_i = sum_f A_f grad_i . X_f`` (least-squares fit ``grad phi ~ X``)

    Every term is built per face from :func:`face_gradients`, so winding never enters.  Both
    matrices are factorised once here.  ``L`` is made definite by pinning one vertex per
    connected component (exact, because ``b`` sums to zero on each component) plus a
    ``1e-12`` relative mass shift that keeps the factorisation regular whatever the weights.
    """

    def __init__(self, V, F, t, labels):
        n = V.shape[0]
        self.F = F
        self.grad, self.area = face_gradients(V, F)
        L = _stiffness(self.grad, self.area, F, n)
        mass = np.bincount(F.ravel(), weights=np.repeat(self.area / 3.0, 3), minlength=n)
        unused = mass <= 0.0
        heat = (sp.diags(mass + unused) + t * L).tocsc()
        self._heat = _factor_spd(heat)
        _, first = np.unique(labels, return_index=True)
        pin = np.zeros(n)
        diag = L.diagonal()
        pin[first] = diag.mean() if n and diag.mean() > 0 else 1.0
        shift = 1e-12 * (mass + unused) / t
        poisson = (L + sp.diags(pin + shift)).tocsc()
        self._poisson = _factor_spd(poisson)

    def solve(self, src):
        F = self.F
        delta = np.zeros(self._heat.shape[0])
        delta[src] = 1.0
        u = self._heat.solve(delta)
        uf = u[F]
        # Scale by the face's largest |u| before taking the norm: far from the sources u is
        # ~1e-150 and |grad u|^2 would underflow although the direction is well defined.
        scale = np.abs(uf).max(axis=1)
        ok = scale > 0.0
        uf = uf / np.where(ok, scale, 1.0)[:, None]
        gu = np.einsum("fk,fkd->fd", uf, self.grad)
        norm = np.sqrt(np.einsum("fd,fd->f", gu, gu))
        ok &= norm > 0.0
        X = -gu / np.where(ok, norm, 1.0)[:, None]
        X[~ok] = 0.0
        b = np.einsum("fkd,fd->fk", self.grad, X) * self.area[:, None]
        rhs = np.bincount(F.ravel(), weights=b.ravel(), minlength=delta.size)
        return self._poisson.solve(rhs)


# --------------------------------------------------------------------------- public solver


def _potpourri3d():
    try:
        import potpourri3d
    except ImportError:  # pragma: no cover - potpourri3d is a declared dependency
        return None
    return potpourri3d


class GeodesicSolver:
    """Heat-method geodesic distance to a set of source vertices on a fixed mesh.

    Construction builds and factorises the two linear systems of the heat method (the costly
    part); each :meth:`distance` call is two back-substitutions.  The mesh may be
    non-orientable, have several connected components, unused vertices and degenerate faces.

    Parameters
    ----------
    V : (n, 3) float64 array
        Vertex positions.
    F : (m, 3) int64 array
        Triangles; their winding is not used.
    backend : {"auto", "potpourri3d", "scipy"}
        ``"potpourri3d"``: geometry-central's solver on an intrinsic Delaunay triangulation
        (``use_robust=True``), as the paper used.  ``"scipy"``: this module's own
        implementation on the mesh as given (cotangent weights, SuperLU).  ``"auto"``
        (default): potpourri3d, and the own solver where potpourri3d is missing, refuses the
        mesh, returns a non-finite value or is asked to reach farther than 250 ``sqrt(t)``
        from the sources (see ``t_coef``).  docs/geodesics.md compares the two.
    t_coef : float
        Diffusion time ``t = t_coef * h^2`` with ``h`` the mean length of the face sides;
        default 1 (the heat method's standard choice).  float64 resolves the heat kernel only
        to a limited distance from the sources (250 ``sqrt(t)`` with potpourri3d, 600 with the
        own solver); a :meth:`distance` whose result reaches farther is solved again with a
        larger ``t`` (and the solver keeps it), so the distance is never cut short.

    Attributes
    ----------
    n_vertices : int
    backend : str
        The backend in use (``"potpourri3d"`` or ``"scipy"``).
    t : float
        The diffusion time in use (length^2).
    mean_edge_length : float
        ``h`` (length).
    build_seconds : float
        Wall time of the construction (assembly and factorisation).
    """

    def __init__(
        self, V: np.ndarray, F: np.ndarray, backend: Backend = "auto", t_coef: float = 1.0
    ) -> None:
        if backend not in ("auto", "potpourri3d", "scipy"):
            raise ParameterError(
                f"geodesic backend = {backend!r}: allowed 'auto', 'potpourri3d', 'scipy'"
            )
        if not (math.isfinite(t_coef) and t_coef > 0.0):
            raise ParameterError(f"heat-method t_coef = {t_coef!r}: must be a positive number")
        start = time.perf_counter()
        V, F = _check_mesh(V, F)
        n = V.shape[0]
        self.n_vertices = n
        # Work on the vertices some face uses; the rest are isolated (own components).
        used = np.zeros(n, dtype=np.bool_)
        used[F.ravel()] = True
        self._used = np.flatnonzero(used)
        remap = np.full(n, -1, dtype=np.int64)
        remap[self._used] = np.arange(self._used.size)
        self._remap = remap
        self._V = V[self._used]
        self._F = remap[F]
        nu = self._used.size
        if nu:
            a, b = self._F.ravel(), np.roll(self._F, -1, axis=1).ravel()
            graph = sp.csr_matrix((np.ones(a.size), (a, b)), shape=(nu, nu))
            self._n_comp, self._labels = connected_components(graph, directed=False)
            sides = np.linalg.norm(self._V[a] - self._V[b], axis=1)
            h = float(sides.mean())
            if not h > 0.0:
                raise MeshError("every edge has zero length; the mesh has no extent")
        else:
            self._n_comp, self._labels = 0, np.zeros(0, dtype=np.int64)
            h = 1.0
        self.mean_edge_length = h
        self._auto = backend == "auto"
        self._strict = backend == "potpourri3d"
        if self._strict and _potpourri3d() is None:  # pragma: no cover - declared dependency
            raise ParameterError("geodesic backend 'potpourri3d' is not installed")
        self._pp3d = None
        self._own: _ScipyHeat | None = None
        self.backend = "scipy" if backend == "scipy" else "potpourri3d"
        self._build(t_coef)
        self.build_seconds = time.perf_counter() - start

    def _build(self, t_coef: float) -> None:
        """Factorise for diffusion time ``t_coef * h^2`` with the current backend."""
        self._t_coef = t_coef
        self.t = t_coef * self.mean_edge_length**2
        self._pp3d = None
        self._own = None
        if not self._used.size:
            return
        if self.backend == "potpourri3d":
            pp3d = _potpourri3d()
            try:
                if pp3d is None:  # pragma: no cover - potpourri3d is a declared dependency
                    raise RuntimeError("potpourri3d is not installed")
                self._pp3d = pp3d.MeshHeatMethodDistanceSolver(
                    self._V, self._F, t_coef=t_coef, use_robust=True
                )
                return
            except (RuntimeError, ValueError) as err:
                if self._strict:
                    raise MeshError(f"potpourri3d refused the mesh: {err}") from err
                self.backend = "scipy"
        self._own = _ScipyHeat(self._V, self._F, self.t, self._labels)

    def distance(self, sources: np.ndarray) -> np.ndarray:
        """Geodesic distance from every vertex to its nearest source.

        Parameters
        ----------
        sources : (k,) int64 array or (n,) bool array
            Source vertex indices, or a mask over the vertices; at least one source.

        Returns
        -------
        d : (n,) float64 array
            Distances in the units of ``V``: exactly 0 at the sources, non-negative and finite
            everywhere.  Vertices that no source can reach (another connected component, or a
            vertex no face uses) get the largest distance found elsewhere, so that their
            closeness ``1 - d / max(d)`` is 0.
        """
        src = source_indices(sources, self.n_vertices)
        out = np.zeros(self.n_vertices)
        reached = np.zeros(self.n_vertices, dtype=np.bool_)
        reached[src] = True
        src_used = self._remap[src]
        src_used = src_used[src_used >= 0]
        if src_used.size:
            d_used, ok = self._solve_within_reach(src_used)
            out[self._used[ok]] = d_used[ok]
            reached[self._used[ok]] = True
        if not reached.all():
            out[~reached] = out[reached].max()
        out[src] = 0.0
        return out

    def _solve_within_reach(self, src_used: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # Where the true distance exceeds what float64 resolves, the computed one levels off
        # at about 350 sqrt(t) (potpourri3d) or 720 sqrt(t) (own solver), above the limits
        # checked here; each retry widens sqrt(t) by at least 1.5 times.
        for _ in range(12):
            d, ok = self._shifted(src_used)
            reach = float(d[ok].max()) / math.sqrt(self.t)
            limit = _MAX_SQRT_T[self.backend]
            if reach <= limit:
                break
            if self._auto and self.backend == "potpourri3d":
                self.backend = "scipy"
                self._build(self._t_coef)
            else:
                self._build(self._t_coef * (1.5 * reach / limit) ** 2)
        return d, ok

    def _shifted(self, src_used: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance on the used vertices and the mask of those a source reaches."""
        phi = self._solve(src_used)
        labels = self._labels
        counts = np.bincount(labels[src_used], minlength=self._n_comp)
        sums = np.bincount(labels[src_used], weights=phi[src_used], minlength=self._n_comp)
        # The Poisson solution is defined up to a constant per component (potpourri3d shifts
        # all components by one constant): make the sources' mean zero in each.
        offset = sums / np.maximum(counts, 1)
        d = np.maximum(phi - offset[labels], 0.0)
        d[src_used] = 0.0
        return d, (counts > 0)[labels]

    def _solve(self, src_used: np.ndarray) -> np.ndarray:
        if self._pp3d is not None:
            phi = np.asarray(self._pp3d.compute_distance_multisource(src_used), dtype=np.float64)
            if np.all(np.isfinite(phi)):
                return phi
            if self._strict:
                raise MeshError("potpourri3d returned non-finite distances on this mesh")
            self.backend = "scipy"
            self._build(self._t_coef)
        phi = self._own.solve(src_used)
        if not np.all(np.isfinite(phi)):  # pragma: no cover - guarded by the area floor
            raise MeshError("the heat method produced non-finite distances on this mesh")
        return phi


# --------------------------------------------------------------------------- amortisation


class GeodesicCache:
    """When to recompute the geodesic distance, and the computation itself.

    The simulation asks :meth:`needs_refresh` once per step; between refreshes it carries the
    last distance through splits and collapses with the mesh's attribute rules.  A refresh is
    due when any of these holds:

    * no distance has been computed yet;
    * ``sources_changed`` -- the user picked or dropped sources, or changed the source mode.
      Sources that splits and collapses carry along (SPEC section 1, stage 1) are not a change;
      the vertex-count rule covers them;
    * ``step - last_solve_step >= geodesic_refresh`` (so ``geodesic_refresh = 1`` recomputes
      every step);
    * the vertex count moved by more than ``geodesic_growth_tol`` times the count at the last
      solve, or the vertices inserted and removed since then (the ``topology_changes``
      reported, accumulated) exceed that many.  Flips change no vertex value and need not be
      reported.

    Parameters
    ----------
    geodesic_refresh : int
        Recompute at least every this many steps; >= 1.  Default 1.
    geodesic_growth_tol : float
        Fraction of the vertex count, >= 0 (``inf`` disables the rule).  Default 0.05.
    backend : {"auto", "potpourri3d", "scipy"}
        Passed to :class:`GeodesicSolver`.

    Attributes
    ----------
    distance : (n,) float64 array or None
        The last computed distance (for the mesh of the last solve).
    n_solves : int
    last_solve_step : int
        -1 before the first solve.
    last_solve_seconds : float
        Wall time of the last :meth:`solve` (build and solve).
    """

    def __init__(
        self,
        geodesic_refresh: int = 1,
        geodesic_growth_tol: float = 0.05,
        backend: Backend = "auto",
    ) -> None:
        if isinstance(geodesic_refresh, bool) or not isinstance(
            geodesic_refresh, (int, np.integer)
        ):
            raise ParameterError(
                f"geodesic_refresh = {geodesic_refresh!r}: must be an integer >= 1 (steps)"
            )
        if geodesic_refresh < 1:
            raise ParameterError(f"geodesic_refresh = {geodesic_refresh}: must be >= 1 (steps)")
        tol = float(geodesic_growth_tol)
        if not tol >= 0.0:
            raise ParameterError(
                f"geodesic_growth_tol = {geodesic_growth_tol!r}: must be >= 0 (a fraction)"
            )
        if backend not in ("auto", "potpourri3d", "scipy"):
            raise ParameterError(
                f"geodesic backend = {backend!r}: allowed 'auto', 'potpourri3d', 'scipy'"
            )
        self.geodesic_refresh = int(geodesic_refresh)
        self.geodesic_growth_tol = tol
        self.backend: Backend = backend
        self.distance: np.ndarray | None = None
        self.n_solves = 0
        self.last_solve_step = -1
        self.last_solve_seconds = 0.0
        self._n_at_solve = 0
        self._changes_since_solve = 0

    def needs_refresh(
        self,
        step: int,
        n_vertices: int,
        sources_changed: bool = False,
        topology_changes: int = 0,
    ) -> bool:
        """Whether step ``step`` must recompute the distance (see the class docstring).

        Parameters
        ----------
        step : int
            The current step number (non-decreasing between calls).
        n_vertices : int
            Vertex count of the current mesh.
        sources_changed : bool
            The source selection changed since the previous call.
        topology_changes : int
            Vertices inserted plus vertices removed since the previous call (splits,
            collapses, ear removals), >= 0.
        """
        if topology_changes < 0:
            raise ParameterError(f"topology_changes = {topology_changes}: must be >= 0")
        self._changes_since_solve += int(topology_changes)
        if self.distance is None or sources_changed:
            return True
        if step - self.last_solve_step >= self.geodesic_refresh:
            return True
        allowed = self.geodesic_growth_tol * self._n_at_solve
        moved = abs(int(n_vertices) - self._n_at_solve)
        return moved > allowed or self._changes_since_solve > allowed

    def solve(self, V: np.ndarray, F: np.ndarray, sources: np.ndarray, step: int) -> np.ndarray:
        """Compute the distance on the current mesh and record it as the last solve.

        Parameters
        ----------
        V : (n, 3) float64 array
        F : (m, 3) int64 array
        sources : (k,) int64 array or (n,) bool array
        step : int

        Returns
        -------
        d : (n,) float64 array, see :meth:`GeodesicSolver.distance`.
        """
        start = time.perf_counter()
        d = GeodesicSolver(V, F, backend=self.backend).distance(sources)
        self.distance = d
        self.n_solves += 1
        self.last_solve_step = int(step)
        self._n_at_solve = d.shape[0]
        self._changes_since_solve = 0
        self.last_solve_seconds = time.perf_counter() - start
        return d
