"""Screen picking: which vertex did a click land on, which vertices lie in a box?

viser reports a click on a scene node as a world-space ray (origin and direction) and nothing
else, so the app intersects that ray with the triangles it is showing and takes the corner of
the hit triangle nearest to the hit point.

The intersection is the Möller–Trumbore test ("Fast, minimum storage ray/triangle
intersection", 1997): solve ``o + t d = (1 - u - v) a + u b + v c`` for ``(t, u, v)`` by
Cramer's rule with scalar triple products.  It is two-sided (an open surface is clicked from
either side) and keeps the nearest hit in front of the origin.  Brute force over all faces takes
a few milliseconds for the 200k faces of a 100k-vertex mesh, which is all a click needs.

**Brush.**  :func:`brush_vertices` widens a click to the vertices within a radius of the hit
vertex that the surface connects to it inside that ball (a fold passing close by is not taken).

**Box.**  viser reports a box selection as a screen rectangle and the tab's camera.
:func:`box_select` projects the vertices with that camera (OpenCV convention: +z forward, +y
down, vertical field of view), keeps those inside the rectangle, and of those the ones on the
visible side: a depth buffer of the triangles over the rectangle (each pixel the nearest
surface, depth interpolated perspective-correctly as 1/z) tells whether something nearer hides
a vertex by more than a tolerance.  :func:`box_select_reference` answers the same by casting a
ray to every vertex, for the tests.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numba import njit

__all__ = [
    "Camera",
    "box_select",
    "box_select_reference",
    "brush_vertices",
    "nearest_vertex_to_ray",
    "pick_vertex",
    "ray_mesh_hit",
]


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


# ---------------------------------------------------------------------------- brush


def brush_vertices(V: np.ndarray, F: np.ndarray, centre: int, radius: float) -> np.ndarray:
    """The vertices within ``radius`` of vertex ``centre`` that edges inside that ball connect
    to it (flood fill), ``centre`` included.

    Parameters
    ----------
    V : (n, 3) float array
    F : (m, 3) int array
    centre : int
    radius : float
        In the unit of ``V``; 0 gives ``[centre]``.

    Returns
    -------
    (k,) int64 array of vertex indices, ascending.
    """
    V = np.asarray(V, dtype=np.float64)
    if radius <= 0:
        return np.array([centre], dtype=np.int64)
    inside = np.linalg.norm(V - V[centre], axis=1) <= radius
    F = np.asarray(F, dtype=np.int64)
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    E = E[inside[E[:, 0]] & inside[E[:, 1]]]
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(V)
    g = coo_matrix((np.ones(len(E)), (E[:, 0], E[:, 1])), shape=(n, n))
    _, label = connected_components(g, directed=False)
    return np.flatnonzero(inside & (label == label[centre])).astype(np.int64)


# ---------------------------------------------------------------------------- box selection


@dataclasses.dataclass(frozen=True)
class Camera:
    """A pinhole camera as a viser tab reports it.

    Attributes
    ----------
    position : (3,) float
        World position.
    wxyz : (4,) float
        Rotation camera -> world as a unit quaternion; the camera looks along its +z axis,
        +x right, +y down (OpenCV).
    fov : float
        Vertical field of view, radians.
    aspect : float
        Width / height of the image.
    """

    position: tuple[float, float, float]
    wxyz: tuple[float, float, float, float]
    fov: float
    aspect: float

    @classmethod
    def of(cls, handle) -> Camera:
        """From a viser ``CameraHandle`` (``client.camera``)."""
        return cls(tuple(map(float, handle.position)), tuple(map(float, handle.wxyz)),
                   float(handle.fov), float(handle.aspect))

    def rotation(self) -> np.ndarray:
        """The 3 x 3 camera -> world rotation matrix."""
        w, x, y, z = np.asarray(self.wxyz, dtype=np.float64) / np.linalg.norm(self.wxyz)
        return np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ])

    def project(self, V: np.ndarray) -> np.ndarray:
        """Screen coordinates of world points: ``(x, y, z)`` with ``x, y`` in [0, 1] from the
        upper-left corner across the image (OpenCV image coordinates, as viser reports boxes)
        and ``z`` the depth along the view direction (<= 0: behind the camera)."""
        P = (np.asarray(V, dtype=np.float64) - np.asarray(self.position)) @ self.rotation()
        z = P[:, 2]
        t = np.tan(0.5 * self.fov)
        with np.errstate(divide="ignore", invalid="ignore"):
            x = 0.5 + P[:, 0] / (z * 2.0 * t * self.aspect)
            y = 0.5 + P[:, 1] / (z * 2.0 * t)
        return np.stack([x, y, z], axis=1)

    def ray(self, x: float, y: float) -> tuple[np.ndarray, np.ndarray]:
        """The world ray through screen point ``(x, y)`` (coordinates as in :meth:`project`)."""
        t = np.tan(0.5 * self.fov)
        d = np.array([(x - 0.5) * 2.0 * t * self.aspect, (y - 0.5) * 2.0 * t, 1.0])
        d = self.rotation() @ d
        return np.asarray(self.position, dtype=np.float64), d / np.linalg.norm(d)


@njit(cache=True)
def _depth_buffer(S, F, x0, y0, w, h, near, depth):  # pragma: no cover - compiled
    # S: (n, 3) pixel x, pixel y, camera depth z.  depth: (h, w) float64 filled with inf,
    # covering pixels [x0, x0 + w) x [y0, y0 + h).  Every triangle entirely in front of `near`
    # is rasterised over the window (pixel centres, both windings), keeping the nearest depth;
    # 1/z is linear in screen space, so it is interpolated and inverted.
    for f in range(F.shape[0]):
        a = F[f, 0]
        b = F[f, 1]
        c = F[f, 2]
        za = S[a, 2]
        zb = S[b, 2]
        zc = S[c, 2]
        if za <= near or zb <= near or zc <= near:
            continue
        ax = S[a, 0]
        ay = S[a, 1]
        bx = S[b, 0]
        by = S[b, 1]
        cx = S[c, 0]
        cy = S[c, 1]
        area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        if area == 0.0:
            continue
        lo_x = max(int(np.floor(min(ax, bx, cx) - 0.5)), x0)
        hi_x = min(int(np.ceil(max(ax, bx, cx) - 0.5)), x0 + w - 1)
        lo_y = max(int(np.floor(min(ay, by, cy) - 0.5)), y0)
        hi_y = min(int(np.ceil(max(ay, by, cy) - 0.5)), y0 + h - 1)
        if lo_x > hi_x or lo_y > hi_y:
            continue
        inv = 1.0 / area
        ia = 1.0 / za
        ib = 1.0 / zb
        ic = 1.0 / zc
        for py in range(lo_y, hi_y + 1):
            qy = py + 0.5
            for px in range(lo_x, hi_x + 1):
                qx = px + 0.5
                wa = ((bx - qx) * (cy - qy) - (by - qy) * (cx - qx)) * inv
                wb = ((cx - qx) * (ay - qy) - (cy - qy) * (ax - qx)) * inv
                wc = 1.0 - wa - wb
                if wa < 0.0 or wb < 0.0 or wc < 0.0:
                    continue
                z = 1.0 / (wa * ia + wb * ib + wc * ic)
                if z < depth[py - y0, px - x0]:
                    depth[py - y0, px - x0] = z
    return depth


def _box_candidates(V, camera, box_min, box_max):
    S = camera.project(V)
    x0, y0 = float(min(box_min[0], box_max[0])), float(min(box_min[1], box_max[1]))
    x1, y1 = float(max(box_min[0], box_max[0])), float(max(box_min[1], box_max[1]))
    inside = (S[:, 2] > 0) & (S[:, 0] >= x0) & (S[:, 0] <= x1) & (S[:, 1] >= y0) & (
        S[:, 1] <= y1)
    return S, inside, (x0, y0, x1, y1)


def box_select(
    V: np.ndarray, F: np.ndarray, camera: Camera, box_min: tuple[float, float],
    box_max: tuple[float, float], image_height: int = 720, tolerance: float = 0.0,
) -> np.ndarray:
    """The vertices inside a screen box that are not hidden by the surface.

    Parameters
    ----------
    V : (n, 3) float array
    F : (m, 3) int array
    camera : Camera
    box_min, box_max : (2,) float
        Opposite corners of the box in [0, 1] image coordinates (viser's ``screen_min`` /
        ``screen_max``).
    image_height : int
        Pixels of the depth buffer over the image height (the tab's canvas height; capped at
        2048); the width follows from the aspect ratio.
    tolerance : float
        A vertex counts as visible when no surface lies nearer than its depth minus this
        (unit of ``V``); default half the mean edge length.

    Returns
    -------
    (k,) int64 array of vertex indices, ascending.
    """
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    if len(V) == 0:
        return np.zeros(0, dtype=np.int64)
    if tolerance <= 0.0:
        e = V[F[:, 0]] - V[F[:, 1]]
        tolerance = 0.5 * float(np.sqrt((e * e).sum(axis=1)).mean()) if len(F) else 0.0
    S, inside, (x0, y0, x1, y1) = _box_candidates(V, camera, box_min, box_max)
    if not inside.any():
        return np.zeros(0, dtype=np.int64)
    H = int(min(max(image_height, 16), 2048))
    W = max(int(round(H * camera.aspect)), 16)
    P = S.copy()
    P[:, 0] *= W
    P[:, 1] *= H
    px0, py0 = max(int(np.floor(x0 * W)) - 1, 0), max(int(np.floor(y0 * H)) - 1, 0)
    px1, py1 = min(int(np.ceil(x1 * W)) + 1, W), min(int(np.ceil(y1 * H)) + 1, H)
    w, h = max(px1 - px0, 1), max(py1 - py0, 1)
    depth = np.full((h, w), np.inf)
    near = 1e-9 * max(float(np.abs(S[:, 2]).max()), 1.0)
    _depth_buffer(P, F, np.int64(px0), np.int64(py0), np.int64(w), np.int64(h), near, depth)
    idx = np.flatnonzero(inside)
    ix = np.clip(np.floor(P[idx, 0]).astype(np.int64) - px0, 0, w - 1)
    iy = np.clip(np.floor(P[idx, 1]).astype(np.int64) - py0, 0, h - 1)
    visible = S[idx, 2] <= depth[iy, ix] + tolerance
    return idx[visible]


def box_select_reference(
    V: np.ndarray, F: np.ndarray, camera: Camera, box_min: tuple[float, float],
    box_max: tuple[float, float], tolerance: float = 0.0,
) -> np.ndarray:
    """:func:`box_select` by brute force: a ray from the camera to each vertex inside the box;
    the vertex is visible when the first surface the ray meets is less than ``tolerance``
    nearer than the vertex."""
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    if tolerance <= 0.0:
        e = V[F[:, 0]] - V[F[:, 1]]
        tolerance = 0.5 * float(np.sqrt((e * e).sum(axis=1)).mean())
    S, inside, _ = _box_candidates(V, camera, box_min, box_max)
    o = np.asarray(camera.position, dtype=np.float64)
    d_axis = camera.rotation()[:, 2]
    out = []
    for i in np.flatnonzero(inside):
        d = V[i] - o
        dist = float(np.linalg.norm(d))
        face, t, _, _ = ray_mesh_hit(V, F, o, d)
        # compare along the view axis, as the depth buffer does
        cos = float(d @ d_axis) / dist
        if face < 0 or t * cos >= dist * cos - tolerance:
            out.append(i)
    return np.asarray(out, dtype=np.int64)
