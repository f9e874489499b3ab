"""Spatial hash and corrective collision (SPEC section 1, stage 7).

The hash is checked against brute-force distance tests; the collision forces and the whole
corrective pass against slow NumPy/Python references written straight from the SPEC formulas.
"""

from __future__ import annotations

import numpy as np
import pytest

from cabbage.collision.corrective import (
    collision_forces,
    corrective_collision,
    rim_normal_radii,
    tangent_radii,
)
from cabbage.collision.spatial_hash import (
    build_hash,
    neighbour_lists,
    neighbourhood_max,
    pairs_within,
    query_ball,
)
from cabbage.errors import MeshError, ParameterError
from cabbage.mesh.adjacency import (
    csr_one_ring,
    csr_vertex_faces,
    edge_table,
    vertex_normals,
)

RN = 0.25  # SPEC: rn = 0.25 L0
RT = 0.9  # SPEC: rt = 0.9 median incident edge length


# ----------------------------------------------------------------------------------------------
# meshes


def lattice(nx: int, ny: int, h: float = 1.0, jitter: float = 0.0, seed: int = 0):
    """Triangular lattice of nx * ny vertices, edge h, in the plane z = 0 (in-plane jitter)."""
    j, i = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    x = (i + 0.5 * (j % 2)).ravel() * h
    y = (j * np.sqrt(3) / 2).ravel() * h
    V = np.stack([x, y, np.zeros_like(x)], axis=1)
    rng = np.random.default_rng(seed)
    V[:, :2] += rng.uniform(-jitter, jitter, (V.shape[0], 2)) * h
    F = []
    for r in range(ny - 1):
        for c in range(nx - 1):
            a = r * nx + c
            b, cc, d = a + 1, a + nx, a + nx + 1
            F += [[a, b, cc], [b, d, cc]] if r % 2 == 0 else [[a, b, d], [a, d, cc]]
    return V, np.array(F, dtype=np.int64)


def join(*meshes):
    Vs, Fs, off = [], [], 0
    for V, F in meshes:
        Vs.append(V)
        Fs.append(F + off)
        off += V.shape[0]
    return np.vstack(Vs), np.vstack(Fs)


def two_sheets(gap: float, aligned: bool = False, h_top: float = 1.0):
    """A 20 x 20 sheet at z = 0 and a smaller one at z = gap above its middle."""
    if aligned:
        A = lattice(20, 20)
        B = lattice(14, 14)
        shift = np.array([3.0, 3 * np.sqrt(3) / 2 * 2, gap])  # onto lattice points of A
    else:
        A = lattice(20, 20, jitter=0.08, seed=1)
        m = int(round(14 / h_top))
        B = lattice(m, m, h=h_top, jitter=0.08, seed=2)
        shift = np.array([3.3, 2.9, gap])
    V, F = join(A, (B[0] + shift, B[1]))
    return V, F, A[0].shape[0]


def mobius(nu: int = 60, nv: int = 7, radius: float = 10.0, width: float = 3.0):
    """Möbius band, edges about 1: the seam glues (u = 2 pi, v) to (u = 0, -v)."""
    u = np.arange(nu) * 2 * np.pi / nu
    v = np.linspace(-width, width, nv)
    U, W = np.meshgrid(u, v, indexing="ij")
    r = radius + W * np.cos(U / 2)
    V = np.stack([r * np.cos(U), r * np.sin(U), W * np.sin(U / 2)], axis=-1).reshape(-1, 3)

    def vid(a, b):
        if a == nu:  # across the seam the band comes back flipped
            return nv - 1 - b
        return a * nv + b

    F = []
    for a in range(nu):
        for b in range(nv - 1):
            p, q = vid(a, b), vid(a, b + 1)
            s, t = vid(a + 1, b), vid(a + 1, b + 1)
            F += [[p, s, q], [q, s, t]]
    return V, np.array(F, dtype=np.int64), U.ravel(), W.ravel()


def tables(V, F):
    n = V.shape[0]
    E = edge_table(F, n).E
    ptr, idx = csr_one_ring(E, n)
    fptr, fidx = csr_vertex_faces(F, n)
    return E, ptr, idx, fptr, fidx


