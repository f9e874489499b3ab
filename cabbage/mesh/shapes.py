"""The four initial surfaces of the paper: disk, annulus, Möbius band and punctured torus.

Each shape is built in three steps:

1. **Layout.**  Rows of points at roughly equal spacing ``h`` in 3D: concentric rings for the
   disk and the annulus, rows of constant distance from the centre line for the Möbius band
   (the band's double cover, so the half twist is glued, not cut), rings of constant minor angle
   for the torus.  Each row holds a number of points proportional to its length, and
   consecutive rows are stitched into a strip of triangles ("zipper", ordered by the row
   parameter).  Counts per row follow the 3D length, so the layout is already close to
   isotropic where the embedding stretches (the inner side of the torus).  Rows are
   sqrt(3)/2 h apart, so the width of the annulus and of the band is rounded to a whole number
   of rows.
2. **Relaxation** on the analytic surface: edge flips (Delaunay flips, opposite angles summing
   to more than pi, and flips that lift valence-3 boundary vertices), then every interior vertex
   moves toward the area-weighted average of its incident face centroids and is put back on the
   surface.  Boundary vertices stay where the layout put them, evenly spaced in arc length along
   their boundary curves.  The torus is relaxed closed, then a disk of vertices is removed, the
   rim is spread evenly along a circle of the local chart, and the result is relaxed again.
3. **Variation** (only when a seed is given): a smooth random displacement along the vertex
   normals of a few percent of the size (out of plane for the flat shapes) and isotropic noise of
   a few percent of the edge length.

With ``seed=None`` the canonical shape comes out: unit outer radius (disk, annulus), centre
circle of radius 1 (Möbius band, torus), no noise.  A seed draws size, aspect, hole size, twist
(1 or, one time in four, 3 half twists for the band, and the angle of its cross-section),
resolution (within the coarse range) and noise reproducibly.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from cabbage.errors import ParameterError

# cabbage.mesh.adjacency (numba) is imported inside the functions that need it, so that importing
# this module for SHAPES (the command line's argument parser does) stays cheap.

#: The shape kinds ``make_shape`` accepts.
SHAPES: tuple[str, ...] = ("disk", "annulus", "mobius", "punctured-torus")

#: Vertex counts a seeded shape draws from when ``vertices`` is not given (SPEC section 1,
#: stage 3: initial meshes are coarse because the first steps refine them about sevenfold).
COARSE_VERTICES: tuple[int, int] = (100, 300)

#: Allowed range of the ``vertices`` argument, per shape (a torus with a hole needs more).
MIN_VERTICES: dict[str, int] = {"disk": 50, "annulus": 50, "mobius": 50, "punctured-torus": 100}
MAX_VERTICES: int = 200_000

#: A seeded draw is redrawn (up to ``_REDRAWS`` times) unless its worst and mean face quality
#: reach these.
_QUALITY_BAR = (0.62, 0.92)
_REDRAWS = 4

#: Vertex counts of the canonical (``seed=None``) shapes before ``vertices`` is given.
_DEFAULT_VERTICES = {"disk": 127, "annulus": 160, "mobius": 150, "punctured-torus": 200}

_SQ3_2 = np.sqrt(3.0) / 2.0


# --------------------------------------------------------------------------------------------
# public entry point
# --------------------------------------------------------------------------------------------


def make_shape(
    kind: str, seed: int | None = None, vertices: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Build one of the four initial surfaces as a nearly isotropic triangle mesh.

    Parameters
    ----------
    kind : str
        One of ``SHAPES``: ``"disk"`` (Euler characteristic 1, one boundary loop),
        ``"annulus"`` (0, two loops), ``"mobius"`` (0, one loop, non-orientable: the faces are
        glued across the half twist, so their winding cannot be consistent) or
        ``"punctured-torus"`` (-1, one loop, orientable, embedded without self-intersection).
    seed : int or None
        ``None`` gives the canonical shape.  An integer draws a reproducible random variant
        (size, aspect or ellipticity, hole size, number of half twists, resolution within
        ``COARSE_VERTICES``, a smooth out-of-surface perturbation and noise of a few percent of
        the edge length).  The same seed always gives identical arrays.  A draw whose worst
        face quality falls below 0.62 (or mean below 0.92) is redrawn, up to 3 times.
    vertices : int or None
        Approximate vertex count (within about 15 %), between ``MIN_VERTICES[kind]`` and
        ``MAX_VERTICES``.  ``None`` keeps the coarse default (100-300 vertices).

    Returns
    -------
    V : (n, 3) float64
        Vertex positions (model units; the canonical shapes have outer radius 1).
    F : (m, 3) int64
        Triangles; consistently wound for the orientable shapes.

    Raises
    ------
    ParameterError
        Unknown ``kind``, a negative seed or ``vertices`` outside the allowed range.
    """
    if kind not in SHAPES:
        raise ParameterError(f"unknown shape {kind!r}; allowed: {', '.join(SHAPES)}")
    if seed is not None:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ParameterError(f"seed must be a non-negative integer, got {seed!r}")
    if vertices is not None:
        if isinstance(vertices, bool) or not isinstance(vertices, (int, np.integer)):
            raise ParameterError(f"vertices must be an integer, got {vertices!r}")
        if not MIN_VERTICES[kind] <= vertices <= MAX_VERTICES:
            raise ParameterError(
                f"vertices must be between {MIN_VERTICES[kind]} and {MAX_VERTICES} for the "
                f"{kind} shape, got {vertices}"
            )
    if seed is None:
        V, F, _ = _BUILDERS[kind](_DEFAULT_VERTICES[kind] if vertices is None else vertices, None)
    else:
        # Rejection sampling: a draw whose mesh misses the quality bar is redrawn from the next
        # stream (rare: about 1 in 75 punctured tori); the last draw is kept whatever it gives.
        for attempt in range(_REDRAWS):
            key = [int(seed), SHAPES.index(kind)] + ([attempt] if attempt else [])
            V, F = _draw(kind, np.random.default_rng(key), vertices)
            q = _tri_quality(V[F[:, 0]], V[F[:, 1]], V[F[:, 2]])
            if q.min() >= _QUALITY_BAR[0] and q.mean() >= _QUALITY_BAR[1]:
                break
    return np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64)


