"""Exact self-intersection detection against an exact rational reference and pymeshlab."""

from __future__ import annotations

import itertools
from fractions import Fraction

import numpy as np
import pytest
from _meshes import grid

from cabbage.errors import MeshError
from cabbage.intersect import (
    any_self_intersection,
    count_self_intersections,
    degenerate_faces,
    faces_cross,
    orient2d_sign,
    orient3d_sign,
    self_intersecting_faces,
    self_intersecting_pairs,
)

# ---------------------------------------------------------------------------------------------
# Slow, obvious reference in exact rational arithmetic.  It constructs the geometry (the chords
# the planes cut from the triangles, the clipped overlap polygon) rather than reasoning with
# orientation signs, so it is independent of the predicate logic under test.
# ---------------------------------------------------------------------------------------------


def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _rational(T):
    return [tuple(Fraction(float(x)) for x in p) for p in T]


def _chord(T, n, a):
    """Endpoints (as points) of the intersection of triangle T with plane n.(x - a) = 0."""
    d = [_dot(n, _sub(p, a)) for p in T]
    pts = []
    for i in range(3):
        p, q = T[i], T[(i + 1) % 3]
        dp, dq = d[i], d[(i + 1) % 3]
        if dp == 0:
            pts.append(p)
        if dp * dq < 0:
            t = dp / (dp - dq)
            pts.append(tuple(p[k] + t * (q[k] - p[k]) for k in range(3)))
    return pts


def _clip(poly, a, b, sign):
    """Keep the part of 2D polygon ``poly`` on the closed side ``sign`` of line a->b."""

    def side(p):
        return ((b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])) * sign

    out = []
    for i in range(len(poly)):
        p, q = poly[i], poly[(i + 1) % len(poly)]
        sp, sq = side(p), side(q)
        if sp >= 0:
            out.append(p)
        if sp * sq < 0:
            t = sp / (sp - sq)
            out.append((p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))
    return out


def _area2(poly):
    return sum(
        poly[i][0] * poly[(i + 1) % len(poly)][1] - poly[(i + 1) % len(poly)][0] * poly[i][1]
        for i in range(len(poly))
    )


def reference_cross(T1, T2) -> bool:
    """Do the relative interiors of triangles T1, T2 ((3, 3) float arrays) share a point?"""
    T1, T2 = _rational(T1), _rational(T2)
    n1 = _cross(_sub(T1[1], T1[0]), _sub(T1[2], T1[0]))
    n2 = _cross(_sub(T2[1], T2[0]), _sub(T2[2], T2[0]))
    if n1 == (0, 0, 0) or n2 == (0, 0, 0):
        return False  # degenerate faces are never counted
    d1 = [_dot(n2, _sub(p, T2[0])) for p in T1]
    if all(x == 0 for x in d1):
        # coplanar: positive-area overlap, by clipping T2 against T1 in a projection
        k = next(i for i in range(3) if n1[i] != 0)
        i, j = (k + 1) % 3, (k + 2) % 3
        P1 = [(p[i], p[j]) for p in T1]
        poly = [(p[i], p[j]) for p in T2]
        s = 1 if _area2(P1) > 0 else -1
        for e in range(3):
            poly = _clip(poly, P1[e], P1[(e + 1) % 3], s)
            if not poly:
                return False
        return _area2(poly) != 0
    if not (any(x > 0 for x in d1) and any(x < 0 for x in d1)):
        return False
    d2 = [_dot(n1, _sub(p, T1[0])) for p in T2]
    if not (any(x > 0 for x in d2) and any(x < 0 for x in d2)):
        return False
    direction = _cross(n1, n2)
    c1 = [_dot(direction, p) for p in _chord(T1, n2, T2[0])]
    c2 = [_dot(direction, p) for p in _chord(T2, n1, T1[0])]
    return max(min(c1), min(c2)) < min(max(c1), max(c2))


def reference_pairs(V, F) -> set[tuple[int, int]]:
    return {
        (f, g)
        for f, g in itertools.combinations(range(len(F)), 2)
        if reference_cross(V[F[f]], V[F[g]])
    }


def _pairs(V, F) -> set[tuple[int, int]]:
    return {tuple(p) for p in self_intersecting_pairs(V, F).tolist()}


