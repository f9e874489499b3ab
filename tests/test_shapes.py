"""The four initial surfaces: topology, isotropy, size, reproducibility, embedding."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from cabbage.errors import ParameterError
from cabbage.mesh.adjacency import edge_table
from cabbage.mesh.check import check_mesh
from cabbage.mesh.shapes import COARSE_VERTICES, MAX_VERTICES, MIN_VERTICES, SHAPES, make_shape

# Euler characteristic, number of boundary loops, orientable
EXPECTED = {
    "disk": (1, 1, True),
    "annulus": (0, 2, True),
    "mobius": (0, 1, False),
    "punctured-torus": (-1, 1, True),
}
SEEDS = [None, 0, 1, 2, 7, 23]


def face_quality(V, F):
    """2 r_in / r_circ per face, from the side lengths (1 for an equilateral triangle)."""
    a = np.linalg.norm(V[F[:, 1]] - V[F[:, 2]], axis=1)
    b = np.linalg.norm(V[F[:, 2]] - V[F[:, 0]], axis=1)
    c = np.linalg.norm(V[F[:, 0]] - V[F[:, 1]], axis=1)
    return (b + c - a) * (c + a - b) * (a + b - c) / (a * b * c)


def _segments_cross_triangles(P, Q, A, B, C):
    """Brute-force segment/triangle crossing (Möller-Trumbore), row by row."""
    d = Q - P
    e1, e2 = B - A, C - A
    h = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, h)
    ok = np.abs(det) > 1e-14
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = P - A
    u = inv * np.einsum("ij,ij->i", s, h)
    q = np.cross(s, e1)
    v = inv * np.einsum("ij,ij->i", d, q)
    t = inv * np.einsum("ij,ij->i", e2, q)
    return ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t >= 0) & (t <= 1)


def count_self_intersections(V, F):
    """Pairs of faces sharing no vertex where an edge of one pierces the other."""
    centre = V[F].mean(axis=1)
    reach = 2 * np.linalg.norm(V[F] - centre[:, None], axis=2).max()
    pairs = cKDTree(centre).query_pairs(reach, output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    apart = ~(F[i][:, :, None] == F[j][:, None, :]).any(axis=(1, 2))
    i, j = i[apart], j[apart]
    hit = np.zeros(i.size, dtype=bool)
    for x, y in ((i, j), (j, i)):
        for k in range(3):
            hit |= _segments_cross_triangles(
                V[F[x, k]], V[F[x, (k + 1) % 3]], V[F[y, 0]], V[F[y, 1]], V[F[y, 2]]
            )
    return int(hit.sum())


def test_self_intersection_oracle_finds_a_crossing():
    V = np.array([[0, 0, 0], [2, 0, 0], [0, 2, 0], [0.5, 0.5, -1], [0.5, 0.5, 1], [3, 3, 0]])
    F = np.array([[0, 1, 2], [3, 4, 5]])
    assert count_self_intersections(V.astype(float), F) == 1
    V2 = V.astype(float).copy()
    V2[3:5, 0] += 5.0  # moved clear of the first triangle
    assert count_self_intersections(V2, F) == 0


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("kind", SHAPES)
def test_topology_quality_and_size(kind, seed):
    V, F = make_shape(kind, seed=seed)
    assert V.dtype == np.float64 and V.shape[1] == 3 and V.flags.c_contiguous
    assert F.dtype == np.int64 and F.shape[1] == 3
    summary = check_mesh(V, F)  # refuses degenerate, duplicate, non-manifold, bowtie, pieces
    euler, loops, orientable = EXPECTED[kind]
    assert summary.euler == euler
    assert len(summary.boundary_loops) == loops
    assert summary.orientable is orientable
    assert summary.components == 1 and summary.unreferenced == 0
    if orientable:
        assert summary.consistent_winding
    q = face_quality(V, F)
    assert q.mean() >= 0.9
    assert q.min() > 0.6
    assert COARSE_VERTICES[0] <= V.shape[0] <= COARSE_VERTICES[1]
    E = edge_table(F, V.shape[0]).E
    lengths = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1)
    assert lengths.std() / lengths.mean() < 0.15  # nearly equal edges in 3D


def test_mobius_is_non_orientable_by_classification():
    # An orientable surface has chi = 2 - 2 g - b, so chi = 0 with one boundary loop is only
    # possible for a non-orientable one: this does not rely on the orientation propagation.
    V, F = make_shape("mobius")
    s = check_mesh(V, F)
    assert s.euler == 0 and len(s.boundary_loops) == 1
    assert (2 - s.euler - len(s.boundary_loops)) % 2 == 1


@pytest.mark.parametrize("kind", SHAPES)
def test_no_self_intersection(kind):
    for seed in (None, 3):
        V, F = make_shape(kind, seed=seed)
        assert count_self_intersections(V, F) == 0


@pytest.mark.parametrize("kind", ["disk", "annulus"])
def test_canonical_flat_shapes_tile_their_domain(kind):
    # Flat and consistently wound: all signed areas positive and summing to the domain's area
    # means the triangles cover the domain exactly once (no overlap, no fold).
    V, F = make_shape(kind)
    assert np.abs(V[:, 2]).max() == 0.0
    e1 = V[F[:, 1], :2] - V[F[:, 0], :2]
    e2 = V[F[:, 2], :2] - V[F[:, 0], :2]
    signed = 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    if signed.sum() < 0:
        signed = -signed
    assert signed.min() > 0
    areas = []  # polygon area enclosed by each boundary loop (shoelace formula)
    for loop in check_mesh(V, F).boundary_loops:
        x, y = V[loop, 0], V[loop, 1]
        areas.append(abs(0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)))
    total = areas[0] if kind == "disk" else max(areas) - min(areas)  # annulus: minus the hole
    assert signed.sum() == pytest.approx(total, rel=1e-9)
    r = np.hypot(V[:, 0], V[:, 1])
    assert r.max() == pytest.approx(1.0, abs=1e-9)  # canonical outer radius 1


def test_canonical_torus_and_band_lie_on_their_surfaces():
    V, _ = make_shape("punctured-torus")
    rho = np.hypot(V[:, 0], V[:, 1])
    tube = np.hypot(rho - 1.0, V[:, 2])
    assert np.ptp(tube) < 1e-9 and 0.2 < tube.mean() < 0.6
    V, F = make_shape("mobius")
    rim = np.concatenate(check_mesh(V, F).boundary_loops)
    # rim points are at the band's half-width from the centre circle of radius 1
    d = np.hypot(np.hypot(V[rim, 0], V[rim, 1]) - 1.0, V[rim, 2])
    assert np.ptp(d) < 1e-9


@pytest.mark.parametrize("kind", SHAPES)
def test_requested_vertex_count(kind):
    V, F = make_shape(kind, vertices=3000)
    assert abs(V.shape[0] - 3000) <= 0.15 * 3000
    s = check_mesh(V, F)
    euler, loops, orientable = EXPECTED[kind]
    assert (s.euler, len(s.boundary_loops), s.orientable) == (euler, loops, orientable)
    assert face_quality(V, F).mean() >= 0.9


def test_fine_mesh():
    V, F = make_shape("annulus", seed=4, vertices=20000)
    assert abs(V.shape[0] - 20000) <= 0.15 * 20000
    s = check_mesh(V, F)
    assert (s.euler, len(s.boundary_loops)) == (0, 2)
    assert face_quality(V, F).mean() >= 0.9


@pytest.mark.parametrize("kind", SHAPES)
def test_reproducible_and_varied(kind):
    a = make_shape(kind, seed=5)
    b = make_shape(kind, seed=5)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    c = make_shape(kind, seed=6)
    assert a[0].shape != c[0].shape or not np.allclose(a[0], c[0])
    d0, d1 = make_shape(kind), make_shape(kind)
    assert np.array_equal(d0[0], d1[0]) and np.array_equal(d0[1], d1[1])
    # a seeded shape differs from the canonical one
    assert a[0].shape != d0[0].shape or not np.allclose(a[0], d0[0])
    # same seed with a given vertex count: reproducible too
    e0, e1 = make_shape(kind, seed=5, vertices=400), make_shape(kind, seed=5, vertices=400)
    assert np.array_equal(e0[0], e1[0])


def test_seeds_draw_varied_sizes_and_counts():
    counts = {make_shape("disk", seed=s)[0].shape[0] for s in range(8)}
    radii = {round(float(np.abs(make_shape("disk", seed=s)[0][:, :2]).max()), 3) for s in range(8)}
    assert len(counts) >= 3 and len(radii) >= 6


@pytest.mark.parametrize(
    "kwargs, fragment",
    [
        ({"kind": "sphere"}, "unknown shape 'sphere'"),
        ({"kind": "disk", "vertices": -5}, "vertices must be between"),
        ({"kind": "disk", "vertices": MIN_VERTICES["disk"] - 1}, "vertices must be between"),
        ({"kind": "punctured-torus", "vertices": 60}, "vertices must be between 100"),
        ({"kind": "disk", "vertices": MAX_VERTICES + 1}, "vertices must be between"),
        ({"kind": "disk", "vertices": 2.5}, "vertices must be an integer"),
        ({"kind": "disk", "seed": -1}, "seed must be a non-negative integer"),
        ({"kind": "disk", "seed": "x"}, "seed must be a non-negative integer"),
    ],
)
def test_bad_arguments(kwargs, fragment):
    kind = kwargs.pop("kind")
    with pytest.raises(ParameterError, match=fragment):
        make_shape(kind, **kwargs)


# --------------------------------------------------------------------------------------------
# the ``cabbage shape`` command
# --------------------------------------------------------------------------------------------


def _run_cli(capsys, argv):
    from cabbage.cli import main

    status = main(argv)
    out, err = capsys.readouterr()
    return status, out, err


@pytest.mark.parametrize(
    "kind, ext",
    [("disk", ".obj"), ("mobius", ".ply"), ("punctured-torus", ".glb"), ("annulus", ".off")],
)
def test_shape_command_writes_the_shape(tmp_path, capsys, kind, ext):
    from cabbage.mesh.io import read_mesh

    out_path = tmp_path / f"s{ext}"
    status, out, err = _run_cli(capsys, ["shape", kind, "--seed", "3", "--out", str(out_path)])
    V, F = make_shape(kind, seed=3)
    assert status == 0 and err == ""
    assert out == f"{kind}: {V.shape[0]} vertices, {F.shape[0]} faces -> {out_path}\n"
    data = read_mesh(out_path)
    assert np.array_equal(data.F, F) and np.allclose(data.V, V, atol=1e-6)


def test_shape_command_vertices(tmp_path, capsys):
    out_path = tmp_path / "fine.obj"
    status, out, _ = _run_cli(
        capsys, ["shape", "disk", "--vertices", "1000", "--out", str(out_path)]
    )
    n = int(out.split(": ")[1].split()[0])
    assert status == 0 and abs(n - 1000) <= 150


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["shape", "disk", "--vertices", "-5"], "vertices must be between"),
        (["shape", "disk", "--vertices", "10"], "vertices must be between"),
        (["shape", "disk", "--seed", "-2"], "seed must be a non-negative integer"),
        (["shape", "disk"], "unsupported format"),  # --out gets an unknown extension below
    ],
)
def test_shape_command_refuses_with_one_line(tmp_path, capsys, argv, fragment):
    ext = ".foo" if fragment == "unsupported format" else ".obj"
    status, out, err = _run_cli(capsys, [*argv, "--out", str(tmp_path / f"x{ext}")])
    assert status == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("cabbage shape: error: ") and fragment in err
    assert list(tmp_path.iterdir()) == []
