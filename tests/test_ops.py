"""Topology operations: hand-computed tiny cases, random sequences, OpenMesh as an oracle."""

from __future__ import annotations

import numpy as np
import openmesh
import pytest
from _meshes import grid, strip
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cabbage.mesh import ops
from cabbage.mesh.surface import (
    COLLAPSE_MAX,
    COLLAPSE_MEAN,
    SPLIT_MEAN,
    SPLIT_ZERO,
    SurfaceMesh,
)
from cabbage.mesh.validate import assert_valid, topology, validate

# ----------------------------------------------------------------------------- helpers


def corner_of(mesh: SurfaceMesh, a: int, b: int) -> int:
    """A corner whose opposite edge is (a, b)."""
    for f in np.flatnonzero(mesh.falive[: mesh.nf]):
        for k in range(3):
            if {int(mesh.F[f, (k + 1) % 3]), int(mesh.F[f, (k + 2) % 3])} == {a, b}:
                return 3 * int(f) + k
    raise KeyError((a, b))


def alive_faces(mesh: SurfaceMesh) -> set[frozenset[int]]:
    return {frozenset(map(int, mesh.F[f])) for f in np.flatnonzero(mesh.falive[: mesh.nf])}


def quad() -> SurfaceMesh:
    #  2 --- 3
    #  | \   |      faces (0, 1, 2) and (1, 3, 2), diagonal 1-2
    #  0 --- 1
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], dtype=float)
    F = np.array([[0, 1, 2], [1, 3, 2]])
    return SurfaceMesh.from_arrays(V, F)


def hexagon_fan(extra_ring: bool = False) -> SurfaceMesh:
    ang = np.arange(6) * np.pi / 3
    V = np.vstack([[0, 0, 0], np.c_[np.cos(ang), np.sin(ang), np.zeros(6)]])
    F = np.array([[0, 1 + i, 1 + (i + 1) % 6] for i in range(6)])
    return SurfaceMesh.from_arrays(V, F)


MESHES = {
    "disk": lambda: grid(5, 5, noise=0.05, seed=1),
    "annulus": lambda: strip(12, 2, twist=False),
    "mobius": lambda: strip(13, 2, twist=True),
}


def shape_mesh(kind: str) -> SurfaceMesh:
    if kind == "punctured-torus":
        from cabbage.mesh.shapes import make_shape

        V, F = make_shape("punctured-torus")
    else:
        V, F = MESHES[kind]()
    m = SurfaceMesh.from_arrays(V, F)
    m.add_attribute("growth", SPLIT_MEAN, COLLAPSE_MEAN, 0.0)
    m.add_attribute("picked", SPLIT_ZERO, COLLAPSE_MAX, 0.0)
    return m


# ----------------------------------------------------------------------------- tiny cases


def test_split_interior_edge_at_loop_point():
    m = quad()
    c = corner_of(m, 1, 2)
    new = ops.mesh_split_edge(m, c)
    assert new == 4
    assert_valid(m)
    V = m.V
    want = 3 / 8 * (V[1] + V[2]) + 1 / 8 * (V[0] + V[3])
    np.testing.assert_allclose(V[4], want)
    assert alive_faces(m) == {
        frozenset(s) for s in [(0, 1, 4), (0, 4, 2), (1, 3, 4), (3, 2, 4)]
    }
    assert m.valence[4] == 4 and m.valence[0] == 3 and m.valence[3] == 3
    assert m.vid[4] == 4 and m.next_id == 5


def test_split_boundary_edge_at_midpoint():
    m = quad()
    new = ops.mesh_split_edge(m, corner_of(m, 0, 1))
    assert_valid(m)
    np.testing.assert_allclose(m.V[new], [0.5, 0, 0])
    assert m.valence[new] == 3
    assert alive_faces(m) == {frozenset(s) for s in [(0, 4, 2), (4, 1, 2), (1, 3, 2)]}