def _draw(kind, rng, vertices):
    """One random variant: resolution, shape parameters (inside the builder), perturbation."""
    if vertices is None:
        # a 5 % margin keeps the built count (which follows the layout) inside the range
        lo, hi = round(1.05 * COARSE_VERTICES[0]), round(0.95 * COARSE_VERTICES[1])
        target = int(rng.integers(lo, hi))
    else:
        target = int(vertices)
        rng.integers(0, 2)  # keep the draws below independent of how the count was set
    V, F, scale = _BUILDERS[kind](target, rng)
    return _perturb(V, F, rng, scale), F


# --------------------------------------------------------------------------------------------
# layout helpers
# --------------------------------------------------------------------------------------------


def _zip_rows(a_ids, a_t, b_ids, b_t, period):
    """Triangles of the closed strip between two closed rows of points.

    ``a_t``, ``b_t`` are increasing row parameters in ``[0, period)``.  Each triangle has the
    ``a`` row traversed forwards and the ``b`` row backwards, so strips stacked in the same
    direction are wound consistently.
    """
    na, nb = len(a_ids), len(b_ids)
    # start the b row at the point nearest (in parameter) to a_t[0]
    off = np.mod(b_t - a_t[0] + 0.5 * period, period) - 0.5 * period
    j0 = int(np.argmin(np.abs(off)))
    order = (j0 + np.arange(nb + 1)) % nb
    bt = a_t[0] + off[order]
    bt[1:] = a_t[0] + off[j0] + np.mod(b_t[order[1:]] - b_t[j0], period)
    bt[-1] = bt[0] + period
    at = np.append(a_t, a_t[0] + period)
    tris = []
    i = j = 0
    while i < na or j < nb:
        advance_a = j == nb or (i < na and abs(at[i + 1] - bt[j]) <= abs(bt[j + 1] - at[i]))
        if advance_a:
            tris.append((a_ids[i % na], a_ids[(i + 1) % na], b_ids[order[j]]))
            i += 1
        else:
            tris.append((a_ids[i % na], b_ids[order[j + 1]], b_ids[order[j]]))
            j += 1
    return tris


