"""Relief of crumpled points: local refinement and smoothing where a grown sheet cannot be offset.

Growth leaves a few vertices (a few dozen in 30,000) where the sheet is crumpled at the scale of
one edge: a sharp fold that ends in a point, or a rim vertex around which the sheet frills.  Such
a vertex carries a large angle defect (the corner angles of its triangles add up to far more than
360 degrees, or 180 on the rim) and the normals of its triangles spread over nearly a
hemisphere, so no single offset direction keeps every corner on the right side: the offset
folds over there at *any* thickness.  They are found by two tests:

* the smallest dot product of the vertex's offset normal (``offset_normals``) with the normals
  of its corners is below ``MIN_CORNER_DOT``;
* the angle defect ``2 pi - sum(angles)`` (``pi - sum`` on the rim) exceeds ``MAX_DEFECT`` in
  magnitude.

Relief refines the triangles around such vertices with Loop's masks (red-green: every triangle at
a flagged vertex is split in four, its neighbours with one split edge in two; rim edges are split
at their midpoints, so the rim polyline is kept) for up to ``LEVELS`` rounds, then smooths the
vertices the refinement made, together with the flagged ones, with ``SMOOTHING`` rounds of
umbrella smoothing (rim vertices along the rim), each move capped so that no vertex goes further
than ``MAX_MOVE`` edge lengths from where it was (``MAX_MOVE_RIM`` on the rim); Delaunay flips
between nearly coplanar triangles before and after the smoothing remove the slivers the
refinement leaves.  The
vertices around the refined region stay where they are, so the rest of the sheet is untouched.
A relief that would make faces cross is not applied.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from cabbage.mesh.adjacency import edge_table

#: A corner normal may make at most arccos(MIN_CORNER_DOT) (73 degrees) with the vertex normal.
MIN_CORNER_DOT = 0.3
#: Largest angle defect (radians) left alone.
MAX_DEFECT = np.radians(90.0)
#: Rounds of local Loop refinement.
LEVELS = 3
#: Rounds of umbrella smoothing of the refined vertices.
SMOOTHING = 30
#: Largest distance (mean edge lengths) a vertex may move; a rim vertex, along the rim.
MAX_MOVE = 0.5
MAX_MOVE_RIM = 0.5
#: Flips are made only between triangles that meet at less than this angle (radians).
FLIP_FOLD = np.radians(20.0)


@dataclass(frozen=True)
class Relief:
    """A sheet after relief.

    Attributes
    ----------
    V : (n', 3) float64
        The input vertices (the flagged ones possibly moved), then the refinement's.
    F : (m', 3) int64
        Triangles, wound like the input's.
    flagged : int
        Input vertices that were crumpled.
    max_move : float
        Largest distance a vertex moved, in mean edge lengths of the input.
    region : (n',) bool
        The relieved region: the vertices of every refined triangle (the flagged vertices,
        their neighbours and the refinement's new vertices).
    """

    V: np.ndarray
    F: np.ndarray
    flagged: int
    max_move: float
    region: np.ndarray


def angle_defects(V: np.ndarray, F: np.ndarray, rim: np.ndarray) -> np.ndarray:
    """(n,) angle defect per vertex: ``2 pi`` (``pi`` on the rim) minus its corner angles."""
    total = np.zeros(V.shape[0])
    for k in range(3):
        a, b, c = F[:, k], F[:, (k + 1) % 3], F[:, (k + 2) % 3]
        x, y = V[b] - V[a], V[c] - V[a]
        den = np.linalg.norm(x, axis=1) * np.linalg.norm(y, axis=1)
        cos = np.einsum("ij,ij->i", x, y) / np.maximum(den, 1e-300)
        np.add.at(total, a, np.arccos(np.clip(cos, -1.0, 1.0)))
    used = np.zeros(V.shape[0], dtype=bool)
    used[F.ravel()] = True
    return np.where(used, np.where(rim, np.pi, 2.0 * np.pi) - total, 0.0)


def crumpled_vertices(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Indices of the vertices that need relief (see the module docstring)."""
    from cabbage.cad.offset import offset_normals

    et = edge_table(F, V.shape[0])
    rim = np.zeros(V.shape[0], dtype=bool)
    rim[et.E[et.EF[:, 1] < 0].ravel()] = True
    _, _, worst = offset_normals(V, F)
    bad = (worst < MIN_CORNER_DOT) | (np.abs(angle_defects(V, F, rim)) > MAX_DEFECT)
    return np.flatnonzero(bad)


def loop_refine(
    V: np.ndarray, F: np.ndarray, seeds: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One round of Loop refinement of the triangles around ``seeds`` (red-green closure).

    Returns the new ``V`` (old vertices, interior ones whose triangles are all split moved by
    Loop's vertex mask with Warren's weights; then one vertex per split edge, at Loop's edge
    mask, or the midpoint on the rim), the new ``F`` and the indices of the moved or new
    vertices.
    """
    n = V.shape[0]
    et = edge_table(F, n)
    E, EF, EO = et.E, et.EF, et.EO
    key = E[:, 0] * np.int64(n) + E[:, 1]

    def eid(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.searchsorted(key, np.minimum(a, b) * np.int64(n) + np.maximum(a, b))

    FE = np.stack([eid(F[:, 1], F[:, 2]), eid(F[:, 2], F[:, 0]), eid(F[:, 0], F[:, 1])], axis=1)
    red = np.isin(F, seeds).any(axis=1)
    split = np.zeros(E.shape[0], dtype=bool)
    while True:  # a triangle with two split edges is split in four too
        split[FE[red].ravel()] = True
        grown = red | (split[FE].sum(axis=1) >= 2)
        if np.array_equal(grown, red):
            break
        red = grown
    green = ~red & (split[FE].sum(axis=1) == 1)
    se = np.flatnonzero(split)
    rim_e = EF[se, 1] < 0
    a, b = E[se, 0], E[se, 1]
    c, d = EO[se, 0], np.where(rim_e, EO[se, 0], EO[se, 1])
    P = np.where(rim_e[:, None], 0.5 * (V[a] + V[b]),
                 0.375 * (V[a] + V[b]) + 0.125 * (V[c] + V[d]))
    mid = np.full(E.shape[0], -1, dtype=np.int64)
    mid[se] = n + np.arange(se.size)
    rim = np.zeros(n, dtype=bool)
    rim[E[EF[:, 1] < 0].ravel()] = True
    inside = np.zeros(n, dtype=bool)
    inside[F[red].ravel()] = True
    inside[F[~red].ravel()] = False
    move = inside & ~rim
    total = np.zeros((n, 3))
    np.add.at(total, E[:, 0], V[E[:, 1]])
    np.add.at(total, E[:, 1], V[E[:, 0]])
    k = np.bincount(E.ravel(), minlength=n).astype(np.float64)
    beta = np.where(k > 3, 3.0 / (8.0 * np.maximum(k, 1.0)), 3.0 / 16.0)
    Vn = V.copy()
    Vn[move] = (1.0 - k[move] * beta[move])[:, None] * V[move] + beta[move, None] * total[move]
    r = F[red]
    me = mid[FE[red]]  # the new vertex opposite each corner
    m_bc, m_ca, m_ab = me[:, 0], me[:, 1], me[:, 2]
    x, y, z = r[:, 0], r[:, 1], r[:, 2]
    faces = [
        F[~red & ~green],
        np.stack([x, m_ab, m_ca], 1), np.stack([y, m_bc, m_ab], 1),
        np.stack([z, m_ca, m_bc], 1), np.stack([m_ab, m_bc, m_ca], 1),
    ]
    g, ge = F[green], FE[green]
    k0 = np.argmax(split[ge], axis=1)  # the corner opposite the split edge
    i = np.arange(g.shape[0])
    p, q, s = g[i, k0], g[i, (k0 + 1) % 3], g[i, (k0 + 2) % 3]
    mm = mid[ge[i, k0]]
    faces += [np.stack([p, q, mm], 1), np.stack([p, mm, s], 1)]
    changed = np.concatenate([np.flatnonzero(move), n + np.arange(se.size)])
    return (np.concatenate([Vn, P]), np.ascontiguousarray(np.concatenate(faces), dtype=np.int64),
            changed)


def _smooth(V: np.ndarray, F: np.ndarray, free: np.ndarray, rounds: int, cap: float,
            rim_cap: float, origin: np.ndarray) -> np.ndarray:
    """Umbrella smoothing of the ``free`` vertices (rim ones along the rim), moves capped."""
    n = V.shape[0]
    et = edge_table(F, n)
    E = et.E
    rim_e = E[et.EF[:, 1] < 0]
    rim = np.zeros(n, dtype=bool)
    rim[rim_e.ravel()] = True

    def adjacency(edges: np.ndarray) -> sp.csr_matrix:
        i = np.r_[edges[:, 0], edges[:, 1]]
        j = np.r_[edges[:, 1], edges[:, 0]]
        return sp.coo_matrix((np.ones(i.size), (i, j)), shape=(n, n)).tocsr()

    A, R = adjacency(E), adjacency(rim_e)
    deg = np.maximum(np.asarray(A.sum(axis=1)).ravel(), 1.0)
    rdeg = np.maximum(np.asarray(R.sum(axis=1)).ravel(), 1.0)
    inner, outer = free & ~rim, free & rim
    X = V.copy()
    for _ in range(rounds):
        target = X.copy()
        target[inner] = (A @ X)[inner] / deg[inner, None]
        target[outer] = (R @ X)[outer] / rdeg[outer, None]
        X[free] += 0.5 * (target[free] - X[free])
        off = X[free] - origin[free]
        dist = np.linalg.norm(off, axis=1)
        limit = np.where(rim[free], rim_cap, cap)
        over = dist > limit
        if np.any(over):
            idx = np.flatnonzero(free)[over]
            X[idx] = origin[idx] + off[over] * (limit[over] / dist[over])[:, None]
    return X


def _delaunay_flips(V: np.ndarray, F: np.ndarray, passes: int = 6) -> np.ndarray:
    """Delaunay flips of the engine (``cabbage.mesh.ops``) between nearly coplanar triangles.

    The red-green refinement leaves slivers beside the refined region; flipping only where
    the new triangles meet at less than ``FLIP_FOLD`` keeps the surface as it is.  Returns
    the new faces (the vertices are unchanged).
    """
    from cabbage.mesh import ops
    from cabbage.mesh.surface import SurfaceMesh

    mesh = SurfaceMesh.from_arrays(V, F)
    for _ in range(passes):
        if ops.mesh_flip_pass(mesh, float(np.cos(FLIP_FOLD))) == 0:
            break
    Vm, Fm = mesh.to_arrays()
    if Vm.shape[0] != V.shape[0]:  # flips never remove vertices; keep the input if they did
        return F
    return np.ascontiguousarray(Fm, dtype=np.int64)


def relieve(V: np.ndarray, F: np.ndarray) -> Relief:
    """Refine and smooth the sheet ``(V, F)`` around its crumpled points (module docstring).

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
        A manifold open surface free of crossings.

    Returns
    -------
    Relief
        The input unchanged (``flagged == 0``) when nothing is crumpled.
    """
    from cabbage.cad.checks import self_intersecting_faces

    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    n0 = V.shape[0]
    seeds = crumpled_vertices(V, F)
    flagged = int(np.count_nonzero(seeds < n0))
    if seeds.size == 0:
        return Relief(V, F, 0, 0.0, np.zeros(n0, dtype=bool))
    E = edge_table(F, n0).E
    L = float(np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1).mean())
    Vr, Fr = V, F
    changed = [seeds]
    touched = [np.unique(F[np.isin(F, seeds).any(axis=1)])]
    for level in range(LEVELS):
        Vr, Fr, moved = loop_refine(Vr, Fr, seeds)
        changed.append(moved)
        touched.append(np.unique(Fr[np.isin(Fr, seeds).any(axis=1)]))
        if level + 1 < LEVELS:
            seeds = crumpled_vertices(Vr, Fr)
            if seeds.size == 0:
                break
    free = np.zeros(Vr.shape[0], dtype=bool)
    free[np.concatenate(changed)] = True
    origin = np.concatenate([V, Vr[n0:]])  # input vertices are measured from the input
    Fr = _delaunay_flips(Vr, Fr)
    Vs = _smooth(Vr, Fr, free, SMOOTHING, MAX_MOVE * L, MAX_MOVE_RIM * L, origin)
    Fr = _delaunay_flips(Vs, Fr)
    region = free.copy()
    region[np.concatenate(touched)] = True
    if self_intersecting_faces(Vs, Fr).any():
        Vs = Vr
        if self_intersecting_faces(Vs, Fr).any():
            return Relief(V, F, 0, 0.0, np.zeros(n0, dtype=bool))
    move = float(np.linalg.norm(Vs[:n0] - V, axis=1).max() / L)
    return Relief(Vs, Fr, flagged, move, region)
