"""Tests of cabbage.growth: growth factors, heat-method geodesics, the refresh policy."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import Delaunay

from cabbage.errors import MeshError, ParameterError
from cabbage.growth import (
    GeodesicCache,
    GeodesicSolver,
    cotan_stiffness,
    face_gradients,
    growth_factor,
    lumped_mass,
    normalised_closeness,
    source_indices,
)
from cabbage.mesh.adjacency import boundary_vertex_mask, edge_table

BACKENDS = ["potpourri3d", "scipy"]


# --------------------------------------------------------------------------- meshes


def disk(rings: int, radius: float = 1.0):
    """Flat disk: rings k = 1..K of round(2 pi k) points (rotated per ring), Delaunay."""
    pts = [np.zeros((1, 2))]
    for k in range(1, rings + 1):
        m = int(round(2 * np.pi * k))
        a = np.arange(m) * 2 * np.pi / m + 0.5 * k
        pts.append(k / rings * radius * np.stack([np.cos(a), np.sin(a)], axis=1))
    P = np.concatenate(pts)
    F = Delaunay(P).simplices.astype(np.int64)
    boundary = np.arange(len(P) - pts[-1].shape[0], len(P))
    return np.column_stack([P, np.zeros(len(P))]), F, boundary


def square(k: int, size: float = 1.0, seed: int = 0):
    """Flat square [0, size]^2: a k x k grid, slightly jittered inside, Delaunay."""
    x, y = np.meshgrid(np.linspace(0, size, k + 1), np.linspace(0, size, k + 1), indexing="ij")
    P = np.column_stack([x.ravel(), y.ravel()])
    inner = (P > 0).all(1) & (P < size).all(1)
    P[inner] += np.random.default_rng(seed).uniform(-0.2, 0.2, (inner.sum(), 2)) * size / k
    F = Delaunay(P).simplices.astype(np.int64)
    return np.column_stack([P, np.zeros(len(P))]), F


def _band_positions(i, j, nu, nv, width):
    u = 2 * np.pi * i / nu
    w = -width / 2 + width * j / (nv - 1)
    rad = 1.0 + w * np.cos(u / 2)
    return np.column_stack([rad * np.cos(u), rad * np.sin(u), w * np.sin(u / 2)])


def mobius(nu: int, nv: int, width: float = 0.5):
    """Moebius band: an nu x nv strip, its last column glued to the first with a half twist.

    Every cell is split along its main diagonal, so the glued triangles cannot be wound
    consistently.  Vertex (i, j) has index i * nv + j.
    """
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    V = _band_positions(i.ravel(), j.ravel(), nu, nv, width)
    ci, cj = (a.ravel() for a in np.meshgrid(np.arange(nu), np.arange(nv - 1), indexing="ij"))
    seam = ci == nu - 1
    a = ci * nv + cj
    d = ci * nv + cj + 1
    b = np.where(seam, nv - 1 - cj, (ci + 1) * nv + cj)
    c = np.where(seam, nv - 2 - cj, (ci + 1) * nv + cj + 1)
    F = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return V, F.astype(np.int64)


def mobius_double_cover(nu: int, nv: int, width: float = 0.5):
    """The orientable double cover of ``mobius(nu, nv)``: an annulus of 2 nu columns.

    Cover vertex (i, j) lies where band vertex ``project[i * nv + j]`` lies; columns i >= nu
    use the mirrored diagonal, so every cover triangle is congruent to the band triangle it
    covers and the discrete heat method on the cover, restricted to either sheet, is the one
    on the band.  All faces are wound consistently.
    """
    i, j = np.meshgrid(np.arange(2 * nu), np.arange(nv), indexing="ij")
    i, j = i.ravel(), j.ravel()
    V = _band_positions(i, j, nu, nv, width)
    project = np.where(i < nu, i * nv + j, (i - nu) * nv + (nv - 1 - j))
    ci, cj = (a.ravel() for a in np.meshgrid(np.arange(2 * nu), np.arange(nv - 1), indexing="ij"))
    n00 = ci * nv + cj
    n10 = ((ci + 1) % (2 * nu)) * nv + cj
    n11 = n10 + 1
    n01 = n00 + 1
    main = ci < nu
    t1 = np.where(main[:, None], np.column_stack([n00, n10, n11]), np.column_stack([n00, n10, n01]))
    t2 = np.where(main[:, None], np.column_stack([n00, n11, n01]), np.column_stack([n10, n11, n01]))
    return V, np.concatenate([t1, t2]).astype(np.int64), project


def edge_dijkstra(V, F, src):
    E = edge_table(F, len(V)).E
    w = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    graph = sp.csr_matrix((w, (E[:, 0], E[:, 1])), shape=(len(V), len(V)))
    return dijkstra(graph, directed=False, indices=src, min_only=True)


def boundary_of(V, F):
    et = edge_table(F, len(V))
    return np.flatnonzero(boundary_vertex_mask(et.E, et.EF, len(V)))


def gradient_norms(V, F, d):
    grad, _ = face_gradients(V, F)
    g = np.einsum("fk,fkd->fd", d[F], grad)
    return np.linalg.norm(g, axis=1)


# --------------------------------------------------------------------------- growth factor


def growth_factor_reference(x: float, p: float, s: float) -> float:
    """SPEC section 1 stage 2, one scalar at a time."""
    x = min(max(x, 0.0), 1.0)
    c = 2.0 / (1.0 - s) - 1.0
    if x <= p:
        return p * (x / p) ** c
    return 1.0 - (1.0 - p) * ((1.0 - x) / (1.0 - p)) ** c


def test_growth_factor_matches_scalar_reference():
    rng = np.random.default_rng(1)
    x = np.concatenate([rng.uniform(-0.2, 1.2, 500), [0.0, 1.0, 0.3]])
    for p, s in [(0.3, 0.0), (0.3, 0.5), (0.75, 0.9), (0.5, 0.99)]:
        ref = np.array([growth_factor_reference(v, p, s) for v in x])
        np.testing.assert_allclose(growth_factor(x, p, s), ref, rtol=1e-13, atol=1e-15)


def test_growth_factor_zero_steepness_is_identity():
    x = np.linspace(0, 1, 101)
    for p in (0.1, 0.5, 0.9):
        np.testing.assert_allclose(growth_factor(x, p, 0.0), x, atol=1e-15)


@settings(max_examples=200, deadline=None)
@given(
    p=st.floats(0.01, 0.99),
    s=st.floats(0.0, 0.98),
    x=st.lists(st.floats(0.0, 1.0), min_size=2, max_size=20),
)
def test_growth_factor_properties(p, s, x):
    x = np.sort(np.array(x))
    g = growth_factor(x, p, s)
    assert np.all((g >= 0) & (g <= 1))
    assert np.all(np.diff(g) >= -1e-15)  # monotone
    # both branches give p at x = p, and the end points are fixed
    np.testing.assert_allclose(growth_factor(np.array([0.0, p, 1.0]), p, s), [0.0, p, 1.0])
    # the two branches meet continuously at p
    eps = 1e-9
    lo, hi = growth_factor(np.array([p - eps, p + eps]), p, s)
    assert abs(hi - lo) < 1e-6
    # symmetry: g(1 - x; 1 - p) = 1 - g(x; p)
    np.testing.assert_allclose(growth_factor(1 - x, 1 - p, s), 1 - g, atol=1e-12)


def test_growth_factor_tends_to_step():
    x = np.array([0.0, 0.2, 0.38, 0.42, 0.6, 1.0])
    p = 0.4
    g = growth_factor(x, p, 0.9999)
    np.testing.assert_allclose(g, (x > p).astype(float), atol=1e-6)
    # and steeper is closer to the step everywhere off the cutoff
    err = [np.abs(growth_factor(x, p, s) - (x > p)).max() for s in (0.0, 0.5, 0.9, 0.99)]
    assert all(a > b for a, b in zip(err, err[1:], strict=False))


def test_growth_factor_clips_and_validates():
    np.testing.assert_allclose(growth_factor(np.array([-3.0, 7.0]), 0.5, 0.5), [0.0, 1.0])
    for p, s in [(0.0, 0.5), (1.0, 0.5), (0.5, 1.0), (0.5, -0.1), (float("nan"), 0.5)]:
        with pytest.raises(ParameterError):
            growth_factor(np.array([0.5]), p, s)
    with pytest.raises(ParameterError, match="NaN"):
        growth_factor(np.array([0.5, np.nan]), 0.5, 0.5)


def test_normalised_closeness():
    np.testing.assert_allclose(normalised_closeness(np.array([0.0, 1.0, 4.0])), [1, 0.75, 0])
    np.testing.assert_array_equal(normalised_closeness(np.zeros(5)), np.ones(5))
    assert normalised_closeness(np.zeros(0)).shape == (0,)
    with pytest.raises(ParameterError):
        normalised_closeness(np.array([0.0, np.inf]))


# --------------------------------------------------------------------------- operators


def cotan_reference(V, F):
    """Dense cotangent stiffness from the textbook formula, one face at a time."""
    n = len(V)
    L = np.zeros((n, n))
    for f in F:
        for k in range(3):
            o, a, b = f[k], f[(k + 1) % 3], f[(k + 2) % 3]
            u, w = V[a] - V[o], V[b] - V[o]
            cot = np.dot(u, w) / np.linalg.norm(np.cross(u, w))
            L[a, b] -= cot / 2
            L[b, a] -= cot / 2
            L[a, a] += cot / 2
            L[b, b] += cot / 2
    return L


def random_surface(seed=3):
    """A bumpy, irregular open surface (a jittered Delaunay square lifted to a height field)."""
    V, F = square(8, seed=seed)
    V[:, 2] = 0.3 * np.sin(3 * V[:, 0]) * np.cos(2 * V[:, 1])
    return V, F


def test_cotan_stiffness_matches_textbook_and_potpourri3d():
    import potpourri3d as pp3d

    V, F = random_surface()
    L = cotan_stiffness(V, F).toarray()
    np.testing.assert_allclose(L, cotan_reference(V, F), atol=1e-12)
    np.testing.assert_allclose(L, pp3d.cotan_laplacian(V, F).toarray(), atol=1e-10)
    np.testing.assert_allclose(L.sum(axis=1), 0, atol=1e-12)
    assert np.linalg.eigvalsh(L).min() > -1e-10
    _, area = face_gradients(V, F)
    np.testing.assert_allclose(lumped_mass(V, F).sum(), area.sum())
    np.testing.assert_allclose(area, 0.5 * np.linalg.norm(
        np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1))


def test_face_gradient_of_linear_function_is_exact_and_winding_free():
    V, F = random_surface()
    grad, _ = face_gradients(V, F)
    a = np.array([0.3, -1.2, 0.7])
    g = np.einsum("fk,fkd->fd", (V @ a)[F], grad)
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    tangential = a - (n @ a)[:, None] * n  # the gradient is the in-plane part of a
    np.testing.assert_allclose(g, tangential, atol=1e-12)
    flipped, _ = face_gradients(V, F[:, ::-1])
    np.testing.assert_allclose(flipped, grad[:, ::-1], atol=1e-12)


def heat_method_reference(V, F, src):
    """Crane et al. 2013, Algorithm 1, dense and face by face, on one connected mesh.

    Gradients use each face's own unit normal N and its sides e_k (opposite vertex k, in the
    face's winding): grad phi_k = N x e_k / (2 A) -- a different formula from the module's
    normal-free Gram form, and correct on a non-orientable mesh because N and e_k flip together.
    """
    n = len(V)
    L = cotan_reference(V, F)
    mass = np.zeros(n)
    grads, areas = [], []
    for f in F:
        p = V[f]
        N = np.cross(p[1] - p[0], p[2] - p[0])
        A = np.linalg.norm(N) / 2
        N /= 2 * A
        grads.append([np.cross(N, p[(k + 2) % 3] - p[(k + 1) % 3]) / (2 * A) for k in range(3)])
        areas.append(A)
        mass[f] += A / 3
    sides = np.concatenate([np.linalg.norm(V[F[:, k]] - V[F[:, (k + 1) % 3]], axis=1)
                            for k in range(3)])
    t = sides.mean() ** 2
    delta = np.zeros(n)
    delta[src] = 1
    u = np.linalg.solve(np.diag(mass) + t * L, delta)
    div = np.zeros(n)
    for f, g, A in zip(F, grads, areas, strict=True):
        grad_u = sum(u[f[k]] * g[k] for k in range(3))
        X = -grad_u / np.linalg.norm(grad_u)
        for k in range(3):
            div[f[k]] += A * np.dot(g[k], X)
    phi = np.linalg.lstsq(L, div, rcond=None)[0]
    d = np.maximum(phi - phi[src].mean(), 0)
    d[src] = 0
    return d


@pytest.mark.parametrize("mesh", ["surface", "mobius"])
def test_own_heat_method_matches_dense_reference(mesh):
    V, F = random_surface() if mesh == "surface" else mobius(30, 5)
    src = np.array([0, 17])
    d = GeodesicSolver(V, F, backend="scipy").distance(src)
    np.testing.assert_allclose(d, heat_method_reference(V, F, src), atol=1e-8 * d.max())


def test_degenerate_faces_stay_finite():
    V, F = random_surface()
    V[F[5, 0]] = V[F[5, 1]]  # two vertices on top of each other: zero-area faces
    V[F[30, 0]] = 0.5 * (V[F[30, 1]] + V[F[30, 2]])  # a collinear (needle) triangle
    grad, area = face_gradients(V, F)
    assert np.all(np.isfinite(grad)) and np.all(area > 0)
    for backend in ("auto", "scipy"):
        d = GeodesicSolver(V, F, backend=backend).distance(boundary_of(V, F))
        assert np.all(np.isfinite(d)) and d.min() == 0.0 and d.max() > 0.2


# --------------------------------------------------------------------------- geodesics


@pytest.mark.parametrize("backend", BACKENDS)
def test_disk_distance_from_boundary_converges_to_R_minus_r(backend):
    errors = []
    for rings in (6, 12, 24):
        V, F, boundary = disk(rings, radius=2.0)
        d = GeodesicSolver(V, F, backend=backend).distance(boundary)
        exact = 2.0 - np.linalg.norm(V[:, :2], axis=1)
        errors.append(np.abs(d - exact).max() / 2.0)
        assert np.all(d[boundary] == 0)
    assert errors[-1] < 0.02  # a few percent of R, far less on the finest mesh
    assert errors[0] > errors[1] > errors[2]


@pytest.mark.parametrize("backend", BACKENDS)
def test_square_from_corner_is_euclidean(backend):
    errors = []
    for k in (10, 20, 40):
        V, F = square(k, size=3.0)
        corner = int(np.argmin(np.linalg.norm(V, axis=1)))
        d = GeodesicSolver(V, F, backend=backend).distance(np.array([corner]))
        errors.append(np.abs(d - np.linalg.norm(V - V[corner], axis=1)).max() / (3 * math.sqrt(2)))
    assert errors[-1] < 0.03
    assert errors[0] > errors[2]


@pytest.mark.parametrize("backend", BACKENDS)
def test_unit_gradient_away_from_sources(backend):
    V, F = square(30, size=1.0)
    corner = int(np.argmin(np.linalg.norm(V, axis=1)))
    d = GeodesicSolver(V, F, backend=backend).distance(np.array([corner]))
    # Several edge lengths from the source, and from the boundary: with the Neumann condition
    # of the heat step the unit field bends along a boundary that is not a source
    # (docs/geodesics.md), so |grad d| dips there.
    centre = V[F].mean(axis=1)[:, :2]
    far = (d[F].min(axis=1) > 0.2) & (np.minimum(centre, 1 - centre).min(axis=1) > 0.1)
    norms = gradient_norms(V, F, d)[far]
    assert abs(np.median(norms) - 1) < 0.02
    assert np.mean(np.abs(norms - 1) < 0.1) > 0.95


def test_backends_agree():
    V, F = random_surface()
    src = np.array([0, 40])
    a = GeodesicSolver(V, F, backend="potpourri3d").distance(src)
    b = GeodesicSolver(V, F, backend="scipy").distance(src)
    assert np.abs(a - b).max() < 0.02 * a.max()


def test_solver_is_independent_of_face_winding():
    V, F = random_surface()
    flip = np.random.default_rng(0).random(len(F)) < 0.5
    G = F.copy()
    G[flip] = G[flip][:, ::-1]  # an inconsistently wound copy of the same surface
    src = np.array([3])
    for backend in BACKENDS:
        a = GeodesicSolver(V, F, backend=backend).distance(src)
        b = GeodesicSolver(V, G, backend=backend).distance(src)
        np.testing.assert_allclose(a, b, atol=1e-9)


def test_mobius_mesh_is_non_orientable():
    """The band of these tests really has no consistent winding (checked by propagation)."""
    V, F = mobius(40, 6)
    et = edge_table(F, len(V))
    # orient faces by breadth-first propagation; a conflict proves non-orientability
    sign = np.zeros(len(F), dtype=int)
    sign[0] = 1
    queue, conflict = [0], False
    inner = np.flatnonzero(et.EF[:, 1] >= 0)

    def direction(f, a, b):  # +1 if face f (as wound, times its sign) runs a -> b
        k = list(F[f]).index(a)
        return 1 if F[f][(k + 1) % 3] == b else -1

    by_face = {}
    for e in inner:
        for f in et.EF[e]:
            by_face.setdefault(int(f), []).append(e)
    while queue:
        f = queue.pop()
        for e in by_face[f]:
            g = int(et.EF[e, 0] if et.EF[e, 1] == f else et.EF[e, 1])
            a, b = et.E[e]
            want = -sign[f] * direction(f, a, b) * direction(g, a, b)
            if sign[g] == 0:
                sign[g] = want
                queue.append(g)
            elif sign[g] != want:
                conflict = True
    assert conflict


@pytest.mark.parametrize("backend", BACKENDS)
def test_mobius_distance_equals_distance_on_double_cover(backend):
    """Distance on the band from S equals distance on its orientable cover from both lifts."""
    nu, nv = 90, 10
    V, F = mobius(nu, nv)
    Vc, Fc, project = mobius_double_cover(nu, nv)
    src = np.array([0, 37 * nv + 4])  # one boundary point, one interior point
    d = GeodesicSolver(V, F, backend=backend).distance(src)
    lifts = np.flatnonzero(np.isin(project, src))
    dc = GeodesicSolver(Vc, Fc, backend=backend).distance(lifts)
    # the two discrete problems are the same (potpourri3d: 3e-14, own solver: 1e-9 measured)
    np.testing.assert_allclose(dc, d[project], atol=1e-8 * d.max())
    assert np.all(np.isfinite(d)) and np.all(d[src] == 0) and d.min() == 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_mobius_distance_against_edge_dijkstra(backend):
    V, F = mobius(120, 12)
    src = boundary_of(V, F)[::25]
    d = GeodesicSolver(V, F, backend=backend).distance(src)
    dj = edge_dijkstra(V, F, src)
    h = np.linalg.norm(V[F[:, 0]] - V[F[:, 1]], axis=1).mean()
    assert np.all(np.isfinite(d)) and np.all(d[src] == 0)
    # Edge paths are never shorter than geodesics and, on this grid of right triangles with
    # one diagonal direction, at most sqrt(2) longer (across the other diagonal); the heat
    # method adds an error of about one edge length.
    assert np.all(d <= dj + h)
    assert np.all(d >= dj / math.sqrt(2) - h)
    ratio = np.median(d[dj > 5 * h] / dj[dj > 5 * h])
    assert 0.8 < ratio < 1.0


@pytest.mark.parametrize("backend", BACKENDS)
def test_components_unreachable_and_isolated_vertices(backend):
    V, F, boundary = disk(8)
    n = len(V)
    V2 = np.concatenate([V, 3 * V + [10, 0, 0], [[50.0, 0, 0]]])  # second disk, radius 3
    F2 = np.concatenate([F, F + n])
    exact = 1 - np.linalg.norm(V[:, :2], axis=1)
    # sources in both components: each is measured from its own boundary
    d = GeodesicSolver(V2, F2, backend=backend).distance(np.concatenate([boundary, boundary + n]))
    assert np.abs(d[:n] - exact).max() < 0.05
    assert np.abs(d[n:2 * n] - 3 * exact).max() < 0.15
    assert d[-1] == d[:-1].max()  # the isolated vertex is unreachable
    # sources in the first disk only: the second disk is unreachable -> max finite distance
    mask = np.zeros(len(V2), dtype=bool)
    mask[boundary] = True
    d = GeodesicSolver(V2, F2, backend=backend).distance(mask)
    assert np.abs(d[:n] - exact).max() < 0.05
    np.testing.assert_array_equal(d[n:], d[:n].max())
    np.testing.assert_array_equal(normalised_closeness(d)[n:], 0.0)
    # the isolated vertex can be a source itself
    d = GeodesicSolver(V2, F2, backend=backend).distance(np.array([len(V2) - 1]))
    assert np.all(d == 0)


def test_mesh_without_faces():
    V = np.random.default_rng(0).random((4, 3))
    solver = GeodesicSolver(V, np.zeros((0, 3), dtype=np.int64))
    np.testing.assert_array_equal(solver.distance(np.array([2])), np.zeros(4))


def test_long_mesh_is_not_cut_short():
    """Beyond ~350 sqrt(t) float64 loses the heat kernel's gradient; t is raised instead."""
    nx, ny = 900, 2
    x, y = np.meshgrid(np.arange(nx + 1.0), np.arange(ny + 1.0), indexing="ij")
    V = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    q = np.arange(nx * ny)
    i, j = q // ny, q % ny
    a, b = i * (ny + 1) + j, (i + 1) * (ny + 1) + j
    F = np.concatenate([np.column_stack([a, b, b + 1]), np.column_stack([a, b + 1, a + 1])])
    src = np.flatnonzero(V[:, 0] == 0)
    solver = GeodesicSolver(V, F)
    d = solver.distance(src)
    assert solver.backend == "scipy"  # auto moves to the own solver on long meshes
    assert np.abs(d - V[:, 0]).max() < 0.01 * nx