# ----------------------------------------------------------------------------------------------
# references (slow and obvious)


def brute_pairs(P, r):
    d2 = ((P[:, None, :] - P[None, :, :]) ** 2).sum(-1)
    i, j = np.nonzero(np.triu(d2 < r * r, 1))
    return np.stack([i, j], 1)


def ref_forces(V, N, E, rn, rt, k):
    """O(n^2) eq. 10-11: forces, event counts and the number of event pairs."""
    n = V.shape[0]
    d = V[None, :, :] - V[:, None, :]  # d[i, j] = v_j - v_i
    d2 = (d * d).sum(-1)
    a = (d * N[:, None, :]).sum(-1)  # d . n_i
    Rt = np.maximum(rt[:, None], rt[None, :])
    rn = np.broadcast_to(np.asarray(rn, dtype=float), (n,))
    Rn = np.maximum(rn[:, None], rn[None, :])
    p = a * a / Rn**2 + (d2 - a * a) / Rt**2  # p[i, j] = p_ij
    adj = np.eye(n, dtype=bool)
    adj[E[:, 0], E[:, 1]] = adj[E[:, 1], E[:, 0]] = True
    hit = (p < 1.0) & ~adj
    event = hit | hit.T
    dist = np.sqrt(d2)
    w = np.where(hit & (dist > 0), k * (1.0 - p) / np.where(dist > 0, dist, 1.0), 0.0)
    f = -(w[:, :, None] * d).sum(1)
    return f, event.sum(1), int(np.triu(event, 1).sum())


def ref_corrective(V, F, E, rn, rt_factor, k, beta, gamma, cap):
    """The whole pass, from the SPEC text, with Python loops."""
    n = V.shape[0]
    fptr, fidx = csr_vertex_faces(F, n)
    N = vertex_normals(V, F, fptr, fidx)
    nbrs = [[] for _ in range(n)]
    for a, b in E:
        nbrs[a].append(b)
        nbrs[b].append(a)
    rt = np.array(
        [rt_factor * np.median([np.linalg.norm(V[j] - V[i]) for j in nbrs[i]]) for i in range(n)]
    )
    f, events, _ = ref_forces(V, N, E, rn, rt, k)
    V1 = V.copy()
    for i in range(n):
        g = (1 - beta) * f[i] + beta * np.mean(f[nbrs[i]], axis=0)
        if np.linalg.norm(g) > cap:
            g = g * cap / np.linalg.norm(g)
        V1[i] = V[i] + g
    V2 = V1.copy()
    for v in range(n):
        if events[v] == 0 and any(events[w] > 0 for w in nbrs[v]):
            u = V1 - V
            V2[v] = V[v] + u[v] + gamma * (u[nbrs[v]].mean(axis=0) - u[v])
    return V2, events


def run(V, F, **kw):
    E, ptr, idx, fptr, fidx = tables(V, F)
    return corrective_collision(V, F, E, ptr, idx, fptr, fidx, **kw)


def raw(V, F, k=0.3, rt=None, rim=False):
    E, ptr, idx, fptr, fidx = tables(V, F)
    N = vertex_normals(V, F, fptr, fidx)
    if rt is None:
        rt = tangent_radii(V, ptr, idx, RT)
    rn = rim_normal_radii(RN, rt, ptr, fptr) if rim else RN
    return collision_forces(V, N, ptr, idx, rn, rt, k), (E, N, rt)


# ----------------------------------------------------------------------------------------------
# spatial hash


def clouds():
    rng = np.random.default_rng(7)
    yield "uniform", rng.uniform(-3, 5, (500, 3))
    yield (
        "clustered",
        np.concatenate([rng.normal(c, 0.3, (120, 3)) for c in rng.uniform(0, 4, (4, 3))]),
    )
    lat = np.stack(np.meshgrid(*[np.arange(7.0)] * 3, indexing="ij"), -1).reshape(-1, 3)
    yield "integer lattice (points on cell faces)", lat
    dup = rng.uniform(0, 2, (100, 3))
    yield "duplicates", np.vstack([dup, dup[:40]])
    yield "far from the origin", rng.uniform(0, 3, (300, 3)) + np.array([1e4, -2e4, 3e3])
    yield "flat", np.column_stack([rng.uniform(0, 10, (400, 2)), np.zeros(400)])
    far = rng.uniform(60, 62, (150, 3))
    yield "two far clusters", np.vstack([rng.uniform(0, 2, (150, 3)), far])
    t = rng.uniform(0, 80, 300)
    yield "diagonal line", np.column_stack([t, t, -t]) + rng.normal(0, 0.2, (300, 3))


