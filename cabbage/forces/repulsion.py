"""Growth-driving repulsion of Cabbage-Collision (SPEC section 2; the paper's section
"Enhancing Collision-Driven Growth").

With ``method = "collision"`` this force replaces the shell forces (stretch and bending) of
stage 4.  Every vertex ``i`` whose growth factor ``g_i`` is above ``threshold`` carries a
sphere of radius ``L0``; every other vertex ``j`` closer than ``L0`` -- its edge neighbours and
the vertices beyond its one-ring alike -- pushes it away::

    d = v_i - v_j,   f_i += k (L0 - |d|) d / |d|      for every j != i with |d| < L0.

(The paper writes ``(|d| - L0)``, which would attract; repulsion is meant, SPEC section 2.)
The force acts on the vertices above the threshold only; a vertex at or below it feels
nothing but pushes the ones above it (the paper's "only compute collision forces for vertices
with high-enough growth factors").  A coincident pair (``d = 0``) has no direction and adds
nothing.  Everything is in units of ``L0``, normally 1.

Reaching beyond the one-ring is what buckles the sheet: a split puts new vertices at about
``L0 / 2`` from their neighbours, so in a growing region every vertex is pushed by a dozen or
more vertices within ``L0``; on the rim and wherever the spacing is uneven these pushes do not
cancel, the region spreads, its edges split again, and the excess area leaves the plane.

**One spatial hash per step.**  The neighbour search uses the uniform hash of
:mod:`cabbage.collision.spatial_hash` with cells of side ``L0`` (a query visits at most 27
cells).  :func:`add_repulsion_forces` returns the hash it built, and the step hands it to the
corrective collision (stage 7), which queries it at the positions of stage 7 with its query
boxes widened by the largest displacement since the hash was built (see
``corrective_collision(grid=...)``), so the two share one broad phase.

Each vertex gathers its own force in the hash's fixed visiting order and writes only its own
row, so the parallel kernel gives the same result, bit for bit, on any number of threads.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from cabbage.collision.spatial_hash import SpatialHash, build_hash, column_runs, query_cells
from cabbage.errors import MeshError, ParameterError
from cabbage.forces.stretch import _force_buffer, _nonnegative, _positions

__all__ = ["RepulsionForces", "add_repulsion_forces", "repulsion_forces"]

#: Cell side of the step's shared hash over the repulsion radius ``L0``.
CELL_PER_RADIUS = 1.0


class RepulsionForces(NamedTuple):
    """Repulsion forces and what they came from."""

    forces: np.ndarray  # (n, 3) float64: f_i = sum_j k (L0 - |d|) unit(d), d = v_i - v_j
    active: np.ndarray  # (n,) bool: g_i > threshold (the vertices that feel the force)
    n_pairs: int  # ordered pairs (i, j), i active, with 0 < |v_i - v_j| < L0
    grid: SpatialHash | None  # the hash of V the search used (None when nothing was searched)


@njit(cache=True, parallel=True)
def _repulsion_kernel(k, radius, active, cell, origin, strides, mask, start, order, ijk, Ps,
                      out, count):  # fmt: skip
    # pragma: no cover - compiled
    # k, radius: stiffness and sphere radius (L0); active: (n,) bool by vertex; cell .. Ps: the
    # fields of a SpatialHash of the positions (Ps in slot order).  Adds into out (n, 3) the
    # force of every vertex closer than radius on each active vertex, writes count (n,) the
    # number of such vertices.  Queries run in slot order (neighbouring queries read the same
    # cells); query i writes only row i.
    n = order.shape[0]
    r2 = radius * radius
    inv = 1.0 / cell
    for s_i in prange(n):
        i = order[s_i]
        if not active[i]:
            count[i] = 0
            continue
        xi = Ps[s_i, 0]
        yi = Ps[s_i, 1]
        zi = Ps[s_i, 2]
        ilo, ihi, jlo, jhi, klo, khi = query_cells(xi, yi, zi, radius, origin, inv)
        fx = 0.0
        fy = 0.0
        fz = 0.0
        c = 0
        for ci in range(ilo, ihi + 1):
            for cj in range(jlo, jhi + 1):
                a0, a1, b0, b1 = column_runs(ci, cj, klo, khi, strides, mask, start)
                for part in range(2):
                    lo = a0 if part == 0 else b0
                    hi = a1 if part == 0 else b1
                    for t in range(lo, hi):
                        dx = xi - Ps[t, 0]
                        dy = yi - Ps[t, 1]
                        dz = zi - Ps[t, 2]
                        d2 = dx * dx + dy * dy + dz * dz
                        if d2 >= r2 or d2 == 0.0:  # out of reach, or itself / coincident
                            continue
                        # accept a point only from its own cell's column (bucket collisions
                        # of the hashed layout would report it twice)
                        ck = ijk[t, 2]
                        if ijk[t, 0] != ci or ijk[t, 1] != cj or ck < klo or ck > khi:
                            continue
                        d = math.sqrt(d2)
                        w = k * (radius - d) / d
                        fx += w * dx
                        fy += w * dy
                        fz += w * dz
                        c += 1
        out[i, 0] += fx
        out[i, 1] += fy
        out[i, 2] += fz
        count[i] = c


def _growth_factors(g: np.ndarray, n: int) -> np.ndarray:
    g = np.ascontiguousarray(g, dtype=np.float64)
    if g.shape != (n,):
        raise ParameterError(f"growth factors g must have shape ({n},), got {g.shape}")
    return g


def add_repulsion_forces(
    V: np.ndarray,
    g: np.ndarray,
    k: float,
    threshold: float,
    out: np.ndarray,
    L0: float = 1.0,
    grid: SpatialHash | None = None,
) -> RepulsionForces:
    """Add the growth-driving repulsion into ``out``; see the module docstring.

    Parameters
    ----------
    V : (n, 3) float64
        Vertex positions, units of ``L0``; finite.
    g : (n,) float64
        Growth factors; vertex ``i`` feels the force when ``g[i] > threshold``.
    k : float
        Stiffness, >= 0 (SPEC: 2); ``k = 0`` evaluates nothing.
    threshold : float
        Growth-factor threshold, >= 0 (SPEC: as low as 0.1).
    out : (n, 3) float64, C-contiguous
        Force accumulator; the forces are added to what it holds.
    L0 : float
        Sphere radius (the rest edge length, 1 in simulation units), > 0.
    grid : SpatialHash, optional
        A hash of exactly ``V`` (any cell size); built with cells of side ``L0`` when omitted
        and some vertex is active.

    Returns
    -------
    RepulsionForces
        ``forces`` is the repulsion alone (``out`` holds it added to what was there);
        ``grid`` the hash the search used, for the corrective collision to reuse (None when
        no vertex is active or ``k = 0``: nothing was searched).

    Raises
    ------
    MeshError
        On positions that are not an (n, 3) array of finite numbers.
    ParameterError
        On a negative or non-finite ``k``, ``threshold`` or ``L0``, or ``g`` / ``out`` of the
        wrong shape.
    """
    V = _positions(V)
    n = V.shape[0]
    if n and not np.isfinite(V).all():
        raise MeshError("V contains NaN or infinite coordinates")
    g = _growth_factors(g, n)
    out = _force_buffer(out, n)
    k = _nonnegative(k, "repulsion stiffness k")
    threshold = _nonnegative(threshold, "growth threshold")
    L0 = float(L0)
    if not (math.isfinite(L0) and L0 > 0.0):
        raise ParameterError(f"L0 must be a finite number > 0, got {L0}")
    active = g > threshold
    forces = np.zeros((n, 3))
    if k == 0.0 or not active.any():
        return RepulsionForces(forces, active, 0, None)
    if grid is None:
        grid = build_hash(V, CELL_PER_RADIUS * L0)
    elif grid.order.shape[0] != n:
        raise MeshError(f"spatial hash holds {grid.order.shape[0]} points, expected {n}")
    count = np.zeros(n, dtype=np.int64)
    _repulsion_kernel(k, L0, active, grid.cell, grid.origin, grid.strides, np.int64(grid.mask),
                      grid.start, grid.order, grid.ijk, grid.P, forces, count)
    out += forces
    return RepulsionForces(forces, active, int(count.sum()), grid)


def repulsion_forces(
    V: np.ndarray, g: np.ndarray, k: float = 2.0, threshold: float = 0.1, L0: float = 1.0,
    grid: SpatialHash | None = None,
) -> RepulsionForces:
    """The growth-driving repulsion alone (a new force array); see :func:`add_repulsion_forces`."""
    V = _positions(V)
    return add_repulsion_forces(V, g, k, threshold, np.zeros((V.shape[0], 3)), L0, grid)