# ---------------------------------------------------------------------------------------------
# Exact predicates
# ---------------------------------------------------------------------------------------------


def _sign(x) -> int:
    return (x > 0) - (x < 0)


def test_orient3d_exact_on_nearly_coplanar_points():
    # Points computed in floating point on a tilted plane: the float determinant is noise,
    # the exact sign is decided by the rounding; compare with rational arithmetic.
    rng = np.random.default_rng(1)
    u = np.array([0.3, 0.7, 0.11])
    v = np.array([-0.45, 0.2, 0.9])
    o = np.array([0.1, 0.2, 0.3])
    zeros = 0
    for _ in range(400):
        st = rng.uniform(-3, 3, (4, 2))
        P = o + st[:, :1] * u + st[:, 1:] * v
        if rng.random() < 0.3:
            P = np.round(P * 8) / 8  # many exact zeros too
        Q = _rational(P)
        exact = _sign(_dot(_cross(_sub(Q[1], Q[0]), _sub(Q[2], Q[0])), _sub(Q[3], Q[0])))
        zeros += exact == 0
        assert orient3d_sign(*P.ravel()) == exact
    assert zeros > 0


def test_orient2d_exact_on_nearly_collinear_points():
    rng = np.random.default_rng(2)
    for _ in range(400):
        t = rng.uniform(-5, 5, 3)
        P = np.stack([0.1 + 0.3 * t, 0.7 - 1.1 * t], axis=1)
        Q = _rational(np.c_[P, np.zeros(3)])
        exact = _sign(
            (Q[1][0] - Q[0][0]) * (Q[2][1] - Q[0][1]) - (Q[1][1] - Q[0][1]) * (Q[2][0] - Q[0][0])
        )
        assert orient2d_sign(*P.ravel()) == exact


# ---------------------------------------------------------------------------------------------
# Pair test against the reference on degenerate-rich random configurations
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["lattice3d", "lattice2d", "tilted", "shared"])
def test_pair_test_matches_rational_reference(mode):
    rng = np.random.default_rng({"lattice3d": 3, "lattice2d": 4, "tilted": 5, "shared": 6}[mode])
    k = 1500
    Vs, Fs = [], []
    for t in range(k):
        if mode == "lattice3d":  # small integer lattice: coplanarity, touching, sharing
            P = rng.integers(0, 3, (6, 3)).astype(float)
        elif mode == "lattice2d":  # everything coplanar
            P = np.c_[rng.integers(0, 4, (6, 2)), np.zeros(6)].astype(float)
        elif mode == "tilted":  # coplanar in exact arithmetic only up to rounding
            st = rng.integers(0, 4, (6, 2)).astype(float)
            P = st[:, :1] * np.array([0.3, 0.7, 0.1]) + st[:, 1:] * np.array([0.1, -0.2, 0.9])
        else:  # random points, faces drawn from a pool of 5 so that they share vertices
            P = rng.normal(size=(6, 3))
            P[5] = P[rng.integers(0, 5)]  # and a duplicated position under another index
        f = rng.choice(6, 3, replace=False)
        g = rng.choice(6, 3, replace=False)
        Vs.append(P)
        Fs.append(np.stack([f, g]) + 6 * t)
    V = np.concatenate(Vs)
    F = np.concatenate(Fs)
    P = np.arange(2 * k).reshape(k, 2)
    fast = faces_cross(V, F, P)
    ref = np.array([reference_cross(V[F[2 * t]], V[F[2 * t + 1]]) for t in range(k)])
    np.testing.assert_array_equal(fast, ref)
    assert 0 < ref.sum() < k  # both outcomes occur
    # symmetric in the two faces and in the order of each face's vertices
    swapped = faces_cross(V, F[:, ::-1], P[:, ::-1])
    np.testing.assert_array_equal(swapped, ref)
    # the whole-mesh path (broad phase and staged test) on the same pairs, spaced apart
    Vs = V + 10.0 * np.repeat(np.arange(k), 6)[:, None] * np.array([1.0, 0.0, 0.0])
    ref_s = np.array([reference_cross(Vs[F[2 * t]], Vs[F[2 * t + 1]]) for t in range(k)])
    expected = {(2 * t, 2 * t + 1) for t in np.flatnonzero(ref_s)}
    assert _pairs(Vs, F) == expected