RADII = [(1.0, 1.0), (0.7, 2.0), (0.5, 0.3), (1.0, 3.5)]


@pytest.mark.parametrize("name,P", list(clouds()), ids=[c[0] for c in clouds()])
@pytest.mark.parametrize("r,cell_over_r", RADII)
def test_pairs_within_equals_brute_force(name, P, r, cell_over_r):
    grid = build_hash(P, r * cell_over_r)
    got = pairs_within(P, r, grid)
    want = brute_pairs(P, r)
    assert got.shape == want.shape
    assert np.array_equal(got, want)


def test_pairs_within_on_mesh_vertices():
    V, F, _ = two_sheets(0.1)
    V = V.copy()
    V[:, 2] += 0.3 * np.sin(V[:, 0])
    for r in (0.5, 1.0, 1.7):
        assert np.array_equal(pairs_within(V, r), brute_pairs(V, r))


def test_neighbour_lists_are_symmetric_and_exclude_self():
    P = np.random.default_rng(3).uniform(0, 4, (300, 3))
    nptr, nidx = neighbour_lists(P, 0.8)
    src = np.repeat(np.arange(300), np.diff(nptr))
    assert not np.any(src == nidx)
    fwd = set(zip(src.tolist(), nidx.tolist(), strict=True))
    assert fwd == {(b, a) for a, b in fwd}
    assert len(fwd) == 2 * brute_pairs(P, 0.8).shape[0]


def test_query_ball_inside_and_outside_the_box():
    rng = np.random.default_rng(5)
    P = rng.uniform(0, 5, (400, 3))
    g = build_hash(P, 1.0)
    fields = (g.cell, g.origin, g.strides, g.mask, g.start, g.order, g.ijk, g.P)
    out = np.empty(400, dtype=np.int64)
    for q in np.vstack([rng.uniform(-1.5, 6.5, (40, 3)), [[-3.0, -3.0, -3.0]]]):
        for r in (0.4, 1.0, 2.5):
            c = query_ball(q, r, *fields, out)
            want = np.nonzero(((P - q) ** 2).sum(1) < r * r)[0]
            assert np.array_equal(np.sort(out[:c]), want)
    # too small an output buffer: the count is still exact, only cap ids are written
    c = query_ball(P[0], 2.0, *fields, out[:3])
    assert c == np.count_nonzero(((P - P[0]) ** 2).sum(1) < 4.0) > 3


@pytest.mark.parametrize("sparse", [False, True])
def test_hash_layout_is_a_stable_counting_sort(sparse):
    rng = np.random.default_rng(11)
    P = rng.uniform(0, 6, (700, 3))
    if sparse:  # two clusters far apart: the bounding box is mostly empty, so it is hashed
        P[350:] += 500.0
    g = build_hash(P, 0.9)
    assert g.dense != sparse
    n_buckets = g.mask + 1
    assert n_buckets & g.mask == 0  # a power of two
    if sparse:
        assert n_buckets >= 2 * 700
    else:  # lexicographic cells of the bounding box, z fastest
        dims = np.floor((P.max(0) - P.min(0)) / 0.9).astype(int) + 1
        assert list(g.strides) == [dims[1] * dims[2], dims[2]] and n_buckets >= dims.prod()
    assert np.array_equal(np.sort(g.order), np.arange(700))
    assert np.array_equal(g.P, P[g.order])
    assert np.array_equal(g.ijk, np.floor((P[g.order] - P.min(0)) / 0.9).astype(np.int64))
    assert g.start[0] == 0 and g.start[-1] == 700 and np.all(np.diff(g.start) >= 0)
    bucket = (g.ijk[:, 0] * g.strides[0] + g.ijk[:, 1] * g.strides[1] + g.ijk[:, 2]) & g.mask
    slot_bucket = np.repeat(np.arange(n_buckets), np.diff(g.start))
    assert np.array_equal(bucket, slot_bucket)  # every slot sits in its cell's bucket
    same = slot_bucket[1:] == slot_bucket[:-1]
    assert np.all(g.order[1:][same] > g.order[:-1][same])  # stable: ids ascend in a bucket


