"""Meshes made by other tools and scanners: every format's variants load, ``cabbage prepare``
repairs what ``cabbage check`` refuses, and the results grow."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from _foreign import scan_like, wavy_grid, write_exported_obj, write_off
from scipy.spatial import cKDTree

from cabbage.cli import main
from cabbage.errors import MeshError, ParameterError, RepairableMeshError
from cabbage.mesh.check import check_mesh, count_nonmanifold
from cabbage.mesh.io import read_mesh, write_mesh
from cabbage.mesh.prepare import prepare_mesh
from cabbage.mesh.shapes import make_shape
from cabbage.params import Params
from cabbage.simulation import Simulation


def _run(capsys, argv):
    status = main(argv)
    out, err = capsys.readouterr()
    return status, out, err


def _grows(V, F, steps=4):
    """A few steps of growth run and keep the surface's topology."""
    before = check_mesh(V, F)
    sim = Simulation.from_arrays(V, F, params=Params())
    sim.run(max_steps=steps)
    snap = sim.snapshot()
    after = check_mesh(snap.V, snap.F)
    assert snap.n_vertices > before.n_vertices  # it grew
    assert (after.euler, len(after.boundary_loops)) == (before.euler, len(before.boundary_loops))


# --------------------------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------------------------


def test_exported_obj_with_relative_indices_seams_and_polygons(tmp_path):
    info = write_exported_obj(tmp_path / "sheet.obj")
    data = read_mesh(tmp_path / "sheet.obj")
    assert data.welded == info["seam_duplicates"]
    assert data.triangulated == info["polygons"]
    assert data.F.shape == (info["triangles"], 3)
    assert data.V.shape == (info["positions"] + info["unreferenced"], 3)
    assert any("welded 11 vertices" in n for n in data.notes)
    s = check_mesh(data.V, data.F)
    assert s.topology == "disk" and s.unreferenced == info["unreferenced"]
    # the welded sheet is the grid itself: every grid point once, the same area
    P = wavy_grid(16, 10).reshape(-1, 3)
    d, _ = cKDTree(P).query(data.V[: info["positions"]])
    assert d.max() < 1e-6
    area = trimesh.Trimesh(data.V, data.F, process=False).area
    grid = trimesh.Trimesh(P, _grid_quads_as_triangles(16, 10), process=False).area
    assert area == pytest.approx(grid, rel=1e-3)
    _grows(data.V, data.F)


def _grid_quads_as_triangles(nx, ny):
    idx = np.arange((nx + 1) * (ny + 1)).reshape(ny + 1, nx + 1)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    return np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def test_relative_and_absolute_indices_read_the_same(tmp_path):
    V, F = make_shape("annulus", seed=2)
    absolute = [f"v {x!r} {y!r} {z!r}" for x, y, z in V.tolist()]
    absolute += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in F.tolist()]
    (tmp_path / "abs.obj").write_text("\n".join(absolute) + "\n")
    n = len(V)
    relative = [f"v {x!r} {y!r} {z!r}" for x, y, z in V.tolist()]
    relative += [f"f {a - n}//{a - n} {b - n}//{b - n} {c - n}//{c - n}" for a, b, c in F.tolist()]
    (tmp_path / "rel.obj").write_text("\n".join(relative) + "\n")
    one = read_mesh(tmp_path / "abs.obj")
    two = read_mesh(tmp_path / "rel.obj")
    assert np.array_equal(one.V, V) and np.array_equal(one.F, F)
    assert np.array_equal(two.V, V) and np.array_equal(two.F, F)


def test_relative_index_before_the_first_vertex_is_refused_in_one_line(tmp_path):
    (tmp_path / "bad.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -1 -2 -4\n")
    with pytest.raises(MeshError) as info:
        read_mesh(tmp_path / "bad.obj")
    assert "line 4" in str(info.value) and "relative index -4" in str(info.value)
    assert "\n" not in str(info.value)


def test_ear_clipping_of_a_non_convex_polygon(tmp_path):
    # an L-shaped hexagon: a fan from its first corner would leave the polygon
    pts = [(0, 0), (2, 0), (2, 1), (1, 1), (1, 2), (0, 2)]
    text = "".join(f"v {x} {y} 0\n" for x, y in pts) + "f 1 2 3 4 5 6\n"
    (tmp_path / "l.obj").write_text(text)
    data = read_mesh(tmp_path / "l.obj")
    assert data.F.shape == (4, 3) and data.triangulated == 1
    tri = trimesh.Trimesh(data.V, data.F, process=False)
    assert tri.area == pytest.approx(3.0)  # the L's area: no triangle outside it
    assert check_mesh(data.V, data.F).topology == "disk"


