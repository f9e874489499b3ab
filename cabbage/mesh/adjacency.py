"""Adjacency derived from plain ``(V, F)`` arrays.

Every simulation stage after the topology phase works on dense arrays: positions ``V`` (n, 3)
float64 and faces ``F`` (m, 3) int64.  This module turns ``F`` into the edge and incidence
tables those stages need.  None of it assumes a consistent face orientation, so the same
tables describe a Möbius band.

Conventions (used by every kernel in the package):

* ``E``  (e, 2) int64 -- edge endpoints, ``E[i, 0] < E[i, 1]``, sorted lexicographically.
* ``EF`` (e, 2) int64 -- the faces on each side; ``EF[i, 1] == -1`` on a boundary edge.
* ``EO`` (e, 2) int64 -- the vertex opposite the edge in ``EF[i, 0]`` / ``EF[i, 1]``
  (``-1`` where there is no face).
* CSR one-ring ``ptr`` (n + 1,) int64, ``idx`` (2 e,) int64: neighbours of ``v`` are
  ``idx[ptr[v]:ptr[v + 1]]``.
* CSR vertex-face incidence ``fptr`` (n + 1,), ``fidx`` (3 m,).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, prange


@njit(cache=True)
def _edge_table(F, n_vertices):  # pragma: no cover - compiled
    # F: (m, 3) int64.  Returns E, EF, EO, number of edges with more than two faces.
    m = F.shape[0]
    keys = np.empty(3 * m, dtype=np.int64)
    for f in range(m):
        for k in range(3):
            a = F[f, (k + 1) % 3]
            b = F[f, (k + 2) % 3]
            if a > b:
                a, b = b, a
            keys[3 * f + k] = a * n_vertices + b
    order = np.argsort(keys, kind="mergesort")
    # count distinct keys
    ne = 0
    i = 0
    while i < 3 * m:
        j = i + 1
        while j < 3 * m and keys[order[j]] == keys[order[i]]:
            j += 1
        ne += 1
        i = j
    E = np.empty((ne, 2), dtype=np.int64)
    EF = np.full((ne, 2), -1, dtype=np.int64)
    EO = np.full((ne, 2), -1, dtype=np.int64)
    bad = 0
    e = 0
    i = 0
    while i < 3 * m:
        j = i + 1
        while j < 3 * m and keys[order[j]] == keys[order[i]]:
            j += 1
        key = keys[order[i]]
        E[e, 0] = key // n_vertices
        E[e, 1] = key % n_vertices
        if j - i > 2:
            bad += 1
        for t in range(min(j - i, 2)):
            c = order[i + t]
            EF[e, t] = c // 3
            EO[e, t] = F[c // 3, c % 3]
        e += 1
        i = j
    return E, EF, EO, bad


class EdgeTable(NamedTuple):
    """Edges of a triangle mesh with their incident faces and opposite vertices."""

    E: np.ndarray  # (e, 2) int64
    EF: np.ndarray  # (e, 2) int64, -1 where no face
    EO: np.ndarray  # (e, 2) int64, -1 where no face
    nonmanifold_edges: int


def edge_table(F: np.ndarray, n_vertices: int) -> EdgeTable:
    """Build the edge table of faces ``F`` (m, 3) on ``n_vertices`` vertices.

    Edges shared by more than two faces are counted in ``nonmanifold_edges``; only the first two
    faces are recorded for them.
    """
    F = np.ascontiguousarray(F, dtype=np.int64)
    if F.shape[0] == 0:
        z = np.zeros((0, 2), dtype=np.int64)
        return EdgeTable(z, z.copy(), z.copy(), 0)
    E, EF, EO, bad = _edge_table(F, np.int64(n_vertices))
    return EdgeTable(E, EF, EO, int(bad))


@njit(cache=True)
def csr_one_ring(E, n_vertices):  # pragma: no cover - compiled
    """One-ring CSR from edges ``E`` (e, 2): returns ``ptr`` (n+1,), ``idx`` (2e,)."""
    ptr = np.zeros(n_vertices + 1, dtype=np.int64)
    for i in range(E.shape[0]):
        ptr[E[i, 0] + 1] += 1
        ptr[E[i, 1] + 1] += 1
    for v in range(n_vertices):
        ptr[v + 1] += ptr[v]
    fill = ptr[:-1].copy()
    idx = np.empty(ptr[n_vertices], dtype=np.int64)
    for i in range(E.shape[0]):
        a = E[i, 0]
        b = E[i, 1]
        idx[fill[a]] = b
        fill[a] += 1
        idx[fill[b]] = a
        fill[b] += 1
    return ptr, idx


@njit(cache=True)
def csr_vertex_faces(F, n_vertices):  # pragma: no cover - compiled
    """Vertex-face incidence CSR from faces ``F`` (m, 3): ``fptr`` (n+1,), ``fidx`` (3m,)."""
    ptr = np.zeros(n_vertices + 1, dtype=np.int64)
    for f in range(F.shape[0]):
        for k in range(3):
            ptr[F[f, k] + 1] += 1
    for v in range(n_vertices):
        ptr[v + 1] += ptr[v]
    fill = ptr[:-1].copy()
    idx = np.empty(ptr[n_vertices], dtype=np.int64)
    for f in range(F.shape[0]):
        for k in range(3):
            v = F[f, k]
            idx[fill[v]] = f
            fill[v] += 1
    return ptr, idx


@njit(cache=True)
def boundary_vertex_mask(E, EF, n_vertices):  # pragma: no cover - compiled
    """(n,) bool: vertices on at least one boundary edge."""
    out = np.zeros(n_vertices, dtype=np.bool_)
    for i in range(E.shape[0]):
        if EF[i, 1] < 0:
            out[E[i, 0]] = True
            out[E[i, 1]] = True
    return out


@njit(cache=True)
def boundary_neighbours(E, EF, n_vertices):  # pragma: no cover - compiled
    """(n, 2) int64: the two boundary neighbours of each boundary vertex, -1 elsewhere.

    On a manifold boundary every boundary vertex has exactly two boundary neighbours.
    """
    out = np.full((n_vertices, 2), -1, dtype=np.int64)
    for i in range(E.shape[0]):
        if EF[i, 1] < 0:
            a = E[i, 0]
            b = E[i, 1]
            if out[a, 0] < 0:
                out[a, 0] = b
            else:
                out[a, 1] = b
            if out[b, 0] < 0:
                out[b, 0] = a
            else:
                out[b, 1] = a
    return out


@njit(cache=True, parallel=True)
def vertex_normals(V, F, fptr, fidx):  # pragma: no cover - compiled
    """(n, 3) unit vertex normals, orientation-agnostic.

    Each incident face normal (area weighted) is added with the sign that agrees with the
    vertex's largest incident face, so normals are meaningful on non-orientable surfaces too
    (SPEC section 3: use the local orientation of one face).
    """
    n = V.shape[0]
    m = F.shape[0]
    FN = np.empty((m, 3))
    for f in prange(m):
        a = F[f, 0]
        b = F[f, 1]
        c = F[f, 2]
        ux = V[b, 0] - V[a, 0]
        uy = V[b, 1] - V[a, 1]
        uz = V[b, 2] - V[a, 2]
        wx = V[c, 0] - V[a, 0]
        wy = V[c, 1] - V[a, 1]
        wz = V[c, 2] - V[a, 2]
        FN[f, 0] = uy * wz - uz * wy
        FN[f, 1] = uz * wx - ux * wz
        FN[f, 2] = ux * wy - uy * wx
    out = np.zeros((n, 3))
    for v in prange(n):
        best = -1.0
        ref = -1
        for t in range(fptr[v], fptr[v + 1]):
            f = fidx[t]
            a2 = FN[f, 0] ** 2 + FN[f, 1] ** 2 + FN[f, 2] ** 2
            if a2 > best:
                best = a2
                ref = f
        if ref < 0:
            out[v, 2] = 1.0
            continue
        sx = 0.0
        sy = 0.0
        sz = 0.0
        for t in range(fptr[v], fptr[v + 1]):
            f = fidx[t]
            d = FN[f, 0] * FN[ref, 0] + FN[f, 1] * FN[ref, 1] + FN[f, 2] * FN[ref, 2]
            s = 1.0 if d >= 0.0 else -1.0
            sx += s * FN[f, 0]
            sy += s * FN[f, 1]
            sz += s * FN[f, 2]
        ln = np.sqrt(sx * sx + sy * sy + sz * sz)
        if ln > 0.0:
            out[v, 0] = sx / ln
            out[v, 1] = sy / ln
            out[v, 2] = sz / ln
        else:
            out[v, 2] = 1.0
    return out