def _equal_arclength(curve: Callable[[np.ndarray], np.ndarray], t0, t1, n, phase, fine=4096):
    """Parameters of ``n`` points equally spaced in 3D arc length along ``curve`` on [t0, t1).

    ``phase`` in [0, 1) shifts the points by that fraction of the spacing.
    """
    t = np.linspace(t0, t1, fine + 1)
    P = curve(t)
    seg = np.linalg.norm(np.diff(P, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    target = (np.arange(n) + phase) * s[-1] / n
    return np.interp(target, s, t), s[-1]


def _curve_length(curve, t0, t1, fine=4096):
    P = curve(np.linspace(t0, t1, fine + 1))
    return float(np.linalg.norm(np.diff(P, axis=0), axis=1).sum())


def _ellipse_perimeter(a, b):
    # Ramanujan's second approximation, relative error below 1e-9 for the aspects used here
    hh = ((a - b) / (a + b)) ** 2
    return np.pi * (a + b) * (1 + 3 * hh / (10 + np.sqrt(4 - 3 * hh)))


def _solve_spacing(count: Callable[[float], float], target: int, h_lo: float, h_hi: float):
    """Spacing ``h`` whose layout count is closest to ``target`` (count decreases with h)."""
    for _ in range(40):
        h = np.sqrt(h_lo * h_hi)
        if count(h) > target:
            h_lo = h
        else:
            h_hi = h
    return np.sqrt(h_lo * h_hi)


# --------------------------------------------------------------------------------------------
# relaxation on an analytic surface
# --------------------------------------------------------------------------------------------


def _face_normals(V, F):
    return np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])


def _tri_quality(P0, P1, P2):
    """Face quality 2 r_in / r_circ of the triangles (P0, P1, P2), each (k, 3)."""
    a = np.linalg.norm(P1 - P2, axis=-1)
    b = np.linalg.norm(P2 - P0, axis=-1)
    c = np.linalg.norm(P0 - P1, axis=-1)
    return (b + c - a) * (c + a - b) * (a + b - c) / np.maximum(a * b * c, 1e-300)


def _flip_pass(V, F, is_boundary):
    """One pass of edge flips on independent edges; edits ``F`` in place, returns the count.

    Two kinds of flip, both refused when they would fold the pair of faces, create an existing
    edge, or leave any vertex of the edge below valence 4:

    * Delaunay flips: the two angles opposite the edge sum to more than pi;
    * rim fixes: the edge is opposite a boundary vertex of valence 3 (a "flap" whose two faces
      have to share its large rim angle); flipping raises it to 4, accepted when the worse of
      the two new faces has quality at least 0.4 (or no worse than before); the smoothing
      that follows evens the faces out.
    """
    from cabbage.mesh.adjacency import edge_table

    n = V.shape[0]
    E, EF, EO, _ = edge_table(F, n)
    inner = np.nonzero(EF[:, 1] >= 0)[0]
    if inner.size == 0:
        return 0
    a, b = E[inner, 0], E[inner, 1]
    c, d = EO[inner, 0], EO[inner, 1]

    def cot(p, q, r):  # cotangent of the angle at p in triangle p, q, r
        u = V[q] - V[p]
        w = V[r] - V[p]
        return np.einsum("ij,ij->i", u, w) / np.maximum(
            np.linalg.norm(np.cross(u, w), axis=1), 1e-300
        )

    valence = np.bincount(E.ravel(), minlength=n)
    flap = is_boundary & (valence == 3)
    # the opposite angles sum to more than pi exactly when their cotangents sum below zero
    excess = -(cot(c, a, b) + cot(d, a, b))
    rim_fix = flap[c] | flap[d]
    cand = np.nonzero((excess > 1e-9) | rim_fix)[0]
    if cand.size == 0:
        return 0
    cand = cand[np.lexsort((-excess[cand], ~rim_fix[cand]))]
    ca, cb, cc, cd = V[a[cand]], V[b[cand]], V[c[cand]], V[d[cand]]
    q_old = np.zeros(inner.size)
    q_new = np.zeros(inner.size)
    q_old[cand] = np.minimum(_tri_quality(ca, cb, cc), _tri_quality(ca, cb, cd))
    q_new[cand] = np.minimum(_tri_quality(cc, cd, ca), _tri_quality(cc, cd, cb))
    existing = set((E[:, 0] * n + E[:, 1]).tolist())
    used = np.zeros(F.shape[0], dtype=bool)
    flips = 0
    for k in cand.tolist():
        e = inner[k]
        f0, f1 = EF[e]
        if used[f0] or used[f1]:
            continue
        if excess[k] <= 1e-9 and q_new[k] < min(q_old[k], 0.4):
            continue
        va, vb, vc, vd = int(a[k]), int(b[k]), int(c[k]), int(d[k])
        if valence[va] <= 4 or valence[vb] <= 4:
            continue
        key = min(vc, vd) * n + max(vc, vd)
        if key in existing:
            continue
        face = F[f0]
        r = int(np.nonzero(face == vc)[0][0])
        p, q = int(face[(r + 1) % 3]), int(face[(r + 2) % 3])  # f0 = (p, q, c) cyclically
        n_old = np.cross(V[q] - V[p], V[vc] - V[p])
        n0 = np.cross(V[vd] - V[p], V[vc] - V[p])
        n1 = np.cross(V[q] - V[vd], V[vc] - V[vd])
        if n0 @ n_old <= 0 or n1 @ n_old <= 0:
            continue
        F[f0] = (p, vd, vc)  # both keep the winding of f0
        F[f1] = (vd, q, vc)
        used[f0] = used[f1] = True
        valence[va] -= 1
        valence[vb] -= 1
        valence[vc] += 1
        valence[vd] += 1
        existing.discard(min(va, vb) * n + max(va, vb))
        existing.add(key)
        flips += 1
    return flips