def test_off_variants_with_polygons_and_colours(tmp_path):
    P = wavy_grid(6, 4).reshape(-1, 3)
    idx = np.arange(7 * 5).reshape(5, 7)
    quads = [[int(idx[j, i]), int(idx[j, i + 1]), int(idx[j + 1, i + 1]), int(idx[j + 1, i])]
             for j in range(4) for i in range(6)]
    write_off(tmp_path / "q.off", P, quads)
    data = read_mesh(tmp_path / "q.off")
    assert data.F.shape == (48, 3) and data.triangulated == 24
    assert check_mesh(data.V, data.F).topology == "disk"
    # COFF: vertex colours after the coordinates, counts on the header line
    lines = [f"COFF {len(P)} {len(quads)} 0"] + [f"{x} {y} {z} 10 20 30 255" for x, y, z in P]
    lines += ["4 " + " ".join(map(str, q)) for q in quads]
    (tmp_path / "c.off").write_text("\n".join(lines) + "\n")
    again = read_mesh(tmp_path / "c.off")
    np.testing.assert_allclose(again.V, data.V, atol=1e-12)
    assert np.array_equal(again.F, data.F)


def test_ply_polygons_stl_and_glb_split_at_seams_weld_back(tmp_path):
    V, F = make_shape("disk", seed=5)
    # a GLB exporter splits vertices along seams: here every face gets its own corners
    split = trimesh.Trimesh(V[F].reshape(-1, 3), np.arange(3 * len(F)).reshape(-1, 3),
                            process=False)
    (tmp_path / "split.glb").write_bytes(split.export(file_type="glb"))
    data = read_mesh(tmp_path / "split.glb")
    assert data.V.shape == V.shape and data.welded == 3 * len(F) - len(V)
    assert check_mesh(data.V, data.F).topology == "disk"
    # binary and ASCII STL
    for kind in ("stl", "stl_ascii"):
        path = tmp_path / f"{kind}.stl"
        blob = trimesh.Trimesh(V, F, process=False).export(file_type=kind)
        path.write_bytes(blob.encode() if isinstance(blob, str) else blob)
        d = read_mesh(path)
        assert d.V.shape == V.shape and check_mesh(d.V, d.F).topology == "disk"
    # ASCII PLY with quads
    P = wavy_grid(4, 3).reshape(-1, 3)
    idx = np.arange(5 * 4).reshape(4, 5)
    quads = [[idx[j, i], idx[j, i + 1], idx[j + 1, i + 1], idx[j + 1, i]]
             for j in range(3) for i in range(4)]
    head = ["ply", "format ascii 1.0", f"element vertex {len(P)}", "property float x",
            "property float y", "property float z", f"element face {len(quads)}",
            "property list uchar int vertex_indices", "end_header"]
    body = [f"{x} {y} {z}" for x, y, z in P] + ["4 " + " ".join(map(str, q)) for q in quads]
    (tmp_path / "q.ply").write_text("\n".join(head + body) + "\n")
    d = read_mesh(tmp_path / "q.ply")
    assert d.F.shape == (24, 3) and check_mesh(d.V, d.F).topology == "disk"


def test_welding_carries_growth_values_of_the_kept_vertex(tmp_path):
    V, F = make_shape("disk")
    V2 = np.concatenate([V, V[:3]])  # three duplicates at the end, used by one face
    F2 = np.concatenate([F, [[len(V), len(V) + 1, len(V) + 2]]])
    growth = np.linspace(0, 1, len(V2))
    write_mesh(tmp_path / "g.ply", V2, F2, growth=growth)
    data = read_mesh(tmp_path / "g.ply")
    assert data.welded == 3 and data.V.shape == V.shape
    np.testing.assert_allclose(data.growth, growth[: len(V)].astype(np.float32))


# --------------------------------------------------------------------------------------------
# prepare
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    V, F, defects = scan_like()
    path = tmp_path_factory.mktemp("scan") / "scan.ply"
    write_mesh(path, V, F)
    return path, V, F, defects


