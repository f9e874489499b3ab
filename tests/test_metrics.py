"""Quality metrics on hand-computed meshes, invariances, and the ``cabbage metrics`` command."""

from __future__ import annotations

import json

import numpy as np
import pytest
from _meshes import grid, strip

from cabbage.cli import main
from cabbage.errors import MeshError
from cabbage.mesh.adjacency import edge_table
from cabbage.metrics import (
    dihedral_angles_unsigned,
    face_areas,
    face_quality,
    mesh_metrics,
    two_face_edges,
    vertex_valence,
)

SQ3 = np.sqrt(3.0)


def _rotation(seed: int) -> np.ndarray:
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q


# ---------------------------------------------------------------------------------------------
# face quality
# ---------------------------------------------------------------------------------------------


def test_equilateral_triangle_has_quality_one_at_any_size_and_pose():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, SQ3 / 2, 0]])
    F = np.array([[0, 1, 2]])
    for scale, seed in [(1.0, 0), (1e-3, 1), (250.0, 2)]:
        Vt = scale * V @ _rotation(seed).T + [3.0, -1.0, 2.0]
        np.testing.assert_allclose(face_quality(Vt, F), [1.0], rtol=1e-12)


def test_right_isosceles_triangle_quality():
    # legs 1, hypotenuse sqrt 2: r_in = (1 + 1 - sqrt 2) / 2, r_circ = sqrt 2 / 2
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    r_in = (2 - np.sqrt(2)) / 2
    r_circ = np.sqrt(2) / 2
    np.testing.assert_allclose(face_quality(V, [[0, 1, 2]]), [2 * r_in / r_circ], rtol=1e-14)
    np.testing.assert_allclose(face_quality(V, [[0, 1, 2]]), [2 * np.sqrt(2) - 2], rtol=1e-14)


def test_quality_matches_inradius_and_circumradius_of_random_triangles():
    # independent route: area from the cross product, r_in = A / s, r_circ = a b c / (4 A)
    rng = np.random.default_rng(0)
    V = rng.normal(size=(300, 3))
    F = np.arange(300).reshape(100, 3)
    A = face_areas(V, F)
    a = np.linalg.norm(V[F[:, 1]] - V[F[:, 2]], axis=1)
    b = np.linalg.norm(V[F[:, 2]] - V[F[:, 0]], axis=1)
    c = np.linalg.norm(V[F[:, 0]] - V[F[:, 1]], axis=1)
    r_in = A / ((a + b + c) / 2)
    r_circ = a * b * c / (4 * A)
    q = face_quality(V, F)
    np.testing.assert_allclose(q, 2 * r_in / r_circ, rtol=1e-9, atol=1e-12)
    assert (q > 0).all() and (q < 1).all()


def test_degenerate_triangles_have_quality_zero():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    assert face_quality(V, [[0, 1, 2], [0, 0, 1]]).tolist() == [0.0, 0.0]


# ---------------------------------------------------------------------------------------------
# dihedral angles
# ---------------------------------------------------------------------------------------------


def _hinge(phi: float) -> tuple[np.ndarray, np.ndarray]:
    """Two faces on edge (0,0,0)-(1,0,0); flat at phi = 0, folded by phi (radians)."""
    V = np.array(
        [[0.0, 0, 0], [1.0, 0, 0], [0.4, 1.0, 0], [0.6, -np.cos(phi), np.sin(phi)]],
    )
    return V, np.array([[0, 1, 2], [1, 0, 3]])


@pytest.mark.parametrize("phi", [0.0, 0.1, 0.7, np.pi / 2, 2.5, 3.1])
def test_hinge_dihedral_is_the_fold_angle_for_either_winding(phi):
    V, F = _hinge(phi)
    for Fw in (F, F[:, ::-1], np.array([F[0], F[1, ::-1]])):
        m = mesh_metrics(V, Fw)
        np.testing.assert_allclose(m["dihedral_sq_mean"], phi**2, atol=1e-12)
        np.testing.assert_allclose(dihedral_angles_unsigned(V, Fw), [phi], atol=1e-12)