def _relax(V, F, project, iterations=12, step=0.8):
    """Flip and smooth ``(V, F)`` on an analytic surface; returns new ``(V, F)``.

    Interior vertices move ``step`` of the way to the area-weighted mean of their incident face
    centroids and are put back on the surface by ``project(P)``.  Boundary vertices stay where
    the layout put them (evenly spaced along their boundary curves).  Flip passes run in the
    first three iterations, then every third one (connectivity settles early), and at the end.
    """
    from cabbage.mesh.adjacency import boundary_vertex_mask, edge_table

    V = V.copy()
    F = F.copy()
    n = V.shape[0]
    E, EF, _, _ = edge_table(F, n)
    is_boundary = boundary_vertex_mask(E, EF, n)
    interior = ~is_boundary
    for it in range(iterations):
        if it < 3 or it % 3 == 0:
            for _ in range(3):
                if _flip_pass(V, F, is_boundary) == 0:
                    break
        area = 0.5 * np.linalg.norm(_face_normals(V, F), axis=1)
        cen = V[F].mean(axis=1)
        w = np.bincount(F.ravel(), weights=np.repeat(area, 3), minlength=n)
        target = np.empty_like(V)
        for k in range(3):
            target[:, k] = np.bincount(
                F.ravel(), weights=np.repeat(area * cen[:, k], 3), minlength=n
            )
        target /= np.maximum(w, 1e-300)[:, None]
        V[interior] = project(V[interior] + step * (target[interior] - V[interior]))
    for _ in range(3):
        if _flip_pass(V, F, is_boundary) == 0:
            break
    return V, F


# --------------------------------------------------------------------------------------------
# disk and annulus (flat, elliptic boundaries)
# --------------------------------------------------------------------------------------------


def _rotate_z(V, angle):
    c, s = np.cos(angle), np.sin(angle)
    out = V.copy()
    out[:, 0] = c * V[:, 0] - s * V[:, 1]
    out[:, 1] = s * V[:, 0] + c * V[:, 1]
    return out


def _ellipse_points(A, B, n, phase):
    def curve(t):
        return np.stack([A * np.cos(t), B * np.sin(t), np.zeros_like(t)], axis=1)

    t, _ = _equal_arclength(curve, 0.0, 2 * np.pi, n, phase)
    return curve(t), t


def _onto_plane(P):
    out = P.copy()
    out[:, 2] = 0.0
    return out


