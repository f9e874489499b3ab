"""The growth-driving repulsion of Cabbage-Collision (SPEC section 2) and the spatial hash it
shares with the corrective collision.

The kernel is checked against an O(n^2) reference written from SPEC section 2 and on
hand-made configurations whose forces are known in closed form.
"""

from __future__ import annotations

import numba
import numpy as np
import pytest

from cabbage.collision.corrective import corrective_collision
from cabbage.collision.spatial_hash import build_hash, moved_hash
from cabbage.errors import MeshError, ParameterError
from cabbage.forces.repulsion import add_repulsion_forces, repulsion_forces
from cabbage.mesh.adjacency import csr_one_ring, csr_vertex_faces, edge_table

K = 2.0  # SPEC section 2: k = 2


def reference(V, g, k=K, threshold=0.1, L0=1.0):
    """SPEC section 2 with Python loops: f_i = sum_j k (L0 - |d|) d / |d|, d = v_i - v_j."""
    n = V.shape[0]
    f = np.zeros((n, 3))
    pairs = 0
    for i in range(n):
        if not g[i] > threshold:
            continue
        for j in range(n):
            d = V[i] - V[j]
            r = float(np.linalg.norm(d))
            if j == i or r == 0.0 or r >= L0:
                continue
            f[i] += k * (L0 - r) * d / r
            pairs += 1
    return f, pairs


def pair(distance, g=(1.0, 1.0), **kw):
    V = np.array([[0.0, 0.0, 0.0], [distance, 0.0, 0.0]])
    return repulsion_forces(V, np.array(g), **kw)


# ----------------------------------------------------------------------------------------------
# hand-made configurations


def test_two_vertices_inside_L0_push_each_other_apart():
    res = pair(0.6)
    # |f| = k (L0 - |d|) = 2 * 0.4, along d = v_i - v_j: away from the other vertex
    np.testing.assert_allclose(res.forces, [[-0.8, 0, 0], [0.8, 0, 0]], rtol=1e-14, atol=0)
    assert res.n_pairs == 2 and res.active.all()


@pytest.mark.parametrize("distance", [1.0, 1.0 + 1e-12, 1.3, 5.0])
def test_two_vertices_at_or_outside_L0_do_not_interact(distance):
    res = pair(distance)
    assert not res.forces.any() and res.n_pairs == 0


def test_force_is_linear_in_the_overlap_and_scales_with_k_and_L0():
    for d in (0.05, 0.3, 0.55, 0.99):
        assert pair(d).forces[1, 0] == pytest.approx(K * (1.0 - d), rel=1e-13)
        assert pair(d, k=0.5).forces[1, 0] == pytest.approx(0.5 * (1.0 - d), rel=1e-13)
    # a sphere of radius L0 = 2 reaches a vertex 1.5 away
    assert pair(1.5, L0=2.0).forces[1, 0] == pytest.approx(K * 0.5, rel=1e-13)


def test_below_the_threshold_a_vertex_feels_nothing_but_still_pushes():
    res = pair(0.6, g=(0.05, 0.9))
    np.testing.assert_array_equal(res.forces[0], 0.0)  # g = 0.05 <= 0.1: no force on it
    assert res.forces[1, 0] == pytest.approx(0.8)  # it still pushes the growing vertex
    assert res.active.tolist() == [False, True] and res.n_pairs == 1
    # exactly at the threshold counts as below ("above a threshold")
    assert not pair(0.6, g=(0.1, 0.1)).forces.any()
    assert pair(0.6, g=(0.3, 0.3), threshold=0.0).forces.any()


def test_edge_neighbours_and_vertices_beyond_the_one_ring_both_push():
    """A strip of triangles along x with edges of 0.45: vertex 0 is pushed by its edge
    neighbours (one-ring) and by the vertices of the next ring that lie within L0 -- unlike the
    corrective collision, which ignores the one-ring."""
    h = 0.45
    x = np.arange(6) * h
    V = np.zeros((12, 3))
    V[:6, 0] = x
    V[6:, 0] = x + h / 2
    V[6:, 1] = h * np.sqrt(3) / 2
    F = np.array([[i, i + 1, 6 + i] for i in range(5)] + [[i + 1, 7 + i, 6 + i] for i in range(5)])
    E = edge_table(F, 12).E
    ring = set(E[E[:, 0] == 0, 1]) | set(E[E[:, 1] == 0, 0])
    assert ring == {1, 6}
    f = repulsion_forces(V, np.ones(12)).forces[0]
    d = V[0] - V
    r = np.linalg.norm(d, axis=1)
    within = (r > 0) & (r < 1.0)
    beyond = sorted(set(np.flatnonzero(within)) - ring)
    assert beyond == [2, 7]  # 0.9 and 0.81 away: two rings out, inside the sphere
    expect = lambda js: sum(K * (1 - r[j]) * d[j] / r[j] for j in js)  # noqa: E731
    np.testing.assert_allclose(f, expect(sorted(ring) + beyond), rtol=1e-13)
    assert np.linalg.norm(f - expect(sorted(ring))) > 0.3  # the second ring matters


