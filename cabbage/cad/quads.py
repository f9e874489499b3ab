"""The quad sheet: a pure quad mesh on the grown surface, as fine as the geometry needs (SPEC 4).

``quad_remesh`` first coarsens the triangles where the sheet is open and smooth
(``cabbage.cad.coarsen``: no other sheet near, little curvature), relieves the few crumpled
points a grown sheet has (``cabbage.cad.relief``) and then pairs the triangles into quads
(``cabbage.cad.pairing``), so that every quad is two triangles of that surface and its corners
are vertices of it: the quad mesh follows every fold and curl, and where two sheets lie close
together it is exactly as close to each of them as the grown mesh is.  Its rim is the grown rim
(a quad edge per rim edge, except where a rim quad puts a vertex just outside an edge's
midpoint, ``pairing.RIM_BULGE``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cabbage.cad.project import closest_points_on_segments
from cabbage.cad.topology import (
    boundary_halfedges,
    boundary_loops,
    orient_polygons,
    polygon_edges,
)
from cabbage.errors import MeshError


@dataclass(frozen=True)
class QuadMesh:
    """A pure quad mesh and what was measured on it.

    Attributes
    ----------
    V : (n, 3) float64
        Vertex positions, on the (relieved) input surface.
    Q : (m, 4) int64
        Quads, consistently wound where the surface is orientable.
    orientable : bool
        Whether the quads could be wound consistently.
    boundary_deviation : float
        Largest distance between the quad rim and the input rim (length units of the input).
    mean_edge : float
        Mean quad edge length.
    normals : (n, 3) float64
        Unit vertex normals of the surface the quads were made from (any sign), for the offset.
    relieved : int
        Crumpled input vertices that were refined and smoothed (``cabbage.cad.relief``).
    relief_move : float
        Largest distance a vertex moved in the relief, in mean input edge lengths.
    rim_quads : int
        Rim triangles that became quads with a new rim vertex.
    split_triangles : int
        Triangles that had to be split into three quads (``pairing.split_with_chords``).
    crumpled : (n,) bool or None
        Where the shell may be made thinner if it must: the relieved regions around crumpled
        points (``Relief.region``) and the quads with a vertex the pairing added (rim quads,
        whose new rim vertex makes a 162-degree corner, and the fallback's quads).
    """

    V: np.ndarray
    Q: np.ndarray
    orientable: bool
    boundary_deviation: float
    mean_edge: float
    normals: np.ndarray
    relieved: int = 0
    relief_move: float = 0.0
    rim_quads: int = 0
    split_triangles: int = 0
    crumpled: np.ndarray | None = None
    coarsened: int = 0


def euler_characteristic(P: np.ndarray, n_vertices: int) -> int:
    """V - E + F of polygon faces ``P`` (m, k), counting only referenced vertices."""
    used = np.unique(P).size
    return used - polygon_edges(P, n_vertices).E.shape[0] + P.shape[0]


def _clean(Vq: np.ndarray, Q: np.ndarray, N: np.ndarray, mark: np.ndarray):
    """Drop unreferenced vertices; refuse degenerate quads."""
    Q = np.asarray(Q, dtype=np.int64)
    s = np.sort(Q, axis=1)
    if np.any(s[:, 1:] == s[:, :-1]):
        raise MeshError("quad remeshing produced a degenerate quad")
    used, inv = np.unique(Q, return_inverse=True)
    return (np.ascontiguousarray(Vq[used], dtype=np.float64),
            inv.reshape(Q.shape).astype(np.int64), np.ascontiguousarray(N[used]), mark[used])


def quad_remesh(
    V: np.ndarray, F: np.ndarray, relief: bool = True, coarse: bool = True
) -> QuadMesh:
    """Quad mesh of an open triangle mesh: coarser where open, relief of crumpled points, then
    paired triangles.

    Parameters
    ----------
    V : (n, 3) float64
        Triangle mesh vertices (any length unit).
    F : (m, 3) int64
        Triangles of a manifold open surface (any winding).
    relief : bool
        Refine and smooth crumpled points first (``cabbage.cad.relief.relieve``).
    coarse : bool
        Coarsen the triangles where the sheet is open and smooth
        (``cabbage.cad.coarsen.coarsen``); False keeps every grown triangle.

    Returns
    -------
    QuadMesh

    Raises
    ------
    MeshError
        If the quads do not have the input's topology (a bug, not an input problem).
    """
    from cabbage.cad.coarsen import coarsen
    from cabbage.cad.pairing import pair_triangles
    from cabbage.cad.relief import relieve

    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    n = V.shape[0]
    euler = euler_characteristic(F, n)
    loops = len(boundary_loops(F, n))
    c = coarsen(V, F) if coarse else None
    Vc, Fc = (c.V, c.F) if c is not None else (V, F)
    r = relieve(Vc, Fc) if relief else None
    Vr, Fr = (r.V, r.F) if r is not None else (Vc, Fc)
    paired = pair_triangles(Vr, Fr)
    # the vertices the shell may be thinned at: the relieved regions, and the vertices the
    # pairing added (a rim quad's new rim vertex, the splits' midpoints and centres)
    mark = np.zeros(paired.V.shape[0], dtype=bool)
    added = np.zeros(paired.V.shape[0], dtype=bool)
    added[Vr.shape[0]:] = True
    mark[np.unique(paired.Q[added[paired.Q].any(axis=1)])] = True  # their quads' corners too
    if r is not None:
        mark[: r.region.shape[0]] |= r.region
    Vq, Q, N, mark = _clean(paired.V, paired.Q, paired.normals, mark)
    Qo, orientable = orient_polygons(Q, Vq.shape[0])
    if euler_characteristic(Qo, Vq.shape[0]) != euler:
        raise MeshError("quad mesh has a different topology (Euler characteristic)")
    if len(boundary_loops(Qo, Vq.shape[0])) != loops:
        raise MeshError("quad mesh has a different number of boundary loops")
    E = polygon_edges(Qo, Vq.shape[0]).E
    mean_edge = float(np.linalg.norm(Vq[E[:, 0]] - Vq[E[:, 1]], axis=1).mean())
    return QuadMesh(
        V=Vq, Q=Qo, orientable=bool(orientable),
        boundary_deviation=boundary_deviation(Vq, Qo, V, F), mean_edge=mean_edge, normals=N,
        relieved=r.flagged if r is not None else 0,
        relief_move=r.max_move if r is not None else 0.0,
        rim_quads=paired.rim_splits, split_triangles=paired.fallback_triangles,
        crumpled=mark, coarsened=c.removed if c is not None else 0,
    )


def boundary_deviation(Vq: np.ndarray, Q: np.ndarray, V: np.ndarray, F: np.ndarray) -> float:
    """Two-sided Hausdorff distance between the boundary polylines of two meshes.

    Distances are measured from the vertices of each boundary to the segments of the other, so
    this is exact for vertex-to-polyline distances and a close bound for the segment interiors.

    Parameters
    ----------
    Vq, Q : quad (or any polygon) mesh, (n', 3) float64 and (m', k) int64.
    V, F : triangle mesh, (n, 3) float64 and (m, 3) int64.

    Returns
    -------
    float
        In the length unit of the inputs.
    """
    Bq = boundary_halfedges(Q, Vq.shape[0])
    Bt = boundary_halfedges(F, V.shape[0])
    if Bq.shape[0] == 0 or Bt.shape[0] == 0:
        return float("inf")
    _, d1 = closest_points_on_segments(
        np.ascontiguousarray(Vq[np.unique(Bq)]),
        np.ascontiguousarray(V[Bt[:, 0]]),
        np.ascontiguousarray(V[Bt[:, 1]]),
    )
    _, d2 = closest_points_on_segments(
        np.ascontiguousarray(V[np.unique(Bt)]),
        np.ascontiguousarray(Vq[Bq[:, 0]]),
        np.ascontiguousarray(Vq[Bq[:, 1]]),
    )
    return float(max(d1.max(), d2.max()))