def _reference_unsigned_dihedrals(V, F):
    """Angle between face normals after re-orienting the second face to agree with the first
    across the edge (opposite traversal of the shared edge), edge by edge, in plain Python."""
    faces_of = {}
    for f, tri in enumerate(F.tolist()):
        for k in range(3):
            key = tuple(sorted((tri[k], tri[(k + 1) % 3])))
            faces_of.setdefault(key, []).append(f)
    out = {}
    for (a, b), fs in sorted(faces_of.items()):
        if len(fs) != 2:
            continue
        t1, t2 = list(F[fs[0]]), list(F[fs[1]])
        i = t1.index(a)
        forward1 = t1[(i + 1) % 3] == b  # t1 traverses a -> b
        j = t2.index(a)
        forward2 = t2[(j + 1) % 3] == b
        if forward1 == forward2:  # consistent orientation traverses the edge oppositely
            t2 = t2[::-1]
        n1 = np.cross(V[t1[1]] - V[t1[0]], V[t1[2]] - V[t1[0]])
        n2 = np.cross(V[t2[1]] - V[t2[0]], V[t2[2]] - V[t2[0]])
        cos = n1 @ n2 / np.linalg.norm(n1) / np.linalg.norm(n2)
        out[(a, b)] = np.arccos(np.clip(cos, -1, 1))
    return np.array([out[k] for k in sorted(out)])


@pytest.mark.parametrize("twist", [False, True])
def test_dihedrals_on_annulus_and_moebius_band_match_local_orientation_reference(twist):
    V, F = strip(n=16, w=3, twist=twist)
    V = V + 0.05 * np.random.default_rng(3).normal(size=V.shape)
    got = dihedral_angles_unsigned(V, F)
    np.testing.assert_allclose(got, _reference_unsigned_dihedrals(V, F), atol=1e-7)
    assert got.max() > 0.1  # the strip bends


def test_metrics_do_not_depend_on_face_winding():
    V, F = strip(n=14, w=2, twist=True)
    rng = np.random.default_rng(4)
    flip = rng.random(len(F)) < 0.5
    F2 = F.copy()
    F2[flip] = F2[flip][:, ::-1]
    a, b = mesh_metrics(V, F), mesh_metrics(V, F2)
    for key in a:
        assert a[key] == pytest.approx(b[key], rel=1e-12, abs=1e-15), key


def test_flat_grid_has_zero_dihedral():
    V, F = grid(6, 5, noise=0.1)
    m = mesh_metrics(V, F)
    assert m["dihedral_sq_mean"] == 0.0
    assert m["dihedral_abs_max"] == 0.0


def _bent_grid_with_fin():
    """A bent grid and a fin: a fourth face on an interior edge, standing up from the sheet,
    so that edge has three faces (a non-manifold edge) and every other edge one or two."""
    V, F = grid(5, 4, noise=0.1, seed=5)
    V[:, 2] = 0.3 * np.sin(V[:, 0]) * np.cos(V[:, 1])
    et = edge_table(F, len(V))
    e = int(np.flatnonzero(et.EF[:, 1] >= 0)[7])  # an interior edge of the sheet
    a, b = et.E[e]
    tip = 0.5 * (V[a] + V[b]) + [0.0, 0.0, 1.0]
    return np.vstack([V, tip]), np.vstack([F, [[a, b, len(V)]]])


def test_non_manifold_edges_are_left_out_of_the_dihedrals_whatever_the_face_order():
    V, F = _bent_grid_with_fin()
    # the reference takes only edges with exactly two faces; the fin's edge has three
    ref = _reference_unsigned_dihedrals(V, F)
    rng = np.random.default_rng(6)
    orders = [np.arange(len(F)), np.arange(len(F))[::-1]] + [rng.permutation(len(F))
                                                             for _ in range(6)]
    for order in orders:
        m = mesh_metrics(V, F[order])
        assert m["nonmanifold_edges"] == 1
        assert m["dihedral_sq_mean"] == pytest.approx(np.mean(ref**2), rel=1e-12)
        assert m["dihedral_abs_max"] == pytest.approx(ref.max(), rel=1e-12)
        np.testing.assert_allclose(np.sort(dihedral_angles_unsigned(V, F[order])),
                                   np.sort(ref), atol=1e-12)