def _distance_to_surface(points, V, F, spacing):
    """Distance from ``points`` to a dense sampling of the surface ``(V, F)`` (an upper bound of
    the true distance, off by at most about ``spacing``) -- independent of MeshLab."""
    mesh = trimesh.Trimesh(V, F, process=False)
    count = int(4 * mesh.area / spacing**2) + 1
    samples, _ = trimesh.sample.sample_surface_even(mesh, count, seed=0)
    samples = np.concatenate([samples, V])
    d, _ = cKDTree(samples).query(points)
    return d


def test_check_refuses_the_scan_and_names_prepare(scan, capsys):
    path, *_ = scan
    status, out, err = _run(capsys, ["check", str(path)])
    assert status == 2 and out == "" and err.count("\n") == 1
    assert f"`cabbage prepare {path} --out scan-prepared.ply` repairs this" in err


def test_prepare_repairs_the_scan_and_stays_close(scan, tmp_path, capsys):
    path, V, F, defects = scan
    out_path = tmp_path / "clean.ply"
    status, out, err = _run(capsys, ["prepare", str(path), "--out", str(out_path),
                                     "--fill-holes", "40", "--vertices", "1500"])
    assert status == 0, err
    lines = out.splitlines()
    assert "dropped 3 duplicate faces" in lines
    assert "dropped 4 degenerate faces (a repeated vertex or zero area)" in lines
    assert "split 1 non-manifold edge (shared by more than two faces)" in lines
    assert "split 2 bowtie vertices (faces meeting at a point only)" in lines
    kept = next(x for x in lines if x.startswith("kept the largest piece"))
    assert "dropped 23 smaller pieces" in kept  # 20 floating, 2 bowtie fans, 1 fin
    assert "filled 3 holes of at most 40 edges; 1 boundary loop left" in lines
    data = read_mesh(out_path)
    s = check_mesh(data.V, data.F)
    assert s.topology == "disk"
    assert abs(s.n_vertices - 1500) <= 0.1 * 1500
    assert count_nonmanifold(data.F, data.V.shape[0]) == (0, 0)
    # isotropic: nearly equilateral faces of one size
    from cabbage.metrics import mesh_metrics

    m = mesh_metrics(data.V, data.F)
    assert m["face_quality_mean"] > 0.9 and m["edge_length_std"] < 0.3 * m["edge_length_mean"]
    # close to the input sheet, measured independently of MeshLab: within 1 % of the diagonal
    sheet_V, sheet_F = _sheet_of(V, F, defects)
    diag = np.linalg.norm(sheet_V.max(0) - sheet_V.min(0))
    d = _distance_to_surface(data.V, sheet_V, sheet_F, spacing=0.002 * diag)
    assert d.max() < 0.01 * diag
    report = next(x for x in lines if x.startswith("Hausdorff distance"))
    reported = float(report.split(": ")[1].split()[0])
    assert d.max() <= reported + 0.003 * diag
    _grows(data.V, data.F)


def _sheet_of(V, F, defects):
    """The scan's main sheet alone: faces whose vertices all lie on the height field."""
    on = (V[:, 2] < 0.15) & (V[:, 0] >= 0) & (V[:, 0] <= 1) & (V[:, 1] >= 0) & (V[:, 1] <= 1)
    keep = on[F].all(axis=1) & (F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])
    return V, F[keep]


def test_hole_sizes_do_not_trip_over_slivers():
    """Hole filling can leave faces of zero area (the remeshing removes them); counting the
    holes in between must not refuse them as check_mesh does."""
    from cabbage.mesh.prepare import _hole_sizes

    g = np.arange(16).reshape(4, 4)
    V = np.array([(i, j, 0.0) for i in range(4) for j in range(4)], dtype=float)
    F = np.array([t for i in range(3) for j in range(3)
                  for t in ((g[i, j], g[i + 1, j], g[i + 1, j + 1]),
                            (g[i, j], g[i + 1, j + 1], g[i, j + 1]))])
    F = F[[k for k in range(F.shape[0]) if k not in (8, 9)]]  # a hole in the middle cell
    V[5] = (V[0] + V[4]) / 2.0  # vertex 5 on the segment 0-4: face (0, 4, 5) has no area
    with pytest.raises(RepairableMeshError, match="zero area"):
        check_mesh(V, F)
    assert sorted(_hole_sizes(V, F)) == [4, 12]


