"""The crossing check (``cabbage.collision.crossing``) against the exact judge
``cabbage.intersect``, and its pieces against slow references."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cabbage.collision.crossing import _exact_stage, crossing_faces, fan_tables, pair_radii
from cabbage.intersect import self_intersecting_faces
from cabbage.mesh.adjacency import csr_one_ring, edge_table
from cabbage.mesh.shapes import make_shape
from cabbage.mesh.surface import SurfaceMesh
from cabbage.params import Params
from cabbage.simulation import Simulation

SHAPES = ("disk", "annulus", "mobius", "punctured-torus")


def _mesh(V, F) -> SurfaceMesh:
    return SurfaceMesh.from_arrays(V, F)


def _check(V, F, **kw):
    m = _mesh(V, F)
    return crossing_faces(m.V[: m.nv], m.F[: m.nf], m.O, m.vcorner, m.valence, **kw)


@pytest.fixture(scope="module")
def grown():
    """Each shape grown (unguarded) to about 2,000 vertices, in L0 units."""
    out = {}
    for kind in SHAPES:
        V, F = make_shape(kind, seed=3)
        sim = Simulation.from_arrays(V, F, params=Params(seed=3, crossing_guard=False))
        sim.run(max_vertices=2000)
        m = sim.mesh
        out[kind] = (m.V[: m.nv].copy(), m.F[: m.nf].copy())
    return out


# ---------------------------------------------------------------------------------- the fans


def _slow_fan(F, v):
    """The faces around v in order, by walking shared edges in plain Python; (faces, closed)."""
    faces = [f for f in range(len(F)) if v in F[f]]
    by_edge: dict[int, list[int]] = {}
    for f in faces:
        for w in F[f]:
            if w != v:
                by_edge.setdefault(int(w), []).append(f)
    ends = [w for w, fs in by_edge.items() if len(fs) == 1]
    closed = not ends
    start = faces[0] if closed else by_edge[ends[0]][0]
    order = [start]
    prev_w = None if closed else ends[0]
    while len(order) < len(faces):
        f = order[-1]
        ws = [int(w) for w in F[f] if w != v]
        nxt_w = ws[0] if ws[1] == prev_w else ws[1]
        if prev_w is None:
            nxt_w = ws[1]
        g = [h for h in by_edge[nxt_w] if h != f]
        if not g:
            break
        order.append(g[0])
        prev_w = nxt_w
    return order, closed


def _same_cycle(a, b, closed):
    if len(a) != len(b):
        return False
    if not closed:
        return a == b or a == b[::-1]
    k = len(a)
    return any(a == (b[i:] + b[:i]) or a == (b[::-1][i:] + b[::-1][:i]) for i in range(k))


@pytest.mark.parametrize("kind", SHAPES)
def test_fan_walk_matches_a_slow_reference(grown, kind):
    V, F = grown[kind]
    m = _mesh(V, F)
    ptr, ring, fans, nface, closed, *_ = fan_tables(m.F[: m.nf], m.O, m.vcorner, m.valence,
                                                    m.nv, m.V[: m.nv])
    rng = np.random.default_rng(0)
    boundary = set(edge_table(F, len(V))[0][edge_table(F, len(V))[1][:, 1] < 0].ravel().tolist())
    sample = list(rng.choice(len(V), 40, replace=False)) + sorted(boundary)[:20]
    for v in sample:
        faces = fans[ptr[v]: ptr[v] + nface[v]].tolist()
        ref, ref_closed = _slow_fan(F, v)
        assert closed[v] == ref_closed and closed[v] == (v not in boundary)
        assert _same_cycle(faces, ref, ref_closed), v
        # consecutive ring vertices span the wedge's face
        for t in range(nface[v]):
            f = fans[ptr[v] + t]
            assert {int(ring[ptr[v] + t]), int(ring[ptr[v] + t + 1]), int(v)} == set(F[f])
        if closed[v]:
            assert ring[ptr[v]] == ring[ptr[v] + nface[v]]


def test_flat_regular_grid_is_certified_without_exact_tests():
    n = 12
    x, y = np.meshgrid(np.arange(n + 1.0), np.arange(n + 1.0))
    V = np.stack([x.ravel() + 0.5 * (y.ravel() % 2), y.ravel() * 0.866, 0 * x.ravel()], 1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    F = []
    for j in range(n):
        for i in range(n):
            a, b, c, d = idx[j, i], idx[j, i + 1], idx[j + 1, i + 1], idx[j + 1, i]
            F += [[a, b, c], [a, c, d]] if j % 2 else [[a, b, d], [b, c, d]]
    rep = _check(V, np.array(F))
    assert not rep.faces.any()
    assert rep.uncertified_fans == 0 and rep.close_faces == 0
    assert rep.uncertified_edges <= 0.02 * 3 * len(F)


# ------------------------------------------------------------------ agreement with the judge


@pytest.mark.parametrize("kind", SHAPES)
@pytest.mark.parametrize("noise", [0.0, 0.03, 0.1, 0.3])
def test_same_crossing_faces_as_the_exact_judge(grown, kind, noise):
    V, F = grown[kind]
    rng = np.random.default_rng(hash((kind, noise)) % 2**32)
    Vp = V + noise * rng.standard_normal(V.shape)
    rep = _check(Vp, F)
    ref = self_intersecting_faces(Vp, F)
    assert np.array_equal(rep.faces, ref)
    if noise >= 0.3:
        assert ref.any()  # the case is a real test of the crossing side
    pairs = {tuple(p) for p in rep.pairs.tolist()}
    assert all(rep.faces[f] and rep.faces[g] for f, g in pairs)
    assert set(np.flatnonzero(rep.faces)) == {f for p in pairs for f in p}


def _all_close_pairs(V, F, half, cover):
    """Every pair of non-neighbours within max(half_x + cover_y, half_y + cover_x), brute force."""
    E = edge_table(F, len(V))[0]
    ptr, idx = csr_one_ring(E, np.int64(len(V)))
    nb = [set(idx[ptr[i]: ptr[i + 1]].tolist()) for i in range(len(V))]
    out = []
    d = np.linalg.norm(V[:, None, :] - V[None, :, :], axis=2)
    r = np.maximum(half[:, None] + cover[None, :], half[None, :] + cover[:, None])
    xs, ys = np.nonzero(np.triu(d <= r, 1))
    for x, y in zip(xs.tolist(), ys.tolist(), strict=True):
        if y not in nb[x]:
            out.append((x, y))
    return np.array(out, dtype=np.int64).reshape(-1, 2)


@pytest.mark.parametrize("noise", [0.05, 0.3])
def test_pairs_from_a_list_give_the_same_answer_as_the_search(noise):
    V, F = make_shape("punctured-torus", seed=2)
    sim = Simulation.from_arrays(V, F, params=Params(crossing_guard=False))
    sim.run(max_vertices=1200)
    m = sim.mesh
    V, F = m.V[: m.nv].copy(), m.F[: m.nf].copy()
    V += noise * np.random.default_rng(5).standard_normal(V.shape)
    mm = _mesh(V, F)
    tables = fan_tables(mm.F[: mm.nf], mm.O, mm.vcorner, mm.valence, mm.nv, mm.V[: mm.nv])
    half, cover, _ = pair_radii(tables[7], tables[8])
    P = _all_close_pairs(V, F, half, cover)
    by_list = crossing_faces(V, F, mm.O, mm.vcorner, mm.valence, pairs=P, tables=tables)
    by_search = crossing_faces(V, F, mm.O, mm.vcorner, mm.valence, tables=tables)
    assert np.array_equal(by_list.faces, by_search.faces)
    assert np.array_equal(by_list.faces, self_intersecting_faces(V, F))
    # a partial list with the rest searched: the same again
    half_list = P[: len(P) // 2]
    rest = np.unique(P[len(P) // 2:].ravel())
    mixed = crossing_faces(V, F, mm.O, mm.vcorner, mm.valence, pairs=half_list, query=rest,
                           tables=tables)
    assert np.array_equal(mixed.faces, by_search.faces)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**31 - 1), st.sampled_from(SHAPES), st.floats(0.0, 0.6),
       st.floats(0.0, 1.0))
def test_random_folds_and_noise(seed, kind, noise, fold):
    """Coarse shapes folded about a random plane (a crease that makes sheets meet) plus noise."""
    rng = np.random.default_rng(seed)
    V, F = make_shape(kind, seed=seed % 7)
    L = np.linalg.norm(V[F[:, 0]] - V[F[:, 1]], axis=1).mean()
    V = V / L
    axis = rng.standard_normal(3)
    axis /= np.linalg.norm(axis)
    side = V @ axis > rng.uniform(-0.5, 0.5)
    # reflect one side through the plane, most of the way: a fold by angle ~ pi * fold
    h = (V @ axis)[:, None] * axis[None, :]
    V = np.where(side[:, None], V - (1.0 + fold) * h, V)
    V = V + noise * rng.standard_normal(V.shape)
    rep = _check(V, F)
    assert np.array_equal(rep.faces, self_intersecting_faces(V, F))


def test_a_fan_folded_onto_itself_is_found():
    # a flat hexagonal fan; then ring vertex 2 is swung round under wedge (0, 6, 1) and
    # vertex 3 lifted, so that face (0, 2, 3) cuts through face (0, 6, 1)
    ang = np.linspace(0, 2 * np.pi, 7)[:-1]
    V = np.vstack([[0, 0, 0], np.stack([np.cos(ang), np.sin(ang), 0 * ang], 1)])
    F = np.array([[0, i + 1, (i + 1) % 6 + 1] for i in range(6)])
    V2 = V.copy()
    V2[2] = [0.9 * np.cos(-0.6), 0.9 * np.sin(-0.6), -0.05]
    V2[3, 2] = 0.3
    rep = _check(V2, F)
    ref = self_intersecting_faces(V2, F)
    assert ref.any() and np.array_equal(rep.faces, ref)
    assert rep.uncertified_fans >= 1
    assert not _check(V, F).faces.any()


def test_a_fan_wound_twice_round_is_tested_pair_by_pair():
    # 16 wedges that turn twice round the centre, one turn sinking and the next rising, so
    # the two turns cut through each other: class A fails and every one of the fan's 120 face
    # pairs goes to the exact stage (more than its first guess of room, so it counts again)
    k = 16
    ang = 4 * np.pi * np.arange(k) / k
    t = np.arange(k) % (k // 2) / (k // 2)
    z = np.where(np.arange(k) < k // 2, 0.3 - 0.6 * t, -0.3 + 0.6 * t)
    r = np.where(np.arange(k) < k // 2, 1.0, 0.8)
    V = np.vstack([[0, 0, 0], np.stack([r * np.cos(ang), r * np.sin(ang), z], 1)])
    F = np.array([[0, i + 1, (i + 1) % k + 1] for i in range(k)])
    rep = _check(V, F)
    ref = self_intersecting_faces(V, F)
    assert ref.any() and np.array_equal(rep.faces, ref)
    assert rep.uncertified_fans >= 1 and rep.exact_tests >= k * (k - 1) // 2
    # the exact stage with too little room at first lists the pairs again: the same answer
    m = _mesh(V, F)
    t = fan_tables(m.F[: m.nf], m.O, m.vcorner, m.valence, m.nv, m.V[: m.nv])
    none = np.zeros((0, 16), dtype=np.int64)
    args = (m.V[: m.nv], m.F[: m.nf], t[0], t[1], t[2], t[3], t[5], t[6], none, none,
            np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64),
            np.zeros(0, dtype=np.int64))
    mark, pairs, tests = _exact_stage(*args)
    mark1, pairs1, tests1 = _exact_stage(*args, room=1)
    assert tests == tests1 >= k * (k - 1) // 2 and np.array_equal(mark, mark1)
    assert np.array_equal(pairs, pairs1) and np.array_equal(mark, ref)