def test_a_fan_of_three_faces_on_one_edge_has_no_dihedral_in_either_order():
    # the reviewers' case: faces [0,1,2],[1,0,3],[0,1,4] gave 0.0, swapped 2.4674
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1]])
    for F in ([[0, 1, 2], [1, 0, 3], [0, 1, 4]], [[0, 1, 2], [0, 1, 4], [1, 0, 3]]):
        m = mesh_metrics(V, np.array(F))
        assert m["nonmanifold_edges"] == 1
        assert m["dihedral_sq_mean"] is None and m["dihedral_abs_max"] is None


def test_a_face_repeating_a_vertex_has_no_interior_edge():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0.5, 1, 0]])
    m = mesh_metrics(V, np.array([[0, 0, 1]]))  # OBJ "f 1 1 2"
    assert m["degenerate_faces"] == 1
    assert m["dihedral_sq_mean"] is None and m["dihedral_abs_max"] is None
    assert two_face_edges(np.array([[0, 0, 1]]), edge_table(np.array([[0, 0, 1]]), 3).E,
                          3).tolist() == [False, False]
    # beside a good face it makes the shared edge a three-sided one, left out too
    V2 = np.vstack([V, [[0.5, -1.0, 0.5]]])
    F2 = np.array([[0, 1, 2], [0, 0, 1], [1, 0, 3]])
    assert mesh_metrics(V2, F2)["dihedral_sq_mean"] is None
    # and a real hinge next to it still counts
    F3 = np.array([[0, 1, 2], [1, 0, 3], [2, 2, 1]])
    assert mesh_metrics(V2, F3)["dihedral_abs_max"] == pytest.approx(
        _reference_unsigned_dihedrals(V2, F3[:2]).max(), rel=1e-12)


# ---------------------------------------------------------------------------------------------
# valence, counts, topology
# ---------------------------------------------------------------------------------------------


def test_hexagon_fan_valence_and_topology():
    t = np.arange(6) * np.pi / 3
    V = np.vstack([[0.0, 0, 0], np.c_[np.cos(t), np.sin(t), np.zeros(6)]])
    F = np.array([[0, 1 + k, 1 + (k + 1) % 6] for k in range(6)])
    assert vertex_valence(F, 7).tolist() == [6, 3, 3, 3, 3, 3, 3]
    m = mesh_metrics(V, F)
    assert m["valence_mean"] == pytest.approx((6 + 6 * 3) / 7)
    assert (m["valence_min"], m["valence_max"]) == (3, 6)
    assert (m["vertices"], m["faces"], m["edges"]) == (7, 6, 12)
    assert (m["euler"], m["boundary_loops"], m["boundary_edges"]) == (1, 1, 6)
    assert m["face_quality_mean"] == pytest.approx(1.0)  # six equilateral triangles
    assert m["area"] == pytest.approx(6 * SQ3 / 4)
    assert m["edge_length_mean"] == pytest.approx(1.0)
    assert m["edge_length_std"] == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize("nx,ny", [(1, 1), (4, 3), (9, 7)])
def test_grid_counts_euler_and_boundary(nx, ny):
    V, F = grid(nx, ny)
    m = mesh_metrics(V, F)
    n = (nx + 1) * (ny + 1)
    e = nx * (ny + 1) + ny * (nx + 1) + nx * ny  # rows, columns, one diagonal per quad
    assert (m["vertices"], m["faces"], m["edges"]) == (n, 2 * nx * ny, e)
    assert m["euler"] == 1
    assert m["boundary_loops"] == 1
    assert m["boundary_edges"] == 2 * (nx + ny)
    assert m["components"] == 1
    assert m["self_intersecting_faces"] == 0
    assert m["area"] == pytest.approx(2 * nx * ny * SQ3 / 4)  # equilateral faces of side 1


@pytest.mark.parametrize("twist,loops", [(False, 2), (True, 1)])
def test_annulus_and_moebius_band_topology(twist, loops):
    V, F = strip(n=12, w=2, twist=twist)
    m = mesh_metrics(V, F)
    assert m["euler"] == 0
    assert m["boundary_loops"] == loops