def test_flip_quad_diagonal():
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0.5, -1, 0], [0.5, 2, 0],
                  [-1, 0.5, 0], [2, 0.5, 0]], dtype=float)
    # a quad 0-1-3-2 with diagonal 1-2, padded so that every vertex has valence >= 4
    F = np.array([[0, 1, 2], [1, 3, 2], [0, 4, 1], [2, 3, 5], [0, 2, 6], [1, 7, 3]])
    m = SurfaceMesh.from_arrays(V, F)
    # valences before: 0 and 3 have 4, 1 and 2 have 5; the flip moves one edge from 1-2 to 0-3
    assert ops.mesh_flip_edge(m, corner_of(m, 1, 2))
    assert_valid(m)
    faces = alive_faces(m)
    assert frozenset((0, 1, 3)) in faces and frozenset((0, 3, 2)) in faces
    assert list(m.valence[:4]) == [5, 4, 4, 5]


def test_flip_refusals():
    m = quad()
    # valence of 1 and 2 is 3: a flip would drop them to 2
    assert not ops.mesh_flip_edge(m, corner_of(m, 1, 2))
    # boundary edge
    assert not ops.mesh_flip_edge(m, corner_of(m, 0, 1))
    assert_valid(m)


def test_flip_refuses_existing_edge():
    # closed tetrahedron: flipping any edge would duplicate the opposite edge
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    F = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    m = SurfaceMesh.from_arrays(V, F)
    m.valence[:4] = 9  # pretend the valence rule allows it: only the duplicate-edge rule refuses
    assert not ops.mesh_flip_edge(m, corner_of(m, 0, 1))


def test_collapse_interior_edge_hexagon():
    m = hexagon_fan()
    # collapse centre 0 into rim vertex 1: centre is interior, 1 is boundary -> keeps 1's place
    s = ops.mesh_collapse_edge(m, corner_of(m, 0, 1))
    assert s in (0, 1)
    assert_valid(m)
    assert m.n_faces == 4 and m.n_vertices == 6
    np.testing.assert_allclose(m.V[s], [1, 0, 0])
    assert topology(m).euler == 1


def test_collapse_refuses_interior_edge_between_boundary_vertices():
    m = quad()
    assert ops.mesh_collapse_edge(m, corner_of(m, 1, 2)) == -1
    assert_valid(m)


def test_collapse_refuses_link_condition():
    # a triangle strip closed into an annulus of 3 columns: the rim vertices of one ring are
    # all mutually adjacent, so a collapse along the ring would pinch the hole shut
    V, F = strip(3, 1)
    m = SurfaceMesh.from_arrays(V, F)
    before = alive_faces(m)
    for f in range(m.nf):
        for k in range(3):
            assert ops.mesh_collapse_edge(m, 3 * f + k) == -1
    assert alive_faces(m) == before


def test_collapse_hands_pick_to_survivor():
    m = hexagon_fan()
    m.add_attribute("picked", SPLIT_ZERO, COLLAPSE_MAX, 0.0)
    m.attr[2, 0] = 1.0  # rim vertex 2 picked
    s = ops.mesh_collapse_edge(m, corner_of(m, 1, 2), keep="picked")
    assert s == 2  # the picked endpoint survives
    assert m.attr[s, 0] == 1.0
    assert_valid(m)


def test_collapse_boundary_edge_midpoint():
    m = hexagon_fan()
    s = ops.mesh_collapse_edge(m, corner_of(m, 1, 2))
    assert s >= 0
    assert_valid(m)
    np.testing.assert_allclose(m.V[s], 0.5 * (np.array([1, 0, 0]) + [0.5, np.sqrt(3) / 2, 0]))


def test_ear_removal():
    m = quad()
    # vertex 0 has neighbours 1 and 2 only, both on the boundary: an ear
    assert ops.mesh_remove_ear(m, 0)
    assert_valid(m)
    assert alive_faces(m) == {frozenset((1, 3, 2))}
    # the last triangle is a whole component: refused
    assert not ops.mesh_remove_ear(m, 3)


def test_attribute_rules_on_split():
    m = quad()
    m.add_attribute("growth", SPLIT_MEAN, COLLAPSE_MEAN, np.array([0.0, 0.2, 0.4, 1.0]))
    m.add_attribute("picked", SPLIT_ZERO, COLLAPSE_MAX, np.array([1.0, 1.0, 0.0, 0.0]))
    new = ops.mesh_split_edge(m, corner_of(m, 1, 2))
    assert m.attr[new, 0] == pytest.approx(0.3)
    assert m.attr[new, 1] == 0.0


