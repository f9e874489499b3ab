"""The app without a browser: controller commands on the real Simulation, display data, files."""

from __future__ import annotations

import io
import re
import struct
import threading
import time

import numpy as np
import pytest
import trimesh
from cabbage.app.controller import Controller, status_line
from cabbage.app.export import glb_bytes, obj_bytes, ply_bytes, png_bytes
from cabbage.app.main import PlotSeries
from cabbage.app.view import (
    COLOURINGS,
    apply_colormap,
    build_frame,
    colormap_bytes,
    colour_index,
    colour_values,
    display_mesh,
    encode_glb,
    gaussian_curvature,
    legend_html,
    orient_faces,
    srgb_to_linear,
)

from cabbage.errors import ParameterError
from cabbage.mesh.adjacency import edge_table
from cabbage.mesh.check import check_mesh
from cabbage.mesh.shapes import make_shape
from cabbage.params import Params
from cabbage.scene import Scene
from cabbage.simulation import Snapshot

STATUS = re.compile(r"^step [\d,]+ · [\d,]+ vertices · [\d,]+ sources · [\d,]+ picked$")


@pytest.fixture
def paused():
    """A controller on the canonical disk, not playing."""
    return Controller(Scene(shape="disk"), playing=False)


def _interior_vertex(snap: Snapshot) -> int:
    boundary = np.zeros(snap.n_vertices, dtype=bool)
    boundary[snap.boundary_edges.ravel()] = True
    centre = snap.V.mean(axis=0)
    d = np.linalg.norm(snap.V - centre, axis=1)
    d[boundary] = np.inf
    return int(np.argmin(d))


# ---------------------------------------------------------------- play, pause, step, reset


def test_paused_controller_does_nothing_until_asked(paused):
    assert paused.advance() is False
    assert paused.sim.step_count == 0
    paused.request_step()
    assert paused.advance() is True
    assert paused.sim.step_count == 1 and paused.snapshot.step == 1
    assert paused.advance() is False  # one request, one step


def test_playing_runs_steps_per_frame_and_pauses_at_the_vertex_limit(paused):
    events = []
    paused.subscribe(events.append)
    paused.set_steps_per_frame(3)
    paused.play()
    assert paused.advance() and paused.sim.step_count == 3
    paused.set_max_vertices(paused.sim.n_vertices)  # already reached
    paused.advance()
    assert not paused.playing and paused.sim.step_count == 3
    assert any(e.kind == "message" and "paused at" in e.text for e in events)
    with pytest.raises(ParameterError, match="steps per frame"):
        paused.set_steps_per_frame(0)
    with pytest.raises(ParameterError, match="stop-at"):
        paused.set_max_vertices(2)


def test_reset_starts_over_with_the_current_parameters(paused):
    paused.set_param("bending_stiffness", 0.02)
    paused.request_step()
    paused.advance()
    first = paused.sim
    paused.reset()
    paused.advance()
    assert paused.sim is not first and paused.sim.step_count == 0
    assert paused.sim.params.bending_stiffness == 0.02
    np.testing.assert_allclose(paused.snapshot.V, Scene(shape="disk").build().snapshot().V)
    # another shape: an annulus has two boundary loops, the disk one
    paused.reset(Scene(shape="annulus", params=paused.params))
    paused.advance()
    loops = _boundary_loops(paused.snapshot)
    assert loops == 2 and paused.label == "annulus"


def _boundary_loops(snap: Snapshot) -> int:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    be = snap.boundary_edges
    g = coo_matrix((np.ones(len(be)), (be[:, 0], be[:, 1])), shape=(snap.n_vertices,) * 2)
    _, labels = connected_components(g, directed=False)
    return len(np.unique(labels[np.unique(be)]))


# ---------------------------------------------------------------- parameters


def test_a_slider_change_reaches_the_running_simulation_without_restart(paused):
    paused.play()
    paused.advance()
    sim, steps = paused.sim, paused.sim.step_count
    new = paused.set_param("cutoff", 0.3)
    assert new.cutoff == 0.3 and paused.params.cutoff == 0.3  # what the slider shows at once
    assert sim.params.cutoff == 0.5  # the engine gets it before its next step
    paused.advance()
    assert paused.sim is sim and sim.step_count > steps
    assert sim.params.cutoff == 0.3
    assert {"step": steps, "set": {"cutoff": 0.3}} in sim.events  # recorded for the scene file


def test_a_refused_parameter_changes_nothing(paused):
    with pytest.raises(ParameterError, match="cutoff"):
        paused.set_param("cutoff", 1.5)
    with pytest.raises(ParameterError, match="bending_stiffness"):
        paused.set_params(bending_stiffness=-1.0)
    with pytest.raises(ParameterError, match="stretch_stiffness \\* dt"):
        paused.set_params(stretch_stiffness=8.0, dt=0.05)  # coupled stability limit
    assert paused.params == Params()
    paused.advance()
    assert paused.sim.params == Params()


def test_commands_do_not_wait_for_a_running_step(paused):
    """A slider callback must return at once even while the engine holds its lock."""
    release = threading.Event()
    entered = threading.Event()

    def hold() -> None:
        with paused.sim.lock:
            entered.set()
            release.wait(5)

    t = threading.Thread(target=hold)
    t.start()
    entered.wait(5)
    t0 = time.perf_counter()
    paused.set_param("steepness", 0.2)
    paused.toggle_pick(0)
    paused.request_step()
    elapsed = time.perf_counter() - t0
    release.set()
    t.join()
    assert elapsed < 0.5
    paused.advance()
    assert paused.sim.params.steepness == 0.2 and 0 in paused.sim.picked_ids


# ---------------------------------------------------------------- picking


def test_clicking_a_vertex_toggles_it_as_a_picked_source(paused):
    snap = paused.snapshot
    k = _interior_vertex(snap)
    origin = snap.V[k] + np.array([0.05, -0.02, 2.0])
    vid = paused.pick_ray(origin, snap.V[k] - origin)
    assert vid == int(snap.ids[k])
    paused.advance()
    s = paused.snapshot
    i = np.flatnonzero(s.ids == vid)[0]
    assert s.picked.sum() == 1 and s.picked[i]
    assert s.sources[i]  # counted as a source at once, not only after the next step
    assert paused.sim.params.sources == "both"  # so that the pick grows at once
    assert status_line(s).endswith("1 picked")
    # the same click again unpicks it
    assert paused.pick_ray(origin, snap.V[k] - origin) == vid
    paused.advance()
    assert paused.snapshot.picked.sum() == 0
    # a ray beside the mesh picks nothing
    assert paused.pick_ray(np.array([10.0, 10.0, 2.0]), np.array([0.0, 0.0, -1.0])) is None


def test_picked_sources_survive_remeshing_and_grow(paused):
    snap = paused.snapshot
    k = _interior_vertex(snap)
    paused.set_param("sources", "picked")
    paused.toggle_pick(int(snap.ids[k]))
    paused.set_steps_per_frame(8)
    paused.play()
    paused.advance()
    s = paused.snapshot
    assert s.n_vertices > 2 * snap.n_vertices  # the refinement burst split edges around it
    assert len(paused.sim.picked_ids) == 1 and s.picked.sum() == 1
    i = int(np.flatnonzero(s.picked)[0])
    assert s.growth[i] == pytest.approx(1.0)  # it is a source: g = 1
    assert s.sources[i] and s.sources.sum() == 1  # mode "picked": the boundary does not grow
    boundary = np.unique(s.boundary_edges)
    assert not s.sources[boundary].any()


def test_a_failing_step_pauses_and_keeps_the_last_good_mesh(paused):
    events = []
    paused.subscribe(events.append)
    paused.request_step()
    paused.advance()
    good = paused.snapshot
    paused.sim._force_params(Params.unchecked(dt=50.0))  # far beyond the stability limit
    paused.play()
    paused.advance()
    assert not paused.playing
    errors = [e for e in events if e.kind == "message" and e.level == "error"]
    assert errors and "rolled back" in errors[-1].text
    s = paused.snapshot
    assert s.step == good.step and np.isfinite(s.V).all()
    np.testing.assert_array_equal(s.F, good.F)