def test_two_pieces_and_isolated_vertex():
    V1, F1 = grid(2, 2)
    V = np.vstack([V1, V1 + [10.0, 0, 0], [[50.0, 50.0, 50.0]]])
    F = np.vstack([F1, F1 + len(V1)])
    m = mesh_metrics(V, F)
    assert (m["components"], m["boundary_loops"], m["euler"]) == (2, 2, 2)
    assert m["isolated_vertices"] == 1
    assert m["vertices"] == 2 * len(V1) + 1
    # valence is over vertices used by faces, so the stray vertex does not lower it
    assert m["valence_mean"] == pytest.approx(vertex_valence(F1, len(V1)).mean())


def test_edge_length_statistics_match_a_direct_computation():
    V, F = grid(5, 4, noise=0.15, seed=2)
    edges = {tuple(sorted((t[k], t[(k + 1) % 3]))) for t in F.tolist() for k in range(3)}
    L = np.array([np.linalg.norm(V[a] - V[b]) for a, b in edges])
    m = mesh_metrics(V, F)
    assert m["edge_length_mean"] == pytest.approx(L.mean())
    assert m["edge_length_std"] == pytest.approx(L.std())
    assert (m["edge_length_min"], m["edge_length_max"]) == pytest.approx((L.min(), L.max()))


def test_planted_crossing_and_degenerate_face_are_counted():
    V, F = grid(4, 4)
    needle = np.array([[1.2, 1.1, -1.0], [1.6, 1.3, 1.0], [1.4, 1.9, 1.2]])
    sliver = np.array([[0.0, 0.0, 3.0], [1.0, 0.0, 3.0], [2.0, 0.0, 3.0]])
    V2 = np.vstack([V, needle, sliver])
    F2 = np.vstack([F, len(V) + np.arange(6).reshape(2, 3)])
    m = mesh_metrics(V2, F2)
    assert m["self_intersecting_faces"] >= 2
    assert m["degenerate_faces"] == 1
    assert mesh_metrics(V2, F2, intersections=False)["self_intersecting_faces"] is None


def test_metrics_are_plain_json_numbers():
    V, F = grid(3, 3)
    m = mesh_metrics(V, F)
    text = json.dumps(m, allow_nan=False)
    assert json.loads(text) == m
    single = mesh_metrics(V[F[0]], np.array([[0, 1, 2]]))
    assert single["dihedral_sq_mean"] is None  # no interior edge


def test_bad_input_is_refused():
    V, F = grid(2, 2)
    with pytest.raises(MeshError, match="no faces"):
        mesh_metrics(V, F[:0])
    with pytest.raises(MeshError, match="outside"):
        mesh_metrics(V[:3], F)


# ---------------------------------------------------------------------------------------------
# the command
# ---------------------------------------------------------------------------------------------


def _write_obj(path, V, F):
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in V.tolist()]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in F.tolist()]
    path.write_text("\n".join(lines) + "\n")