def test_coincident_vertices_add_nothing():
    V = np.array([[0.0, 0, 0], [0.0, 0, 0], [0.5, 0, 0]])
    res = repulsion_forces(V, np.ones(3))
    np.testing.assert_allclose(res.forces[0], [-1.0, 0, 0])  # only the vertex 0.5 away
    np.testing.assert_allclose(res.forces[1], [-1.0, 0, 0])


def test_forces_add_into_the_buffer_and_k_zero_costs_nothing():
    V = np.array([[0.0, 0, 0], [0.4, 0, 0]])
    out = np.ones((2, 3))
    res = add_repulsion_forces(V, np.ones(2), K, 0.1, out)
    np.testing.assert_allclose(out, 1.0 + res.forces)
    out = np.ones((2, 3))
    off = add_repulsion_forces(V, np.ones(2), 0.0, 0.1, out)
    assert off.grid is None and off.n_pairs == 0 and (out == 1.0).all()
    none = add_repulsion_forces(V, np.zeros(2), K, 0.1, out)  # nobody above the threshold
    assert none.grid is None and (out == 1.0).all()


# ----------------------------------------------------------------------------------------------
# against the reference


def clouds():
    rng = np.random.default_rng(5)
    yield "uniform", rng.uniform(0, 4, (400, 3))
    sheet = np.column_stack([rng.uniform(0, 8, (500, 2)), 0.05 * rng.standard_normal(500)])
    yield "sheet", sheet
    yield "two far clusters (hashed layout)", np.vstack(
        [rng.uniform(0, 2, (150, 3)), rng.uniform(0, 2, (150, 3)) + 80.0])
    lat = np.stack(np.meshgrid(*[np.arange(5.0) * 0.5] * 3, indexing="ij"), -1).reshape(-1, 3)
    yield "lattice on cell faces", lat
    yield "far from the origin", rng.uniform(0, 3, (300, 3)) + np.array([1e4, -2e4, 3e3])


@pytest.mark.parametrize("name,P", list(clouds()), ids=[c[0] for c in clouds()])
def test_forces_equal_the_reference(name, P):
    rng = np.random.default_rng(1)
    g = rng.uniform(0, 1, P.shape[0])
    for k, thr in ((K, 0.1), (0.7, 0.5), (K, 0.0)):
        res = repulsion_forces(P, g, k, thr)
        f, pairs = reference(P, g, k, thr)
        np.testing.assert_allclose(res.forces, f, rtol=1e-12, atol=1e-12)
        assert res.n_pairs == pairs
        np.testing.assert_array_equal(res.active, g > thr)
    # any hash of the points gives the same forces
    res = repulsion_forces(P, g, grid=build_hash(P, 0.37))
    np.testing.assert_allclose(res.forces, reference(P, g)[0], rtol=1e-12, atol=1e-12)


def test_the_two_layouts_are_exercised():
    layouts = {build_hash(P, 1.0).dense for _, P in clouds()}
    assert layouts == {True, False}


def test_same_result_on_one_thread_and_all():
    P = next(iter(clouds()))[1]
    g = np.random.default_rng(2).uniform(0, 1, P.shape[0])
    old = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = repulsion_forces(P, g).forces
    finally:
        numba.set_num_threads(old)
    assert np.array_equal(one, repulsion_forces(P, g).forces)


def test_invariant_under_rigid_motion():
    P = next(iter(clouds()))[1]
    g = np.random.default_rng(3).uniform(0, 1, P.shape[0])
    a = 0.7
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    f = repulsion_forces(P, g).forces
    f2 = repulsion_forces(P @ R.T + [3.0, -1.0, 2.0], g).forces
    np.testing.assert_allclose(f2, f @ R.T, atol=1e-12)


