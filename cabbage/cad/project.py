"""Closest points on a triangle mesh and on its boundary polyline (numba kernels).

Used to put quad-mesh vertices back onto the grown surface and its rim after remeshing.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

from cabbage.collision.crossing import closest_point_triangle_xyz
from cabbage.mesh.adjacency import csr_vertex_faces


@njit(cache=True)
def closest_point_triangle(p, a, b, c):  # pragma: no cover - compiled
    """Closest point to ``p`` on triangle ``(a, b, c)``, all (3,) float64 (the engine's
    kernel, :func:`cabbage.collision.crossing.closest_point_triangle_xyz`)."""
    out = np.empty(3)
    out[0], out[1], out[2] = closest_point_triangle_xyz(
        p[0], p[1], p[2], a[0], a[1], a[2], b[0], b[1], b[2], c[0], c[1], c[2])
    return out


@njit(cache=True)
def _closest_on_candidates(Pq, V, F, knn, fptr, fidx, out):  # pragma: no cover - compiled
    # Pq (p,3) queries; V (n,3), F (m,3); knn (p,K) nearest mesh vertices; fptr/fidx vertex-face
    # CSR; out (p,3) closest points among faces incident to the K nearest vertices.
    for q in range(Pq.shape[0]):
        best = np.inf
        p = Pq[q]
        for t in range(knn.shape[1]):
            v = knn[q, t]
            for j in range(fptr[v], fptr[v + 1]):
                f = fidx[j]
                x = closest_point_triangle(p, V[F[f, 0]], V[F[f, 1]], V[F[f, 2]])
                d = (x[0] - p[0]) ** 2 + (x[1] - p[1]) ** 2 + (x[2] - p[2]) ** 2
                if d < best:
                    best = d
                    out[q] = x


def closest_points_on_mesh(
    points: np.ndarray, V: np.ndarray, F: np.ndarray, k: int = 8
) -> np.ndarray:
    """Closest points on the triangle mesh ``(V, F)`` to ``points`` (p, 3).

    Searches the faces around the ``k`` nearest mesh vertices of each point, which finds the
    true closest point on nearly isotropic meshes whenever the point lies within about one edge
    length of the surface (the case after remeshing).

    Returns
    -------
    (p, 3) float64
    """
    points = np.ascontiguousarray(points, dtype=np.float64)
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    k = min(k, V.shape[0])
    _, knn = cKDTree(V).query(points, k=k)
    knn = np.ascontiguousarray(np.asarray(knn).reshape(points.shape[0], k), dtype=np.int64)
    fptr, fidx = csr_vertex_faces(F, np.int64(V.shape[0]))
    out = points.copy()
    _closest_on_candidates(points, V, F, knn, fptr, fidx, out)
    return out


@njit(cache=True)
def closest_points_on_segments(Pq, A, B):  # pragma: no cover - compiled
    """Closest points to ``Pq`` (p, 3) on the segments ``A[i] -> B[i]`` (s, 3), brute force.

    Returns (p, 3) float64 points and (p,) float64 distances.
    """
    out = np.empty_like(Pq)
    dist = np.empty(Pq.shape[0])
    for q in range(Pq.shape[0]):
        px, py, pz = Pq[q, 0], Pq[q, 1], Pq[q, 2]
        best = np.inf
        bx = by = bz = 0.0
        for s in range(A.shape[0]):
            ax, ay, az = A[s, 0], A[s, 1], A[s, 2]
            dx, dy, dz = B[s, 0] - ax, B[s, 1] - ay, B[s, 2] - az
            L2 = dx * dx + dy * dy + dz * dz
            t = 0.0
            if L2 > 0.0:
                t = ((px - ax) * dx + (py - ay) * dy + (pz - az) * dz) / L2
                t = min(max(t, 0.0), 1.0)
            x, y, z = ax + t * dx, ay + t * dy, az + t * dz
            e = (x - px) ** 2 + (y - py) ** 2 + (z - pz) ** 2
            if e < best:
                best = e
                bx, by, bz = x, y, z
        out[q, 0], out[q, 1], out[q, 2] = bx, by, bz
        dist[q] = np.sqrt(best)
    return out, dist