def test_source_validation():
    np.testing.assert_array_equal(source_indices(np.array([3, 1, 3]), 5), [1, 3])
    np.testing.assert_array_equal(source_indices(np.array([0, 1, 0, 0, 1], bool), 5), [1, 4])
    np.testing.assert_array_equal(source_indices(np.int64(2), 5), [2])
    for bad in (np.array([], dtype=np.int64), np.zeros(5, bool)):
        with pytest.raises(ParameterError, match="no growth sources"):
            source_indices(bad, 5)
    with pytest.raises(ParameterError, match="allowed"):
        source_indices(np.array([5]), 5)
    with pytest.raises(ParameterError, match="mask"):
        source_indices(np.ones(4, bool), 5)
    with pytest.raises(ParameterError):
        source_indices(np.array([0.5]), 5)


def test_mesh_validation():
    V, F, _ = disk(3)
    with pytest.raises(MeshError, match="range"):
        GeodesicSolver(V, F + 1000)
    with pytest.raises(MeshError, match="shape"):
        GeodesicSolver(V[:, :2], F)
    with pytest.raises(MeshError, match="NaN"):
        GeodesicSolver(np.where(V == V.max(), np.nan, V), F)
    with pytest.raises(MeshError, match="distinct"):
        GeodesicSolver(V, np.array([[0, 1, 1]]))
    with pytest.raises(ParameterError, match="backend"):
        GeodesicSolver(V, F, backend="exact")
    with pytest.raises(ParameterError, match="t_coef"):
        GeodesicSolver(V, F, t_coef=0.0)


