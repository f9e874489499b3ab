"""Geometric checks shared by the CAD stage: self-intersection of triangle meshes."""

from __future__ import annotations

import warnings

import numpy as np


def self_intersecting_faces(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(m,) bool: faces of the triangle mesh ``(V, F)`` that cross another face.

    Faces that share a vertex are not tested against each other.  Uses the project's exact
    kernel ``cabbage.intersect.self_intersecting_faces`` when it is installed, else MeshLab's
    self-intersection filter (pymeshlab).

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    """
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    try:
        from cabbage.intersect import self_intersecting_faces as exact
    except (ImportError, AttributeError):
        exact = None
    if exact is not None:
        try:
            return np.asarray(exact(V, F), dtype=bool)
        except Exception as exc:  # noqa: BLE001 - fall back, but say so
            warnings.warn(
                f"cabbage.intersect failed ({type(exc).__name__}); using pymeshlab instead",
                RuntimeWarning,
                stacklevel=2,
            )
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V, F.astype(np.int32)))
    ms.compute_selection_by_self_intersections_per_face()
    return np.asarray(ms.current_mesh().face_selection_array(), dtype=bool)


def triangulate_quads(
    Q: np.ndarray, V: np.ndarray | None = None, use02: np.ndarray | None = None
) -> np.ndarray:
    """Split quads ``Q`` (m, 4) int64 into triangles (2 m, 3) int64, keeping their winding.

    ``use02`` (m,) bool chooses the diagonal 0-2 (else 1-3) per quad; without it, with ``V``
    given, each quad is split along its shorter diagonal; otherwise along 0-2.  Triangles
    ``2 i`` and ``2 i + 1`` come from quad ``i``.
    """
    Q = np.asarray(Q, dtype=np.int64)
    if use02 is not None:
        use02 = np.asarray(use02, dtype=bool)
    elif V is None:
        use02 = np.ones(Q.shape[0], dtype=bool)
    else:
        d02 = np.linalg.norm(V[Q[:, 0]] - V[Q[:, 2]], axis=1)
        d13 = np.linalg.norm(V[Q[:, 1]] - V[Q[:, 3]], axis=1)
        use02 = d02 <= d13
    T = np.empty((2 * Q.shape[0], 3), dtype=np.int64)
    a = np.where(use02[:, None], Q[:, [0, 1, 2]], Q[:, [0, 1, 3]])
    b = np.where(use02[:, None], Q[:, [0, 2, 3]], Q[:, [1, 2, 3]])
    T[0::2] = a
    T[1::2] = b
    return T