def test_prepare_mends_a_grown_form_exported_with_holes_and_a_loose_piece(tmp_path, capsys):
    """A tightly folded form from another tool (a grown kale as STL, holes punched, a stray
    triangle): coarse remeshing across its close sheets pinches bowties, which prepare splits
    too, so its output passes check and grows."""
    from pathlib import Path

    from cabbage.scene import Scene

    scene = Scene.load(Path(__file__).parents[1] / "assets" / "scenes" / "kale.toml")
    sim = scene.build()
    sim.run(max_vertices=scene.max_vertices, max_steps=scene.max_steps)
    snap = sim.snapshot()
    V, F = np.asarray(snap.V), np.asarray(snap.F)
    keep = np.ones(F.shape[0], dtype=bool)
    keep[::97] = False
    stray = V[:3] + 5.0
    mesh = trimesh.Trimesh(np.vstack([V, stray]),
                           np.vstack([F[keep], [[V.shape[0], V.shape[0] + 1, V.shape[0] + 2]]]),
                           process=False)
    src, out = tmp_path / "kale.stl", tmp_path / "kale.ply"
    mesh.export(src)
    assert main(["prepare", str(src), "--out", str(out), "--fill-holes", "10"]) == 0
    assert "Hausdorff distance" in capsys.readouterr().out
    data = read_mesh(out)
    assert check_mesh(data.V, data.F).components == 1
    sim = Simulation.from_arrays(data.V, data.F, params=Params())
    sim.run(max_steps=5)
    assert sim.step_count == 5


def test_prepare_keeps_pieces_on_request(scan, tmp_path, capsys):
    path, *_ = scan
    status, out, _ = _run(capsys, ["prepare", str(path), "--out", str(tmp_path / "all.obj"),
                                   "--keep-pieces", "--vertices", "0"])
    assert status == 0
    assert not any(x.startswith("kept the largest piece") for x in out.splitlines())
    assert "pieces kept: growth needs one connected surface" in out
    data = read_mesh(tmp_path / "all.obj")
    s = check_mesh(data.V, data.F, single_component=False)
    assert s.components == 24


def test_non_manifold_edge_of_three_sheets(tmp_path, capsys):
    # three strips sharing one edge: a "book" of three pages
    V = np.array([[0, 0, 0], [0, 1, 0], [1, 0, 0], [1, 1, 0], [-1, 0, 0.2], [-1, 1, 0.2],
                  [0, 0, 1], [0, 1, 1]], dtype=float)
    F = np.array([[0, 1, 2], [1, 3, 2], [0, 4, 1], [1, 4, 5], [0, 1, 6], [1, 7, 6]])
    with pytest.raises(RepairableMeshError, match="non-manifold edge"):
        check_mesh(V, F)
    result = prepare_mesh(V, F, vertices=0)
    assert "split 1 non-manifold edge (shared by more than two faces)" in result.repairs
    s = check_mesh(result.V, result.F)
    assert s.topology == "disk" and s.n_faces == 2  # the largest page (by area) is kept


def test_closed_surface_stays_valid_with_its_note(tmp_path, capsys):
    sphere = trimesh.creation.icosphere(subdivisions=2)
    write_mesh(tmp_path / "ball.obj", sphere.vertices, sphere.faces)
    status, out, _ = _run(capsys, ["prepare", str(tmp_path / "ball.obj"), "--out",
                                   str(tmp_path / "ball2.ply"), "--vertices", "300"])
    assert status == 0
    assert "note: closed surface: no boundary, so growth needs picked sources" in out
    data = read_mesh(tmp_path / "ball2.ply")
    assert check_mesh(data.V, data.F).topology == "sphere"


def test_prepare_welds_seams_that_nearly_meet():
    # two modelled halves of a sheet whose shared edge was exported 1e-7 apart: two pieces
    # for check, one surface after prepare (it kept the larger half and dropped the other)
    x, y = np.meshgrid(np.linspace(0, 1, 11), np.linspace(0, 1, 11), indexing="ij")
    left = np.c_[x.ravel() * 0.5, y.ravel(), np.zeros(121)]
    right = left + np.array([0.5 + 1e-7, 0.0, 0.0])
    quads = [(11 * i + j, 11 * (i + 1) + j, 11 * (i + 1) + j + 1, 11 * i + j + 1)
             for i in range(10) for j in range(10)]
    tri = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    V = np.vstack([left, right])
    F = np.vstack([tri, tri + 121])
    assert check_mesh(V, F, single_component=False).components == 2
    result = prepare_mesh(V, F, vertices=0)
    assert any(r.startswith("welded 11 vertices less than") for r in result.repairs)
    s = check_mesh(result.V, result.F)
    assert s.topology == "disk" and s.n_faces == 400 and s.n_vertices == 231