def _build_disk(target, rng):
    if rng is None:
        R, aspect, turn = 1.0, 1.0, 0.0
    else:
        R = float(np.exp(rng.uniform(np.log(0.7), np.log(1.5))))
        aspect = float(rng.uniform(1.0, 1.3))
        turn = float(rng.uniform(0.0, np.pi))
    A, B = R * np.sqrt(aspect), R / np.sqrt(aspect)
    stretch = _ellipse_perimeter(A, B) / (2 * np.pi * R)  # >= 1: extra points on an ellipse

    # ring k (k = 1..K) of radius k R / K holds about c k points; c = 6 is the hexagonal
    # disk (127 vertices for K = 6).  K is chosen so that the c matching the target is nearest 6.
    def ring_counts(K, c):
        return [max(5, round(c * k * stretch)) for k in range(1, K + 1)]

    K = min(range(1, 400), key=lambda K: abs(np.log(2 * (target - 1) / (K * (K + 1)) / 6)))
    c = 2 * (target - 1) / (K * (K + 1) * stretch)
    counts = ring_counts(K, c)
    pts = [np.zeros((1, 3))]
    tris = []
    prev_ids, prev_t = np.array([0]), None
    nxt = 1
    for k, cnt in enumerate(counts, start=1):
        P, t = _ellipse_points(A * k / K, B * k / K, cnt, 0.5 * (k % 2))
        ids = np.arange(nxt, nxt + cnt)
        nxt += cnt
        pts.append(P)
        if k == 1:
            tris += [(0, ids[(i + 1) % cnt], ids[i]) for i in range(cnt)]
        else:
            tris += _zip_rows(prev_ids, prev_t, ids, t, 2 * np.pi)
        prev_ids, prev_t = ids, t
    V = np.concatenate(pts)
    F = np.array(tris, dtype=np.int64)
    V, F = _relax(V, F, _onto_plane)
    return _rotate_z(V, turn), F, R


def _build_annulus(target, rng):
    if rng is None:
        R, aspect, ratio, turn = 1.0, 1.0, 0.5, 0.0
    else:
        R = float(np.exp(rng.uniform(np.log(0.7), np.log(1.5))))
        aspect = float(rng.uniform(1.0, 1.2))
        ratio = float(rng.uniform(0.3, 0.6))
        turn = float(rng.uniform(0.0, np.pi))
    A, B = R * np.sqrt(aspect), R / np.sqrt(aspect)
    gap_wanted = (1.0 - ratio) * min(A, B)

    # K + 1 rings a row spacing sqrt(3)/2 h apart; the width of the ring (and so the hole size)
    # is adjusted to the K whose width comes nearest the wanted one.
    def layout(h, K):
        gap = K * _SQ3_2 * h
        t = np.arange(K + 1) / K
        a = np.maximum(A - gap * (1 - t), 1e-9)
        b = np.maximum(B - gap * (1 - t), 1e-9)
        return gap, a, b, np.maximum(6, np.round(_ellipse_perimeter(a, b) / h)).astype(int)

    # only the few K near the one an area estimate suggests are tried
    h0 = np.sqrt(np.pi * (A * B - (A - gap_wanted) * (B - gap_wanted)) / (_SQ3_2 * target))
    K0 = max(1, round(gap_wanted / (_SQ3_2 * h0)))
    best = None
    for K in range(max(1, K0 - 3), K0 + 4):
        h = _solve_spacing(lambda h, K=K: layout(h, K)[3].sum(), target, 1e-4 * R, 2.0 * R)
        gap = layout(h, K)[0]
        if min(A, B) - gap < max(0.2 * min(A, B), 1.5 * h):
            break
        score = abs(np.log(gap / gap_wanted))
        if best is None or score < best[0]:
            best = (score, h, K)
    if best is None:  # too coarse for a hole of the wanted size: the narrowest ring
        K = 1
        best = (0.0, _solve_spacing(lambda h: layout(h, 1)[3].sum(), target, 1e-4 * R, 2 * R), 1)
    _, h, K = best
    _, ax_a, ax_b, ring_counts = layout(h, K)
    rings = list(zip(ax_a.tolist(), ax_b.tolist(), ring_counts.tolist(), strict=True))
    pts, tris = [], []
    prev_ids = prev_t = None
    nxt = 0
    for k, (a, b, cnt) in enumerate(rings):
        P, t = _ellipse_points(a, b, cnt, 0.5 * (k % 2))
        ids = np.arange(nxt, nxt + cnt)
        nxt += cnt
        pts.append(P)
        if prev_ids is not None:
            tris += _zip_rows(prev_ids, prev_t, ids, t, 2 * np.pi)
        prev_ids, prev_t = ids, t
    V = np.concatenate(pts)
    F = np.array(tris, dtype=np.int64)

    V, F = _relax(V, F, _onto_plane)
    return _rotate_z(V, turn), F, R


