"""Tests of the CAD stage: orientation, quad remeshing, offset, NURBS export, command line."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from cabbage.cad.bezier import bezier_nets, bezier_solid_mesh
from cabbage.cad.checks import self_intersecting_faces, triangulate_quads
from cabbage.cad.nurbs import bezier_flux, quads_to_brep, read_3dm, smooth_brep, write_3dm
from cabbage.cad.offset import (
    safe_thicken,
    sheet_area,
    sheet_normals,
    signed_volume,
    solid_defects,
    thicken,
)
from cabbage.cad.pipeline import check_input, convert, write_outputs
from cabbage.cad.project import (
    closest_point_triangle,
    closest_points_on_mesh,
    closest_points_on_segments,
)
from cabbage.cad.quads import (
    _split_quads,
    _untangle,
    boundary_deviation,
    euler_characteristic,
    folded_corners,
    quad_remesh,
)
from cabbage.cad.samples import curled_strip, mobius_band, ruffled_disk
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
    return quad_remesh(V, F, fraction=0.3)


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


# ----------------------------------------------------------------------------- quads


def test_quad_remesh_properties(disk, disk_quads):
    V, F = disk
    qm = disk_quads
    ratio = qm.V.shape[0] / V.shape[0]
    assert 0.2 <= ratio <= 0.5
    assert qm.Q.shape[1] == 4 and qm.orientable
    edges = polygon_edges(qm.Q, qm.V.shape[0])
    assert edges.max_faces_per_edge == 2
    assert euler_characteristic(qm.Q, qm.V.shape[0]) == 1  # still a disk
    assert len(boundary_loops(qm.Q, qm.V.shape[0])) == 1
    # the rim follows the input rim within one quad edge length, measured both ways
    dev = boundary_deviation(qm.V, qm.Q, V, F)
    assert dev < qm.mean_edge
    # the input rim is the unit circle: every quad rim vertex is on it, to the polygon's sag
    rim = np.unique(boundary_halfedges(qm.Q, qm.V.shape[0]))
    assert np.all(np.abs(np.hypot(qm.V[rim, 0], qm.V[rim, 1]) - 1.0) < 0.01)
    assert not self_intersecting_faces(qm.V, triangulate_quads(qm.Q, qm.V)).any()


def test_folded_umbrella_found_and_untangled():
    nu = nv = 7
    x, y = np.meshgrid(np.linspace(0, 1, nu), np.linspace(0, 1, nv), indexing="ij")
    V = np.c_[x.ravel(), y.ravel(), np.zeros(nu * nv)]
    Q = grid_quads(nu, nv)
    assert not folded_corners(V, Q).any()
    X = V.copy()
    v = 3 * nv + 3  # an interior vertex pushed past its right-hand neighbours
    X[v, 0] += 2.5 / (nu - 1)
    fc = folded_corners(X, Q)
    assert fc.any() and v in Q[fc]
    # the flat surface itself, as triangles, is what the vertices are put back onto
    T = triangulate_quads(Q, V)
    rim = np.zeros(nu * nv, dtype=bool)
    rim[np.unique(boundary_halfedges(Q, nu * nv))] = True
    Y = _untangle(X, Q, V, T, rim)
    assert not folded_corners(Y, Q).any()
    assert np.allclose(Y[:, 2], 0.0) and np.array_equal(Y[rim], X[rim])


def test_quad_fraction_out_of_range(disk):
    with pytest.raises(ParameterError, match="fraction"):
        quad_remesh(*disk, fraction=0.9)


# ----------------------------------------------------------------------------- offset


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
    t = 0.04
    s = safe_thicken(qm.V, qm.Q, t, side)
    assert directed_edges_closed(s.Q)
    vol = signed_volume(s.V, s.triangles())
    assert vol > 0  # outward
    assert vol == pytest.approx(sheet_area(qm.V, qm.Q) * t, rel=0.02)
    inv, hit = solid_defects(s, qm.V)
    assert inv == 0 and hit == 0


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


def test_split_quads_cover_the_triangles():
    V, F = ruffled_disk(h=0.2, amplitude=0.0)
    Vq, Q = _split_quads(V, F)
    assert Q.shape[0] == 3 * F.shape[0]
    assert Vq.shape[0] == V.shape[0] + polygon_edges(F, V.shape[0]).E.shape[0] + F.shape[0]
    assert euler_characteristic(Q, Vq.shape[0]) == euler_characteristic(F, V.shape[0])
    # planar input: the quads tile the triangles exactly, all convex and wound like them
    tri_area = 0.5 * np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])[:, 2]
    T = triangulate_quads(Q)
    quad_tri = 0.5 * np.cross(Vq[T[:, 1]] - Vq[T[:, 0]], Vq[T[:, 2]] - Vq[T[:, 0]])[:, 2]
    assert np.sign(quad_tri).min() == np.sign(tri_area).min() == np.sign(tri_area).max()
    assert quad_tri.sum() == pytest.approx(tri_area.sum(), rel=1e-12)


def test_mobius_sheet_to_smooth_closed_brep(tmp_path):
    V, F = mobius_band(h=0.06)
    qm = quad_remesh(V, F, fraction=0.3)  # non-orientable: the split path
    assert not qm.orientable and 0.2 <= qm.V.shape[0] / V.shape[0] <= 0.5
    assert qm.boundary_deviation < qm.mean_edge
    s = safe_thicken(qm.V, qm.Q, 0.03, "both", orientable=False)
    brep = smooth_brep(s.V, s.Q, bezier_nets(s))
    write_3dm(tmp_path / "band.3dm", brep)
    report = read_3dm(tmp_path / "band.3dm")
    assert report.valid and report.solid and report.degree == 3
    assert report.volume == pytest.approx(sheet_area(qm.V, qm.Q) * 0.03, rel=0.03)


def test_tight_curl_refused_with_safe_thickness():
    pitch = 0.12
    V, F = curled_strip(pitch=pitch, r0=0.3, h=0.05)
    qm = quad_remesh(V, F, fraction=0.3)
    with pytest.raises(MeshError, match="largest safe thickness is about") as info:
        safe_thicken(qm.V, qm.Q, 2.5 * pitch, "outer")
    safe = float(str(info.value).rsplit("about", 1)[1].strip())
    assert 0.5 * pitch < safe < 1.1 * pitch  # the gap between turns, less the sag of the quads
    s = thicken(qm.V, qm.Q, safe, "outer")
    assert solid_defects(s, qm.V) == (0, 0)
    assert safe_thicken(qm.V, qm.Q, 0.5 * safe, "outer").thickness == 0.5 * safe


def test_thicken_parameters_refused(disk_quads):
    with pytest.raises(ParameterError, match="thickness"):
        thicken(disk_quads.V, disk_quads.Q, -1.0)
    with pytest.raises(ParameterError, match="side"):
        thicken(disk_quads.V, disk_quads.Q, 0.1, "up")


# ----------------------------------------------------------------------------- NURBS


def test_bilinear_flux_unit_cube():
    P = np.array([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0),
                  (0, 0, 1), (1, 0, 1), (1, 1, 1), (0, 1, 1)], dtype=float)
    Q = np.array([(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4),
                  (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)])
    # patch corners (i, j) = q0, q1, q3, q2 in the bilinear layout
    nets = [P[[[a, d], [b, c]]] for a, b, c, d in Q]
    assert sum(bezier_flux(n) for n in nets) == pytest.approx(1.0, rel=1e-12)
    # the same faces degree-elevated to bicubic (control points at thirds) enclose the same cube
    t = np.linspace(0, 1, 4)[:, None, None]
    s_ = t.transpose(1, 0, 2)
    cubic = [(1 - t) * (1 - s_) * n[0, 0] + t * (1 - s_) * n[1, 0] + (1 - t) * s_ * n[0, 1]
             + t * s_ * n[1, 1] for n in nets]
    assert cubic[0].shape == (4, 4, 3)
    assert sum(bezier_flux(c) for c in cubic) == pytest.approx(1.0, rel=1e-12)
    brep = quads_to_brep(P, Q)
    assert brep.IsValid and brep.IsSolid and len(brep.Faces) == 6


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
    # the patches' exact volume against area x thickness (the smooth rim is a little inside)
    assert report.volume == pytest.approx(result.area * 0.05, rel=0.03)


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
    # every edge curve runs along the welded patch boundaries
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


def test_bezier_nets_c1_at_regular_vertices():
    nu, nv = 10, 9
    x, y = np.meshgrid(np.linspace(0, 3, nu), np.linspace(0, 2.5, nv), indexing="ij")
    V = np.c_[x.ravel(), y.ravel(), 0.3 * np.sin(x.ravel()) * np.cos(1.3 * y.ravel())]
    Q = grid_quads(nu, nv)
    s = thicken(V, Q, 0.05, "outer")
    B = bezier_nets(s)
    assert np.array_equal(s.Q[: Q.shape[0]], Q)  # front quads are the grid as given
    checked = 0
    for i in range(1, nu - 2):
        for j in range(1, nv - 2):
            f, g = i * (nv - 1) + j, (i + 1) * (nv - 1) + j  # neighbours across a constant-i edge
            assert np.array_equal(B[f, 3, :], B[g, 0, :])  # C0: the same boundary curve
            assert np.allclose(B[f, 3, :], 0.5 * (B[f, 2, :] + B[g, 1, :]), atol=1e-12)  # C1
            h = i * (nv - 1) + j + 1  # across a constant-j edge
            assert np.array_equal(B[f, :, 3], B[h, :, 0])
            assert np.allclose(B[f, :, 3], 0.5 * (B[f, :, 2] + B[h, :, 1]), atol=1e-12)
            checked += 1
    assert checked > 30
    # and the smooth solid closes: its welded samples are watertight, wound outward
    import trimesh

    Vs, Ts = bezier_solid_mesh(B, res=3)
    m = trimesh.Trimesh(Vs, Ts, process=False)
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0


def test_stl_is_watertight_and_clean(converted):
    import trimesh

    result, paths = converted
    m = trimesh.load(paths["stl"], process=True)
    assert m.is_watertight and m.is_winding_consistent
    assert m.volume == pytest.approx(result.area * 0.05, rel=0.02)
    assert not self_intersecting_faces(np.asarray(m.vertices), np.asarray(m.faces)).any()


def test_quad_obj_rim_within_one_edge(converted, disk):
    import trimesh

    V, F = disk
    result, paths = converted
    q = trimesh.load(paths["quads"], process=False, maintain_order=True)
    qV = np.asarray(q.vertices)
    assert np.allclose(qV, result.sheet.V, atol=1e-6)
    assert boundary_deviation(result.sheet.V, result.sheet.Q, V, F) < result.sheet.mean_edge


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
    qm = quad_remesh(V, F, fraction=0.3)
    s = thicken(qm.V, qm.Q, 0.05, "both")
    return s, bezier_nets(s)


def test_step_file_is_a_closed_shell(small_solid, tmp_path):
    import re

    s, nets = small_solid
    path = tmp_path / "s.step"
    assert write_step(path, s.V, s.Q, nets) == s.Q.shape[0]
    ent = _step_entities(path)
    kinds = [body.split("(", 1)[0] for body in ent.values()]
    assert kinds.count("ADVANCED_FACE") == s.Q.shape[0]
    assert kinds.count("CLOSED_SHELL") == 1 and kinds.count("MANIFOLD_SOLID_BREP") == 1
    # every edge curve is used by exactly two oriented edges, once in each sense
    uses: dict[int, list[str]] = {}
    for body in ent.values():
        if body.startswith("ORIENTED_EDGE"):
            m = re.match(r"ORIENTED_EDGE\('',\*,\*,#(\d+),\.(T|F)\.\)", body)
            uses.setdefault(int(m.group(1)), []).append(m.group(2))
    assert len(uses) == kinds.count("EDGE_CURVE")
    assert all(sorted(v) == ["F", "T"] for v in uses.values())
    # Euler characteristic of the shell: V - E + F = 2 for a sphere-like (disk) solid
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


def test_bad_inputs_refused():
    import trimesh

    sphere = trimesh.creation.icosphere(3)
    with pytest.raises(MeshError, match="closed"):
        check_input(sphere.vertices, sphere.faces)
    V, F = ruffled_disk(h=0.1)
    with pytest.raises(MeshError, match="too coarse"):
        check_input(V[:20], F[np.all(F < 20, axis=1)])
    # a fin: a third triangle on an interior edge makes that edge non-manifold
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
    out = tmp_path / "leaf.3dm"
    step = tmp_path / "leaf.step"
    status = main(["cad", str(sheet), "--thickness", "0.04", "--out", str(out), "--quiet",
                   "--flat", "--step", str(step)])
    report = read_3dm(out)
    assert status == 0 and report.solid and report.valid and report.degree == 1
    kinds = [b.split("(", 1)[0] for b in _step_entities(step).values()]
    assert kinds.count("ADVANCED_FACE") == report.n_faces
