"""Loop subdivision of an open triangle mesh (trimesh's implementation, boundary rules kept)."""

from __future__ import annotations

import numpy as np

from cabbage.errors import ParameterError


def loop_subdivide(V: np.ndarray, F: np.ndarray, levels: int) -> tuple[np.ndarray, np.ndarray]:
    """Apply ``levels`` rounds of Loop subdivision.

    Each round splits every triangle into four and smooths positions with Loop's masks; boundary
    vertices follow the cubic B-spline boundary rule, so the rim stays a smooth curve near the
    input rim.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    levels : int
        Number of rounds, 0 to 3 (each multiplies the face count by 4).

    Returns
    -------
    V : (n', 3) float64
    F : (4**levels m, 3) int64
    """
    if not 0 <= int(levels) <= 3 or int(levels) != levels:
        raise ParameterError(f"subdivide must be an integer in [0, 3], got {levels}")
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    if levels == 0:
        return V, F
    from trimesh.remesh import subdivide_loop

    Vs, Fs = subdivide_loop(V, F, iterations=int(levels))
    return np.ascontiguousarray(Vs, dtype=np.float64), np.ascontiguousarray(Fs, dtype=np.int64)
