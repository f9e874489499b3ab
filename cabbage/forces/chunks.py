"""Deterministic parallel accumulation of per-edge forces.

A force kernel that loops over edges adds into the rows of the edge's vertices (a scatter),
so two threads may not share one output array.  The edges are cut instead into ``N_CHUNKS``
fixed ranges; chunk 0 adds into the caller's array, every other chunk into its own zeroed
buffer, and the buffers are then added in chunk order.  The ranges and the order do not depend
on the number of threads, so the result is the same, bit for bit, on any machine with the same
floating-point arithmetic (and with ``NUMBA_NUM_THREADS=1``).
"""

from __future__ import annotations

from numba import njit, prange

#: Number of fixed edge ranges (a multiple of the usual 2 to 4 cores).
N_CHUNKS = 4


@njit(cache=True, inline="always")
def chunk_range(m, chunk, n_chunks):  # pragma: no cover - compiled
    """Edges ``[lo, hi)`` of ``chunk`` when ``m`` edges are cut into ``n_chunks`` ranges."""
    return m * chunk // n_chunks, m * (chunk + 1) // n_chunks


@njit(cache=True, parallel=True)
def add_chunks(out, bufs):  # pragma: no cover - compiled
    """``out += bufs[0] + bufs[1] + ...`` row by row, in chunk order."""
    n = out.shape[0]
    for v in prange(n):
        for d in range(3):
            s = out[v, d]
            for c in range(bufs.shape[0]):
                s += bufs[c, v, d]
            out[v, d] = s
