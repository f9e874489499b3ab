"""Bicubic Bézier patches over a closed quad solid: interpolating, smooth at the vertices,
creased at the rim.

Every patch is a *Coons patch* of its four boundary curves (the bilinearly blended surface
through them, which for cubic boundaries is itself bicubic), and every boundary curve depends
only on its own edge, so neighbouring patches share their boundaries exactly and the patches
close the solid.

* **Sheet curves.**  On the sheet, the cubic over edge ``a -> b`` interpolates ``a`` and ``b``
  with end tangents in the tangent planes of its ends: control points
  ``a, a + P_a(b - a) / 3, b + P_b(a - b) / 3, b`` where ``P_v`` projects onto the plane normal
  to the vertex normal ``n_v`` (the edge construction of PN triangles).  On the rim the
  tangent at a rim vertex is the rim polyline's direction there (its neighbours' difference,
  in the tangent plane), so the rim is a G1 curve through the rim vertices.  All curves at a
  vertex are tangent to its tangent plane, so the patches around a vertex share their tangent
  plane there; along edges they are close to, but not exactly, G1.
* **Offset curves.**  Solid vertex ``x`` sits at sheet vertex ``v`` plus a displacement
  ``d_x`` along ``n_v``.  The curve over solid edge ``x -> y`` is the sheet curve over
  ``v -> w`` plus the linear blend of ``d_x`` and ``d_y``.  A rim wall's vertical edges join a
  vertex's two copies: their curves are straight lines, and the wall (the Coons patch between
  the rim curves of the two faces) is a ruled surface meeting both faces at a crease.

So each patch of the solid is the sheet's Coons patch plus the bilinear blend of its corners'
displacements: the nets are affine in the thickness, and at thickness 0 both faces are the
sheet's patches.  The sheet patches pass through the vertices of the quad sheet, which are
vertices of the grown surface.

Every patch is a 4 x 4 control net ``B[i, j]`` with ``i`` running from corner 0 to corner 1 of
its quad and ``j`` from corner 0 to corner 3; the boundary rows of adjacent patches are
bitwise identical (each edge's row is computed once and copied).
"""

from __future__ import annotations

import numpy as np

from cabbage.cad.offset import Solid
from cabbage.cad.topology import polygon_edges


def _rim_tangents(Q: np.ndarray, V: np.ndarray, N: np.ndarray) -> np.ndarray:
    """(n, 3) unit rim directions at rim vertices (zero elsewhere), in the tangent planes."""
    n = V.shape[0]
    edges = polygon_edges(Q, n)
    rim = edges.E[edges.EH[:, 1] < 0]
    T = np.zeros((n, 3))
    if rim.shape[0] == 0:
        return T
    # the difference of a rim vertex's two rim neighbours (its sign does not matter: the
    # curves use the tangent line)
    nb = np.full((n, 2), -1, dtype=np.int64)
    for a, b in rim.tolist():
        nb[a, 0 if nb[a, 0] < 0 else 1] = b
        nb[b, 0 if nb[b, 0] < 0 else 1] = a
    on = np.flatnonzero(nb[:, 0] >= 0)
    T[on] = V[nb[on, 1]] - V[nb[on, 0]]
    T[on] -= np.einsum("ij,ij->i", T[on], N[on])[:, None] * N[on]
    norm = np.linalg.norm(T[on], axis=1)
    ok = norm > 0
    T[on[ok]] /= norm[ok, None]
    return T


