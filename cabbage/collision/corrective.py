"""Corrective collision (SPEC section 1, stage 7; the paper's section "Preventing
Self-Intersection", equations (10)-(11)).

Runs after every position update of a step, in units of ``L0``.  Each vertex ``i`` carries an
ellipsoid with its axis along the vertex normal ``n_i``: normal radius ``rn = rn_factor * L0``
and tangent radius ``rt_i = rt_factor * median(lengths of the edges at i)``.  Only vertices
that share no edge interact.  For ``d = v_j - v_i``::

    dn = (d . n_i) n_i,   dt = d - dn,
    p_ij = |dn|^2 / max(rn_i, rn_j)^2 + |dt|^2 / max(rt_i, rt_j)^2,          (eq. 10)
    f_i += -k (1 - p_ij) d / |d|      for every j with p_ij < 1.             (eq. 11)

``p_ij`` uses the normal of ``i`` only, so ``p_ij != p_ji`` when ``n_i`` and ``n_j`` are not
parallel: each pair force is central (along ``d``) and repulsive, and the two are equal and
opposite exactly when ``p_ij == p_ji`` (parallel sheets, whatever their edge lengths, thanks
to the max of the radii).  Momentum is therefore not conserved in general.  The sign of a
normal never matters (``dn`` is quadratic in ``n_i``), so the orientation-agnostic normals of
``cabbage.mesh.adjacency.vertex_normals`` serve the Möbius band as they are.  A collision
*event* joins ``i`` and ``j`` when ``p_ij < 1`` or ``p_ji < 1``; a vertex in at least one event
is *colliding*.

**Rim spheres** (``rim_spheres``, on in the simulation): a boundary vertex gets the normal
radius ``max(rn, rt_i)``, a sphere rather than a thin ellipsoid.  Eq. 10 already takes
``max(rn_i, rn_j)``, so this only sets per-vertex radii.  It handles SPEC's rim-flap pitfall
("the first place where ... collision breaks"): two flaps that meet edge-on have vertices 0.3 to
0.6 ``L0`` apart, outside each other's 0.25 ``L0`` ellipsoids, and their edges pass through each
other's faces.  On 60 punctured tori grown to 3,000 vertices 2 had a crossing with rim spheres
against 9 without; disks, annuli and Möbius bands were unchanged (none crossed, same quality).

Response, in this order (the paper's text after eq. 11):

1. **Force smoothing.**  ``g_i = (1 - b) f_i + b mean_{j in N(i)} f_j`` with
   ``b = force_smoothing`` (default 0.5; Jacobi: every ``g`` is built from the raw ``f``), so a
   lone vertex's push is shared with its one-ring instead of moving it alone.
2. **Apply as a displacement.**  ``v_i <- v_i + g_i``, not scaled by ``dt``: corrective
   collision is a position correction after the step's integration and its reach per pass is
   set by ``k`` in ``L0`` units (SPEC's ``dt`` pitfall relies on this: with a larger ``dt`` the
   other stages move vertices further than one correction undoes).  The displacement of one
   vertex is capped at ``max_displacement`` (default ``rn``, the clearance the colliders aim
   for): a vertex caught between several layers sums many forces of size up to ``k``, and
   uncapped at ``k = 1`` two sheets 0.1 apart are thrown about 0.6 ``L0`` apart in one pass.
   For two such sheets the cap is not reached at ``k <= 0.3`` (``tests/test_collision.py``).
3. **Neighbour smoothing.**  A vertex in no event but with a colliding neighbour moves its
   collision displacement ``u = v_after_2 - v_before`` a fraction ``neighbour_smoothing``
   (default 0.5) toward the mean displacement of its one-ring (an umbrella step on the
   displacement field).  Colliding vertices are not smoothed, so smoothing does not undo the
   separation; their uncolliding neighbours follow them, so no spike is left behind.
   Smoothing the displacement rather than the position leaves the shape alone where the
   collision moved nothing: an umbrella step on positions shrinks the rim and rounds corners
   on every pass in which a neighbour collides (on two staggered sheets, edges at a corner of
   the top sheet fell to half their length in 25 passes), which is stage 6's business.

Broad phase: the uniform spatial hash of ``cabbage.collision.spatial_hash``.  ``p_ij < 1``
implies ``|d| < max(rn, rt_i, rt_j) <= reach = max(rn, max_i rt_i)`` (the condition is linear
in ``|dn|^2`` and ``|dt|^2``), so each vertex scans the cells that meet the box of half-width
``reach`` around it; with the cell side ``reach`` that is at most 3 x 3 columns of 3 cells.

Everything is deterministic: each vertex gathers its own force in the hash's fixed visiting
order and writes only its own row, so the parallel kernels give the same result on any number
of threads.  Queries run in the hash's slot order (neighbouring queries read the same cells)
and the one-ring test is done only for the few candidates inside an ellipsoid.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from cabbage.collision.spatial_hash import (
    SpatialHash,
    build_hash,
    column_runs,
    moved_hash,
    query_cells,
)
from cabbage.errors import MeshError, ParameterError
from cabbage.mesh.adjacency import vertex_normals

__all__ = [
    "SHELL_MAX",
    "SHELL_RN_PER_THICKNESS",
    "CollisionForces",
    "CollisionResult",
    "collision_forces",
    "corrective_collision",
    "rim_normal_radii",
    "shell_normal_radius",
    "tangent_radii",
]

#: With ``Params.shell_thickness`` set to T, the normal radius is at least
#: ``SHELL_RN_PER_THICKNESS * T / L0`` (SPEC section 4): sheets held that far apart leave room
#: for a centred shell of thickness T, for the sag of the patches between the vertices, and for
#: folds wide enough (radius about half the normal radius) to take the thickness.
SHELL_RN_PER_THICKNESS = 2.5
#: The thickest shell the growth can make room for, in L0: grown disks, annuli and Möbius
#: bands converted at their shell_thickness up to this (docs/cad.md); beyond it the tight curls
#: of the rims, which the collision does not hold open, limit the thickness.
SHELL_MAX = 0.12


def shell_normal_radius(rn_factor: float, shell_thickness: float | None, L0: float) -> float:
    """The normal radius factor the collision uses: ``rn_factor``, raised for a shell.

    Parameters
    ----------
    rn_factor : float
        ``Params.rn_factor`` (units of L0).
    shell_thickness : float or None
        ``Params.shell_thickness`` in the mesh's own length unit (None: off).
    L0 : float
        The rest edge length in that unit (``Simulation.L0``).

    Raises
    ------
    ParameterError
        If the shell is thicker than ``SHELL_MAX`` L0.
    """
    if shell_thickness is None:
        return float(rn_factor)
    if float(shell_thickness) > SHELL_MAX * float(L0) * (1.0 + 1e-12):
        raise ParameterError(
            f"shell_thickness {shell_thickness:g} is too thick for this mesh: at most "
            f"{SHELL_MAX * L0:.4g} ({SHELL_MAX:g} of its initial mean edge length {L0:.4g}); "
            "start from a mesh with longer edges (larger, or coarser)"
        )
    return max(float(rn_factor), SHELL_RN_PER_THICKNESS * float(shell_thickness) / float(L0))


#: Hash cell side over the largest interaction radius.  A query box of half-width ``reach``
#: then meets at most 3 cells per axis.  On a grown 100k-vertex disk 1 scans 56 candidates per
#: vertex against 167 for 2 and is about 1.4 times faster (the narrow phase costs more per
#: candidate than a column costs to visit); 0.5 is slower again (hashed layout, 25 columns).
CELL_PER_REACH = 1.0
#: Non-neighbours recorded per vertex for the crossing guard; a fuller row makes the guard
#: search again from that vertex.
RECORD_ROOM = 24


class CollisionResult(NamedTuple):
    """Outcome of one corrective-collision pass."""

    V_new: np.ndarray  # (n, 3) float64, units of L0
    n_colliding_vertices: int  # vertices in at least one collision event
    n_pairs: int  # unordered non-adjacent pairs {i, j} with p_ij < 1 or p_ji < 1
    #: with ``record``: (n, RECORD_ROOM) the first non-neighbours of each vertex closer than
    #: its recording radius, and (n,) their number (more than the room: the row is partial)
    recorded: np.ndarray | None = None
    n_recorded: np.ndarray | None = None


class CollisionForces(NamedTuple):
    """Raw (unsmoothed) collision forces and the events behind them."""

    forces: np.ndarray  # (n, 3) float64: f_i = sum_j -k (1 - p_ij) unit(v_j - v_i)
    events: np.ndarray  # (n,) int64: number of j with p_ij < 1 or p_ji < 1
    n_pairs: int  # unordered pairs {i, j} with p_ij < 1 or p_ji < 1


# ----------------------------------------------------------------------------------------------
# kernels


#: Vertices per parallel task of ``_tangent_radii`` (each task sorts in its own buffer).
_RADII_CHUNK = 2048


@njit(cache=True, parallel=True)
def _tangent_radii(V, ptr, idx, rt_factor, fallback, width, out):  # pragma: no cover - compiled
    # V: (n, 3); ptr: (n + 1,), idx: (2 e,) one-ring CSR; width: the largest valence;
    # out: (n,) receives rt_factor * median of incident edge lengths (the mean of the two middle
    # values for an even count, as numpy.median), or ``fallback`` for an isolated vertex.
    n = V.shape[0]
    n_chunks = (n + _RADII_CHUNK - 1) // _RADII_CHUNK
    for chunk in prange(n_chunks):
        buf = np.empty(max(width, 1))
        for i in range(chunk * _RADII_CHUNK, min(n, (chunk + 1) * _RADII_CHUNK)):
            c = ptr[i + 1] - ptr[i]
            if c == 0:
                out[i] = fallback
                continue
            for t in range(c):  # squared lengths, insertion-sorted (valences are small)
                j = idx[ptr[i] + t]
                dx = V[j, 0] - V[i, 0]
                dy = V[j, 1] - V[i, 1]
                dz = V[j, 2] - V[i, 2]
                x = dx * dx + dy * dy + dz * dz
                s = t
                while s > 0 and buf[s - 1] > x:
                    buf[s] = buf[s - 1]
                    s -= 1
                buf[s] = x
            h = c // 2
            if c % 2 == 1:
                med = math.sqrt(buf[h])
            else:
                med = 0.5 * (math.sqrt(buf[h - 1]) + math.sqrt(buf[h]))
            out[i] = rt_factor * med


@njit(cache=True, parallel=True)
def _forces(rt, rn, k, ptr, idx, reach, cell, origin, strides, mask, start, order, ijk, Ps, Ns,
            f, events, up, half, cover, slack, rec, nrec, motion):  # fmt: skip
    # pragma: no cover - compiled
    # rt, rn: (n,) tangent and normal radii (vertex order); k: stiffness; ptr, idx: one-ring
    # CSR.  reach >= max(max rn, max rt) bounds every interaction distance.  cell .. Ps: the fields
    # of a SpatialHash of the positions; Ns: (n, 3) unit normals in the hash's slot order.
    # Writes f (n, 3) raw forces (eq. 11), events (n,) and up (n,) = events with j > i.
    # Also records, for the crossing guard, the non-neighbours j > i of i closer than
    # max(half[i] + cover[j], half[j] + cover[i]) + slack into rec[i, :] (the first
    # rec.shape[1] of them) and their number into nrec[i]; with rec.shape[1] == 0 nothing is
    # recorded and the scan is the collision's alone.
    # Queries run in slot order, so consecutive ones read the same cells (cache-friendly); the
    # query of vertex i writes only row i and visits its candidates in the hash's fixed order,
    # so the result is the same, bit for bit, whatever the number of threads.
    # motion (Cabbage-Collision): the largest distance a point moved since the hash was built
    # (0: the hash is of these positions).  ijk and the buckets hold the cells at build time,
    # Ps the current positions; every query's cell range is widened by motion.
    n = order.shape[0]
    reach2 = reach * reach
    inv = 1.0 / cell
    room = rec.shape[1]
    hmax = 0.0
    cmax = 0.0
    if room > 0:
        for t in range(half.shape[0]):
            hmax = max(hmax, half[t])
            cmax = max(cmax, cover[t])
    for s_i in prange(n):
        i = order[s_i]
        xi = Ps[s_i, 0]
        yi = Ps[s_i, 1]
        zi = Ps[s_i, 2]
        rr = 0.0
        hi_ = 0.0
        ci_ = 0.0
        if room > 0:
            hi_ = half[i]
            ci_ = cover[i]
            rr = max(hi_ + cmax, hmax + ci_) + slack
        rr2 = rr * rr
        box = max(reach, rr)
        box2 = box * box
        box += motion  # cells of a hash built before the points moved (Cabbage-Collision)
        nr = 0
        ilo, ihi, jlo, jhi, klo, khi = query_cells(xi, yi, zi, box, origin, inv)
        nxi = Ns[s_i, 0]
        nyi = Ns[s_i, 1]
        nzi = Ns[s_i, 2]
        rti = rt[i]
        rni = rn[i]
        r0 = ptr[i]
        r1 = ptr[i + 1]
        fx = 0.0
        fy = 0.0
        fz = 0.0
        ev = 0
        ev_up = 0
        for ci in range(ilo, ihi + 1):
            for cj in range(jlo, jhi + 1):
                a0, a1, b0, b1 = column_runs(ci, cj, klo, khi, strides, mask, start)
                for part in range(2):
                    lo = a0 if part == 0 else b0
                    hi = a1 if part == 0 else b1
                    for t in range(lo, hi):
                        dx = Ps[t, 0] - xi
                        dy = Ps[t, 1] - yi
                        dz = Ps[t, 2] - zi
                        d2 = dx * dx + dy * dy + dz * dz
                        if d2 >= box2:  # the common case: keep this branch predictable
                            continue
                        # a point this close lies in the query box; accept it only from its
                        # own cell's column (bucket collisions would report it twice)
                        ck = ijk[t, 2]
                        if ijk[t, 0] != ci or ijk[t, 1] != cj or ck < klo or ck > khi:
                            continue
                        if t == s_i:
                            continue
                        j = order[t]
                        known = False  # whether the one-ring test below ran already
                        adjacent = False
                        if d2 < rr2 and j > i:
                            rij = max(hi_ + cover[j], half[j] + ci_) + slack
                            if d2 <= rij * rij:
                                known = True
                                for s in range(r0, r1):
                                    if idx[s] == j:
                                        adjacent = True
                                        break
                                if not adjacent:
                                    if nr < room:
                                        rec[i, nr] = j
                                    nr += 1
                        if d2 >= reach2:
                            continue
                        Rt = max(rti, rt[j])
                        inv_rt2 = 1.0 / (Rt * Rt)
                        Rn = max(rni, rn[j])
                        inv_rn2 = 1.0 / (Rn * Rn)
                        a = dx * nxi + dy * nyi + dz * nzi  # |dn| with the normal of i
                        a2 = a * a
                        p_ij = a2 * inv_rn2 + (d2 - a2) * inv_rt2
                        c = dx * Ns[t, 0] + dy * Ns[t, 1] + dz * Ns[t, 2]  # normal of j
                        c2 = c * c
                        p_ji = c2 * inv_rn2 + (d2 - c2) * inv_rt2
                        if p_ij >= 1.0 and p_ji >= 1.0:
                            continue
                        # only now (few candidates get here) rule out the neighbours of i
                        if not known:
                            for s in range(r0, r1):
                                if idx[s] == j:
                                    adjacent = True
                                    break
                        if adjacent:
                            continue
                        ev += 1
                        if j > i:
                            ev_up += 1
                        if p_ij < 1.0 and d2 > 0.0:
                            w = k * (1.0 - p_ij) / math.sqrt(d2)
                            fx -= w * dx
                            fy -= w * dy
                            fz -= w * dz
        f[i, 0] = fx
        f[i, 1] = fy
        f[i, 2] = fz
        events[i] = ev
        up[i] = ev_up
        nrec[i] = nr


@njit(cache=True, parallel=True)
def _apply_smoothed_forces(V, f, ptr, idx, beta, cap, out):  # pragma: no cover - compiled
    # out_i = V_i + clamp(g_i, cap), g_i = (1 - beta) f_i + beta * mean_{N(i)} f_j.
    n = V.shape[0]
    cap2 = cap * cap
    for i in prange(n):
        gx = f[i, 0]
        gy = f[i, 1]
        gz = f[i, 2]
        c = ptr[i + 1] - ptr[i]
        if c > 0:
            mx = 0.0
            my = 0.0
            mz = 0.0
            for s in range(ptr[i], ptr[i + 1]):
                j = idx[s]
                mx += f[j, 0]
                my += f[j, 1]
                mz += f[j, 2]
            gx = (1.0 - beta) * gx + beta * mx / c
            gy = (1.0 - beta) * gy + beta * my / c
            gz = (1.0 - beta) * gz + beta * mz / c
        g2 = gx * gx + gy * gy + gz * gz
        if g2 > cap2:
            sc = cap / math.sqrt(g2)
            gx *= sc
            gy *= sc
            gz *= sc
        out[i, 0] = V[i, 0] + gx
        out[i, 1] = V[i, 1] + gy
        out[i, 2] = V[i, 2] + gz


@njit(cache=True, parallel=True)
def _smooth_neighbours(V, V1, events, ptr, idx, gamma, out):  # pragma: no cover - compiled
    # V, V1: (n, 3) positions before and after the collision displacement; events: (n,).
    # Every vertex with events == 0 that has a neighbour with events > 0 moves its displacement
    # u = V1 - V a fraction gamma toward the mean displacement of its one-ring (Jacobi: reads
    # V, V1, writes out, which the caller initialises to V1).  Returns the number moved.
    n = V.shape[0]
    moved = 0
    for v in prange(n):
        if events[v] > 0:
            continue
        near = False
        for s in range(ptr[v], ptr[v + 1]):
            if events[idx[s]] > 0:
                near = True
                break
        if not near:
            continue
        c = ptr[v + 1] - ptr[v]
        for a in range(3):
            m = 0.0
            for s in range(ptr[v], ptr[v + 1]):
                w = idx[s]
                m += V1[w, a] - V[w, a]
            u = V1[v, a] - V[v, a]
            out[v, a] = V[v, a] + (u + gamma * (m / c - u))
        moved += 1
    return moved


# ----------------------------------------------------------------------------------------------
# launchers


def _as_index(a: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(a)
    if a.dtype.kind not in "iu":
        raise MeshError(f"{name} must be an integer array, got dtype {a.dtype}")
    return np.ascontiguousarray(a, dtype=np.int64)


def _check_positions(V: np.ndarray) -> np.ndarray:
    V = np.ascontiguousarray(V, dtype=np.float64)
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshError(f"V must be an (n, 3) array of positions, got shape {V.shape}")
    if not np.isfinite(V).all():
        raise MeshError("V contains NaN or infinite coordinates")
    return V


def _check_one_ring(ptr: np.ndarray, idx: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    ptr = _as_index(ptr, "ptr")
    idx = _as_index(idx, "idx")
    if ptr.shape != (n + 1,) or ptr[0] != 0 or ptr[-1] != idx.shape[0]:
        raise MeshError(
            f"one-ring CSR does not match {n} vertices: ptr must have shape ({n + 1},), start at "
            f"0 and end at len(idx) = {idx.shape[0]} (use cabbage.mesh.adjacency.csr_one_ring)"
        )
    if idx.size and (idx.min() < 0 or idx.max() >= n):
        raise MeshError(f"one-ring idx holds vertex ids outside [0, {n})")
    return ptr, idx


def _max_valence(ptr: np.ndarray) -> int:
    """The largest vertex valence of a one-ring CSR (the sort width of ``_tangent_radii``)."""
    return max(int(np.diff(ptr).max(initial=0)), 1)


def _normal_radii(rn: float | np.ndarray, n: int) -> np.ndarray:
    """``rn`` as (n,) float64 normal radii: a number for every vertex, or one per vertex."""
    if np.ndim(rn) == 0:
        return np.full(n, _check_positive(float(rn), "rn"))
    out = np.ascontiguousarray(rn, dtype=np.float64)
    if out.shape != (n,) or (n and not (np.isfinite(out).all() and out.min() > 0.0)):
        raise ParameterError(f"rn must be a number > 0 or {n} finite normal radii > 0")
    return out


def rim_normal_radii(rn: float, rt: np.ndarray, ptr: np.ndarray, fptr: np.ndarray) -> np.ndarray:
    """Normal radii with rim spheres: ``max(rn, rt_i)`` on boundary vertices, ``rn`` elsewhere.

    A boundary vertex has edges on one side only, so its normal says little about where a rim
    flap can be met from: two flaps that meet edge-on pass between the thin ellipsoids
    (``rn = 0.25 L0`` against vertex spacings of 0.3 to 0.6 ``L0`` at the rim).  A sphere of
    radius ``rt_i`` holds them apart.  A vertex is on the boundary when it has more incident
    edges than faces (``ptr``: one-ring CSR, ``fptr``: vertex-face CSR).
    """
    out = np.full(rt.shape[0], float(rn))
    rim = np.diff(ptr) > np.diff(fptr)
    out[rim] = np.maximum(out[rim], rt[rim])
    return out


def _check_positive(value: float, name: str) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ParameterError(f"{name} must be a finite number > 0, got {value}")
    return value


def tangent_radii(
    V: np.ndarray, ptr: np.ndarray, idx: np.ndarray, rt_factor: float = 0.9, L0: float = 1.0
) -> np.ndarray:
    """Tangent radii of the vertex ellipsoids.

    Parameters
    ----------
    V : (n, 3) float64 array
        Positions, units of ``L0``.
    ptr, idx : (n + 1,), (2 e,) int64 arrays
        One-ring CSR from ``cabbage.mesh.adjacency.csr_one_ring``.
    rt_factor : float
        Scale of the median incident edge length, > 0 (SPEC: 0.9).
    L0 : float
        Rest edge length (1 in simulation units); an isolated vertex gets ``rt_factor * L0``.

    Returns
    -------
    (n,) float64 array
        ``rt_i = rt_factor * median(|v_j - v_i|, j in N(i))``, units of ``L0``.
    """
    V = _check_positions(V)
    ptr, idx = _check_one_ring(ptr, idx, V.shape[0])
    rt_factor = _check_positive(rt_factor, "rt_factor")
    L0 = _check_positive(L0, "L0")
    out = np.empty(V.shape[0])
    _tangent_radii(V, ptr, idx, rt_factor, rt_factor * L0, _max_valence(ptr), out)
    return out


def collision_forces(
    V: np.ndarray,
    normals: np.ndarray,
    ptr: np.ndarray,
    idx: np.ndarray,
    rn: float | np.ndarray,
    rt: np.ndarray,
    k: float,
    grid: SpatialHash | None = None,
) -> CollisionForces:
    """Raw corrective-collision forces (eq. 11), before any smoothing.

    Parameters
    ----------
    V : (n, 3) float64 array
        Positions, units of ``L0``.
    normals : (n, 3) float64 array
        Unit vertex normals (their sign is irrelevant).
    ptr, idx : (n + 1,), (2 e,) int64 arrays
        One-ring CSR; vertices that share an edge never interact.
    rn : float or (n,) float64 array
        Normal radius of every ellipsoid, or one per vertex, units of ``L0``, > 0 (eq. 10 uses
        ``max(rn_i, rn_j)``).
    rt : (n,) float64 array
        Tangent radii, units of ``L0``, > 0 (see ``tangent_radii``).
    k : float
        Stiffness, > 0; a force has magnitude at most ``k`` (units of ``L0``).
    grid : SpatialHash, optional
        A hash of exactly ``V`` (any cell size; the fastest is ``CELL_PER_REACH`` times
        ``max(rn.max(), rt.max())``, which is what is built when omitted).

    Returns
    -------
    CollisionForces
        ``forces`` (n, 3): ``f_i = sum_j -k (1 - p_ij) unit(v_j - v_i)`` over non-adjacent ``j``
        with ``p_ij < 1`` (a coincident pair, ``v_j == v_i``, counts as an event but adds no
        force: its direction is undefined); ``events`` (n,) the number of ``j`` with
        ``p_ij < 1`` or ``p_ji < 1``; ``n_pairs`` the number of such unordered pairs.
    """
    V = _check_positions(V)
    n = V.shape[0]
    N = np.ascontiguousarray(normals, dtype=np.float64)
    if N.shape != (n, 3):
        raise MeshError(f"normals must have shape ({n}, 3), got {N.shape}")
    if not np.isfinite(N).all():
        raise MeshError("normals contain NaN or infinite values")
    ptr, idx = _check_one_ring(ptr, idx, n)
    rn = _normal_radii(rn, n)
    k = _check_positive(k, "k")
    rt = np.ascontiguousarray(rt, dtype=np.float64)
    if rt.shape != (n,) or (n and not (np.isfinite(rt).all() and rt.min() > 0.0)):
        raise ParameterError(f"rt must be {n} finite tangent radii > 0")
    if grid is not None and grid.order.shape[0] != n:
        raise MeshError(f"spatial hash holds {grid.order.shape[0]} points, expected {n}")
    return _collision_forces(V, N, ptr, idx, rn, rt, k, grid)


_NO_RECORD = np.zeros((0, 0), dtype=np.int64)


def _collision_forces(V, N, ptr, idx, rn, rt, k, grid, half=None, cover=None, slack=0.0,
                      rec=_NO_RECORD, nrec=None, motion=0.0):
    """``collision_forces`` on validated arrays (and the crossing guard's recording)."""
    n = V.shape[0]
    f = np.zeros((n, 3))
    events = np.zeros(n, dtype=np.int64)
    if n == 0:
        return CollisionForces(f, events, 0)
    reach = max(float(rn.max()), float(rt.max()))
    if grid is None:
        grid = build_hash(V, CELL_PER_REACH * reach)
    up = np.zeros(n, dtype=np.int64)
    if half is None:
        half = cover = np.zeros(n)
        rec = np.zeros((n, 0), dtype=np.int64)
    if nrec is None:
        nrec = np.zeros(n, dtype=np.int64)
    _forces(
        rt, rn, k, ptr, idx, reach,
        grid.cell, grid.origin, grid.strides, np.int64(grid.mask), grid.start, grid.order,
        grid.ijk, grid.P, N[grid.order], f, events, up, half, cover, float(slack), rec, nrec,
        float(motion),
    )  # fmt: skip
    return CollisionForces(f, events, int(up.sum()))


def corrective_collision(
    V: np.ndarray,
    F: np.ndarray,
    E: np.ndarray,
    ptr: np.ndarray,
    idx: np.ndarray,
    fptr: np.ndarray,
    fidx: np.ndarray,
    rn_factor: float = 0.25,
    rt_factor: float = 0.9,
    k: float = 0.3,
    *,
    force_smoothing: float = 0.5,
    neighbour_smoothing: float = 0.5,
    max_displacement: float | None = None,
    normals: np.ndarray | None = None,
    L0: float = 1.0,
    rim_spheres: bool = False,
    record: tuple[np.ndarray, np.ndarray, float] | None = None,
    grid: SpatialHash | None = None,
) -> CollisionResult:
    """One corrective-collision pass (SPEC section 1, stage 7); see the module docstring.

    Parameters
    ----------
    V : (n, 3) float64 array
        Positions after all of the step's position updates, units of ``L0``.
    F : (m, 3) int64 array
        Faces (any orientation; a Möbius band is fine).
    E : (e, 2) int64 array
        Edges from ``cabbage.mesh.adjacency.edge_table``.
    ptr, idx : (n + 1,), (2 e,) int64 arrays
        One-ring CSR of ``E`` (``csr_one_ring``).
    fptr, fidx : (n + 1,), (3 m,) int64 arrays
        Vertex-face CSR of ``F`` (``csr_vertex_faces``).
    rn_factor : float
        Normal radius ``rn = rn_factor * L0``, > 0 (SPEC: 0.25).
    rt_factor : float
        Tangent radius ``rt_i = rt_factor * median incident edge length``, > 0 (SPEC: 0.9).
    k : float
        Collision stiffness in [0.1, 1] (units of ``L0`` per pass).  The default 0.3 parts two
        sheets 0.1 ``L0`` apart in one pass without reaching the displacement cap.
    force_smoothing : float
        Weight in [0, 1] of the one-ring mean force in the smoothed force (0 = no smoothing).
    neighbour_smoothing : float
        Fraction in [0, 1] by which an uncolliding neighbour of a colliding vertex moves its
        displacement toward the mean displacement of its one-ring (0 = off).
    max_displacement : float, optional
        Cap on one vertex's collision displacement, units of ``L0``, > 0; default ``rn``.
    normals : (n, 3) float64 array, optional
        Unit vertex normals of ``V``; computed with ``vertex_normals`` when omitted.
    L0 : float
        Rest edge length, 1 in simulation units.
    rim_spheres : bool
        Give boundary vertices spheres of radius ``max(rn, rt_i)`` instead of thin ellipsoids
        (``rim_normal_radii``); off by default here, on in the simulation (``Params``).
    record : tuple (half, cover, slack), optional
        For the crossing guard (:mod:`cabbage.collision.crossing`): the scan that finds the
        colliding pairs also records the pairs ``{i, j}`` of vertices that share no edge and lie
        within ``max(half_i + cover_j, half_j + cover_i) + slack`` of each other (``half``,
        ``cover``: (n,) float64, see ``crossing.pair_radii``), each pair once, at no change to
        the collision itself.
    grid : SpatialHash, optional
        A hash of the same ``n`` vertices at earlier positions (Cabbage-Collision builds one per
        step for its repulsion, ``cabbage.forces.repulsion``): the pass queries it at ``V``
        with every query's cell range widened by the largest distance a vertex moved since
        (``spatial_hash.moved_hash``) instead of hashing ``V`` again; after a move of more
        than half a cell ``V`` is hashed afresh.  Omitted: ``V`` is hashed here.

    Returns
    -------
    CollisionResult
        ``V_new`` (n, 3) float64, a new array (equal to ``V`` bit for bit when no pair
        collides), ``n_colliding_vertices`` and ``n_pairs``.

    Raises
    ------
    MeshError
        On arrays of the wrong shape or dtype, or indices out of range.
    ParameterError
        On a parameter outside its range.
    """
    V = _check_positions(V)
    n = V.shape[0]
    F = _as_index(F, "F")
    if F.ndim != 2 or F.shape[1] != 3:
        raise MeshError(f"F must be an (m, 3) array of vertex ids, got shape {F.shape}")
    if F.size and (F.min() < 0 or F.max() >= n):
        raise MeshError(f"F holds vertex ids outside [0, {n})")
    E = _as_index(E, "E")
    if E.ndim != 2 or E.shape[1] != 2:
        raise MeshError(f"E must be an (e, 2) array of vertex ids, got shape {E.shape}")
    ptr, idx = _check_one_ring(ptr, idx, n)
    if idx.shape[0] != 2 * E.shape[0]:
        raise MeshError(f"one-ring idx has {idx.shape[0]} entries, expected 2 * {E.shape[0]}")
    fptr = _as_index(fptr, "fptr")
    fidx = _as_index(fidx, "fidx")
    if fptr.shape != (n + 1,) or fptr[-1] != fidx.shape[0] or fidx.shape[0] != 3 * F.shape[0]:
        raise MeshError(
            "vertex-face CSR does not match F (use cabbage.mesh.adjacency.csr_vertex_faces)"
        )
    L0 = _check_positive(L0, "L0")
    rn = _check_positive(rn_factor, "rn_factor") * L0
    rt_factor = _check_positive(rt_factor, "rt_factor")
    k = float(k)
    if not 0.1 <= k <= 1.0:
        raise ParameterError(f"collision stiffness k must be in [0.1, 1], got {k}")
    beta = float(force_smoothing)
    if not 0.0 <= beta <= 1.0:
        raise ParameterError(f"force_smoothing must be in [0, 1], got {beta}")
    gamma = float(neighbour_smoothing)
    if not 0.0 <= gamma <= 1.0:
        raise ParameterError(f"neighbour_smoothing must be in [0, 1], got {gamma}")
    cap = rn if max_displacement is None else _check_positive(max_displacement, "max_displacement")

    if normals is None:
        N = vertex_normals(V, F, fptr, fidx)
    else:
        N = np.ascontiguousarray(normals, dtype=np.float64)
        if N.shape != (n, 3) or not np.isfinite(N).all():
            raise MeshError(f"normals must be a finite ({n}, 3) array, got shape {N.shape}")
    if n == 0:
        return CollisionResult(V.copy(), 0, 0)
    rt = np.empty(n)
    _tangent_radii(V, ptr, idx, rt_factor, rt_factor * L0, _max_valence(ptr), rt)

    rnv = rim_normal_radii(rn, rt, ptr, fptr) if rim_spheres else np.full(n, rn)
    # broad phase: hash with the largest interaction radius; narrow phase: eq. 10-11
    motion = 0.0
    if grid is not None:
        grid, motion = moved_hash(grid, V)
    if grid is None:
        grid = build_hash(V, CELL_PER_REACH * max(rn, float(rt.max())))
    if record is None:
        raw = _collision_forces(V, N, ptr, idx, rnv, rt, k, grid, motion=motion)
        rec = nrec = None
    else:
        half = np.ascontiguousarray(record[0], dtype=np.float64)
        cover = np.ascontiguousarray(record[1], dtype=np.float64)
        if half.shape != (n,) or cover.shape != (n,) or not (
                np.isfinite(half).all() and np.isfinite(cover).all()):
            raise MeshError(f"record needs {n} finite half and cover radii")
        rec = np.empty((n, RECORD_ROOM), dtype=np.int64)
        nrec = np.zeros(n, dtype=np.int64)
        raw = _collision_forces(V, N, ptr, idx, rnv, rt, k, grid, half, cover,
                                float(record[2]), rec, nrec, motion)
    if raw.n_pairs == 0:
        return CollisionResult(V.copy(), 0, 0, rec, nrec)

    # response: smoothed force as a displacement, then the uncolliding neighbours follow
    V1 = np.empty_like(V)
    _apply_smoothed_forces(V, raw.forces, ptr, idx, beta, cap, V1)
    if gamma > 0.0:
        V2 = V1.copy()
        _smooth_neighbours(V, V1, raw.events, ptr, idx, gamma, V2)
    else:
        V2 = V1
    return CollisionResult(V2, int(np.count_nonzero(raw.events)), raw.n_pairs, rec, nrec)
