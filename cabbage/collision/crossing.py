"""Which faces of a triangle mesh cross each other: a fast exact check for the growth step.

:func:`crossing_faces` finds every pair of faces whose relative interiors share a point (the
definition of :mod:`cabbage.intersect`, which stays the independent judge in the tests) at a
fraction of the cost of a whole-mesh broad phase.  Most of the surface is certified
crossing-free by cheap local arguments; only what they cannot certify is tested exactly with the
predicates of :mod:`cabbage.intersect`.  Every pair of faces falls in one of three classes:

**(A) Faces sharing a vertex v.**  Both lie in the fan of ``v``.  Walk the fan in order, giving
the ring ``w_0, w_1, ...`` and the wedges ``(w_k, w_k+1)``, consistently oriented (the walk, not
the stored winding, orients them, so the Möbius band needs no special case).  Project along
``n = sum_k (w_k - v) x (w_k+1 - v)``.  When every wedge is positively oriented in the
projection and the wedges turn around ``v'`` exactly once (closed fan) or less than once (open
fan at the boundary), the projection is one-to-one on the fan, so no two of its faces share an
interior point.  Otherwise every pair of the fan's faces is tested exactly.

**(B) Vertex-disjoint faces with an edge between them**: ``f`` at ``a``, ``g`` at ``b``, ``(a, b)``
an edge, ``b`` not in ``f``, ``a`` not in ``g``.  Take the plane ``P`` through the apexes ``c, d``
of the edge's faces (for a boundary edge: through ``c`` and the midpoint of ``ab``) whose
normal is the part of ``b - a`` perpendicular to the line ``cd`` (sides are decided by the
orientation determinant of the exact plane through ``c``, ``d`` and a third point, so both
apexes lie on it exactly whatever the rounding).  If ``a`` lies strictly on one
side, ``b`` strictly on the other, and every other ring vertex of ``a`` (of ``b``) strictly on
``a``'s (``b``'s) side, ``f`` and ``g`` lie in opposite closed half-spaces, and a common interior
point would lie on ``P``: impossible, since it is a strictly positive combination of its face's
vertices, one of which (``a`` or ``b``) is off ``P``.  Each endpoint checks its own half (its own
ring) with the same, canonically computed, plane.  Otherwise those pairs of the two fans are
tested exactly.

**(C) Vertex-disjoint faces with no edge between them.**  If ``f`` and ``g`` cross, an edge ``e``
of one of them, say of ``g``, pierces the other at a point ``p``; the endpoint ``v`` of ``e``
nearer to ``p`` is within ``|e| / 2 <= m_v / 2`` of ``f`` (``m_v``: the longest edge at ``v``), and
some vertex ``u`` of ``f`` within ``m_v / 2 + l*_u / sqrt(3)`` of ``v`` (a point of a triangle lies
within its longest edge over sqrt(3) of a vertex; ``l*_u``: the longest edge of the faces at
``u``).  ``u`` is no neighbour of ``v``.  So every such pair ``(v, u)`` is examined: the faces
``f`` at ``u`` that use neither ``v`` nor a neighbour of ``v`` and lie within ``m_v / 2`` of ``v``
are tested exactly against the fan of ``v``.  The pairs come from a spatial hash, or from a
list that a proximity scan already made (the corrective collision records them at the
positions it works on; see :func:`crossing_faces`).  On a surface whose sheets keep
``rn = 0.25 L0`` apart with edges of about ``0.4 L0``, such faces are rare.

The arguments are evaluated in floating point with generous error margins and count as
certificates only when the margins hold; anything closer to a decision boundary goes to the
exact test, so the answer is the exact one.  The certificate kernels run in parallel and write
only their own rows; the exact stage is serial.  The result does not depend on the number of
threads.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from cabbage.collision.spatial_hash import (
    build_hash,
    column_runs,
    neighbourhood_max,
    query_cells,
    slots_of,
)
from cabbage.intersect import _EXP_CAP, _faces_cross, _plane_of, _share_vertex

__all__ = ["CrossingReport", "crossing_faces", "fan_tables", "pair_radii", "star_lengths"]

#: Relative margin of a floating-point sign used as a certificate (far above rounding).
_TOL = 1e-9
_TOL2 = _TOL * _TOL
#: Bound of the distance from a point of a triangle to its nearest vertex, over the longest
#: edge: 1 / sqrt(3) = 0.5774 (the circumradius of an acute triangle), with a margin.
_COVER = 0.5775
#: Close (vertex, face) pairs kept per query row; a fuller row is redone with room for all.
_CAND = 16


class CrossingReport(NamedTuple):
    """What :func:`crossing_faces` found and how much it had to test exactly."""

    faces: np.ndarray  # (m,) bool: the face crosses another face
    pairs: np.ndarray  # (k, 2) int64: crossing pairs (f < g), each once
    uncertified_fans: int  # vertices whose fan needed exact tests (class A)
    uncertified_edges: int  # edge halves whose fans needed exact tests (class B)
    close_faces: int  # (vertex, face) candidates tested exactly (class C)
    queried: int  # vertices that ran a proximity query of their own (class C)
    exact_tests: int  # triangle pairs tested exactly


# ----------------------------------------------------------------------------------------------
# small helpers


@njit(cache=True)
def _pos(F, f, v):  # pragma: no cover - compiled
    for k in range(3):
        if F[f, k] == v:
            return k
    return -1


@njit(cache=True, inline="always")
def _triple(nx, ny, nz, ax, ay, az, bx, by, bz):  # pragma: no cover - compiled
    # n . (a x b), and the square of its scale |n| |a| |b| (for the error margin)
    cx = ay * bz - az * by
    cy = az * bx - ax * bz
    cz = ax * by - ay * bx
    s = nx * cx + ny * cy + nz * cz
    scale2 = (nx * nx + ny * ny + nz * nz) * (ax * ax + ay * ay + az * az) * (
        bx * bx + by * by + bz * bz)
    return s, scale2


@njit(cache=True, inline="always")
def _positive(s, scale2):  # pragma: no cover - compiled
    # s > _TOL * scale, without the square root
    return s > 0.0 and s * s > _TOL2 * scale2


@njit(cache=True, inline="always")
def _near_zero(s, scale2):  # pragma: no cover - compiled
    # |s| <= _TOL * scale
    return s * s <= _TOL2 * scale2


@njit(cache=True, inline="always")
def _pdot(nx, ny, nz, ax, ay, az, bx, by, bz):  # pragma: no cover - compiled
    # dot product of a and b projected on the plane normal to the unit vector n
    an = ax * nx + ay * ny + az * nz
    bn = bx * nx + by * ny + bz * nz
    return ax * bx + ay * by + az * bz - an * bn


@njit(cache=True, inline="always")
def _in_ring(ring, lo, hi, x):  # pragma: no cover - compiled
    for s in range(lo, hi):
        if ring[s] == x:
            return True
    return False


# ----------------------------------------------------------------------------------------------
# fans in order, with the certificates of classes A and B


@njit(cache=True)
def _walk_from(F, O, f, x, y, stop, base, cap, ring, fans):  # pragma: no cover - compiled
    # Forward from wedge (x, y) of face f (across the edge (v, y) each time) until a boundary
    # edge or face `stop`; returns the number of wedges written, -1 when cap is too small, and
    # whether it stopped at a boundary.
    ring[base] = x
    count = 0
    while True:
        if count + 1 >= cap:
            return -1, False
        fans[base + count] = f
        ring[base + count + 1] = y
        count += 1
        o = O[3 * f + _pos(F, f, x)]
        if o < 0:
            return count, True
        f2 = o // 3
        if f2 == stop:
            return count, False
        z = F[f2, o % 3]
        x = y
        y = z
        f = f2


@njit(cache=True)
def _walk(F, O, vcorner, v, base, cap, ring, fans):  # pragma: no cover - compiled
    # Writes the ring of v in fan order into ring[base:] (a closed fan repeats its first vertex
    # at the end) and the face of each wedge into fans[base:]; an open fan starts at a boundary
    # edge.  Returns (number of wedges, closed), or (-1, False) when it does not fit in cap
    # slots (a corrupted table).  Most vertices are interior: walk forward once round; only
    # when that meets the boundary, walk back to the other boundary edge and start there.
    c0 = vcorner[v]
    if c0 < 0 or cap < 2:
        return -1, False
    f0 = c0 // 3
    k = c0 % 3
    x = F[f0, (k + 1) % 3]
    y = F[f0, (k + 2) % 3]
    count, open_ = _walk_from(F, O, f0, x, y, f0, base, cap, ring, fans)
    if count < 0:
        return -1, False
    if not open_:
        return count, True
    # backward (across the edge (v, x)) to the other boundary edge
    f = f0
    for _ in range(cap + 1):
        o = O[3 * f + _pos(F, f, y)]
        if o < 0:
            break
        f2 = o // 3
        z = F[f2, o % 3]
        y = x
        x = z
        f = f2
    count, open_ = _walk_from(F, O, f, x, y, -1, base, cap, ring, fans)
    if count < 0 or not open_:
        return -1, False
    return count, False


@njit(cache=True)
def _fan_ok(V, v, ring, base, k, closed):  # pragma: no cover - compiled
    # Class A for vertex v with k wedges in ring[base:base + k + 1].  Also returns the longest
    # edge at v and the longest edge of the faces at v.
    vx = V[v, 0]
    vy = V[v, 1]
    vz = V[v, 2]
    nx = 0.0
    ny = 0.0
    nz = 0.0
    m2 = 0.0
    l2 = 0.0
    for t in range(k):
        a = ring[base + t]
        b = ring[base + t + 1]
        ax = V[a, 0] - vx
        ay = V[a, 1] - vy
        az = V[a, 2] - vz
        bx = V[b, 0] - vx
        by = V[b, 1] - vy
        bz = V[b, 2] - vz
        nx += ay * bz - az * by
        ny += az * bx - ax * bz
        nz += ax * by - ay * bx
        m2 = max(m2, ax * ax + ay * ay + az * az, bx * bx + by * by + bz * bz)
        dx = bx - ax
        dy = by - ay
        dz = bz - az
        l2 = max(l2, dx * dx + dy * dy + dz * dz)
    mlen = math.sqrt(m2)
    lstar = math.sqrt(max(m2, l2))
    if k <= 1:
        return True, mlen, lstar  # one face: no pair
    # every wedge positively oriented about n
    for t in range(k):
        a = ring[base + t]
        b = ring[base + t + 1]
        s, scale = _triple(nx, ny, nz, V[a, 0] - vx, V[a, 1] - vy, V[a, 2] - vz,
                           V[b, 0] - vx, V[b, 1] - vy, V[b, 2] - vz)
        if not _positive(s, scale):
            return False, mlen, lstar
    # The wedges turn once (closed fan) or less than once (open fan): the direction of w_0
    # lies in no wedge (w_t, w_t+1] with t >= 1 but the closing one.  Each wedge spans less
    # than pi, so w_0 is inside exactly when it is strictly left of w_t and not right of
    # w_t+1; a direction (anti)parallel to w_t or w_t+1 is decided by the projected dot.
    ln = math.sqrt(nx * nx + ny * ny + nz * nz)
    ux = nx / ln
    uy = ny / ln
    uz = nz / ln
    r = ring[base]
    rx = V[r, 0] - vx
    ry = V[r, 1] - vy
    rz = V[r, 2] - vz
    last = k - 1 if closed else k
    for t in range(1, last):
        a = ring[base + t]
        b = ring[base + t + 1]
        ax = V[a, 0] - vx
        ay = V[a, 1] - vy
        az = V[a, 2] - vz
        s1, c1 = _triple(nx, ny, nz, ax, ay, az, rx, ry, rz)
        if _near_zero(s1, c1):
            d = _pdot(ux, uy, uz, ax, ay, az, rx, ry, rz)
            if d * d * ln * ln <= _TOL2 * c1 or d > 0.0:
                return False, mlen, lstar  # w_0 along w_t: too close to call
            continue  # w_0 opposite w_t: outside a wedge narrower than pi
        if s1 < 0.0:
            continue  # w_0 right of w_t: outside
        bx = V[b, 0] - vx
        by = V[b, 1] - vy
        bz = V[b, 2] - vz
        s2, c2 = _triple(nx, ny, nz, rx, ry, rz, bx, by, bz)
        if _near_zero(s2, c2):
            d = _pdot(ux, uy, uz, rx, ry, rz, bx, by, bz)
            if d * d * ln * ln <= _TOL2 * c2 or d > 0.0:
                return False, mlen, lstar  # w_0 along w_t+1: a second turn (or too close)
            continue
        if s2 > 0.0:
            return False, mlen, lstar  # w_0 inside this wedge: a second turn
    return True, mlen, lstar


@njit(cache=True)
def _half_ok(V, v, w, c, d, ring, lo, hi):  # pragma: no cover - compiled
    # Class B, the half of edge (v, w) at v: apexes c, d (d = -1 on the boundary), ring of v in
    # ring[lo:hi].  The plane P holds the line through the apexes (on the boundary: through c
    # and the midpoint of the edge) and is perpendicular to the plane of the line and the
    # edge; no square root or division.  It is computed from the edge's vertices in a
    # canonical order, so that the half at w uses bitwise the same one.
    a = min(v, w)
    b = max(v, w)
    if d >= 0:
        p = min(c, d)
        q = max(c, d)
        cx = V[p, 0]
        cy = V[p, 1]
        cz = V[p, 2]
        lx = V[q, 0] - cx
        ly = V[q, 1] - cy
        lz = V[q, 2] - cz
    else:
        cx = V[c, 0]
        cy = V[c, 1]
        cz = V[c, 2]
        lx = 0.5 * (V[a, 0] + V[b, 0]) - cx
        ly = 0.5 * (V[a, 1] + V[b, 1]) - cy
        lz = 0.5 * (V[a, 2] + V[b, 2]) - cz
    ux = V[b, 0] - V[a, 0]
    uy = V[b, 1] - V[a, 1]
    uz = V[b, 2] - V[a, 2]
    # P is the plane through three points: the apexes (on the boundary: c and the edge's
    # midpoint) and r = c + u x l, a point off their line.  A side is the sign of the
    # orientation determinant (x - c) . ((q - c) x (r - c)), evaluated in floating point and
    # trusted only beyond a margin far above its rounding error, so it is the sign for the
    # exact plane through those points, on which both apexes lie exactly whatever the
    # rounding.  Its normal is about u |l|^2 - l (l . u): the part of the edge's direction
    # perpendicular to the line.
    mx = uy * lz - uz * ly
    my = uz * lx - ux * lz
    mz = ux * ly - uy * lx
    ex = (cx + mx) - cx
    ey = (cy + my) - cy
    ez = (cz + mz) - cz
    gx = ly * ez - lz * ey
    gy = lz * ex - lx * ez
    gz = lx * ey - ly * ex
    # side(x) = G . (x - c) with G = l x e; margin scale |x - c| |l| |e|
    g2 = (lx * lx + ly * ly + lz * lz) * (ex * ex + ey * ey + ez * ez)
    if not (g2 > 0.0 and gx * gx + gy * gy + gz * gz > 0.0):
        return False
    dx = V[v, 0] - cx
    dy = V[v, 1] - cy
    dz = V[v, 2] - cz
    sv = gx * dx + gy * dy + gz * dz
    cv = g2 * (dx * dx + dy * dy + dz * dz)
    dx = V[w, 0] - cx
    dy = V[w, 1] - cy
    dz = V[w, 2] - cz
    sw = gx * dx + gy * dy + gz * dz
    cw = g2 * (dx * dx + dy * dy + dz * dz)
    if not (sv * sw < 0.0 and not _near_zero(sv, cv) and not _near_zero(sw, cw)):
        return False
    if sv < 0.0:
        gx = -gx
        gy = -gy
        gz = -gz
    for s in range(lo, hi):
        x = ring[s]
        if x == w or x == c or x == d:
            continue
        dx = V[x, 0] - cx
        dy = V[x, 1] - cy
        dz = V[x, 2] - cz
        sx = gx * dx + gy * dy + gz * dz
        if not _positive(sx, g2 * (dx * dx + dy * dy + dz * dz)):
            return False
    return True


@njit(cache=True, parallel=True)
def _local_certificates(V, F, O, vcorner, ptr, ring, fans, nface, closed, bad_fan, bad_half,
                        mlen, lstar):  # fmt: skip
    # pragma: no cover - compiled
    # For every vertex v: its fan in order (see _walk) into ptr[v] slots of ring, fans, and
    # nface[v], closed[v]; class A into bad_fan[v] (a failed walk counts as bad); class B for
    # each edge (v, ring[s]) into bad_half[s]; mlen[v], lstar[v] the longest edge at v and of
    # the faces at v.
    n = nface.shape[0]
    for i in prange(n):
        v = np.int64(i)  # (a prange index may be unsigned; vertex ids are int64 everywhere)
        base = ptr[v]
        cap = ptr[v + 1] - base
        k, cl = _walk(F, O, vcorner, v, base, cap, ring, fans)
        if k < 0:
            nface[v] = 0
            closed[v] = False
            bad_fan[v] = True
            mlen[v] = 0.0
            lstar[v] = 0.0
            for s in range(base, base + cap):
                bad_half[s] = False
            continue
        nface[v] = k
        closed[v] = cl
        good, ml, ls = _fan_ok(V, v, ring, base, k, cl)
        bad_fan[v] = not good
        mlen[v] = ml
        lstar[v] = ls
        lo = base
        hi = base + k + 1
        nedge = k if cl else k + 1
        for t in range(cap):
            bad_half[base + t] = False
        for t in range(nedge):
            w = ring[base + t]
            if cl:
                c = ring[base + (t - 1 if t > 0 else k - 1)]
                d = ring[base + t + 1]
            elif t == 0:
                c = ring[base + 1]
                d = -1
            elif t == k:
                c = ring[base + k - 1]
                d = -1
            else:
                c = ring[base + t - 1]
                d = ring[base + t + 1]
            bad_half[base + t] = not _half_ok(V, v, w, c, d, ring, lo, hi)


def fan_tables(F: np.ndarray, O: np.ndarray, vcorner: np.ndarray, valence: np.ndarray,
               nv: int, V: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
    """Every vertex's fan in order, from a compact mesh's corner table, with the class A and B
    certificates of the module docstring when ``V`` is given.

    Parameters
    ----------
    F : (m, 3) int64; O : (>= 3 m,) int64 corner opposites; vcorner, valence : (>= nv,) int64
        (the arrays of :class:`cabbage.mesh.surface.SurfaceMesh`).
    nv : int
    V : (nv, 3) float64, optional

    Returns
    -------
    ptr : (nv + 1,) int64 -- vertex ``v`` owns the slots ``ptr[v]:ptr[v + 1]``.
    ring : (ptr[nv],) int64 -- ring vertices in fan order; a closed fan ends with its first.
    fans : (ptr[nv],) int64 -- the face of wedge ``(ring[s], ring[s + 1])`` at slot ``s``.
    nface : (nv,) int64 -- wedges (faces) of each fan.
    closed : (nv,) bool -- the fan goes all the way round (an interior vertex).
    bad_fan : (nv,) bool -- class A not certified (or the walk failed).
    bad_half : (ptr[nv],) bool -- class B not certified for the edge (v, ring[s]) at v.
    mlen, lstar : (nv,) float64 -- the longest edge at v, the longest edge of the faces at v.
    """
    counts = np.asarray(valence[:nv], dtype=np.int64) + 1
    ptr = np.zeros(nv + 1, dtype=np.int64)
    np.cumsum(counts, out=ptr[1:])
    ring = np.full(ptr[-1], -1, dtype=np.int64)
    fans = np.full(ptr[-1], -1, dtype=np.int64)
    nface = np.zeros(nv, dtype=np.int64)
    closed = np.zeros(nv, dtype=np.bool_)
    bad_fan = np.zeros(nv, dtype=np.bool_)
    bad_half = np.zeros(ptr[-1], dtype=np.bool_)
    mlen = np.zeros(nv)
    lstar = np.zeros(nv)
    Vc = np.zeros((nv, 3)) if V is None else np.ascontiguousarray(V[:nv], dtype=np.float64)
    _local_certificates(Vc, F, O, vcorner[:nv], ptr, ring, fans, nface, closed, bad_fan,
                        bad_half, mlen, lstar)
    return ptr, ring, fans, nface, closed, bad_fan, bad_half, mlen, lstar


# ----------------------------------------------------------------------------------------------
# class C: close vertex-face pairs


@njit(cache=True, inline="always")
def closest_point_triangle_xyz(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    # pragma: no cover - compiled
    """The point of triangle ``abc`` closest to ``p``, as three floats (scalars in, scalars out).

    Region test of Ericson, *Real-Time Collision Detection*, section 5.1.5.
    """
    abx = bx - ax
    aby = by - ay
    abz = bz - az
    acx = cx - ax
    acy = cy - ay
    acz = cz - az
    apx = px - ax
    apy = py - ay
    apz = pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return ax, ay, az
    bpx = px - bx
    bpy = py - by
    bpz = pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return bx, by, bz
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        t = d1 / (d1 - d3)
        return ax + t * abx, ay + t * aby, az + t * abz
    cpx = px - cx
    cpy = py - cy
    cpz = pz - cz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return cx, cy, cz
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        t = d2 / (d2 - d6)
        return ax + t * acx, ay + t * acy, az + t * acz
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return bx + t * (cx - bx), by + t * (cy - by), bz + t * (cz - bz)
    den = 1.0 / (va + vb + vc)
    v = vb * den
    w = vc * den
    return ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w


@njit(cache=True, inline="always")
def _point_triangle_distance2(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    # pragma: no cover - compiled
    # Squared distance from p to triangle abc.
    qx, qy, qz = closest_point_triangle_xyz(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz)
    qx -= px
    qy -= py
    qz -= pz
    return qx * qx + qy * qy + qz * qz


@njit(cache=True)
def _faces_near(v, u, V, F, FN, ptr, ring, fans, nface, half, cover, out, cv, found):
    # pragma: no cover - compiled
    # The faces at u that use neither v nor a neighbour of v and lie within half[v] of v,
    # appended to (cv, out) as pairs (v, f) from index found on; returns the new count (it
    # may exceed the room in out: the caller then retries with more).  A face none of whose
    # vertices is within half[v] + cover[u] of v is farther than half[v] (its closest point
    # lies within cover[u] of one of its vertices), which rules out most faces cheaply.
    r0 = ptr[v]
    r1 = ptr[v] + nface[v] + 1
    cap = out.shape[0]
    h = half[v]
    h2 = h * h
    reach = h + cover[u]
    reach2 = reach * reach
    px = V[v, 0]
    py = V[v, 1]
    pz = V[v, 2]
    for q in range(ptr[u], ptr[u] + nface[u]):
        f = fans[q]
        i0 = F[f, 0]
        i1 = F[f, 1]
        i2 = F[f, 2]
        # the face's plane farther than h (the common case between two sheets); FN[f] holds
        # the face's normal (unnormalised) and its squared length
        sd = FN[f, 0] * (px - V[i0, 0]) + FN[f, 1] * (py - V[i0, 1]) + FN[f, 2] * (pz - V[i0, 2])
        if sd * sd > h2 * FN[f, 3] * (1.0 + _TOL):
            continue
        near = False
        for x in (i0, i1, i2):
            dx = V[x, 0] - px
            dy = V[x, 1] - py
            dz = V[x, 2] - pz
            if dx * dx + dy * dy + dz * dz <= reach2:
                near = True
        if not near:
            continue
        if i0 == v or i1 == v or i2 == v:
            continue
        if _in_ring(ring, r0, r1, i0) or _in_ring(ring, r0, r1, i1) or _in_ring(ring, r0, r1, i2):
            continue
        d2 = _point_triangle_distance2(
            px, py, pz, V[i0, 0], V[i0, 1], V[i0, 2], V[i1, 0], V[i1, 1], V[i1, 2], V[i2, 0],
            V[i2, 1], V[i2, 2])
        if d2 > h2:
            continue
        seen = False
        for j in range(min(found, cap)):
            if out[j] == f and cv[j] == v:
                seen = True
                break
        if seen:
            continue
        if found < cap:
            out[found] = f
            cv[found] = v
        found += 1
    return found


@njit(cache=True)
def _close_faces_of(x, s_x, V, F, FN, ptr, ring, fans, nface, half, cover, radius, cell, origin,
                    strides, mask, start, order, ijk, Ps, out, cv):  # fmt: skip
    # pragma: no cover - compiled
    # Class C from vertex x (slot s_x of the hash).  A pair (v, u) of non-neighbours matters
    # when |u - v| <= half[v] + cover[u] (half = m / 2, cover = _COVER l*, with margins); it
    # is within 2 max(half[v], cover[u]), so the query of v or of u, with radius[x] =
    # 2 max(half[x], cover[x]), finds it, and x records it either way round: each close face f
    # (within half[v] of v, using neither v nor a neighbour of v) as the pair (cv, out) =
    # (v, f).  Returns the number of pairs (it may exceed the room in out).
    if nface[x] == 0:
        return 0
    inv = 1.0 / cell
    xx = Ps[s_x, 0]
    yx = Ps[s_x, 1]
    zx = Ps[s_x, 2]
    reach = radius[x]
    reach2 = reach * reach
    ilo, ihi, jlo, jhi, klo, khi = query_cells(xx, yx, zx, reach, origin, inv)
    r0 = ptr[x]
    r1 = ptr[x] + nface[x] + 1
    found = 0
    for ci in range(ilo, ihi + 1):
        for cj in range(jlo, jhi + 1):
            a0, a1, b0, b1 = column_runs(ci, cj, klo, khi, strides, mask, start)
            for part in range(2):
                lo = a0 if part == 0 else b0
                hi = a1 if part == 0 else b1
                for t in range(lo, hi):
                    dx = Ps[t, 0] - xx
                    dy = Ps[t, 1] - yx
                    dz = Ps[t, 2] - zx
                    d2 = dx * dx + dy * dy + dz * dz
                    if d2 >= reach2:  # the common case: keep this branch predictable
                        continue
                    ck = ijk[t, 2]
                    if ijk[t, 0] != ci or ijk[t, 1] != cj or ck < klo or ck > khi:
                        continue
                    if t == s_x:
                        continue
                    y = order[t]
                    r_xy = half[x] + cover[y]  # x as v, y as u
                    r_yx = half[y] + cover[x]  # y as v, x as u
                    if d2 > r_xy * r_xy and d2 > r_yx * r_yx:
                        continue
                    if _in_ring(ring, r0, r1, y):
                        continue
                    if d2 <= r_xy * r_xy:
                        found = _faces_near(x, y, V, F, FN, ptr, ring, fans, nface, half, cover,
                                            out, cv, found)
                    if d2 <= r_yx * r_yx:
                        found = _faces_near(y, x, V, F, FN, ptr, ring, fans, nface, half, cover,
                                            out, cv, found)
    return found


@njit(cache=True, parallel=True)
def _close_faces(query, slot, V, F, FN, ptr, ring, fans, nface, half, cover, radius, cell, origin,
                 strides, mask, start, order, ijk, Ps, cand, cand_v, ncand):  # fmt: skip
    # pragma: no cover - compiled
    # Class C queries of the vertices in query (slot: their slots in the hash): row r of
    # (cand_v, cand) holds the first _CAND pairs (v, f) that the query of query[r] found,
    # ncand[r] their number (more than _CAND: redo with more room).
    for r in prange(query.shape[0]):
        x = query[r]
        ncand[r] = _close_faces_of(x, slot[x], V, F, FN, ptr, ring, fans, nface, half, cover,
                                   radius, cell, origin, strides, mask, start, order, ijk, Ps,
                                   cand[r], cand_v[r])


@njit(cache=True, parallel=True)
def _close_from_pairs(P, V, F, FN, ptr, ring, fans, nface, half, cover, cand, cand_v, ncand):
    # pragma: no cover - compiled
    # Class C from a list P (k, 2) of vertex pairs {x, y} (any order, each pair once or more):
    # the pair is examined both ways round, as in _close_faces_of.
    for r in prange(P.shape[0]):
        x = P[r, 0]
        y = P[r, 1]
        found = 0
        if nface[x] > 0 and nface[y] > 0 and x != y:
            dx = V[y, 0] - V[x, 0]
            dy = V[y, 1] - V[x, 1]
            dz = V[y, 2] - V[x, 2]
            d2 = dx * dx + dy * dy + dz * dz
            r_xy = half[x] + cover[y]
            r_yx = half[y] + cover[x]
            if (d2 <= r_xy * r_xy or d2 <= r_yx * r_yx) and not _in_ring(
                    ring, ptr[x], ptr[x] + nface[x] + 1, y):
                if d2 <= r_xy * r_xy:
                    found = _faces_near(x, y, V, F, FN, ptr, ring, fans, nface, half, cover,
                                        cand[r], cand_v[r], found)
                if d2 <= r_yx * r_yx:
                    found = _faces_near(y, x, V, F, FN, ptr, ring, fans, nface, half, cover,
                                        cand[r], cand_v[r], found)
        ncand[r] = found


@njit(cache=True, parallel=True)
def _star_lengths(V, F, ptr, idx, fptr, fidx, mlen, lstar):  # pragma: no cover - compiled
    # mlen[v]: the longest edge at v (one-ring CSR ptr, idx); lstar[v]: the longest edge of the
    # faces at v (vertex-face CSR fptr, fidx): also the edges opposite v.
    n = mlen.shape[0]
    for v in prange(n):
        m2 = 0.0
        for s in range(ptr[v], ptr[v + 1]):
            w = idx[s]
            dx = V[w, 0] - V[v, 0]
            dy = V[w, 1] - V[v, 1]
            dz = V[w, 2] - V[v, 2]
            m2 = max(m2, dx * dx + dy * dy + dz * dz)
        l2 = m2
        for s in range(fptr[v], fptr[v + 1]):
            f = fidx[s]
            a = -1
            b = -1
            for k in range(3):
                x = F[f, k]
                if x != v:
                    if a < 0:
                        a = x
                    else:
                        b = x
            if b >= 0:
                dx = V[b, 0] - V[a, 0]
                dy = V[b, 1] - V[a, 1]
                dz = V[b, 2] - V[a, 2]
                l2 = max(l2, dx * dx + dy * dy + dz * dz)
        mlen[v] = math.sqrt(m2)
        lstar[v] = math.sqrt(l2)


def star_lengths(V: np.ndarray, F: np.ndarray, ptr: np.ndarray, idx: np.ndarray,
                 fptr: np.ndarray, fidx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(mlen, lstar)``: per vertex the longest edge at it and the longest edge of the faces at
    it, from the one-ring CSR ``(ptr, idx)`` and the vertex-face CSR ``(fptr, fidx)``."""
    n = V.shape[0]
    mlen = np.empty(n)
    lstar = np.empty(n)
    _star_lengths(V, F, ptr, idx, fptr, fidx, mlen, lstar)
    return mlen, lstar