def test_wait_for_snapshot_returns_only_newer_versions(paused):
    v = paused.version
    assert paused.wait_for_snapshot(v, timeout=0.01) is None
    paused.request_step()
    paused.advance()
    snap, v2 = paused.wait_for_snapshot(v, timeout=0.01)
    assert v2 > v and snap.step == 1


def test_status_line_format():
    n = 2431
    snap = Snapshot(
        V=np.zeros((n, 3)), F=np.zeros((1, 3), dtype=np.int64), growth=np.zeros(n),
        sources=np.arange(n) < 48, picked=np.arange(n) == 7, ids=np.arange(n),
        boundary_edges=np.zeros((0, 2), dtype=np.int64), step=1200,
    )
    line = status_line(snap)
    assert line == "step 1,200 · 2,431 vertices · 48 sources · 1 picked"
    assert STATUS.match(line)


# ---------------------------------------------------------------- display data


def test_glb_round_trips_through_trimesh():
    V, F = make_shape("annulus")
    rng = np.random.default_rng(0)
    rgba = rng.integers(0, 256, size=(len(V), 4), dtype=np.uint8)
    Fo, N = display_mesh(V, F)
    data = encode_glb(V, Fo, rgba, N)
    assert data[:4] == b"glTF" and struct.unpack("<I", data[8:12])[0] == len(data)
    mesh = trimesh.load(io.BytesIO(data), file_type="glb", force="mesh", process=False)
    np.testing.assert_allclose(mesh.vertices, V.astype(np.float32), rtol=0, atol=0)
    np.testing.assert_array_equal(mesh.faces, Fo)
    np.testing.assert_array_equal(_glb_attribute(data, "COLOR_0"), rgba)
    np.testing.assert_array_equal(_glb_attribute(data, "NORMAL"), N.astype(np.float32))
    np.testing.assert_allclose(np.linalg.norm(N, axis=1), 1.0)


def _glb_attribute(data: bytes, name: str) -> np.ndarray:
    """Read one vertex attribute of the first primitive straight from the GLB's chunks."""
    import json

    n_json = struct.unpack("<I", data[12:16])[0]
    gltf = json.loads(data[20 : 20 + n_json])
    binary = data[20 + n_json + 8 :]
    acc = gltf["accessors"][gltf["meshes"][0]["primitives"][0]["attributes"][name]]
    view = gltf["bufferViews"][acc["bufferView"]]
    dtype = {5121: np.uint8, 5126: np.float32}[acc["componentType"]]
    width = {"VEC3": 3, "VEC4": 4}[acc["type"]]
    raw = binary[view["byteOffset"] : view["byteOffset"] + view["byteLength"]]
    return np.frombuffer(raw, dtype=dtype).reshape(acc["count"], width)


@pytest.mark.parametrize("kind", ["disk", "annulus", "punctured-torus", "mobius"])
def test_orient_faces_winds_orientable_shapes_consistently(kind):
    V, F = make_shape(kind)
    rng = np.random.default_rng(1)
    flip = rng.random(len(F)) < 0.5
    scrambled = F.copy()
    scrambled[flip] = scrambled[flip][:, [0, 2, 1]]
    Fo = orient_faces(scrambled, len(V))
    np.testing.assert_array_equal(np.sort(Fo, axis=1), np.sort(F, axis=1))  # same triangles
    bad = _inconsistent_edges(Fo, len(V))
    if kind == "mobius":
        assert bad > 0  # no orientation exists: a seam of edges stays inconsistent
    else:
        assert bad == 0


@pytest.mark.parametrize("kind", ["disk", "mobius", "punctured-torus"])
def test_half_edge_twins_and_stats_agree_with_the_engine_tables(kind):
    from cabbage.app.view import half_edge_twins, mesh_stats

    from cabbage.metrics import mesh_metrics

    V, F = make_shape(kind, seed=2)
    twin = half_edge_twins(F, len(V))
    et = edge_table(F, len(V))
    pairs = {tuple(sorted((h // 3, t // 3))) for h, t in enumerate(twin) if t >= 0}
    interior = et.EF[:, 1] >= 0
    assert pairs == {tuple(sorted(p)) for p in et.EF[interior].tolist()}
    assert (twin < 0).sum() == (~interior).sum()
    for h, t in enumerate(twin):  # a twin runs along the same two vertices
        if t >= 0:
            f, k, g, j = h // 3, h % 3, t // 3, t % 3
            assert {F[f, k], F[f, (k + 1) % 3]} == {F[g, j], F[g, (j + 1) % 3]}
    ours, ref = mesh_stats(V, F, twin), mesh_metrics(V, F, intersections=False)
    for key in ("face_quality_mean", "dihedral_sq_mean", "valence_mean"):
        assert ours[key] == pytest.approx(ref[key], rel=1e-9), key
    assert ours["edges"] == ref["edges"]


def test_half_edge_twins_leave_a_third_face_unpaired():
    from cabbage.app.view import half_edge_twins

    F = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]], dtype=np.int64)  # edge 0-1 in three faces
    twin = half_edge_twins(F, 5)
    assert (twin >= 0).sum() == 2 and twin[0] == 3 and twin[3] == 0


def test_winding_check_against_brute_force_and_the_engine_keeps_its_winding():
    from cabbage.app.view import inconsistent_edges, winding_needs_fix

    for kind in ("disk", "annulus", "mobius", "punctured-torus"):
        V, F = make_shape(kind)
        rng = np.random.default_rng(3)
        flip = rng.random(len(F)) < 0.3
        scrambled = F.copy()
        scrambled[flip] = scrambled[flip][:, [0, 2, 1]]
        for faces in (F, scrambled):
            assert inconsistent_edges(faces, len(V)) == _inconsistent_edges(faces, len(V))
        # an orientable shape wound at random needs fixing; the Möbius band's seam stays
        assert winding_needs_fix(scrambled, len(V)) == (kind != "mobius"), kind
        assert not winding_needs_fix(F, len(V))
    # the engine keeps a consistent winding through splits, flips and collapses
    sim = Scene(shape="annulus").build()
    sim.run(max_vertices=4000)
    s = sim.snapshot()
    assert inconsistent_edges(s.F, s.n_vertices) == 0


def _inconsistent_edges(F, n):
    """Interior edges that both faces traverse in the same direction (brute force)."""
    seen = {}
    bad = 0
    for f in F:
        for k in range(3):
            a, b = int(f[k]), int(f[(k + 1) % 3])
            key = (min(a, b), max(a, b))
            if key in seen:
                bad += seen[key] == (a < b)
            else:
                seen[key] = a < b
    return bad


def test_normals_agree_with_the_display_winding():
    V, F = make_shape("disk")
    V = V.copy()
    V[:, 2] = 0.3 * V[:, 0] ** 2  # a curved sheet
    Fo, N = display_mesh(V, F[:, [0, 2, 1]])
    a, b, c = V[Fo[:, 0]], V[Fo[:, 1]], V[Fo[:, 2]]
    fn = np.cross(b - a, c - a)
    assert (np.einsum("ij,ij->i", fn, N[Fo].mean(axis=1)) > 0).all()


def test_gaussian_curvature_obeys_gauss_bonnet_on_a_sphere():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=2.0)
    V, F = np.asarray(sphere.vertices), np.asarray(sphere.faces, dtype=np.int64)
    K = gaussian_curvature(V, F, np.zeros(len(V), dtype=bool))
    area = np.bincount(F.ravel(), weights=np.repeat(sphere.area_faces / 3, 3), minlength=len(V))
    assert (K * area).sum() == pytest.approx(4 * np.pi, rel=1e-9)
    assert np.median(K) == pytest.approx(0.25, rel=0.05)  # 1 / r^2


def test_colormap_ends_clamping_and_nan():
    anchors = COLOURINGS["growth factor"].anchors
    c = apply_colormap(np.array([0.0, 1.0, -5.0, 9.0, np.nan]), 0.0, 1.0, anchors)
    np.testing.assert_array_equal(c[0, :3], anchors[0])
    np.testing.assert_array_equal(c[1, :3], anchors[-1])
    np.testing.assert_array_equal(c[2], c[0])
    np.testing.assert_array_equal(c[3], c[1])
    np.testing.assert_array_equal(c[4, :3], [128, 128, 128])
    assert (c[:, 3] == 255).all()