# ---------------------------------------------------------------------------------------------
# Hand-made configurations
# ---------------------------------------------------------------------------------------------

TRI = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]])


def _two(T1, T2, share=()):
    """Mesh of two faces; ``share`` lists (i, j): vertex j of face 2 is vertex i of face 1."""
    V = np.vstack([T1, T2])
    F = np.array([[0, 1, 2], [3, 4, 5]])
    for i, j in share:
        F[1, j] = i
    return V, F


def test_planted_crossing_far_away_is_found():
    V, F = grid(5, 5)
    needle = np.array([[2.2, 2.1, -1.0], [2.6, 2.3, 1.0], [2.4, 2.9, 1.2]])
    V2 = np.vstack([V, needle])
    F2 = np.vstack([F, np.arange(3) + len(V)])
    mark = self_intersecting_faces(V2, F2)
    assert mark[-1]
    assert 1 <= mark[:-1].sum() <= 3
    assert _pairs(V2, F2) == reference_pairs(V2, F2)
    assert any_self_intersection(V2, F2)
    assert count_self_intersections(V2, F2) == mark.sum()


def test_crossing_between_faces_sharing_a_vertex():
    # face 2 shares vertex 0 and its opposite edge pierces face 1's interior
    T2 = np.array([[0.0, 0.0, 0.0], [0.3, 0.3, 1.0], [0.9, 0.9, -1.0]])
    V, F = _two(TRI, T2, share=[(0, 0)])
    assert self_intersecting_faces(V, F).tolist() == [True, True]
    # a short crossing near the shared vertex
    T2 = np.array([[0.0, 0.0, 0.0], [0.1, 0.1, 1.0], [0.2, 0.1, -1.0]])
    V, F = _two(TRI, T2, share=[(0, 0)])
    assert self_intersecting_faces(V, F).tolist() == [True, True]
    # coplanar, sharing a vertex, overlapping wedges
    T2 = np.array([[0.0, 0.0, 0.0], [1.0, 0.2, 0.0], [0.2, 1.0, 0.0]])
    V, F = _two(TRI, T2, share=[(0, 0)])
    assert self_intersecting_faces(V, F).tolist() == [True, True]


@pytest.mark.parametrize("angle_deg", [1.0, 30.0, 90.0, 150.0, 179.0, 179.999])
def test_hinge_folded_at_any_angle_is_not_crossing(angle_deg):
    a = np.radians(angle_deg)
    V = np.array([[0.0, 0, 0], [1.0, 0, 0], [0.5, 1.0, 0], [0.4, np.cos(a), np.sin(a)]])
    # angle_deg is the fold: 0 would be flat, 180 folded onto face 1
    V[3] = [0.4, -np.cos(a), np.sin(a)]
    F = np.array([[0, 1, 2], [1, 0, 3]])
    assert not self_intersecting_faces(V, F).any()
    assert not faces_cross(V, F, [[0, 1]])[0]


def test_hinge_folded_onto_itself_is_crossing():
    V = np.array([[0.0, 0, 0], [1.0, 0, 0], [0.5, 1.0, 0], [0.3, 0.8, 0]])
    F = np.array([[0, 1, 2], [1, 0, 3]])
    assert self_intersecting_faces(V, F).tolist() == [True, True]
    V[3] = [0.3, -0.8, 0]  # unfolded: flat
    assert not self_intersecting_faces(V, F).any()