def test_prepare_rewinds_a_half_flipped_sheet_and_leaves_a_mobius_band_as_it_is():
    V, F = make_shape("disk", vertices=300)
    flipped = F.copy()
    half = np.arange(F.shape[0]) % 2 == 0
    flipped[half] = flipped[half][:, ::-1]
    assert not check_mesh(V, flipped).consistent_winding
    result = prepare_mesh(V, flipped, vertices=0)
    fewer = min(int(half.sum()), int((~half).sum()))  # the majority's winding is kept
    assert f"re-wound {fewer} faces to agree with their neighbours (consistent face " \
        "winding)" in result.repairs
    s = check_mesh(result.V, result.F)
    assert s.orientable and s.consistent_winding and s.n_faces == F.shape[0]
    # each face is one of the input's, wound one way or the other
    assert np.array_equal(np.sort(np.sort(result.F, axis=1), axis=0),
                          np.sort(np.sort(F, axis=1), axis=0))
    Vm, Fm = make_shape("mobius", seed=3)
    band = prepare_mesh(Vm, Fm, vertices=0)
    assert not any(r.startswith("re-wound") for r in band.repairs)
    assert np.array_equal(band.F, Fm)


def test_mobius_band_survives_prepare():
    V, F = make_shape("mobius", seed=3)
    result = prepare_mesh(V, F, vertices=800)
    s = check_mesh(result.V, result.F)
    assert s.topology == "Möbius band"
    assert result.hausdorff_relative < 0.01


@pytest.mark.parametrize(
    "content, args, message",
    [
        ("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\nf 1 1 2\n", [], "nothing usable is left: every "
         "face is degenerate"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", ["--vertices", "10"], "--vertices must be 0 "
         "(no remeshing) or between 50 and 200000, got 10"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", ["--vertices", "10000000"], "--vertices must "
         "be 0 (no remeshing) or between 50 and 200000, got 10000000"),
        ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", ["--fill-holes", "2"], "--fill-holes must be at "
         "least 3 boundary edges, got 2"),
        ("v 0 0 0\n", [], "cannot read 'in.obj': it holds no triangles"),
    ],
)
def test_prepare_refuses_in_one_line(tmp_path, capsys, content, args, message):
    (tmp_path / "in.obj").write_text(content)
    status, out, err = _run(capsys, ["prepare", str(tmp_path / "in.obj"), "--out",
                                     str(tmp_path / "o.ply"), *args])
    assert status == 2 and err.count("\n") == 1
    assert err == f"cabbage prepare: error: {message}\n"
    assert not (tmp_path / "o.ply").exists()


def test_prepare_refuses_bad_output_paths(tmp_path, capsys):
    V, F = make_shape("disk")
    write_mesh(tmp_path / "d.obj", V, F)
    status, _, err = _run(capsys, ["prepare", str(tmp_path / "d.obj"), "--out", "x.foo"])
    assert status == 2 and "unsupported format" in err
    status, _, err = _run(capsys, ["prepare", str(tmp_path / "d.obj"), "--out",
                                   str(tmp_path / "no" / "d.ply")])
    assert status == 2 and "does not exist" in err


def test_prepare_parameters_are_checked_in_the_api():
    V, F = make_shape("disk")
    with pytest.raises(ParameterError):
        prepare_mesh(V, F, vertices=-1)


def test_prepare_says_when_it_decimates_a_far_too_fine_mesh_first():
    V, F = make_shape("disk", vertices=12000)
    result = prepare_mesh(V, F, vertices=300)
    line = next(r for r in result.repairs if r.startswith("decimated"))
    assert f"decimated {F.shape[0]:,} faces to" in line and "far finer than the target" in line
    assert check_mesh(result.V, result.F).topology == "disk"
    assert abs(result.V.shape[0] - 300) < 100


