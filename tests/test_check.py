"""check_mesh: every refusal with its message, the summary of valid surfaces, and an openmesh
oracle for boundary and valence on orientable meshes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import openmesh
import pytest

from cabbage.errors import MeshError
from cabbage.mesh.adjacency import edge_table
from cabbage.mesh.check import CLOSED_NOTE, check_mesh, drop_unreferenced
from cabbage.mesh.shapes import make_shape


def hex_disk(rings: int = 3):
    """Hand-made hexagonal disk: a centre and rings of 6 k points, triangulated by hand."""
    V = [(0.0, 0.0, 0.0)]
    ring_ids = [[0]]
    for k in range(1, rings + 1):
        ids = []
        for side in range(6):
            a0, a1 = np.pi / 3 * side, np.pi / 3 * (side + 1)
            p0 = k * np.array([np.cos(a0), np.sin(a0)])
            p1 = k * np.array([np.cos(a1), np.sin(a1)])
            for j in range(k):
                p = p0 + (p1 - p0) * j / k
                ids.append(len(V))
                V.append((p[0], p[1], 0.0))
        ring_ids.append(ids)
    F = []
    for k in range(1, rings + 1):
        inner, outer = ring_ids[k - 1], ring_ids[k]
        for side in range(6):
            for j in range(k):
                o = side * k + j
                i = side * (k - 1) + j
                a, b = outer[o], outer[(o + 1) % len(outer)]
                c = inner[i % len(inner)] if k > 1 else 0
                F.append((c, a, b))
                if j < k - 1:
                    F.append((c, b, inner[(i + 1) % len(inner)]))
    return np.array(V), np.array(F, dtype=np.int64)


def strip(n=12, rows=3, twist=False):
    """A ring of quads split into triangles; with twist=True the ends are glued flipped."""
    V = []
    for i in range(n):
        t = 2 * np.pi * i / n
        for j in range(rows):
            s = j / (rows - 1) - 0.5
            ang = t / 2 if twist else 0.0
            r = 3 + s * np.cos(ang)
            V.append((r * np.cos(t), r * np.sin(t), s * np.sin(ang)))
    F = []
    for i in range(n):
        i2 = (i + 1) % n
        for j in range(rows - 1):
            k0, k1 = (rows - 1 - j, rows - 2 - j) if (twist and i2 == 0) else (j, j + 1)
            a, b = i * rows + j, i * rows + j + 1
            c, d = i2 * rows + k0, i2 * rows + k1
            F += [(a, c, b), (b, c, d)]
    return np.array(V), np.array(F, dtype=np.int64)


def octahedron():
    V = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    F = np.array(
        [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]
    )
    return V, F


# --------------------------------------------------------------------------------------------
# valid surfaces
# --------------------------------------------------------------------------------------------


def test_hand_made_disk_summary():
    V, F = hex_disk(3)
    s = check_mesh(V, F)
    assert (s.n_vertices, s.n_faces) == (37, 54)
    assert s.n_edges == 37 + 54 - 1  # Euler: V - E + F = 1
    assert s.euler == 1 and s.components == 1 and not s.closed
    assert s.loop_lengths == [18]
    assert s.orientable and s.consistent_winding
    assert s.topology == "disk"
    loop = s.boundary_loops[0]
    # consecutive loop vertices are joined by a boundary edge, and the loop is the outer ring
    E, EF, _, _ = edge_table(F, V.shape[0])
    boundary = {tuple(e) for e in E[EF[:, 1] < 0].tolist()}
    for a, b in zip(loop, np.roll(loop, -1), strict=True):
        assert (min(a, b), max(a, b)) in boundary
    assert np.allclose(np.linalg.norm(V[loop, :2], axis=1).max(), 3)


def test_strips_annulus_and_mobius():
    s = check_mesh(*strip(twist=False))
    assert (s.euler, len(s.boundary_loops), s.orientable, s.topology) == (0, 2, True, "annulus")
    m = check_mesh(*strip(twist=True))
    assert (m.euler, len(m.boundary_loops), m.orientable) == (0, 1, False)
    assert m.topology == "Möbius band" and not m.consistent_winding
    # the single loop of the band is twice as long as each loop of the ring
    assert m.loop_lengths == [2 * s.loop_lengths[0]]


def test_inconsistent_winding_of_an_orientable_surface():
    V, F = hex_disk(2)
    F = F.copy()
    F[::3] = F[::3, ::-1]
    s = check_mesh(V, F)
    assert s.orientable and not s.consistent_winding


def test_closed_surface_is_valid_with_a_note():
    V, F = octahedron()
    s = check_mesh(V, F)
    assert s.closed and s.boundary_loops == [] and s.euler == 2 and s.topology == "sphere"
    assert CLOSED_NOTE in s.notes
    with pytest.raises(MeshError, match="closed surface"):
        check_mesh(V, F, allow_closed=False)


def test_unreferenced_vertices_are_noted_and_dropped():
    V, F = hex_disk(2)
    V2 = np.concatenate([V[:4], [[9.0, 9.0, 9.0]], V[4:], [[8.0, 8.0, 8.0]] * 2])
    F2 = np.where(F >= 4, F + 1, F)
    s = check_mesh(V2, F2)
    assert s.unreferenced == 3 and s.n_vertices == V.shape[0]
    assert s.euler == 1
    assert any("3 unreferenced vertices (first at index 4)" in note for note in s.notes)
    V3, F3, kept = drop_unreferenced(V2, F2)
    assert np.array_equal(V3, V) and np.array_equal(F3, F)
    assert np.array_equal(V2[kept], V3)
    assert check_mesh(V3, F3).unreferenced == 0


def test_several_components_allowed_on_request():
    V, F = hex_disk(1)
    V2 = np.concatenate([V, V + [10.0, 0, 0]])
    F2 = np.concatenate([F, F + V.shape[0]])
    s = check_mesh(V2, F2, single_component=False)
    assert s.components == 2 and len(s.boundary_loops) == 2 and s.euler == 2


# --------------------------------------------------------------------------------------------
# refusals
# --------------------------------------------------------------------------------------------


def _bad_meshes():
    V, F = hex_disk(2)
    n, m = V.shape[0], F.shape[0]
    cases = {}
    cases["no faces"] = (V, np.zeros((0, 3), dtype=np.int64), "empty mesh: no faces")
    cases["no vertices"] = (np.zeros((0, 3)), F, "empty mesh: no vertices")
    Vn = V.copy()
    Vn[5, 1] = np.nan
    Vn[9, 2] = np.inf
    cases["non-finite"] = (
        Vn,
        F,
        r"2 vertices have non-finite coordinates \(NaN or inf\), first at index 5",
    )
    Fo = F.copy()
    Fo[3, 1] = n
    cases["out of range"] = (V, Fo, rf"face 3 refers to vertex {n}, .* in 0\.\.{n - 1}")
    Fneg = F.copy()
    Fneg[4, 0] = -1
    cases["negative index"] = (V, Fneg, "face 4 refers to vertex -1")
    Fr = F.copy()
    Fr[2, 2] = Fr[2, 0]
    cases["repeated vertex"] = (V, Fr, "face 2 is degenerate: it repeats a vertex")
    Vz = V.copy()
    a, b, c = F[7]
    Vz[c] = 0.5 * (Vz[a] + Vz[b])  # collinear corners, though not at the boundary
    cases["zero area"] = (Vz, F, "face 7 is degenerate: zero area")
    Fd = np.concatenate([F, F[[5], ::-1]])
    cases["duplicate"] = (V, Fd, f"faces 5 and {m} are duplicates")
    e = edge_table(F, n)
    inner = np.nonzero(e.EF[:, 1] >= 0)[0][0]
    a, b = e.E[inner]
    Vx = np.concatenate([V, [[0.3, 0.2, 1.0]]])
    Fx = np.concatenate([F, [[a, b, n]]])
    cases["non-manifold edge"] = (
        Vx,
        Fx,
        rf"edge \({a}, {b}\) is shared by 3 faces \(non-manifold edge\)",
    )
    # two disks touching at one rim vertex: edge-manifold, but that vertex has two fans
    rim = int(np.argmax(V[:, 0]))
    shifted = V + [2 * V[rim, 0], 0.0, 0.0]
    left = int(np.argmin(shifted[:, 0]))
    Fb2 = F + n
    Fb2[Fb2 == left + n] = rim
    Vb = np.concatenate([V, shifted])
    cases["bowtie"] = (
        Vb,
        np.concatenate([F, Fb2]),
        rf"vertex {rim} is non-manifold: its faces form 2 separate fans",
    )
    cases["components"] = (
        np.concatenate([V, V + [5.0, 0, 0]]),
        np.concatenate([F, F[:6] + n]),
        rf"mesh has 2 connected components \(faces: {m}, 6\); one connected surface",
    )
    cases["bad vertex shape"] = (V[:, :2], F, r"vertices must be an \(n, 3\) array")
    cases["bad face shape"] = (V, F[:, :2], r"faces must be an \(m, 3\) array")
    cases["fractional faces"] = (V, F + 0.5, "fractional")
    return cases


@pytest.mark.parametrize("case", list(_bad_meshes()))
def test_refusals_name_the_problem(case):
    V, F, message = _bad_meshes()[case]
    with pytest.raises(MeshError, match=message) as info:
        check_mesh(V, F)
    assert "\n" not in str(info.value)


def test_interior_bowtie_two_cones():
    # two closed fans around one apex (a pinched double cone): equal edge and face counts at the
    # apex, so only the fan test catches it
    ring = [(np.cos(t), np.sin(t), 0.0) for t in np.linspace(0, 2 * np.pi, 6, endpoint=False)]
    top = [(x, y, 2.0) for x, y, _ in ring]
    bottom = [(x, y, 0.0) for x, y, _ in ring]
    V = np.array([(0.0, 0.0, 1.0), *top, *bottom, (0.0, 0.0, 3.0), (0.0, 0.0, -1.0)])
    F = []
    for i in range(6):
        j = (i + 1) % 6
        F += [(0, 1 + i, 1 + j), (13, 1 + j, 1 + i), (0, 7 + j, 7 + i), (14, 7 + i, 7 + j)]
    with pytest.raises(MeshError, match="vertex 0 is non-manifold"):
        check_mesh(V, np.array(F))


# --------------------------------------------------------------------------------------------
# openmesh as an independent oracle
# --------------------------------------------------------------------------------------------


def _openmesh_facts(V, F):
    mesh = openmesh.TriMesh(V, F)
    assert mesh.n_faces() == F.shape[0]  # openmesh refuses faces it cannot add consistently
    boundary_vertices = sum(bool(mesh.is_boundary(vh)) for vh in mesh.vertices())
    valence = (mesh.vertex_vertex_indices() >= 0).sum(axis=1)
    seen, loops = set(), 0
    for he in mesh.halfedges():
        if mesh.is_boundary(he) and he.idx() not in seen:
            loops += 1
            h = he
            while h.idx() not in seen:
                seen.add(h.idx())
                h = mesh.next_halfedge_handle(h)
    euler = mesh.n_vertices() - mesh.n_edges() + mesh.n_faces()
    return boundary_vertices, valence, loops, euler


@pytest.mark.parametrize(
    "name",
    ["hex", "ring", "disk", "annulus", "punctured-torus", "disk-seed", "torus-seed"],
)
def test_agrees_with_openmesh(name):
    V, F = {
        "hex": lambda: hex_disk(4),
        "ring": lambda: strip(16, 4),
        "disk": lambda: make_shape("disk"),
        "annulus": lambda: make_shape("annulus"),
        "punctured-torus": lambda: make_shape("punctured-torus"),
        "disk-seed": lambda: make_shape("disk", seed=3),
        "torus-seed": lambda: make_shape("punctured-torus", seed=8),
    }[name]()
    s = check_mesh(V, F)
    assert s.orientable and s.consistent_winding
    boundary_vertices, valence, loops, euler = _openmesh_facts(V, F)
    assert sum(s.loop_lengths) == boundary_vertices
    assert len(s.boundary_loops) == loops
    assert s.euler == euler
    E = edge_table(F, V.shape[0]).E
    assert np.array_equal(np.bincount(E.ravel(), minlength=V.shape[0]), valence)


# --------------------------------------------------------------------------------------------
# the ``cabbage check`` command
# --------------------------------------------------------------------------------------------


def _run_cli(capsys, argv):
    from cabbage.cli import main

    status = main(argv)
    out, err = capsys.readouterr()
    return status, out, err


def test_check_command_describes_a_valid_surface(tmp_path, capsys):
    from cabbage.mesh.io import write_mesh

    V, F = make_shape("mobius")
    write_mesh(tmp_path / "m.obj", V, F)
    status, out, err = _run_cli(capsys, ["check", str(tmp_path / "m.obj")])
    assert status == 0 and err == ""
    assert f"vertices: {V.shape[0]}" in out and f"faces: {F.shape[0]}" in out
    assert "Euler characteristic: 0" in out
    assert "boundary loops: 1 (" in out
    assert "orientable: no" in out and "topology: Möbius band" in out


def test_check_command_json(tmp_path, capsys):
    import json

    from cabbage.mesh.io import write_mesh

    V, F = make_shape("annulus")
    growth = np.linspace(0, 1, V.shape[0])
    write_mesh(tmp_path / "a.ply", V, F, growth=growth, sources=growth > 0.9)
    status, out, _ = _run_cli(capsys, ["check", str(tmp_path / "a.ply"), "--json"])
    assert status == 0 and out.count("\n") == 1
    info = json.loads(out)
    for key in (
        "vertices",
        "faces",
        "edges",
        "euler",
        "boundary_loops",
        "orientable",
        "closed",
        "components",
        "notes",
    ):
        assert key in info
    assert info["vertices"] == V.shape[0] and info["euler"] == 0
    assert len(info["boundary_loops"]) == 2 and info["orientable"] is True
    assert info["closed"] is False and info["notes"] == []
    assert info["has_growth"] is True and info["sources"] == int((growth > 0.9).sum())
    assert info["vertices"] - info["edges"] + info["faces"] == info["euler"]


def test_check_command_closed_surface_note(tmp_path, capsys):
    from cabbage.mesh.io import write_mesh

    write_mesh(tmp_path / "o.off", *octahedron())
    status, out, _ = _run_cli(capsys, ["check", str(tmp_path / "o.off")])
    assert status == 0
    assert f"note: {CLOSED_NOTE}" in out and "boundary loops: 0" in out


@pytest.mark.parametrize(
    "case",
    [
        "non-finite",
        "out of range",
        "zero area",
        "duplicate",
        "non-manifold edge",
        "bowtie",
        "components",
    ],
)
def test_check_command_refuses_with_one_line(tmp_path, capsys, case):
    V, F, message = _bad_meshes()[case]
    path = tmp_path / "bad.obj"
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in V.tolist()]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in F.tolist()]
    path.write_text("\n".join(lines) + "\n")
    status, out, err = _run_cli(capsys, ["check", str(path)])
    assert status == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("cabbage check: error: ")
    assert "Traceback" not in err


def test_check_command_missing_file(capsys):
    status, _, err = _run_cli(capsys, ["check", "no/such/mesh.obj"])
    assert status == 2 and err == ("cabbage check: error: cannot read 'no/such/mesh.obj': no such "
                                         "file\n")


def test_check_command_in_a_real_process(tmp_path):
    import subprocess
    import sys

    proc = subprocess.run(
        [sys.executable, "-m", "cabbage.cli", "check", "missing.obj"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])},
        timeout=120,
    )
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr == "cabbage check: error: cannot read 'missing.obj': no such file\n"


@pytest.mark.parametrize("scale, offset, words", [
    (1e30, 0.0, "allowed within ±1e+12"),
    (1.0, 1e13, "allowed within ±1e+12"),
    (1e-12, 1e4, "too small to resolve"),
])
def test_coordinates_the_viewer_and_the_engine_cannot_resolve_are_refused(scale, offset, words):
    base = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.2]])
    F = np.array([[0, 1, 2], [1, 3, 2]])
    with pytest.raises(MeshError, match=None) as info:
        check_mesh(base * scale + offset, F)
    assert words in str(info.value) and "\n" not in str(info.value)
    check_mesh(base * 1e3 + 1e4, F)  # the same shape in millimetres, off the origin: fine


def _crossing_sheet():
    """A strip along the nodal cubic (t^2 - 1, t (t^2 - 1)), which passes through its own
    double point at t = -1 and t = 1: a manifold surface that crosses itself along a line."""
    t = np.linspace(-1.5, 1.5, 24)
    w = np.linspace(0.0, 0.4, 3)
    tt, ww = np.meshgrid(t, w, indexing="ij")
    V = np.column_stack([(tt**2 - 1).ravel(), ww.ravel(), (tt * (tt**2 - 1)).ravel()])
    idx = np.arange(V.shape[0]).reshape(tt.shape)
    F = []
    for i in range(len(t) - 1):
        for j in range(len(w) - 1):
            a, b, c, d = idx[i, j], idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1]
            F += [[a, b, c], [a, c, d]]
    return V, np.array(F)


def test_check_and_prepare_say_what_a_self_crossing_surface_cannot_do(tmp_path, capsys):
    from cabbage.intersect import count_self_intersections
    from cabbage.mesh.io import write_mesh

    V, F = _crossing_sheet()
    crossing = count_self_intersections(V, F)
    assert crossing > 0
    write_mesh(tmp_path / "x.obj", V, F)
    status, out, _ = _run_cli(capsys, ["check", str(tmp_path / "x.obj")])
    assert status == 0 and f"self-intersecting faces: {crossing}" in out
    assert "cabbage prepare does not undo them" in out and "crossing_guard=false" in out
    status, out, _ = _run_cli(capsys, ["prepare", str(tmp_path / "x.obj"), "--out",
                                       str(tmp_path / "y.obj")])
    assert status == 0 and "faces cross another face" in out and "passes through itself" in out
    # a surface that does not cross itself says 0 and no note
    V, F = make_shape("disk")
    write_mesh(tmp_path / "d.obj", V, F)
    status, out, _ = _run_cli(capsys, ["check", str(tmp_path / "d.obj")])
    assert "self-intersecting faces: 0" in out and "passes through itself" not in out


def test_check_json_answers_for_a_refused_mesh_too(tmp_path, capsys):
    import json

    path = tmp_path / "bad.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 7\n")
    status, out, err = _run_cli(capsys, ["check", str(path), "--json"])
    info = json.loads(out)
    assert status == 2 and info["valid"] is False and "vertex 7" in info["error"]
    assert "vertex 7" in err


def test_a_start_far_too_fine_to_grow_gets_a_note():
    from cabbage.mesh.check import FINE_START

    k = int(np.ceil(np.sqrt(FINE_START))) + 2
    x, y = np.meshgrid(np.arange(k, dtype=float), np.arange(k, dtype=float), indexing="ij")
    V = np.column_stack([x.ravel(), y.ravel(), np.zeros(k * k)])
    idx = np.arange(k * k).reshape(k, k)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    notes = check_mesh(V, F).notes
    assert any("far more than growth starts from" in n and "--vertices 300" in n for n in notes)
    small = make_shape("disk")
    assert not any("far more" in n for n in check_mesh(*small).notes)
