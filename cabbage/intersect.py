"""Exact self-intersection detection for triangle meshes.

Two faces of a mesh *intersect* (cross) when their relative interiors share a point:

* two faces in different planes cross when each has vertices strictly on both sides of the
  other's plane and the two open chords that the planes cut from them overlap along the
  planes' common line;
* two coplanar faces cross when they overlap with positive area.

Touching is not crossing.  Faces that share an edge and are folded at any angle, faces that
share only a vertex and meet nowhere else, a vertex resting on another face, an edge lying on
another face: none of these count, because the contact lies on the boundary of at least one of
the two faces.  The same rule covers adjacent faces without special cases: two faces sharing
a vertex cross exactly when the rest of them cross (the shared vertex is on both boundaries),
and two faces sharing an edge cross exactly when they are coplanar and folded onto each other.
Faces with zero area (three collinear vertices, in exact arithmetic) are never marked and never
tested; :func:`degenerate_faces` lists them.

Every decision is a sign of an orientation determinant (``orient3d``, ``orient2d``) of input
coordinates, evaluated exactly: a floating-point evaluation with a static error bound
(Shewchuk, "Adaptive precision floating-point arithmetic and fast robust geometric
predicates", 1997) and, when the bound cannot certify the sign, an exact evaluation with
floating-point expansions (Two-Sum, Two-Product).  The non-coplanar test follows the predicate
structure of Guigue & Devillers, "Fast and robust triangle-triangle overlap test using
orientation predicates" (2003), made strict (open chords) so that touching is excluded.
Exactness assumes no overflow or underflow in products of three coordinate differences
(coordinates and their nonzero differences between about 1e-90 and 1e90 in magnitude).

The broad phase is a uniform grid of face bounding boxes, hashed, with each candidate pair
tested once (in the cell that holds the low corner of the two boxes' overlap).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from cabbage.errors import MeshError

# Static error-bound coefficients, slightly above Shewchuk's (7 + 56 eps) eps for orient3d and
# (3 + 16 eps) eps for orient2d with eps = 2**-53, so that a float sign beyond
# coefficient * permanent is certainly the exact sign.
_O3D_BOUND = 1.0e-15
_O2D_BOUND = 4.0e-16
_SPLITTER = 134217729.0  # 2**27 + 1, Dekker's split of a double into two 26-bit halves
_EXP_CAP = 256  # expansion buffer: orient3d needs at most 192 terms


# --------------------------------------------------------------------------------------------
# Error-free transformations and expansion sums
# --------------------------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _two_sum(a, b):  # pragma: no cover - compiled
    # a + b == x + y exactly (Knuth's branch-free Two-Sum).
    x = a + b
    bv = x - a
    av = x - bv
    return x, (a - av) + (b - bv)


@njit(cache=True, inline="always")
def _two_diff(a, b):  # pragma: no cover - compiled
    # a - b == x + y exactly.
    x = a - b
    bv = a - x
    av = x + bv
    return x, (a - av) + (bv - b)


@njit(cache=True, inline="always")
def _split(a):  # pragma: no cover - compiled
    c = _SPLITTER * a
    big = c - a
    hi = c - big
    return hi, a - hi


@njit(cache=True, inline="always")
def _two_product(a, b):  # pragma: no cover - compiled
    # a * b == x + y exactly (Dekker's Two-Product).
    x = a * b
    ahi, alo = _split(a)
    bhi, blo = _split(b)
    err = ((x - ahi * bhi) - alo * bhi) - ahi * blo
    return x, alo * blo - err


@njit(cache=True)
def _grow(e, n, b):  # pragma: no cover - compiled
    # e: (cap,) float64 nonoverlapping expansion of length n in increasing magnitude; adds b
    # in place (Shewchuk's Grow-Expansion with zero elimination) and returns the new length.
    q = b
    k = 0
    for i in range(n):
        q, h = _two_sum(q, e[i])
        if h != 0.0:
            e[k] = h
            k += 1
    if q != 0.0:
        e[k] = q
        k += 1
    return k


@njit(cache=True)
def _add_triple(e, n, x, y, z, sign):  # pragma: no cover - compiled
    # Adds sign * x * y * z (four exact doubles) to the expansion e of length n.
    if x == 0.0 or y == 0.0 or z == 0.0:
        return n
    p, pe = _two_product(x, y)
    p1, e1 = _two_product(p, z)
    p2, e2 = _two_product(pe, z)
    n = _grow(e, n, sign * e2)
    n = _grow(e, n, sign * p2)
    n = _grow(e, n, sign * e1)
    n = _grow(e, n, sign * p1)
    return n


@njit(cache=True)
def _expansion_sign(e, n):  # pragma: no cover - compiled
    # The largest component of a nonoverlapping expansion carries the sign of its sum.
    if n == 0:
        return 0
    return 1 if e[n - 1] > 0.0 else -1


# --------------------------------------------------------------------------------------------
# Orientation predicates
# --------------------------------------------------------------------------------------------


@njit(cache=True)
def _orient3d_exact(ax, ay, az, bx, by, bz, cx, cy, cz, dx, dy, dz, e):  # pragma: no cover
    # Exact sign of det[b - a, c - a, d - a]; e: (>= 192,) float64 scratch.  Each difference
    # is split exactly into (hi, lo) and det = sum over permutations (i, j, k) of
    # sgn * u_i v_j w_k is expanded into exact triple products.
    u = (_two_diff(bx, ax), _two_diff(by, ay), _two_diff(bz, az))
    v = (_two_diff(cx, ax), _two_diff(cy, ay), _two_diff(cz, az))
    w = (_two_diff(dx, ax), _two_diff(dy, ay), _two_diff(dz, az))
    n = 0
    for t in range(6):
        if t == 0:
            i, j, k, s = 0, 1, 2, 1.0
        elif t == 1:
            i, j, k, s = 1, 2, 0, 1.0
        elif t == 2:
            i, j, k, s = 2, 0, 1, 1.0
        elif t == 3:
            i, j, k, s = 0, 2, 1, -1.0
        elif t == 4:
            i, j, k, s = 2, 1, 0, -1.0
        else:
            i, j, k, s = 1, 0, 2, -1.0
        ui = u[i]
        vj = v[j]
        wk = w[k]
        for hu in range(2):
            x = ui[hu]
            if x == 0.0:
                continue
            for hv in range(2):
                y = vj[hv]
                if y == 0.0:
                    continue
                for hw in range(2):
                    n = _add_triple(e, n, x, y, wk[hw], s)
    return _expansion_sign(e, n)


@njit(cache=True, inline="always")
def _o3d_filter(ux, uy, uz, vx, vy, vz, wx, wy, wz):  # pragma: no cover - compiled
    # Float det[u, v, w] and its permanent, in the evaluation order the bound assumes.
    uyvz = uy * vz
    uzvy = uz * vy
    uzvx = uz * vx
    uxvz = ux * vz
    uxvy = ux * vy
    uyvx = uy * vx
    det = wx * (uyvz - uzvy) + wy * (uzvx - uxvz) + wz * (uxvy - uyvx)
    perm = (
        abs(wx) * (abs(uyvz) + abs(uzvy))
        + abs(wy) * (abs(uzvx) + abs(uxvz))
        + abs(wz) * (abs(uxvy) + abs(uyvx))
    )
    return det, perm


@njit(cache=True)
def _orient3d(ax, ay, az, bx, by, bz, cx, cy, cz, dx, dy, dz, e):  # pragma: no cover
    # Filtered exact orient3d; e: scratch for the exact stage.
    det, perm = _o3d_filter(bx - ax, by - ay, bz - az, cx - ax, cy - ay, cz - az,
                            dx - ax, dy - ay, dz - az)  # fmt: skip
    bound = _O3D_BOUND * perm
    if det > bound:
        return 1
    if -det > bound:
        return -1
    if perm == 0.0:
        return 0
    return _orient3d_exact(ax, ay, az, bx, by, bz, cx, cy, cz, dx, dy, dz, e)


@njit(cache=True)
def orient3d_sign(ax, ay, az, bx, by, bz, cx, cy, cz, dx, dy, dz):  # pragma: no cover
    """Exact sign (-1, 0, 1) of ``det[b - a, c - a, d - a]``: the side of the plane through
    ``a, b, c`` (oriented by ``(b - a) x (c - a)``) on which ``d`` lies."""
    return _orient3d(ax, ay, az, bx, by, bz, cx, cy, cz, dx, dy, dz, np.empty(_EXP_CAP))


@njit(cache=True)
def _orient2d_exact(ax, ay, bx, by, cx, cy, e):  # pragma: no cover - compiled
    # Exact sign of det[b - a, c - a]; e: (>= 16,) float64 scratch.
    ux = _two_diff(bx, ax)
    uy = _two_diff(by, ay)
    vx = _two_diff(cx, ax)
    vy = _two_diff(cy, ay)
    n = 0
    for p in range(2):
        for q in range(2):
            x, y = _two_product(ux[p], vy[q])
            n = _grow(e, n, y)
            n = _grow(e, n, x)
            x, y = _two_product(uy[p], vx[q])
            n = _grow(e, n, -y)
            n = _grow(e, n, -x)
    return _expansion_sign(e, n)


@njit(cache=True)
def _orient2d(ax, ay, bx, by, cx, cy, e):  # pragma: no cover - compiled
    l = (bx - ax) * (cy - ay)
    r = (by - ay) * (cx - ax)
    det = l - r
    bound = _O2D_BOUND * (abs(l) + abs(r))
    if det > bound:
        return 1
    if -det > bound:
        return -1
    if l == 0.0 and r == 0.0:
        return 0
    return _orient2d_exact(ax, ay, bx, by, cx, cy, e)


@njit(cache=True)
def orient2d_sign(ax, ay, bx, by, cx, cy):  # pragma: no cover - compiled
    """Exact sign (-1, 0, 1) of ``det[b - a, c - a]`` (1: ``a, b, c`` counter-clockwise)."""
    return _orient2d(ax, ay, bx, by, cx, cy, np.empty(32))


@njit(cache=True)
def _o3d(V, a, b, c, d, e):  # pragma: no cover - compiled
    # Orientation of vertex d against the plane of vertices (a, b, c), by index.
    if (d == a) | (d == b) | (d == c):
        return 0
    return _orient3d(
        V[a, 0], V[a, 1], V[a, 2], V[b, 0], V[b, 1], V[b, 2],
        V[c, 0], V[c, 1], V[c, 2], V[d, 0], V[d, 1], V[d, 2], e,
    )  # fmt: skip


@njit(cache=True)
def _o2d(V, i, j, a, b, c, e):  # pragma: no cover - compiled
    # Orientation of vertices (a, b, c) projected on coordinate axes (i, j), by index.
    if (a == b) | (b == c) | (a == c):
        return 0
    return _orient2d(V[a, i], V[a, j], V[b, i], V[b, j], V[c, i], V[c, j], e)


@njit(cache=True)
def _plane_of(V, F, f, N, P, axis, e):  # pragma: no cover - compiled
    # Fills row f of N, P, axis (see _face_planes) for face f; e: expansion scratch.
    a = F[f, 0]
    b = F[f, 1]
    c = F[f, 2]
    ux = V[b, 0] - V[a, 0]
    uy = V[b, 1] - V[a, 1]
    uz = V[b, 2] - V[a, 2]
    vx = V[c, 0] - V[a, 0]
    vy = V[c, 1] - V[a, 1]
    vz = V[c, 2] - V[a, 2]
    uyvz = uy * vz
    uzvy = uz * vy
    uzvx = uz * vx
    uxvz = ux * vz
    uxvy = ux * vy
    uyvx = uy * vx
    N[f, 0] = uyvz - uzvy
    N[f, 1] = uzvx - uxvz
    N[f, 2] = uxvy - uyvx
    P[f, 0] = abs(uyvz) + abs(uzvy)
    P[f, 1] = abs(uzvx) + abs(uxvz)
    P[f, 2] = abs(uxvy) + abs(uyvx)
    axis[f] = -1
    if a == b or b == c or a == c:
        return
    mx = abs(N[f, 0])
    my = abs(N[f, 1])
    mz = abs(N[f, 2])
    first = 0 if (mx >= my and mx >= mz) else (1 if my >= mz else 2)
    for t in range(3):
        k = (first + t) % 3
        if _o2d(V, (k + 1) % 3, (k + 2) % 3, a, b, c, e) != 0:
            axis[f] = k
            break


@njit(cache=True)
def _face_planes(V, F):  # pragma: no cover - compiled
    # Per face f with a = F[f, 0], u = V[F[f, 1]] - a, v = V[F[f, 2]] - a:
    #   N (m, 3) float normal u x v, P (m, 3) its permanent terms (|uy vz| + |uz vy|, ...),
    #   axis (m,) int64 the coordinate axis to drop so that the projection keeps nonzero exact
    #   area (tried from the normal's largest component down), -1 for a degenerate face.
    m = F.shape[0]
    N = np.zeros((m, 3))
    P = np.zeros((m, 3))
    axis = np.full(m, -1, dtype=np.int64)
    e = np.empty(_EXP_CAP)
    for f in range(m):
        _plane_of(V, F, f, N, P, axis, e)
    return N, P, axis


_UNSURE = 2  # a float orientation the error bound cannot certify


@njit(cache=True)
def _side_float(V, F, N, P, g, d):  # pragma: no cover - compiled
    # Orientation of vertex d against the plane of face g from g's float normal N[g] and its
    # permanent terms P[g] (the same arithmetic, hence the same error bound, as _orient3d with
    # a = F[g, 0]); _UNSURE when the bound cannot certify the sign.
    # (Branch-light on purpose: short-circuit tests before the arithmetic cost 10x here.)
    a = F[g, 0]
    same = (d == a) | (d == F[g, 1]) | (d == F[g, 2])
    wx = V[d, 0] - V[a, 0]
    wy = V[d, 1] - V[a, 1]
    wz = V[d, 2] - V[a, 2]
    det = wx * N[g, 0] + wy * N[g, 1] + wz * N[g, 2]
    perm = abs(wx) * P[g, 0] + abs(wy) * P[g, 1] + abs(wz) * P[g, 2]
    bound = _O3D_BOUND * perm
    det = 0.0 if same else det
    zero = same | (perm == 0.0)
    return 1 if det > bound else (-1 if -det > bound else (0 if zero else _UNSURE))


@njit(cache=True)
def _side_exact(V, F, g, d, e):  # pragma: no cover - compiled
    a = F[g, 0]
    b = F[g, 1]
    c = F[g, 2]
    return _orient3d_exact(
        V[a, 0], V[a, 1], V[a, 2], V[b, 0], V[b, 1], V[b, 2],
        V[c, 0], V[c, 1], V[c, 2], V[d, 0], V[d, 1], V[d, 2], e,
    )  # fmt: skip


# --------------------------------------------------------------------------------------------
# Triangle-triangle crossing
# --------------------------------------------------------------------------------------------


@njit(cache=True)
def _projections_overlap(V, F, f, g, k, e):  # pragma: no cover - compiled
    # Faces f, g projected by dropping axis k, f's projection nondegenerate.  Returns 1 when
    # the projected interiors overlap, 0 when they are disjoint, -1 when g's projection is
    # degenerate (no answer).  Two convex polygons have disjoint interiors exactly when the
    # line of an edge of one of them weakly separates them (separating-axis argument on the
    # Minkowski difference), so the six edge lines are tried.
    i = (k + 1) % 3
    j = (k + 2) % 3
    for side in range(2):
        p = f if side == 0 else g
        q = g if side == 0 else f
        for t in range(3):
            a = F[p, t]
            b = F[p, (t + 1) % 3]
            sigma = _o2d(V, i, j, a, b, F[p, (t + 2) % 3], e)
            if sigma == 0:
                return -1
            separated = True
            for r in range(3):
                if _o2d(V, i, j, a, b, F[q, r], e) * sigma > 0:
                    separated = False
                    break
            if separated:
                return 0
    return 1


@njit(cache=True)
def _lone(s0, s1, s2):  # pragma: no cover - compiled
    # Given signs with both +1 and -1 present, the index of the vertex alone strictly on its
    # side (the other two are on the opposite closed side).
    npos = (s0 > 0) + (s1 > 0) + (s2 > 0)
    want = 1 if npos == 1 else -1
    if s0 == want:
        return 0
    if s1 == want:
        return 1
    return 2


@njit(cache=True)
def _straddles(s0, s1, s2):  # pragma: no cover - compiled
    return ((s0 > 0) | (s1 > 0) | (s2 > 0)) & ((s0 < 0) | (s1 < 0) | (s2 < 0))


@njit(cache=True)
def _share_vertex(F, f, g):  # pragma: no cover - compiled
    for i in range(3):
        for j in range(3):
            if F[f, i] == F[g, j]:
                return True
    return False


@njit(cache=True)
def _sides(V, F, N, P, axis, f, g, e):  # pragma: no cover - compiled
    # Exact sides of f's three vertices w.r.t. the plane of g, or (-9, -9, -9) when f and g
    # share a vertex, a float sign is uncertain and their projections along axis[f] are
    # disjoint -- which already rules out a crossing, since a common interior point would
    # project to a common interior point.  This spares the exact stage on flat meshes.
    s0 = _side_float(V, F, N, P, g, F[f, 0])
    s1 = _side_float(V, F, N, P, g, F[f, 1])
    s2 = _side_float(V, F, N, P, g, F[f, 2])
    if (s0 == _UNSURE) | (s1 == _UNSURE) | (s2 == _UNSURE):
        if _share_vertex(F, f, g) and _projections_overlap(V, F, f, g, axis[f], e) == 0:
            return -9, -9, -9
        if s0 == _UNSURE:
            s0 = _side_exact(V, F, g, F[f, 0], e)
        if s1 == _UNSURE:
            s1 = _side_exact(V, F, g, F[f, 1], e)
        if s2 == _UNSURE:
            s2 = _side_exact(V, F, g, F[f, 2], e)
    return s0, s1, s2


@njit(cache=True)
def _faces_cross(V, F, N, P, axis, f, g, e):  # pragma: no cover - compiled
    # Do the relative interiors of nondegenerate faces f and g share a point?
    # N, P, axis from _face_planes; e: expansion scratch.
    # Sides of f's vertices w.r.t. the plane of g, then of g's w.r.t. the plane of f.
    s0, s1, s2 = _sides(V, F, N, P, axis, f, g, e)
    if s0 == -9:
        return False
    if (s0 == 0) & (s1 == 0) & (s2 == 0):  # coplanar
        return _projections_overlap(V, F, f, g, axis[f], e) == 1
    if not _straddles(s0, s1, s2):
        return False
    t0, t1, t2 = _sides(V, F, N, P, axis, g, f, e)
    if t0 == -9 or not _straddles(t0, t1, t2):
        return False
    # Rotate each face so that its first vertex is alone on its side of the other plane.
    k1 = _lone(s0, s1, s2)
    sg1 = s0 if k1 == 0 else (s1 if k1 == 1 else s2)
    p1 = F[f, k1]
    q1 = F[f, (k1 + 1) % 3]
    r1 = F[f, (k1 + 2) % 3]
    k2 = _lone(t0, t1, t2)
    sg2 = t0 if k2 == 0 else (t1 if k2 == 1 else t2)
    p2 = F[g, k2]
    q2 = F[g, (k2 + 1) % 3]
    r2 = F[g, (k2 + 2) % 3]
    # Orient the planes so that each lone vertex is on the positive side of the other plane.
    if sg1 < 0:
        q2, r2 = r2, q2
    if sg2 < 0:
        q1, r1 = r1, q1
    # Now the chord of f is [B, A] and the chord of g is [C, D] along n1 x n2, with A on
    # p1q1, B on p1r1, C on p2q2, D on p2r2; the open chords overlap iff C < A and B < D.
    if _o3d(V, p1, q1, p2, q2, e) >= 0:
        return False
    return _o3d(V, p1, r1, r2, p2, e) < 0


@njit(cache=True)
def _cross_pairs(V, F, Q):  # pragma: no cover - compiled
    # Q: (k, 2) int64 face pairs.  Returns (k,) bool.
    N, P, axis = _face_planes(V, F)
    e = np.empty(_EXP_CAP)
    out = np.zeros(Q.shape[0], dtype=np.bool_)
    for t in range(Q.shape[0]):
        f = Q[t, 0]
        g = Q[t, 1]
        if f != g and axis[f] >= 0 and axis[g] >= 0:
            out[t] = _faces_cross(V, F, N, P, axis, f, g, e)
    return out


_CHUNK = 4096  # candidate pairs gathered by the broad phase before the staged test


@njit(cache=True)
def _record(mark, pairs, npairs, f, g):  # pragma: no cover - compiled
    # Marks faces f, g and appends the pair; returns the (possibly grown) pair buffer.
    mark[f] = True
    mark[g] = True
    if npairs == pairs.shape[0]:
        grown = np.empty((2 * npairs, 2), dtype=np.int64)
        grown[:npairs] = pairs
        pairs = grown
    pairs[npairs, 0] = min(f, g)
    pairs[npairs, 1] = max(f, g)
    return pairs


@njit(cache=True)
def _test_chunk(V, F, N, P, axis, cf, cg, k, w1, w2, e, mark, pairs, npairs):  # pragma: no cover
    # Runs _faces_cross on the k candidate pairs (cf[i], cg[i]) in stages over the whole chunk
    # -- sides of f against g's plane for all pairs, then sides of g against f's plane for the
    # pairs that straddle, then the chord test for the few left -- so that the common early
    # exits are tight loops without unpredictable branches.  w1, w2: (>= k,) int64 work lists.
    # Returns (pairs, npairs).
    n1 = 0
    n2 = 0
    for i in range(k):
        f = cf[i]
        g = cg[i]
        s0 = _side_float(V, F, N, P, g, F[f, 0])
        s1 = _side_float(V, F, N, P, g, F[f, 1])
        s2 = _side_float(V, F, N, P, g, F[f, 2])
        if (s0 == _UNSURE) | (s1 == _UNSURE) | (s2 == _UNSURE):
            s0, s1, s2 = _sides(V, F, N, P, axis, f, g, e)
        w1[n1] = i
        n1 += _straddles(s0, s1, s2)
        w2[n2] = i
        n2 += (s0 == 0) & (s1 == 0) & (s2 == 0)
    n3 = 0
    for r in range(n1):
        i = w1[r]
        f = cf[i]
        g = cg[i]
        t0 = _side_float(V, F, N, P, f, F[g, 0])
        t1 = _side_float(V, F, N, P, f, F[g, 1])
        t2 = _side_float(V, F, N, P, f, F[g, 2])
        if (t0 == _UNSURE) | (t1 == _UNSURE) | (t2 == _UNSURE):
            t0, t1, t2 = _sides(V, F, N, P, axis, g, f, e)
        w1[n3] = i
        n3 += _straddles(t0, t1, t2)
    for r in range(n3):
        f = cf[w1[r]]
        g = cg[w1[r]]
        if _faces_cross(V, F, N, P, axis, f, g, e):
            pairs = _record(mark, pairs, npairs, f, g)
            npairs += 1
    for r in range(n2):
        f = cf[w2[r]]
        g = cg[w2[r]]
        if _projections_overlap(V, F, f, g, axis[f], e) == 1:
            pairs = _record(mark, pairs, npairs, f, g)
            npairs += 1
    return pairs, npairs


# --------------------------------------------------------------------------------------------
# Broad phase: hashed uniform grid of face boxes
# --------------------------------------------------------------------------------------------

_BITS = 21  # bits per axis in a packed cell key
_CELL_SCALE = 2.0  # cell size over the mean largest box extent of a face (2-3 cells per face)
_AXIS_CELLS = (1 << _BITS) - 2


@njit(cache=True)
def _grid_setup(V, F, axis, max_entries_per_face, scale):  # pragma: no cover - compiled
    # Face boxes lo/hi (m, 3), per-face cell ranges clo/chi (m, 3) and their total number of
    # (face, cell) entries.  The cell size is ``scale`` times the mean largest box extent of a
    # nondegenerate face, doubled until there are at most max_entries_per_face entries a face.
    m = F.shape[0]
    lo = np.empty((m, 3))
    hi = np.empty((m, 3))
    gmin = np.full(3, np.inf)
    gmax = np.full(3, -np.inf)
    ext_sum = 0.0
    nlive = 0
    for f in range(m):
        for d in range(3):
            x0 = V[F[f, 0], d]
            x1 = V[F[f, 1], d]
            x2 = V[F[f, 2], d]
            lo[f, d] = min(x0, min(x1, x2))
            hi[f, d] = max(x0, max(x1, x2))
        if axis[f] < 0:
            continue
        ext = 0.0
        for d in range(3):
            gmin[d] = min(gmin[d], lo[f, d])
            gmax[d] = max(gmax[d], hi[f, d])
            ext = max(ext, hi[f, d] - lo[f, d])
        ext_sum += ext
        nlive += 1
    h = scale * ext_sum / max(nlive, 1)
    span = 0.0
    for d in range(3):
        if nlive > 0:
            span = max(span, gmax[d] - gmin[d])
    if nlive == 0:
        gmin[:] = 0.0
    if not h > 0.0:
        h = max(span, 1.0)
    h = max(h, span / _AXIS_CELLS)
    clo = np.zeros((m, 3), dtype=np.int64)
    chi = np.zeros((m, 3), dtype=np.int64)
    while True:
        total = 0
        for f in range(m):
            if axis[f] < 0:
                continue
            cnt = 1
            for d in range(3):
                clo[f, d] = np.int64(np.floor((lo[f, d] - gmin[d]) / h))
                chi[f, d] = np.int64(np.floor((hi[f, d] - gmin[d]) / h))
                cnt *= chi[f, d] - clo[f, d] + 1
            total += cnt
        if total <= max_entries_per_face * max(nlive, 1):
            break
        h *= 2.0
    return lo, hi, clo, chi, total


@njit(cache=True)
def _cell_hash(ix, iy, iz, mask):  # pragma: no cover - compiled
    return ((ix * 73856093) ^ (iy * 19349663) ^ (iz * 83492791)) & mask


@njit(cache=True)
def _self_intersections(V, F, stop_early):  # pragma: no cover - compiled
    # Returns (mark (m,) bool, pairs (k, 2) int64, degenerate (m,) bool).  With stop_early,
    # returns after the first crossing pair.
    m = F.shape[0]
    N, P, axis = _face_planes(V, F)
    e = np.empty(_EXP_CAP)
    mark = np.zeros(m, dtype=np.bool_)
    pairs = np.empty((16, 2), dtype=np.int64)
    npairs = 0
    if m < 2:
        return mark, pairs[:0], axis < 0
    lo, hi, clo, chi, total = _grid_setup(V, F, axis, 64, _CELL_SCALE)
    cf = np.empty(_CHUNK, dtype=np.int64)
    cg = np.empty(_CHUNK, dtype=np.int64)
    w1 = np.empty(_CHUNK, dtype=np.int64)
    w2 = np.empty(_CHUNK, dtype=np.int64)
    k = 0
    nb = 1
    while nb < 2 * total:  # about half the buckets empty: few collisions to skip
        nb *= 2
    mask = nb - 1
    # counting sort of (face, cell) entries into hash buckets
    start = np.zeros(nb + 1, dtype=np.int64)
    for f in range(m):
        if axis[f] < 0:
            continue
        for ix in range(clo[f, 0], chi[f, 0] + 1):
            for iy in range(clo[f, 1], chi[f, 1] + 1):
                for iz in range(clo[f, 2], chi[f, 2] + 1):
                    start[_cell_hash(ix, iy, iz, mask) + 1] += 1
    for b in range(nb):
        start[b + 1] += start[b]
    fill = start[:-1].copy()
    ent_face = np.empty(total, dtype=np.int64)
    ent_key = np.empty(total, dtype=np.int64)
    for f in range(m):
        if axis[f] < 0:
            continue
        for ix in range(clo[f, 0], chi[f, 0] + 1):
            for iy in range(clo[f, 1], chi[f, 1] + 1):
                for iz in range(clo[f, 2], chi[f, 2] + 1):
                    b = _cell_hash(ix, iy, iz, mask)
                    ent_face[fill[b]] = f
                    ent_key[fill[b]] = ix | (iy << _BITS) | (iz << (2 * _BITS))
                    fill[b] += 1
    cmask = (1 << _BITS) - 1
    for b in range(nb):
        for s in range(start[b], start[b + 1]):
            f = ent_face[s]
            key = ent_key[s]
            ix = key & cmask
            iy = (key >> _BITS) & cmask
            iz = key >> (2 * _BITS)
            for t in range(s + 1, start[b + 1]):
                g = ent_face[t]
                # same cell (not a hash collision), boxes overlap (closed), and this is the
                # cell of the low corner of the boxes' overlap (so each pair is tested once);
                # one combined test, since every unpredictable branch costs here
                skip = (
                    (ent_key[t] != key)
                    | (lo[f, 0] > hi[g, 0]) | (lo[g, 0] > hi[f, 0])
                    | (lo[f, 1] > hi[g, 1]) | (lo[g, 1] > hi[f, 1])
                    | (lo[f, 2] > hi[g, 2]) | (lo[g, 2] > hi[f, 2])
                    | (max(clo[f, 0], clo[g, 0]) != ix)
                    | (max(clo[f, 1], clo[g, 1]) != iy)
                    | (max(clo[f, 2], clo[g, 2]) != iz)
                )  # fmt: skip
                cf[k] = f
                cg[k] = g
                k += not skip
                if k == _CHUNK:
                    pairs, npairs = _test_chunk(
                        V, F, N, P, axis, cf, cg, k, w1, w2, e, mark, pairs, npairs
                    )
                    k = 0
                    if stop_early and npairs > 0:
                        return mark, pairs[:npairs], axis < 0
    pairs, npairs = _test_chunk(V, F, N, P, axis, cf, cg, k, w1, w2, e, mark, pairs, npairs)
    return mark, pairs[:npairs], axis < 0


# --------------------------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------------------------


def _checked(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.asarray(F)
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshError(f"V must have shape (n, 3), got {V.shape}")
    if F.ndim != 2 or F.shape[1] != 3:
        raise MeshError(f"F must have shape (m, 3), got {F.shape}")
    if F.size and not np.issubdtype(F.dtype, np.integer):
        # whole-number floats (faces read with numpy's default dtype) are indices too, as
        # check_mesh and Simulation.from_arrays take them
        if not (np.issubdtype(F.dtype, np.floating) and np.isfinite(F).all()
                and (F == np.round(F)).all()):
            raise MeshError(f"F must hold integer vertex indices, got dtype {F.dtype}"
                            + (" with fractional or non-finite values"
                               if np.issubdtype(F.dtype, np.floating) else ""))
    F = np.ascontiguousarray(F, dtype=np.int64)
    if F.size and (F.min() < 0 or F.max() >= V.shape[0]):
        raise MeshError(
            f"F holds vertex indices outside [0, {V.shape[0] - 1}] (range {F.min()}..{F.max()})"
        )
    if not np.isfinite(V).all():
        raise MeshError("V holds non-finite coordinates (NaN or inf)")
    return V, F


def degenerate_faces(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Faces of zero area, decided exactly.

    Parameters
    ----------
    V : (n, 3) float64 array
        Vertex positions.
    F : (m, 3) int array
        Faces as vertex indices.

    Returns
    -------
    (m,) bool array
        True where the three vertices are collinear (or repeated).  Such faces are left out
        of the self-intersection test.
    """
    V, F = _checked(V, F)
    return _face_planes(V, F)[2] < 0