def test_both_hash_modes_are_exercised_by_the_clouds():
    modes = {build_hash(P, r * c).dense for _, P in clouds() for r, c in RADII}
    assert modes == {True, False}


def test_hash_rejects_bad_input():
    with pytest.raises(MeshError, match=r"\(n, 3\)"):
        build_hash(np.zeros((4, 2)), 1.0)
    with pytest.raises(MeshError, match="NaN"):
        build_hash(np.array([[0.0, np.nan, 0.0]]), 1.0)
    with pytest.raises(ParameterError, match="cell"):
        build_hash(np.zeros((4, 3)), 0.0)
    with pytest.raises(ParameterError, match="radius"):
        pairs_within(np.zeros((4, 3)), -1.0)
    assert build_hash(np.zeros((0, 3)), 1.0).order.shape == (0,)


# ----------------------------------------------------------------------------------------------
# collision forces


def test_tangent_radii_are_scaled_medians():
    V, F = lattice(9, 8, jitter=0.2, seed=4)
    V[:, 2] = np.random.default_rng(4).normal(0, 0.2, V.shape[0])
    E, ptr, idx, _, _ = tables(V, F)
    rt = tangent_radii(V, ptr, idx, 0.7)
    for i in range(V.shape[0]):
        nb = idx[ptr[i] : ptr[i + 1]]
        want = 0.7 * np.median(np.linalg.norm(V[nb] - V[i], axis=1))
        assert rt[i] == pytest.approx(want, rel=1e-14)


@pytest.mark.parametrize("scene", ["sheets", "aligned", "fine top", "crumpled", "rim spheres"])
def test_forces_equal_brute_force(scene):
    if scene == "crumpled":  # a sheet folded onto itself: tilted normals, many hits
        V, F = lattice(16, 16, jitter=0.1, seed=9)
        x = V[:, 0].copy()
        V[:, 0] = 2.0 * np.cos(x / 2.2)
        V[:, 2] = 2.0 * np.sin(x / 2.2) * 0.12 + 0.05 * np.sin(3 * V[:, 1])
    else:
        V, F, _ = two_sheets(
            0.12, aligned=scene == "aligned", h_top=0.7 if scene == "fine top" else 1.0
        )
    rim = scene == "rim spheres"
    res, (E, N, rt) = raw(V, F, rim=rim)
    rn = RN
    if rim:  # boundary vertices (fewer faces than edges) get spheres of radius max(rn, rt)
        nf = np.bincount(F.ravel(), minlength=len(V))
        ne = np.bincount(E.ravel(), minlength=len(V))
        rn = np.where(ne > nf, np.maximum(RN, rt), RN)
        assert (rn > RN).sum() > 50
    f, events, n_pairs = ref_forces(V, N, E, rn, rt, 0.3)
    assert n_pairs > 20
    assert res.n_pairs == n_pairs
    assert np.array_equal(res.events, events)
    np.testing.assert_allclose(res.forces, f, rtol=0, atol=1e-13)


def test_adjacent_vertices_never_interact():
    # two triangles folded shut about their shared edge (0, 1): every vertex is within the
    # colliders of every other, but only the apexes 2 and 3 share no edge
    V = np.array([[0, 0, 0], [1, 0, 0], [0.5, 0.8, 0.0], [0.5, 0.8, 0.05]], dtype=float)
    F = np.array([[0, 1, 2], [0, 1, 3]])
    res, _ = raw(V, F)
    assert res.n_pairs == 1
    assert list(res.events) == [0, 0, 1, 1]
    assert np.all(res.forces[:2] == 0.0)
    # a crushed shared edge: its endpoints almost coincide, still no interaction
    V2 = np.array([[0, 0, 0], [1e-6, 0, 0], [0.5, 1, 0], [0.5, -1, 0]], dtype=float)
    res2, _ = raw(V2, F)
    assert res2.n_pairs == 0 and np.all(res2.forces == 0.0)


