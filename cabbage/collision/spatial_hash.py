"""Uniform spatial hash: the broad phase of every proximity query in Cabbage.

Space is cut into cubes of side ``cell``.  A point ``x`` lies in the integer cell
``(i, j, k) = floor((x - origin) / cell)``.  Cells map to buckets by the linear rule
``bucket = (i * s0 + j * s1 + k) & mask`` and the points are counting-sorted by bucket, so the
structure is a handful of flat arrays.  Two layouts share that rule:

* **dense** (the bounding box has at most ``DENSE_CELLS_PER_POINT`` cells per point, the usual
  case for a surface): ``s0, s1`` are the strides of the box's cells in lexicographic order, one
  bucket per cell, no collisions, and neighbouring cells sit near each other in memory;
* **hashed** (a sparse box, e.g. two parts far apart): ``s0, s1`` are large primes and the table
  has ``2**b >= 2 n`` buckets; different cells may share a bucket.

Either way the cells ``k = klo .. khi`` of one column ``(i, j)`` lie in consecutive buckets, so
a query reads one contiguous run of slots per column of its bounding box (``column_runs``).
Every slot keeps the integer cell of its point and a query accepts a point only from its own
cell's column, so no point is reported twice and a bucket collision costs a comparison, not a
wrong answer.

A ball query of radius ``r`` visits the cells that meet the ball's bounding box: at most
``2**3`` when ``r <= cell / 2`` (``cell = 2 r``, the default of ``pairs_within`` and
``neighbour_lists``), at most ``3**3`` when ``r <= cell`` (what the collision narrow phase uses,
see ``CELL_PER_REACH`` there), more for larger ``r`` (still correct).

Layout (``SpatialHash``; "slot" = position in the sorted order):

* ``cell``    float -- cell side, in the units of the points.
* ``origin``  (3,) float64 -- the lower corner of the bounding box of the points.
* ``strides`` (2,) int64 -- ``s0, s1`` above.
* ``mask``    int -- ``n_buckets - 1`` (``n_buckets`` a power of two).
* ``start``   (n_buckets + 1,) int64 -- bucket ``b`` holds the slots ``start[b]:start[b + 1]``.
* ``order``   (n,) int64 -- the point id in each slot; stable, ids ascend inside a bucket.
* ``ijk``     (n, 3) int64 -- the integer cell of each slot.
* ``P``       (n, 3) float64 -- the position of each slot (``points[order]``), so the inner
  loop of a query reads memory in order.

Everything is deterministic: the same points and ``cell`` give the same arrays, and every query
visits candidates in the same order.  The kernels are serial and only read the hash, so a
caller may run one query per point inside its own ``prange``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from cabbage.errors import MeshError, ParameterError

__all__ = [
    "SpatialHash",
    "build_hash",
    "cell_bucket",
    "moved_hash",
    "neighbourhood_max",
    "slots_of",
    "query_ball",
    "neighbour_lists",
    "pairs_within",
]

# Large primes of the classic 3D spatial-hash function (Teschner et al. 2003).
_H1 = 73856093
_H2 = 19349663

#: A bounding box with at most this many cells per point is stored densely (no hashing).
DENSE_CELLS_PER_POINT = 4


class SpatialHash(NamedTuple):
    """A uniform grid over a point set, hashed and counting-sorted (see the module docstring)."""

    cell: float
    origin: np.ndarray  # (3,) float64
    strides: np.ndarray  # (2,) int64: bucket = (i * strides[0] + j * strides[1] + k) & mask
    mask: int
    start: np.ndarray  # (n_buckets + 1,) int64
    order: np.ndarray  # (n,) int64 point id of each slot
    ijk: np.ndarray  # (n, 3) int64 integer cell of each slot
    P: np.ndarray  # (n, 3) float64 position of each slot (P[order])

    @property
    def dense(self) -> bool:
        """True for the dense layout (one bucket per cell of the bounding box)."""
        return int(self.strides[0]) != _H1


@njit(cache=True, inline="always")
def cell_bucket(ci, cj, ck, strides, mask):  # pragma: no cover - compiled
    """Bucket of integer cell ``(ci, cj, ck)`` in a table of ``mask + 1`` buckets.

    Linear in ``ck``, so the cells ``klo .. khi`` of a column sit in consecutive buckets (one
    contiguous run of slots, unless it wraps around the table).
    """
    return (ci * strides[0] + cj * strides[1] + ck) & mask


@njit(cache=True, inline="always")
def column_runs(ci, cj, klo, khi, strides, mask, start):  # pragma: no cover - compiled
    """Slot ranges ``[a0, a1)`` and ``[b0, b1)`` holding the cells ``(ci, cj, klo .. khi)``.

    The second range is empty unless the run of buckets wraps around the end of the table.
    The ranges may also hold points of other cells (bucket collisions): filter on ``ijk``.
    """
    if khi - klo >= mask:  # the run covers the whole table
        return start[0], start[mask + 1], 0, 0
    lo = cell_bucket(ci, cj, klo, strides, mask)
    hi = lo + (khi - klo)  # last bucket of the run, before wrapping
    if hi <= mask:
        return start[lo], start[hi + 1], 0, 0
    return start[lo], start[mask + 1], start[0], start[hi - mask]


@njit(cache=True)
def _extent(P, lo, hi):  # pragma: no cover - compiled
    # P: (n, 3), n >= 1.  Writes the bounding box into lo, hi (3,); returns False on a
    # non-finite coordinate (NaN fails every comparison, so it is tested explicitly).
    for c in range(3):
        lo[c] = P[0, c]
        hi[c] = P[0, c]
    for i in range(P.shape[0]):
        for c in range(3):
            x = P[i, c]
            if not math.isfinite(x):
                return False
            if x < lo[c]:
                lo[c] = x
            if x > hi[c]:
                hi[c] = x
    return True


@njit(cache=True)
def _build(
    P, cell, origin, strides, mask, start, order, ijk, Ps, bucket
):  # pragma: no cover - compiled
    # P: (n, 3) float64; origin: (3,); start: (mask + 2,) int64 zeroed; order: (n,) int64;
    # ijk, Ps: (n, 3) slot-ordered outputs; bucket: (n,) int64 workspace.
    # Counting sort of the points by bucket (stable: ids ascend inside a bucket).
    n = P.shape[0]
    inv = 1.0 / cell
    for i in range(n):
        ci = np.int64(math.floor((P[i, 0] - origin[0]) * inv))
        cj = np.int64(math.floor((P[i, 1] - origin[1]) * inv))
        ck = np.int64(math.floor((P[i, 2] - origin[2]) * inv))
        b = cell_bucket(ci, cj, ck, strides, mask)
        bucket[i] = b
        start[b + 1] += 1
    for b in range(mask + 1):
        start[b + 1] += start[b]
    # scatter with start[b] as the fill pointer of bucket b, then shift it back
    for i in range(n):
        b = bucket[i]
        order[start[b]] = i
        start[b] += 1
    for b in range(mask, -1, -1):
        start[b + 1] = start[b]
    start[0] = 0
    # gather the slot-ordered copies (sequential writes)
    for t in range(n):
        i = order[t]
        for c in range(3):
            x = P[i, c]
            Ps[t, c] = x
            ijk[t, c] = np.int64(math.floor((x - origin[c]) * inv))


def build_hash(P: np.ndarray, cell: float) -> SpatialHash:
    """Hash the points ``P`` into a uniform grid of cubes of side ``cell``.

    Parameters
    ----------
    P : (n, 3) float64 array
        Points (any units; in the simulation, units of ``L0``).  Must be finite.  The hash keeps
        its own slot-ordered copy, so it describes ``P`` as it was when built.
    cell : float
        Cell side, same units as ``P``, > 0.  A ball query of radius ``r`` visits at most 8
        cells when ``r <= cell / 2`` and at most 27 when ``r <= cell``.

    Returns
    -------
    SpatialHash
        The grid arrays (see the module docstring): dense when the bounding box has at most
        ``DENSE_CELLS_PER_POINT * max(n, 16)`` cells, hashed otherwise; ``n_buckets`` is the
        smallest power of two (at least 16) that is at least the number of cells (dense) or
        ``2 n`` (hashed).

    Raises
    ------
    MeshError
        If ``P`` is not an (n, 3) array of finite numbers.
    ParameterError
        If ``cell`` is not a finite positive number, or so small that cell indices overflow.
    """
    P = np.ascontiguousarray(P, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise MeshError(f"points must be an (n, 3) array, got shape {P.shape}")
    cell = float(cell)
    if not (math.isfinite(cell) and cell > 0.0):
        raise ParameterError(f"spatial hash cell size must be a finite number > 0, got {cell}")
    n = P.shape[0]
    origin = np.zeros(3)
    top = np.zeros(3)
    if n and not _extent(P, origin, top):
        raise MeshError("points contain NaN or infinite coordinates")
    dims = np.floor((top - origin) / cell).astype(np.int64) + 1  # cells per axis
    if float(dims.max()) > 2.0**30:
        raise ParameterError(
            f"spatial hash cell size {cell} is too small for a point set of extent "
            f"{float((top - origin).max())}"
        )
    n_cells = float(dims[0]) * float(dims[1]) * float(dims[2])
    if n_cells <= DENSE_CELLS_PER_POINT * max(n, 16):
        # dense: the bounding box's cells in lexicographic order, one bucket each
        strides = np.array([dims[1] * dims[2], dims[2]], dtype=np.int64)
        need = int(n_cells)
    else:
        strides = np.array([_H1, _H2], dtype=np.int64)
        need = 2 * n
    n_buckets = 16
    while n_buckets < need:
        n_buckets *= 2
    mask = n_buckets - 1
    start = np.zeros(n_buckets + 1, dtype=np.int64)
    order = np.empty(n, dtype=np.int64)
    ijk = np.empty((n, 3), dtype=np.int64)
    Ps = np.empty((n, 3))
    if n:
        bucket = np.empty(n, dtype=np.int64)
        _build(P, cell, origin, strides, np.int64(mask), start, order, ijk, Ps, bucket)
    return SpatialHash(cell, origin, strides, mask, start, order, ijk, Ps)


#: :func:`moved_hash` keeps a hash while no point moved further than this many cells.
MOVED_MAX_CELLS = 0.5


def moved_hash(grid: SpatialHash, P: np.ndarray,
               max_cells: float = MOVED_MAX_CELLS) -> tuple[SpatialHash | None, float]:
    """A hash of points that have moved since it was built, without hashing them again.

    ``P`` holds the same points, in the same order, at new positions.  Returns
    ``(hash, motion)``: the buckets, ``order`` and cells ``ijk`` of ``grid`` with the
    slot-ordered positions replaced by ``P[order]``, and ``motion``, the largest distance a
    point moved.  A query for the points within ``r`` of ``q`` must then read the cells that
    meet the box of half-width ``r + motion`` (each point is filed under the cell of its old
    position, at most ``motion`` from where it is now) and measure distances on the new
    positions; filtering on ``ijk`` still reports every point once.  When the motion exceeds
    ``max_cells`` cells the widened queries would cost more than a new hash:
    ``(None, motion)``, and the caller hashes ``P`` afresh.

    Raises
    ------
    MeshError
        When ``P`` does not hold as many points as the hash.
    """
    P = np.ascontiguousarray(P, dtype=np.float64)
    n = grid.order.shape[0]
    if P.shape != (n, 3):
        raise MeshError(f"spatial hash holds {n} points, got positions of shape {P.shape}")
    Ps = P[grid.order]
    motion = float(np.sqrt(((Ps - grid.P) ** 2).sum(axis=1)).max(initial=0.0))
    if not motion <= max_cells * grid.cell:  # NaN too
        return None, motion
    return grid._replace(P=Ps), motion


@njit(cache=True, inline="always")
def query_cells(x, y, z, r, origin, inv):  # pragma: no cover - compiled
    """The cell index ranges ``ilo, ihi, jlo, jhi, klo, khi`` of the box of half-width ``r``
    around ``(x, y, z)`` (``inv``: one over the cell size)."""
    return (np.int64(math.floor((x - r - origin[0]) * inv)),
            np.int64(math.floor((x + r - origin[0]) * inv)),
            np.int64(math.floor((y - r - origin[1]) * inv)),
            np.int64(math.floor((y + r - origin[1]) * inv)),
            np.int64(math.floor((z - r - origin[2]) * inv)),
            np.int64(math.floor((z + r - origin[2]) * inv)))


@njit(cache=True)
def query_ball(q, r, cell, origin, strides, mask, start, order, ijk, Ps, out):  # pragma: no cover
    """Hashed points strictly within distance ``r`` of ``q``; a compiled kernel.

    Visits the cells that meet the bounding box of the ball: at most ``2**3`` when
    ``r <= cell / 2`` (the fastest setting), at most ``3**3`` when ``r <= cell``.

    Parameters
    ----------
    q : (3,) float64 -- the query point (finite; it may lie outside the hashed points' box).
    r : float -- radius (same units as the points), > 0.
    cell, origin, strides, mask, start, order, ijk, Ps -- the fields of a ``SpatialHash``
        (``Ps`` is its ``P``).
    out : (cap,) int64 -- receives the ids of the points found, in visiting order.

    Returns
    -------
    int
        The number of points found.  If it exceeds ``cap`` only the first ``cap`` are written;
        call again with a larger ``out``.
    """
    inv = 1.0 / cell
    ilo, ihi, jlo, jhi, klo, khi = query_cells(q[0], q[1], q[2], r, origin, inv)
    r2 = r * r
    cnt = 0
    cap = out.shape[0]
    for ci in range(ilo, ihi + 1):
        for cj in range(jlo, jhi + 1):
            a0, a1, b0, b1 = column_runs(ci, cj, klo, khi, strides, mask, start)
            for part in range(2):
                lo = a0 if part == 0 else b0
                hi = a1 if part == 0 else b1
                for t in range(lo, hi):
                    dx = Ps[t, 0] - q[0]
                    dy = Ps[t, 1] - q[1]
                    dz = Ps[t, 2] - q[2]
                    if dx * dx + dy * dy + dz * dz >= r2:
                        continue
                    # a point this close lies in the query box; accept it only from its own
                    # cell's column (a bucket collision would report it twice)
                    ck = ijk[t, 2]
                    if ijk[t, 0] != ci or ijk[t, 1] != cj or ck < klo or ck > khi:
                        continue
                    if cnt < cap:
                        out[cnt] = order[t]
                    cnt += 1
    return cnt


@njit(cache=True)
def _within_pass(P, r, cell, origin, strides, mask, start, order, ijk, Ps, ptr, out, fill):
    # pragma: no cover - compiled
    # P: (n, 3) query points.  First pass (fill=False): ptr[i + 1] = number of hashed points
    # within r of P[i].  Second pass (fill=True): write them into out[ptr[i]:ptr[i + 1]].
    n = P.shape[0]
    empty = np.empty(0, dtype=np.int64)
    for i in range(n):
        if fill:
            seg = out[ptr[i] : ptr[i + 1]]
            query_ball(P[i], r, cell, origin, strides, mask, start, order, ijk, Ps, seg)
        else:
            c = query_ball(P[i], r, cell, origin, strides, mask, start, order, ijk, Ps, empty)
            ptr[i + 1] = c


def neighbour_lists(
    P: np.ndarray, r: float, grid: SpatialHash | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """All points within distance ``r`` of each point, as CSR lists.

    Parameters
    ----------
    P : (n, 3) float64 array
        Points.
    r : float
        Radius (same units as ``P``), > 0; pairs at distance exactly ``r`` are excluded.
    grid : SpatialHash, optional
        The hash of exactly these points (any cell size); built with ``cell = 2 r`` if omitted.

    Returns
    -------
    nptr : (n + 1,) int64
    nidx : (nptr[n],) int64
        The neighbours of ``i`` (excluding ``i``) are ``nidx[nptr[i]:nptr[i + 1]]``, in the
        hash's deterministic visiting order (not sorted).
    """
    r = float(r)
    if not (math.isfinite(r) and r > 0.0):
        raise ParameterError(f"query radius must be a finite number > 0, got {r}")
    if grid is None:
        grid = build_hash(P, 2.0 * r)
    P = np.ascontiguousarray(P, dtype=np.float64)
    n = P.shape[0]
    if grid.order.shape[0] != n:
        raise MeshError(f"spatial hash holds {grid.order.shape[0]} points, expected {n}")
    args = (grid.cell, grid.origin, grid.strides, np.int64(grid.mask), grid.start, grid.order,
            grid.ijk, grid.P)  # fmt: skip
    ptr = np.zeros(n + 1, dtype=np.int64)
    _within_pass(P, r, *args, ptr, np.empty(0, dtype=np.int64), False)
    np.cumsum(ptr, out=ptr)
    found = np.empty(ptr[n], dtype=np.int64)
    _within_pass(P, r, *args, ptr, found, True)
    # every point finds itself (distance 0); drop it
    src = np.repeat(np.arange(n, dtype=np.int64), np.diff(ptr))
    keep = found != src
    nptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(src[keep], minlength=n), out=nptr[1:])
    return nptr, found[keep]


def pairs_within(P: np.ndarray, r: float, grid: SpatialHash | None = None) -> np.ndarray:
    """Unordered pairs of points closer than ``r``.

    Parameters
    ----------
    P : (n, 3) float64 array
        Points.
    r : float
        Radius (same units as ``P``), > 0.
    grid : SpatialHash, optional
        The hash of exactly these points (any cell size); built with ``cell = 2 r`` if omitted.

    Returns
    -------
    (k, 2) int64 array
        Pairs ``(i, j)`` with ``i < j`` and ``|P[j] - P[i]| < r``, sorted lexicographically.
    """
    nptr, nidx = neighbour_lists(P, r, grid)
    n = nptr.shape[0] - 1
    src = np.repeat(np.arange(n, dtype=np.int64), np.diff(nptr))
    keep = src < nidx
    pairs = np.stack([src[keep], nidx[keep]], axis=1)
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


@njit(cache=True, parallel=True)
def _neighbourhood_max(values, order, ijk, strides, mask, start, slots, out):
    # pragma: no cover - compiled
    # values: (n,) by point id; slots: the slots to answer for; out: (len(slots),).  Bucket
    # maxima first (a bucket shared by two cells only makes the answer larger), then for each
    # slot the largest over the buckets of its cell and the 26 cells around it.
    nb = start.shape[0] - 1
    bmax = np.full(nb, -np.inf)
    for b in prange(nb):
        m = -np.inf
        for t in range(start[b], start[b + 1]):
            m = max(m, values[order[t]])
        bmax[b] = m
    for r in prange(slots.shape[0]):
        t = slots[r]
        m = -np.inf
        for di in range(-1, 2):
            for dj in range(-1, 2):
                for dk in range(-1, 2):
                    b = cell_bucket(ijk[t, 0] + di, ijk[t, 1] + dj, ijk[t, 2] + dk, strides, mask)
                    m = max(m, bmax[b])
        out[r] = m


def slots_of(grid: SpatialHash) -> np.ndarray:
    """(n,) int64: the slot of each point id (the inverse of ``grid.order``)."""
    slot = np.empty(grid.order.shape[0], dtype=np.int64)
    slot[grid.order] = np.arange(grid.order.shape[0])
    return slot


def neighbourhood_max(grid: SpatialHash, values: np.ndarray,
                      points: np.ndarray | None = None,
                      slot: np.ndarray | None = None) -> np.ndarray:
    """For each hashed point (or each of ``points``, ids), at least the largest of ``values``
    (one per point) over the points in its cell and the 26 cells around it -- so over every
    point closer than ``grid.cell``.  ``slot``: :func:`slots_of` ``(grid)``, when at hand."""
    values = np.ascontiguousarray(values, dtype=np.float64)
    if slot is None:
        slot = slots_of(grid)
    slots = slot if points is None else slot[np.asarray(points, dtype=np.int64)]
    out = np.empty(slots.shape[0])
    _neighbourhood_max(values, grid.order, grid.ijk, grid.strides, np.int64(grid.mask),
                       grid.start, slots, out)
    return out
