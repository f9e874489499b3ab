"""Orientation and boundary of polygon meshes (triangles or quads) for the CAD stage.

A polygon mesh here is ``V`` (n, 3) float64 with faces ``P`` (m, k) int64, ``k`` = 3 or 4, each
row a cycle of vertex indices.  Nothing assumes that the input is consistently wound; these
functions find a consistent winding where one exists and, where none exists (a Möbius band),
the local winding of every vertex umbrella, which is all the offset needs.

Half-edge ``(f, i)`` runs from ``P[f, i]`` to ``P[f, (i + 1) % k]``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from cabbage.errors import MeshError


class PolygonEdges(NamedTuple):
    """Undirected edges of a polygon mesh and the half-edges on each side.

    Attributes
    ----------
    E : (e, 2) int64
        Edge endpoints, ``E[i, 0] < E[i, 1]``.
    EH : (e, 2) int64
        The half-edges ``k * f + i`` on each side, ``EH[i, 1] == -1`` on the boundary.
    max_faces_per_edge : int
        Largest number of faces around one edge (more than 2 means non-manifold).
    """

    E: np.ndarray
    EH: np.ndarray
    max_faces_per_edge: int


def polygon_edges(P: np.ndarray, n_vertices: int) -> PolygonEdges:
    """Edge table of polygon faces ``P`` (m, k) int64 on ``n_vertices`` vertices."""
    P = np.ascontiguousarray(P, dtype=np.int64)
    m, k = P.shape
    a = P.reshape(-1)
    b = np.roll(P, -1, axis=1).reshape(-1)
    lo = np.minimum(a, b)
    hi = np.maximum(a, b)
    keys = lo * np.int64(n_vertices) + hi
    order = np.argsort(keys, kind="stable")
    sk = keys[order]
    start = np.flatnonzero(np.r_[True, sk[1:] != sk[:-1]])
    counts = np.diff(np.r_[start, sk.size])
    E = np.stack([sk[start] // n_vertices, sk[start] % n_vertices], axis=1).astype(np.int64)
    EH = np.full((start.size, 2), -1, dtype=np.int64)
    EH[:, 0] = order[start]
    two = counts >= 2
    EH[two, 1] = order[start[two] + 1]
    return PolygonEdges(E, EH, int(counts.max()) if counts.size else 0)


def _face_adjacency(
    P: np.ndarray, edges: PolygonEdges
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """CSR face adjacency across interior edges: ``ptr`` (m+1,), ``nbr``, ``same`` (bool).

    ``same`` is True where the two faces traverse the shared edge in the same direction, i.e.
    where they are wound inconsistently with each other.
    """
    m, k = P.shape
    inner = edges.EH[:, 1] >= 0
    h0 = edges.EH[inner, 0]
    h1 = edges.EH[inner, 1]
    flat = P.reshape(-1)
    # direction of each half-edge relative to the sorted edge: True when start < end
    nxt = np.roll(P, -1, axis=1).reshape(-1)
    d0 = flat[h0] < nxt[h0]
    d1 = flat[h1] < nxt[h1]
    same = d0 == d1
    f0 = h0 // k
    f1 = h1 // k
    src = np.r_[f0, f1]
    dst = np.r_[f1, f0]
    sm = np.r_[same, same]
    order = np.argsort(src, kind="stable")
    ptr = np.zeros(m + 1, dtype=np.int64)
    np.add.at(ptr, src + 1, 1)
    ptr = np.cumsum(ptr)
    return ptr, dst[order].astype(np.int64), sm[order]


@njit(cache=True)
def _bfs_flip(ptr, nbr, same, m):  # pragma: no cover - compiled
    # ptr (m+1,), nbr (2e',), same (2e',) bool.  Returns flip (m,) bool, comp (m,), ok.
    flip = np.zeros(m, dtype=np.bool_)
    comp = np.full(m, -1, dtype=np.int64)
    queue = np.empty(m, dtype=np.int64)
    ok = True
    nc = 0
    for seed in range(m):
        if comp[seed] >= 0:
            continue
        comp[seed] = nc
        head = 0
        tail = 1
        queue[0] = seed
        while head < tail:
            f = queue[head]
            head += 1
            for j in range(ptr[f], ptr[f + 1]):
                g = nbr[j]
                want = flip[f] ^ same[j]
                if comp[g] < 0:
                    comp[g] = nc
                    flip[g] = want
                    queue[tail] = g
                    tail += 1
                elif flip[g] != want:
                    ok = False
        nc += 1
    return flip, comp, ok


def orient_polygons(P: np.ndarray, n_vertices: int) -> tuple[np.ndarray, bool]:
    """Re-wind faces consistently where the surface is orientable.

    Parameters
    ----------
    P : (m, k) int64
        Polygon faces (any winding).
    n_vertices : int
        Number of vertices.

    Returns
    -------
    P_oriented : (m, k) int64
        The faces, some reversed.  In each connected component the winding that the majority of
        the input faces already had is kept.  On a non-orientable component the faces are left
        as a spanning-tree orientation (consistent except across one seam).
    orientable : bool
        False when some component is non-orientable (a Möbius band).

    Raises
    ------
    MeshError
        If an edge has more than two faces.
    """
    P = np.ascontiguousarray(P, dtype=np.int64)
    m = P.shape[0]
    edges = polygon_edges(P, n_vertices)
    if edges.max_faces_per_edge > 2:
        raise MeshError("mesh is non-manifold: an edge is shared by more than two faces")
    ptr, nbr, same = _face_adjacency(P, edges)
    flip, comp, ok = _bfs_flip(ptr, nbr, same, np.int64(m))
    # keep the majority winding of each component
    nc = int(comp.max()) + 1 if m else 0
    flipped = np.bincount(comp, weights=flip.astype(np.float64), minlength=nc)
    size = np.bincount(comp, minlength=nc)
    invert = flipped > 0.5 * size
    flip = flip ^ invert[comp]
    out = P.copy()
    out[flip] = out[flip, ::-1]
    return out, bool(ok)


@njit(cache=True)
def umbrella_signs(P, fptr, fidx, n_vertices):  # pragma: no cover - compiled
    """Relative winding of every face corner within its vertex umbrella.

    P: (m, k) int64 faces; fptr (n+1,), fidx (k m,) the vertex-face CSR.
    Returns S (m, k) int8: for each vertex, the first incident face has sign +1 and every face
    of the umbrella the sign that makes its winding agree with it (0 where a corner could not be
    reached, which only happens at a non-manifold vertex), and the number of such vertices.
    """
    m, k = P.shape
    S = np.zeros((m, k), dtype=np.int8)
    bad = 0
    for v in range(n_vertices):
        a = fptr[v]
        b = fptr[v + 1]
        nf = b - a
        if nf == 0:
            continue
        # corner of v in each incident face
        corner = np.empty(nf, dtype=np.int64)
        for t in range(nf):
            f = fidx[a + t]
            for i in range(k):
                if P[f, i] == v:
                    corner[t] = i
        sign = np.zeros(nf, dtype=np.int8)
        sign[0] = 1
        changed = True
        while changed:
            changed = False
            for t in range(nf):
                if sign[t] == 0:
                    continue
                f = fidx[a + t]
                i = corner[t]
                fn = P[f, (i + 1) % k]  # f runs v -> fn
                fp = P[f, (i - 1) % k]  # f runs fp -> v
                for u in range(nf):
                    if sign[u] != 0:
                        continue
                    g = fidx[a + u]
                    j = corner[u]
                    gn = P[g, (j + 1) % k]
                    gp = P[g, (j - 1) % k]
                    # shared edge (v, fn): consistent if g runs fn -> v (gp == fn)
                    if gp == fn or gn == fp:
                        sign[u] = sign[t]
                        changed = True
                    elif gn == fn or gp == fp:
                        sign[u] = -sign[t]
                        changed = True
        for t in range(nf):
            if sign[t] == 0:
                bad += 1
                break
        for t in range(nf):
            S[fidx[a + t], corner[t]] = sign[t]
    return S, bad


def boundary_halfedges(P: np.ndarray, n_vertices: int) -> np.ndarray:
    """(b, 2) int64 boundary edges as the faces traverse them (start, end)."""
    edges = polygon_edges(P, n_vertices)
    h = edges.EH[edges.EH[:, 1] < 0, 0]
    flat = P.reshape(-1)
    nxt = np.roll(P, -1, axis=1).reshape(-1)
    if h.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    return np.stack([flat[h], nxt[h]], axis=1)


def boundary_loops(P: np.ndarray, n_vertices: int) -> list[np.ndarray]:
    """Boundary loops as vertex-index cycles, each (l,) int64.

    Works for any winding: loops are followed as undirected cycles.

    Raises
    ------
    MeshError
        If a boundary vertex has more than two boundary edges (a non-manifold vertex).
    """
    B = boundary_halfedges(P, n_vertices)
    if B.shape[0] == 0:
        return []
    deg = np.bincount(B.reshape(-1), minlength=n_vertices)
    if deg.max() > 2:
        raise MeshError(
            "mesh is non-manifold: a boundary vertex joins more than two boundary edges"
        )
    nb = np.full((n_vertices, 2), -1, dtype=np.int64)
    for a, b in B:
        nb[a, 0 if nb[a, 0] < 0 else 1] = b
        nb[b, 0 if nb[b, 0] < 0 else 1] = a
    seen = np.zeros(n_vertices, dtype=bool)
    loops = []
    for s in np.unique(B.reshape(-1)):
        if seen[s]:
            continue
        loop = [s]
        seen[s] = True
        prev, cur = -1, s
        while True:
            c = nb[cur]
            nxt = c[0] if c[0] != prev else c[1]
            if nxt == s or nxt < 0 or seen[nxt]:
                break
            loop.append(nxt)
            seen[nxt] = True
            prev, cur = cur, nxt
        loops.append(np.asarray(loop, dtype=np.int64))
    return loops
