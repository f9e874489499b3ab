"""Topology operations on a :class:`~cabbage.mesh.surface.SurfaceMesh` corner table.

Every operation is a numba kernel over the mesh arrays that either completes, leaving every
invariant of :func:`cabbage.mesh.validate.validate` intact, or refuses and returns a sentinel
(``-1`` / ``False``) without touching the mesh (SPEC section 1 stages 3 and 8):

* :func:`split_edge` -- boundary edges at the midpoint, interior edges at the Loop-weighted
  point ``3/8 (v1 + v2) + 1/8 (v3 + v4)``.
* :func:`flip_edge` -- never a boundary edge, never when the flipped edge exists already, never
  when a vertex would drop below valence 3.
* :func:`collapse_edge` -- only when the link condition holds and the boundary stays a
  manifold curve; no face may turn over.
* :func:`remove_ear` -- a boundary vertex with exactly two neighbours, both on the boundary:
  the vertex and its single face go.

Edges are named by a corner: corner ``c = 3 f + k`` names the edge of face ``f`` opposite its
``k``-th vertex.  No operation assumes a consistent orientation, so they work on the Möbius band.

Python wrappers at the bottom take a ``SurfaceMesh``, reserve capacity, call the kernel and
update the counters.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from cabbage.mesh.surface import (
    COLLAPSE_KEEP,
    COLLAPSE_MAX,
    COLLAPSE_MEAN,
    COLLAPSE_MIN,
    SPLIT_MAX,
    SPLIT_MEAN,
    SPLIT_MIN,
    SPLIT_ZERO,
    SurfaceMesh,
)

RING_MAX = 256  #: largest one-ring an operation will walk; larger vertices are left alone

# counts layout shared by all kernels
NV, NF, NEXT_ID = 0, 1, 2


# ---------------------------------------------------------------------------- local queries
@njit(cache=True)
def _pos(F, f, v):  # pragma: no cover - compiled
    for k in range(3):
        if F[f, k] == v:
            return k
    return -1


@njit(cache=True)
def vertex_ring(F, O, vcorner, v, out):  # pragma: no cover - compiled
    """Corners at vertex ``v`` in fan order into ``out``; returns (count, on_boundary).

    Walks across edges through the corner table without using orientation.  ``count == -1``
    when the ring is larger than ``out``.
    """
    c0 = vcorner[v]
    f0 = c0 // 3
    k0 = c0 % 3
    out[0] = c0
    count = 1
    boundary = False
    cross = 3 * f0 + (k0 + 1) % 3
    while True:
        o = O[cross]
        if o < 0:
            boundary = True
            break
        f2 = o // 3
        k2 = _pos(F, f2, v)
        c2 = 3 * f2 + k2
        if c2 == c0:
            break
        if count >= out.shape[0]:
            return -1, boundary
        out[count] = c2
        count += 1
        cross = 3 * f2 + (3 - (o % 3) - k2)
    if boundary:
        # walk the other way from c0 and prepend (order reversed; fan order not needed here)
        cross = 3 * f0 + (k0 + 2) % 3
        while True:
            o = O[cross]
            if o < 0:
                break
            f2 = o // 3
            k2 = _pos(F, f2, v)
            c2 = 3 * f2 + k2
            if count >= out.shape[0]:
                return -1, boundary
            out[count] = c2
            count += 1
            cross = 3 * f2 + (3 - (o % 3) - k2)
    return count, boundary


@njit(cache=True)
def vertex_neighbours(F, O, vcorner, v, corners, out):  # pragma: no cover - compiled
    """Distinct neighbours of ``v`` into ``out``; returns (count, on_boundary) or (-1, _)."""
    nc, boundary = vertex_ring(F, O, vcorner, v, corners)
    if nc < 0:
        return -1, boundary
    n = 0
    for t in range(nc):
        c = corners[t]
        f = c // 3
        k = c % 3
        for dk in (1, 2):
            w = F[f, (k + dk) % 3]
            seen = False
            for s in range(n):
                if out[s] == w:
                    seen = True
                    break
            if not seen:
                if n >= out.shape[0]:
                    return -1, boundary
                out[n] = w
                n += 1
    return n, boundary


@njit(cache=True)
def is_boundary_vertex(F, O, vcorner, v):  # pragma: no cover - compiled
    """True if ``v`` lies on a boundary edge (walks its fan)."""
    c0 = vcorner[v]
    f0 = c0 // 3
    k0 = c0 % 3
    if O[3 * f0 + (k0 + 1) % 3] < 0 or O[3 * f0 + (k0 + 2) % 3] < 0:
        return True
    cross = 3 * f0 + (k0 + 1) % 3
    for _ in range(10000):
        o = O[cross]
        if o < 0:
            return True
        f2 = o // 3
        k2 = _pos(F, f2, v)
        if 3 * f2 + k2 == c0:
            return False
        cross = 3 * f2 + (3 - (o % 3) - k2)
    return False


@njit(cache=True)
def _edge_exists(F, O, vcorner, a, b, corners):  # pragma: no cover - compiled
    nc, _ = vertex_ring(F, O, vcorner, a, corners)
    if nc < 0:
        return True  # be conservative
    for t in range(nc):
        c = corners[t]
        f = c // 3
        k = c % 3
        if F[f, (k + 1) % 3] == b or F[f, (k + 2) % 3] == b:
            return True
    return False


@njit(cache=True)
def _link(O, c_from, c_to):  # pragma: no cover - compiled
    if c_from >= 0:
        O[c_from] = c_to
    if c_to >= 0:
        O[c_to] = c_from


# ---------------------------------------------------------------------------- split
@njit(cache=True)
def split_edge(V, F, O, vcorner, valence, valive, falive, vid, attr, split_rules, counts, c):
    """Split the edge opposite corner ``c``; returns the new vertex or -1 (refused).

    Refuses when there is no room for one vertex and two faces (the wrapper reserves).
    """  # pragma: no cover - compiled
    nv = counts[NV]
    nf = counts[NF]
    if nv + 1 > V.shape[0] or nf + 2 > F.shape[0]:
        return -1
    f0 = c // 3
    k0 = c % 3
    if not falive[f0]:
        return -1
    p = F[f0, k0]
    a = F[f0, (k0 + 1) % 3]
    b = F[f0, (k0 + 2) % 3]
    c1 = O[c]
    m = nv
    # position: midpoint on the boundary, Loop-weighted inside
    if c1 < 0:
        for d in range(3):
            V[m, d] = 0.5 * (V[a, d] + V[b, d])
    else:
        q = F[c1 // 3, c1 % 3]
        for d in range(3):
            V[m, d] = 0.375 * (V[a, d] + V[b, d]) + 0.125 * (V[p, d] + V[q, d])
    for j in range(attr.shape[1]):
        r = split_rules[j]
        x = attr[a, j]
        y = attr[b, j]
        if r == SPLIT_MEAN:
            attr[m, j] = 0.5 * (x + y)
        elif r == SPLIT_ZERO:
            attr[m, j] = 0.0
        elif r == SPLIT_MAX:
            attr[m, j] = max(x, y)
        else:  # SPLIT_MIN
            attr[m, j] = min(x, y)
    valive[m] = True
    vid[m] = counts[NEXT_ID]
    counts[NEXT_ID] += 1
    counts[NV] = nv + 1

    # side 0: f0 = (p at k0, a at k0+1, b at k0+2) -> f0 = (p, a, m), g0 = (p, m, b)
    g0 = nf
    x_bp = O[3 * f0 + (k0 + 1) % 3]  # across edge (b, p), moves to g0
    F[g0, 0] = p
    F[g0, 1] = m
    F[g0, 2] = b
    F[f0, (k0 + 2) % 3] = m
    falive[g0] = True
    _link(O, 3 * g0 + 1, x_bp)  # g0 corner m opposite (b, p)
    _link(O, 3 * f0 + (k0 + 1) % 3, 3 * g0 + 2)  # (m, p) shared by f0 (corner a) and g0 (b)
    # halves of the split edge on side 0: f0 corner p -> (a, m); g0 corner p -> (m, b)
    h0a = 3 * f0 + k0
    h0b = 3 * g0 + 0
    vcorner[p] = 3 * f0 + k0
    vcorner[a] = 3 * f0 + (k0 + 1) % 3
    vcorner[b] = 3 * g0 + 2
    vcorner[m] = 3 * g0 + 1
    valence[p] += 1
    if c1 < 0:
        O[h0a] = -1
        O[h0b] = -1
        valence[m] = 3
        counts[NF] = nf + 1
        return m
    # side 1: f1 = (q at k1, s, t) with {s, t} = {a, b}
    f1 = c1 // 3
    k1 = c1 % 3
    q = F[f1, k1]
    s = F[f1, (k1 + 1) % 3]
    t = F[f1, (k1 + 2) % 3]
    g1 = nf + 1
    x_tq = O[3 * f1 + (k1 + 1) % 3]
    F[g1, 0] = q
    F[g1, 1] = m
    F[g1, 2] = t
    F[f1, (k1 + 2) % 3] = m
    falive[g1] = True
    _link(O, 3 * g1 + 1, x_tq)
    _link(O, 3 * f1 + (k1 + 1) % 3, 3 * g1 + 2)
    h1s = 3 * f1 + k1  # (s, m)
    h1t = 3 * g1 + 0  # (m, t)
    if s == a:
        _link(O, h0a, h1s)
        _link(O, h0b, h1t)
    else:
        _link(O, h0a, h1t)
        _link(O, h0b, h1s)
    vcorner[q] = 3 * f1 + k1
    vcorner[s] = 3 * f1 + (k1 + 1) % 3
    vcorner[t] = 3 * g1 + 2
    valence[q] += 1
    valence[m] = 4
    counts[NF] = nf + 2
    return m


# ---------------------------------------------------------------------------- flip
@njit(cache=True)
def flip_edge(F, O, vcorner, valence, falive, c, corners):  # pragma: no cover - compiled
    """Flip the interior edge opposite corner ``c``; returns True when flipped.

    Refuses boundary edges, an existing flipped edge, and valence dropping below 3.
    ``corners`` is a scratch buffer of length :data:`RING_MAX`.
    """
    f0 = c // 3
    k0 = c % 3
    c1 = O[c]
    if c1 < 0 or not falive[f0]:
        return False
    f1 = c1 // 3
    k1 = c1 % 3
    p = F[f0, k0]
    a = F[f0, (k0 + 1) % 3]
    b = F[f0, (k0 + 2) % 3]
    q = F[f1, k1]
    if p == q or f0 == f1:
        return False
    if valence[a] <= 3 or valence[b] <= 3:
        return False
    if _edge_exists(F, O, vcorner, p, q, corners):
        return False
    # old neighbours across the four outer edges
    x_pa = O[3 * f0 + (k0 + 2) % 3]  # opposite b in f0: edge (p, a)
    x_bp = O[3 * f0 + (k0 + 1) % 3]  # opposite a in f0: edge (b, p)
    ka = _pos(F, f1, a)
    kb = _pos(F, f1, b)
    y_qa = O[3 * f1 + kb]  # opposite b in f1: edge (q, a)
    y_qb = O[3 * f1 + ka]  # opposite a in f1: edge (q, b)
    # f0 <- (p, a, q) in f0's slots k0, k0+1, k0+2 ; f1 <- (q, b, p) in slots 0, 1, 2
    F[f0, k0] = p
    F[f0, (k0 + 1) % 3] = a
    F[f0, (k0 + 2) % 3] = q
    F[f1, 0] = q
    F[f1, 1] = b
    F[f1, 2] = p
    _link(O, 3 * f0 + k0, y_qa)  # corner p: (a, q)
    _link(O, 3 * f0 + (k0 + 2) % 3, x_pa)  # corner q: (p, a)
    _link(O, 3 * f1 + 0, x_bp)  # corner q: (b, p)
    _link(O, 3 * f1 + 2, y_qb)  # corner p: (q, b)
    _link(O, 3 * f0 + (k0 + 1) % 3, 3 * f1 + 1)  # diagonal (q, p): corner a | corner b
    valence[a] -= 1
    valence[b] -= 1
    valence[p] += 1
    valence[q] += 1
    vcorner[p] = 3 * f0 + k0
    vcorner[a] = 3 * f0 + (k0 + 1) % 3
    vcorner[q] = 3 * f1 + 0
    vcorner[b] = 3 * f1 + 1
    return True


# ---------------------------------------------------------------------------- collapse
@njit(cache=True)
def _face_normal(V, F, f, out):  # pragma: no cover - compiled
    a = F[f, 0]
    b = F[f, 1]
    c = F[f, 2]
    ux = V[b, 0] - V[a, 0]
    uy = V[b, 1] - V[a, 1]
    uz = V[b, 2] - V[a, 2]
    wx = V[c, 0] - V[a, 0]
    wy = V[c, 1] - V[a, 1]
    wz = V[c, 2] - V[a, 2]
    out[0] = uy * wz - uz * wy
    out[1] = uz * wx - ux * wz
    out[2] = ux * wy - uy * wx


@njit(cache=True)
def collapse_edge(
    V, F, O, vcorner, valence, valive, falive, attr, collapse_rules, c, keep_col,
    min_normal_cos, corners, ring_a, ring_b,
):  # pragma: no cover - compiled
    """Collapse the edge opposite corner ``c``; returns the surviving vertex or -1.

    The survivor is the endpoint with the larger ``attr[:, keep_col]`` (``keep_col < 0``: the
    first endpoint), so a picked source survives.  It moves to the boundary endpoint's position
    when exactly one endpoint is on the boundary, else to the midpoint.  Refused when the link
    condition fails (the common neighbours of the endpoints must be exactly the opposite
    vertices), when an interior edge joins two boundary vertices, when an opposite vertex would
    be left with too low a valence, or when any remaining incident face would turn by more than
    ``arccos(min_normal_cos)``.  ``corners``, ``ring_a``, ``ring_b`` are scratch buffers.
    """
    f0 = c // 3
    k0 = c % 3
    if not falive[f0]:
        return -1
    p = F[f0, k0]
    a = F[f0, (k0 + 1) % 3]
    b = F[f0, (k0 + 2) % 3]
    c1 = O[c]
    interior = c1 >= 0
    q = -1
    f1 = -1
    if interior:
        f1 = c1 // 3
        q = F[f1, c1 % 3]
        if q == p:
            return -1
    if keep_col >= 0 and attr[b, keep_col] > attr[a, keep_col]:
        a, b = b, a
    na, bnd_a = vertex_neighbours(F, O, vcorner, a, corners, ring_a)
    nb, bnd_b = vertex_neighbours(F, O, vcorner, b, corners, ring_b)
    if na < 0 or nb < 0:
        return -1
    if interior and bnd_a and bnd_b:
        return -1  # would pinch the surface at one boundary point
    # link condition: common neighbours == opposite vertices
    common = 0
    for i in range(na):
        w = ring_a[i]
        for j in range(nb):
            if ring_b[j] == w:
                if w != p and w != q:
                    return -1
                common += 1
                break
    if common != (2 if interior else 1):
        return -1
    # the opposite vertices keep enough valence
    bnd_p = is_boundary_vertex(F, O, vcorner, p)
    if valence[p] - 1 < (2 if bnd_p else 3):
        return -1
    if interior:
        bnd_q = is_boundary_vertex(F, O, vcorner, q)
        if valence[q] - 1 < (2 if bnd_q else 3):
            return -1
    # a boundary edge whose loop has three edges would vanish
    if not interior and na + nb - 3 < 2:
        return -1
    # new position
    nx = 0.5 * (V[a, 0] + V[b, 0])
    ny = 0.5 * (V[a, 1] + V[b, 1])
    nz = 0.5 * (V[a, 2] + V[b, 2])
    if bnd_b and not bnd_a:
        nx, ny, nz = V[b, 0], V[b, 1], V[b, 2]
    elif bnd_a and not bnd_b:
        nx, ny, nz = V[a, 0], V[a, 1], V[a, 2]
    # no remaining face around a or b may turn over
    n_old = np.empty(3)
    n_new = np.empty(3)
    for side in range(2):
        v = a if side == 0 else b
        nc, _ = vertex_ring(F, O, vcorner, v, corners)
        if nc < 0:
            return -1
        for t in range(nc):
            f = corners[t] // 3
            if f == f0 or f == f1:
                continue
            _face_normal(V, F, f, n_old)
            ox, oy, oz = V[v, 0], V[v, 1], V[v, 2]
            V[v, 0] = nx
            V[v, 1] = ny
            V[v, 2] = nz
            _face_normal(V, F, f, n_new)
            V[v, 0] = ox
            V[v, 1] = oy
            V[v, 2] = oz
            lo = np.sqrt(n_old[0] ** 2 + n_old[1] ** 2 + n_old[2] ** 2)
            ln = np.sqrt(n_new[0] ** 2 + n_new[1] ** 2 + n_new[2] ** 2)
            if ln < 1e-12 * (1.0 + lo):
                return -1
            dot = n_old[0] * n_new[0] + n_old[1] * n_new[1] + n_old[2] * n_new[2]
            if dot < min_normal_cos * lo * ln:
                return -1
    # ---- commit.  A corner of the survivor in a face that stays:
    sc = -1
    nc, _ = vertex_ring(F, O, vcorner, a, corners)
    for t in range(nc):
        if corners[t] // 3 != f0 and corners[t] // 3 != f1:
            sc = corners[t]
            break
    # b's corners, collected before anything changes
    nc, _ = vertex_ring(F, O, vcorner, b, corners)
    if sc < 0:
        for t in range(nc):
            if corners[t] // 3 != f0 and corners[t] // 3 != f1:
                sc = corners[t]
                break
    if sc < 0:
        return -1
    # glue the outer edges of the removed faces
    for side in range(2):
        f = f0 if side == 0 else f1
        if f < 0:
            continue
        kp = _pos(F, f, a)  # corner at a: opposite edge (b, opp)
        kq = _pos(F, f, b)  # corner at b: opposite edge (a, opp)
        x = O[3 * f + kp]
        y = O[3 * f + kq]
        _link(O, x, y)
        opp = F[f, 3 - kp - kq]
        # the opposite vertex keeps a corner in a surviving face
        if x >= 0:
            vcorner[opp] = 3 * (x // 3) + _pos(F, x // 3, opp)
        elif y >= 0:
            vcorner[opp] = 3 * (y // 3) + _pos(F, y // 3, opp)
        valence[opp] -= 1
        falive[f] = False
    for t in range(nc):
        f = corners[t] // 3
        if falive[f]:
            F[f, corners[t] % 3] = a
    vcorner[a] = sc
    valence[a] = na + nb - (4 if interior else 3)
    V[a, 0] = nx
    V[a, 1] = ny
    V[a, 2] = nz
    for j in range(attr.shape[1]):
        r = collapse_rules[j]
        x = attr[a, j]
        y = attr[b, j]
        if r == COLLAPSE_MEAN:
            attr[a, j] = 0.5 * (x + y)
        elif r == COLLAPSE_MAX:
            attr[a, j] = max(x, y)
        elif r == COLLAPSE_MIN:
            attr[a, j] = min(x, y)
        # COLLAPSE_KEEP: unchanged
    valive[b] = False
    return a


# ---------------------------------------------------------------------------- ears
@njit(cache=True)
def remove_ear(F, O, vcorner, valence, valive, falive, v):  # pragma: no cover - compiled
    """Delete boundary vertex ``v`` of valence 2 and its single face; returns True if done.

    Refused when the face's third edge is also on the boundary (that would delete a whole
    triangle component) or when ``v`` is not an ear.
    """
    if not valive[v] or valence[v] != 2:
        return False
    c = vcorner[v]
    f = c // 3
    k = c % 3
    if O[3 * f + (k + 1) % 3] >= 0 or O[3 * f + (k + 2) % 3] >= 0:
        return False  # not a single-face fan
    z = O[c]
    if z < 0:
        return False
    x = F[f, (k + 1) % 3]
    y = F[f, (k + 2) % 3]
    O[z] = -1
    zf = z // 3
    vcorner[x] = 3 * zf + _pos(F, zf, x)
    vcorner[y] = 3 * zf + _pos(F, zf, y)
    valence[x] -= 1
    valence[y] -= 1
    falive[f] = False
    valive[v] = False
    return True


# ---------------------------------------------------------------------------- passes
@njit(cache=True)
def _edge_length(V, a, b):  # pragma: no cover - compiled
    dx = V[a, 0] - V[b, 0]
    dy = V[a, 1] - V[b, 1]
    dz = V[a, 2] - V[b, 2]
    return np.sqrt(dx * dx + dy * dy + dz * dz)


@njit(cache=True, inline="always")
def _split_threshold(attr, g_col, a, b, k_split, L0):  # pragma: no cover - compiled
    g = 0.0
    if g_col >= 0:
        g = 0.5 * (attr[a, g_col] + attr[b, g_col])
    return k_split * L0 / (1.0 + g)


@njit(cache=True, parallel=True)
def split_candidates(V, F, O, falive, attr, g_col, k_split, L0, nf, flag, n_edges):
    """Flag the faces with an edge the split criterion accepts; a parallel prefilter.

    ``flag[f]`` (bool, (nf,)) is set when an edge of alive face ``f`` is longer than its split
    threshold and ``n_edges[f]`` (int64, (nf,)) counts those edges that ``f`` owns (each edge is
    owned by one face), so ``n_edges.sum()`` is the number of edges the pass may split.
    """  # pragma: no cover - compiled
    for f in prange(nf):
        hit = False
        own = 0
        if falive[f]:
            for k in range(3):
                a = F[f, (k + 1) % 3]
                b = F[f, (k + 2) % 3]
                if _edge_length(V, a, b) > _split_threshold(attr, g_col, a, b, k_split, L0):
                    hit = True
                    c = 3 * f + k
                    if O[c] < 0 or c < O[c]:
                        own += 1
        flag[f] = hit
        n_edges[f] = own


@njit(cache=True)
def split_pass(
    V, F, O, vcorner, valence, valive, falive, vid, attr, split_rules, counts, g_col, k_split,
    L0, max_splits, flag, parents,
):  # pragma: no cover - compiled
    """One pass of growth-driven splits (SPEC stage 3); returns the number of splits.

    Edges are visited in storage order; an edge is split when its length exceeds
    ``k_split * L0 / (1 + (g(v1) + g(v2)) / 2)`` with ``g = attr[:, g_col]`` (``g_col < 0``:
    g = 0).  Edges with an endpoint created in this pass are not split again.

    ``flag`` (bool, one per face at the start of the pass) skips the faces that
    ``split_candidates`` found without a candidate edge; all True visits every face (the
    reference).  Both give the same result: a split only moves original edges into the new
    faces it appends (which are always visited) and never moves an original vertex, so the
    criterion of an original edge does not change during the pass.

    ``parents`` ((>= max_splits, 2) int64, or (0, 2) for none) receives the endpoints of the
    edge each new vertex split, in the order the vertices were created.
    """
    nv0 = counts[NV]
    nf0 = counts[NF]
    done = 0
    f = 0
    while f < counts[NF]:
        if falive[f] and (f >= nf0 or flag[f]):
            for k in range(3):
                if done >= max_splits:
                    return done
                a = F[f, (k + 1) % 3]
                b = F[f, (k + 2) % 3]
                if a >= nv0 or b >= nv0:
                    continue
                if _edge_length(V, a, b) > _split_threshold(attr, g_col, a, b, k_split, L0):
                    m = split_edge(
                        V, F, O, vcorner, valence, valive, falive, vid, attr, split_rules,
                        counts, 3 * f + k,
                    )
                    if m < 0:
                        return done
                    if done < parents.shape[0]:
                        parents[done, 0] = a
                        parents[done, 1] = b
                    done += 1
        f += 1
    return done




@njit(cache=True, inline="always")
def _sine_and_cosine_norm(V, p, a, b):  # pragma: no cover - compiled
    # (|u x w|, u . w) for u = a - p, w = b - p: |u||w| (sin, cos) of the angle at p
    ux = V[a, 0] - V[p, 0]
    uy = V[a, 1] - V[p, 1]
    uz = V[a, 2] - V[p, 2]
    wx = V[b, 0] - V[p, 0]
    wy = V[b, 1] - V[p, 1]
    wz = V[b, 2] - V[p, 2]
    cx = uy * wz - uz * wy
    cy = uz * wx - ux * wz
    cz = ux * wy - uy * wx
    scale = math.sqrt((ux * ux + uy * uy + uz * uz) * (wx * wx + wy * wy + wz * wz))
    return math.sqrt(cx * cx + cy * cy + cz * cz), ux * wx + uy * wy + uz * wz, scale


@njit(cache=True)
def _angle_at(V, p, a, b):  # pragma: no cover - compiled
    # the angle at p of triangle (p, a, b)
    s, c, _ = _sine_and_cosine_norm(V, p, a, b)
    return np.arctan2(s, c)


@njit(cache=True)
def _fold_cos(V, p, a, b, q):  # pragma: no cover - compiled
    # cosine of the dihedral angle between (p, a, b) and (q, b, a), oriented across edge a-b
    ex = V[b, 0] - V[a, 0]
    ey = V[b, 1] - V[a, 1]
    ez = V[b, 2] - V[a, 2]
    ux = V[p, 0] - V[a, 0]
    uy = V[p, 1] - V[a, 1]
    uz = V[p, 2] - V[a, 2]
    wx = V[q, 0] - V[a, 0]
    wy = V[q, 1] - V[a, 1]
    wz = V[q, 2] - V[a, 2]
    # n1 = e x u, n2 = w x e  (consistent orientation across the edge)
    n1x = ey * uz - ez * uy
    n1y = ez * ux - ex * uz
    n1z = ex * uy - ey * ux
    n2x = wy * ez - wz * ey
    n2y = wz * ex - wx * ez
    n2z = wx * ey - wy * ex
    l1 = np.sqrt(n1x * n1x + n1y * n1y + n1z * n1z)
    l2 = np.sqrt(n2x * n2x + n2y * n2y + n2z * n2z)
    if l1 < 1e-300 or l2 < 1e-300:
        return -1.0
    return (n1x * n2x + n1y * n2y + n1z * n2z) / (l1 * l2)


@njit(cache=True, inline="always")
def _owned_quad(F, O, f, k):  # pragma: no cover - compiled
    # (p, a, b, q) of the interior edge (a, b) owned by corner 3 f + k, with p opposite it in
    # face f and q in the face across; p = -1 when f does not own an interior edge there.
    c = 3 * f + k
    o = O[c]
    if o < 0 or o < c:
        return -1, -1, -1, -1
    return F[f, k], F[f, (k + 1) % 3], F[f, (k + 2) % 3], F[o // 3, o % 3]


@njit(cache=True, inline="always")
def _wants_flip(V, F, O, f, k, min_fold_cos):  # pragma: no cover - compiled
    # The geometric flip test of the edge owned by corner 3 f + k (False if f does not own it).
    p, a, b, q = _owned_quad(F, O, f, k)
    if p < 0:
        return False
    if _angle_at(V, p, a, b) + _angle_at(V, q, a, b) <= np.pi + 1e-9:
        return False
    # the new faces (p, a, q) and (q, b, p) across the new edge p-q
    return _fold_cos(V, a, p, q, b) >= min_fold_cos


@njit(cache=True, parallel=True)
def flip_candidates(V, F, O, falive, nf, flag):  # pragma: no cover - compiled
    """``flag[f]``: alive face ``f`` owns an interior edge whose opposite angles may sum to
    more than pi; a parallel, conservative prefilter for ``flip_pass``.

    With both angles in [0, pi], ``alpha + beta > pi`` implies ``sin(alpha + beta) < 0``, which
    needs no arctangent: ``sin a cos b + cos a sin b < 0``.  A margin of 1e-6 keeps every edge
    the exact test (``_wants_flip``) accepts, whatever the rounding; degenerate triangles (a
    zero-length side) and NaN are flagged and left to the exact test.  Returns the number
    flagged.
    """
    for f in prange(nf):
        hit = False
        if falive[f]:
            for k in range(3):
                p, a, b, q = _owned_quad(F, O, f, k)
                if p < 0:
                    continue
                s1, c1, n1 = _sine_and_cosine_norm(V, p, a, b)
                s2, c2, n2 = _sine_and_cosine_norm(V, q, a, b)
                # also flag what the exact test may accept without a usable angle: a zero
                # scale (coincident points give atan2(0, -0.0) = pi) or NaN
                scale = n1 * n2
                if not s1 * c2 + c1 * s2 >= 1e-6 * scale or scale == 0.0:
                    hit = True
                    break
        flag[f] = hit
    return np.count_nonzero(flag)


@njit(cache=True)
def flip_pass(
    V, F, O, vcorner, valence, falive, nf, min_fold_cos, corners, flag, locked, touched
):  # pragma: no cover - compiled
    """Delaunay flips, each edge considered once per pass (SPEC stage 8).

    An interior edge flips when its two opposite angles sum to more than pi, provided the two
    new faces do not fold against each other sharply (cosine of their dihedral angle at least
    ``min_fold_cos``) -- flipping across a crease would fold the surface.  Returns the count.

    Only faces with ``flag[f]`` set are visited (all True: every face, the reference); a flip
    sets the flag of its two faces and of every face across their edges, the only edges whose
    test it changes, so the conservative ``flip_candidates`` flags give the reference's result.

    A flip that would change a face with a ``locked`` vertex is not done (``locked`` has one
    entry per vertex, or none: nothing locked); the four vertices of every flip are marked in
    ``touched`` (one entry per vertex, or none).
    """
    done = 0
    for f in range(nf):
        if not falive[f] or not flag[f]:
            continue
        for k in range(3):
            c = 3 * f + k
            if not _wants_flip(V, F, O, f, k, min_fold_cos):
                continue
            o = O[c]
            g = o // 3
            if locked.shape[0] and (locked[F[f, 0]] or locked[F[f, 1]] or locked[F[f, 2]]
                                    or locked[F[g, o % 3]]):
                continue
            q = F[g, o % 3]
            if flip_edge(F, O, vcorner, valence, falive, c, corners):
                if touched.shape[0]:
                    for j in range(3):
                        touched[F[f, j]] = True
                    touched[q] = True
                done += 1
                for h in (f, g):
                    flag[h] = True
                    for j in range(3):
                        x = O[3 * h + j]
                        if x >= 0:
                            flag[x // 3] = True
                break  # face f changed; move on
    return done


@njit(cache=True)
def collapse_pass(
    V, F, O, vcorner, valence, valive, falive, attr, collapse_rules, nf, min_length, keep_col,
    min_normal_cos, corners, ring_a, ring_b, locked, touched,
):  # pragma: no cover - compiled
    """Collapse edges shorter than ``min_length`` where allowed; returns the count.

    An edge with a ``locked`` endpoint is not collapsed (``locked``: one entry per vertex, or
    none); the survivor and its new ring are marked in ``touched`` (or none).
    """
    done = 0
    for f in range(nf):
        if not falive[f]:
            continue
        for k in range(3):
            a = F[f, (k + 1) % 3]
            b = F[f, (k + 2) % 3]
            if _edge_length(V, a, b) < min_length:
                if locked.shape[0] and (locked[a] or locked[b]):
                    continue
                s = collapse_edge(
                    V, F, O, vcorner, valence, valive, falive, attr, collapse_rules,
                    3 * f + k, keep_col, min_normal_cos, corners, ring_a, ring_b,
                )
                if s >= 0:
                    done += 1
                    if touched.shape[0]:
                        touched[s] = True
                        nn, _ = vertex_neighbours(F, O, vcorner, s, corners, ring_a)
                        for j in range(max(nn, 0)):
                            touched[ring_a[j]] = True
                    break
    return done


@njit(cache=True)
def ear_pass(F, O, vcorner, valence, valive, falive, nv, touched):  # pragma: no cover - compiled
    """Remove every ear (boundary vertex with two neighbours); returns the count.

    The two neighbours of each removed ear are marked in ``touched`` (one entry per vertex, or
    none).  Removing a face never makes two faces cross, so no vertex is ever locked here.
    """
    done = 0
    for v in range(nv):
        if valive[v] and valence[v] == 2:
            c = vcorner[v]
            x = F[c // 3, (c % 3 + 1) % 3]
            y = F[c // 3, (c % 3 + 2) % 3]
            if remove_ear(F, O, vcorner, valence, valive, falive, v):
                done += 1
                if touched.shape[0]:
                    touched[x] = True
                    touched[y] = True
    return done


# ---------------------------------------------------------------------------- wrappers
def _scratch() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return (
        np.empty(RING_MAX, dtype=np.int64),
        np.empty(RING_MAX, dtype=np.int64),
        np.empty(RING_MAX, dtype=np.int64),
    )


def _counts(mesh: SurfaceMesh) -> np.ndarray:
    return np.array([mesh.nv, mesh.nf, mesh.next_id], dtype=np.int64)


def _store(mesh: SurfaceMesh, counts: np.ndarray) -> None:
    mesh.nv, mesh.nf, mesh.next_id = int(counts[NV]), int(counts[NF]), int(counts[NEXT_ID])


def mesh_split_edge(mesh: SurfaceMesh, corner: int) -> int:
    """Split the edge opposite ``corner``; returns the new vertex slot or -1 if refused."""
    mesh.reserve(1, 2)
    counts = _counts(mesh)
    m = split_edge(
        mesh.V, mesh.F, mesh.O, mesh.vcorner, mesh.valence, mesh.valive, mesh.falive, mesh.vid,
        mesh.attr, mesh.split_rules, counts, np.int64(corner),
    )
    _store(mesh, counts)
    return int(m)


def mesh_flip_edge(mesh: SurfaceMesh, corner: int) -> bool:
    """Flip the edge opposite ``corner``; returns whether it flipped."""
    corners, _, _ = _scratch()
    return bool(
        flip_edge(
            mesh.F, mesh.O, mesh.vcorner, mesh.valence, mesh.falive, np.int64(corner), corners
        )
    )


def mesh_collapse_edge(
    mesh: SurfaceMesh, corner: int, keep: str | None = None, min_normal_cos: float = 0.0
) -> int:
    """Collapse the edge opposite ``corner``; returns the survivor slot or -1 if refused.

    ``keep`` names an attribute: the endpoint with the larger value survives.
    """
    corners, ra, rb = _scratch()
    keep_col = mesh.attribute_index(keep) if keep else -1
    return int(
        collapse_edge(
            mesh.V, mesh.F, mesh.O, mesh.vcorner, mesh.valence, mesh.valive, mesh.falive,
            mesh.attr, mesh.collapse_rules, np.int64(corner), np.int64(keep_col),
            float(min_normal_cos), corners, ra, rb,
        )
    )


def mesh_remove_ear(mesh: SurfaceMesh, vertex: int) -> bool:
    """Remove the ear at ``vertex``; returns whether it was removed."""
    return bool(
        remove_ear(
            mesh.F, mesh.O, mesh.vcorner, mesh.valence, mesh.valive, mesh.falive,
            np.int64(vertex),
        )
    )


_NONE_BOOL = np.zeros(0, dtype=np.bool_)


def _mask(a: np.ndarray | None) -> np.ndarray:
    return _NONE_BOOL if a is None else a


def mesh_split_pass(
    mesh: SurfaceMesh, k_split: float, L0: float, growth: str | None = None,
    max_splits: int | None = None, parents: list[np.ndarray] | None = None,
) -> int:
    """Run one split pass (see :func:`split_pass`); returns the number of splits.

    With ``parents`` (a list), the ``(splits, 2)`` endpoints of the edge each new vertex split
    are appended to it (new vertex ``nv_before + i`` split ``parents[-1][i]``).
    """
    g_col = mesh.attribute_index(growth) if growth else -1
    nf = mesh.nf
    flag = np.empty(nf, dtype=np.bool_)
    owned = np.empty(nf, dtype=np.int64)
    split_candidates(
        mesh.V, mesh.F, mesh.O, mesh.falive, mesh.attr, np.int64(g_col), float(k_split),
        float(L0), np.int64(nf), flag, owned,
    )
    n_edges = int(owned.sum())  # each candidate edge splits at most once per pass
    if n_edges == 0:
        if parents is not None:
            parents.append(np.zeros((0, 2), dtype=np.int64))
        return 0
    budget = n_edges if max_splits is None else min(max_splits, n_edges)
    mesh.reserve(budget, 2 * budget)
    counts = _counts(mesh)
    out = np.empty((budget if parents is not None else 0, 2), dtype=np.int64)
    n = split_pass(
        mesh.V, mesh.F, mesh.O, mesh.vcorner, mesh.valence, mesh.valive, mesh.falive, mesh.vid,
        mesh.attr, mesh.split_rules, counts, np.int64(g_col), float(k_split), float(L0),
        np.int64(budget), flag, out,
    )
    _store(mesh, counts)
    if parents is not None:
        parents.append(out[:n].copy())
    return int(n)


def mesh_flip_pass(
    mesh: SurfaceMesh, min_fold_cos: float = -1.0, *, locked: np.ndarray | None = None,
    touched: np.ndarray | None = None,
) -> int:
    """Run one Delaunay flip pass; returns the number of flips.

    ``locked`` (bool, one per vertex slot): no flip changes a face with a locked vertex.
    ``touched`` (bool, one per vertex slot): marks the vertices of every flip.
    """
    corners, _, _ = _scratch()
    nf = np.int64(mesh.nf)
    flag = np.empty(mesh.nf, dtype=np.bool_)
    if flip_candidates(mesh.V, mesh.F, mesh.O, mesh.falive, nf, flag) == 0:
        return 0
    return int(
        flip_pass(
            mesh.V, mesh.F, mesh.O, mesh.vcorner, mesh.valence, mesh.falive, nf,
            float(min_fold_cos), corners, flag, _mask(locked), _mask(touched),
        )
    )


def mesh_collapse_pass(
    mesh: SurfaceMesh, min_length: float, keep: str | None = None, min_normal_cos: float = 0.0,
    *, locked: np.ndarray | None = None, touched: np.ndarray | None = None,
) -> int:
    """Collapse edges shorter than ``min_length``; returns the number of collapses.

    ``locked``: no edge with a locked endpoint collapses; ``touched``: marks each survivor and
    its new ring (both bool, one per vertex slot).
    """
    corners, ra, rb = _scratch()
    keep_col = mesh.attribute_index(keep) if keep else -1
    return int(
        collapse_pass(
            mesh.V, mesh.F, mesh.O, mesh.vcorner, mesh.valence, mesh.valive, mesh.falive,
            mesh.attr, mesh.collapse_rules, np.int64(mesh.nf), float(min_length),
            np.int64(keep_col), float(min_normal_cos), corners, ra, rb, _mask(locked),
            _mask(touched),
        )
    )


def mesh_ear_pass(mesh: SurfaceMesh, *, touched: np.ndarray | None = None) -> int:
    """Remove every ear; returns the number removed (``touched`` marks their neighbours)."""
    return int(
        ear_pass(
            mesh.F, mesh.O, mesh.vcorner, mesh.valence, mesh.valive, mesh.falive,
            np.int64(mesh.nv), _mask(touched),
        )
    )


__all__ = [
    "COLLAPSE_KEEP",
    "COLLAPSE_MAX",
    "COLLAPSE_MEAN",
    "COLLAPSE_MIN",
    "SPLIT_MAX",
    "SPLIT_MEAN",
    "SPLIT_MIN",
    "SPLIT_ZERO",
    "collapse_edge",
    "flip_edge",
    "mesh_collapse_edge",
    "mesh_collapse_pass",
    "mesh_ear_pass",
    "mesh_flip_edge",
    "mesh_flip_pass",
    "mesh_remove_ear",
    "mesh_split_edge",
    "mesh_split_pass",
    "remove_ear",
    "split_edge",
    "vertex_ring",
]
