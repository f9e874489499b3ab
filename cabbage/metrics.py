"""The paper's mesh-quality metrics (its Table 3, SPEC section 5) and mesh statistics.

* face quality ``q = 2 r_in / r_circ`` per face (1 for an equilateral triangle, 0 for a
  degenerate one), reported as mean and minimum;
* the squared dihedral angle ``theta**2`` over interior edges, reported as its **mean**
  (``dihedral_sq_mean``, radians squared; the paper's "squared sum" is read as the mean, see
  SPEC section 5); an interior edge is one with exactly two faces (:func:`two_face_edges`),
  so the edges of a non-manifold fan are left out and the result does not depend on the
  order of the faces;
* vertex valence (number of incident edges) averaged over every vertex used by a face,
  boundary vertices included;
* the number of self-intersecting faces, decided exactly by :mod:`cabbage.intersect`;
* counts (vertices, faces, edges, boundary loops, Euler characteristic), edge-length
  statistics and total area, in the units of ``V``;
* how far a sheet has buckled: its area over its **projected area** (:func:`projected_area`,
  the area of its shadow on a plane), 1 for a flat sheet in that plane.

Nothing here assumes a consistent face orientation: the dihedral angle of an edge is built from
the edge's own direction and its two opposite vertices (SPEC section 1), so the metrics are the
same for any winding of the faces and are meaningful on a Möbius band.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from cabbage.errors import MeshError
from cabbage.intersect import _checked, _face_planes, _self_intersections
from cabbage.mesh.adjacency import edge_table


def _validated(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    V, F = _checked(V, F)
    if F.shape[0] == 0:
        raise MeshError("the mesh has no faces; metrics need at least one triangle")
    return V, F


def face_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area of each face.

    Parameters
    ----------
    V : (n, 3) float64 array
        Vertex positions.
    F : (m, 3) int array
        Faces as vertex indices.

    Returns
    -------
    (m,) float64 array
        ``|(b - a) x (c - a)| / 2``, in units of ``V`` squared.
    """
    V, F = _checked(V, F)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def face_quality(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Face quality ``2 r_in / r_circ`` of each face.

    With side lengths ``a, b, c`` and ``r_in = 2 A / (a + b + c)``, ``r_circ = a b c / (4 A)``
    and Heron's formula for the area ``A``, the ratio is
    ``(b + c - a) (c + a - b) (a + b - c) / (a b c)``: 1 for an equilateral triangle, smaller
    for any other shape, 0 for a degenerate one.

    Parameters
    ----------
    V : (n, 3) float64 array
        Vertex positions.
    F : (m, 3) int array
        Faces as vertex indices.

    Returns
    -------
    (m,) float64 array
        Quality in [0, 1] (dimensionless).
    """
    V, F = _checked(V, F)
    a = np.linalg.norm(V[F[:, 1]] - V[F[:, 2]], axis=1)
    b = np.linalg.norm(V[F[:, 2]] - V[F[:, 0]], axis=1)
    c = np.linalg.norm(V[F[:, 0]] - V[F[:, 1]], axis=1)
    num = (b + c - a) * (c + a - b) * (a + b - c)
    den = a * b * c
    q = np.zeros(F.shape[0])
    ok = den > 0.0
    q[ok] = num[ok] / den[ok]
    return np.clip(q, 0.0, 1.0)


def two_face_edges(F: np.ndarray, E: np.ndarray, n_vertices: int) -> np.ndarray:
    """Which edges have exactly two faces: the edges the dihedral statistics are taken over.

    An edge counts when it has two distinct endpoints and is a side of exactly two faces, and
    those are two different faces.  Left out: boundary edges (one face), non-manifold edges
    (more than two faces, whose dihedral angle would depend on which two faces are taken, so
    on the order of the faces), and the edges of a face that repeats a vertex (such as
    ``[0, 0, 1]``: a zero-length loop, and an edge that is two sides of the same face).

    Parameters
    ----------
    F : (m, 3) int array
        Faces as vertex indices ``0..n_vertices-1``.
    E : (e, 2) int64 array
        Edge endpoints from :func:`cabbage.mesh.adjacency.edge_table` of ``F``.
    n_vertices : int
        Number of vertices ``n``.

    Returns
    -------
    (e,) bool array
        True for the two-face edges, in the order of ``E``.
    """
    F = np.asarray(F, dtype=np.int64).reshape(-1, 3)
    E = np.asarray(E, dtype=np.int64).reshape(-1, 2)
    if F.shape[0] == 0 or E.shape[0] == 0:
        return np.zeros(E.shape[0], dtype=bool)
    a = F[:, [1, 2, 0]]
    b = F[:, [2, 0, 1]]
    sides = np.minimum(a, b) * np.int64(n_vertices) + np.maximum(a, b)  # (m, 3) edge keys
    keys, count = np.unique(sides, return_counts=True)
    # a face that repeats a vertex has two sides on the same edge: keep one of them
    dup = np.zeros(sides.shape, dtype=bool)
    dup[:, 1] = sides[:, 1] == sides[:, 0]
    dup[:, 2] = (sides[:, 2] == sides[:, 0]) | (sides[:, 2] == sides[:, 1])
    faces = np.zeros(keys.shape[0], dtype=np.int64)
    np.add.at(faces, np.searchsorted(keys, sides[~dup]), 1)
    at = np.searchsorted(keys, E[:, 0] * np.int64(n_vertices) + E[:, 1])
    return (count[at] == 2) & (faces[at] == 2) & (E[:, 0] != E[:, 1])


def dihedral_angles(V: np.ndarray, F: np.ndarray, E: np.ndarray, EO: np.ndarray) -> np.ndarray:
    """Signed dihedral angle of each two-face edge, independent of face winding.

    For edge ``x0 -> x1`` (``E[i, 0] -> E[i, 1]``) with opposite vertices ``x2`` (first face)
    and ``x3`` (second face): ``e0 = x1 - x0``, ``N1 = e0 x (x2 - x0)``, ``N2 = (x3 - x0) x e0``
    and, with ``n1 = N1 / |N1|``, ``n2 = N2 / |N2|``,
    ``theta = atan2((n1 x n2) . e0 / |e0|, n1 . n2)`` (SPEC section 1).  The two normals are
    oriented consistently across the edge whatever the faces' winding, so a flat
    mesh has ``theta = 0`` everywhere and the magnitude is the angle between the face normals.

    Parameters
    ----------
    V : (n, 3) float64 array
        Vertex positions.
    F : (m, 3) int array
        Faces, which decide the edges taken (:func:`two_face_edges`).
    E : (e, 2) int64 array
        Edge endpoints from :func:`cabbage.mesh.adjacency.edge_table`.
    EO : (e, 2) int64 array
        Opposite vertices from the same table (``EO[i, 1] == -1`` on the boundary).

    Returns
    -------
    (k,) float64 array
        ``theta`` in radians, in (-pi, pi], for the ``k`` edges with exactly two faces
        (:func:`two_face_edges`: boundary and non-manifold edges left out) in edge-table
        order; 0 where an incident face is degenerate.
    """
    V, F = _checked(V, F)
    interior = two_face_edges(F, E, V.shape[0]) & (EO[:, 1] >= 0)
    x0 = V[E[interior, 0]]
    e0 = V[E[interior, 1]] - x0
    n1 = np.cross(e0, V[EO[interior, 0]] - x0)
    n2 = np.cross(V[EO[interior, 1]] - x0, e0)
    sin_part = np.einsum("ij,ij->i", np.cross(n1, n2), e0)
    len0 = np.linalg.norm(e0, axis=1)
    sin_part = np.divide(sin_part, len0, out=np.zeros_like(sin_part), where=len0 > 0)
    cos_part = np.einsum("ij,ij->i", n1, n2)
    # atan2 is invariant under the positive scale |N1| |N2|, so no normalisation is needed
    return np.arctan2(sin_part, cos_part)


def dihedral_angles_unsigned(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Unsigned dihedral angle ``|theta|`` (radians, in [0, pi]) of each two-face edge.

    Parameters
    ----------
    V : (n, 3) float64 array
        Vertex positions.
    F : (m, 3) int array
        Faces as vertex indices.

    Returns
    -------
    (k,) float64 array
        One value per edge with exactly two faces (:func:`two_face_edges`), in the order of
        ``edge_table(F, n)``.
    """
    V, F = _checked(V, F)
    et = edge_table(F, V.shape[0])
    return np.abs(dihedral_angles(V, F, et.E, et.EO))


def vertex_valence(F: np.ndarray, n_vertices: int) -> np.ndarray:
    """Number of edges incident to each vertex.

    Parameters
    ----------
    F : (m, 3) int array
        Faces as vertex indices.
    n_vertices : int
        Number of vertices ``n``.

    Returns
    -------
    (n,) int64 array
        Valence; 0 for a vertex used by no face.
    """
    F = np.ascontiguousarray(F, dtype=np.int64)
    E = edge_table(F, n_vertices).E
    return np.bincount(E.ravel(), minlength=n_vertices).astype(np.int64)


def _components(edges: np.ndarray, nodes: np.ndarray, n: int) -> int:
    # Number of connected components of the graph (range(n), edges) that contain a node of
    # ``nodes``.
    if nodes.size == 0:
        return 0
    g = coo_matrix((np.ones(edges.shape[0]), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, labels = connected_components(g, directed=False)
    return int(np.unique(labels[nodes]).size)


@njit(cache=True)
def _raster(P, F, x0, y0, h, mask):  # pragma: no cover - compiled
    # P: (n, 2) projected points; mask: (ny, nx) bool, pixel (r, c) has its centre at
    # (x0 + (c + 0.5) h, y0 + (r + 0.5) h).  Sets the pixels whose centre lies in a triangle
    # (closed; either winding).
    ny, nx = mask.shape
    for f in range(F.shape[0]):
        ax, ay = P[F[f, 0], 0], P[F[f, 0], 1]
        bx, by = P[F[f, 1], 0], P[F[f, 1], 1]
        cx, cy = P[F[f, 2], 0], P[F[f, 2], 1]
        area2 = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        if area2 == 0.0:
            continue
        sgn = 1.0 if area2 > 0 else -1.0
        c0 = max(int(math.floor((min(ax, bx, cx) - x0) / h - 0.5)), 0)
        c1 = min(int(math.ceil((max(ax, bx, cx) - x0) / h - 0.5)), nx - 1)
        r0 = max(int(math.floor((min(ay, by, cy) - y0) / h - 0.5)), 0)
        r1 = min(int(math.ceil((max(ay, by, cy) - y0) / h - 0.5)), ny - 1)
        for r in range(r0, r1 + 1):
            y = y0 + (r + 0.5) * h
            for c in range(c0, c1 + 1):
                if mask[r, c]:
                    continue
                x = x0 + (c + 0.5) * h
                w0 = sgn * ((bx - ax) * (y - ay) - (by - ay) * (x - ax))
                w1 = sgn * ((cx - bx) * (y - by) - (cy - by) * (x - bx))
                w2 = sgn * ((ax - cx) * (y - cy) - (ay - cy) * (x - cx))
                if w0 >= 0.0 and w1 >= 0.0 and w2 >= 0.0:
                    mask[r, c] = True


def projected_area(V: np.ndarray, F: np.ndarray, axis: Any = (0.0, 0.0, 1.0),
                   pixels: int = 1024) -> float:
    """Area of the shadow of the surface on the plane normal to ``axis``.

    The faces are projected onto the plane and the area of their union is measured on a
    square grid of ``pixels`` cells along the longer side of the projection's bounding box (a
    cell counts when its centre lies in a projected face).  Layers that overlap in the
    projection count once, so a sheet folded flat in two has half its area as shadow.  The
    error is about one cell along the outline: below 0.5 % for a disk at 1024 cells.

    Parameters
    ----------
    V : (n, 3) float64 array
    F : (m, 3) int array
    axis : 3 numbers
        Direction of projection (normalised here; not zero).
    pixels : int
        Grid cells along the longer side, >= 16.

    Returns
    -------
    float
        Units of ``V`` squared.  ``area / projected_area`` is 1 for a flat sheet normal to
        ``axis`` and grows as the sheet buckles out of that plane.
    """
    V, F = _validated(V, F)
    a = np.asarray(axis, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.isfinite(a).all() or not np.linalg.norm(a) > 0:
        raise MeshError(f"axis must be three finite numbers, not all zero, got {axis!r}")
    if int(pixels) != pixels or pixels < 16:
        raise MeshError(f"pixels must be a whole number >= 16, got {pixels!r}")
    a = a / np.linalg.norm(a)
    u = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(a, u)
    P = np.ascontiguousarray(np.stack([V @ u, V @ w], axis=1))
    lo = P[F.ravel()].min(axis=0)
    hi = P[F.ravel()].max(axis=0)
    h = float((hi - lo).max()) / int(pixels)
    if not h > 0:
        return 0.0
    shape = (int(math.ceil((hi[1] - lo[1]) / h)) + 1, int(math.ceil((hi[0] - lo[0]) / h)) + 1)
    mask = np.zeros(shape, dtype=np.bool_)
    _raster(P, np.ascontiguousarray(F, dtype=np.int64), float(lo[0]), float(lo[1]), h, mask)
    return float(np.count_nonzero(mask)) * h * h


def mesh_metrics(V: np.ndarray, F: np.ndarray, intersections: bool = True) -> dict[str, Any]:
    """The paper's quality metrics and basic statistics of a triangle mesh.

    Parameters
    ----------
    V : (n, 3) float64 array
        Vertex positions.
    F : (m, 3) int array
        Faces as vertex indices (any winding, orientable or not).
    intersections : bool
        Run the exact self-intersection test (the costliest metric); when False the key
        ``self_intersecting_faces`` is None.

    Returns
    -------
    dict
        Plain Python numbers (JSON-ready); None where a quantity is undefined (no interior
        edge, that is no edge with exactly two faces):

        * ``vertices``, ``faces``, ``edges`` -- counts (``vertices`` = rows of ``V``);
        * ``isolated_vertices`` -- vertices used by no face (left out of valence and Euler);
        * ``boundary_edges``, ``nonmanifold_edges``, ``boundary_loops`` (connected
          components of the boundary-edge graph), ``components`` (connected pieces);
        * ``euler`` -- ``V - E + F`` over vertices used by a face;
        * ``self_intersecting_faces`` -- faces crossing another face (exact);
        * ``degenerate_faces`` -- faces of zero area (exact);
        * ``face_quality_mean``, ``face_quality_min`` -- ``2 r_in / r_circ``;
        * ``dihedral_sq_mean`` -- mean of ``theta**2`` over interior edges (rad^2);
          ``dihedral_abs_max`` -- largest ``|theta|`` (rad); interior edges are those with
          exactly two faces (:func:`two_face_edges`), so the edges counted in
          ``nonmanifold_edges`` are left out;
        * ``valence_mean``, ``valence_min``, ``valence_max`` -- over vertices used by a face;
        * ``edge_length_mean``, ``edge_length_min``, ``edge_length_max``, ``edge_length_std``
          (population standard deviation) -- units of ``V``;
        * ``area`` -- total face area, units of ``V`` squared.
    """
    V, F = _validated(V, F)
    n = V.shape[0]
    m = F.shape[0]
    et = edge_table(F, n)
    E, EF, EO = et.E, et.EF, et.EO
    used = np.zeros(n, dtype=bool)
    used[F.ravel()] = True
    n_used = int(used.sum())
    boundary = EF[:, 1] < 0

    theta = dihedral_angles(V, F, E, EO)
    valence = np.bincount(E.ravel(), minlength=n)[used]
    lengths = np.linalg.norm(V[E[:, 1]] - V[E[:, 0]], axis=1)
    quality = face_quality(V, F)
    n_cross: int | None = None
    if intersections:  # one pass gives the exact crossing marks and degenerate-face flags
        mark, _, degenerate = _self_intersections(V, F, False)
        n_cross = int(mark.sum())
    else:
        degenerate = _face_planes(V, F)[2] < 0
    bnd_vertices = np.unique(E[boundary].ravel())

    return {
        "vertices": int(n),
        "faces": int(m),
        "edges": int(E.shape[0]),
        "isolated_vertices": int(n - n_used),
        "boundary_edges": int(boundary.sum()),
        "nonmanifold_edges": int(et.nonmanifold_edges),
        "boundary_loops": _components(E[boundary], bnd_vertices, n),
        "components": _components(E, np.flatnonzero(used), n),
        "euler": int(n_used - E.shape[0] + m),
        "self_intersecting_faces": n_cross,
        "degenerate_faces": int(degenerate.sum()),
        "face_quality_mean": float(quality.mean()),
        "face_quality_min": float(quality.min()),
        "dihedral_sq_mean": float(np.mean(theta**2)) if theta.size else None,
        "dihedral_abs_max": float(np.abs(theta).max()) if theta.size else None,
        "valence_mean": float(valence.mean()),
        "valence_min": int(valence.min()),
        "valence_max": int(valence.max()),
        "edge_length_mean": float(lengths.mean()),
        "edge_length_min": float(lengths.min()),
        "edge_length_max": float(lengths.max()),
        "edge_length_std": float(lengths.std()),
        "area": float(face_areas(V, F).sum()),
    }
