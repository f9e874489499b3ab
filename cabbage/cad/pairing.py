"""Quads from pairs of triangles: a quad mesh that never leaves the grown surface.

Every quad is two triangles of the input that share an edge, so its corners are input vertices
and, split along the shared edge, it *is* the input surface.  Pairing is a matching in the dual
graph (faces joined across interior edges):

1. **Candidates.**  Each interior edge proposes the quad of its two triangles.  Quads with a
   corner of more than ``max_angle`` (default 0.9 pi: nearly a triangle, or not convex) are not
   proposed.  The cost of a quad is its largest deviation from a right angle plus the fold
   between its two triangles (radians).
2. **Greedy** matching in order of increasing cost, then **maximum-cardinality augmentation**
   with Edmonds' blossom algorithm (each search limited to ``MAX_VISIT`` faces), which leaves
   only the triangles no matching of the allowed pairs can cover (about 1 % on grown forms,
   nearly all at the rim, where the rim vertices have few triangles).
3. **Rim quads.**  An unmatched triangle away from the rim is moved to the rim along an
   alternating path (the matching is flipped along it).  An unmatched triangle ``(a, b, c)``
   on a rim edge ``ab`` becomes the quad ``(a, m, b, c)`` with a new rim vertex ``m`` near the
   midpoint of ``ab``, pushed out of the triangle (in its plane) by ``RIM_BULGE`` of the edge
   so that its corner is 162 rather than 180 degrees: a patch with a flat corner folds over
   the rim.  The rim then follows the grown rim within ``RIM_BULGE`` edge lengths.
4. **Fallback.**  A triangle still unmatched is split into three quads around its centroid;
   the midpoints this puts on its edges are carried across the neighbouring quads (each such
   quad is split in two, or in four where two carried midpoints cross) until they reach the
   rim or another split triangle.

The kernels are numba-compiled; ``tests/test_cad.py`` checks the blossom augmentation against
an exhaustive search on small graphs and scipy's bipartite matching on bipartite ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from cabbage.mesh.adjacency import edge_table

#: Largest corner angle of a proposed quad (radians).
MAX_ANGLE = 0.9 * np.pi
#: Largest corner angle of a quad on the path that moves a boxed-in triangle to the rim.
WIDE_ANGLE = 0.93 * np.pi
#: Largest fold between the two triangles of a quad (radians): a sharper crease is kept as a
#: quad edge, never put across a quad (a bilinear or Coons patch over it twists).
MAX_FOLD = np.radians(90.0)
#: Faces one augmenting-path search may visit: the paths found are short, and a free triangle
#: a search gives up on is moved to the rim instead.
MAX_VISIT = 4000
#: A rim split's new vertex sits this fraction of the split edge outside its midpoint.
RIM_BULGE = 0.08


@dataclass(frozen=True)
class PairedQuads:
    """A pure quad mesh from paired triangles.

    Attributes
    ----------
    V : (n', 3) float64
        The input vertices, then the rim midpoints added by rim splits, then (fallback only)
        edge midpoints and centres of split quads and triangles.
    Q : (q, 4) int64
        Quads, each wound like the first of its two triangles.
    diagonal : (q, 2) int64
        The shared edge of each quad's two triangles (``-1`` for rim quads and the fallback's).
    normals : (n', 3) float64
        Unit normals of the vertices (any sign): the input surface's (``offset_normals`` of
        the triangles), the split triangle's at a rim quad's new vertex, blended for the
        fallback's.
    rim_splits : int
        Rim edges split to pair a triangle.
    fallback_triangles : int
        Triangles split into three quads by the fallback.
    """

    V: np.ndarray
    Q: np.ndarray
    diagonal: np.ndarray
    normals: np.ndarray
    rim_splits: int
    fallback_triangles: int


@njit(cache=True)
def _angle(p, a, b):  # pragma: no cover - compiled
    # angle at p of the triangle (p, a, b); all (3,) float64
    u = a - p
    v = b - p
    den = np.sqrt((u @ u) * (v @ v))
    if den <= 0.0:
        return np.pi
    return np.arccos(min(1.0, max(-1.0, (u @ v) / den)))


@njit(cache=True)
def _turn(N, d1, d2):  # pragma: no cover - compiled
    # signed angle from d1 to d2 about the unit axis N, both projected onto the plane normal
    # to N; in (-pi, pi]
    p1 = d1 - (d1 @ N) * N
    p2 = d2 - (d2 @ N) * N
    return np.arctan2(np.cross(p1, p2) @ N, p1 @ p2)


@njit(cache=True)
def quad_candidates(V, F, E, EF, EO, N, forbidden, max_angle, max_fold):  # pragma: no cover
    """Cost (e,) and quad (e, 4) proposed by every edge; cost inf where none is proposed.

    V (n, 3), F (m, 3); E, EF, EO from ``edge_table``; N (n, 3) unit vertex normals (any sign);
    forbidden (e,) bool.  The quad of edge ``(u, w)`` with opposite vertices ``o0`` (in
    ``EF[e, 0]``) and ``o1`` runs ``u, o1, w, o0`` when ``EF[e, 0]`` runs ``u -> w`` (its
    winding).  Its corners at ``u`` and ``w`` are measured in the tangent planes there (the
    turn from one edge to the other about the vertex normal, signed by the winding of
    ``EF[e, 0]``), so that a corner which looks convex in space but folds over as seen along
    the normal is refused; no corner may exceed ``max_angle`` and the fold between the two
    triangles may not exceed ``max_fold`` (radians).
    """
    ne = E.shape[0]
    cost = np.full(ne, np.inf)
    quad = np.full((ne, 4), -1, dtype=np.int64)
    half = 0.5 * np.pi
    for e in range(ne):
        f0 = EF[e, 0]
        if EF[e, 1] < 0 or forbidden[e]:
            continue
        u = E[e, 0]
        w = E[e, 1]
        o0 = EO[e, 0]
        o1 = EO[e, 1]
        forward = False
        for k in range(3):
            if F[f0, k] == u and F[f0, (k + 1) % 3] == w:
                forward = True
        if not forward:
            u, w = w, u
        n0 = np.cross(V[w] - V[u], V[o0] - V[u])  # f0 = (u, w, o0)
        n1 = np.cross(V[o1] - V[u], V[w] - V[u])  # f1 = (u, o1, w) in f0's winding
        den = np.sqrt((n0 @ n0) * (n1 @ n1))
        if den <= 0.0:
            continue
        fold = np.arccos(min(1.0, max(-1.0, (n0 @ n1) / den)))
        if fold > max_fold:
            continue
        Nu = N[u] if N[u] @ n0 >= 0.0 else -N[u]
        Nw = N[w] if N[w] @ n0 >= 0.0 else -N[w]
        su = _turn(Nu, V[o1] - V[u], V[w] - V[u]) + _turn(Nu, V[w] - V[u], V[o0] - V[u])
        sw = _turn(Nw, V[o0] - V[w], V[u] - V[w]) + _turn(Nw, V[u] - V[w], V[o1] - V[w])
        a0 = _angle(V[o0], V[u], V[w])
        a1 = _angle(V[o1], V[u], V[w])
        if not (0.0 < su <= max_angle and 0.0 < sw <= max_angle):
            continue
        if a0 > max_angle or a1 > max_angle:
            continue
        c = max(max(abs(su - half), abs(sw - half)), max(abs(a0 - half), abs(a1 - half)))
        cost[e] = c + fold
        quad[e, 0] = u
        quad[e, 1] = o1
        quad[e, 2] = w
        quad[e, 3] = o0
    return cost, quad


@njit(cache=True)
def greedy_matching(order, cost, EF, match):  # pragma: no cover - compiled
    """Match faces across edges in ``order`` (cheapest first) while both are free.

    ``match`` (m,) int64 face mates, -1 where free; updated in place.
    """
    for e in order:
        if not np.isfinite(cost[e]):
            break
        f0 = EF[e, 0]
        f1 = EF[e, 1]
        if match[f0] < 0 and match[f1] < 0:
            match[f0] = f1
            match[f1] = f0


@njit(cache=True)
def _lca(a, b, base, match, parent, mark, stamp):  # pragma: no cover - compiled
    while True:
        a = base[a]
        mark[a] = stamp
        if match[a] < 0:
            break
        a = parent[match[a]]
    while True:
        b = base[b]
        if mark[b] == stamp:
            return b
        b = parent[match[b]]


@njit(cache=True)
def _mark_path(v, b, child, base, match, parent, in_blossom):  # pragma: no cover - compiled
    while base[v] != b:
        in_blossom[base[v]] = True
        in_blossom[base[match[v]]] = True
        parent[v] = child
        child = match[v]
        v = parent[match[v]]


@njit(cache=True)
def blossom_augment(ptr, nbr, match, max_visit=1 << 62):  # pragma: no cover - compiled
    """Augment ``match`` (n,) to a maximum-cardinality matching (Edmonds' blossom algorithm).

    The graph is the CSR ``ptr`` (n+1,), ``nbr``.  One search per free vertex, each from the
    current matching, so a near-maximum start (the greedy matching) costs little.  A search
    that has reached ``max_visit`` vertices without an augmenting path gives up (the default
    never does, and then the matching is maximum).  Returns the number of augmentations.
    """
    n = match.shape[0]
    parent = np.full(n, -1, dtype=np.int64)
    base = np.arange(n)
    used = np.zeros(n, dtype=np.bool_)
    in_blossom = np.zeros(n, dtype=np.bool_)
    mark = np.zeros(n, dtype=np.int64)
    queue = np.empty(n, dtype=np.int64)
    touched = np.empty(n, dtype=np.int64)
    stamp = 0
    found = 0
    for root in range(n):
        if match[root] >= 0 or ptr[root + 1] == ptr[root]:
            continue
        # reset only what the previous search touched
        nt = 0
        used[root] = True
        touched[nt] = root
        nt += 1
        head = 0
        tail = 1
        queue[0] = root
        end = -1
        while head < tail and end < 0 and nt < max_visit:
            v = queue[head]
            head += 1
            for j in range(ptr[v], ptr[v + 1]):
                to = nbr[j]
                if base[v] == base[to] or match[v] == to:
                    continue
                if to == root or (match[to] >= 0 and parent[match[to]] >= 0):
                    stamp += 1
                    cb = _lca(v, to, base, match, parent, mark, stamp)
                    for t in range(nt):
                        in_blossom[touched[t]] = False
                    _mark_path(v, cb, to, base, match, parent, in_blossom)
                    _mark_path(to, cb, v, base, match, parent, in_blossom)
                    for t in range(nt):
                        i = touched[t]
                        if in_blossom[base[i]]:
                            base[i] = cb
                            if not used[i]:
                                used[i] = True
                                queue[tail] = i
                                tail += 1
                elif parent[to] < 0:
                    parent[to] = v
                    touched[nt] = to
                    nt += 1
                    if match[to] < 0:
                        end = to
                        break
                    to2 = match[to]
                    if not used[to2]:
                        used[to2] = True
                        touched[nt] = to2
                        nt += 1
                    queue[tail] = to2
                    tail += 1
        if end >= 0:
            v = end
            while v >= 0:
                pv = parent[v]
                ppv = match[pv]
                match[v] = pv
                match[pv] = v
                v = ppv
            found += 1
        for t in range(nt):
            i = touched[t]
            used[i] = False
            parent[i] = -1
            base[i] = i
            in_blossom[i] = False
    return found


@njit(cache=True)
def move_to_rim(ptr, nbr, match, at_rim, free):  # pragma: no cover - compiled
    """Move each free face in ``free`` to a rim face along an alternating path.

    Breadth-first over ``free -> g (matched) -> match[g]``; on reaching a ``match[g]`` with
    ``at_rim`` the path is flipped (``free`` and ``g`` are matched, ..., the rim face becomes
    free).  Returns the faces made free (-1 where no path was found).
    """
    m = match.shape[0]
    seen = np.zeros(m, dtype=np.int64)
    via = np.full(m, -1, dtype=np.int64)  # even face -> the odd face it was reached through
    prev = np.full(m, -1, dtype=np.int64)  # odd face -> the even face it was reached from
    queue = np.empty(m, dtype=np.int64)
    out = np.full(free.shape[0], -1, dtype=np.int64)
    for s in range(free.shape[0]):
        f = free[s]
        if match[f] >= 0:
            continue
        stamp = s + 1
        seen[f] = stamp
        head = 0
        tail = 1
        queue[0] = f
        end = -1
        while head < tail and end < 0:
            x = queue[head]
            head += 1
            for j in range(ptr[x], ptr[x + 1]):
                g = nbr[j]
                if seen[g] == stamp or match[g] < 0:
                    continue
                h = match[g]
                if seen[h] == stamp:
                    continue
                seen[g] = stamp
                seen[h] = stamp
                prev[g] = x
                via[h] = g
                if at_rim[h]:
                    end = h
                    break
                queue[tail] = h
                tail += 1
        if end < 0:
            continue
        h = end
        match[h] = -1
        while True:
            g = via[h]
            x = prev[g]
            match[g] = x
            match[x] = g
            if x == f:
                break
            h = x
        out[s] = end
    return out


def _dual_csr(EF: np.ndarray, allowed: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """CSR adjacency of faces across the ``allowed`` edges."""
    a, b = EF[allowed, 0], EF[allowed, 1]
    src = np.r_[a, b]
    dst = np.r_[b, a]
    order = np.argsort(src, kind="stable")
    ptr = np.zeros(m + 1, dtype=np.int64)
    np.add.at(ptr, src + 1, 1)
    return np.cumsum(ptr), np.ascontiguousarray(dst[order], dtype=np.int64)


def _rim_quads(
    V: np.ndarray, F: np.ndarray, faces: np.ndarray, E: np.ndarray, EF: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Quads ``(a, m, b, c)`` of rim faces ``(a, b, c)``, ``m`` the midpoint of the rim edge.

    Returns the midpoints (k, 3) (vertex ``n + i`` for face ``faces[i]``) and the quads (k, 4),
    wound like the faces.
    """
    n = V.shape[0]
    first = np.full(F.shape[0], -1, dtype=np.int64)
    boundary = np.flatnonzero(EF[:, 1] < 0)
    first[EF[boundary[::-1], 0]] = boundary[::-1]
    e = first[faces]
    a, b = E[e, 0], E[e, 1]
    rows = F[faces]
    # the corner of a in each face, and whether the face runs a -> b
    ia = np.argmax(rows == a[:, None], axis=1)
    nxt = rows[np.arange(faces.size), (ia + 1) % 3]
    forward = nxt == b
    a, b = np.where(forward, a, b), np.where(forward, b, a)
    c = rows.sum(axis=1) - a - b
    mid = n + np.arange(faces.size)
    # push the midpoint out of the face, in its plane, so that the corner at m is
    # 180 - 2 atan(2 RIM_BULGE) degrees (162) instead of a flat 180
    ab = V[b] - V[a]
    out = np.cross(ab, np.cross(ab, V[c] - V[a]))  # in the plane, normal to ab, away from c
    norm = np.linalg.norm(out, axis=1, keepdims=True)
    out = np.divide(out, norm, out=np.zeros_like(out), where=norm > 0)
    m = 0.5 * (V[a] + V[b]) + RIM_BULGE * np.linalg.norm(ab, axis=1, keepdims=True) * out
    return m, np.stack([a, mid, b, c], axis=1)


def pair_triangles(
    V: np.ndarray, F: np.ndarray, max_angle: float = MAX_ANGLE, max_fold: float = MAX_FOLD
) -> PairedQuads:
    """Pair the triangles of an open manifold mesh into quads (see the module docstring).

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
        A manifold surface with a boundary (any winding; non-orientable is fine).
    max_angle : float
        Largest corner angle of a paired quad (radians).
    max_fold : float
        Largest fold between the two triangles of a paired quad (radians).

    Returns
    -------
    PairedQuads
    """
    from cabbage.cad.offset import offset_normals

    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    n, m = V.shape[0], F.shape[0]
    N = np.ascontiguousarray(offset_normals(V, F)[0])
    et = edge_table(F, n)
    forbidden = np.zeros(et.E.shape[0], dtype=np.bool_)
    cost, quad = quad_candidates(V, F, et.E, et.EF, et.EO, N, forbidden, float(max_angle),
                                 float(max_fold))
    match = np.full(m, -1, dtype=np.int64)
    greedy_matching(np.argsort(cost, kind="stable"), cost, et.EF, match)
    ptr, nbr = _dual_csr(et.EF, np.isfinite(cost), m)
    blossom_augment(ptr, nbr, match, MAX_VISIT)
    at_rim = np.zeros(m, dtype=np.bool_)
    at_rim[et.EF[et.EF[:, 1] < 0, 0]] = True
    free = np.flatnonzero(match < 0)
    inner = free[~at_rim[free]]
    if inner.size:
        move_to_rim(ptr, nbr, match, at_rim, inner)
        free = np.flatnonzero(match < 0)
        inner = free[~at_rim[free]]
    if inner.size:  # a face boxed in by poor pairs: move it through the least poor ones
        wide, wide_quad = quad_candidates(V, F, et.E, et.EF, et.EO, N, forbidden, WIDE_ANGLE,
                                           float(max_fold))
        ptr2, nbr2 = _dual_csr(et.EF, np.isfinite(wide), m)
        move_to_rim(ptr2, nbr2, match, at_rim, inner)
        quad = np.where(np.isfinite(cost)[:, None], quad, wide_quad)
    pair = (et.EF[:, 1] >= 0) & (match[et.EF[:, 0]] == et.EF[:, 1])
    Q = quad[pair]
    diagonal = et.E[pair]
    free = np.flatnonzero(match < 0)
    rim = free[at_rim[free]]
    mids, rim_q = _rim_quads(V, F, rim, et.E, et.EF)
    c = rim_q[:, 3]
    face_n = np.cross(V[rim_q[:, 2]] - V[rim_q[:, 0]], V[c] - V[rim_q[:, 0]])
    face_n /= np.maximum(np.linalg.norm(face_n, axis=1, keepdims=True), 1e-300)
    V = np.concatenate([V, mids])
    N = np.concatenate([N, face_n])
    Q = np.concatenate([Q, rim_q])
    diagonal = np.concatenate([diagonal, np.full((rim.size, 2), -1, dtype=np.int64)])
    left = F[free[~at_rim[free]]]
    if left.shape[0] == 0:
        return PairedQuads(V, Q, diagonal, N, int(rim.size), 0)
    Vq, Qq, diag, Nq = split_with_chords(V, Q, diagonal, left, N)
    return PairedQuads(Vq, Qq, diag, Nq, int(rim.size), int(left.shape[0]))


def split_with_chords(
    V: np.ndarray, Q: np.ndarray, diagonal: np.ndarray, T: np.ndarray, N: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Split triangles ``T`` into three quads each, carrying their edge midpoints across ``Q``.

    An edge is *marked* when it gets a midpoint.  Every edge of ``T`` is marked; then, until
    nothing changes, a quad with one marked edge marks the opposite one, a quad with three or
    with two adjacent marked edges marks all four.  A quad with two opposite marked edges is
    split in two, one with four in four around the midpoint of its diagonal (a point of the
    surface; the corners' mean for a rim quad), a triangle in three around its centroid.

    Returns ``V`` with the new points appended, the quads, their diagonals (``-1`` rows for
    the new quads) and the normals ``N`` (n, 3) with the new points' (normalised blends of
    their corners', signs aligned) appended.
    """

    def blend(idx: np.ndarray) -> np.ndarray:
        ref = N[idx[:, :1]]
        Ni = N[idx]
        Ni = np.where(np.einsum("ijk,ijk->ij", Ni, ref)[..., None] < 0, -Ni, Ni)
        out = Ni.sum(axis=1)
        return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-300)

    n = V.shape[0]
    nq, nt = Q.shape[0], T.shape[0]
    ends = [np.sort(np.stack([Q[:, i], Q[:, (i + 1) % 4]], 1), 1) for i in range(4)]
    ends += [np.sort(np.stack([T[:, i], T[:, (i + 1) % 3]], 1), 1) for i in range(3)]
    keys = np.concatenate(ends) @ np.array([n, 1], dtype=np.int64)
    uk, inv = np.unique(keys, return_inverse=True)
    qe = inv[: 4 * nq].reshape(4, nq).T
    te = inv[4 * nq :].reshape(3, nt).T
    mark = np.zeros(uk.size, dtype=bool)
    mark[te.ravel()] = True
    while True:
        mk = mark[qe]
        c = mk.sum(axis=1)
        new = mk.copy()
        one = c == 1
        new[one] |= np.roll(mk[one], 2, axis=1)
        opposite = (mk[:, 0] & mk[:, 2]) | (mk[:, 1] & mk[:, 3])
        new[(c == 3) | ((c == 2) & ~opposite)] = True
        if np.array_equal(new, mk):
            break
        mark[qe[new]] = True
    E = np.stack([uk // n, uk % n], axis=1)
    mid = np.full(uk.size, -1, dtype=np.int64)
    mid[mark] = n + np.arange(int(mark.sum()))
    parts_v = [V, 0.5 * (V[E[mark, 0]] + V[E[mark, 1]])]
    parts_n = [N, blend(E[mark])]
    nxt = n + int(mark.sum())
    mk = mark[qe]
    c = mk.sum(axis=1)
    keep = c == 0
    parts_q = [Q[keep]]
    parts_d = [diagonal[keep]]
    for s in (0, 1):
        sel = (c == 2) & mk[:, s] & mk[:, s + 2]
        q = np.roll(Q[sel], -s, axis=1)
        e = np.roll(qe[sel], -s, axis=1)
        e0, e2 = mid[e[:, 0]], mid[e[:, 2]]
        parts_q += [np.stack([q[:, 0], e0, e2, q[:, 3]], 1),
                    np.stack([e0, q[:, 1], q[:, 2], e2], 1)]
    four = c == 4
    centre = nxt + np.arange(int(four.sum()))
    nxt += int(four.sum())
    dg = diagonal[four]
    has = (dg[:, 0] >= 0)[:, None]
    parts_v.append(np.where(has, 0.5 * (V[dg[:, 0]] + V[dg[:, 1]]), V[Q[four]].mean(axis=1)))
    parts_n.append(blend(Q[four]))
    q, me = Q[four], mid[qe[four]]
    for i in range(4):
        parts_q.append(np.stack([q[:, i], me[:, i], centre, me[:, (i - 1) % 4]], 1))
    centre = nxt + np.arange(nt)
    parts_v.append(V[T].mean(axis=1))
    parts_n.append(blend(T))
    me = mid[te]
    for i in range(3):
        parts_q.append(np.stack([T[:, i], me[:, i], centre, me[:, (i - 1) % 3]], 1))
    Qn = np.ascontiguousarray(np.concatenate(parts_q), dtype=np.int64)
    diag = np.full((Qn.shape[0], 2), -1, dtype=np.int64)
    kept = int(keep.sum())
    diag[:kept] = np.concatenate(parts_d)
    return np.concatenate(parts_v), Qn, diag, np.concatenate(parts_n)
