"""Coarser triangles where the grown sheet is open and smooth, before it is paired into quads.

Where another sheet is near or the sheet is curved, the quads stay as fine as the grown
triangles (SPEC section 4).  Elsewhere a vertex is *open* and gets a target edge length ``h``:

* no vertex of another sheet within ``OPEN_RADIUS`` mean edge lengths (a vertex counts as
  another sheet when the segment to it leaves the tangent plane by more than 30 degrees:
  curved parts of the same sheet count too, which only keeps more triangles);
* ``h = min(MAX_EDGE, sqrt(8 SAG / kappa))`` mean edge lengths, ``kappa`` the largest normal
  curvature across the vertex's edges, so that a chord of length ``h`` strays at most ``SAG``
  from the curved sheet (the patches, which follow the tangent planes, stray far less);
* ``h`` grows by half a mean edge per ring away from the nearest vertex that is not open (and
  is one mean edge there), so the triangles grade from fine to coarse;
* rim vertices are not open: the rim keeps every grown vertex.

Edges shorter than ``0.8 h`` between open vertices are collapsed to their midpoints (with the
engine's ``collapse_edge``, which keeps the surface manifold and refuses collapses that turn a
triangle by more than ``FOLD``) when no edge of the result would be longer than ``1.33 h``;
then Delaunay flips between nearly coplanar open triangles improve their shapes (nothing
outside the open region changes), and every moved vertex is put back onto the grown surface
(its closest point).  A coarsening that made faces
cross would not be used.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from cabbage.mesh.adjacency import edge_table
from cabbage.mesh.ops import collapse_edge, flip_edge, vertex_neighbours

#: No other sheet within this many mean edge lengths of an open vertex.
OPEN_RADIUS = 3.0
#: Longest target edge, in mean edge lengths.
MAX_EDGE = 2.5
#: Largest chord sag allowed by the curvature, in mean edge lengths.
SAG = 0.05
#: Collapses and flips may turn a triangle by at most this angle (radians).
FOLD = np.radians(12.0)


@dataclass(frozen=True)
class Coarse:
    """A coarsened sheet.

    Attributes
    ----------
    V : (n', 3) float64
        A subset of the input vertices (those that were collapsed onto put back on the input).
    F : (m', 3) int64
    removed : int
        Vertices removed.
    """

    V: np.ndarray
    F: np.ndarray
    removed: int


def target_sizes(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(n,) target edge lengths (0 where the vertex is not open), see the module docstring."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra
    from scipy.spatial import cKDTree

    from cabbage.cad.offset import sheet_normals

    n = V.shape[0]
    et = edge_table(F, n)
    E, EF = et.E, et.EF
    L = float(np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1).mean())
    N, _ = sheet_normals(V, F)
    # another sheet (or the same one curving away) within OPEN_RADIUS
    pairs = cKDTree(V).query_pairs(OPEN_RADIUS * L, output_type="ndarray")
    d = V[pairs[:, 1]] - V[pairs[:, 0]]
    dist = np.linalg.norm(d, axis=1)
    off = np.maximum(np.abs(np.einsum("ij,ij->i", d, N[pairs[:, 0]])),
                     np.abs(np.einsum("ij,ij->i", d, N[pairs[:, 1]])))
    near = np.zeros(n, dtype=bool)
    near[pairs[off > 0.5 * dist].ravel()] = True
    # curvature across each interior edge: the turn of the face normals over the distance
    inner = EF[:, 1] >= 0
    f0, f1 = EF[inner, 0], EF[inner, 1]

    def unit_normal(f: np.ndarray) -> np.ndarray:
        x = np.cross(V[F[f, 1]] - V[F[f, 0]], V[F[f, 2]] - V[F[f, 0]])
        return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-300)

    cos = np.abs(np.einsum("ij,ij->i", unit_normal(f0), unit_normal(f1)))
    turn = np.arccos(np.clip(cos, -1.0, 1.0))
    span = np.linalg.norm(V[F[f0]].mean(axis=1) - V[F[f1]].mean(axis=1), axis=1)
    kappa_e = turn / np.maximum(span, 1e-300)
    kappa = np.zeros(n)
    np.maximum.at(kappa, E[inner, 0], kappa_e)
    np.maximum.at(kappa, E[inner, 1], kappa_e)
    h = np.minimum(MAX_EDGE * L, np.sqrt(8.0 * SAG * L / np.maximum(kappa, 1e-300)))
    rim = np.zeros(n, dtype=bool)
    rim[E[~inner].ravel()] = True
    closed = near | rim | (h <= L)
    if closed.all():
        return np.zeros(n)
    # grade: one mean edge at the closed vertices, half an edge more per ring away
    graph = coo_matrix((np.ones(2 * E.shape[0]), (np.r_[E[:, 0], E[:, 1]],
                                                  np.r_[E[:, 1], E[:, 0]])), shape=(n, n))
    hops = dijkstra(graph.tocsr(), indices=np.flatnonzero(closed), unweighted=True,
                    min_only=True, limit=2.0 * MAX_EDGE + 2.0)
    h = np.minimum(h, L * (1.0 + 0.5 * hops))
    h[closed] = 0.0
    return h


@njit(cache=True)
def _coarsen_pass(V, F, O, vcorner, valence, valive, falive, attr, rules, nf, h_col, min_cos,
                  corners, ring_a, ring_b):  # pragma: no cover - compiled
    # collapse edges shorter than 0.8 h between open vertices whose result keeps every edge
    # at most 1.33 h; returns the number of collapses
    done = 0
    for f in range(nf):
        if not falive[f]:
            continue
        for k in range(3):
            a = F[f, (k + 1) % 3]
            b = F[f, (k + 2) % 3]
            h = min(attr[a, h_col], attr[b, h_col])
            if h <= 0.0:
                continue
            dx = V[a, 0] - V[b, 0]
            dy = V[a, 1] - V[b, 1]
            dz = V[a, 2] - V[b, 2]
            if dx * dx + dy * dy + dz * dz >= (0.8 * h) ** 2:
                continue
            mx = 0.5 * (V[a, 0] + V[b, 0])
            my = 0.5 * (V[a, 1] + V[b, 1])
            mz = 0.5 * (V[a, 2] + V[b, 2])
            ok = True
            for v in (a, b):
                cnt, _ = vertex_neighbours(F, O, vcorner, v, corners, ring_a)
                if cnt < 0:
                    ok = False
                    break
                for t in range(cnt):
                    w = ring_a[t]
                    ex = V[w, 0] - mx
                    ey = V[w, 1] - my
                    ez = V[w, 2] - mz
                    if ex * ex + ey * ey + ez * ez > (1.33 * h) ** 2:
                        ok = False
                        break
                if not ok:
                    break
            if not ok:
                continue
            s = collapse_edge(V, F, O, vcorner, valence, valive, falive, attr, rules,
                              3 * f + k, -1, min_cos, corners, ring_a, ring_b)
            if s >= 0:
                done += 1
                break
    return done


@njit(cache=True)
def _angle(V, p, a, b):  # pragma: no cover - compiled
    u = V[a] - V[p]
    w = V[b] - V[p]
    return np.arctan2(np.sqrt(np.sum(np.cross(u, w) ** 2)), np.sum(u * w))


@njit(cache=True)
def _unit_normal(V, a, b, c):  # pragma: no cover - compiled
    x = np.cross(V[b] - V[a], V[c] - V[a])
    return x / max(np.sqrt(np.sum(x * x)), 1e-300)


@njit(cache=True)
def _flip_pass(V, F, O, vcorner, valence, falive, attr, nf, h_col, min_cos,
               corners):  # pragma: no cover - compiled
    # Delaunay flips of edges whose four vertices are all open, between triangles that meet
    # (before and after) at less than arccos(min_cos); returns the number of flips
    done = 0
    for f in range(nf):
        if not falive[f]:
            continue
        for k in range(3):
            c = 3 * f + k
            o = O[c]
            if o < 0 or o < c:
                continue
            p, a, b = F[f, k], F[f, (k + 1) % 3], F[f, (k + 2) % 3]
            q = F[o // 3, o % 3]
            if min(min(attr[p, h_col], attr[q, h_col]), min(attr[a, h_col], attr[b, h_col])) <= 0:
                continue
            if _angle(V, p, a, b) + _angle(V, q, a, b) <= np.pi + 1e-9:
                continue
            n_old = _unit_normal(V, p, a, b) @ _unit_normal(V, q, b, a)
            n_new = _unit_normal(V, a, q, p) @ _unit_normal(V, b, p, q)
            if n_old < min_cos or n_new < min_cos:
                continue
            if flip_edge(F, O, vcorner, valence, falive, c, corners):
                done += 1
    return done


def coarsen(V: np.ndarray, F: np.ndarray, passes: int = 8) -> Coarse:
    """Coarsen the open, smooth parts of the sheet ``(V, F)`` (see the module docstring).

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
        A manifold open surface free of crossings.

    Returns
    -------
    Coarse
        The input itself when nothing is open.
    """
    from cabbage.cad.checks import self_intersecting_faces
    from cabbage.cad.project import closest_points_on_mesh
    from cabbage.mesh import ops
    from cabbage.mesh.surface import COLLAPSE_MIN, SPLIT_MIN, SurfaceMesh

    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    h = target_sizes(V, F)
    if not np.any(h > 0.0):
        return Coarse(V, F, 0)
    mesh = SurfaceMesh.from_arrays(V, F)
    mesh.add_attribute("h", SPLIT_MIN, COLLAPSE_MIN, h)
    col = mesh.attribute_index("h")
    corners = np.empty(ops.RING_MAX, dtype=np.int64)
    ring_a = np.empty(ops.RING_MAX, dtype=np.int64)
    ring_b = np.empty(ops.RING_MAX, dtype=np.int64)
    min_cos = float(np.cos(FOLD))
    removed = 0
    for _ in range(passes):
        done = _coarsen_pass(mesh.V, mesh.F, mesh.O, mesh.vcorner, mesh.valence, mesh.valive,
                             mesh.falive, mesh.attr, mesh.collapse_rules, np.int64(mesh.nf),
                             np.int64(col), min_cos, corners, ring_a, ring_b)
        removed += int(done)
        if done == 0:
            break
        for _ in range(3):
            if _flip_pass(mesh.V, mesh.F, mesh.O, mesh.vcorner, mesh.valence, mesh.falive,
                          mesh.attr, np.int64(mesh.nf), np.int64(col), min_cos, corners) == 0:
                break
    if removed == 0:
        return Coarse(V, F, 0)
    mesh.compact()
    ids = mesh.ids().copy()
    Vc, Fc = mesh.to_arrays()
    moved = np.any(Vc != V[ids], axis=1)
    if np.any(moved):
        Vc[moved] = closest_points_on_mesh(Vc[moved], V, F)
    Fc = np.ascontiguousarray(Fc, dtype=np.int64)
    if self_intersecting_faces(Vc, Fc).any():
        return Coarse(V, F, 0)
    return Coarse(np.ascontiguousarray(Vc), Fc, removed)
