"""Bicubic Bézier patches over a closed quad solid: smooth sheets, crisp rims.

For the two offset sheets (the front and back quads of a ``Solid``, one open quad mesh whose
boundary is the rim) the control net of each quad is built the way Loop and Schaefer's
"Approximating Catmull-Clark subdivision surfaces with bicubic patches" (ACM TOG 2008) builds
its geometry patches:

* interior point of face ``f`` next to its corner ``v`` (valence ``n``, edge neighbours ``a``,
  ``b`` in ``f``, diagonal ``d``): ``(n v + 2 (a + b) + d) / (n + 5)``;
* edge point next to ``v`` on an interior edge: the mean of the two interior points next to
  ``v`` on either side, which makes adjacent patches C1 across the edge where both corners are
  regular (valence 4) and keeps them C0 (exactly shared boundary curves) everywhere;
* corner point: the mean of the edge points around ``v`` (the Catmull-Clark limit position).

On the rim the boundary curve is the uniform cubic B-spline of the rim vertices (corner
``(p + 4 v + q) / 6``, edge points at thirds), and boundary vertices use the regular weights
(``n = 4``) for their interior points.  Each rim wall is the ruled bicubic patch between the
rim curves of its two sheets, so walls meet the sheets along the rim curves at a crease.

Every patch is returned as a 4 x 4 control net ``B[i, j]`` with ``i`` running from corner 0 to
corner 1 of its quad and ``j`` from corner 0 to corner 3; boundary rows of adjacent patches are
bitwise identical, so the patches close the solid exactly.
"""

from __future__ import annotations

import numpy as np

from cabbage.cad.offset import Solid
from cabbage.cad.topology import polygon_edges