def test_net_force_vanishes_on_parallel_sheets():
    # Normals are exactly +-z on both sheets, so p_ij == p_ji: with max() of the two tangent
    # radii the pair forces are equal and opposite even though the sheets' edge lengths (and so
    # their rt) differ.
    V, F, _ = two_sheets(0.1, h_top=0.7)
    res, (_, N, rt) = raw(V, F)
    assert np.all(np.abs(N[:, 2]) == 1.0)
    assert np.ptp(rt) > 0.2  # the radii really differ between the sheets
    scale = np.abs(res.forces).sum()
    assert scale > 10.0
    np.testing.assert_allclose(res.forces.sum(0), 0.0, atol=1e-12 * scale)


def test_pair_forces_are_not_symmetric_for_tilted_normals():
    # What does hold when n_i != n_j: each force is central and repulsive; magnitudes differ,
    # so momentum is not conserved.  Two non-adjacent vertices with orthogonal normals.
    V = np.array(
        [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.15, 0.1, 0.1], [0.15, 1.1, 0.1], [0.15, 0.1, 1.1]]
    )
    F = np.array([[0, 1, 2], [3, 4, 5]])  # triangle 2 stands up: normals orthogonal
    res, (E, N, rt) = raw(V, F)
    f, _, _ = ref_forces(V, N, E, RN, rt, 0.3)
    np.testing.assert_allclose(res.forces, f, atol=1e-14)
    d = V[3] - V[0]
    assert np.linalg.norm(np.cross(res.forces[0], d)) < 1e-12 * np.linalg.norm(d)  # central
    assert res.forces[0] @ d < 0  # pushes 0 away from 3
    assert np.linalg.norm(res.forces.sum(0)) > 1e-3


def test_forces_are_invariant_under_rigid_motion():
    V, F, _ = two_sheets(0.12)
    V = V + 0.05 * np.sin(V[:, [1, 2, 0]])
    res, _ = raw(V, F)
    th = 0.7
    R = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    R = R @ np.array([[1, 0, 0], [0, np.cos(1.1), -np.sin(1.1)], [0, np.sin(1.1), np.cos(1.1)]])
    moved, _ = raw(V @ R.T + np.array([13.0, -7.0, 2.5]), F)
    assert np.array_equal(moved.events, res.events)
    np.testing.assert_allclose(moved.forces, res.forces @ R.T, atol=1e-12)


# ----------------------------------------------------------------------------------------------
# the corrective pass


def test_corrective_pass_equals_reference():
    V, F, _ = two_sheets(0.12, h_top=0.8)
    V = V + 0.03 * np.sin(2 * V[:, [1, 2, 0]])
    E = edge_table(F, V.shape[0]).E
    for k, beta, gamma, cap in [(0.3, 0.5, 0.5, RN), (1.0, 0.2, 0.8, 0.1), (0.1, 0.0, 0.0, RN)]:
        res = run(V, F, k=k, force_smoothing=beta, neighbour_smoothing=gamma, max_displacement=cap)
        want, events = ref_corrective(V, F, E, RN, RT, k, beta, gamma, cap)
        assert res.n_colliding_vertices == np.count_nonzero(events) > 0
        np.testing.assert_allclose(res.V_new, want, rtol=0, atol=1e-12)


def gaps(V, n_bottom):
    """Smallest and mean height of the top sheet over the bottom one."""
    return V[n_bottom:, 2].min() - V[:n_bottom, 2].max(), V[n_bottom:, 2].mean() - V[
        :n_bottom, 2
    ].mean()