def test_compact_preserves_ids_and_topology():
    m = shape_mesh("mobius")
    ops.mesh_split_pass(m, 1.0, 0.7)
    ops.mesh_collapse_pass(m, 0.5)
    ids_before = {int(i): tuple(m.V[s]) for s, i in enumerate(m.vid[: m.nv]) if m.valive[s]}
    t0 = topology(m)
    m.compact()
    assert m.is_compact()
    assert_valid(m)
    assert topology(m) == t0
    ids_after = {int(i): tuple(m.V[s]) for s, i in enumerate(m.vid[: m.nv])}
    assert ids_after == ids_before


# ----------------------------------------------------------------------------- random sequences

OPS = st.lists(
    st.tuples(st.sampled_from(["split", "flip", "collapse", "ear", "pass"]), st.floats(0, 1)),
    min_size=1,
    max_size=40,
)


def apply_random(m: SurfaceMesh, seq) -> None:
    for op, u in seq:
        faces = np.flatnonzero(m.falive[: m.nf])
        if op == "pass":
            ops.mesh_flip_pass(m)
            continue
        if op == "ear":
            verts = np.flatnonzero(m.valive[: m.nv])
            ops.mesh_remove_ear(m, int(verts[int(u * (len(verts) - 1))]))
            continue
        f = int(faces[int(u * (len(faces) - 1))])
        c = 3 * f + int(u * 1000) % 3
        if op == "split":
            ops.mesh_split_edge(m, c)
        elif op == "flip":
            ops.mesh_flip_edge(m, c)
        else:
            ops.mesh_collapse_edge(m, c, keep="picked")
        if np.random.default_rng(int(u * 1e6)).random() < 0.2:
            m.compact()


@pytest.mark.parametrize("kind", ["disk", "annulus", "mobius", "punctured-torus"])
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seq=OPS)
def test_random_sequences_keep_invariants(kind, seq):
    m = shape_mesh(kind)
    t0 = topology(m)
    apply_random(m, seq)
    assert_valid(m, expected=t0)
    t1 = topology(m)
    assert (t1.euler, t1.boundary_loops, t1.orientable) == (t0.euler, t0.boundary_loops,
                                                            t0.orientable)
    if kind == "mobius":
        assert not t1.orientable


@pytest.mark.parametrize("kind", ["disk", "annulus", "mobius", "punctured-torus"])
def test_growth_like_passes_keep_invariants(kind):
    m = shape_mesh(kind)
    t0 = topology(m)
    rng = np.random.default_rng(3)
    for _ in range(4):
        m.attr[: m.nv, 0] = rng.random(m.nv)
        ops.mesh_split_pass(m, 1.0, 0.9, growth="growth")
        assert_valid(m)
        ops.mesh_flip_pass(m)
        assert_valid(m)
        ops.mesh_collapse_pass(m, 0.35, keep="picked")
        assert_valid(m)
        ops.mesh_ear_pass(m)
        assert_valid(m)
        m.compact()
        assert_valid(m)
    t1 = topology(m)
    assert (t1.euler, t1.boundary_loops, t1.orientable) == (t0.euler, t0.boundary_loops,
                                                            t0.orientable)


# ----------------------------------------------------------------------------- OpenMesh oracle


def openmesh_agrees(m: SurfaceMesh) -> None:
    V, F = m.to_arrays()
    om = openmesh.TriMesh()
    handles = [om.add_vertex(p) for p in V]
    for a, b, c in F:
        fh = om.add_face(handles[a], handles[b], handles[c])
        assert fh.is_valid(), f"OpenMesh rejected face {(a, b, c)}"
    assert om.n_faces() == F.shape[0]
    mc = m.copy()
    mc.compact()
    from cabbage.mesh.adjacency import boundary_vertex_mask, csr_one_ring, edge_table

    et = edge_table(F, V.shape[0])
    ours_b = boundary_vertex_mask(et.E, et.EF, V.shape[0])
    ptr, idx = csr_one_ring(et.E, V.shape[0])
    for v in range(V.shape[0]):
        vh = om.vertex_handle(v)
        assert om.is_boundary(vh) == bool(ours_b[v])
        assert om.valence(vh) == mc.valence[v]
        assert {h.idx() for h in om.vv(vh)} == set(idx[ptr[v] : ptr[v + 1]].tolist())