def sheet_curves(
    V: np.ndarray, Q: np.ndarray, N: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Cubic control points over every edge of the quad sheet ``(V, Q)`` with normals ``N``.

    Returns ``E`` (e, 2) int64 edges (``E[i, 0] < E[i, 1]``) and ``C`` (e, 4, 3) float64
    control points running from ``E[i, 0]`` to ``E[i, 1]``.
    """
    n = V.shape[0]
    edges = polygon_edges(Q, n)
    E = edges.E
    a, b = E[:, 0], E[:, 1]
    d = V[b] - V[a]
    rim = edges.EH[:, 1] < 0
    ta = d - np.einsum("ij,ij->i", d, N[a])[:, None] * N[a]
    tb = -d - np.einsum("ij,ij->i", -d, N[b])[:, None] * N[b]
    if np.any(rim):
        T = _rim_tangents(Q, V, N)
        r = np.flatnonzero(rim)
        ua, ub = T[a[r]], T[b[r]]
        ta[r] = np.einsum("ij,ij->i", d[r], ua)[:, None] * ua
        tb[r] = np.einsum("ij,ij->i", -d[r], ub)[:, None] * ub
    C = np.empty((E.shape[0], 4, 3))
    C[:, 0] = V[a]
    C[:, 1] = V[a] + ta / 3.0
    C[:, 2] = V[b] + tb / 3.0
    C[:, 3] = V[b]
    return E, C


def coons_nets(rows: np.ndarray) -> np.ndarray:
    """Bicubic nets of the Coons patches of four cubic boundaries per patch.

    Parameters
    ----------
    rows : (m, 4, 4, 3) float64
        Per patch the control points of its boundary curves in the order
        ``j = 0`` (corner 0 -> 1), ``i = 3`` (corner 1 -> 2), ``j = 3`` (corner 3 -> 2),
        ``i = 0`` (corner 0 -> 3).

    Returns
    -------
    (m, 4, 4, 3) float64
        Nets ``B[i, j]`` whose boundary rows are exactly ``rows``.
    """
    c0, d1, c1, d0 = rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3]
    s = np.arange(4) / 3.0
    u = s[None, :, None, None]  # along i
    v = s[None, None, :, None]  # along j
    p00, p30 = c0[:, None, None, 0], c0[:, None, None, 3]
    p03, p33 = c1[:, None, None, 0], c1[:, None, None, 3]
    B = (
        (1.0 - v) * c0[:, :, None] + v * c1[:, :, None]
        + (1.0 - u) * d0[:, None, :] + u * d1[:, None, :]
        - ((1.0 - u) * (1.0 - v) * p00 + u * (1.0 - v) * p30
           + (1.0 - u) * v * p03 + u * v * p33)
    )
    B[:, :, 0] = c0
    B[:, :, 3] = c1
    B[:, 0, :] = d0
    B[:, 3, :] = d1
    return B


def _edge_rows(X: np.ndarray, D: np.ndarray, n: int, E: np.ndarray, C: np.ndarray,
               a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Control points (k, 4, 3) of the solid curves ``a -> b`` (solid vertex indices).

    Computed once per undirected solid edge (from the lower index) and copied, so that both
    patches along an edge get bitwise identical rows.
    """
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    key = lo * np.int64(2 * n) + hi
    uk, inv = np.unique(key, return_inverse=True)
    ulo, uhi = uk // (2 * n), uk % (2 * n)
    sa, sb = ulo % n, uhi % n
    rows = np.empty((uk.size, 4, 3))
    same = sa == sb  # a vertical wall edge: a vertex and its other copy
    s = np.arange(4) / 3.0
    blend = (1.0 - s)[None, :, None] * D[ulo][:, None] + s[None, :, None] * D[uhi][:, None]
    rows[same] = X[ulo[same]][:, None] - D[ulo[same]][:, None] + blend[same]
    other = ~same
    if np.any(other):
        ka = np.minimum(sa[other], sb[other])
        kb = np.maximum(sa[other], sb[other])
        ekey = E[:, 0] * np.int64(n) + E[:, 1]
        e = np.searchsorted(ekey, ka * np.int64(n) + kb)
        curve = C[e]
        flip = sa[other] > sb[other]
        curve[flip] = curve[flip, ::-1]
        rows[other] = curve + blend[other]
    out = rows[inv]
    rev = a > b
    out[rev] = out[rev, ::-1]
    return out


def solid_nets(solid: Solid) -> np.ndarray:
    """Bicubic control nets of every quad of ``solid`` (see the module docstring).

    Returns
    -------
    (m', 4, 4, 3) float64
        Nets in the order of ``solid.Q``.
    """
    n = solid.base.shape[0]
    m = solid.n_front
    sheet_Q = solid.Q[:m] % n
    E, C = sheet_curves(solid.base, sheet_Q, solid.normals)
    Q = solid.Q
    rows = np.empty((Q.shape[0], 4, 4, 3))
    for k, (i, j) in enumerate(((0, 1), (1, 2), (3, 2), (0, 3))):
        rows[:, k] = _edge_rows(solid.V, solid.displacement, n, E, C, Q[:, i], Q[:, j])
    return coons_nets(rows)


def bilinear_nets(V: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """2 x 2 nets of the bilinear patches through the corners of quads ``Q`` (same layout)."""
    B = np.empty((Q.shape[0], 2, 2, 3))
    B[:, 0, 0], B[:, 1, 0], B[:, 1, 1], B[:, 0, 1] = V[Q[:, 0]], V[Q[:, 1]], V[Q[:, 2]], V[Q[:, 3]]
    return B


def _bernstein(p: int, t: np.ndarray) -> np.ndarray:
    from math import comb

    t = np.asarray(t, dtype=np.float64)[:, None]
    i = np.arange(p + 1)[None, :]
    c = np.array([comb(p, j) for j in range(p + 1)], dtype=np.float64)[None, :]
    return c * t**i * (1.0 - t) ** (p - i)


def bezier_eval(B: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Evaluate Bézier nets ``B`` (m, p+1, p+1, 3) at parameters ``u``, ``v`` (k,) in [0, 1].

    Returns (m, k, 3) float64 points (``u`` along the first net index).
    """
    p = B.shape[1] - 1
    bu = _bernstein(p, np.asarray(u, dtype=np.float64))
    bv = _bernstein(p, np.asarray(v, dtype=np.float64))
    return np.einsum("ki,kj,mijc->mkc", bu, bv, B)


def grid_triangles(res: int, flip: np.ndarray) -> np.ndarray:
    """Triangles (m, 2 res^2, 3) of a ``(res+1)^2`` sample grid per patch (local indices).

    Cell ``(i, j)`` is split along its diagonal from ``(i, j)`` to ``(i+1, j+1)``, or along the
    other one where ``flip`` (m,) is set.  The triangles are wound like the quads.
    """
    idx = np.arange((res + 1) ** 2).reshape(res + 1, res + 1)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    main = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    anti = np.concatenate([np.stack([a, b, d], 1), np.stack([b, c, d], 1)])
    return np.where(np.asarray(flip, dtype=bool)[:, None, None], anti[None], main[None])


def back_flags(solid: Solid) -> np.ndarray:
    """(m',) bool: the back quads, whose grids are split along the other diagonal.

    A back quad runs ``q3 q2 q1 q0``, so its net is its front quad's net with ``j`` reversed;
    splitting its cells the other way gives the same triangles as the front, and the two
    tessellated faces are offsets of one tessellated sheet.
    """
    flags = np.zeros(solid.Q.shape[0], dtype=bool)
    flags[solid.n_front : 2 * solid.n_front] = True
    return flags


def sample_patches(B: np.ndarray, res: int) -> np.ndarray:
    """(m, (res+1)^2, 3) samples of every patch on a uniform ``(res+1)^2`` grid."""
    g = np.linspace(0.0, 1.0, res + 1)
    uu, vv = np.meshgrid(g, g, indexing="ij")
    return bezier_eval(B, uu.ravel(), vv.ravel())


def weld(P: np.ndarray, T_local: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weld per-patch samples ``P`` (m, k, 3) into one triangle mesh.

    ``T_local`` (m, t, 3) are triangles in local sample indices.  Samples closer than a
    round-off tolerance are merged (samples on shared patch boundaries agree to an ulp), so
    the mesh is watertight exactly when the patches close the solid.

    Returns
    -------
    V : (n, 3) float64
    T : (m t, 3) int64
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    m, k = P.shape[0], P.shape[1]
    flat = P.reshape(-1, 3)
    T = (T_local + (np.arange(m) * k)[:, None, None]).reshape(-1, 3)
    tol = 1e-9 * max(float(np.ptp(flat, axis=0).max()), 1e-300)
    pairs = cKDTree(flat).query_pairs(tol, output_type="ndarray")
    graph = coo_matrix(
        (np.ones(pairs.shape[0]), (pairs[:, 0], pairs[:, 1])), shape=(flat.shape[0],) * 2
    )
    _, label = connected_components(graph, directed=False)
    first = np.full(label.max() + 1, -1, dtype=np.int64)
    first[label[::-1]] = np.arange(flat.shape[0])[::-1]
    return flat[first], label[T].astype(np.int64)


def bezier_solid_mesh(
    B: np.ndarray, res: int = 4, flip: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Sample every patch on a ``(res+1)^2`` grid and weld the samples into a triangle mesh.

    ``flip`` (m,) bool splits the grid cells of those patches along the other diagonal
    (``back_flags``).  Returns ``V`` (n, 3) and ``T`` (2 m res^2, 3), wound like the quads.
    """
    m = B.shape[0]
    flip = np.zeros(m, dtype=bool) if flip is None else flip
    return weld(sample_patches(B, res), grid_triangles(res, flip))
