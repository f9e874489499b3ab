"""Tests of the CAD stage: orientation, quad remeshing, offset, NURBS export, command line."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from cabbage.cad.bezier import (
    back_flags,
    bezier_eval,
    bezier_solid_mesh,
    bilinear_nets,
    coons_nets,
    solid_nets,
)
from cabbage.cad.checks import self_intersecting_faces, triangulate_quads
from cabbage.cad.nurbs import bezier_flux, quads_to_brep, read_3dm
from cabbage.cad.offset import (
    offset_normals,
    sheet_area,
    sheet_normals,
    signed_volume,
    thicken,
)
from cabbage.cad.pairing import (
    blossom_augment,
    pair_triangles,
    split_with_chords,
)
from cabbage.cad.pipeline import check_input, convert, write_outputs
from cabbage.cad.project import (
    closest_point_triangle,
    closest_points_on_mesh,
    closest_points_on_segments,
)
from cabbage.cad.quads import boundary_deviation, euler_characteristic, quad_remesh
from cabbage.cad.relief import angle_defects, crumpled_vertices, relieve
from cabbage.cad.samples import curled_strip, mobius_band, ruffled_disk
from cabbage.cad.shell import ShellFamily
from cabbage.cad.step import read_step_volume, write_step
from cabbage.cad.subdivide import loop_subdivide
from cabbage.cad.topology import (
    boundary_halfedges,
    boundary_loops,
    orient_polygons,
    polygon_edges,
)
from cabbage.errors import MeshError, ParameterError

# ----------------------------------------------------------------------------- helpers


def grid_quads(nu: int, nv: int, periodic: bool = False, twist: bool = False) -> np.ndarray:
    """Quads of an nu x nv vertex grid (vertex (i, j) = i * nv + j), optionally a Möbius loop."""
    Q = []
    for i in range(nu if periodic else nu - 1):
        i1 = (i + 1) % nu
        for j in range(nv - 1):
            if periodic and twist and i1 == 0:
                c, d = i1 * nv + (nv - 1 - j), i1 * nv + (nv - 2 - j)
            else:
                c, d = i1 * nv + j, i1 * nv + j + 1
            Q.append((i * nv + j, c, d, i * nv + j + 1))
    return np.asarray(Q, dtype=np.int64)


def mobius_quads(nu: int = 60, nv: int = 7, half_width: float = 0.3):
    u = np.arange(nu) * 2 * np.pi / nu
    w = np.linspace(-half_width, half_width, nv)
    U, W = np.repeat(u, nv), np.tile(w, nu)
    V = np.c_[(1 + W * np.cos(U / 2)) * np.cos(U), (1 + W * np.cos(U / 2)) * np.sin(U),
              W * np.sin(U / 2)]
    return V, grid_quads(nu, nv, periodic=True, twist=True)


def reference_orientable(P: np.ndarray) -> tuple[np.ndarray, bool]:
    """Plain BFS over faces with directed half-edge sets: the slow, obvious version."""
    m, k = P.shape
    by_edge: dict[tuple[int, int], list[int]] = {}
    for f in range(m):
        for i in range(k):
            a, b = int(P[f, i]), int(P[f, (i + 1) % k])
            by_edge.setdefault((min(a, b), max(a, b)), []).append(f)
    flip = [None] * m
    ok = True
    for seed in range(m):
        if flip[seed] is not None:
            continue
        flip[seed] = False
        queue = deque([seed])
        while queue:
            f = queue.popleft()
            cyc = P[f][::-1] if flip[f] else P[f]
            for i in range(k):
                a, b = int(cyc[i]), int(cyc[(i + 1) % k])
                for g in by_edge[(min(a, b), max(a, b))]:
                    if g == f:
                        continue
                    # g must run b -> a when consistent
                    gl = list(P[g])
                    ia = gl.index(a)
                    g_runs_ab = gl[(ia + 1) % k] == b
                    want = g_runs_ab  # flip g if it runs a -> b
                    if flip[g] is None:
                        flip[g] = want
                        queue.append(g)
                    elif flip[g] != want:
                        ok = False
    return np.array(flip, dtype=bool), ok


def directed_edges_closed(P: np.ndarray) -> bool:
    """Every directed half-edge has exactly one reverse twin: closed and consistently wound."""
    he = np.stack([P.reshape(-1), np.roll(P, -1, axis=1).reshape(-1)], axis=1)
    fwd = {tuple(e) for e in he.tolist()}
    if len(fwd) != he.shape[0]:
        return False
    return all((b, a) in fwd for a, b in fwd)


@pytest.fixture(scope="module")
def disk():
    return ruffled_disk(h=0.045, amplitude=0.25, waves=5)


@pytest.fixture(scope="module")
def disk_quads(disk):
    V, F = disk
    return quad_remesh(V, F)


# ----------------------------------------------------------------------------- topology


@pytest.mark.parametrize("make", [ruffled_disk, curled_strip, mobius_band])
def test_orientation_matches_reference(make):
    V, F = make()
    rng = np.random.default_rng(1)
    F2 = F.copy()
    flipped = rng.random(F.shape[0]) < 0.3
    F2[flipped] = F2[flipped, ::-1]
    P, ok = orient_polygons(F2, V.shape[0])
    _, ok_ref = reference_orientable(F2)
    assert ok == ok_ref
    if ok:
        # consistent: no directed half-edge appears twice
        he = np.stack([P.reshape(-1), np.roll(P, -1, axis=1).reshape(-1)], axis=1)
        assert np.unique(he, axis=0).shape[0] == he.shape[0]
        # the majority winding (the original one) is kept
        assert np.all(P == F)
    else:
        assert make is mobius_band


def test_umbrella_signs_follow_flips():
    V, F = ruffled_disk(h=0.08)
    rng = np.random.default_rng(2)
    flipped = rng.random(F.shape[0]) < 0.5
    F2 = F.copy()
    F2[flipped] = F2[flipped, ::-1]
    N, S = sheet_normals(V, F2)
    N0, _ = sheet_normals(V, F)
    # relative to the consistent winding, the sign of each corner is constant per vertex
    rel = S.astype(int) * np.where(flipped, -1, 1)[:, None]
    for v in range(V.shape[0]):
        vals = rel[F2 == v]
        assert np.all(vals == vals[0])
    # and the normals equal the consistent ones up to one sign per vertex
    assert np.allclose(np.abs(np.einsum("ij,ij->i", N, N0)), 1.0)


def test_boundary_loops_counts():
    V, F = mobius_band()
    assert len(boundary_loops(F, V.shape[0])) == 1  # a Möbius band has one rim
    V, F = curled_strip()
    (loop,) = boundary_loops(F, V.shape[0])
    assert loop.size == boundary_halfedges(F, V.shape[0]).shape[0]


# ----------------------------------------------------------------------------- projection


def test_closest_point_triangle_against_sampling():
    rng = np.random.default_rng(3)
    s = np.linspace(0, 1, 301)
    uu, vv = np.meshgrid(s, s)
    keep = uu + vv <= 1
    bary = np.c_[1 - uu[keep] - vv[keep], uu[keep], vv[keep]]
    for _ in range(30):
        T = rng.normal(size=(3, 3))
        p = rng.normal(size=3) * 2
        samples = bary @ T
        d_sample = np.linalg.norm(samples - p, axis=1).min()
        x = closest_point_triangle(p, T[0], T[1], T[2])
        d = np.linalg.norm(x - p)
        diam = max(np.linalg.norm(T[i] - T[j]) for i in range(3) for j in range(3))
        assert d <= d_sample + 1e-12
        assert d >= d_sample - diam / 300
        # x lies in the triangle's plane and inside it
        nrm = np.cross(T[1] - T[0], T[2] - T[0])
        assert abs((x - T[0]) @ nrm) <= 1e-9 * np.linalg.norm(nrm) * diam


def test_closest_points_on_segments_brute_force():
    rng = np.random.default_rng(4)
    A, B, P = rng.normal(size=(20, 3)), rng.normal(size=(20, 3)), rng.normal(size=(15, 3))
    _, d = closest_points_on_segments(P, A, B)
    t = np.linspace(0, 1, 2001)
    pts = A[:, None, :] + t[None, :, None] * (B - A)[:, None, :]
    ref = np.linalg.norm(pts.reshape(-1, 3)[None] - P[:, None], axis=2).min(axis=1)
    assert np.all(d <= ref + 1e-12) and np.all(d >= ref - 1e-3)


def test_projection_onto_mesh_recovers_surface():
    V, F = ruffled_disk(h=0.05, amplitude=0.0)  # flat disk: projection is dropping z
    rng = np.random.default_rng(5)
    P = np.c_[rng.uniform(-0.6, 0.6, size=(200, 2)), rng.normal(scale=0.02, size=200)]
    X = closest_points_on_mesh(P, V, F)
    assert np.allclose(X[:, :2], P[:, :2], atol=1e-12)
    assert np.allclose(X[:, 2], 0.0, atol=1e-12)


# ----------------------------------------------------------------------------- subdivision


def test_loop_subdivision_keeps_rim_and_counts():
    V, F = ruffled_disk(h=0.1, amplitude=0.0)
    Vs, Fs = loop_subdivide(V, F, 1)
    assert Fs.shape[0] == 4 * F.shape[0]
    assert euler_characteristic(Fs, Vs.shape[0]) == euler_characteristic(F, V.shape[0])
    rim = np.unique(boundary_halfedges(Fs, Vs.shape[0]))
    r = np.hypot(Vs[rim, 0], Vs[rim, 1])
    assert r.max() <= 1.0 + 1e-12 and r.min() > 0.97  # the polygon rim smoothed, not moved away
    with pytest.raises(ParameterError):
        loop_subdivide(V, F, 5)


def test_subdivision_keeps_a_tight_fold_free_of_crossings():
    """Two sheets folded close together: Loop's smoothing pulls them through each other, the
    clean round keeps the vertices there at their midpoints and crosses nothing."""
    from cabbage.cad.checks import self_intersecting_faces
    from cabbage.cad.subdivide import loop_subdivide_clean

    # a strip folded into a hairpin: two flat sheets a small gap apart, joined by a tight bend
    n, gap = 12, 0.06
    xs = np.linspace(0.0, 1.0, n)
    ys = np.linspace(0.0, 0.5, 5)
    rows = [np.stack([xs, np.full(n, y), np.zeros(n)], axis=1) for y in ys]
    top = [np.stack([xs, np.full(n, y), np.full(n, gap)], axis=1) for y in ys]
    # the bend: the two sheets joined at x = 0 by one column of vertices at mid height
    V = np.concatenate(rows + top + [np.array([[-0.02, y, gap / 2] for y in ys])])
    idx = np.arange(V.shape[0])
    low = idx[: 5 * n].reshape(5, n)
    high = idx[5 * n: 10 * n].reshape(5, n)
    tip = idx[10 * n:]
    F = []
    for grid in (low, high[:, ::-1]):
        for r in range(4):
            for c in range(n - 1):
                a, b, d, e = grid[r, c], grid[r, c + 1], grid[r + 1, c], grid[r + 1, c + 1]
                F += [[a, b, e], [a, e, d]]
    for r in range(4):  # bend faces: low column 0 -> tip -> high column 0
        for col_a, col_b in ((low[:, 0], tip), (tip, high[:, 0])):
            a, b, d, e = col_a[r], col_b[r], col_a[r + 1], col_b[r + 1]
            F += [[a, e, b], [a, d, e]]
    F = np.array(F, dtype=np.int64)
    V = V.copy()
    V[low[:, 1:3], 2] += 0.025  # ripples that Loop smooths towards the other sheet
    V[high[:, 1:3], 2] -= 0.025
    assert not self_intersecting_faces(V, F).any()
    from trimesh.remesh import subdivide_loop

    Vl, Fl = subdivide_loop(V, F, iterations=1)
    Vl = np.asarray(Vl)
    assert self_intersecting_faces(Vl, np.asarray(Fl)).any()  # plain Loop crosses here
    Vs, Fs, kept = loop_subdivide_clean(V, F, 1)
    assert np.array_equal(Fs, Fl)
    assert not self_intersecting_faces(Vs, Fs).any()
    # only the region around the crossing left Loop's positions, not the whole round
    moved = ~np.all(Vs == Vl, axis=1)
    assert 0 < np.count_nonzero(moved) <= kept < 0.5 * Vs.shape[0]
    # and a sheet Loop does not cross is Loop's round, bit for bit
    V2, F2 = ruffled_disk(h=0.1)
    W, _, kept2 = loop_subdivide_clean(V2, F2, 1)
    assert kept2 == 0 and np.array_equal(W, np.asarray(subdivide_loop(V2, F2, iterations=1)[0]))


# ----------------------------------------------------------------------------- pairing


def _max_matching_brute(n: int, edges: list[tuple[int, int]]) -> int:
    """Size of a maximum matching by exhaustive search (small graphs only)."""
    best = 0

    def rec(i: int, used: int, size: int) -> None:
        nonlocal best
        best = max(best, size)
        if size + (len(edges) - i) <= best:
            return
        for k in range(i, len(edges)):
            a, b = edges[k]
            if not (used >> a) & 1 and not (used >> b) & 1:
                rec(k + 1, used | (1 << a) | (1 << b), size + 1)

    rec(0, 0, 0)
    return best


def _csr(n: int, edges) -> tuple[np.ndarray, np.ndarray]:
    E = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    src, dst = np.r_[E[:, 0], E[:, 1]], np.r_[E[:, 1], E[:, 0]]
    order = np.argsort(src, kind="stable")
    ptr = np.zeros(n + 1, dtype=np.int64)
    np.add.at(ptr, src + 1, 1)
    return np.cumsum(ptr), dst[order].astype(np.int64)


def _check_matching(match: np.ndarray, edges) -> int:
    es = {tuple(sorted(e)) for e in edges}
    for v, w in enumerate(match):
        if w >= 0:
            assert match[w] == v and tuple(sorted((v, w))) in es
    return int(np.count_nonzero(match >= 0) // 2)


def test_blossom_augmentation_finds_maximum_matchings():
    rng = np.random.default_rng(7)
    odd_cycles = 0
    for trial in range(120):
        n = int(rng.integers(4, 11))
        edges = [(a, b) for a in range(n) for b in range(a + 1, n) if rng.random() < 0.35]
        if not edges:
            continue
        ptr, nbr = _csr(n, edges)
        match = np.full(n, -1, dtype=np.int64)
        if trial % 2:  # start from a random maximal matching, as the pairing does
            for a, b in rng.permutation(edges):
                if match[a] < 0 and match[b] < 0:
                    match[a], match[b] = b, a
        blossom_augment(ptr, nbr, match)
        assert _check_matching(match, edges) == _max_matching_brute(n, edges)
        odd_cycles += any((a + b) % 2 == 0 for a, b in edges)
    assert odd_cycles > 50  # the cases that need blossoms were there


def test_blossom_augmentation_agrees_with_bipartite_matching():
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import maximum_bipartite_matching

    rng = np.random.default_rng(8)
    for _ in range(10):
        k = 60
        A = rng.random((k, k)) < 0.05
        edges = [(i, k + j) for i, j in zip(*np.nonzero(A), strict=True)]
        ptr, nbr = _csr(2 * k, edges)
        match = np.full(2 * k, -1, dtype=np.int64)
        blossom_augment(ptr, nbr, match)
        theirs = maximum_bipartite_matching(csr_matrix(A.astype(np.int8)), perm_type="column")
        assert _check_matching(match, edges) == int(np.count_nonzero(theirs >= 0))


@pytest.mark.parametrize("make", [lambda: ruffled_disk(h=0.06), lambda: mobius_band(h=0.06)])
def test_paired_quads_are_the_input_triangles(make):
    V, F = make()
    p = pair_triangles(V, F)
    n = V.shape[0]
    faces = {tuple(sorted(f)): i for i, f in enumerate(F.tolist())}
    used = np.zeros(F.shape[0], dtype=int)
    pair = p.diagonal[:, 0] >= 0
    for q, d in zip(p.Q[pair].tolist(), p.diagonal[pair].tolist(), strict=True):
        assert sorted((q[0], q[2])) == sorted(d)  # split along its diagonal ...
        for tri in ((q[0], q[1], q[2]), (q[0], q[2], q[3])):
            used[faces[tuple(sorted(tri))]] += 1  # ... it is two triangles of the input
    rim = ~pair & (p.Q >= n).any(axis=1)
    assert rim.sum() == p.rim_splits
    for q in p.Q[rim].tolist():  # (a, m, b, c): the triangle (a, b, c), m beside ab's midpoint
        a, m, b, c = q
        used[faces[tuple(sorted((a, b, c)))]] += 1
        mid = 0.5 * (p.V[a] + p.V[b])
        assert np.linalg.norm(p.V[m] - mid) <= 0.081 * np.linalg.norm(p.V[b] - p.V[a])
    assert p.fallback_triangles == 0 and np.all(used == 1)  # every triangle exactly once
    Qo, _ = orient_polygons(p.Q, p.V.shape[0])
    assert euler_characteristic(Qo, p.V.shape[0]) == euler_characteristic(F, n)
    assert len(boundary_loops(Qo, p.V.shape[0])) == len(boundary_loops(F, n))


def test_paired_quads_are_convex_seen_along_the_normal():
    V, F = ruffled_disk(h=0.05, amplitude=0.4, waves=7)
    N, _, _ = offset_normals(V, F)
    p = pair_triangles(V, F)
    pair = p.diagonal[:, 0] >= 0
    Q = p.Q[pair]
    # the corners' turns about the vertex normals (oriented by the quad's first triangle)
    n0 = np.cross(V[Q[:, 2]] - V[Q[:, 0]], V[Q[:, 3]] - V[Q[:, 0]])
    for c in range(4):
        v, nxt, prv = Q[:, c], Q[:, (c + 1) % 4], Q[:, (c - 1) % 4]
        Nv = N[v] * np.sign(np.einsum("ij,ij->i", N[v], n0))[:, None]
        turn = np.einsum("ij,ij->i", np.cross(V[nxt] - V[v], V[prv] - V[v]), Nv)
        assert np.all(turn > 0)


def test_split_with_chords_gives_a_conforming_quad_mesh():
    V, F = ruffled_disk(h=0.15, amplitude=0.0)  # flat: the areas must add up exactly
    p = pair_triangles(V, F)
    pair = np.flatnonzero(p.diagonal[:, 0] >= 0)
    undo = pair[[3, len(pair) // 2]]  # turn two quads back into their four triangles
    keep = np.setdiff1d(np.arange(p.Q.shape[0]), undo)
    T = np.concatenate([p.Q[undo][:, [0, 1, 2]], p.Q[undo][:, [0, 2, 3]]])
    Vq, Q, diag, N = split_with_chords(p.V, p.Q[keep], p.diagonal[keep], T, p.normals)
    assert N.shape == Vq.shape and np.allclose(np.linalg.norm(N, axis=1), 1.0)
    edges = polygon_edges(Q, Vq.shape[0])
    assert edges.max_faces_per_edge == 2
    assert euler_characteristic(Q, Vq.shape[0]) == 1
    Qo, ok = orient_polygons(Q, Vq.shape[0])
    assert ok and len(boundary_loops(Qo, Vq.shape[0])) == 1
    # flat: the split quads tile exactly what the quads and triangles covered
    assert sheet_area(Vq, Qo) == pytest.approx(sheet_area(p.V, p.Q), rel=1e-12)
    assert Q.shape[0] > p.Q.shape[0]  # the chords split quads on their way to the rim


# ----------------------------------------------------------------------------- coarsening


def test_coarsening_only_where_the_sheet_is_open_and_smooth():
    from cabbage.cad.coarsen import MAX_EDGE, coarsen, target_sizes

    V, F = ruffled_disk(h=0.05, amplitude=0.0)  # flat: open everywhere but at the rim
    c = coarsen(V, F)
    assert c.removed > 0.5 * V.shape[0] and c.V.shape[0] == V.shape[0] - c.removed
    assert np.allclose(c.V[:, 2], 0.0)  # on the sheet
    assert euler_characteristic(c.F, c.V.shape[0]) == 1 and not self_intersecting_faces(
        c.V, c.F).any()
    L = np.linalg.norm(V[F[:, 0]] - V[F[:, 1]], axis=1).mean()
    Ec = polygon_edges(c.F, c.V.shape[0]).E
    assert np.linalg.norm(c.V[Ec[:, 0]] - c.V[Ec[:, 1]], axis=1).max() < 1.4 * MAX_EDGE * L
    # the rim keeps every vertex where it was
    rim0 = V[np.unique(boundary_halfedges(F, V.shape[0]))]
    rim1 = c.V[np.unique(boundary_halfedges(c.F, c.V.shape[0]))]
    assert rim0.shape == rim1.shape
    assert np.allclose(np.sort(rim0, axis=0), np.sort(rim1, axis=0))
    # a tight curl (turns 0.12 = 2 edges apart): where another turn is within 3 edges, no
    # vertex is open; only the single-layer part of the strip may be coarsened
    Vs, Fs = curled_strip(pitch=0.12, r0=0.3, h=0.05)
    Ls = np.linalg.norm(Vs[Fs[:, 0]] - Vs[Fs[:, 1]], axis=1).mean()
    r = np.hypot(Vs[:, 0], Vs[:, 1])
    from scipy.spatial import cKDTree

    pairs = cKDTree(Vs).query_pairs(3.0 * Ls, output_type="ndarray")
    other = np.abs(r[pairs[:, 0]] - r[pairs[:, 1]]) > 0.06  # a point of the next turn
    layered = np.zeros(Vs.shape[0], dtype=bool)
    layered[pairs[other].ravel()] = True
    hs = target_sizes(Vs, Fs)
    assert layered.sum() > 0.5 * Vs.shape[0] and not np.any(hs[layered] > 0)


# ----------------------------------------------------------------------------- relief


def _crown(amplitude: float = 0.9):
    """A flat disk whose centre vertex has its ring pushed up and down alternately."""
    V, F = ruffled_disk(h=0.1, amplitude=0.0)
    centre = int(np.argmin(np.linalg.norm(V, axis=1)))
    ring = np.unique(F[np.any(F == centre, axis=1)])
    ring = ring[ring != centre]
    ang = np.arctan2(V[ring, 1], V[ring, 0])
    ring = ring[np.argsort(ang)]
    edge = np.linalg.norm(V[ring] - V[centre], axis=1).mean()
    V = V.copy()
    V[ring, 2] = amplitude * edge * np.where(np.arange(ring.size) % 2 == 0, 1.0, -1.0)
    return V, F, centre, ring


def test_angle_defects_of_a_cone_and_a_flat_sheet():
    V, F = ruffled_disk(h=0.1, amplitude=0.0)
    rim = np.zeros(V.shape[0], dtype=bool)
    rim[np.unique(boundary_halfedges(F, V.shape[0]))] = True
    d = angle_defects(V, F, rim)
    assert np.allclose(d[~rim], 0.0, atol=1e-9)
    # a cone of k triangles, apex height h over a unit regular k-gon
    k, h = 7, 0.6
    t = 2 * np.pi * np.arange(k) / k
    Vc = np.vstack([[0.0, 0.0, h], np.c_[np.cos(t), np.sin(t), np.zeros(k)]])
    Fc = np.array([(0, 1 + i, 1 + (i + 1) % k) for i in range(k)])
    rim_c = np.r_[False, np.ones(k, dtype=bool)]
    half = np.sin(np.pi / k)
    apex = 2 * np.arcsin(half / np.hypot(1.0, h))  # apex angle of one isosceles triangle
    assert angle_defects(Vc, Fc, rim_c)[0] == pytest.approx(2 * np.pi - k * apex, rel=1e-12)


def test_relief_smooths_a_crumpled_point_and_nothing_else():
    V, F, centre, ring = _crown()
    assert centre in crumpled_vertices(V, F)
    r = relieve(V, F)
    assert r.flagged >= 1 and r.V.shape[0] > V.shape[0]
    assert crumpled_vertices(r.V, r.F).size == 0
    n = V.shape[0]
    outside = ~r.region[:n]
    assert outside.sum() > 0.8 * n
    assert np.array_equal(r.V[:n][outside], V[outside])  # the rest of the sheet is untouched
    edge = np.linalg.norm(V[ring] - V[centre], axis=1).mean()
    assert np.linalg.norm(r.V[:n] - V, axis=1).max() <= 0.5 * edge * 1.01
    assert not self_intersecting_faces(r.V, r.F).any()
    assert euler_characteristic(r.F, r.V.shape[0]) == 1
    assert boundary_deviation(r.V, r.F, V, F) == 0.0  # the rim is kept
    qm = quad_remesh(r.V, r.F, relief=False)
    assert ShellFamily(qm, "both").check(0.1 * edge).ok


# ----------------------------------------------------------------------------- offset


def test_offset_normals_are_the_minimax_direction():
    V, F, centre, ring = _crown(amplitude=0.9)
    V[ring, 2] += np.random.default_rng(3).uniform(-0.1, 0.1, ring.size)  # not symmetric
    V[ring[0], 2] += 0.2
    N_area, S = sheet_normals(V, F)
    N, S2, worst = offset_normals(V, F)
    # corner normals at the centre, signed by the umbrella
    rows = np.flatnonzero(np.any(F == centre, axis=1))
    C = []
    for f in rows:
        c = int(np.flatnonzero(F[f] == centre)[0])
        a, b = V[F[f, (c + 1) % 3]], V[F[f, (c + 2) % 3]]
        x = np.cross(a - V[centre], b - V[centre])
        C.append(S2[f, c] * x / np.linalg.norm(x))
    C = np.array(C)
    # brute force over a fine grid of directions
    g = np.linspace(0, np.pi, 181)
    th, ph = np.meshgrid(g, 2 * g, indexing="ij")
    D = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1).reshape(-1, 3)
    best = (D @ C.T).min(axis=1).max()
    assert worst[centre] == pytest.approx((C @ N[centre]).min())
    assert worst[centre] >= best - 2e-3
    assert worst[centre] > (C @ N_area[centre]).min() + 0.01  # better than area-weighted


@pytest.mark.parametrize("side", ["outer", "inner", "both"])
def test_flat_plate_volume_exact(side):
    nu, nv = 9, 6
    x, y = np.meshgrid(np.linspace(0, 2, nu), np.linspace(0, 1, nv), indexing="ij")
    V = np.c_[x.ravel(), y.ravel(), np.zeros(nu * nv)]
    Q = grid_quads(nu, nv)
    s = thicken(V, Q, 0.1, side)
    assert directed_edges_closed(s.Q)
    assert s.n_wall == 2 * (nu - 1) + 2 * (nv - 1)
    assert signed_volume(s.V, s.triangles()) == pytest.approx(2 * 1 * 0.1, rel=1e-12)
    z = {"outer": (0.0, 0.1), "inner": (-0.1, 0.0), "both": (-0.05, 0.05)}[side]
    sign = np.sign(np.cross(V[Q[0, 1]] - V[Q[0, 0]], V[Q[0, 2]] - V[Q[0, 0]])[2])
    lo, hi = sorted(sign * np.array(z))
    assert s.V[:, 2].min() == pytest.approx(lo) and s.V[:, 2].max() == pytest.approx(hi)


@pytest.mark.parametrize("side", ["outer", "inner", "both"])
def test_ruffled_solid_closed_and_volume(disk_quads, side):
    qm = disk_quads
    fam = ShellFamily(qm, side)
    assert fam.fit(0.04).ok
    s = fam.solid(0.04)
    assert directed_edges_closed(s.Q)
    vol = signed_volume(s.V, s.triangles())
    assert vol > 0  # outward
    assert vol == pytest.approx(sheet_area(qm.V, qm.Q) * 0.04, rel=0.02)


def test_mobius_both_closes_into_one_solid():
    V, Q = mobius_quads()
    orient, ok = orient_polygons(Q, V.shape[0])
    assert not ok
    s = thicken(V, orient, 0.05, "both", orientable=False)
    assert directed_edges_closed(s.Q)  # one closed, consistently wound surface
    assert euler_characteristic(s.Q, s.V.shape[0]) == 0  # the boundary of a solid torus
    assert signed_volume(s.V, s.triangles()) == pytest.approx(sheet_area(V, Q) * 0.05, rel=0.02)
    with pytest.raises(MeshError, match="non-orientable"):
        thicken(V, orient, 0.05, "outer", orientable=False)


def test_thin_shell_of_twisted_quads_does_not_cross():
    # strongly non-planar quads: the two faces of a thin shell must be split alike
    nu = nv = 10
    x, y = np.meshgrid(np.linspace(0, 3, nu), np.linspace(0, 3, nv), indexing="ij")
    V = np.c_[x.ravel(), y.ravel(), 0.5 * np.sin(2.2 * x.ravel()) * np.cos(2.4 * y.ravel())]
    Q = grid_quads(nu, nv)
    for t in (1e-4, 1e-3):
        s = thicken(V, Q, t, "both")
        assert not self_intersecting_faces(s.V, s.triangles()).any()
        for B in (solid_nets(s), bilinear_nets(s.V, s.Q)):
            assert not self_intersecting_faces(*bezier_solid_mesh(B, 2, back_flags(s))).any()
            # the same grid split on both faces (the back ones run the other way) crosses
            assert self_intersecting_faces(*bezier_solid_mesh(B, 2, None)).any()


def test_thicken_parameters_refused(disk_quads):
    with pytest.raises(ParameterError, match="thickness"):
        thicken(disk_quads.V, disk_quads.Q, -1.0)
    with pytest.raises(ParameterError, match="side"):
        thicken(disk_quads.V, disk_quads.Q, 0.1, "up")


# ----------------------------------------------------------------------------- patches


def test_coons_nets_keep_their_boundaries_and_reproduce_bilinear_patches():
    rng = np.random.default_rng(11)
    corners = rng.normal(size=(5, 4, 3))  # non-planar quads q0 q1 q2 q3
    s = np.arange(4)[None, :, None] / 3.0

    def line(a, b):
        return (1 - s) * a[:, None] + s * b[:, None]

    rows = np.stack([line(corners[:, 0], corners[:, 1]), line(corners[:, 1], corners[:, 2]),
                     line(corners[:, 3], corners[:, 2]), line(corners[:, 0], corners[:, 3])], 1)
    B = coons_nets(rows)
    assert np.array_equal(B[:, :, 0], rows[:, 0]) and np.array_equal(B[:, 3, :], rows[:, 1])
    assert np.array_equal(B[:, :, 3], rows[:, 2]) and np.array_equal(B[:, 0, :], rows[:, 3])
    u, v = rng.random(20), rng.random(20)
    P = bezier_eval(B, u, v)
    c = corners[:, None]
    bil = ((1 - u)[None, :, None] * (1 - v)[None, :, None] * c[:, :, 0]
           + u[None, :, None] * (1 - v)[None, :, None] * c[:, :, 1]
           + u[None, :, None] * v[None, :, None] * c[:, :, 2]
           + (1 - u)[None, :, None] * v[None, :, None] * c[:, :, 3])
    assert np.allclose(P, bil, atol=1e-12)
    # curved boundaries: still exactly the boundaries, and the bilinear patch of the corners
    # is what a Coons patch of four straight edges is
    rows2 = rows + rng.normal(scale=0.1, size=rows.shape) * np.array([0, 1, 1, 0])[None, None, :,
                                                                                None]
    B2 = coons_nets(rows2)
    assert np.array_equal(B2[:, :, 0], rows2[:, 0]) and np.array_equal(B2[:, 0, :], rows2[:, 3])


def test_sheet_patches_pass_through_the_vertices_tangent_to_their_planes(disk_quads):
    qm = disk_quads
    fam = ShellFamily(qm, "both")
    m = qm.Q.shape[0]
    B0 = fam.nets0[:m]  # the front patches at thickness 0: the sheet's own patches
    N = fam._unit.normals
    Q = qm.Q
    for c, (i, j), (di, dj), (ei, ej) in (
        (0, (0, 0), (1, 0), (0, 1)), (1, (3, 0), (2, 0), (3, 1)),
        (2, (3, 3), (2, 3), (3, 2)), (3, (0, 3), (1, 3), (0, 2)),
    ):
        assert np.array_equal(B0[:, i, j], qm.V[Q[:, c]])
        for a, b in ((di, dj), (ei, ej)):
            t = B0[:, a, b] - B0[:, i, j]
            assert np.abs(np.einsum("ij,ij->i", t, N[Q[:, c]])).max() < 1e-12 * np.abs(t).max()


def test_nets_are_affine_in_the_thickness(disk_quads):
    fam = ShellFamily(disk_quads, "outer")
    for t in (0.01, 0.05):
        direct = solid_nets(thicken(disk_quads.V, disk_quads.Q, t, "outer",
                                    normals=disk_quads.normals))
        assert np.allclose(fam.nets(t), direct, atol=1e-12)


def test_bezier_patches_close_the_solid(disk_quads):
    import trimesh

    fam = ShellFamily(disk_quads, "both")
    B = fam.nets(0.03)
    Vs, Ts = bezier_solid_mesh(B, res=3, flip=back_flags(fam.solid(0.03)))
    m = trimesh.Trimesh(Vs, Ts, process=False)
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0


def test_quad_sheet_of_a_ruffled_disk(disk, disk_quads):
    V, F = disk
    qm = disk_quads
    assert qm.Q.shape[1] == 4 and qm.orientable
    fine = quad_remesh(V, F, coarse=False)
    assert 0.45 * F.shape[0] <= fine.Q.shape[0] <= 0.6 * F.shape[0]  # a quad per 2 faces
    assert qm.coarsened > 0 and qm.Q.shape[0] < 0.6 * fine.Q.shape[0]  # open and smooth
    edges = polygon_edges(qm.Q, qm.V.shape[0])
    assert edges.max_faces_per_edge == 2
    assert euler_characteristic(qm.Q, qm.V.shape[0]) == 1  # still a disk
    assert len(boundary_loops(qm.Q, qm.V.shape[0])) == 1
    # the rim is the input rim: every rim vertex on the unit circle (a rim quad's just outside)
    rim = np.unique(boundary_halfedges(qm.Q, qm.V.shape[0]))
    r = np.hypot(qm.V[rim, 0], qm.V[rim, 1])
    B = boundary_halfedges(F, V.shape[0])
    longest = np.linalg.norm(V[B[:, 0]] - V[B[:, 1]], axis=1).max()
    assert np.all(r <= 1.0 + 0.081 * longest) and np.all(r >= 0.999)  # on the rim polygon
    assert boundary_deviation(qm.V, qm.Q, V, F) <= 0.081 * longest
    assert not self_intersecting_faces(qm.V, triangulate_quads(qm.Q, qm.V)).any()


# ----------------------------------------------------------------------------- thickness


def test_tight_curl_refused_with_a_thickness_that_works():
    pitch = 0.12
    V, F = curled_strip(pitch=pitch, r0=0.3, h=0.05)
    with pytest.raises(MeshError, match="largest thickness that works is") as info:
        convert(V, F, 2.5 * pitch, side="outer")
    safe = float(str(info.value).rsplit(" ", 1)[1])
    assert 0.5 * pitch < safe < 1.1 * pitch  # the gap between turns
    assert convert(V, F, safe, side="outer").thickness == safe
    qm = quad_remesh(*check_input(V, F)[:2])
    fam = ShellFamily(qm, "outer")
    ladder = np.linspace(0.1, 2.0, 12) * pitch
    passed = [fam.fit(t).ok for t in ladder]
    assert passed[0] and not passed[-1]
    assert passed == sorted(passed, reverse=True)  # monotone: once refused, refused above
    # sheets too close are never made thinner: nothing here is crumpled
    assert not fam.fit(2.0 * pitch).ok and fam.thinned == (0, 1.0)


def _known_limit_family(limit, unit=1.0):
    """A ShellFamily whose fit passes exactly below ``limit``, recording the values fitted."""
    from types import SimpleNamespace

    from cabbage.cad.shell import ShellCheck

    calls = []
    fam = object.__new__(ShellFamily)
    fam.sheet = SimpleNamespace(mean_edge=unit)

    def fit(t):
        calls.append(t)
        ok = t < limit
        return ShellCheck(t, 0 if ok else 1, 0)

    fam.fit = fit
    return fam, calls


@pytest.mark.parametrize("limit", [0.0, 1e-4, 0.003, 0.3, 0.999, 3.7])
def test_largest_safe_against_a_known_limit(limit):
    """With a fit that passes exactly below ``limit``, the search returns a checked value just
    below it (within its logarithmic resolution and the rounding to 4 digits), or 0 when
    nothing down to the floor passes; it never fits a value at or above the one asked."""
    from cabbage.cad.shell import BISECTION_STEPS, SEARCH_FLOOR

    fam, calls = _known_limit_family(limit, unit=0.5)
    asked = 10.0
    safe = fam.largest_safe(asked)
    assert max(calls) < asked
    if limit <= 0.5 * SEARCH_FLOOR:
        assert safe == 0.0 and min(calls) >= 0.5 * 0.5 * SEARCH_FLOOR
        assert len(calls) <= 12
    else:
        assert 0.0 < safe < limit
        assert limit / safe <= 2.0 ** (2.0 ** -BISECTION_STEPS) * (1 + 1e-3)
        assert fam.fit(safe).ok and calls[-2] == safe  # the value returned was checked
        assert len(calls) <= 20


@pytest.mark.parametrize("limit", [0.0213, 0.25, 0.999])
def test_largest_safe_does_not_depend_on_the_thickness_asked(limit):
    """The search runs on a ladder fixed by the form: any thickness asked above the limit
    gives the same answer, bit for bit, and about the same number of fits."""
    answers, counts = set(), []
    for asked in (limit * 1.0001, limit * 1.5, 1.0, 5.0, 1000.0, 1e9):
        fam, calls = _known_limit_family(limit, unit=0.07)
        answers.add(fam.largest_safe(asked))
        counts.append(len(calls))
    assert len(answers) == 1 and 0.0 < answers.pop() < limit
    assert max(counts) <= 20


def test_refusal_names_the_search_floor_and_the_quads_no_thickness_can_offset():
    from cabbage.cad.shell import ShellCheck, refusal

    one = str(refusal(ShellCheck(0.02, 5, 0), "both", 0.0, floor=7.1e-5, unfit=1))
    assert "no thickness down to 7.1e-05 works" in one
    assert "(1 quad of the quad sheet is folded so sharply" in one and "its patches" in one
    many = str(refusal(ShellCheck(0.02, 5, 0), "both", 0.0, floor=7.1e-5, unfit=3))
    assert "(3 quads of the quad sheet are folded" in many
    assert "quad sheet" not in str(refusal(ShellCheck(0.02, 5, 0), "both", 0.0))
    assert str(refusal(ShellCheck(0.02, 5, 0), "both", 0.011, unfit=3)).endswith(
        "the largest thickness that works is 0.011")


def test_refusal_after_subdivision_says_to_convert_without_it():
    from cabbage.cad.shell import ShellCheck, refusal

    err = refusal(ShellCheck(0.02, 5, 0), "both", 0.0, " (after --subdivide 1: convert without it)")
    assert "no thickness down to" in str(err) and str(err).endswith("convert without it)")
    assert "\n" not in str(err)


# ----------------------------------------------------------------------------- NURBS


def test_bilinear_flux_unit_cube():
    P = np.array([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0),
                  (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)], dtype=float)
    Q = np.array([(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4),
                  (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)])
    nets = [P[[[a, d], [b, c]]] for a, b, c, d in Q]
    assert sum(bezier_flux(n) for n in nets) == pytest.approx(1.0, rel=1e-12)
    t = np.linspace(0, 1, 4)[:, None, None]
    s_ = t.transpose(1, 0, 2)
    cubic = [(1 - t) * (1 - s_) * n[0, 0] + t * (1 - s_) * n[1, 0] + (1 - t) * s_ * n[0, 1]
             + t * s_ * n[1, 1] for n in nets]
    assert sum(bezier_flux(c) for c in cubic) == pytest.approx(1.0, rel=1e-12)
    brep = quads_to_brep(P, Q)
    assert brep.IsValid and brep.IsSolid and len(brep.Faces) == 6
    assert np.allclose(bilinear_nets(P, Q)[0], P[[[0, 1], [3, 2]]])


def test_open_quad_mesh_is_not_a_solid():
    x, y = np.meshgrid(np.linspace(0, 1, 4), np.linspace(0, 1, 4), indexing="ij")
    V = np.c_[x.ravel(), y.ravel(), np.zeros(16)]
    with pytest.raises(MeshError, match="not closed"):
        quads_to_brep(V, grid_quads(4, 4))


@pytest.fixture(scope="module")
def converted(disk, tmp_path_factory):
    V, F = disk
    out = tmp_path_factory.mktemp("cad")
    result = convert(V, F, thickness=0.05, side="outer")
    paths = {k: out / name for k, name in
             [("3dm", "leaf.3dm"), ("quads", "q.obj"), ("solid", "s.obj"), ("stl", "s.stl")]}
    write_outputs(result, out_3dm=paths["3dm"], quads_obj=paths["quads"],
                  solid_obj=paths["solid"], stl=paths["stl"])
    return result, paths


def test_3dm_reads_back_as_valid_closed_solid(converted):
    result, paths = converted
    report = read_3dm(paths["3dm"])
    assert report.n_breps == 1 and report.valid and report.solid
    assert report.n_faces == result.solid.Q.shape[0] and report.degree == 3
    # the patches' exact volume against the sampled one and against area x thickness
    assert report.volume == pytest.approx(result.volume, rel=0.01)
    assert report.volume == pytest.approx(result.area * 0.05, rel=0.02)


def test_a_form_far_from_the_origin_converts_like_one_at_it(disk, converted, tmp_path):
    # openNURBS keeps a mesh's vertices in single precision: built where it lies, the Brep of
    # a form 1e5 from the origin lost its shape (the Brep's vertices missed the quads')
    result, _ = converted
    V, F = disk
    shift = np.array([1e5, -2e5, 3e4])
    far = convert(V + shift, F, thickness=0.05, side="outer")
    # an STL (32-bit) of it would be wrecked: refused before any file is written
    with pytest.raises(MeshError, match=r"cannot write 'far.stl': \.stl stores coordinates"):
        write_outputs(far, out_3dm=tmp_path / "far.3dm", stl=tmp_path / "far.stl")
    assert list(tmp_path.iterdir()) == []
    write_outputs(far, out_3dm=tmp_path / "far.3dm")
    report = read_3dm(tmp_path / "far.3dm")
    assert report.n_breps == 1 and report.valid and report.solid
    assert far.volume == pytest.approx(result.volume, rel=1e-6)
    assert report.volume == pytest.approx(read_3dm(converted[1]["3dm"]).volume, rel=1e-6)
    import rhino3dm

    sheet = [o.Geometry for o in rhino3dm.File3dm.Read(str(tmp_path / "far.3dm")).Objects
             if isinstance(o.Geometry, rhino3dm.Mesh)][0]  # the hidden quad sheet, exact
    got = np.array([[p.X, p.Y, p.Z] for p in (sheet.Vertices.Point3dAt(i)
                                              for i in range(len(sheet.Vertices)))])
    assert np.array_equal(got, far.sheet.V)
    box = far.brep.GetBoundingBox()
    near = result.brep.GetBoundingBox()
    for a, b, c in ((box.Min, near.Min, shift), (box.Max, near.Max, shift)):
        assert np.allclose([a.X - b.X, a.Y - b.Y, a.Z - b.Z], c, rtol=0, atol=1e-6)


def test_3dm_patches_close_the_solid(converted):
    import rhino3dm
    import trimesh

    _, paths = converted
    model = rhino3dm.File3dm.Read(str(paths["3dm"]))
    (brep,) = [o.Geometry for o in model.Objects if isinstance(o.Geometry, rhino3dm.Brep)]
    # sample every face of the file on a grid over its domain and weld the samples: the mesh is
    # watertight only if neighbouring patches agree along their whole shared boundary
    g = np.linspace(0, 1, 5)
    nets = []
    for face in brep.Faces:
        s = face.UnderlyingSurface()
        du, dv = s.Domain(0), s.Domain(1)
        pts = [[s.PointAt(du.T0 + a * (du.T1 - du.T0), dv.T0 + b * (dv.T1 - dv.T0))
                for b in g] for a in g]
        grid = np.array([[(p.X, p.Y, p.Z) for p in row] for row in pts])
        nets.append(grid[::-1] if face.OrientationIsReversed else grid)
    samples = np.array(nets)
    V, T = _weld_grids(samples)
    m = trimesh.Trimesh(V, T, process=False)
    assert m.is_watertight and m.is_winding_consistent
    mids = np.array([[*_pt(e.PointAt(0.5 * (e.Domain.T0 + e.Domain.T1)))] for e in brep.Edges])
    from scipy.spatial import cKDTree

    d, _ = cKDTree(V).query(mids)
    assert d.max() < 1e-9


def _pt(p):
    return p.X, p.Y, p.Z


def _weld_grids(G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weld (m, k, k, 3) sample grids into one triangle mesh (points within 1e-9 merged)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    m, k = G.shape[0], G.shape[1]
    flat = G.reshape(-1, 3)
    pairs = cKDTree(flat).query_pairs(1e-9, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(flat),) * 2)
    _, label = connected_components(graph, directed=False)
    idx = np.arange(k * k).reshape(k, k)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    local = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    T = (local[None] + (np.arange(m) * k * k)[:, None, None]).reshape(-1, 3)
    V = np.zeros((label.max() + 1, 3))
    V[label] = flat
    return V, label[T]


def test_stl_is_watertight_and_clean(converted):
    import trimesh

    result, paths = converted
    m = trimesh.load(paths["stl"], process=True)
    assert m.is_watertight and m.is_winding_consistent
    assert m.volume == pytest.approx(result.area * 0.05, rel=0.02)
    assert not self_intersecting_faces(np.asarray(m.vertices), np.asarray(m.faces)).any()


def test_quad_obj_rim_follows_the_input(converted, disk):
    import trimesh

    V, F = disk
    result, paths = converted
    q = trimesh.load(paths["quads"], process=False, maintain_order=True)
    assert np.allclose(np.asarray(q.vertices), result.sheet.V, atol=1e-6)
    assert boundary_deviation(result.sheet.V, result.sheet.Q, V, F) < 0.15 * result.sheet.mean_edge


def test_flat_patches_follow_the_quads(disk, tmp_path):
    V, F = disk
    result = convert(V, F, 0.04, smooth=False)
    write_outputs(result, out_3dm=tmp_path / "flat.3dm")
    report = read_3dm(tmp_path / "flat.3dm")
    assert report.valid and report.solid and report.degree == 1
    exact = sum(bezier_flux(b) for b in bilinear_nets(result.solid.V, result.solid.Q))
    assert report.volume == pytest.approx(exact, rel=1e-7)  # the file holds these patches
    assert report.volume == pytest.approx(result.area * 0.04, rel=0.02)


def _step_entities(path) -> dict[int, str]:
    text = open(path, encoding="ascii").read()
    data = text.split("DATA;", 1)[1].rsplit("ENDSEC;", 1)[0]
    out = {}
    for stmt in data.split(";\n"):
        stmt = stmt.strip()
        if stmt:
            num, body = stmt.split("=", 1)
            out[int(num[1:])] = body
    return out


@pytest.fixture(scope="module")
def small_solid():
    V, F = ruffled_disk(h=0.12)
    fam = ShellFamily(quad_remesh(V, F), "both")
    return fam.solid(0.05), fam.nets(0.05)


@pytest.mark.parametrize("units, rhino, si", [("mm", "Millimeters", ".MILLI."),
                                              ("cm", "Centimeters", ".CENTI."),
                                              ("m", "Meters", "$")])
def test_files_declare_the_units_asked_for(converted, tmp_path, units, rhino, si):
    import rhino3dm

    result, _ = converted
    write_outputs(result, out_3dm=tmp_path / "a.3dm", step=tmp_path / "a.step", units=units)
    model = rhino3dm.File3dm.Read(str(tmp_path / "a.3dm"))
    assert model.Settings.ModelUnitSystem == getattr(rhino3dm.UnitSystem, rhino)
    scale = {"mm": 1.0, "cm": 10.0, "m": 1000.0}[units]  # the tolerance is 0.001 mm in each
    assert model.Settings.ModelAbsoluteTolerance * scale == pytest.approx(1e-3)
    text = (tmp_path / "a.step").read_text()
    assert f"( LENGTH_UNIT() NAMED_UNIT(*) SI_UNIT({si},.METRE.) )" in text
    assert text.count("LENGTH_UNIT()") == 1


def test_unknown_units_are_refused(converted, tmp_path):
    result, _ = converted
    with pytest.raises(ParameterError, match="units 'in': allowed mm, cm, m"):
        write_outputs(result, out_3dm=tmp_path / "a.3dm", units="in")
    assert list(tmp_path.iterdir()) == []


def test_step_file_is_a_closed_shell(small_solid, tmp_path):
    import re

    s, nets = small_solid
    path = tmp_path / "s.step"
    assert write_step(path, s.V, s.Q, nets) == s.Q.shape[0]
    ent = _step_entities(path)
    kinds = [body.split("(", 1)[0] for body in ent.values()]
    assert kinds.count("ADVANCED_FACE") == s.Q.shape[0]
    assert kinds.count("CLOSED_SHELL") == 1 and kinds.count("MANIFOLD_SOLID_BREP") == 1
    uses: dict[int, list[str]] = {}
    for body in ent.values():
        if body.startswith("ORIENTED_EDGE"):
            m = re.match(r"ORIENTED_EDGE\('',\*,\*,#(\d+),\.(T|F)\.\)", body)
            uses.setdefault(int(m.group(1)), []).append(m.group(2))
    assert len(uses) == kinds.count("EDGE_CURVE")
    assert all(sorted(v) == ["F", "T"] for v in uses.values())
    assert kinds.count("VERTEX_POINT") - len(uses) + s.Q.shape[0] == 2


@pytest.mark.parametrize("smooth", [True, False])
def test_step_reads_back_in_opencascade(small_solid, tmp_path, smooth):
    pytest.importorskip("gmsh")  # optional [step] extra: the reader; the writer needs nothing
    s, nets = small_solid
    path = tmp_path / "s.step"
    write_step(path, s.V, s.Q, nets if smooth else None)
    n, vol = read_step_volume(path)
    B = nets if smooth else np.stack([s.V[[[a, d], [b, c]]] for a, b, c, d in s.Q])
    exact = sum(bezier_flux(b) for b in B)
    assert n == 1 and vol == pytest.approx(exact, rel=1e-9)


# ----------------------------------------------------------------------------- refusals


def _self_crossing_strip():
    """A band wound 1.2 times round with its overlap tilted the other way: it crosses itself."""
    nu, nv = 90, 6
    th = np.linspace(0.0, 2.4 * np.pi, nu)
    z = np.linspace(0.0, 1.0, nv)
    T, Z = np.repeat(th, nv), np.tile(z, nu)
    r = 1.0 + 0.3 * (Z - 0.5) * (T / np.pi - 1.2)
    V = np.c_[r * np.cos(T), r * np.sin(T), Z]
    Q = grid_quads(nu, nv)
    return V, np.concatenate([Q[:, [0, 1, 2]], Q[:, [0, 2, 3]]])


def test_bad_inputs_refused():
    import trimesh

    sphere = trimesh.creation.icosphere(3)
    with pytest.raises(MeshError, match="closed"):
        check_input(sphere.vertices, sphere.faces)
    V, F = ruffled_disk(h=0.1)
    with pytest.raises(MeshError, match="too coarse"):
        check_input(V[:20], F[np.all(F < 20, axis=1)])
    e = polygon_edges(F, V.shape[0])
    a, b = e.E[np.flatnonzero(e.EH[:, 1] >= 0)[0]]
    V2 = np.vstack([V, [[0, 0, 1.0]]])
    F2 = np.vstack([F, [[a, b, V.shape[0]]]])
    with pytest.raises(MeshError, match="non-manifold"):
        check_input(V2, F2)
    with pytest.raises(MeshError, match="non-finite"):
        check_input(np.where(np.arange(V.shape[0])[:, None] == 3, np.nan, V), F)
    Vm, Fm = mobius_band()
    with pytest.raises(MeshError, match="non-orientable"):
        convert(Vm, Fm, 0.05, side="outer")
    Vc, Fc = _self_crossing_strip()
    with pytest.raises(MeshError, match="cross other faces"):
        convert(Vc, Fc, 0.01)
    for bad in (0.0, -1.0, float("nan"), True):
        with pytest.raises(ParameterError, match="thickness"):
            convert(V, F, bad)


def test_cli_refuses_with_one_line(tmp_path, capsys, monkeypatch):
    import trimesh

    import cabbage.cli
    from cabbage.cli import main

    monkeypatch.setattr(cabbage.cli, "COMMANDS", ("cad",))  # only this command's module

    sphere = trimesh.creation.icosphere(2)
    path = tmp_path / "ball.obj"
    sphere.export(path)
    status = main(["cad", str(path), "--thickness", "0.1", "--out", str(tmp_path / "x.3dm")])
    err = capsys.readouterr().err.strip()
    assert status == 2 and "closed" in err and len(err.splitlines()) == 1
    status = main(["cad", str(path), "--thickness", "0.1", "--out", str(tmp_path / "x.stl")])
    assert status == 2 and ".3dm" in capsys.readouterr().err
    V, F = ruffled_disk(h=0.08)
    sheet = tmp_path / "leaf.obj"
    trimesh.Trimesh(V, F, process=False).export(sheet)
    status = main(["cad", str(sheet), "--out", str(tmp_path / "leaf.3dm")])
    err = capsys.readouterr().err.strip()
    assert status == 2 and "--thickness" in err and len(err.splitlines()) == 1
    status = main(["cad", str(sheet), "--thickness", "0.01", "--out",
                   str(tmp_path / "no" / "leaf.3dm")])
    assert status == 2 and "does not exist" in capsys.readouterr().err
    # every output is checked before the work: nothing is written when one cannot be
    (tmp_path / "dir.stl").mkdir()
    for stl, words in ((tmp_path / "dir.stl", "is a folder"),
                       ("/proc/cabbage-test.stl", "is not writable")):
        status = main(["cad", str(sheet), "--thickness", "0.01", "--out",
                       str(tmp_path / "early.3dm"), "--stl", str(stl)])
        err = capsys.readouterr().err.strip()
        assert status == 2 and words in err and len(err.splitlines()) == 1
        assert not (tmp_path / "early.3dm").exists()
    # two outputs on one file, or an output over the input, would lose one of them
    for extra, words in ((["--quads", str(tmp_path / "s.obj"), "--solid-mesh",
                           str(tmp_path / "s.obj")], "--quads and --solid-mesh name the same"),
                         (["--quads", str(sheet)], "--quads would overwrite the input mesh")):
        status = main(["cad", str(sheet), "--thickness", "0.01", "--out",
                       str(tmp_path / "early.3dm"), *extra])
        err = capsys.readouterr().err.strip()
        assert status == 2 and words in err and len(err.splitlines()) == 1
        assert not (tmp_path / "early.3dm").exists() and not (tmp_path / "s.obj").exists()
    out = tmp_path / "leaf.3dm"
    step = tmp_path / "leaf.step"
    status = main(["cad", str(sheet), "--thickness", "0.04", "--out", str(out), "--quiet",
                   "--flat", "--step", str(step)])
    report = read_3dm(out)
    assert status == 0 and report.solid and report.valid and report.degree == 1
    kinds = [b.split("(", 1)[0] for b in _step_entities(step).values()]
    assert kinds.count("ADVANCED_FACE") == report.n_faces


def test_cli_takes_the_thickness_a_ply_records(tmp_path, capsys, monkeypatch):
    import cabbage.cli
    from cabbage.cli import main
    from cabbage.mesh.io import read_mesh, write_mesh

    monkeypatch.setattr(cabbage.cli, "COMMANDS", ("cad",))
    V, F = ruffled_disk(h=0.08)
    ply = tmp_path / "leaf.ply"
    write_mesh(ply, V, F, shell_thickness=0.03)
    assert read_mesh(ply).shell_thickness == 0.03
    write_mesh(tmp_path / "plain.ply", V, F)
    assert read_mesh(tmp_path / "plain.ply").shell_thickness is None
    out = tmp_path / "leaf.3dm"
    assert main(["cad", str(ply), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "thickness 0.03 (both)" in text and "per 1,000 input vertices" in text
    report = read_3dm(out)
    assert report.valid and report.solid
    # --thickness wins over the recorded value
    assert main(["cad", str(ply), "--thickness", "0.02", "--out", str(out), "--quiet"]) == 0
    assert read_3dm(out).volume == pytest.approx(report.volume * 2 / 3, rel=0.02)


# ----------------------------------------------------------------------------- shell_thickness


def test_shell_thickness_parameter_and_collision_radius():
    from cabbage.collision.corrective import SHELL_MAX, SHELL_RN_PER_THICKNESS, shell_normal_radius
    from cabbage.params import Params
    from cabbage.scene import Scene

    assert Params().shell_thickness is None
    assert Params(shell_thickness=0.02).shell_thickness == 0.02
    for bad in (0.0, -0.01):
        with pytest.raises(ParameterError, match="shell_thickness"):
            Params(shell_thickness=bad)
    assert Params().replace(shell_thickness="0.03").shell_thickness == 0.03
    assert Params(shell_thickness=0.03).replace(shell_thickness="none").shell_thickness is None
    # the collider's normal radius follows the thickness, in L0
    assert shell_normal_radius(0.25, None, 0.2) == 0.25
    assert shell_normal_radius(0.25, 0.01, 0.2) == 0.25  # thin: the default is enough
    assert shell_normal_radius(0.25, SHELL_MAX * 0.2, 0.2) == pytest.approx(
        SHELL_RN_PER_THICKNESS * SHELL_MAX)
    assert shell_normal_radius(0.25, SHELL_MAX * 0.2, 0.2) > 0.25
    with pytest.raises(ParameterError, match="too thick"):
        shell_normal_radius(0.25, 1.01 * SHELL_MAX * 0.2, 0.2)
    text = Scene(params=Params(shell_thickness=0.02)).to_toml()
    assert "shell_thickness = 0.02" in text
    assert Scene.from_dict(__import__("tomllib").loads(text)).params.shell_thickness == 0.02


def test_shell_thickness_keeps_sheets_apart_in_the_growth():
    from cabbage.mesh.shapes import make_shape
    from cabbage.params import Params
    from cabbage.simulation import Simulation

    V, F = make_shape("disk")
    sim = Simulation.from_arrays(V, F, params=Params(shell_thickness=0.1 * 0.184))
    with pytest.raises(ParameterError, match="too thick"):
        sim.set_params(shell_thickness=1.0)
    with pytest.raises(ParameterError, match="too thick"):
        Simulation.from_arrays(V, F, params=Params(shell_thickness=1.0))


def test_the_cli_offers_the_units_the_writers_know():
    from cabbage.cad.nurbs import UNITS_3DM
    from cabbage.cad.step import STEP_UNITS
    from cabbage.commands.cad import UNITS

    assert set(UNITS) == set(UNITS_3DM) == set(STEP_UNITS)


def test_the_thickness_that_works_does_not_depend_on_the_first_one_tried():
    # The shell's welded tessellation was built at the first thickness checked: a huge one
    # welded nearly every sample together, and every later check of the search failed
    # ("no thickness down to ... works" on a gently curled strip).
    pitch = 0.12
    V, F = curled_strip(pitch=pitch, r0=0.3, h=0.05)
    limits = []
    for asked in (2.5 * pitch, 1e3, 1e7):
        with pytest.raises(MeshError, match="largest thickness that works is") as info:
            convert(V, F, asked, side="outer")
        limits.append(float(str(info.value).rsplit(" ", 1)[1]))
    assert limits[0] == limits[1] == limits[2]


def test_a_thickness_far_below_the_part_size_is_refused_in_one_line():
    V, F = curled_strip(pitch=0.12, r0=0.3, h=0.05)
    size = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    with pytest.raises(ParameterError) as info:
        convert(V, F, 1e-9 * size, side="outer")
    assert "too thin for a part" in str(info.value) and "\n" not in str(info.value)
    assert convert(V, F, 1e-5 * size, side="outer").thickness == 1e-5 * size