# --------------------------------------------------------------------------- refresh policy


def test_cache_refresh_every_n_steps():
    V, F, boundary = disk(5)
    cache = GeodesicCache(geodesic_refresh=3, geodesic_growth_tol=np.inf)
    n = len(V)
    assert cache.needs_refresh(0, n)  # nothing computed yet
    d = cache.solve(V, F, boundary, step=0)
    assert d.shape == (n,) and cache.n_solves == 1
    assert [cache.needs_refresh(s, n) for s in (1, 2)] == [False, False]
    assert cache.needs_refresh(3, n)
    assert cache.needs_refresh(1, n, sources_changed=True)


def test_cache_every_step_when_refresh_is_one():
    V, F, boundary = disk(5)
    cache = GeodesicCache(geodesic_refresh=1, geodesic_growth_tol=np.inf)
    cache.solve(V, F, boundary, step=4)
    assert not cache.needs_refresh(4, len(V))
    assert cache.needs_refresh(5, len(V))


def test_cache_vertex_growth_and_churn():
    V, F, boundary = disk(5)
    n = len(V)
    cache = GeodesicCache(geodesic_refresh=100, geodesic_growth_tol=0.1)
    cache.solve(V, F, boundary, step=0)
    limit = int(0.1 * n)
    assert not cache.needs_refresh(1, n + limit)
    assert cache.needs_refresh(1, n + limit + 1)
    assert cache.needs_refresh(1, n - limit - 1)  # heavy collapsing counts too
    cache.solve(V, F, boundary, step=1)
    # as many splits as collapses: the count stays, the churn accumulates over steps
    assert not cache.needs_refresh(2, n, topology_changes=limit // 2)
    assert cache.needs_refresh(3, n, topology_changes=limit - limit // 2 + 1)
    cache.solve(V, F, boundary, step=3)
    assert not cache.needs_refresh(4, n)  # a solve resets the counters


def test_cache_validation():
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ParameterError, match="geodesic_refresh"):
            GeodesicCache(geodesic_refresh=bad)
    for bad in (-0.1, float("nan")):
        with pytest.raises(ParameterError, match="geodesic_growth_tol"):
            GeodesicCache(geodesic_growth_tol=bad)
    with pytest.raises(ParameterError, match="topology_changes"):
        GeodesicCache().needs_refresh(0, 10, topology_changes=-1)