def test_fill_holes_fills_holes_of_at_most_n_edges_and_never_the_rim(tmp_path, capsys):
    # A disk with one hole round an interior vertex: "--fill-holes 6" left a 6-edge hole open
    # (MeshLab fills fewer than its size), and a size reaching the rim capped the rim too,
    # which made a closed, self-crossing surface of the open sheet.
    from cabbage.intersect import self_intersecting_faces
    from cabbage.mesh.io import write_mesh
    from cabbage.mesh.prepare import _hole_sizes
    from cabbage.mesh.shapes import make_shape

    V, F = make_shape("disk", seed=3)
    centre = int(np.argmin(np.linalg.norm(V[:, :2], axis=1)))
    holed = F[~(F == centre).any(axis=1)]
    src = tmp_path / "holed.obj"
    write_mesh(src, V, holed)
    hole = int((F == centre).any(axis=1).sum())
    sizes = sorted(_hole_sizes(V, holed))
    assert sizes[0] == hole and len(sizes) == 2
    rim = sizes[1]
    for size, loops in ((hole - 1, 2), (hole, 1), (rim, 1), (10 * rim, 1)):
        out = tmp_path / f"filled{size}.ply"
        status, text, err = _run(capsys, ["prepare", str(src), "--out", str(out),
                                          "--vertices", "0", "--fill-holes", str(size)])
        assert status == 0, err
        data = read_mesh(out)
        s = check_mesh(data.V, data.F)
        assert len(s.boundary_loops) == loops, (size, text)
        assert s.topology == ("disk" if loops == 1 else "annulus")
        assert not self_intersecting_faces(data.V, data.F).any()
        if size >= rim:
            assert f"kept the rim ({rim} edges) open" in text


def test_prepare_coarsens_a_rim_far_finer_than_the_target(tmp_path, capsys):
    # A scan's cut edge is as fine as the scan; MeshLab's remesher never collapses a boundary
    # edge, so "--vertices 300" gave 610 vertices, three in four on the rim, quality 0.57.
    from cabbage.mesh.check import check_mesh
    from cabbage.metrics import mesh_metrics

    sphere = trimesh.creation.icosphere(subdivisions=5)
    V, F = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    cap = trimesh.Trimesh(V, F[V[F][:, :, 2].min(axis=1) > 0.2])
    cap.remove_unreferenced_vertices()
    src, out = tmp_path / "cap.stl", tmp_path / "cap.ply"
    cap.export(src)
    rim_before = len(check_mesh(np.asarray(cap.vertices), np.asarray(cap.faces)).boundary_loops[0])
    status, text, err = _run(capsys, ["prepare", str(src), "--out", str(out), "--vertices",
                                      "300"])
    assert status == 0, err
    assert "coarsened the boundary: merged" in text
    data = read_mesh(out)
    s = check_mesh(data.V, data.F)
    assert s.topology == "disk" and abs(s.n_vertices - 300) <= 0.15 * 300
    m = mesh_metrics(data.V, data.F)
    rim = len(s.boundary_loops[0])
    # edges of about one length: the rim about its perimeter over the mean edge
    perimeter = 2 * np.pi * np.sqrt(1 - 0.2**2)
    assert 0.6 < rim * m["edge_length_mean"] / perimeter < 1.6 and rim < rim_before / 2
    assert m["face_quality_mean"] > 0.9
    d = _distance_to_surface(data.V, V, F[V[F][:, :, 2].min(axis=1) > 0.2], spacing=0.01)
    assert d.max() < 0.01 * np.linalg.norm(np.ptp(V, axis=0))
    _grows(data.V, data.F)


def test_prepare_refuses_its_options_before_reading_the_input(tmp_path, capsys):
    # the range of --vertices was checked after the file was read and triangulated
    for extra, words in ((["--vertices", "5"], "--vertices must be 0 (no remeshing) or between"),
                         (["--fill-holes", "2"], "--fill-holes must be at least 3")):
        status, _, err = _run(capsys, ["prepare", str(tmp_path / "missing.obj"), "--out",
                                       str(tmp_path / "p.ply"), *extra])
        assert status == 2 and words in err and "no such file" not in err


def test_fill_holes_closes_pinholes_in_a_closed_surface(tmp_path, capsys):
    # the longest loop counted as a rim even on a sphere with two pinholes, which then stayed
    # open; a rim is a loop as long as a sheet's edge
    from cabbage.mesh.prepare import prepare_mesh

    sphere = trimesh.creation.icosphere(subdivisions=3)
    V, F = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    top, bottom = int(np.argmax(V[:, 2])), int(np.argmin(V[:, 2]))
    holed = F[~((F == top) | (F == bottom)).any(axis=1)]
    result = prepare_mesh(V, holed, vertices=0, fill_holes=50)
    assert check_mesh(result.V, result.F, single_component=True).closed
    assert not any("kept the rim" in r for r in result.repairs)