def test_command_prints_json_and_table(tmp_path, capsys):
    V, F = grid(4, 3, noise=0.1)
    path = tmp_path / "sheet.obj"
    _write_obj(path, V, F)
    assert main(["metrics", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    expected = mesh_metrics(V, F)
    assert out["file"] == str(path)
    for key, value in expected.items():
        assert out[key] == pytest.approx(value, rel=1e-12), key
    assert main(["metrics", str(path)]) == 0
    text = capsys.readouterr().out
    assert "face quality mean" in text and "self-intersecting faces" in text
    assert f"{expected['face_quality_mean']:.4f}" in text


def test_command_refuses_bad_files_with_one_line(tmp_path, capsys):
    missing = tmp_path / "missing.obj"
    assert main(["metrics", str(missing)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "missing.obj" in err
    garbage = tmp_path / "garbage.xyz"
    garbage.write_text("hello\n")
    assert main(["metrics", str(garbage)]) == 2
    assert "unsupported" in capsys.readouterr().err


def test_command_notes_welded_vertices_on_stderr(tmp_path, capsys):
    V, F = grid(4, 3, noise=0.1)
    # one vertex row per face corner, as STL-like exporters write it
    path = tmp_path / "soup.obj"
    _write_obj(path, V[F.ravel()], np.arange(F.size).reshape(-1, 3))
    welded = F.size - len(V)
    assert main(["metrics", str(path), "--json"]) == 0
    out, err = capsys.readouterr()
    data = json.loads(out)  # stdout holds the JSON alone
    assert data["vertices"] == len(V)
    assert f"cabbage metrics: note: welded {welded} vertices" in err
    assert main(["metrics", str(path)]) == 0
    out, err = capsys.readouterr()
    assert f"note: welded {welded} vertices" in err and "note:" not in out
    # a file without duplicates gets no note
    _write_obj(path, V, F)
    assert main(["metrics", str(path), "--json"]) == 0
    assert capsys.readouterr().err == ""


def test_command_table_shows_the_counts_of_a_non_manifold_mesh(tmp_path, capsys):
    V, F = _bent_grid_with_fin()
    V = np.vstack([V, [[40.0, 40.0, 40.0], [41.0, 40.0, 40.0]]])  # two stray vertices
    path = tmp_path / "fin.obj"
    _write_obj(path, V, F)
    expected = mesh_metrics(V, F)
    assert main(["metrics", str(path)]) == 0
    rows = dict(line.rsplit(None, 1) for line in capsys.readouterr().out.splitlines()[1:])
    rows = {label.strip(): value for label, value in rows.items()}
    assert rows["non-manifold edges"] == str(expected["nonmanifold_edges"]) == "1"
    assert rows["boundary edges"] == str(expected["boundary_edges"])
    assert rows["isolated vertices"] == str(expected["isolated_vertices"]) == "2"
    # every key of the JSON object has its row
    from cabbage.commands.metrics import _ROWS
    assert {key for key, _, _ in _ROWS} == set(expected)


def test_command_shows_n_a_for_a_degenerate_face(tmp_path, capsys):
    path = tmp_path / "degenerate.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0.5 1 0\nf 1 1 2\n")
    assert main(["metrics", str(path), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["dihedral_sq_mean"] is None and data["dihedral_abs_max"] is None
    assert main(["metrics", str(path)]) == 0
    text = capsys.readouterr().out
    assert [line.split()[-1] for line in text.splitlines() if "dihedral" in line] == ["n/a"] * 2


def test_projected_area_of_flat_tilted_and_folded_sheets():
    from cabbage.mesh.shapes import make_shape
    from cabbage.metrics import projected_area

    V, F = make_shape("disk", vertices=1500)
    area = face_areas(V, F).sum()
    assert projected_area(V, F) == pytest.approx(area, rel=5e-3)
    # tilted by 60 degrees about x: the shadow shrinks by cos 60
    a = np.pi / 3
    R = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    assert projected_area(V @ R.T, F) == pytest.approx(0.5 * area, rel=5e-3)
    # the same sheet seen along its own normal from any side
    assert projected_area(V @ R.T, F, axis=R @ [0, 0, -1.0]) == pytest.approx(area, rel=5e-3)
    # folded flat in two: the layers overlap in the projection and count once
    top = V.copy()
    top[:, 2] += 0.1
    both_V = np.vstack([V, top])
    both_F = np.vstack([F, F + V.shape[0]])
    assert projected_area(both_V, both_F) == pytest.approx(area, rel=5e-3)
    with pytest.raises(MeshError, match="axis"):
        projected_area(V, F, axis=(0, 0, 0))
    with pytest.raises(MeshError, match="pixels"):
        projected_area(V, F, pixels=4)


def test_faces_given_as_whole_number_floats_are_indices_as_everywhere_else():
    # mesh_metrics and self_intersecting_faces refused them ("got dtype float64"), while
    # check_mesh and Simulation.from_arrays took them
    from cabbage.errors import MeshError
    from cabbage.intersect import self_intersecting_faces
    from cabbage.mesh.shapes import make_shape

    V, F = make_shape("annulus", seed=1)
    assert mesh_metrics(V, F.astype(np.float64)) == mesh_metrics(V, F)
    assert not self_intersecting_faces(V, F.astype(np.float32)).any()
    for bad in (F + 0.5, np.where(F == 0, np.nan, F)):
        with pytest.raises(MeshError, match="fractional or non-finite"):
            mesh_metrics(V, bad)
