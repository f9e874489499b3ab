"""Loop subdivision of an open triangle mesh (trimesh's masks, boundary rules kept) that never
makes the surface cross itself.

Loop's masks smooth: in a tight fold they pull the two sheets towards each other, and on a
grown form some of them pass through one another (the app's default form at 30,000 vertices
had 734 crossing faces after one round).  Midpoint subdivision -- the same new vertices and
faces, each new vertex on its edge -- leaves the surface exactly where it was, so it is free of
crossings when the input is.  Each round therefore checks the smoothed result exactly and, where
faces cross, gives the vertices there (and a ring around them, half way on the next ring) their
midpoint positions, growing the region until no face crosses; at worst the round is the
midpoint subdivision.
"""

from __future__ import annotations

import numpy as np

from cabbage.errors import ParameterError

#: Rounds of widening the midpoint region before the whole round falls back to midpoints.
UNCROSS_ROUNDS = 8


def loop_subdivide(V: np.ndarray, F: np.ndarray, levels: int) -> tuple[np.ndarray, np.ndarray]:
    """Apply ``levels`` rounds of Loop subdivision; see :func:`loop_subdivide_clean`."""
    Vs, Fs, _ = loop_subdivide_clean(V, F, levels)
    return Vs, Fs


def loop_subdivide_clean(
    V: np.ndarray, F: np.ndarray, levels: int
) -> tuple[np.ndarray, np.ndarray, int]:
    """Apply ``levels`` rounds of Loop subdivision, keeping a crossing-free input free of
    crossings.

    Each round splits every triangle into four and smooths positions with Loop's masks; boundary
    vertices follow the cubic B-spline boundary rule, so the rim stays a smooth curve near the
    input rim.  Where the smoothed round makes faces cross, the vertices there keep their
    midpoint-subdivision positions (module docstring).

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
    kept : int
        Vertices of the last round left at (or blended towards) their midpoint positions.
    """
    if not 0 <= int(levels) <= 3 or int(levels) != levels:
        raise ParameterError(f"subdivide must be an integer in [0, 3], got {levels}")
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    kept = 0
    for _ in range(int(levels)):
        V, F, kept = _one_round(V, F)
    return V, F, kept


def _one_round(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    from trimesh.remesh import subdivide, subdivide_loop

    from cabbage.cad.checks import self_intersecting_faces

    Vl, Fl = subdivide_loop(V, F, iterations=1)
    Fl = np.ascontiguousarray(Fl, dtype=np.int64)
    Vl = np.ascontiguousarray(Vl, dtype=np.float64)
    bad = self_intersecting_faces(Vl, Fl)
    if not bad.any():
        return Vl, Fl, 0
    Vm, Fm = subdivide(V, F)  # the midpoints, needed only where Loop crossed
    if not np.array_equal(Fl, Fm):  # trimesh builds both from the same edge table
        raise RuntimeError("Loop and midpoint subdivision disagree on the faces")
    Vm = np.ascontiguousarray(Vm, dtype=np.float64)
    n = Vl.shape[0]
    weight = np.zeros(n)  # 0: Loop's position, 1: the midpoint position
    region = np.zeros(n, dtype=bool)
    for _ in range(UNCROSS_ROUNDS):
        region[Fl[bad].ravel()] = True
        region = _grow(Fl, region)  # the crossing faces' vertices and one ring
        halo = _grow(Fl, region) & ~region
        weight = np.where(region, 1.0, np.where(halo, np.maximum(weight, 0.5), weight))
        W = Vl + weight[:, None] * (Vm - Vl)
        bad = self_intersecting_faces(W, Fl)
        if not bad.any():
            return W, Fl, int(np.count_nonzero(weight))
    return Vm, Fl, n


def _grow(F: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``mask`` and every vertex sharing a face with a vertex in it."""
    touch = mask[F].any(axis=1)
    out = mask.copy()
    out[F[touch].ravel()] = True
    return out