def test_srgb_to_linear_transfer_function():
    x = np.array([[0, 10, 128, 255]] * 4, dtype=np.uint8).T.copy()
    lin = srgb_to_linear(x)
    c = np.array([0, 10, 128, 255]) / 255.0
    expect = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4) * 255
    np.testing.assert_array_equal(lin[:, 0], np.rint(expect))
    np.testing.assert_array_equal(lin[:, 3], x[:, 3])


def test_colour_values_ranges():
    V, F = make_shape("disk")
    E, EF, _, _ = edge_table(F, len(V))
    boundary = np.zeros(len(V), dtype=bool)
    boundary[E[EF[:, 1] < 0].ravel()] = True
    g = np.linspace(0, 1, len(V))
    vals, lo, hi = colour_values(V, F, g, boundary, "growth factor")
    assert (lo, hi) == (0.0, 1.0) and vals is not None
    q, lo, hi = colour_values(V, F, g, boundary, "face quality")
    assert ((q > 0.5) & (q <= 1.0)).all() and (lo, hi) == (0.0, 1.0)
    K, lo, hi = colour_values(V, F, g, boundary, "curvature")
    assert lo == -hi and hi > 0 and (K[boundary] == 0).all()
    # the range leaves the strongest tenth of the interior beyond its ends (shown clipped)
    beyond = np.mean(np.abs(K[~boundary]) > hi)
    assert 0.05 < beyond <= 0.1 + 1e-9
    legend = legend_html("curvature", lo, hi)
    assert f"≥ {hi:.3g}" in legend and f"≤ {lo:.3g}" in legend
    assert "≥" not in legend_html("growth factor", 0.0, 1.0)
    with pytest.raises(ValueError, match="allowed"):
        colour_values(V, F, g, boundary, "rainbow")


def _read_display_glb(data: bytes) -> dict:
    """Decode the app's compact GLB independently: dequantised positions, vertex colours,
    triangles and boundary lines."""
    import json

    assert data[:4] == b"glTF" and struct.unpack("<I", data[8:12])[0] == len(data)
    n_json = struct.unpack("<I", data[12:16])[0]
    gltf = json.loads(data[20 : 20 + n_json])
    assert gltf["extensionsRequired"] == ["KHR_mesh_quantization"]
    # nothing three.js loads asynchronously (a texture's image): the viewer drops the old mesh
    # when a GLB arrives and shows nothing until the new one is parsed
    assert not {"images", "textures"} & gltf.keys()
    binary = data[20 + n_json + 8 :]
    types = {5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32}
    # glTF: every vertex attribute's elements start on a 4-byte boundary in their view
    for prim in gltf["meshes"][0]["primitives"]:
        for i in prim["attributes"].values():
            acc = gltf["accessors"][i]
            assert acc.get("byteOffset", 0) % 4 == 0
            assert gltf["bufferViews"][acc["bufferView"]].get("byteStride", 4) % 4 == 0

    def read(i, width):
        acc = gltf["accessors"][i]
        view = gltf["bufferViews"][acc["bufferView"]]
        stride = view.get("byteStride", np.dtype(types[acc["componentType"]]).itemsize * width)
        start = view["byteOffset"] + acc.get("byteOffset", 0)
        raw = np.frombuffer(binary[view["byteOffset"] : view["byteOffset"]
                                   + view["byteLength"]], dtype=np.uint8)
        rows = raw[start - view["byteOffset"] :][: acc["count"] * stride if width > 1 else None]
        if width == 1:
            return np.frombuffer(rows.tobytes()[: acc["count"] * stride],
                                 dtype=types[acc["componentType"]])
        rows = np.lib.stride_tricks.as_strided(
            rows, shape=(acc["count"], stride), strides=(stride, 1))
        size = np.dtype(types[acc["componentType"]]).itemsize
        return np.frombuffer(rows[:, : width * size].tobytes(),
                             dtype=types[acc["componentType"]]).reshape(acc["count"], width)

    node = gltf["nodes"][0]
    prims = gltf["meshes"][0]["primitives"]
    raw = read(prims[0]["attributes"]["POSITION"], 3)
    acc = gltf["accessors"][prims[0]["attributes"]["POSITION"]]
    # glTF: a normalised accessor's bounds are the stored integers (viewers cull and pick by
    # them; bounds in the normalised range shrink the box to a point)
    assert acc["min"] == raw.min(axis=0).tolist() and acc["max"] == raw.max(axis=0).tolist()
    q = raw.astype(np.float64) / 32767.0
    out = {
        "V": np.asarray(node["translation"]) + q * np.asarray(node["scale"]),
        "rgb": read(prims[0]["attributes"]["COLOR_0"], 3),
        "F": read(prims[0]["indices"], 1).reshape(-1, 3),
        "lines": read(prims[1]["indices"], 1).reshape(-1, 2) if len(prims) > 1 else None,
        "scale": float(node["scale"][0]),
    }
    return out


def test_frame_of_a_real_snapshot(paused):
    paused.toggle_pick(int(paused.snapshot.ids[_interior_vertex(paused.snapshot)]))
    for _ in range(30):
        paused.request_step()
        paused.advance()
    s = paused.snapshot
    fr = build_frame(s)
    assert (fr.n_vertices, fr.n_faces, fr.step) == (s.n_vertices, s.n_faces, s.step)
    assert fr.n_boundary == len(s.boundary_edges) and len(fr.picked) == 1
    assert fr.n_sources == int(s.sources.sum()) and fr.n_picked == 1
    np.testing.assert_allclose(fr.bbox, [s.V.min(axis=0), s.V.max(axis=0)])
    g = _read_display_glb(fr.glb)
    # positions to 16 bits of the largest extent, faces as the engine's triangles re-wound
    assert np.abs(g["V"] - s.V).max() <= g["scale"] / 32767.0
    np.testing.assert_array_equal(np.sort(g["F"], axis=1), np.sort(s.F, axis=1))
    # the colormap at each vertex's index, in linear light (glTF vertex colours)
    lut = colormap_bytes("growth factor")
    ends = COLOURINGS["growth factor"].anchors[[0, -1]]
    np.testing.assert_array_equal(lut[[0, 255]], ends)
    srgb = lut[colour_index(s.growth, 0.0, 1.0)]
    np.testing.assert_array_equal(g["rgb"], srgb_to_linear(
        np.column_stack([srgb, np.full(len(srgb), 255, np.uint8)]))[:, :3])
    np.testing.assert_array_equal(g["lines"], s.boundary_edges)
    # compact: 12 bytes a vertex (16-bit positions, 8-bit colours, no normals), 16-bit faces
    assert len(fr.glb) < 26 * s.n_vertices
    assert _read_display_glb(build_frame(s, boundary=False).glb)["lines"] is None
    series = PlotSeries(max_points=4)
    for step in range(10):
        series.add(1, step, 100 + step, 0.9, 0.1)
    x, nv, q, th = series.arrays()
    assert len(x) <= 4 and x[0] == 0 and x[-1] == 9 and (nv == 100 + x).all()
    series = PlotSeries()
    for step in range(10):
        series.add(1, step, 100 + step, 0.9, 0.1)
    series.add(2, 3, 7, 0.8, 0.2)  # a branch from step 2 of branch 1
    x, nv, _, _ = series.arrays([(2, None), (1, 2)])
    assert list(x) == [0.0, 1.0, 2.0, 3.0] and nv[-1] == 7
    assert list(series.arrays([(2, None), (1, 2)], upto=2)[0]) == [0.0, 1.0, 2.0]


def test_colour_index_ends_clamping_and_nan():
    idx = colour_index(np.array([0.0, 1.0, -3.0, 5.0, np.nan, 0.5]), 0.0, 1.0)
    assert list(idx) == [0, 255, 0, 255, 0, 128]


# ---------------------------------------------------------------- downloads