def test_bad_input_is_refused():
    V = np.zeros((3, 3))
    with pytest.raises(ParameterError, match="growth factors"):
        repulsion_forces(V, np.ones(2))
    with pytest.raises(ParameterError, match="stiffness"):
        repulsion_forces(V, np.ones(3), k=-1.0)
    with pytest.raises(ParameterError, match="threshold"):
        repulsion_forces(V, np.ones(3), threshold=float("nan"))
    with pytest.raises(ParameterError, match="L0"):
        repulsion_forces(V, np.ones(3), L0=0.0)
    with pytest.raises(MeshError, match="NaN"):
        repulsion_forces(np.full((3, 3), np.nan), np.ones(3))
    with pytest.raises(MeshError, match="spatial hash"):
        repulsion_forces(V, np.ones(3), grid=build_hash(np.zeros((4, 3)), 1.0))


# ----------------------------------------------------------------------------------------------
# one hash per step: the corrective collision queries the repulsion's hash after points moved


def wavy(n_side=24, h=0.5, seed=0):
    """A buckled triangular lattice, edges about h, folded over so that sheets come close."""
    j, i = np.meshgrid(np.arange(n_side), np.arange(n_side), indexing="ij")
    x = (i + 0.5 * (j % 2)).ravel() * h
    y = (j * np.sqrt(3) / 2).ravel() * h
    z = 0.8 * np.sin(x) * np.cos(0.7 * y)
    V = np.stack([x, y, z], 1)
    # fold: the far half of the sheet comes back over the near half, 0.2 above it
    far = x > x.max() / 2
    V[far, 0] = x.max() - x[far]
    V[far, 2] = z[far] + 0.2
    F = []
    for r in range(n_side - 1):
        for c in range(n_side - 1):
            a = r * n_side + c
            b, cc, d = a + 1, a + n_side, a + n_side + 1
            F += [[a, b, cc], [b, d, cc]] if r % 2 == 0 else [[a, b, d], [a, d, cc]]
    V += 0.02 * np.random.default_rng(seed).standard_normal(V.shape)
    return V, np.array(F, dtype=np.int64)


def _corrective(V, F, **kw):
    n = V.shape[0]
    E = edge_table(F, n).E
    ptr, idx = csr_one_ring(E, n)
    fptr, fidx = csr_vertex_faces(F, n)
    return corrective_collision(V, F, E, ptr, idx, fptr, fidx, 0.25, 0.9, 0.5,
                                rim_spheres=True, **kw)


@pytest.mark.parametrize("motion", [0.0, 0.05, 0.3])
def test_corrective_collision_on_a_moved_hash_equals_its_own_hash(motion):
    V0, F = wavy()
    rng = np.random.default_rng(4)
    step = rng.standard_normal(V0.shape)
    step *= motion / np.linalg.norm(step, axis=1).max()
    V = V0 + step  # every vertex moved, the largest by exactly `motion`
    own = _corrective(V, F)
    shared = _corrective(V, F, grid=build_hash(V0, 1.0))
    assert own.n_pairs == shared.n_pairs > 50
    assert own.n_colliding_vertices == shared.n_colliding_vertices
    # the same pairs, added in another order (the hashes visit them differently)
    np.testing.assert_allclose(shared.V_new, own.V_new, rtol=0, atol=1e-13)
    # the crossing guard's record holds the same pairs
    half = np.full(V.shape[0], 0.4)
    a = _corrective(V, F, record=(half, half, 0.08))
    b = _corrective(V, F, record=(half, half, 0.08), grid=build_hash(V0, 1.0))

    def rows(res):
        return [set(res.recorded[i, : res.n_recorded[i]]) for i in range(V.shape[0])]

    assert np.array_equal(a.n_recorded, b.n_recorded) and rows(a) == rows(b)


def test_moved_hash_measures_the_motion_and_refuses_large_moves():
    V0, _ = wavy()
    grid = build_hash(V0, 1.0)
    V = V0.copy()
    V[7] += [0.0, 0.3, 0.4]
    moved, motion = moved_hash(grid, V)
    assert motion == pytest.approx(0.5) and moved is not None
    np.testing.assert_array_equal(moved.P, V[grid.order])
    assert moved.ijk is grid.ijk and moved.start is grid.start
    V[3] += [0.0, 0.0, 0.6]
    assert moved_hash(grid, V)[0] is None  # beyond half a cell: hash again
    with pytest.raises(MeshError, match="spatial hash"):
        moved_hash(grid, V[:-1])


def test_a_large_move_rehashes_exactly_as_without_a_shared_hash():
    V0, F = wavy()
    V = V0.copy()
    V[0] += [0.0, 0.0, 0.9]
    own = _corrective(V, F)
    shared = _corrective(V, F, grid=build_hash(V0, 1.0))
    assert np.array_equal(own.V_new, shared.V_new)
