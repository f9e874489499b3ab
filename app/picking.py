"""Screen picking: which vertex did a click land on?

viser reports a click on a scene node as a world-space ray (origin and direction) and nothing
else, so the app intersects that ray with the triangles it is showing and takes the corner of
the hit triangle nearest to the hit point.

The intersection is the Möller–Trumbore test ("Fast, minimum storage ray/triangle
intersection", 1997): solve ``o + t d = (1 - u - v) a + u b + v c`` for ``(t, u, v)`` by
Cramer's rule with scalar triple products.  It is two-sided (an open surface is clicked from
either side) and keeps the nearest hit in front of the origin.  Brute force over all faces takes
a few milliseconds for the 200k faces of a 100k-vertex mesh, which is all a click needs.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["pick_vertex", "ray_mesh_hit", "nearest_vertex_to_ray"]


@njit(cache=True)
def _ray_mesh_hit(V, F, origin, direction, out_tuv):  # pragma: no cover - compiled
    # V: (n, 3) float64, F: (m, 3) int64, origin / direction: (3,) float64,
    # out_tuv: (3,) float64 written with (t, u, v) of the nearest hit.
    # Returns the hit face index, -1 when the ray misses every face.
    dx = direction[0]
    dy = direction[1]
    dz = direction[2]
    best_face = -1
    best_t = np.inf
    best_u = 0.0
    best_v = 0.0
    for f in range(F.shape[0]):
        a = F[f, 0]
        b = F[f, 1]
        c = F[f, 2]
        e1x = V[b, 0] - V[a, 0]
        e1y = V[b, 1] - V[a, 1]
        e1z = V[b, 2] - V[a, 2]
        e2x = V[c, 0] - V[a, 0]
        e2y = V[c, 1] - V[a, 1]
        e2z = V[c, 2] - V[a, 2]
        # p = d x e2; det = e1 . p
        px = dy * e2z - dz * e2y
        py = dz * e2x - dx * e2z
        pz = dx * e2y - dy * e2x
        det = e1x * px + e1y * py + e1z * pz
        # Relative threshold: a ray (nearly) in the triangle's plane does not hit it.
        scale = np.sqrt(e1x * e1x + e1y * e1y + e1z * e1z) * np.sqrt(
            e2x * e2x + e2y * e2y + e2z * e2z
        )
        if abs(det) <= 1e-12 * scale:
            continue
        inv = 1.0 / det
        sx = origin[0] - V[a, 0]
        sy = origin[1] - V[a, 1]
        sz = origin[2] - V[a, 2]
        u = (sx * px + sy * py + sz * pz) * inv
        if u < 0.0 or u > 1.0:
            continue
        # q = s x e1
        qx = sy * e1z - sz * e1y
        qy = sz * e1x - sx * e1z
        qz = sx * e1y - sy * e1x
        v = (dx * qx + dy * qy + dz * qz) * inv
        if v < 0.0 or u + v > 1.0:
            continue
        t = (e2x * qx + e2y * qy + e2z * qz) * inv
        if t > 0.0 and t < best_t:
            best_t = t
            best_face = f
            best_u = u
            best_v = v
    out_tuv[0] = best_t
    out_tuv[1] = best_u
    out_tuv[2] = best_v
    return best_face


@njit(cache=True)
def _nearest_vertex_to_ray(V, origin, direction):  # pragma: no cover - compiled
    # V: (n, 3) float64; origin, direction (unit): (3,) float64.
    # Returns the vertex in front of the origin closest to the ray's line, and that distance.
    best = -1
    best_d2 = np.inf
    for i in range(V.shape[0]):
        wx = V[i, 0] - origin[0]
        wy = V[i, 1] - origin[1]
        wz = V[i, 2] - origin[2]
        t = wx * direction[0] + wy * direction[1] + wz * direction[2]
        if t <= 0.0:
            continue
        rx = wx - t * direction[0]
        ry = wy - t * direction[1]
        rz = wz - t * direction[2]
        d2 = rx * rx + ry * ry + rz * rz
        if d2 < best_d2:
            best_d2 = d2
            best = i
    return best, np.sqrt(best_d2)


def _check_ray(origin: np.ndarray, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    o = np.ascontiguousarray(origin, dtype=np.float64).reshape(3)
    d = np.ascontiguousarray(direction, dtype=np.float64).reshape(3)
    norm = float(np.linalg.norm(d))
    if not np.isfinite(norm) or norm == 0.0 or not np.all(np.isfinite(o)):
        raise ValueError("ray origin and direction must be finite and the direction non-zero")
    return o, d / norm


def ray_mesh_hit(
    V: np.ndarray, F: np.ndarray, origin: np.ndarray, direction: np.ndarray
) -> tuple[int, float, float, float]:
    """Nearest intersection of a ray with a triangle mesh (two-sided).

    Parameters
    ----------
    V : (n, 3) float64 array
        Vertex positions (any length unit).
    F : (m, 3) int64 array
        Triangles as vertex indices.
    origin : (3,) array
        Ray origin, same unit as ``V``.
    direction : (3,) array
        Ray direction; need not be unit length.

    Returns
    -------
    face : int
        Index of the nearest face hit in front of the origin, ``-1`` if none.
    t : float
        Distance along the unit direction to the hit (``inf`` on a miss), unit of ``V``.
    u, v : float
        Barycentric coordinates of the hit: ``p = (1-u-v) V[F[f,0]] + u V[F[f,1]] + v V[F[f,2]]``.
    """
    o, d = _check_ray(origin, direction)
    tuv = np.empty(3, dtype=np.float64)
    face = _ray_mesh_hit(
        np.ascontiguousarray(V, dtype=np.float64),
        np.ascontiguousarray(F, dtype=np.int64),
        o,
        d,
        tuv,
    )
    return int(face), float(tuv[0]), float(tuv[1]), float(tuv[2])


def nearest_vertex_to_ray(
    V: np.ndarray, origin: np.ndarray, direction: np.ndarray
) -> tuple[int, float]:
    """The vertex in front of the ray origin that lies closest to the ray's line.

    Parameters
    ----------
    V : (n, 3) float64 array
        Vertex positions.
    origin, direction : (3,) arrays
        The ray; the direction need not be unit length.

    Returns
    -------
    vertex : int
        Index into ``V`` (``-1`` when no vertex lies in front of the origin).
    distance : float
        Its distance from the line, unit of ``V``.
    """
    o, d = _check_ray(origin, direction)
    i, dist = _nearest_vertex_to_ray(np.ascontiguousarray(V, dtype=np.float64), o, d)
    return int(i), float(dist)


def pick_vertex(
    V: np.ndarray,
    F: np.ndarray,
    origin: np.ndarray,
    direction: np.ndarray,
    tolerance: float = 0.0,
) -> int:
    """The vertex a click ray selects: the nearest corner of the first triangle it hits.

    Parameters
    ----------
    V : (n, 3) float64 array
        Vertex positions as displayed.
    F : (m, 3) int64 array
        Triangles.
    origin, direction : (3,) arrays
        The click ray in the same frame as ``V``.
    tolerance : float, optional
        When the ray misses every triangle (a click on the silhouette, rounded to float32 by the
        browser), accept the vertex closest to the ray if it is within this distance of it.
        ``0`` disables the fallback.

    Returns
    -------
    int
        Vertex index, or ``-1`` when nothing was hit.
    """
    face, t, u, v = ray_mesh_hit(V, F, origin, direction)
    if face < 0:
        if tolerance <= 0.0 or len(V) == 0:
            return -1
        i, dist = nearest_vertex_to_ray(V, origin, direction)
        return i if i >= 0 and dist <= tolerance else -1
    corners = np.asarray(F[face], dtype=np.int64)
    # Nearest corner to the hit point (the largest barycentric weight is the nearest corner only
    # on well-shaped triangles, so measure the distances).
    o, d = _check_ray(origin, direction)
    hit = o + t * d
    dist = np.linalg.norm(np.asarray(V, dtype=np.float64)[corners] - hit, axis=1)
    return int(corners[int(np.argmin(dist))])