@pytest.mark.parametrize("kind", ["disk", "annulus", "punctured-torus"])
@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seq=OPS)
def test_openmesh_oracle(kind, seq):
    m = shape_mesh(kind)
    apply_random(m, seq)
    openmesh_agrees(m)


def test_validator_reports_broken_invariants():
    m = shape_mesh("disk")
    assert validate(m) == []
    bad = m.copy()
    c = int(np.flatnonzero(bad.O[: 3 * bad.nf] >= 0)[0])
    bad.O[c] = -1  # one side forgets its neighbour
    assert any("corner table" in e or "opposite" in e for e in validate(bad))
    bad = m.copy()
    bad.valence[0] += 1
    assert any("valence" in e for e in validate(bad))
    bad = m.copy()
    bad.vid[1] = bad.vid[0]
    assert any("ids" in e for e in validate(bad))
    bad = m.copy()
    bad.F[0, 1] = bad.F[0, 0]
    assert validate(bad)
    t = topology(m)
    ops.mesh_remove_ear(m, int(np.flatnonzero(m.valence[: m.nv] == 2)[0])) if (
        m.valence[: m.nv] == 2).any() else None
    wrong = type(t)(t.vertices, t.edges, t.faces, t.euler + 1, t.boundary_loops, t.orientable)
    assert any("euler" in e for e in validate(m, expected=wrong))


def _reference_split_pass(m: SurfaceMesh, k_split: float, L0: float) -> int:
    """The split pass visiting every face (no prefilter), with the same budget."""
    flag = np.ones(m.nf, dtype=bool)
    O = m.O[: 3 * m.nf]
    n_edges = int(np.count_nonzero((O < 0) | (np.arange(3 * m.nf) < O)))
    m.reserve(n_edges, 2 * n_edges)
    counts = np.array([m.nv, m.nf, m.next_id], dtype=np.int64)
    n = ops.split_pass(
        m.V, m.F, m.O, m.vcorner, m.valence, m.valive, m.falive, m.vid, m.attr, m.split_rules,
        counts, np.int64(m.attribute_index("growth")), float(k_split), float(L0),
        np.int64(n_edges), flag, np.zeros((0, 2), dtype=np.int64),
    )
    m.nv, m.nf, m.next_id = (int(x) for x in counts)
    return int(n)


def _reference_flip_pass(m: SurfaceMesh, min_fold_cos: float) -> int:
    """The flip pass visiting every face (no prefilter)."""
    corners = np.empty(ops.RING_MAX, dtype=np.int64)
    return int(ops.flip_pass(
        m.V, m.F, m.O, m.vcorner, m.valence, m.falive, np.int64(m.nf), float(min_fold_cos),
        corners, np.ones(m.nf, dtype=bool), np.zeros(0, dtype=bool), np.zeros(0, dtype=bool),
    ))


def _same_mesh(a: SurfaceMesh, b: SurfaceMesh) -> bool:
    return (a.nv, a.nf) == (b.nv, b.nf) and all(
        np.array_equal(getattr(a, k)[:n], getattr(b, k)[:n], equal_nan=k in ("V", "attr"))
        for k, n in (("V", a.nv), ("F", a.nf), ("O", 3 * a.nf), ("vid", a.nv), ("attr", a.nv),
                     ("valence", a.nv), ("falive", a.nf))
    )


@pytest.mark.parametrize("kind", ["disk", "annulus", "mobius", "punctured-torus"])
def test_prefiltered_passes_equal_the_reference(kind):
    """The parallel prefilters of the split and flip passes change nothing: the passes give
    the same mesh, bit for bit, as visiting every face."""
    m = shape_mesh(kind)
    rng = np.random.default_rng(11)
    total_splits = total_flips = 0
    for _ in range(5):
        m.attr[: m.nv, 0] = rng.random(m.nv)
        # jitter so that many edges are non-Delaunay and flips interact
        m.V[: m.nv] += rng.normal(0, 0.08, (m.nv, 3)) * np.array([1, 1, 0.3])
        ref = m.copy()
        splits = ops.mesh_split_pass(m, 1.0, 0.8, growth="growth")
        assert splits == _reference_split_pass(ref, 1.0, 0.8)
        assert _same_mesh(m, ref)
        ref = m.copy()
        flips = ops.mesh_flip_pass(m, -0.5)
        assert flips == _reference_flip_pass(ref, -0.5)
        assert _same_mesh(m, ref)
        assert_valid(m)
        total_splits += splits
        total_flips += flips
    assert total_splits > 0 and total_flips > 0