# --------------------------------------------------------------------------------------------
# Möbius band
# --------------------------------------------------------------------------------------------


def _build_mobius(target, rng):
    # X(u, w) = C(u) + w D(u), C the centre circle of radius R, D a unit vector in the plane
    # spanned by the radial direction and z that turns by k/2 * u (k odd: k half twists).
    # The band is the annulus u in [0, 4 pi), w in [-W, W] divided by (u, w) ~ (u + 2 pi, -w);
    # the rows |w| = s > 0 are loops of parameter length 4 pi, the centre line w = 0 has 2 pi.
    if rng is None:
        R, half, twists, phase = 1.0, 0.35, 1, 0.0
    else:
        R = float(np.exp(rng.uniform(np.log(0.7), np.log(1.5))))
        half = float(rng.uniform(0.25, 0.45))
        twists = 3 if rng.uniform() < 0.25 else 1
        phase = float(rng.uniform(0.0, 2 * np.pi))
    W_wanted = half * R

    def X(u, w):
        th = 0.5 * twists * u + phase
        radial = R + w * np.cos(th)
        return np.stack([radial * np.cos(u), radial * np.sin(u), w * np.sin(th)], axis=-1)

    def loop(s):  # the double loop |w| = s, parameter phi in [0, 4 pi)
        def curve(phi):
            sign = np.where(np.mod(phi, 4 * np.pi) < 2 * np.pi, 1.0, -1.0)
            return X(np.mod(phi, 2 * np.pi), sign * s)

        return curve

    # rows |w| = s_k, k = 0..K, a spacing sqrt(3)/2 h apart; the band's width is adjusted to the
    # K whose width comes nearest the wanted one.
    s_grid = np.linspace(0.0, 0.55 * R, 45)
    L_grid = np.array([_curve_length(loop(s), 0, 4 * np.pi, 1024) for s in s_grid])

    def layout(h, K):
        W = K * _SQ3_2 * h
        s = W * np.arange(1, K + 1) / K
        counts = np.maximum(8, np.round(np.interp(s, s_grid, L_grid) / h)).astype(int)
        return W, [(0.0, max(4, round(2 * np.pi * R / h)))] + list(
            zip(s.tolist(), counts.tolist(), strict=True)
        )

    # only the few K near the one an area estimate suggests are tried
    h0 = np.sqrt(4 * np.pi * R * W_wanted / (_SQ3_2 * target))
    K0 = max(1, round(W_wanted / (_SQ3_2 * h0)))
    best = None
    for K in range(max(1, K0 - 3), K0 + 4):
        h = _solve_spacing(
            lambda h, K=K: sum(c for _, c in layout(h, K)[1]), target, 1e-4 * R, 2.0 * R
        )
        W = layout(h, K)[0]
        if W > 0.5 * R and best is not None:
            break
        score = abs(np.log(W / W_wanted))
        if best is None or score < best[0]:
            best = (score, h, K)
    _, h, K = best
    W, rows = layout(h, K)
    pts, tris = [], []
    nxt = 0
    n0 = rows[0][1]
    u0 = 2 * np.pi * np.arange(n0) / n0
    pts.append(X(u0, 0.0))
    centre = np.arange(n0)
    nxt = n0
    prev_ids = np.concatenate([centre, centre])  # the centre line, traversed twice
    prev_t = np.concatenate([u0, u0 + 2 * np.pi])
    for k, (s, cnt) in enumerate(rows[1:], start=1):
        phi, _ = _equal_arclength(loop(s), 0.0, 4 * np.pi, cnt, 0.5 * (k % 2))
        pts.append(loop(s)(phi))
        ids = np.arange(nxt, nxt + cnt)
        nxt += cnt
        tris += _zip_rows(prev_ids, prev_t, ids, phi, 4 * np.pi)
        prev_ids, prev_t = ids, phi
    V = np.concatenate(pts)
    F = np.array(tris, dtype=np.int64)

    def param(P):
        u = np.arctan2(P[:, 1], P[:, 0])
        th = 0.5 * twists * u + phase
        D = np.stack([np.cos(th) * np.cos(u), np.cos(th) * np.sin(u), np.sin(th)], axis=1)
        Cu = np.stack([R * np.cos(u), R * np.sin(u), np.zeros_like(u)], axis=1)
        return u, np.einsum("ij,ij->i", P - Cu, D)

    def onto_band(P):
        u, w = param(P)
        return X(u, np.clip(w, -W, W))

    V, F = _relax(V, F, onto_band)
    return V, F, W