@pytest.mark.parametrize("aligned", [True, False])
def test_close_sheets_are_pushed_apart(aligned):
    V, F, nA = two_sheets(0.1, aligned=aligned)
    E = edge_table(F, V.shape[0]).E
    L = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    prev_min, prev_mean = gaps(V, nA)
    pairs = []
    for _ in range(8):
        res = run(V, F, k=0.3)
        V = res.V_new
        g_min, g_mean = gaps(V, nA)
        assert g_min >= prev_min - 1e-12 and g_mean >= prev_mean - 1e-12  # never closer
        prev_min, prev_mean = g_min, g_mean
        pairs.append(res.n_pairs)
    assert pairs[0] > 100
    if aligned:  # vertex over vertex: the gap grows past the normal radius, then no contact
        assert g_min >= RN and pairs[-1] == 0
    else:
        # staggered vertices come to rest in each other's gaps, below rn but well apart; a few
        # pairs stay just inside each other's tangent radius (p close to 1, tiny force)
        assert g_min > 0.14 and pairs[-1] <= 0.05 * pairs[0]
    L2 = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    assert 0.8 < (L2 / L).min() and (L2 / L).max() < 1.25  # no blow-up, no crushed edge
    # the top sheet (all of it over the bottom one) moves nearly as one piece; the bottom one
    # is dented by at most a few rn where the top one lies
    assert np.ptp(V[nA:, 2]) < 0.5 * RN and np.ptp(V[:nA, 2]) < 3 * RN


def test_uncapped_stiff_collision_overshoots():
    # Why the displacement cap: at k = 1 without it the first pass throws the sheets far
    # further apart than the colliders' reach; with it each vertex moves at most rn.
    V, F, nA = two_sheets(0.1)
    free = run(V, F, k=1.0, max_displacement=100.0).V_new
    capped = run(V, F, k=1.0).V_new
    assert np.linalg.norm(free - V, axis=1).max() > 2 * RN
    assert np.linalg.norm(capped - V, axis=1).max() <= RN * (1 + 1e-12)
    assert gaps(capped, nA)[0] > 0.1


def test_far_sheets_and_a_flat_sheet_are_left_bit_for_bit():
    V, F, _ = two_sheets(1.5)
    res = run(V, F, k=1.0)
    assert res.n_pairs == 0 and res.n_colliding_vertices == 0
    assert np.array_equal(res.V_new, V) and res.V_new is not V
    for jitter in (0.0, 0.15):
        S, G = lattice(25, 25, jitter=jitter, seed=3)
        S[:, 2] = 7.0
        r = run(S, G)
        assert r.n_pairs == 0 and np.array_equal(r.V_new, S)
    # a gently curved sheet does not collide with itself either
    S, G = lattice(25, 25, jitter=0.1, seed=5)
    S[:, 2] = 1.5 * np.sin(S[:, 0] / 3.0) * np.cos(S[:, 1] / 4.0)
    assert run(S, G).n_pairs == 0


def test_deterministic_and_normals_can_be_passed_in():
    V, F, _ = two_sheets(0.1)
    V = V + 0.04 * np.cos(3 * V[:, [2, 0, 1]])
    E, ptr, idx, fptr, fidx = tables(V, F)
    a = corrective_collision(V, F, E, ptr, idx, fptr, fidx, 0.25, 0.9, 0.5)
    b = corrective_collision(V.copy(), F, E, ptr, idx, fptr, fidx, 0.25, 0.9, 0.5)
    N = vertex_normals(V, F, fptr, fidx)
    c = corrective_collision(V, F, E, ptr, idx, fptr, fidx, 0.25, 0.9, 0.5, normals=N)
    assert a.n_pairs > 0
    assert np.array_equal(a.V_new, b.V_new) and np.array_equal(a.V_new, c.V_new)
    assert a.n_pairs == b.n_pairs == c.n_pairs


