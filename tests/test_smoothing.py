"""Boundary and ODT smoothing: fixed points, exact fractions, Jacobi order independence, masks,
planarity, and agreement with a slow reference written here (circumcentres by a linear solve)."""

from __future__ import annotations

import numpy as np
import pytest

from cabbage.errors import ParameterError
from cabbage.mesh.adjacency import (
    boundary_neighbours,
    boundary_vertex_mask,
    csr_vertex_faces,
    edge_table,
)
from cabbage.smoothing import smooth, smooth_boundary, smooth_odt

ALPHA = 0.75
COEFF = 0.08

# --------------------------------------------------------------------------- meshes


def hex_patch(radius: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Regular triangular lattice (unit edges) inside a hexagon; returns V, F, centre index."""
    index = {}
    pts = []
    for q in range(-radius, radius + 1):
        for r in range(-radius, radius + 1):
            if abs(q + r) <= radius:
                index[q, r] = len(pts)
                pts.append((q + r / 2, r * np.sqrt(3) / 2, 0.0))
    faces = []
    for (q, r), a in index.items():
        up = [(q + 1, r), (q, r + 1)]
        down = [(q + 1, r), (q + 1, r - 1)]
        if all(p in index for p in up):
            faces.append((a, index[up[0]], index[up[1]]))
        if all(p in index for p in down):
            faces.append((a, index[down[1]], index[down[0]]))
    return np.array(pts), np.array(faces, dtype=np.int64), index[0, 0]


def grid_mesh(nx: int, ny: int, noise: float, seed: int, planar: bool = False):
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.arange(nx, dtype=float), np.arange(ny, dtype=float), indexing="ij")
    V = np.stack([x.ravel(), y.ravel(), np.zeros(nx * ny)], axis=1)
    V += noise * rng.normal(size=V.shape)
    if planar:
        V[:, 2] = 0.0
    faces = []
    for i in range(nx - 1):
        for j in range(ny - 1):
            a, b, c, d = i * ny + j, (i + 1) * ny + j, (i + 1) * ny + j + 1, i * ny + j + 1
            faces += [(a, b, c), (a, c, d)] if (i + j) % 2 else [(a, b, d), (b, c, d)]
    return V, np.array(faces, dtype=np.int64)


def tables(V, F):
    n = V.shape[0]
    t = edge_table(F, n)
    vb = boundary_vertex_mask(t.E, t.EF, n)
    bnbr = boundary_neighbours(t.E, t.EF, n)
    fptr, fidx = csr_vertex_faces(F, n)
    return vb, bnbr, fptr, fidx


def run(V, F, alpha=ALPHA, coeff=COEFF, mask=None):
    vb, bnbr, fptr, fidx = tables(V, F)
    return smooth(V, F, vb, bnbr, fptr, fidx, alpha, coeff, mask)


# --------------------------------------------------------------------------- reference


def circumcentre(a, b, c):
    """Solve (x - a).u = |u|^2/2, (x - a).v = |v|^2/2 for x = a + s u + t v in the plane."""
    u, v = b - a, c - a
    M = np.array([[u @ u, u @ v], [u @ v, v @ v]])
    s, t = np.linalg.solve(M, [u @ u / 2, v @ v / 2])
    return a + s * u + t * v


def ref_smooth(V, F, alpha, coeff, mask=None, boundary_faces_use_circumcentre=False):
    """Slow SPEC smoothing from scratch: boundary found from face counts, faces by scanning F."""
    n = len(V)
    mask = np.ones(n, bool) if mask is None else mask
    count = {}
    for f in F:
        for k in range(3):
            key = tuple(sorted((int(f[k]), int(f[(k + 1) % 3]))))
            count[key] = count.get(key, 0) + 1
    rim = {}
    for (a, b), c in count.items():
        if c == 1:
            rim.setdefault(a, []).append(b)
            rim.setdefault(b, []).append(a)
    out = V.copy()
    for v in range(n):
        if not mask[v]:
            continue
        if v in rim:
            a, b = rim[v]
            out[v] = V[v] + coeff * ((V[a] + V[b]) / 2 - V[v])
            continue
        num = np.zeros(3)
        den = 0.0
        for f in F:
            if v not in f:
                continue
            p = V[f]
            area = np.linalg.norm(np.cross(p[1] - p[0], p[2] - p[0])) / 2
            touches = any(int(x) in rim for x in f)
            if touches and not boundary_faces_use_circumcentre:
                centre = p.mean(axis=0)
            else:
                centre = circumcentre(*p)
            num += area * centre
            den += area
        out[v] = V[v] + alpha * (num / den - V[v])
    return out


# --------------------------------------------------------------------------- fixed points


def test_hexagon_fan_centre_is_fixed():
    V, F, c = hex_patch(1)
    assert len(V) == 7 and len(F) == 6
    out = run(V, F)
    np.testing.assert_allclose(out[c], V[c], atol=1e-15)


def test_regular_patch_interior_is_a_fixed_point():
    V, F, c = hex_patch(3)
    vb, *_ = tables(V, F)
    out = run(V, F)
    assert (~vb).sum() == 19
    np.testing.assert_allclose(out[~vb], V[~vb], atol=1e-14)


@pytest.mark.parametrize("shift", [(0.15, -0.1, 0.0), (-0.2, 0.05, 0.0), (0.05, 0.1, 0.3)])
def test_displaced_interior_vertex_moves_back(shift):
    V, F, c = hex_patch(2)
    home = V[c].copy()
    V[c] += shift
    mask = np.zeros(len(V), bool)
    mask[c] = True
    out = run(V, F, mask=mask)
    assert np.linalg.norm(out[c] - home) < 0.5 * np.linalg.norm(V[c] - home)
    for _ in range(30):
        V = run(V, F, mask=mask)
    np.testing.assert_allclose(V[c], home, atol=1e-8)


def test_lifted_vertex_moves_toward_the_plane():
    V, F, c = hex_patch(2)
    V[c, 2] = 0.4
    out = run(V, F)
    assert 0.0 <= out[c, 2] < 0.4 * (1 - ALPHA / 2)


# --------------------------------------------------------------------------- exact rules


def test_boundary_vertex_moves_exactly_coeff_to_the_midpoint():
    V, F = grid_mesh(6, 5, 0.2, 4)
    vb, bnbr, fptr, fidx = tables(V, F)
    out = V.copy()
    smooth_boundary(V, bnbr, 0.3, None, out)
    rim = np.flatnonzero(vb)
    mid = (V[bnbr[rim, 0]] + V[bnbr[rim, 1]]) / 2
    np.testing.assert_allclose(out[rim] - V[rim], 0.3 * (mid - V[rim]), atol=1e-15)
    np.testing.assert_array_equal(out[~vb], V[~vb])  # interior rows untouched


def test_odt_uses_circumcentres_inside_and_barycentres_at_the_boundary():
    V, F = grid_mesh(7, 6, 0.18, 9)
    out = run(V, F)
    np.testing.assert_allclose(out, ref_smooth(V, F, ALPHA, COEFF), atol=1e-13)
    # the rule matters on this mesh: the paper's reversed indicator gives something else
    wrong = ref_smooth(V, F, ALPHA, COEFF, boundary_faces_use_circumcentre=True)
    assert np.abs(out - wrong).max() > 1e-3


def test_circumcentre_rule_on_an_obtuse_interior_star():
    V, F, c = hex_patch(2)
    rng = np.random.default_rng(1)
    vb, *_ = tables(V, F)
    V[~vb] += 0.2 * rng.normal(size=((~vb).sum(), 3)) * [1, 1, 0.5]
    out = run(V, F, alpha=1.0, coeff=0.0)
    np.testing.assert_allclose(out, ref_smooth(V, F, 1.0, 0.0), atol=1e-13)


def test_kernels_write_only_their_own_vertices():
    V, F = grid_mesh(5, 5, 0.2, 2)
    vb, bnbr, fptr, fidx = tables(V, F)
    sentinel = np.full_like(V, 123.0)
    out = sentinel.copy()
    smooth_odt(V, F, vb, fptr, fidx, ALPHA, None, out)
    np.testing.assert_array_equal(out[vb], sentinel[vb])
    assert np.all(out[~vb] != 123.0)


# --------------------------------------------------------------------------- invariants


def test_result_does_not_depend_on_vertex_or_face_order():
    V, F = grid_mesh(7, 7, 0.2, 5)
    rng = np.random.default_rng(6)
    perm = rng.permutation(len(V))  # new index of old vertex v is perm[v]
    V2 = np.empty_like(V)
    V2[perm] = V
    F2 = perm[F][rng.permutation(len(F))]
    F2 = np.roll(F2, 1, axis=1)  # also rotate the corners within each face
    out = run(V, F)
    out2 = run(V2, F2)
    np.testing.assert_allclose(out2[perm], out, atol=1e-13)


def test_masked_out_vertices_do_not_move():
    V, F = grid_mesh(6, 6, 0.2, 8)
    mask = np.random.default_rng(0).uniform(size=len(V)) < 0.5
    out = run(V, F, mask=mask)
    np.testing.assert_array_equal(out[~mask], V[~mask])
    full = run(V, F)
    np.testing.assert_array_equal(out[mask], full[mask])
    assert np.abs(out[mask] - V[mask]).max() > 1e-3


def test_planar_mesh_stays_planar():
    V, F = grid_mesh(8, 6, 0.2, 3, planar=True)
    q, _ = np.linalg.qr(np.random.default_rng(4).normal(size=(3, 3)))
    W = V @ q.T + [0.3, -1.0, 2.0]
    normal = q[:, 2]
    out = run(W, F)
    assert np.abs(out - W).max() > 1e-2
    np.testing.assert_allclose((out - W[0]) @ normal, 0.0, atol=1e-12)


def test_degenerate_faces_are_skipped():
    V, F, c = hex_patch(2)
    # lattice points (0, 1) and (1, 0): two ring-1 neighbours of the centre
    a = int(np.argmin(np.linalg.norm(V - [0.5, np.sqrt(3) / 2, 0], axis=1)))
    b = int(np.argmin(np.linalg.norm(V - [1.0, 0.0, 0.0], axis=1)))
    assert np.allclose(np.linalg.norm(V[[a, b]] - V[c], axis=1), 1.0)
    assert np.isclose(np.linalg.norm(V[a] - V[b]), 1.0)
    V[b] = V[a]  # the centre's face (c, a, b) now has zero area; its circumcentre is undefined
    out = run(V, F)
    assert np.all(np.isfinite(out))
    star = [f for f in F if c in f and not (a in f and b in f)]
    assert len(star) == 5
    areas = [np.linalg.norm(np.cross(*(V[f[1:]] - V[f[0]]))) / 2 for f in star]
    centres = [circumcentre(*V[f]) for f in star]
    target = np.average(centres, axis=0, weights=areas)
    np.testing.assert_allclose(out[c], V[c] + ALPHA * (target - V[c]), atol=1e-14)
    # every face degenerate: the vertex stays
    V[:] = 0.0
    out = run(V, F)
    np.testing.assert_array_equal(out, V)


def test_smooth_does_not_modify_its_input_and_refuses_aliasing():
    V, F = grid_mesh(4, 4, 0.2, 1)
    V0 = V.copy()
    vb, bnbr, fptr, fidx = tables(V, F)
    smooth(V, F, vb, bnbr, fptr, fidx, ALPHA, COEFF)
    np.testing.assert_array_equal(V, V0)
    with pytest.raises(ParameterError, match="share memory"):
        smooth_odt(V, F, vb, fptr, fidx, ALPHA, None, V)
    with pytest.raises(ParameterError, match=r"alpha must be in \[0, 1\]"):
        smooth(V, F, vb, bnbr, fptr, fidx, 1.5, COEFF)
    with pytest.raises(ParameterError, match="mask"):
        smooth(V, F, vb, bnbr, fptr, fidx, ALPHA, COEFF, mask=np.ones(3, bool))