@pytest.mark.parametrize("kind", ["disk", "annulus", "mobius", "punctured-torus"])
def test_edge_tables_from_corners_match_edge_table(kind):
    """The parallel corner-table edge builder agrees with the independent sort-based
    ``edge_table`` and its boundary rows with ``boundary_edges_from_corners``."""
    from cabbage.mesh.adjacency import edge_table
    from cabbage.mesh.surface import boundary_edges_from_corners, edges_from_corners

    m = shape_mesh(kind)
    ops.mesh_split_pass(m, 1.0, 0.8)
    E, EF, EO = edges_from_corners(m.F, m.O, np.int64(m.nf))
    ref = edge_table(m.F[: m.nf], m.nv)
    key = {tuple(e): (frozenset(f), frozenset(o)) for e, f, o in zip(E, EF, EO, strict=True)}
    rkey = {tuple(e): (frozenset(f), frozenset(o)) for e, f, o in zip(ref.E, ref.EF, ref.EO,
                                                                       strict=True)}
    assert key == rkey and len(key) == len(E)
    assert np.array_equal(boundary_edges_from_corners(m.F, m.O, m.nf), E[EF[:, 1] < 0])


def test_flip_prefilter_keeps_degenerate_and_nan_faces():
    """A zero-length side (the exact test sees an angle of pi) and NaN positions are flagged
    by the parallel prefilter, so the pass still equals the reference on them."""
    for broken in ("coincident", "nan"):
        m = shape_mesh("disk")
        rng = np.random.default_rng(5)
        m.V[: m.nv] += rng.normal(0, 0.05, (m.nv, 3)) * np.array([1, 1, 0])
        a, b = (int(x) for x in m.F[0, :2])
        if broken == "coincident":
            m.V[b] = m.V[a]
        else:
            m.V[a] = np.nan
        ref = m.copy()
        flag = np.zeros(m.nf, dtype=bool)
        ops.flip_candidates(m.V, m.F, m.O, m.falive, np.int64(m.nf), flag)
        assert flag[0], broken
        assert ops.mesh_flip_pass(m, -1.0) == _reference_flip_pass(ref, -1.0)
        assert _same_mesh(m, ref)


def test_reorder_keeps_the_surface_ids_and_attributes():
    """Renumbering along a Morton curve moves slots only: the same faces by id, positions and
    attributes by id, a valid corner table, and memory order that follows space."""
    from cabbage.mesh.adjacency import edge_table
    from cabbage.mesh.shapes import make_shape
    from cabbage.mesh.surface import morton_order

    m = SurfaceMesh.from_arrays(*make_shape("mobius", seed=2))
    m.add_attribute("x", 0, 1, 0.0)
    m.attr[: m.nv, 0] = np.sqrt(np.arange(m.nv))
    ops.mesh_split_pass(m, 1.0, 0.5)  # new vertices at the end, far from their neighbours
    faces = {frozenset(m.vid[f].tolist()) for f in m.F[: m.nf]}
    pos = {int(i): m.V[k].copy() for k, i in enumerate(m.vid[: m.nv])}
    attr = {int(i): m.attr[k, 0] for k, i in enumerate(m.vid[: m.nv])}
    m.reorder()
    assert validate(m) == []
    assert {frozenset(m.vid[f].tolist()) for f in m.F[: m.nf]} == faces
    for k, i in enumerate(m.vid[: m.nv]):
        assert np.array_equal(m.V[k], pos[int(i)]) and m.attr[k, 0] == attr[int(i)]
    assert np.array_equal(morton_order(m.V[: m.nv]), np.arange(m.nv))  # sorted now
    # faces follow their vertices: mean index gap between neighbours drops
    E = edge_table(m.F[: m.nf], m.nv)[0]
    assert np.abs(E[:, 0] - E[:, 1]).mean() < 0.25 * m.nv