def test_touching_without_crossing_is_not_counted():
    cases = {
        # a vertex resting on the interior of the other face
        "vertex_on_face": np.array([[0.5, 0.5, 0.0], [0.7, 0.5, 1.0], [0.5, 0.9, 1.0]]),
        # an edge lying on the other face (a fin standing on a table)
        "edge_on_face": np.array([[0.2, 0.2, 0.0], [0.8, 0.4, 0.0], [0.5, 0.5, 1.0]]),
        # edge against edge, crosswise, meeting at one point
        "edge_edge": np.array([[1.0, 1.0, -1.0], [1.0, 1.0, 1.0], [3.0, 3.0, 0.0]]),
        # coplanar, sharing part of an edge line from outside
        "coplanar_edge": np.array([[0.5, 0.0, 0.0], [1.5, 0.0, 0.0], [1.0, -1.0, 0.0]]),
        # coplanar, touching at a corner
        "coplanar_corner": np.array([[2.0, 0.0, 0.0], [3.0, 0.0, 0.0], [3.0, 1.0, 0.0]]),
    }
    for name, T2 in cases.items():
        V, F = _two(TRI, T2)
        assert not self_intersecting_faces(V, F).any(), name
        assert not reference_cross(TRI, T2), name  # the reference agrees


def test_shared_vertex_only_is_not_counted():
    # faces meeting only at the shared vertex, in all relative positions
    rng = np.random.default_rng(7)
    for _ in range(50):
        d = rng.normal(size=3)
        T2 = np.array([[0.0, 0, 0], -2 * np.abs(d) + [0, 0, 0.1], -np.abs(rng.normal(size=3))])
        V, F = _two(TRI, T2, share=[(0, 0)])
        assert not self_intersecting_faces(V, F).any()


def test_flat_grid_and_tilted_flat_grid_have_no_crossings():
    V, F = grid(20, 20, noise=0.1)
    assert count_self_intersections(V, F) == 0
    # rotated off the axes, so that adjacent faces are coplanar only up to rounding
    c, s = np.cos(0.7), np.sin(0.7)
    R = np.array([[1, 0, 0], [0, c, -s], [0, s, c]]) @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    Vr = V @ R.T + [0.1, 0.2, 0.3]
    assert count_self_intersections(Vr, F) == 0
    assert not any_self_intersection(Vr, F)


def test_curled_sheet_is_embedded_and_overlapping_roll_is_not():
    # roll a strip into a spiral of slowly growing radius: embedded however tight
    V, F = grid(60, 6)
    x = V[:, 0] / V[:, 0].max() * 3.5 * 2 * np.pi  # 3.5 turns
    r = 1.0 + 0.35 * x / (2 * np.pi)  # 0.35 between turns
    Vs = np.c_[r * np.cos(x), V[:, 1], r * np.sin(x)]
    assert count_self_intersections(Vs, F) == 0
    # a shrinking spiral's inner turn passes through the outer ones: crossings, as the
    # reference finds them too
    Vc = Vs.copy()
    Vc[:, 0] *= np.where(x > 4 * np.pi, 0.5, 1.0)
    pairs = _pairs(Vc, F)
    assert len(pairs) > 0


def test_random_soup_matches_brute_force():
    rng = np.random.default_rng(8)
    for _ in range(3):
        centres = rng.uniform(0, 3, (40, 1, 3))
        V = (centres + rng.normal(scale=0.6, size=(40, 3, 3))).reshape(-1, 3)
        F = np.arange(120).reshape(40, 3)
        # some faces share vertices: merge a few vertex indices
        F[rng.integers(0, 40, 10), rng.integers(0, 3, 10)] = rng.integers(0, 120, 10)
        got = _pairs(V, F)
        assert got == reference_pairs(V, F)
        mark = np.zeros(40, bool)
        for f, g in got:
            mark[f] = mark[g] = True
        np.testing.assert_array_equal(self_intersecting_faces(V, F), mark)


def test_grid_with_crumpled_noise_matches_brute_force():
    # a grid with strong vertical noise and folds: many near-adjacent near-crossings
    rng = np.random.default_rng(9)
    V, F = grid(6, 6)
    V[:, 2] = rng.normal(scale=0.8, size=len(V))
    V[:, :2] += rng.normal(scale=0.4, size=(len(V), 2))
    assert _pairs(V, F) == reference_pairs(V, F)


def test_degenerate_faces_are_never_marked():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [0.5, -1, -1], [0.5, 1, 1], [0.5, 1, -1.0]])
    F = np.array([[0, 1, 2], [3, 4, 5], [0, 0, 4]])
    assert degenerate_faces(V, F).tolist() == [True, False, True]
    assert not self_intersecting_faces(V, F).any()