# --------------------------------------------------------------------------------------------
# punctured torus
# --------------------------------------------------------------------------------------------


def _build_punctured_torus(target, rng):
    # X(u, v) = ((R + r cos v) cos u, (R + r cos v) sin u, r sin v).  The hole is a disk in the
    # local chart about (u_hole, v_hole) with coordinates x = (R + r cos v_mid) du, y = r dv
    # (v_mid the mean of v and v_hole), which measures lengths on the surface to first order.
    if rng is None:
        R, tube, hole, v_hole, u_hole = 1.0, 0.42, 0.8, 0.5 * np.pi, 0.0
    else:
        R = float(np.exp(rng.uniform(np.log(0.7), np.log(1.5))))
        tube = float(rng.uniform(0.35, 0.5))
        hole = float(rng.uniform(0.6, 1.0))
        v_hole = float(rng.uniform(0.0, 2 * np.pi))
        u_hole = float(rng.uniform(0.0, 2 * np.pi))
    r = tube * R

    def hole_radius(h):  # radius of the removed disk: at least 1.3 edges, at most 1.1 r
        return min(max(hole * r, 1.3 * h), 1.1 * r)

    def X(u, v):
        return np.stack(
            [(R + r * np.cos(v)) * np.cos(u), (R + r * np.cos(v)) * np.sin(u), r * np.sin(v)],
            axis=-1,
        )

    def uv(P):
        return np.arctan2(P[:, 1], P[:, 0]), np.arctan2(P[:, 2], np.hypot(P[:, 0], P[:, 1]) - R)

    def chart(P):  # local coordinates (x, y) about the hole centre
        u, v = uv(P)
        du = np.angle(np.exp(1j * (u - u_hole)))
        dv = np.angle(np.exp(1j * (v - v_hole)))
        return du * (R + r * np.cos(v_hole + 0.5 * dv)), dv * r

    def layout(h):
        K = max(4, round(2 * np.pi * r / (_SQ3_2 * h)))
        v = 2 * np.pi * np.arange(K) / K
        return v, [max(6, round(2 * np.pi * (R + r * np.cos(vk)) / h)) for vk in v]

    def count(h):  # closed torus minus the vertices expected inside the hole
        return sum(layout(h)[1]) - np.pi * hole_radius(h) ** 2 / (_SQ3_2 * h * h)

    def onto_torus(P):
        return X(*uv(P))

    def closed_then_cut(h):
        vrows, counts = layout(h)
        pts, rows_ids, rows_t = [], [], []
        nxt = 0
        for k, (vk, cnt) in enumerate(zip(vrows, counts, strict=True)):
            u = 2 * np.pi * (np.arange(cnt) + 0.5 * (k % 2)) / cnt
            pts.append(X(u, np.full(cnt, vk)))
            rows_ids.append(np.arange(nxt, nxt + cnt))
            rows_t.append(u)
            nxt += cnt
        tris = []
        K = len(vrows)
        for k in range(K):
            k2 = (k + 1) % K
            tris += _zip_rows(rows_ids[k], rows_t[k], rows_ids[k2], rows_t[k2], 2 * np.pi)
        V, F = _relax(np.concatenate(pts), np.array(tris, dtype=np.int64), onto_torus, iterations=8)
        x, y = chart(V)
        return _cut_hole(V, F, np.hypot(x, y) < hole_radius(h))

    h = _solve_spacing(count, target, 1e-3 * R, 2.0 * R)
    V, F = closed_then_cut(h)
    if abs(V.shape[0] / target - 1.0) > 0.03:  # the hole took more or less than estimated
        V, F = closed_then_cut(h * np.sqrt(V.shape[0] / target))
    rim = _boundary_loop(F, V.shape[0])
    x, y = chart(V[rim])
    radius = float(np.median(np.hypot(x, y)))

    def rim_point(theta):  # the rim circle of the chart, mapped onto the torus
        dv = radius * np.sin(theta) / r
        du = radius * np.cos(theta) / (R + r * np.cos(v_hole + 0.5 * dv))
        return X(u_hole + du, v_hole + dv)

    # spread the rim evenly in 3D arc length, keeping the loop order and its mean position
    theta = np.unwrap(np.arctan2(y, x))
    sense = 1.0 if theta[-1] > theta[0] else -1.0
    grid = np.linspace(0.0, 2 * np.pi, 1025)
    arc = np.concatenate(
        [[0.0], np.cumsum(np.linalg.norm(np.diff(rim_point(grid), axis=0), axis=1))]
    )
    s_now = np.interp(np.mod(theta, 2 * np.pi), grid, arc) / arc[-1]  # in [0, 1)
    steps = sense * np.arange(rim.size) / rim.size
    s0 = np.angle(np.exp(2j * np.pi * (s_now - steps)).mean()) / (2 * np.pi)
    V[rim] = rim_point(np.interp(np.mod(s0 + steps, 1.0) * arc[-1], arc, grid))
    V, F = _relax(V, F, onto_torus, iterations=16)
    return V, F, r