def test_mobius_band():
    V, F, U, W = mobius()
    E, ptr, idx, fptr, fidx = tables(V, F)
    N = vertex_normals(V, F, fptr, fidx)
    np.testing.assert_allclose(np.linalg.norm(N, axis=1), 1.0, atol=1e-12)
    # the normal is orthogonal to the analytic tangents everywhere, across the seam too
    c, s, c2, s2 = np.cos(U), np.sin(U), np.cos(U / 2), np.sin(U / 2)
    r = 10.0 + W * c2
    tu = np.stack([-r * s - 0.5 * W * s2 * c, r * c - 0.5 * W * s2 * s, 0.5 * W * c2], 1)
    tv = np.stack([c2 * c, c2 * s, s2], 1)
    for t in (tu, tv):
        t = t / np.linalg.norm(t, axis=1, keepdims=True)
        assert np.abs((N * t).sum(1)).max() < 0.05
    res = corrective_collision(V, F, E, ptr, idx, fptr, fidx)
    assert res.n_pairs == 0 and np.array_equal(res.V_new, V)
    # squash the band flat: its layers now overlap; the pass must stay finite and act
    Q = V * np.array([1.0, 1.0, 0.04])
    out = corrective_collision(Q, F, E, ptr, idx, fptr, fidx, k=0.3)
    assert out.n_pairs > 0 and np.isfinite(out.V_new).all()
    NQ = vertex_normals(Q, F, fptr, fidx)
    _, events, n_pairs = ref_forces(Q, NQ, E, RN, tangent_radii(Q, ptr, idx, RT), 0.3)
    assert out.n_pairs == n_pairs
    moved = np.linalg.norm(out.V_new - Q, axis=1)
    assert moved[events > 0].max() <= RN * (1 + 1e-12)  # colliding vertices: capped push only


def test_bad_input_is_refused():
    V, F = lattice(5, 5)
    E, ptr, idx, fptr, fidx = tables(V, F)
    ok = (V, F, E, ptr, idx, fptr, fidx)
    with pytest.raises(ParameterError, match=r"k must be in \[0.1, 1\]"):
        corrective_collision(*ok, k=2.0)
    with pytest.raises(ParameterError, match="rn_factor"):
        corrective_collision(*ok, rn_factor=0.0)
    with pytest.raises(ParameterError, match="neighbour_smoothing"):
        corrective_collision(*ok, neighbour_smoothing=1.5)
    with pytest.raises(MeshError, match="V must be an"):
        corrective_collision(V[:, :2], *ok[1:])
    with pytest.raises(MeshError, match="NaN"):
        corrective_collision(np.where(V == V.max(), np.nan, V), *ok[1:])
    with pytest.raises(MeshError, match="one-ring"):
        corrective_collision(V, F, E, ptr[:-1], idx, fptr, fidx)
    with pytest.raises(MeshError, match="outside"):
        corrective_collision(V, F + 100, E, ptr, idx, fptr, fidx)
    with pytest.raises(MeshError, match="normals"):
        corrective_collision(*ok, normals=np.zeros((3, 3)))


def test_rim_spheres_hold_apart_rims_that_meet_edge_on():
    """Two sheets whose rims meet edge-on, one rim vertex 0.3 L0 along the other's normal:
    outside the thin ellipsoid (rn = 0.25), inside a rim sphere (rt about 0.9)."""
    A = lattice(6, 6)
    B = lattice(6, 6)
    # sheet B stands upright in the plane y = 2 over sheet A's interior; its rim (the lattice
    # row y = 0) runs at height 0.3
    Vb = np.stack([B[0][:, 0] + 0.5, np.full(len(B[0]), 2.0), B[0][:, 1] + 0.3], axis=1)
    V, F = join(A, (Vb, B[1]))
    off = run(V, F, k=0.3)
    on = run(V, F, k=0.3, rim_spheres=True)
    assert off.n_pairs == 0 and on.n_pairs > 0
    # the rim of B is pushed up, away from A
    rim_b = np.flatnonzero(np.isclose(V[:, 2], 0.3))
    assert len(rim_b) >= 4 and (on.V_new[rim_b, 2] > V[rim_b, 2]).any()


@pytest.mark.parametrize("spread", [1.0, 1e4])  # dense and hashed layouts
def test_neighbourhood_max_bounds_every_closer_value_and_answers_a_subset_alike(spread):
    rng = np.random.default_rng(3)
    P = rng.random((600, 3))
    P[300:] += spread  # (far apart: the hashed layout)
    values = rng.random(600)
    g = build_hash(P, 0.1)
    full = neighbourhood_max(g, values)
    d = np.linalg.norm(P[:, None] - P[None], axis=2)
    near_max = np.where(d < g.cell, values[None, :], -np.inf).max(axis=1)
    assert (full >= near_max).all() and (full >= values).all()
    some = rng.choice(600, 50, replace=False)
    assert np.array_equal(neighbourhood_max(g, values, some), full[some])
