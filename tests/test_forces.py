"""Stretch, bending and external forces: finite differences, invariants, analytic hinges, and
agreement with slow pure-Python references written here from SPEC's formulas."""

from __future__ import annotations

import numpy as np
import pytest

from cabbage.errors import MeshError, ParameterError
from cabbage.forces.bending import (
    add_bending_forces,
    bending_energy,
    dihedral_angles,
)
from cabbage.forces.external import add_gravity, add_torque
from cabbage.forces.stretch import add_stretch_forces, stretch_energy
from cabbage.mesh.adjacency import boundary_neighbours, edge_table

KB = 0.02
K = 2.0

# --------------------------------------------------------------------------- meshes


def grid_mesh(nx: int, ny: int, noise: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A triangulated nx-by-ny grid of spacing 1 (alternating diagonals), jittered in 3D."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.arange(nx, dtype=float), np.arange(ny, dtype=float), indexing="ij")
    V = np.stack([x.ravel(), y.ravel(), np.zeros(nx * ny)], axis=1)
    V += noise * rng.normal(size=V.shape)
    faces = []
    for i in range(nx - 1):
        for j in range(ny - 1):
            a, b, c, d = i * ny + j, (i + 1) * ny + j, (i + 1) * ny + j + 1, i * ny + j + 1
            if (i + j) % 2:
                faces += [(a, b, c), (a, c, d)]
            else:
                faces += [(a, b, d), (b, c, d)]
    return V, np.array(faces, dtype=np.int64)


def mobius_mesh(n: int = 12, w: int = 2, radius: float = 3.0, seed: int = 0):
    """A Möbius band: an n-by-(w+1) strip glued to itself with a half twist, lightly jittered."""
    rng = np.random.default_rng(seed)
    V = np.empty((n * (w + 1), 3))
    for i in range(n):
        u = 2 * np.pi * i / n
        radial = np.array([np.cos(u), np.sin(u), 0.0])
        across = np.cos(u / 2) * radial + np.sin(u / 2) * np.array([0.0, 0.0, 1.0])
        for j in range(w + 1):
            V[i * (w + 1) + j] = radius * radial + (j - w / 2) * 1.2 * across
    V += 0.05 * rng.normal(size=V.shape)
    faces = []
    for i in range(n):
        nxt = (i + 1) % n
        for j in range(w):
            # the last column is glued to the first one upside down (the half twist)
            j0, j1 = (w - j, w - j - 1) if nxt == 0 else (j, j + 1)
            a, b = i * (w + 1) + j, i * (w + 1) + j + 1
            c, d = nxt * (w + 1) + j0, nxt * (w + 1) + j1
            faces += [(a, c, d), (a, d, b)]
    return V, np.array(faces, dtype=np.int64)


def hinge(theta: float, half_edge: float = 0.5, h: float = np.sqrt(3) / 2):
    """Two triangles on edge x0=(-1/2,0,0) -> x1=(1/2,0,0); the x3 wing lifted by theta."""
    V = np.array(
        [
            [-half_edge, 0.0, 0.0],
            [half_edge, 0.0, 0.0],
            [0.0, h, 0.0],
            [0.0, -h * np.cos(theta), h * np.sin(theta)],
        ]
    )
    F = np.array([[0, 1, 2], [1, 0, 3]], dtype=np.int64)
    return V, F


def tables(V, F):
    t = edge_table(F, V.shape[0])
    assert t.nonmanifold_edges == 0
    return t.E, t.EO


def random_rotation(seed: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


MESHES = {
    "grid": lambda: grid_mesh(5, 4, 0.25, 1),
    "mobius": lambda: mobius_mesh(),
    "hinge": lambda: hinge(0.8),
}

# --------------------------------------------------------------------------- references


def ref_stretch(V, E, L0, k):
    energy = 0.0
    force = np.zeros_like(V)
    for a, b in E:
        d = V[b] - V[a]
        length = np.linalg.norm(d)
        energy += 0.5 * k * (length - L0) ** 2
        f = k * (length - L0) * d / length
        force[a] += f
        force[b] -= f
    return energy, force


def ref_bending(V, E, EO, kb, L0):
    """SPEC's per-edge formulas, vector by vector, with explicitly normalised normals."""
    rest_area = np.sqrt(3) / 4 * L0**2
    w = kb * 3 * L0**2 / (rest_area + rest_area)
    energy = 0.0
    force = np.zeros_like(V)
    angles = np.full(len(E), np.nan)
    for i, ((i0, i1), (i2, i3)) in enumerate(zip(E, EO, strict=True)):
        if i3 < 0:
            continue
        x0, x1, x2, x3 = V[i0], V[i1], V[i2], V[i3]
        e0, e1, e2, e3, e4 = x1 - x0, x2 - x0, x3 - x0, x2 - x1, x3 - x1
        N1, N2 = np.cross(e0, e1), np.cross(e2, e0)
        n1, n2 = N1 / np.linalg.norm(N1), N2 / np.linalg.norm(N2)
        le0 = np.linalg.norm(e0)
        theta = np.arctan2(np.dot(np.cross(n1, n2), e0 / le0), np.dot(n1, n2))
        angles[i] = theta
        energy += w * theta**2
        q1, q2 = N1 / np.dot(N1, N1), N2 / np.dot(N2, N2)
        grads = {
            i0: -np.dot(e0, e3) / le0 * q1 - np.dot(e0, e4) / le0 * q2,
            i1: np.dot(e0, e1) / le0 * q1 + np.dot(e0, e2) / le0 * q2,
            i2: -le0 * q1,
            i3: -le0 * q2,
        }
        for v, gv in grads.items():
            force[v] += -2 * w * theta * gv
    return energy, force, angles


def fd_gradient(energy, V, h=1e-6):
    G = np.zeros_like(V)
    for v in range(V.shape[0]):
        for k in range(3):
            Vp = V.copy()
            Vm = V.copy()
            Vp[v, k] += h
            Vm[v, k] -= h
            G[v, k] = (energy(Vp) - energy(Vm)) / (2 * h)
    return G


def stretch_force(V, E, L0=1.0, k=K):
    out = np.zeros_like(V)
    add_stretch_forces(V, E, L0, k, out)
    return out


def bending_force(V, E, EO, kb=KB, L0=1.0):
    out = np.zeros_like(V)
    add_bending_forces(V, E, EO, kb, L0, out)
    return out


# --------------------------------------------------------------------------- test meshes


def test_mobius_builder_is_a_mobius_band():
    V, F = mobius_mesh()
    t = edge_table(F, V.shape[0])
    euler = V.shape[0] - t.E.shape[0] + F.shape[0]
    assert euler == 0
    # one boundary loop through all 2n rim vertices (an annulus would have two)
    bn = boundary_neighbours(t.E, t.EF, V.shape[0])
    rim = np.flatnonzero(bn[:, 0] >= 0)
    start, prev, cur, steps = rim[0], -1, rim[0], 0
    while True:
        nxt = bn[cur, 0] if bn[cur, 0] != prev else bn[cur, 1]
        prev, cur, steps = cur, nxt, steps + 1
        if cur == start:
            break
    assert steps == len(rim) == 24


# --------------------------------------------------------------------------- gradients


@pytest.mark.parametrize("name", sorted(MESHES))
def test_stretch_force_is_minus_fd_gradient(name):
    V, F = MESHES[name]()
    E, _ = tables(V, F)
    L0 = 1.1
    G = fd_gradient(lambda X: stretch_energy(X, E, L0, K), V)
    F_ = stretch_force(V, E, L0, K)
    assert np.abs(F_).max() > 1e-2
    np.testing.assert_allclose(F_, -G, rtol=0, atol=1e-7 * max(1.0, np.abs(F_).max()))


@pytest.mark.parametrize("name", sorted(MESHES))
def test_bending_force_is_minus_fd_gradient(name):
    V, F = MESHES[name]()
    E, EO = tables(V, F)
    G = fd_gradient(lambda X: bending_energy(X, E, EO, KB, 1.0), V)
    F_ = bending_force(V, E, EO)
    assert np.abs(F_).max() > 1e-4
    np.testing.assert_allclose(F_, -G, rtol=0, atol=1e-6 * np.abs(F_).max())


def test_bending_fd_on_strongly_folded_random_hinges():
    rng = np.random.default_rng(7)
    E = np.array([[0, 1]])
    EO = np.array([[2, 3]])
    for _ in range(20):
        V = rng.normal(size=(4, 3))
        G = fd_gradient(lambda X: bending_energy(X, E, EO, 1.0, 1.0), V, h=1e-7)
        F_ = bending_force(V, E, EO, kb=1.0)
        np.testing.assert_allclose(F_, -G, rtol=0, atol=1e-5 * np.abs(F_).max())


# --------------------------------------------------------------------------- invariants


def bumpy_mesh():
    V, F = grid_mesh(6, 5, 0.0, 0)
    V[:, 2] = 0.6 * np.sin(V[:, 0]) * np.cos(0.8 * V[:, 1])
    V += 0.1 * np.random.default_rng(3).normal(size=V.shape)
    return V, F


@pytest.mark.parametrize("term", ["stretch", "bending"])
def test_net_force_and_torque_vanish(term):
    V, F = bumpy_mesh()
    E, EO = tables(V, F)
    V = V + np.array([3.0, -2.0, 5.0])  # torque about a point away from the mesh
    f = stretch_force(V, E) if term == "stretch" else bending_force(V, E, EO)
    scale = np.abs(f).max()
    assert scale > 1e-3
    np.testing.assert_allclose(f.sum(axis=0), 0.0, atol=1e-12 * scale * len(V))
    torque = np.cross(V, f).sum(axis=0)
    np.testing.assert_allclose(torque, 0.0, atol=1e-11 * scale * len(V))


@pytest.mark.parametrize("term", ["stretch", "bending"])
@pytest.mark.parametrize("name", ["grid", "mobius"])
def test_rigid_motion_rotates_forces_and_keeps_energy(term, name):
    V, F = MESHES[name]()
    E, EO = tables(V, F)
    R = random_rotation(11)
    W = V @ R.T + np.array([1.5, -4.0, 0.25])
    if term == "stretch":
        e0, e1 = stretch_energy(V, E, 1.0, K), stretch_energy(W, E, 1.0, K)
        f0, f1 = stretch_force(V, E), stretch_force(W, E)
    else:
        e0, e1 = bending_energy(V, E, EO, KB, 1.0), bending_energy(W, E, EO, KB, 1.0)
        f0, f1 = bending_force(V, E, EO), bending_force(W, E, EO)
    assert e0 > 0
    assert e1 == pytest.approx(e0, rel=1e-12)
    np.testing.assert_allclose(f1, f0 @ R.T, atol=1e-12 * np.abs(f0).max())


# --------------------------------------------------------------------------- analytic hinges


@pytest.mark.parametrize("theta", [0.0, 0.1, 0.7, -1.3, 2.0, 3.0])
def test_hinge_angle_and_energy(theta):
    V, F = hinge(theta)
    E, EO = tables(V, F)
    assert E.tolist() == [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3]]
    ang = dihedral_angles(V, E, EO)
    # lifting the x3 wing toward +z (the side of n1 = e0 x e1) gives theta = -lift
    assert ang[0] == pytest.approx(-theta, abs=1e-12)
    assert np.all(np.isnan(ang[1:]))  # boundary edges
    kb = 0.013
    assert bending_energy(V, E, EO, kb, 1.0) == pytest.approx(
        2 * np.sqrt(3) * kb * theta**2, rel=1e-12, abs=1e-15
    )


def test_hinge_energy_does_not_depend_on_scale_in_units_of_L0():
    V, F = hinge(0.9)
    E, EO = tables(V, F)
    s = 0.087
    e1 = bending_energy(V, E, EO, KB, 1.0)
    es = bending_energy(s * V, E, EO, KB, s)
    assert es == pytest.approx(e1, rel=1e-12)
    # the force is a gradient: it scales as 1/s
    np.testing.assert_allclose(bending_force(s * V, E, EO, L0=s), bending_force(V, E, EO) / s)


def test_flat_hinge_has_no_bending_force_and_folded_hinge_unfolds():
    V, F = hinge(0.0)
    E, EO = tables(V, F)
    assert np.all(bending_force(V, E, EO) == 0.0)
    V, F = hinge(0.5)
    f = bending_force(V, E, EO)
    # the lifted wing tip (x3 at +z) is pushed back down, the other tip up
    assert f[3, 2] < 0
    # a small explicit step reduces the angle
    V2 = V + 1.0 * f
    assert abs(dihedral_angles(V2, E, EO)[0]) < 0.5


def test_dihedral_magnitude_matches_angle_between_face_normals():
    V, F = bumpy_mesh()
    E, EO = tables(V, F)
    ang = dihedral_angles(V, E, EO)
    t = edge_table(F, V.shape[0])
    for i in np.flatnonzero(t.EF[:, 1] >= 0):
        normals = []
        for f in t.EF[i]:
            a, b, c = V[F[f]]
            n = np.cross(b - a, c - a)
            normals.append(n / np.linalg.norm(n))
        # consistently wound grid: the faces' normals give the unsigned dihedral angle
        unsigned = np.arccos(np.clip(np.dot(*normals), -1, 1))
        assert abs(ang[i]) == pytest.approx(unsigned, abs=1e-9)


def test_edge_direction_and_wing_order_only_flip_the_angle_sign():
    V, F = mobius_mesh()
    E, EO = tables(V, F)
    ang = dihedral_angles(V, E, EO)
    f0 = bending_force(V, E, EO)
    for E2, EO2 in [(E, EO[:, ::-1]), (E[:, ::-1], EO), (E[:, ::-1], EO[:, ::-1])]:
        sign = -1.0 if (E2 is E) != (EO2 is EO) else 1.0
        inner = np.isfinite(ang)
        np.testing.assert_allclose(
            dihedral_angles(V, E2, EO2)[inner], sign * ang[inner], atol=1e-13
        )
        np.testing.assert_allclose(bending_force(V, E2, EO2), f0, atol=1e-14)


# --------------------------------------------------------------------------- fast vs reference


@pytest.mark.parametrize("name", ["grid", "mobius", "bumpy"])
def test_kernels_agree_with_reference(name):
    V, F = bumpy_mesh() if name == "bumpy" else MESHES[name]()
    E, EO = tables(V, F)
    L0 = 0.9
    es, fs = ref_stretch(V, E, L0, K)
    assert stretch_energy(V, E, L0, K) == pytest.approx(es, rel=1e-12)
    np.testing.assert_allclose(stretch_force(V, E, L0, K), fs, rtol=1e-11, atol=1e-13)
    eb, fb, ab = ref_bending(V, E, EO, KB, L0)
    assert bending_energy(V, E, EO, KB, L0) == pytest.approx(eb, rel=1e-12)
    np.testing.assert_allclose(bending_force(V, E, EO, KB, L0), fb, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(dihedral_angles(V, E, EO), ab, rtol=0, atol=1e-13)


def test_forces_accumulate_into_out():
    V, F = bumpy_mesh()
    E, EO = tables(V, F)
    base = np.random.default_rng(5).normal(size=V.shape)
    out = base.copy()
    add_stretch_forces(V, E, 1.0, K, out)
    add_bending_forces(V, E, EO, KB, 1.0, out)
    np.testing.assert_allclose(
        out, base + stretch_force(V, E) + bending_force(V, E, EO), atol=1e-14
    )


# --------------------------------------------------------------------------- special cases


def test_stretch_two_vertices_sign():
    E = np.array([[0, 1]])
    V = np.array([[0.0, 0, 0], [1.5, 0, 0]])  # stretched by 0.5
    f = stretch_force(V, E, 1.0, 2.0)
    np.testing.assert_allclose(f, [[1.0, 0, 0], [-1.0, 0, 0]])  # ends pulled together
    V = np.array([[0.0, 0, 0], [0, 0.25, 0]])  # compressed by 0.75
    f = stretch_force(V, E, 1.0, 2.0)
    np.testing.assert_allclose(f, [[0, -1.5, 0], [0, 1.5, 0]])  # pushed apart
    V = np.zeros((2, 3))  # coincident: no direction, no force, no nan
    assert np.all(stretch_force(V, E) == 0.0)


def test_degenerate_face_is_skipped_without_nan():
    V, F = hinge(0.4)
    E, EO = tables(V, F)
    V[2] = [0.3, 0.0, 0.0]  # x2 on the edge: face (0, 1, 2) has zero area
    assert np.isnan(dihedral_angles(V, E, EO)[0])
    assert bending_energy(V, E, EO, KB, 1.0) == 0.0
    f = bending_force(V, E, EO)
    assert np.all(f == 0.0)
    V[2] = V[0]  # coincident vertices
    assert np.all(bending_force(V, E, EO) == 0.0)


def test_single_triangle_has_no_bending():
    V = np.eye(3)
    E, EO = tables(V, np.array([[0, 1, 2]]))
    assert np.all(np.isnan(dihedral_angles(V, E, EO)))
    assert bending_energy(V, E, EO, KB, 1.0) == 0.0
    assert np.all(bending_force(V, E, EO) == 0.0)


# --------------------------------------------------------------------------- external


def test_gravity_scales_with_one_minus_g():
    g = np.array([0.0, 0.25, 1.0])
    out = np.zeros((3, 3))
    add_gravity(g, 0.5, np.array([0.0, 0.0, -2.0]), out)  # direction is normalised
    np.testing.assert_allclose(out, [[0, 0, -0.5], [0, 0, -0.375], [0, 0, 0]])


@pytest.mark.parametrize("scale", [1e-320, 1e-200, 1e200])
def test_a_direction_of_any_length_is_normalised(scale):
    # a direction is any non-zero vector (the parameters accept 1e-200,0,0): its length must
    # neither underflow to zero nor overflow when it is normalised
    g = np.array([0.0, 0.5])
    want = np.zeros((2, 3))
    add_gravity(g, 1.0, np.array([0.0, 3.0, -4.0]), want)
    out = np.zeros((2, 3))
    add_gravity(g, 1.0, np.array([0.0, 3.0, -4.0]) * scale, out)
    np.testing.assert_allclose(out, want, rtol=1e-12 if scale > 1e-300 else 1e-3)
    V = np.array([[1.0, 0.0, 0.0]])
    ref, got = np.zeros((1, 3)), np.zeros((1, 3))
    add_torque(V, np.ones(1), 1.0, np.zeros(3), np.array([0.0, 0.0, 1.0]), ref)
    add_torque(V, np.ones(1), 1.0, np.zeros(3), np.array([0.0, 0.0, scale]), got)
    np.testing.assert_allclose(got, ref, atol=1e-14)


def test_torque_is_unit_tangential_right_handed_and_scaled_by_g():
    rng = np.random.default_rng(2)
    V = rng.normal(size=(40, 3)) * 3
    g = rng.uniform(size=40)
    p = np.array([0.5, -1.0, 2.0])
    a = np.array([1.0, 2.0, -0.5])
    out = np.zeros_like(V)
    add_torque(V, g, 0.3, p, 3.0 * a, out)
    a_hat = a / np.linalg.norm(a)
    r = V - p
    r_perp = r - np.outer(r @ a_hat, a_hat)
    expected = np.cross(a_hat, r_perp)
    expected = 0.3 * g[:, None] * expected / np.linalg.norm(expected, axis=1)[:, None]
    np.testing.assert_allclose(out, expected, atol=1e-14)
    assert np.all(np.abs(out @ a_hat) < 1e-13)  # no axial part
    assert np.all(np.abs(np.einsum("ij,ij->i", out, r_perp)) < 1e-12)  # no radial part
    assert np.all(np.cross(r_perp, out) @ a_hat > 0)  # turns right-handed about a
    # sliding the axis point along the axis changes nothing
    out2 = np.zeros_like(V)
    add_torque(V, g, 0.3, p + 7.0 * a, a, out2)
    np.testing.assert_allclose(out2, out, atol=1e-13)


def test_torque_skips_vertices_on_the_axis():
    V = np.array([[0.0, 0.0, 5.0], [1.0, 0.0, 0.0]])
    out = np.zeros_like(V)
    add_torque(V, np.ones(2), 1.0, np.zeros(3), np.array([0.0, 0.0, 1.0]), out)
    np.testing.assert_allclose(out, [[0, 0, 0], [0, 1, 0]])


# --------------------------------------------------------------------------- bad input


def test_bad_input_is_refused_with_clear_errors():
    V, F = hinge(0.3)
    E, EO = tables(V, F)
    out = np.zeros_like(V)
    with pytest.raises(MeshError, match=r"shape \(n, 3\)"):
        stretch_energy(V[:, :2], E, 1.0, K)
    with pytest.raises(MeshError, match="integer"):
        add_stretch_forces(V, E.astype(float), 1.0, K, out)
    with pytest.raises(ParameterError, match="stiffness"):
        add_stretch_forces(V, E, 1.0, -1.0, out)
    with pytest.raises(ParameterError, match=r"out must have shape \(4, 3\)"):
        add_bending_forces(V, E, EO, KB, 1.0, np.zeros((3, 3)))
    with pytest.raises(ParameterError, match="float64"):
        add_bending_forces(V, E, EO, KB, 1.0, np.zeros((4, 3), dtype=np.float32))
    with pytest.raises(MeshError, match="EO has"):
        bending_energy(V, E, EO[:2], KB, 1.0)
    with pytest.raises(ParameterError, match="L0"):
        bending_energy(V, E, EO, KB, 0.0)
    with pytest.raises(ParameterError, match="non-zero"):
        add_gravity(np.zeros(4), 1.0, np.zeros(3), out)
    with pytest.raises(ParameterError, match="growth factors"):
        add_torque(V, np.zeros(3), 1.0, np.zeros(3), np.array([0, 0, 1.0]), out)