def faces_cross(V: np.ndarray, F: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """Whether each given pair of faces crosses (relative interiors share a point).

    Parameters
    ----------
    V : (n, 3) float64 array
        Vertex positions.
    F : (m, 3) int array
        Faces as vertex indices.
    pairs : (k, 2) int array
        Face index pairs.

    Returns
    -------
    (k,) bool array
        The exact answer for each pair; False for a pair of one face with itself or with a
        degenerate face.
    """
    V, F = _checked(V, F)
    P = np.ascontiguousarray(np.asarray(pairs, dtype=np.int64).reshape(-1, 2))
    if P.size and (P.min() < 0 or P.max() >= F.shape[0]):
        raise MeshError(f"pairs hold face indices outside [0, {F.shape[0] - 1}]")
    return _cross_pairs(V, F, P)


def self_intersecting_pairs(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Every pair of faces of the mesh that cross each other.

    Parameters
    ----------
    V : (n, 3) float64 array
        Vertex positions.
    F : (m, 3) int array
        Faces as vertex indices.

    Returns
    -------
    (k, 2) int64 array
        Pairs ``(f, g)`` with ``f < g``, each once, sorted lexicographically.
    """
    V, F = _checked(V, F)
    _, pairs, _ = _self_intersections(V, F, False)
    if pairs.shape[0] == 0:
        return pairs
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    return np.ascontiguousarray(pairs[order])


def self_intersecting_faces(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Mark every face that crosses another face of the same mesh.

    Parameters
    ----------
    V : (n, 3) float64 array
        Vertex positions.
    F : (m, 3) int array
        Faces as vertex indices.

    Returns
    -------
    (m,) bool array
        True for faces whose relative interior meets the relative interior of another face
        (see the module docstring: touching is not crossing; degenerate faces are never
        marked).
    """
    V, F = _checked(V, F)
    mark, _, _ = _self_intersections(V, F, False)
    return mark


def count_self_intersections(V: np.ndarray, F: np.ndarray) -> int:
    """Number of faces that cross another face (``self_intersecting_faces(V, F).sum()``)."""
    return int(self_intersecting_faces(V, F).sum())


def any_self_intersection(V: np.ndarray, F: np.ndarray) -> bool:
    """Whether any two faces of the mesh cross; stops at the first crossing found."""
    V, F = _checked(V, F)
    mark, _, _ = _self_intersections(V, F, True)
    return bool(mark.any())