def test_ply_and_obj_load_back_with_growth(paused):
    paused.request_step()
    paused.advance()
    s = paused.snapshot
    ply = trimesh.load(io.BytesIO(ply_bytes(s)), file_type="ply", process=False)
    np.testing.assert_allclose(ply.vertices, s.V)
    np.testing.assert_array_equal(ply.faces, s.F)
    raw = ply.metadata["_ply_raw"]["vertex"]["data"]
    np.testing.assert_allclose(raw["growth"], s.growth.astype(np.float32))
    np.testing.assert_array_equal(raw["id"], s.ids)
    obj = trimesh.load(io.BytesIO(obj_bytes(s)), file_type="obj", process=False)
    np.testing.assert_allclose(obj.vertices, s.V, rtol=1e-15)
    np.testing.assert_array_equal(obj.faces, s.F)
    glb = trimesh.load(io.BytesIO(glb_bytes(s)), file_type="glb", force="mesh", process=False)
    assert len(glb.faces) == s.n_faces


def test_png_and_scene_download(paused):
    from PIL import Image

    img = np.zeros((8, 12, 3), dtype=np.uint8)
    img[2:5, 3:9] = (200, 30, 40)
    back = np.asarray(Image.open(io.BytesIO(png_bytes(img))))
    np.testing.assert_array_equal(back, img)
    from cabbage.app.controller import reproducing_scene

    paused.set_param("bending_stiffness", 0.015)
    paused.request_step()
    paused.advance()
    scene = Scene.from_toml(reproducing_scene(paused.sim, paused.snapshot.step).to_toml())
    assert scene.max_steps == 1 and scene.shape == "disk"
    assert {"step": 0, "set": {"bending_stiffness": 0.015}} in scene.schedule


# ---------------------------------------------------------------- the app object (no browser)


@pytest.fixture
def app():
    from cabbage.app.main import App

    a = App(port=0, playing=False, engine="thread")
    yield a
    a.server.stop()


def test_upload_is_validated_and_refused_visibly(app):
    from cabbage.app.main import read_uploaded_mesh

    from cabbage.errors import MeshError

    with pytest.raises(MeshError, match="unsupported format"):
        read_uploaded_mesh("notes.txt", b"hello")
    app._upload("broken.obj", b"this is not a mesh\n", client=None)
    assert "upload refused" in app.gui.message.content and "broken.obj" in app.gui.message.content
    app._upload("points.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", client=None)
    assert "upload refused" in app.gui.message.content and "no triangles" in app.gui.message.content
    assert app.controller.advance() is False  # nothing was reset
    # a good upload replaces the run with the user's mesh
    V, F = make_shape("annulus", vertices=200)
    app._upload("ring.obj", obj_bytes(Snapshot(V, F, np.zeros(len(V)), np.zeros(len(V), bool),
                                               np.zeros(len(V), bool), np.arange(len(V)),
                                               np.zeros((0, 2), np.int64), 0)), client=None)
    assert app.controller.advance() is True
    expect = Scene(shape=None, mesh_data=(V, F)).build().snapshot().V
    np.testing.assert_allclose(app.controller.snapshot.V, expect, atol=1e-12)
    assert app.controller.label == "ring.obj" and "ring.obj" in app.gui.message.content


def test_the_plots_get_their_points_while_no_tab_watches():
    # The app grows at once; the plots started where the first tab connected (step 90), and a
    # point a second left the default form's run with seven of them.
    from cabbage.app.main import App

    a = App(Scene(shape="disk"), port=0, playing=True, engine="thread",
            max_vertices=100_000).start()
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(a.plots.arrays()[0]) < 6:
            time.sleep(0.2)
        steps, nv, q, _ = a.plots.arrays()
    finally:
        a.stop()
        a.server.stop()
    assert len(steps) >= 6 and steps[0] <= 20  # from the start, with no tab open
    assert np.all(np.diff(steps) > 0) and nv[-1] > nv[0] and np.all(q > 0.5)


def test_a_box_counts_the_vertices_it_changes_as_its_undo_entry_does():
    # "box: 837 vertices picked" while Undo said "(836)": one was picked already
    from cabbage.app.main import box_change

    picked = np.zeros(10, dtype=bool)
    picked[[2, 3]] = True
    idx, level, text = box_change(picked, np.array([1, 2, 5]), remove=False)
    assert idx.tolist() == [1, 5] and level == "info" and text == "box: 2 vertices picked"
    idx, level, text = box_change(picked, np.array([1, 2, 3]), remove=True)
    assert idx.tolist() == [2, 3] and text == "box: 2 vertices unpicked"
    for caught, remove, words in (([2, 3], False, "not picked already"),
                                  ([1, 5], True, "that is picked"),
                                  ([], False, "drag it over the mesh")):
        idx, level, text = box_change(picked, np.array(caught, dtype=np.int64), remove)
        assert not len(idx) and level == "warning" and words in text


def test_reset_starts_from_the_shape_chosen_after_an_upload(app):
    # After an upload the dropdown still read "disk": choosing annulus, then disk again,
    # and Reset restarted the upload, as the choice read the same as at its start.
    V, F = make_shape("annulus", vertices=300)
    app._upload("ring.obj", _obj_file(V, F), client=None)
    app.controller.advance()
    assert app.controller.label == "ring.obj" and app.gui.shape.value == "disk"
    app._reset_from_panel()  # nothing chosen: the upload again
    app.controller.advance()
    assert app.controller.label == "ring.obj"
    app.gui.shape.value = "annulus"  # what a browser's choice does (runs on_update)
    app.gui.shape.value = "disk"
    app._reset_from_panel()
    app.controller.advance()
    assert app.controller.label != "ring.obj" and app.controller.scene.shape == "disk"
    app._reset_from_panel()  # and a Reset after that is the disk again
    app.controller.advance()
    assert app.controller.scene.shape == "disk"


def test_upload_that_needs_repairs_is_prepared_and_says_so(app, tmp_path):
    from _foreign import scan_like

    from cabbage.mesh.io import write_mesh

    V, F, _ = scan_like()
    write_mesh(tmp_path / "scan.ply", V, F)
    app._upload("scan.ply", (tmp_path / "scan.ply").read_bytes(), client=None)
    assert app.controller.advance() is True  # the run restarted on the prepared mesh
    text = app.gui.message.content  # one message: what started, and what preparing changed
    assert text.startswith("ℹ️ started from scan.ply; prepared 'scan.ply'")
    assert "split 2 bowtie vertices" in text
    assert "kept the largest piece" in text and "Hausdorff distance" in text
    snap = app.controller.snapshot
    summary = check_mesh(snap.V, snap.F)
    assert summary.components == 1 and abs(summary.n_vertices - 3000) < 400


def _obj_file(V, F) -> bytes:
    """The OBJ file of the mesh ``(V, F)``, as an upload brings it."""
    n = len(V)
    return obj_bytes(Snapshot(V, F, np.zeros(n), np.zeros(n, bool), np.zeros(n, bool),
                              np.arange(n), np.zeros((0, 2), np.int64), 0))


def test_a_fine_clean_upload_is_kept_when_its_coarse_copy_would_cross(monkeypatch):
    # The app's own PLY download of a grown form (30,000 vertices) was coarsened on upload,
    # which made its close sheets cross, and the upload was refused as the user's fault.
    import cabbage.app.main as main_mod

    import cabbage.mesh.prepare as prep
    from cabbage.intersect import self_intersecting_faces

    V, F = make_shape("disk", vertices=5000)
    data = _obj_file(V, F)
    monkeypatch.setattr(main_mod, "UPLOAD_PREPARE_ABOVE", 1000)  # "far too fine" from here
    real = prep.prepare_mesh
    V2, F2, notes = main_mod.load_uploaded_mesh("fine.obj", data)
    assert V2.shape[0] < V.shape[0] and notes[0].startswith("prepared 'fine.obj'")

    def crossing_copy(V, F, **kw):  # a coarse copy whose sheets pass through each other
        result = real(V, F, **kw)
        n = result.V.shape[0]
        W = np.vstack([result.V, [[0, 0, 5], [1, 0, 5], [0, 1, 5],
                                  [0.2, 0.2, 4], [0.2, 0.2, 6], [0.3, 0.3, 5]]])
        G = np.vstack([result.F, [[n, n + 1, n + 2], [n + 3, n + 4, n + 5]]])
        assert self_intersecting_faces(W, G).any()
        return prep.PrepareResult(V=W, F=G, repairs=result.repairs,
                                  hausdorff=result.hausdorff, diagonal=result.diagonal,
                                  notes=result.notes)

    monkeypatch.setattr(prep, "prepare_mesh", crossing_copy)
    V3, F3, notes = main_mod.load_uploaded_mesh("fine.obj", data)
    assert np.array_equal(F3, F) and np.allclose(V3, V, atol=1e-6)
    assert len(notes) == 1 and notes[0].startswith("kept 'fine.obj' as it is (") \
        and "raise stop at" in notes[0]
    # a start that needs repairs is never kept as it is: there is nothing clean to keep
    _, _, notes = main_mod.load_uploaded_mesh("dup.obj", _obj_file(V, np.vstack([F, F[:1]])))
    assert notes[0].startswith("prepared 'dup.obj'")