def bezier_nets(solid: Solid) -> np.ndarray:
    """Bicubic Bézier control nets of every quad of ``solid``.

    Parameters
    ----------
    solid : Solid
        A closed quad solid from ``cabbage.cad.offset.thicken``.

    Returns
    -------
    (m, 4, 4, 3) float64
        Control points per quad, in the order of ``solid.Q``.
    """
    X = solid.V
    n_sheet = 2 * solid.n_front
    S = solid.Q[:n_sheet]
    W = solid.Q[n_sheet:]
    nv = X.shape[0]
    m = S.shape[0]
    edges = polygon_edges(S, nv)
    E, EH = edges.E, edges.EH
    valence = np.bincount(E.reshape(-1), minlength=nv)
    boundary = EH[:, 1] < 0
    on_rim = np.zeros(nv, dtype=bool)
    on_rim[E[boundary].reshape(-1)] = True
    # rim neighbours of each rim vertex
    rim_nb = np.full((nv, 2), -1, dtype=np.int64)
    for a, b in E[boundary]:
        rim_nb[a, 0 if rim_nb[a, 0] < 0 else 1] = b
        rim_nb[b, 0 if rim_nb[b, 0] < 0 else 1] = a

    # interior points I[f, c] next to corner c of face f
    n_c = np.where(on_rim[S], 4, valence[S]).astype(np.float64)  # (m, 4)
    a = X[np.roll(S, -1, axis=1)]
    b = X[np.roll(S, 1, axis=1)]
    d = X[np.roll(S, 2, axis=1)]
    v = X[S]
    interior = (n_c[..., None] * v + 2.0 * (a + b) + d) / (n_c[..., None] + 5.0)

    # edge points per undirected edge: near E[:, 0] and near E[:, 1]
    def near(h: np.ndarray, end_is_lo: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        f, c = h // 4, h % 4
        start = interior[f, c]
        stop = interior[f, (c + 1) % 4]
        lo = np.where(end_is_lo[:, None], start, stop)
        hi = np.where(end_is_lo[:, None], stop, start)
        return lo, hi

    h0 = EH[:, 0]
    starts0 = S.reshape(-1)[h0]
    lo0, hi0 = near(h0, starts0 == E[:, 0])
    edge_lo = lo0.copy()
    edge_hi = hi0.copy()
    inner = ~boundary
    h1 = EH[inner, 1]
    starts1 = S.reshape(-1)[h1]
    lo1, hi1 = near(h1, starts1 == E[inner, 0])
    edge_lo[inner] = 0.5 * (lo0[inner] + lo1)
    edge_hi[inner] = 0.5 * (hi0[inner] + hi1)
    pa, pb = X[E[boundary, 0]], X[E[boundary, 1]]
    edge_lo[boundary] = (2.0 * pa + pb) / 3.0
    edge_hi[boundary] = (pa + 2.0 * pb) / 3.0

    # corner points: mean of the edge points around v (interior), rim B-spline (rim)
    corner = np.zeros((nv, 3))
    np.add.at(corner, E[:, 0], edge_lo)
    np.add.at(corner, E[:, 1], edge_hi)
    corner /= np.maximum(valence, 1)[:, None]
    rim = np.flatnonzero(on_rim)
    corner[rim] = (X[rim_nb[rim, 0]] + 4.0 * X[rim] + X[rim_nb[rim, 1]]) / 6.0

    # edge lookup: (start, end) -> the two edge points in that direction
    key = E[:, 0] * np.int64(nv) + E[:, 1]
    order = np.argsort(key)
    skey = key[order]

    def edge_points(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = np.minimum(p, q), np.maximum(p, q)
        e = order[np.searchsorted(skey, lo * np.int64(nv) + hi)]
        fwd = (p == E[e, 0])[:, None]
        return np.where(fwd, edge_lo[e], edge_hi[e]), np.where(fwd, edge_hi[e], edge_lo[e])

    B = np.empty((m + W.shape[0], 4, 4, 3))
    q0, q1, q2, q3 = S[:, 0], S[:, 1], S[:, 2], S[:, 3]
    B[:m, 0, 0], B[:m, 3, 0], B[:m, 3, 3], B[:m, 0, 3] = (
        corner[q0], corner[q1], corner[q2], corner[q3]
    )
    B[:m, 1, 0], B[:m, 2, 0] = edge_points(q0, q1)
    B[:m, 3, 1], B[:m, 3, 2] = edge_points(q1, q2)
    B[:m, 2, 3], B[:m, 1, 3] = edge_points(q2, q3)
    B[:m, 0, 2], B[:m, 0, 1] = edge_points(q3, q0)
    B[:m, 1, 1], B[:m, 2, 1] = interior[:, 0], interior[:, 1]
    B[:m, 2, 2], B[:m, 1, 2] = interior[:, 2], interior[:, 3]

    # walls [b+, a+, a-, b-]: top row along b+ -> a+, bottom row along b- -> a-, ruled between
    if W.shape[0]:
        w0, w1, w2, w3 = W[:, 0], W[:, 1], W[:, 2], W[:, 3]
        top = np.empty((W.shape[0], 4, 3))
        bot = np.empty((W.shape[0], 4, 3))
        top[:, 0], top[:, 3] = corner[w0], corner[w1]
        top[:, 1], top[:, 2] = edge_points(w0, w1)
        bot[:, 0], bot[:, 3] = corner[w3], corner[w2]
        bot[:, 1], bot[:, 2] = edge_points(w3, w2)
        for j in range(4):
            t = j / 3.0
            B[m:, :, j] = top * (1.0 - t) + bot * t
    return B


def bezier_eval(B: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Evaluate Bézier nets ``B`` (m, 4, 4, 3) at parameters ``u``, ``v`` (k,) in [0, 1].

    Returns (m, k, 3) float64 points (``u`` along the first net index).
    """
    def bern(t: np.ndarray) -> np.ndarray:
        s = 1.0 - t
        return np.stack([s**3, 3 * s * s * t, 3 * s * t * t, t**3], axis=1)  # (k, 4)

    bu, bv = bern(np.asarray(u, dtype=np.float64)), bern(np.asarray(v, dtype=np.float64))
    return np.einsum("ki,kj,mijc->mkc", bu, bv, B)


def bezier_solid_mesh(B: np.ndarray, res: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Sample every patch on a ``(res+1)^2`` grid and weld the samples into a triangle mesh.

    Samples on shared patch boundaries coincide exactly when the nets share their boundary
    rows, so the result is watertight exactly when the patches close the solid.

    Returns
    -------
    V : (n, 3) float64
    T : (2 m res^2, 3) int64, wound like the quads.
    """
    g = np.linspace(0.0, 1.0, res + 1)
    uu, vv = np.meshgrid(g, g, indexing="ij")
    P = bezier_eval(B, uu.ravel(), vv.ravel())  # (m, (res+1)^2, 3)
    m = B.shape[0]
    idx = np.arange((res + 1) ** 2).reshape(res + 1, res + 1)
    a = idx[:-1, :-1].ravel()
    b = idx[1:, :-1].ravel()
    c = idx[1:, 1:].ravel()
    d = idx[:-1, 1:].ravel()
    local = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    T = (local[None] + (np.arange(m) * (res + 1) ** 2)[:, None, None]).reshape(-1, 3)
    flat = P.reshape(-1, 3)
    # weld samples closer than a round-off tolerance (shared boundary samples agree to an ulp)
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    tol = 1e-9 * max(float(np.ptp(flat, axis=0).max()), 1e-300)
    pairs = cKDTree(flat).query_pairs(tol, output_type="ndarray")
    graph = coo_matrix(
        (np.ones(pairs.shape[0]), (pairs[:, 0], pairs[:, 1])), shape=(flat.shape[0],) * 2
    )
    _, label = connected_components(graph, directed=False)
    first = np.full(label.max() + 1, -1, dtype=np.int64)
    first[label[::-1]] = np.arange(flat.shape[0])[::-1]
    return flat[first], label[T].astype(np.int64)
