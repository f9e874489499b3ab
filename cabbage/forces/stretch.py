"""Stretching: every edge is a linear spring of rest length ``L0`` (SPEC section 1, stage 4).

Energy ``W = sum_edges 0.5 k (l - L0)^2`` with ``l = |v_j - v_i|``.  Its negative gradient puts
``F = k (l - L0) unit(v_j - v_i)`` on ``v_i`` and ``-F`` on ``v_j``: a stretched edge pulls its
ends together, a compressed one pushes them apart.  Everything is in units of ``L0``
(SPEC section 0), so ``L0`` is normally 1.

The ``_kernel`` functions are the compiled loops; the public functions check shapes and dtypes
once (O(1), indices are trusted to come from :mod:`cabbage.mesh.adjacency`) and call them.
The helpers ``_positions``, ``_edges`` and ``_force_buffer`` are shared with the other force
terms.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from cabbage.errors import MeshError, ParameterError
from cabbage.forces.chunks import N_CHUNKS, add_chunks, chunk_range


def _positions(V: np.ndarray) -> np.ndarray:
    """``V`` as a C-contiguous (n, 3) float64 array, or MeshError."""
    V = np.ascontiguousarray(V, dtype=np.float64)
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshError(f"positions V must have shape (n, 3), got {V.shape}")
    return V


def _edges(E: np.ndarray, name: str = "E") -> np.ndarray:
    """An (e, 2) index table as C-contiguous int64, or MeshError."""
    E = np.asarray(E)
    if E.ndim != 2 or E.shape[1] != 2:
        raise MeshError(f"{name} must have shape (e, 2), got {E.shape}")
    if E.size and not np.issubdtype(E.dtype, np.integer):
        raise MeshError(f"{name} must hold integer vertex indices, got dtype {E.dtype}")
    return np.ascontiguousarray(E, dtype=np.int64)


def _force_buffer(out: np.ndarray, n: int) -> np.ndarray:
    """Check that ``out`` is a writable C-contiguous (n, 3) float64 accumulator."""
    if not isinstance(out, np.ndarray) or out.dtype != np.float64:
        raise ParameterError("out must be a float64 numpy array of shape (n, 3)")
    if out.shape != (n, 3):
        raise ParameterError(f"out must have shape ({n}, 3) to match V, got {out.shape}")
    if not out.flags.c_contiguous or not out.flags.writeable:
        raise ParameterError("out must be C-contiguous and writeable")
    return out


def _nonnegative(value: float, name: str) -> float:
    value = float(value)
    if not np.isfinite(value) or value < 0.0:
        raise ParameterError(f"{name} must be a finite number >= 0, got {value}")
    return value


@njit(cache=True)
def _stretch_energy_kernel(V, E, L0, k):  # pragma: no cover - compiled
    # V: (n, 3) float64, E: (e, 2) int64, L0, k: float64 -> float64
    total = 0.0
    for i in range(E.shape[0]):
        a = E[i, 0]
        b = E[i, 1]
        dx = V[b, 0] - V[a, 0]
        dy = V[b, 1] - V[a, 1]
        dz = V[b, 2] - V[a, 2]
        s = np.sqrt(dx * dx + dy * dy + dz * dz) - L0
        total += 0.5 * k * s * s
    return total


@njit(cache=True, parallel=True)
def _stretch_forces_kernel(V, E, L0, k, out):  # pragma: no cover - compiled
    # V: (n, 3) float64, E: (e, 2) int64, L0, k: float64, out: (n, 3) float64 (accumulated).
    # Fixed edge chunks in parallel (cabbage.forces.chunks): chunk 0 into out, the rest into
    # buffers added in order afterwards.
    m = E.shape[0]
    bufs = np.zeros((N_CHUNKS - 1, V.shape[0], 3))
    for chunk in prange(N_CHUNKS):
        lo, hi = chunk_range(m, chunk, N_CHUNKS)
        if chunk == 0:
            _stretch_range(V, E, L0, k, lo, hi, out)
        else:
            _stretch_range(V, E, L0, k, lo, hi, bufs[chunk - 1])
    add_chunks(out, bufs)


@njit(cache=True)
def _stretch_range(V, E, L0, k, lo, hi, out):  # pragma: no cover - compiled
    # the stretch forces of edges lo .. hi - 1, added into out (n, 3)
    for i in range(lo, hi):
        a = E[i, 0]
        b = E[i, 1]
        dx = V[b, 0] - V[a, 0]
        dy = V[b, 1] - V[a, 1]
        dz = V[b, 2] - V[a, 2]
        length = np.sqrt(dx * dx + dy * dy + dz * dz)
        if length <= 0.0:
            continue  # coincident ends: no direction, the gradient is not defined
        c = k * (length - L0) / length
        out[a, 0] += c * dx
        out[a, 1] += c * dy
        out[a, 2] += c * dz
        out[b, 0] -= c * dx
        out[b, 1] -= c * dy
        out[b, 2] -= c * dz


def stretch_energy(V: np.ndarray, E: np.ndarray, L0: float, k: float) -> float:
    """Total spring energy ``sum 0.5 k (l - L0)^2`` over the edges.

    Parameters
    ----------
    V : (n, 3) float64
        Vertex positions, in units of L0.
    E : (e, 2) int64
        Edge endpoints (``edge_table(F, n).E``).
    L0 : float
        Rest edge length (1 in the simulation's units).
    k : float
        Spring stiffness (SPEC default 2), >= 0.

    Returns
    -------
    float
        Energy in units of stiffness times L0 squared.
    """
    V = _positions(V)
    E = _edges(E)
    return float(_stretch_energy_kernel(V, E, _nonnegative(L0, "L0"), _nonnegative(k, "stiffness")))


def add_stretch_forces(V: np.ndarray, E: np.ndarray, L0: float, k: float, out: np.ndarray) -> None:
    """Add the spring forces (minus the gradient of :func:`stretch_energy`) into ``out``.

    For each edge ``(i, j)``: ``F = k (l - L0) unit(v_j - v_i)`` is added to ``out[i]`` and
    ``-F`` to ``out[j]``.  Edges of length exactly zero contribute nothing.

    Parameters
    ----------
    V : (n, 3) float64
        Vertex positions, in units of L0.
    E : (e, 2) int64
        Edge endpoints.
    L0 : float
        Rest edge length.
    k : float
        Spring stiffness, >= 0.
    out : (n, 3) float64, C-contiguous
        Force accumulator; the forces are added to what it holds.
    """
    V = _positions(V)
    E = _edges(E)
    _stretch_forces_kernel(
        V, E, _nonnegative(L0, "L0"), _nonnegative(k, "stiffness"), _force_buffer(out, V.shape[0])
    )