def _boundary_loop(F, n):
    """The vertices of the (single) boundary loop of ``F``, in order along the loop."""
    from cabbage.mesh.adjacency import boundary_neighbours, edge_table

    E, EF, _, _ = edge_table(F, n)
    bn = boundary_neighbours(E, EF, n)
    start = int(np.nonzero(bn[:, 0] >= 0)[0][0])
    loop = [start, int(bn[start, 0])]
    while True:
        a, b = bn[loop[-1]]
        nxt = int(a) if a != loop[-2] else int(b)
        if nxt == start:
            break
        loop.append(nxt)
    return np.array(loop, dtype=np.int64)


def _cut_hole(V, F, gone):
    """Remove the vertices flagged in ``gone`` and tidy the rim into one simple loop.

    Ears (rim vertices left in a single face) and pinched rim vertices go as well, repeatedly.
    """
    from cabbage.mesh.adjacency import edge_table

    n = V.shape[0]
    gone = gone.copy()
    while True:
        keep_face = ~gone[F].any(axis=1)
        Fk = F[keep_face]
        E, EF, _, _ = edge_table(Fk, n)
        rim = EF[:, 1] < 0
        rim_deg = np.bincount(E[rim].ravel(), minlength=n)
        face_deg = np.bincount(Fk.ravel(), minlength=n)
        # ears (a rim vertex in one face) and pinched vertices (more than one rim fan) go too
        bad = ((rim_deg > 0) & (face_deg <= 1)) | (rim_deg > 2)
        if not bad.any():
            break
        gone |= bad
    used = np.zeros(n, dtype=bool)
    used[Fk.ravel()] = True
    new_index = np.cumsum(used) - 1
    return V[used], new_index[Fk]


# --------------------------------------------------------------------------------------------
# random variation
# --------------------------------------------------------------------------------------------


def _perturb(V, F, rng, scale):
    """Smooth random displacement along the normals plus a little isotropic noise.

    ``scale`` is the shape's size (radius, band half-width or tube radius): the smooth part has
    an amplitude of 3 % of it and a wavelength of about twice it; the noise is 2 % of the mean
    edge length.  Only the normal component of the smooth field is used, so its sign is
    immaterial and the same code serves the Möbius band.
    """
    from cabbage.mesh.adjacency import csr_vertex_faces, edge_table, vertex_normals

    n = V.shape[0]
    fptr, fidx = csr_vertex_faces(F, n)
    N = vertex_normals(V, F, fptr, fidx)
    disp = np.zeros_like(V)
    for _ in range(3):
        k = rng.normal(size=3)
        k *= (np.pi / scale) / np.linalg.norm(k)
        amp = rng.normal(size=3)
        amp *= 0.03 * scale / (np.sqrt(3.0) * np.linalg.norm(amp))
        disp += np.sin(V @ k + rng.uniform(0, 2 * np.pi))[:, None] * amp
    V = V + np.einsum("ij,ij->i", disp, N)[:, None] * N
    E = edge_table(F, n).E
    h = float(np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1).mean())
    return V + 0.02 * h * rng.normal(size=V.shape)


_BUILDERS = {
    "disk": _build_disk,
    "annulus": _build_annulus,
    "mobius": _build_mobius,
    "punctured-torus": _build_punctured_torus,
}