def test_meshlab_used_from_a_handler_thread_does_not_abort_the_app_at_exit(tmp_path):
    # MeshLab loaded first by a handler thread (an upload being repaired) corrupted the heap:
    # the app aborted when it stopped, about one run in two.  The app loads it first.
    import subprocess
    import sys
    from pathlib import Path

    mesh = tmp_path / "fin.obj"  # three faces on one edge: repaired on upload
    mesh.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 -1 0\nv 0 0 1\nf 1 2 3\nf 2 1 4\nf 1 2 5\n")
    script = (  # the app as it starts, then an upload repaired in a handler's thread
        "import sys, threading\n"
        "from cabbage.app.main import App, load_uploaded_mesh\n"
        "app = App(port=0, playing=False, engine='thread')\n"
        "data = open(sys.argv[1], 'rb').read()\n"
        "t = threading.Thread(target=load_uploaded_mesh, args=('fin.obj', data))\n"
        "t.start(); t.join()\n"
        "app.server.stop()\n")
    root = Path(__file__).resolve().parents[1]
    for _ in range(4):
        proc = subprocess.run([sys.executable, "-c", script, str(mesh)], cwd=root,
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-300:]


def test_panel_sliders_follow_the_engine_and_refuse_out_of_range(app):
    slider = app.gui.params["cutoff"]
    slider.value = 0.3  # what a browser's slider event does (runs on_update)
    assert app.controller.params.cutoff == 0.3
    app.controller.advance()
    assert app.controller.sim.params.cutoff == 0.3
    app.gui.params["dt"].value = 0.02  # within its slider, fine alone...
    app.gui.params["stretch_stiffness"].max = 8.0
    app.gui.params["stretch_stiffness"].value = 8.0  # ...but 8 * 0.02 breaks the coupled limit
    app.settle_typing()  # a refusal is reported once the typing settles
    assert "stretch stiffness * time step" in app.gui.message.content
    assert app.gui.params["stretch_stiffness"].value == app.controller.params.stretch_stiffness
    assert app.controller.params.stretch_stiffness == 2.0
    # a pick switches the source mode; the dropdown follows
    snap = app.controller.snapshot
    app.controller.toggle_pick(int(snap.ids[_interior_vertex(snap)]))
    app.controller.advance()
    assert app.gui.sources.value == "both"
    assert app.scene_toml().count("pick") >= 1


# ---------------------------------------------------------------- the engine process


def test_engine_process_applies_commands_and_reports_back():
    from cabbage.app.engine import EngineProcess

    eng = EngineProcess(Scene(shape="disk"), playing=False)
    events = []
    eng.subscribe(events.append)
    try:
        assert eng.snapshot.step == 0 and eng.alive
        with pytest.raises(ParameterError, match="cutoff"):
            eng.set_param("cutoff", 2.0)  # refused here, at once
        eng.set_param("cutoff", 0.4)
        assert eng.params.cutoff == 0.4  # shown at once, applied by the child
        _until(lambda: eng.engine_params.cutoff == 0.4, "the child to apply cutoff")
        v = eng.version
        eng.request_step()
        snap, v2 = eng.wait_for_snapshot(v, timeout=60)
        assert v2 > v and snap.step == 1
        k = _interior_vertex(snap)
        origin = snap.V[k] + np.array([0.0, 0.0, 2.0])
        vid = eng.pick_ray(origin, snap.V[k] - origin)
        assert vid == int(snap.ids[k])
        _until(lambda: eng.snapshot.picked.sum() == 1, "the pick to come back")
        assert eng.engine_params.sources == "both"
        assert any(e.kind == "params" for e in events)
        text = eng.scene_toml(eng.snapshot.step)
        scene = Scene.from_toml(text)
        assert scene.max_steps == 1 and scene.params.cutoff == 0.5  # initial params...
        assert any(e.get("set", {}).get("cutoff") == 0.4 for e in scene.schedule)  # ...+ change
        eng.play()
        _until(lambda: eng.snapshot.step >= 3, "steps while playing")
        eng.pause()
        _until(lambda: not eng.playing, "pause")
    finally:
        eng.close()
    assert not eng.alive


