"""The numba ray–triangle picking kernel against an independent brute-force reference."""

from __future__ import annotations

import numpy as np
import pytest
from cabbage.app.picking import nearest_vertex_to_ray, pick_vertex, ray_mesh_hit
from hypothesis import given, settings
from hypothesis import strategies as st


def _reference_hit(V, F, origin, direction):
    """Solve ``o + t d = a + u (b - a) + v (c - a)`` face by face with a dense 3x3 solve."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    best = (-1, np.inf, 0.0, 0.0)
    for f, (a, b, c) in enumerate(F):
        A = np.column_stack([-d, V[b] - V[a], V[c] - V[a]])
        if abs(np.linalg.det(A)) < 1e-9 * np.linalg.norm(A[:, 1]) * np.linalg.norm(A[:, 2]):
            continue
        t, u, v = np.linalg.solve(A, np.asarray(origin, float) - V[a])
        if u >= 0 and v >= 0 and u + v <= 1 and t > 0 and t < best[1]:
            best = (f, t, u, v)
    return best


def _grid(n=6, height=None):
    """A triangulated (n x n)-vertex height field over [0, 1]^2."""
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    z = np.zeros_like(x) if height is None else height(x, y)
    V = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    F = []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = i * n + j, (i + 1) * n + j, (i + 1) * n + j + 1, i * n + j + 1
            F += [[a, b, c], [a, c, d]]
    return V, np.asarray(F, dtype=np.int64)


def test_agrees_with_dense_solve_on_a_triangle_soup():
    rng = np.random.default_rng(7)
    V = rng.normal(size=(60, 3))
    F = rng.integers(0, 60, size=(40, 3)).astype(np.int64)
    F = F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])]
    hits = 0
    for _ in range(300):
        origin = rng.normal(size=3) * 4
        # Aim near a random vertex so that a good share of rays hit something.
        direction = V[rng.integers(60)] - origin + 0.2 * rng.normal(size=3)
        face, t, u, v = ray_mesh_hit(V, F, origin, direction)
        rf, rt, ru, rv = _reference_hit(V, F, origin, direction)
        assert face == rf
        if face >= 0:
            hits += 1
            assert t == pytest.approx(rt, rel=1e-9)
            assert (u, v) == pytest.approx((ru, rv), abs=1e-9)
    assert hits > 50


@settings(max_examples=60, deadline=None)
@given(
    face=st.integers(0, 49),
    u=st.floats(0.02, 0.96),
    w=st.floats(0.02, 0.98),
    from_below=st.booleans(),
)
def test_ray_aimed_at_a_point_of_a_face_finds_that_face_and_point(face, u, w, from_below):
    V, F = _grid(6, height=lambda x, y: 0.2 * np.sin(3 * x) * np.cos(2 * y))
    v = (1 - u) * w  # keeps (u, v) inside the triangle
    a, b, c = V[F[face]]
    target = (1 - u - v) * a + u * b + v * c
    origin = target + np.array([0.1, -0.05, -3.0 if from_below else 3.0])
    f, t, hu, hv = ray_mesh_hit(V, F, origin, target - origin)
    assert f == face  # a height field is hit once by a near-vertical ray
    assert t == pytest.approx(np.linalg.norm(target - origin), rel=1e-10)
    assert (hu, hv) == pytest.approx((u, v), abs=1e-9)


def test_nearest_of_two_layers_and_nothing_behind_the_origin():
    V0, F0 = _grid(4)
    V = np.vstack([V0, V0 + [0, 0, 1.0]])
    F = np.vstack([F0, F0 + len(V0)])
    f, t, _, _ = ray_mesh_hit(V, F, [0.4, 0.3, 5.0], [0, 0, -1])
    assert f >= len(F0) and t == pytest.approx(4.0)
    f, t, _, _ = ray_mesh_hit(V, F, [0.4, 0.3, -5.0], [0, 0, 1])
    assert f < len(F0) and t == pytest.approx(5.0)
    f, t, _, _ = ray_mesh_hit(V, F, [0.4, 0.3, 0.5], [0, 0, 1])  # between the layers, upward
    assert f >= len(F0) and t == pytest.approx(0.5)
    assert ray_mesh_hit(V, F, [0.4, 0.3, 5.0], [0, 0, 1])[0] == -1  # both layers behind
    assert ray_mesh_hit(V, F, [3.0, 3.0, 5.0], [0, 0, -1])[0] == -1  # beside the mesh


def test_pick_vertex_is_the_nearest_corner_of_the_hit_face():
    rng = np.random.default_rng(3)
    V, F = _grid(8, height=lambda x, y: 0.1 * x * y)
    for _ in range(100):
        target = np.array([*rng.uniform(0.01, 0.99, 2), 0.0])
        target[2] = 0.1 * target[0] * target[1]
        origin = target + np.array([*rng.normal(scale=0.3, size=2), 2.0])
        i = pick_vertex(V, F, origin, target - origin)
        f = _reference_hit(V, F, origin, target - origin)[0]
        corners = F[f]
        assert i == corners[np.argmin(np.linalg.norm(V[corners] - target, axis=1))]


def test_fallback_to_the_vertex_nearest_the_ray_when_it_misses():
    V, F = _grid(5)
    origin, direction = np.array([1.05, 0.5, 1.0]), np.array([0.0, 0.0, -1.0])
    assert pick_vertex(V, F, origin, direction) == -1
    i = pick_vertex(V, F, origin, direction, tolerance=0.1)
    assert np.allclose(V[i], [1.0, 0.5, 0.0])
    assert pick_vertex(V, F, origin, direction, tolerance=0.01) == -1


def test_nearest_vertex_to_ray_against_numpy():
    rng = np.random.default_rng(11)
    V = rng.normal(size=(500, 3))
    i, _ = nearest_vertex_to_ray(V, [0, 0, 10.0], [0, 0, 1])  # every vertex behind the origin
    assert i == -1
    for _ in range(20):
        o = rng.normal(size=3) * 3
        d = rng.normal(size=3)
        i, dist = nearest_vertex_to_ray(V, o, d)
        u = d / np.linalg.norm(d)
        t = (V - o) @ u
        r = np.linalg.norm((V - o) - np.outer(t, u), axis=1)
        r[t <= 0] = np.inf
        if np.isinf(r).all():
            assert i == -1
        else:
            assert i == int(np.argmin(r)) and dist == pytest.approx(r.min())


def test_a_degenerate_ray_is_refused():
    V, F = _grid(3)
    with pytest.raises(ValueError, match="direction"):
        ray_mesh_hit(V, F, [0, 0, 1], [0, 0, 0])
    with pytest.raises(ValueError, match="finite"):
        ray_mesh_hit(V, F, [np.nan, 0, 1], [0, 0, 1])


# ---------------------------------------------------------------- brush and box selection

from cabbage.app.picking import (  # noqa: E402
    Camera,
    box_select,
    box_select_reference,
    brush_vertices,
)


def _look_down_z(position=(0.5, 0.5, -3.0), fov=0.8, aspect=1.5) -> Camera:
    return Camera(position, (1.0, 0.0, 0.0, 0.0), fov, aspect)  # looks along +z, y down


def test_camera_projection_and_rays_agree():
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.standard_normal(4)
        cam = Camera(tuple(rng.standard_normal(3)), tuple(q / np.linalg.norm(q)),
                     float(rng.uniform(0.3, 1.5)), float(rng.uniform(0.5, 2.0)))
        x, y = rng.uniform(0, 1, 2)
        o, d = cam.ray(x, y)
        S = cam.project((o + 7.0 * d)[None])[0]
        np.testing.assert_allclose(S, [x, y, 7.0 * d @ cam.rotation()[:, 2]], atol=1e-9)
        R = cam.rotation()
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    # the image's top edge is -y in the camera frame (OpenCV): a point above the axis is high up
    cam = _look_down_z((0.0, 0.0, -5.0))
    assert cam.project(np.array([[0.0, -1.0, 0.0]]))[0, 1] < 0.5


def _two_layers():
    """A unit square in front (z = 0) over a larger square behind it (z = 1)."""
    Vf, Ff = _grid(11)
    Vb, Fb = _grid(31)
    Vb = Vb * 3.0 - np.array([1.0123, 1.0371, 0.0])  # no line of sight along a front edge
    Vb[:, 2] = 1.0
    return np.vstack([Vf, Vb]), np.vstack([Ff, Fb + len(Vf)]), len(Vf)


def test_box_select_takes_the_front_layer_and_the_uncovered_part_of_the_back():
    V, F, n_front = _two_layers()
    cam = _look_down_z()
    got = box_select(V, F, cam, (0.0, 0.0), (1.0, 1.0), image_height=400)
    ref = box_select_reference(V, F, cam, (0.0, 0.0), (1.0, 1.0))
    front = got[got < n_front]
    assert len(front) == n_front  # every front vertex is visible
    back = V[got[got >= n_front]]
    # a back vertex seen through the front square would project into the square: none may
    covered = (back[:, 0] > 0.02) & (back[:, 0] < 0.98) & (back[:, 1] > 0.02) & (back[:, 1] < 0.98)
    assert not covered.any()
    assert len(back) > 100  # the uncovered rim of the back square is taken
    assert set(got) == set(ref)  # the ray-cast reference agrees
    # a small box inside the front square takes only front vertices, and only inside the box
    S = cam.project(V)
    small = box_select(V, F, cam, (0.45, 0.4), (0.6, 0.6), image_height=400)
    assert len(small) > 3 and (small < n_front).all()
    assert ((S[small, 0] >= 0.45) & (S[small, 0] <= 0.6)).all()
    assert len(box_select(V, F, cam, (0.0, 0.0), (0.01, 0.01))) == 0


def test_box_select_agrees_with_ray_casting_on_a_grown_sheet():
    from cabbage.scene import Scene

    sim = Scene(shape="disk").build()
    sim.run(max_vertices=3000)
    s = sim.snapshot()
    centre = s.V.mean(axis=0)
    radius = float(np.linalg.norm(s.V - centre, axis=1).max())
    for seed in range(3):
        rng = np.random.default_rng(seed)
        direction = rng.standard_normal(3)
        direction /= np.linalg.norm(direction)
        position = centre - 3.0 * radius * direction
        # camera looking at the centre: z axis along `direction`
        z = direction
        x = np.cross([0.0, 0.0, 1.0], z)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.column_stack([x, y, z])
        from scipy.spatial.transform import Rotation

        xyzw = Rotation.from_matrix(R).as_quat()
        cam = Camera(tuple(position), (xyzw[3], *xyzw[:3]), 0.7, 1.4)
        got = set(box_select(s.V, s.F, cam, (0.3, 0.3), (0.7, 0.7), image_height=700))
        ref = set(box_select_reference(s.V, s.F, cam, (0.3, 0.3), (0.7, 0.7)))
        assert len(ref) > 50 and len(got ^ ref) <= 0.03 * len(ref), seed
        S = cam.project(s.V)
        inside = (S[:, 0] > 0.3) & (S[:, 0] < 0.7) & (S[:, 1] > 0.3) & (S[:, 1] < 0.7)
        assert len(ref) < inside.sum()  # the sheet hides part of itself


def test_brush_takes_the_ball_but_not_a_layer_passing_close_by():
    V, F = _grid(21)  # spacing 0.05
    picked = brush_vertices(V, F, centre=220, radius=0.12)  # centre vertex (0.5, 0.5)
    d = np.linalg.norm(V - V[220], axis=1)
    assert set(picked) == set(np.flatnonzero(d <= 0.12)) and len(picked) > 9
    assert list(brush_vertices(V, F, 220, 0.0)) == [220]
    # a second sheet 0.05 above is inside the ball but not connected to it
    V2 = np.vstack([V, V + [0.0, 0.0, 0.05]])
    F2 = np.vstack([F, F + len(V)])
    assert set(brush_vertices(V2, F2, 220, 0.12)) == set(picked)