@njit(cache=True, parallel=True)
def _face_normals(V, F, FN):  # pragma: no cover - compiled
    # FN[f, :3] = (V[F[f, 1]] - V[F[f, 0]]) x (V[F[f, 2]] - V[F[f, 0]]), FN[f, 3] its squared
    # length.  The rounding of this float normal is far below the margins it is used with.
    for f in prange(F.shape[0]):
        i0 = F[f, 0]
        i1 = F[f, 1]
        i2 = F[f, 2]
        ax = V[i1, 0] - V[i0, 0]
        ay = V[i1, 1] - V[i0, 1]
        az = V[i1, 2] - V[i0, 2]
        bx = V[i2, 0] - V[i0, 0]
        by = V[i2, 1] - V[i0, 1]
        bz = V[i2, 2] - V[i0, 2]
        nx = ay * bz - az * by
        ny = az * bx - ax * bz
        nz = ax * by - ay * bx
        FN[f, 0] = nx
        FN[f, 1] = ny
        FN[f, 2] = nz
        FN[f, 3] = nx * nx + ny * ny + nz * nz


def pair_radii(mlen: np.ndarray, lstar: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The class C radii: ``half = m / 2``, ``cover = l* / sqrt(3)`` (with margins) and the query
    radius ``2 max(half, cover)``, which finds every pair ``(v, u)`` with ``|u - v| <= half_v +
    cover_u`` from ``v`` or from ``u``."""
    half = 0.5 * np.asarray(mlen) * (1.0 + _TOL)
    cover = _COVER * np.asarray(lstar)
    return half, cover, 2.0 * np.maximum(half, cover)


# ----------------------------------------------------------------------------------------------
# the exact stage


@njit(cache=True)
def _has(F, f, x):  # pragma: no cover - compiled
    return F[f, 0] == x or F[f, 1] == x or F[f, 2] == x


@njit(cache=True)
def _apart(V, F, f, g):  # pragma: no cover - compiled
    # A float separating-axis test with a margin: True when a plane normal or an in-plane edge
    # normal of f or g separates the two triangles by more than rounding could blur (then they
    # cannot cross); False when it cannot tell.  Faces sharing a vertex are never apart.
    big = 0.0
    for h in (f, g):
        for k in range(3):
            x = F[h, k]
            big = max(big, abs(V[x, 0]), abs(V[x, 1]), abs(V[x, 2]))
    for side in range(2):
        h = f if side == 0 else g
        a = F[h, 0]
        b = F[h, 1]
        c = F[h, 2]
        ux = V[b, 0] - V[a, 0]
        uy = V[b, 1] - V[a, 1]
        uz = V[b, 2] - V[a, 2]
        wx = V[c, 0] - V[a, 0]
        wy = V[c, 1] - V[a, 1]
        wz = V[c, 2] - V[a, 2]
        nx = uy * wz - uz * wy
        ny = uz * wx - ux * wz
        nz = ux * wy - uy * wx
        for t in range(4):  # the plane normal, then the three in-plane edge normals
            if t == 0:
                ax, ay, az = nx, ny, nz
            else:
                i = F[h, t - 1]
                j = F[h, t % 3]
                ex = V[j, 0] - V[i, 0]
                ey = V[j, 1] - V[i, 1]
                ez = V[j, 2] - V[i, 2]
                ax = ny * ez - nz * ey
                ay = nz * ex - nx * ez
                az = nx * ey - ny * ex
            lo1 = np.inf
            hi1 = -np.inf
            lo2 = np.inf
            hi2 = -np.inf
            for k in range(3):
                x = F[f, k]
                d = ax * V[x, 0] + ay * V[x, 1] + az * V[x, 2]
                lo1 = min(lo1, d)
                hi1 = max(hi1, d)
                y = F[g, k]
                d = ax * V[y, 0] + ay * V[y, 1] + az * V[y, 2]
                lo2 = min(lo2, d)
                hi2 = max(hi2, d)
            tol = 1e-12 * math.sqrt(ax * ax + ay * ay + az * az) * (big + 1.0)
            if hi1 + tol < lo2 or hi2 + tol < lo1:
                return True
    return False


@njit(cache=True)
def _test(V, F, N, P, axis, have, e, f, g, mark, pairs, npairs):  # pragma: no cover - compiled
    # Exact crossing test of faces f, g that _apart could not separate (planes computed on
    # first use); records a crossing.
    for h in (f, g):
        if not have[h]:
            _plane_of(V, F, h, N, P, axis, e)
            have[h] = True
    if axis[f] < 0 or axis[g] < 0:
        return pairs, npairs, False
    if not _faces_cross(V, F, N, P, axis, f, g, e):
        return pairs, npairs, False
    mark[f] = True
    mark[g] = True
    lo = min(f, g)
    hi = max(f, g)
    for t in range(npairs):
        if pairs[t, 0] == lo and pairs[t, 1] == hi:
            return pairs, npairs, True
    if npairs == pairs.shape[0]:
        grown = np.empty((2 * npairs, 2), dtype=np.int64)
        grown[:npairs] = pairs
        pairs = grown
    pairs[npairs, 0] = lo
    pairs[npairs, 1] = hi
    return pairs, npairs + 1, True


@njit(cache=True)
def _exact_pairs(F, ptr, ring, fans, nface, bad_fan, bad_half, cand, cand_v, ncand, extra_v,
                 extra_f, out):  # fmt: skip
    # pragma: no cover - compiled
    # The face pairs to test exactly, in order, into out[:k] (k returned; with out too small
    # only counted): A, every pair of an uncertified fan; B, the vertex-disjoint pairs of the
    # two fans of an edge with an uncertified half; C, each close face against the fan of its
    # vertex (cand, then extra).
    k = 0
    cap = out.shape[0]
    for v in range(nface.shape[0]):
        if not bad_fan[v]:
            continue
        for s in range(ptr[v], ptr[v] + nface[v]):
            for t in range(s + 1, ptr[v] + nface[v]):
                if k < cap:
                    out[k, 0] = fans[s]
                    out[k, 1] = fans[t]
                k += 1
    for a in range(nface.shape[0]):
        for s0 in range(ptr[a], ptr[a + 1]):
            if not bad_half[s0]:
                continue
            b = ring[s0]
            for s in range(ptr[a], ptr[a] + nface[a]):
                f = fans[s]
                if _has(F, f, b):
                    continue
                for t in range(ptr[b], ptr[b] + nface[b]):
                    g = fans[t]
                    if _has(F, g, a) or _share_vertex(F, f, g):
                        continue
                    if k < cap:
                        out[k, 0] = f
                        out[k, 1] = g
                    k += 1
    for r in range(ncand.shape[0]):
        for j in range(ncand[r]):
            v = cand_v[r, j]
            f = cand[r, j]
            for t in range(ptr[v], ptr[v] + nface[v]):
                if k < cap:
                    out[k, 0] = f
                    out[k, 1] = fans[t]
                k += 1
    for j in range(extra_f.shape[0]):
        v = extra_v[j]
        f = extra_f[j]
        for t in range(ptr[v], ptr[v] + nface[v]):
            if k < cap:
                out[k, 0] = f
                out[k, 1] = fans[t]
            k += 1
    return k


@njit(cache=True, parallel=True)
def _apart_all(V, F, todo, apart):  # pragma: no cover - compiled
    # apart[r]: faces todo[r] are one face or _apart (no exact test needed)
    for r in prange(todo.shape[0]):
        f = todo[r, 0]
        g = todo[r, 1]
        apart[r] = f == g or _apart(V, F, f, g)


@njit(cache=True)
def _exact_tests(V, F, todo, apart):  # pragma: no cover - compiled
    # The exact tests of the pairs todo[r] not apart, in order: (mark, crossing pairs).
    m = F.shape[0]
    N = np.empty((m, 3))
    P = np.empty((m, 3))
    axis = np.full(m, -1, dtype=np.int64)
    have = np.zeros(m, dtype=np.bool_)
    e = np.empty(_EXP_CAP)
    mark = np.zeros(m, dtype=np.bool_)
    pairs = np.empty((16, 2), dtype=np.int64)
    npairs = 0
    for r in range(todo.shape[0]):
        if apart[r]:
            continue
        pairs, npairs, _ = _test(V, F, N, P, axis, have, e, todo[r, 0], todo[r, 1], mark,
                                 pairs, npairs)
    return mark, pairs[:npairs]


def _exact_stage(V, F, ptr, ring, fans, nface, bad_fan, bad_half, cand, cand_v, ncand, extra_v,
                 extra_f, room=None):  # fmt: skip
    """The exact tests of what the certificates left: (mark, crossing pairs, number of tests).

    The pairs are listed first, the float separating-axis filter runs on them in parallel, and
    the exact predicates on the rest, in the listed order (the result does not depend on the
    number of threads).  ``room``: pairs to make room for at first (default: a generous guess
    from the counts; when they do not fit they are counted and listed again)."""
    args = (F, ptr, ring, fans, nface, bad_fan, bad_half, cand, cand_v, ncand, extra_v,
            extra_f)
    if room is None:
        room = (64 * int(np.count_nonzero(bad_fan)) + 16 * int(np.count_nonzero(bad_half))
                + 16 * (int(ncand.sum()) + int(extra_f.shape[0])))
    todo = np.empty((room, 2), dtype=np.int64)
    k = _exact_pairs(*args, todo)
    if k > todo.shape[0]:
        todo = np.empty((k, 2), dtype=np.int64)
        _exact_pairs(*args, todo)
    todo = todo[:k]
    apart = np.empty(k, dtype=np.bool_)
    _apart_all(V, F, todo, apart)
    mark, pairs = _exact_tests(V, F, todo, apart)
    return mark, pairs, k


# ----------------------------------------------------------------------------------------------
# driver


def _redo_full_rows(rows, run_one, ncand, cand, cand_v):
    """Rows with more than _CAND pairs, done again with room for all; their counts zeroed."""
    full = np.flatnonzero(ncand > _CAND)
    fs, vs = [np.zeros(0, dtype=np.int64)], [np.zeros(0, dtype=np.int64)]
    for r in full:
        # ncand may count a pair twice (a full row cannot see every repeat)
        buf = np.empty(int(ncand[r]), dtype=np.int64)
        bv = np.empty(int(ncand[r]), dtype=np.int64)
        c = run_one(rows[r], buf, bv)
        fs.append(buf[:c])
        vs.append(bv[:c])
    ncand[full] = 0
    return np.concatenate(vs), np.concatenate(fs)


def _keep_found(cand, cand_v, ncand, cands, cand_vs, ncands):
    """Appends the rows that found a pair (most find none), in order, to the three lists."""
    rows = np.flatnonzero(ncand)
    cands.append(cand[rows])
    cand_vs.append(cand_v[rows])
    ncands.append(ncand[rows])


def crossing_faces(
    V: np.ndarray,
    F: np.ndarray,
    O: np.ndarray,
    vcorner: np.ndarray,
    valence: np.ndarray,
    *,
    pairs: np.ndarray | None = None,
    query: np.ndarray | None = None,
    query_radius: np.ndarray | None = None,
    tables: tuple[np.ndarray, ...] | None = None,
) -> CrossingReport:
    """Every face that crosses another face, by the certificates of the module docstring.

    Parameters
    ----------
    V : (n, 3) float64 -- positions (finite).
    F : (m, 3) int64 -- faces of a compact manifold mesh.
    O, vcorner, valence : its corner table (see :class:`cabbage.mesh.surface.SurfaceMesh`).
    pairs : (k, 2) int64, optional
        Class C from a list instead of a search: vertex pairs that include every pair of
        non-neighbours ``(v, u)`` with ``|u - v| <= half_v + cover_u`` (:func:`pair_radii`)
        except those with an endpoint in ``query``.  Without it every vertex searches.
    query : (q,) int64, optional
        With ``pairs``: the vertices that search for their pairs themselves, each within
        ``query_radius`` (default: large enough for any partner).
    query_radius : (q,) float64, optional
    tables : the output of :func:`fan_tables` with ``V``, when already computed.

    Returns
    -------
    CrossingReport
        ``faces`` equals :func:`cabbage.intersect.self_intersecting_faces` on the same mesh
        (given a complete ``pairs`` list).
    """
    V = np.ascontiguousarray(V, dtype=np.float64)
    n = V.shape[0]
    F = np.ascontiguousarray(F, dtype=np.int64)
    if tables is None:
        tables = fan_tables(F, O, vcorner, valence, n, V)
    ptr, ring, fans, nface, closed, bad_fan, bad_half, mlen, lstar = tables
    half, cover, radius = pair_radii(mlen, lstar)
    FN = np.empty((F.shape[0], 4))
    _face_normals(V, F, FN)
    cands, cand_vs, ncands = [], [], []
    extra_v = [np.zeros(0, dtype=np.int64)]
    extra_f = [np.zeros(0, dtype=np.int64)]
    if pairs is not None and len(pairs):
        P = np.ascontiguousarray(pairs, dtype=np.int64).reshape(-1, 2)
        cand = np.empty((P.shape[0], _CAND), dtype=np.int64)
        cand_v = np.empty((P.shape[0], _CAND), dtype=np.int64)
        ncand = np.zeros(P.shape[0], dtype=np.int64)
        _close_from_pairs(P, V, F, FN, ptr, ring, fans, nface, half, cover, cand, cand_v,
                          ncand)

        def one_pair(r, buf, bv):
            x, y = int(P[r, 0]), int(P[r, 1])
            c = _faces_near(np.int64(x), np.int64(y), V, F, FN, ptr, ring, fans, nface, half,
                            cover, buf, bv, np.int64(0))
            return _faces_near(np.int64(y), np.int64(x), V, F, FN, ptr, ring, fans, nface, half,
                               cover, buf, bv, np.int64(c))

        ev, ef = _redo_full_rows(np.arange(P.shape[0]), one_pair, ncand, cand, cand_v)
        extra_v.append(ev)
        extra_f.append(ef)
        _keep_found(cand, cand_v, ncand, cands, cand_vs, ncands)
    if pairs is None:
        query = np.arange(n, dtype=np.int64)
        query_radius = radius
    elif query is not None:
        query = np.ascontiguousarray(query, dtype=np.int64)
    nq = 0 if query is None else int(query.size)
    g = slot = None
    if nq and query_radius is None:
        # any partner: max(half_x + cover_y, half_y + cover_x) over every y near x, with the
        # largest half and cover of the neighbourhood (cells no smaller than that radius)
        big = float(half.max(initial=0.0) + cover.max(initial=0.0))
        if big > 0.0:
            g = build_hash(V, big)
            slot = slots_of(g)
            hloc = neighbourhood_max(g, half, query, slot)
            cloc = neighbourhood_max(g, cover, query, slot)
            query_radius = np.maximum(half[query] + cloc, hloc + cover[query])
        else:
            query_radius = np.zeros(nq)
    if nq and float(np.max(query_radius)) > 0.0:
        rad = np.zeros(n)
        rad[query] = query_radius
        if g is None:
            g = build_hash(V, float(min(rad.max(), 1.5 * np.median(rad[query]))))
            slot = slots_of(g)
        args = (V, F, FN, ptr, ring, fans, nface, half, cover, rad, g.cell, g.origin, g.strides,
                np.int64(g.mask), g.start, g.order, g.ijk, g.P)
        cand = np.empty((nq, _CAND), dtype=np.int64)
        cand_v = np.empty((nq, _CAND), dtype=np.int64)
        ncand = np.zeros(nq, dtype=np.int64)
        _close_faces(query, slot, *args, cand, cand_v, ncand)

        def one_query(x, buf, bv):
            return _close_faces_of(np.int64(x), np.int64(slot[x]), *args, buf, bv)

        ev, ef = _redo_full_rows(query, one_query, ncand, cand, cand_v)
        extra_v.append(ev)
        extra_f.append(ef)
        _keep_found(cand, cand_v, ncand, cands, cand_vs, ncands)
    if cands:
        cand = np.concatenate(cands)
        cand_v = np.concatenate(cand_vs)
        ncand = np.minimum(np.concatenate(ncands), _CAND)
    else:
        cand = np.zeros((0, _CAND), dtype=np.int64)
        cand_v = np.zeros((0, _CAND), dtype=np.int64)
        ncand = np.zeros(0, dtype=np.int64)
    ev = np.concatenate(extra_v)
    ef = np.concatenate(extra_f)
    n_bad_fan = int(np.count_nonzero(bad_fan))
    n_bad_half = int(np.count_nonzero(bad_half))
    n_close = int(ncand.sum()) + int(ef.size)
    if n_bad_fan or n_bad_half or n_close:
        mark, crossing, tests = _exact_stage(V, F, ptr, ring, fans, nface, bad_fan, bad_half,
                                             cand, cand_v, ncand, ev, ef)
    else:
        mark = np.zeros(F.shape[0], dtype=np.bool_)
        crossing = np.zeros((0, 2), dtype=np.int64)
        tests = 0
    return CrossingReport(mark, crossing, n_bad_fan, n_bad_half, n_close, nq, int(tests))