def test_duplicate_face_is_crossing():
    V = TRI.copy()
    F = np.array([[0, 1, 2], [2, 1, 0]])
    assert self_intersecting_faces(V, F).tolist() == [True, True]


def test_bad_input_is_refused():
    V, F = grid(2, 2)
    with pytest.raises(MeshError, match="outside"):
        self_intersecting_faces(V, F + 100)
    bad = V.copy()
    bad[0, 0] = np.nan
    with pytest.raises(MeshError, match="non-finite"):
        self_intersecting_faces(bad, F)
    with pytest.raises(MeshError, match="shape"):
        self_intersecting_faces(V[:, :2], F)


# ---------------------------------------------------------------------------------------------
# pymeshlab (vcglib's Clean::SelfIntersections)
# ---------------------------------------------------------------------------------------------


def _pymeshlab_faces(V, F):
    pymeshlab = pytest.importorskip("pymeshlab")
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V, F))
    ms.compute_selection_by_self_intersections_per_face()
    return ms.current_mesh().face_selection_array().astype(bool)


def test_agrees_with_pymeshlab_on_sheets_with_planted_crossings():
    # A wavy sheet (embedded) plus random triangles crossing it and each other, in general
    # position (no touching, no faces sharing vertices across the two parts): here the two
    # definitions coincide.
    rng = np.random.default_rng(10)
    for trial in range(4):
        V, F = grid(14, 14, noise=0.05, seed=trial)
        V[:, 2] = 0.8 * np.sin(V[:, 0] / 2.0) * np.cos(V[:, 1] / 3.0)
        k = 25
        centres = np.c_[rng.uniform(0, 14, k), rng.uniform(0, 12, k), rng.uniform(-1, 1, k)]
        tris = centres[:, None, :] + rng.normal(scale=0.7, size=(k, 3, 3))
        V2 = np.vstack([V, tris.reshape(-1, 3)])
        F2 = np.vstack([F, len(V) + np.arange(3 * k).reshape(k, 3)])
        ours = self_intersecting_faces(V2, F2)
        theirs = _pymeshlab_faces(V2, F2)
        assert ours.sum() > 10
        np.testing.assert_array_equal(ours, theirs)


def test_agrees_with_pymeshlab_on_random_pairs_sharing_a_vertex_or_not():
    # Many independent two-face groups, spaced apart, in general position; half of them share
    # a vertex.  Both methods mark the same faces.
    rng = np.random.default_rng(11)
    k = 600
    V = rng.normal(size=(k, 6, 3)) + 20.0 * np.arange(k)[:, None, None] * np.array([1, 0, 0])
    F = np.tile(np.array([[0, 1, 2], [3, 4, 5]]), (k, 1, 1)) + 6 * np.arange(k)[:, None, None]
    F[: k // 2, 1, 0] = F[: k // 2, 0, 0]
    V, F = V.reshape(-1, 3), F.reshape(-1, 3)
    ours = self_intersecting_faces(V, F)
    assert 100 < ours.sum() < 2 * k - 100
    np.testing.assert_array_equal(ours, _pymeshlab_faces(V, F))


def test_documented_differences_from_pymeshlab():
    # docs/metrics.md: vcglib (behind pymeshlab) reports no coplanar overlap, skips pairs that
    # share an edge, and counts two edges that merely touch.  The exact reference sides with
    # cabbage in each case.
    folded = (
        np.array([[0.0, 0, 0], [1.0, 0, 0], [0.5, 1.0, 0], [0.3, 0.8, 0]]),
        np.array([[0, 1, 2], [1, 0, 3]]),
    )
    overlap = _two(TRI, np.array([[0.5, 0.5, 0], [1.5, 0.2, 0], [1.0, 1.0, 0.0]]))
    edge_touch = _two(TRI, np.array([[1.0, 1.0, -1.0], [1.0, 1.0, 1.0], [3.0, 3.0, 0.0]]))
    for (V, F), crossing in [(folded, True), (overlap, True), (edge_touch, False)]:
        assert reference_cross(V[F[0]], V[F[1]]) == crossing
        assert self_intersecting_faces(V, F).tolist() == [crossing, crossing]
        assert _pymeshlab_faces(V, F).tolist() == [not crossing, not crossing]