def _until(cond, what, timeout=60.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


class _FakeClient:
    """Stands in for a browser tab: records downloads, renders a flat image."""

    def __init__(self) -> None:
        self.files: dict[str, bytes] = {}
        self.notes: list[str] = []
        self.camera = type("Cam", (), {"image_height": 120, "image_width": 160})()

    def send_file_download(self, name, data, save_immediately=False):
        self.files[name] = data

    def add_notification(self, title, body, **kw):
        self.notes.append(body)

    def get_render(self, h, w, transport_format="png", timeout=None):
        img = np.zeros((h, w, 4), dtype=np.uint8)
        img[..., 1] = 200
        img[..., 3] = 255
        return img


def test_every_download_and_the_recording(app):
    c = app.controller
    c.request_step()
    c.advance()
    snap, version = c.snapshot, c.version
    app.gui.record.value = True  # start recording before the frame is shown
    app._display(snap, version)
    client = _FakeClient()
    for kind in ("PLY", "OBJ", "GLB", "TOML", "PNG"):
        app._download(kind, client)
    stem = f"cabbage_step{snap.step}"
    assert set(client.files) == {stem + ext for ext in (".ply", ".obj", ".glb", ".toml", ".png")}
    from cabbage.mesh.io import read_mesh

    tmp = __import__("tempfile").mkdtemp()
    for ext in (".ply", ".obj", ".glb"):
        path = f"{tmp}/m{ext}"
        open(path, "wb").write(client.files[stem + ext])
        data = read_mesh(path)
        assert len(data.V) == snap.n_vertices, ext
    data = read_mesh(f"{tmp}/m.ply")
    np.testing.assert_allclose(data.growth, snap.growth, rtol=1e-6)
    np.testing.assert_array_equal(data.sources, snap.sources)
    assert Scene.from_toml(client.files[stem + ".toml"].decode()).max_steps == snap.step
    from PIL import Image

    png = np.asarray(Image.open(io.BytesIO(client.files[stem + ".png"])))
    assert png.shape == (240, 320, 4) and (png[..., 1] == 200).all()  # twice the canvas
    # the recording: refused while still recording, then a standalone page
    app._download_recording(client)
    assert "untick" in client.notes[-1]
    app.gui.record.value = False
    app._download_recording(client)
    html = client.files["cabbage_growth.html"].decode()
    assert "__VISER_EMBED_DATA__" in html and html.startswith("<!doctype html>")


def test_png_download_is_twice_the_canvas_within_its_cap():
    from cabbage.app.main import PNG_MAX_SIDE, png_size

    assert png_size(800, 1280) == (1600, 2560)
    h, w = png_size(3000, 2000)  # a tall 4K window: the longer side capped, the shape kept
    assert h == PNG_MAX_SIDE and abs(w / h - 2000 / 3000) < 1e-3
    assert png_size(0, 0) == (128, 128)  # a canvas not measured yet


def test_cad_download_is_a_closed_nurbs_solid(app, tmp_path):
    from cabbage.cad.nurbs import read_3dm

    c = app.controller
    c.request_step()
    c.advance()
    snap = c.snapshot
    app._display(snap, c.version)
    client = _FakeClient()
    app._download("3DM", client)
    name = f"cabbage_step{snap.step}.3dm"
    assert set(client.files) == {name}, client.notes
    path = tmp_path / name
    path.write_bytes(client.files[name])
    report = read_3dm(str(path))
    assert report.n_breps == 1 and report.valid and report.solid and report.volume > 0


def test_shell_thickness_field_sets_the_growth_and_the_3dm(app, tmp_path):
    import rhino3dm

    from cabbage.mesh.io import read_mesh

    c = app.controller
    app.gui.cad_thickness.value = 0.01  # what a browser's number field does
    app.settle_typing()
    assert c.params.shell_thickness == 0.01
    c.request_step()
    c.advance()
    snap = c.snapshot
    app._display(snap, c.version)
    client = _FakeClient()
    app._download("3DM", client)
    app._download("PLY", client)
    stem = f"cabbage_step{snap.step}"
    path = tmp_path / "solid.3dm"
    path.write_bytes(client.files[stem + ".3dm"])
    model = rhino3dm.File3dm.Read(str(path))
    (solid,) = [o for o in model.Objects if isinstance(o.Geometry, rhino3dm.Brep)]
    assert solid.Geometry.IsValid and solid.Geometry.IsSolid
    assert float(solid.Attributes.GetUserString("cabbage.thickness")) == 0.01
    assert float(solid.Attributes.GetUserString("cabbage.shell_thickness")) == 0.01
    (tmp_path / "grown.ply").write_bytes(client.files[stem + ".ply"])
    assert read_mesh(tmp_path / "grown.ply").shell_thickness == 0.01
    app.gui.cad_thickness.value = 0.0  # off again
    app.settle_typing()
    assert c.params.shell_thickness is None


def test_quality_dropdown_applies_presets_and_follows_the_engine(app):
    from cabbage.app.gui import QUALITY_MODES, quality_changes, quality_of

    from cabbage.params import PRESETS, Params

    assert QUALITY_MODES == ("standard", *PRESETS) and app.gui.quality.value == "standard"
    assert quality_of(Params()) == "standard"
    app.gui.quality.value = "final"  # what a browser's dropdown event does
    assert app.controller.params.strict is True and app.controller.params.geodesic_refresh == 5
    app.controller.advance()
    assert app.controller.sim.params.strict is True
    assert quality_of(app.controller.sim.params) == "final"
    app.gui.quality.value = "standard"
    app.controller.advance()
    assert app.controller.sim.params == Params().replace(
        **{k: getattr(app.controller.sim.params, k) for k in ("seed",)})
    # a parameter set from elsewhere (a scene, another tab) moves the dropdown
    app.controller.set_params(**quality_changes("preview"))
    app.controller.advance()
    app._sync_params()
    assert app.gui.quality.value == "preview"
    with pytest.raises(ValueError, match="allowed: standard, preview, final"):
        quality_changes("ultra")


def test_method_dropdown_switches_the_engine_and_shows_its_sliders(app):
    from cabbage.params import METHOD_FIELDS

    c, g = app.controller, app.gui
    assert g.method.value == "shell" and c.params.method == "shell"
    shell_only = [f for f in METHOD_FIELDS["shell"] if f in g.params]
    collision_only = [f for f in METHOD_FIELDS["collision"] if f in g.params]
    assert shell_only and len(collision_only) == 2
    assert all(g.params[f].visible for f in shell_only)
    assert not any(g.params[f].visible for f in collision_only)
    c.request_step()
    c.advance()
    assert c.sim.last_stats.repulsion_pairs == 0  # the shell method has no repulsion
    g.method.value = "collision"  # what a browser's dropdown event does
    for _ in range(3):
        c.request_step()
        c.advance()
    assert c.sim.params.method == "collision" and c.sim.last_stats.repulsion_pairs > 0
    app._sync_params()
    assert not any(g.params[f].visible for f in shell_only)
    assert all(g.params[f].visible for f in collision_only)
    assert g.params["collision_stiffness"].visible  # the corrective collision serves both
    g.params["growth_collision_stiffness"].value = 3.0
    assert c.params.growth_collision_stiffness == 3.0
    # undo restores the repulsion stiffness, then the method
    assert c.undo_label == "repulsion stiffness"
    c.undo()
    c.advance()
    assert c.params.growth_collision_stiffness == 2.0
    assert c.undo_label == "method"
    c.undo()
    c.advance()
    assert c.params.method == "shell"
    app._sync_params()
    assert g.method.value == "shell" and g.params["bending_stiffness"].visible
    # a method set from elsewhere (a scene, another tab) moves the dropdown
    c.set_params(method="collision")
    app._sync_params()
    assert g.method.value == "collision"


def test_a_refused_method_switch_snaps_the_dropdown_back(app):
    c, g = app.controller, app.gui
    c.set_params(growth_collision_stiffness=8.0, dt=0.02)  # fine for the shell method
    c.advance()
    g.method.value = "collision"  # 8 x 0.02 > 0.1: explicit Euler would explode
    assert c.params.method == "shell" and g.method.value == "shell"
    assert "growth_collision_stiffness * dt" in g.message.content
    assert g.params["bending_stiffness"].visible


def test_a_rewound_state_remembers_the_method_that_grew_it(app):
    c, g = app.controller, app.gui
    for _ in range(4):
        c.request_step()
        c.advance()
    g.method.value = "collision"
    for _ in range(4):
        c.request_step()
        c.advance()
    assert c.sim.params.method == "collision" and c.sim.step_count == 8
    c.show_state(3)
    c.advance()
    snap, version, shown = c.latest()
    app._display(snap, version, shown)
    assert shown.step == 3 and shown.params.method == "shell"
    assert "method shell (now collision)" in g.history_info.content
    c.show_state(7)
    c.advance()
    assert c.shown.params.method == "collision"


def test_history_panel_follows_the_state_on_show(app):
    c = app.controller
    for _ in range(12):
        c.request_step()
        c.advance()
    app.gui.params["cutoff"].value = 0.3  # what a browser's slider event does
    c.advance()
    c.show_state(5)
    c.advance()
    snap, version, shown = c.latest()
    app._display(snap, version, shown)
    g = app.gui
    assert (g.history.min, g.history.max, g.history.value) == (0, 12, 5)
    assert g.branch.value.startswith("#1 disk") and g.undo.label == "Undo cutoff"
    text = g.history_info.content
    assert "showing step 5" in text and "cutoff 0.5 (now 0.3)" in text
    assert "13 states kept (every step)" in text
    app.gui.history.value = 9  # the user moves the slider
    c.advance()
    assert c.shown.step == 9 and not c.shown.live


def test_cli_refuses_a_history_budget_below_10_mb(capsys):
    from cabbage.cli import main

    assert main(["app", "--history-mb", "5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: --history-mb must be in 10..1000000, got 5"] or (
        len(err) == 1 and "--history-mb must be in 10..1000000, got 5" in err[0])


def test_the_printed_address_opens_in_a_browser_for_every_host():
    from cabbage.app.main import browser_url

    assert browser_url("0.0.0.0", 8080) == "http://127.0.0.1:8080"
    assert browser_url("::", 8080) == "http://[::1]:8080"
    assert browser_url("::1", 81) == "http://[::1]:81"
    assert browser_url("localhost", 81) == "http://localhost:81"


@pytest.mark.parametrize("host, needle", [
    ("999.1.1.1", "is not a valid IP address"),
    (" 127.0.0.1", "has spaces around it"),
    ("192.0.2.1", "is not an address of this machine"),  # TEST-NET-1: no machine has it
    ("no-such-host.invalid", "is not a name this machine knows"),
])
def test_cli_refuses_a_host_it_cannot_listen_on_at_once(capsys, host, needle):
    from cabbage.cli import main

    assert main(["app", "--host", host, "--paused"]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and "127.0.0.1" in err and "\n" not in err


def test_scene_uploads_are_validated_and_library_scenes_start_with_their_limits(app):
    c = app.controller
    bad = {
        "leaf.toml": (b'[scene]\nmesh = "leaf.obj"\n', "names the mesh file 'leaf.obj'"),
        "broken.toml": (b"[scene]\nshape = \n", "not valid TOML"),
        "odd.toml": (b"\xff\xfe\x00[", "not a UTF-8 text file"),
        "notes.txt": (b"[scene]\n", "ends in .toml"),
        "keys.toml": (b'[scene]\nshape = "disk"\ncolour = 3\n', "unknown key 'colour'"),
        "param.toml": (b"[params]\ncutoff = 3.0\n", "cutoff"),
    }
    for name, (content, why) in bad.items():
        app._upload_scene(name, content, client=None)
        text = app.gui.message.content
        assert "scene upload refused" in text and why in text and "\n" not in text, name
    assert c.advance() is False  # nothing was started
    # a scene downloaded from the app (its mesh inline) loads back with its schedule and picks
    for _ in range(3):
        c.request_step()
        c.advance()
    c.set_param("cutoff", 0.3)
    c.toggle_pick(int(c.snapshot.ids[_interior_vertex(c.snapshot)]))
    c.request_step()
    c.advance()
    V, F = make_shape("annulus", vertices=300)
    text = Scene(shape=None, mesh_data=(V, F), params=Params(cutoff=0.4), max_vertices=900,
                 schedule=[{"step": 2, "set": {"gravity": 0.1}}]).to_toml()
    app._upload_scene("mine.toml", text.encode(), client=None)
    c.advance()
    assert c.label == "mine.toml" and c.max_vertices == 900 and c.playing
    assert c.sim.params.cutoff == 0.4 and c.sim.schedule[2][0]["set"] == {"gravity": 0.1}
    # the library: the shipped scenes, each starting at once with its own stop-at count
    from cabbage.app.gui import scene_library

    library = scene_library()
    assert {"coral", "default", "kale", "mobius", "petal", "twist"} <= set(library)
    app._load_library_scene("kale", client=None)
    c.advance()
    kale = Scene.load(library["kale"])
    assert c.label == "kale.toml" and c.max_vertices == kale.max_vertices == 15000
    assert c.sim.params == kale.params and c.sim.step_count >= 1
    assert len(c.history.branches) == 3  # the two runs before are still in the History


def test_settler_runs_only_the_last_call_of_a_burst():
    import threading

    from cabbage.app.main import Settler

    ran: list[int] = []
    done = threading.Event()
    s = Settler(0.05)
    for i in range(5):
        s.later("k", lambda i=i: (ran.append(i), done.set()))
    assert s.waiting == 1
    assert done.wait(5.0)
    assert ran == [4] and s.waiting == 0
    s.later("a", lambda: ran.append(10))
    s.later("b", lambda: ran.append(11))
    s.drop("a")
    s.flush()  # runs what waits, at once
    assert ran == [4, 11] and s.waiting == 0


def test_numbers_typed_into_boxes_apply_only_once_the_typing_settles(app):
    """A browser reports every keystroke: "2000" typed into memory (MB) must not first apply
    2 (refused) and 20 (which would thin the History out for good), nor "50000" typed into
    stop at first 5 (which pauses a growing run)."""
    c, g = app.controller, app.gui
    for _ in range(30):
        c.request_step()
        c.advance()
    states = c.history_info()["states"]
    budget = c.history_info()["budget"]
    for typed in (2, 20, 200, 2000):
        g.history_mb.value = typed
    for typed in (5, 50, 500, 5000, 50000):
        g.max_vertices.value = typed
    c.advance()
    assert c.history_info()["budget"] == budget and c.max_vertices == 30_000  # nothing yet
    snap, version, shown = c.latest()
    app._display(snap, version, shown)  # the panel refreshes meanwhile: it leaves them alone
    app._sync_params()
    assert g.max_vertices.value == 50000 and g.history_mb.value == 2000
    app.settle_typing()
    c.advance()
    info = c.history_info()
    assert info["budget"] == 2000e6 and info["states"] == states
    assert c.max_vertices == 50_000
    assert "⚠️" not in g.message.content  # no refusal of the keystrokes on the way
    # a final value that is out of range is refused and the box shows what is in force
    g.history_mb.value = 5
    app.settle_typing()
    assert "at least 10 MB" in g.message.content and g.history_mb.value == 2000
    assert c.history_info()["states"] == states


def test_a_slider_refuses_only_the_value_the_typing_ends_on(app):
    c, g = app.controller, app.gui
    slider = g.params["cutoff"]
    for typed in (0.0, 0.4, 0.45):  # "0", "0.4", "0.45": the first is out of range
        slider.value = typed
        app._sync_params()  # a panel refresh while typing does not undo the keystroke
        assert slider.value == typed
    app.settle_typing()
    assert c.params.cutoff == 0.45 and slider.value == 0.45
    assert "⚠️" not in g.message.content
    slider.value = 0.0  # the user stops at an out-of-range value
    assert c.params.cutoff == 0.45
    app.settle_typing()
    assert "cutoff" in g.message.content and slider.value == 0.45


def test_a_surface_that_cannot_grow_is_not_played_and_says_what_to_do(app, tmp_path):
    import trimesh

    from cabbage.mesh.io import write_mesh

    c, g = app.controller, app.gui
    s = trimesh.creation.icosphere(subdivisions=2)
    write_mesh(tmp_path / "sphere.ply", np.asarray(s.vertices), np.asarray(s.faces))
    c.play()
    app._upload("sphere.ply", (tmp_path / "sphere.ply").read_bytes(), client=None)
    c.advance()
    text = g.message.content
    assert "started from sphere.ply" in text and "the surface is closed" in text
    assert "Box pick" in text and not c.playing
    assert "growth needs picked sources" not in text  # said once, in full
    c.play()  # refused: nothing would grow
    c.advance()
    assert not c.playing and "nothing can grow" in g.message.content
    step = c.sim.step_count
    snap = c.snapshot
    c.toggle_pick(int(snap.ids[0]))  # a source: now it grows
    c.play()
    c.advance()
    assert c.playing and c.sim.step_count > step
    # the last source unpicked while playing: it pauses and says why
    c.toggle_pick(int(snap.ids[0]))
    for _ in range(3):
        c.advance()
    assert not c.playing and "paused: nothing can grow" in g.message.content


def test_the_same_library_scene_can_be_chosen_again(app):
    from cabbage.app.gui import NO_SCENE

    c, g = app.controller, app.gui
    g.scene.value = "petal"  # what a browser's dropdown event does
    c.advance()
    assert c.label == "petal.toml" and g.scene.value == NO_SCENE
    runs = len(c.history.branches)
    g.scene.value = "petal"  # the same again: a fresh run of it
    c.advance()
    assert c.label == "petal.toml" and len(c.history.branches) == runs + 1


def test_play_replaces_a_stale_pause_message(app):
    c, g = app.controller, app.gui
    c.set_max_vertices(150)
    c.play()
    for _ in range(40):
        c.advance()
        if not c.playing:
            break
    assert not c.playing and "paused at" in g.message.content
    c.set_max_vertices(400)
    c.play()
    assert "growing on from step" in g.message.content and "paused at" not in g.message.content


def test_a_scene_chosen_while_paused_says_what_started(app):
    # choosing a library scene while paused said "growing on from step 0" over its
    # "started from petal.toml"
    c, g = app.controller, app.gui
    assert not c.playing
    g.scene.value = "petal"
    c.advance()
    assert c.playing and "started from petal.toml" in g.message.content
    assert "growing on" not in g.message.content
    # the engine process takes the two commands in turn: the reset, then Play
    c.pause()
    c.reset(Scene(shape="annulus"), label="ring.toml", limits=True)
    c.advance()
    c.play()
    assert "started from ring.toml" in g.message.content
    assert "growing on" not in g.message.content


def test_a_stop_at_below_the_mesh_does_not_pause_a_growing_run(app):
    """A keystroke held back by a busy browser can make "50" of "50000" look final."""
    c, g = app.controller, app.gui
    c.play()
    c.advance()
    n = c.snapshot.n_vertices
    g.max_vertices.value = 50
    app.settle_typing()
    c.advance()
    assert c.playing and c.max_vertices == 30_000 and "not above the" in g.message.content
    assert c.snapshot.n_vertices > n  # it grew on
    g.max_vertices.value = 50_000
    app.settle_typing()
    assert c.max_vertices == 50_000


def test_history_slider_is_disabled_while_one_state_is_kept(app):
    c, g = app.controller, app.gui
    c.advance()
    app._display(*c.latest())
    assert g.history.disabled and (g.history.min, g.history.max) == (0, 1)
    c.request_step()
    c.advance()
    app._display(*c.latest())
    assert not g.history.disabled and (g.history.min, g.history.max) == (0, 1)


def test_sliders_follow_a_scheduled_change(app):
    # a scene's [[schedule]] changes parameters inside the engine's step: the sliders showed
    # the old values while the engine grew with the new ones (and a mesh uploaded next took
    # the hidden ones)
    c = app.controller
    V, F = make_shape("disk", vertices=300)
    text = Scene(shape=None, mesh_data=(V, F), params=Params(cutoff=0.6), max_vertices=5000,
                 schedule=[{"step": 2, "set": {"gravity": 0.2, "cutoff": 0.3}}]).to_toml()
    app._upload_scene("sched.toml", text.encode(), client=None)
    c.pause()
    c.advance()
    assert app.gui.params["cutoff"].value == 0.6 and app.gui.params["gravity"].value == 0.0
    while c.sim.step_count < 3:
        c.request_step()
        c.advance()
    assert c.sim.params.cutoff == 0.3 and c.sim.params.gravity == 0.2
    assert app.gui.params["cutoff"].value == 0.3 and app.gui.params["gravity"].value == 0.2


def test_a_frame_built_again_for_the_same_state_reaches_the_tabs(paused):
    # a colouring chosen while paused builds a new frame of the same snapshot: numbered by
    # the snapshot, it looked no newer than the one each tab had, and no tab redrew
    from cabbage.app.main import _FrameBox
    from cabbage.app.view import build_frame

    box = _FrameBox()
    snap = paused.snapshot
    box.put(build_frame(snap, "growth factor"), snap, None)
    first = box.wait(0, 0.1)
    assert first is not None and box.wait(first[0], 0.05) is None  # a tab that has it waits
    box.put(build_frame(snap, "curvature"), snap, None)
    again = box.wait(first[0], 0.1)
    assert again is not None and again[0] > first[0] and again[2] is snap
    assert again[1].legend != first[1].legend


def test_a_refused_number_puts_back_the_value_from_before_the_typing(app):
    # typing "40" sends "4" (valid, applied at once) and then "40" (refused): the refusal put
    # back 4, a value the user never chose, under a message naming 'stretch_stiffness'
    c, g = app.controller, app.gui
    slider = g.params["stretch_stiffness"]
    assert c.params.stretch_stiffness == 2.0
    slider.value = 4.0
    assert c.params.stretch_stiffness == 4.0  # a keystroke on the way applies at once
    slider.value = 40.0
    app.settle_typing()
    assert c.params.stretch_stiffness == 2.0 and slider.value == 2.0
    text = g.message.content
    assert "stretch stiffness 40 refused" in text and "kept 2" in text
    assert "stretch_stiffness" not in text


def test_a_run_that_stops_growing_pauses_and_says_so():
    # a run whose settings let nothing grow stepped on for ever at the same size
    from cabbage.simulation import STALL_STEPS

    tri = Scene(shape=None, mesh_data=(np.eye(3), np.array([[0, 1, 2]])))
    c = Controller(tri, playing=True)
    messages = []
    c.subscribe(lambda ev: messages.append(ev.text) if ev.kind == "message" else None)
    c.set_steps_per_frame(20)
    for _ in range(2 * STALL_STEPS // 20):
        c.advance()
        if not c.playing:
            break
    assert not c.playing and STALL_STEPS <= c.sim.step_count <= STALL_STEPS + 40
    assert any("growth has stalled" in m and f"in {STALL_STEPS} steps" in m for m in messages)


def _running(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _gone_within(pid: int, seconds: float) -> bool:
    """Whether process ``pid`` has ended (or is a zombie) within ``seconds``."""
    deadline = time.monotonic() + seconds
    while _running(pid):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.1)
    return True


def test_sigterm_stops_the_app_and_its_cad_worker(tmp_path):
    # a service manager stops the app with SIGTERM: the app stopped at once, without running
    # its shutdown, and left the CAD worker process (300 MB) behind
    import os
    import signal
    import subprocess
    import sys

    script = tmp_path / "serve.py"
    script.write_text(
        "from cabbage.app.main import App\n"
        "if __name__ == '__main__':  # (the worker is spawned: it imports this file)\n"
        "    app = App(port=0, playing=False, engine='thread')\n"
        "    app._cad(app.controller.snapshot, None)\n"
        "    print('worker', *[p.pid for p in app._cad_pool._processes.values()], flush=True)\n"
        "    app.serve_forever()\n"
        "    print('stopped', flush=True)\n")
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        line = ""
        while not line.startswith("worker"):  # (viser prints its banner first)
            line = proc.stdout.readline()
            assert line, "the app ended before its CAD worker started"
        worker = int(line.split()[1])
        os.kill(worker, 0)  # alive
        time.sleep(3)  # serving
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0 and "stopped" in out
    if not _gone_within(worker, 5):
        pytest.fail(f"the CAD worker {worker} outlived the app")


def test_the_cad_worker_ends_when_the_app_is_killed(tmp_path):
    # SIGKILL runs no shutdown: the worker, blocked on a queue it holds both ends of, stayed
    # behind (300 MB each time) until it watched for its parent
    import os
    import signal
    import subprocess
    import sys

    script = tmp_path / "app.py"
    script.write_text(
        "import os, time\n"
        "from cabbage.app.export import cad_worker_pool\n"
        "if __name__ == '__main__':  # (the worker is spawned: it imports this file)\n"
        "    pool = cad_worker_pool()\n"
        "    print('worker', pool.submit(os.getpid).result(), flush=True)\n"
        "    time.sleep(120)\n")
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        worker = int(proc.stdout.readline().split()[1])
        assert _running(worker)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        if not _gone_within(worker, 10):
            os.kill(worker, signal.SIGKILL)
            pytest.fail(f"the CAD worker {worker} outlived the killed app")
    finally:
        proc.kill()


def test_a_large_upload_says_it_is_being_read_until_it_is(app, monkeypatch):
    # a 13 MB upload showed nothing for a minute while it was read and remeshed
    import cabbage.app.main as app_main

    monkeypatch.setattr(app_main, "UPLOAD_NOTICE_BYTES", 100)
    shown, removed = [], []

    class Note:
        def remove(self):
            removed.append(True)

    class Client:
        def add_notification(self, title, body, **kw):
            shown.append((title, body, kw.get("loading")))
            return Note()

    V, F = make_shape("annulus", vertices=200)
    text = "".join(f"v {x} {y} {z}\n" for x, y, z in V) + "".join(
        f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F)
    app._upload("ring.obj", text.encode(), client=Client())
    assert shown[0][0] == "Reading the mesh" and "ring.obj" in shown[0][1] and shown[0][2]
    app.controller.advance()
    assert removed == [True] and app.controller.label == "ring.obj"
    app._upload("broken.obj", b"x" * 200, client=Client())  # refused: the notice goes too
    assert removed == [True, True]


def test_engine_advice_is_put_in_the_panel_s_words():
    from cabbage.app.main import _in_panel_words

    from cabbage.cad.pipeline import TORUS_HINT

    text = _in_panel_words(TORUS_HINT)
    assert "repulsion threshold = 0" in text and "--set" not in text
    assert "growth_collision_threshold" not in text
    assert _in_panel_words("lower dt or stretch_stiffness") == (
        "lower time step or stretch stiffness")


def test_the_app_can_be_stopped_twice():
    from cabbage.app.main import App

    a = App(port=0, playing=False, engine="thread")
    a._cad(a.controller.snapshot, None)  # a CAD worker to end
    a.stop()
    a.stop()  # (the pool's process table is gone after the first)
    assert a._cad_pool is None


def test_a_start_near_stop_at_is_told_it_may_pass_it():
    # an upload of 3,012 vertices went to 11,686 in one step with 'stop at' 10,000, unannounced
    c = Controller(Scene(shape="disk"), playing=False, max_vertices=10_000)
    messages = []
    c.subscribe(lambda ev: messages.append(ev.text) if ev.kind == "message" else None)
    c.reset(Scene(shape="disk", vertices=2000), label="fine.obj")
    c.advance()
    assert any("refine a start about sevenfold" in m and "may pass 'stop at' 10,000" in m
               for m in messages)
    c.reset(Scene(shape="disk"), label="coarse")
    messages.clear()
    c.advance()
    assert not any("sevenfold" in m for m in messages)
