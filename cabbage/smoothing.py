"""Feature-aware smoothing (SPEC section 1, stage 6).

* Boundary vertices move a fraction ``coeff`` (about 0.05-0.1) of the way to the midpoint of
  their two boundary neighbours; the coefficient is small so that emerging ruffles survive.
* Interior vertices move a fraction ``alpha`` (0.75) of the way to the area-weighted average of
  ``phi(f)`` over their incident faces (ODT smoothing), where ``phi(f)`` is the circumcentre of
  ``f``, or its barycentre when ``f`` touches the boundary (any of its vertices is a boundary
  vertex), because there the circumcentre can lie outside the face.  This is what the paper's
  text describes; its equations (8)-(9) have the indicator the wrong way round (SPEC).

Both updates are Jacobi-style: every target is computed from the old positions ``V`` and
written into a separate array ``out``, so the result does not depend on vertex order.  The
kernels overwrite only the rows of the vertices they move and leave every other row of ``out``
as it was; start from ``out = V.copy()`` (which :func:`smooth` does).

Faces with a degenerate corner (sine of the angle at a corner below 1e-12, zero area included)
contribute nothing; an interior vertex whose faces are all degenerate stays put.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from cabbage.errors import MeshError, ParameterError

# Faces whose sine of the corner angle at the third vertex is below this are skipped.
_DEGENERATE_SINE = 1e-12


@njit(cache=True, parallel=True)
def _smooth_boundary_kernel(V, bnbr, coeff, mask, out):  # pragma: no cover - compiled
    # V: (n, 3) float64, bnbr: (n, 2) int64 (-1 off the boundary), coeff: float64,
    # mask: (n,) bool, out: (n, 3) float64, rows of moved vertices overwritten
    for v in prange(V.shape[0]):
        a = bnbr[v, 0]
        b = bnbr[v, 1]
        if a < 0 or b < 0 or not mask[v]:
            continue
        for k in range(3):
            mid = 0.5 * (V[a, k] + V[b, k])
            out[v, k] = V[v, k] + coeff * (mid - V[v, k])


@njit(cache=True, parallel=True)
def _face_centres(V, F, vb):  # pragma: no cover - compiled
    # -> W: (m,) face areas (0 for degenerate faces), C: (m, 3) area * phi(f)
    m = F.shape[0]
    W = np.zeros(m)
    C = np.zeros((m, 3))
    for f in prange(m):
        i = F[f, 0]
        j = F[f, 1]
        q = F[f, 2]
        # a = A - C, b = B - C with corners A = V[i], B = V[j], C = V[q]
        ax = V[i, 0] - V[q, 0]
        ay = V[i, 1] - V[q, 1]
        az = V[i, 2] - V[q, 2]
        bx = V[j, 0] - V[q, 0]
        by = V[j, 1] - V[q, 1]
        bz = V[j, 2] - V[q, 2]
        nx = ay * bz - az * by
        ny = az * bx - ax * bz
        nz = ax * by - ay * bx
        nsq = nx * nx + ny * ny + nz * nz
        asq = ax * ax + ay * ay + az * az
        bsq = bx * bx + by * by + bz * bz
        if nsq <= _DEGENERATE_SINE * _DEGENERATE_SINE * asq * bsq:
            continue
        area = 0.5 * np.sqrt(nsq)
        W[f] = area
        if vb[i] or vb[j] or vb[q]:
            for k in range(3):
                C[f, k] = area * (V[i, k] + V[j, k] + V[q, k]) / 3.0
        else:
            # circumcentre = C + ((|a|^2 b - |b|^2 a) x (a x b)) / (2 |a x b|^2)
            ux = asq * bx - bsq * ax
            uy = asq * by - bsq * ay
            uz = asq * bz - bsq * az
            s = area / (2.0 * nsq)
            C[f, 0] = area * V[q, 0] + s * (uy * nz - uz * ny)
            C[f, 1] = area * V[q, 1] + s * (uz * nx - ux * nz)
            C[f, 2] = area * V[q, 2] + s * (ux * ny - uy * nx)
    return W, C


@njit(cache=True, parallel=True)
def _smooth_odt_kernel(V, F, vb, fptr, fidx, alpha, mask, out):  # pragma: no cover - compiled
    # V: (n, 3) float64, F: (m, 3) int64, vb: (n,) bool boundary vertices, fptr: (n+1,) int64,
    # fidx: (3m,) int64 vertex-face CSR, alpha: float64, mask: (n,) bool,
    # out: (n, 3) float64, rows of moved vertices overwritten
    W, C = _face_centres(V, F, vb)
    for v in prange(V.shape[0]):
        if vb[v] or not mask[v]:
            continue
        wsum = 0.0
        cx = 0.0
        cy = 0.0
        cz = 0.0
        for t in range(fptr[v], fptr[v + 1]):
            f = fidx[t]
            wsum += W[f]
            cx += C[f, 0]
            cy += C[f, 1]
            cz += C[f, 2]
        if wsum <= 0.0:
            continue
        out[v, 0] = V[v, 0] + alpha * (cx / wsum - V[v, 0])
        out[v, 1] = V[v, 1] + alpha * (cy / wsum - V[v, 1])
        out[v, 2] = V[v, 2] + alpha * (cz / wsum - V[v, 2])


def _positions(V: np.ndarray) -> np.ndarray:
    V = np.ascontiguousarray(V, dtype=np.float64)
    if V.ndim != 2 or V.shape[1] != 3:
        raise MeshError(f"positions V must have shape (n, 3), got {V.shape}")
    return V


def _index_array(x: np.ndarray, shape: tuple[int, ...], name: str) -> np.ndarray:
    x = np.asarray(x)
    if x.ndim != len(shape) or any(s >= 0 and s != d for s, d in zip(shape, x.shape, strict=False)):
        want = "(" + ", ".join("k" if s < 0 else str(s) for s in shape) + ")"
        raise MeshError(f"{name} must have shape {want}, got {x.shape}")
    if x.size and not np.issubdtype(x.dtype, np.integer):
        raise MeshError(f"{name} must hold integer indices, got dtype {x.dtype}")
    return np.ascontiguousarray(x, dtype=np.int64)


def _flags(x: np.ndarray | None, n: int, name: str) -> np.ndarray:
    if x is None:
        return np.ones(n, dtype=np.bool_)
    x = np.asarray(x)
    if x.shape != (n,):
        raise ParameterError(f"{name} must have shape ({n},), got {x.shape}")
    return np.ascontiguousarray(x, dtype=np.bool_)


def _fraction(value: float, name: str) -> float:
    value = float(value)
    if not 0.0 <= value <= 1.0:
        raise ParameterError(f"{name} must be in [0, 1], got {value}")
    return value


def _target(out: np.ndarray, V: np.ndarray) -> np.ndarray:
    if not isinstance(out, np.ndarray) or out.dtype != np.float64 or out.shape != V.shape:
        raise ParameterError(f"out must be a float64 array of shape {V.shape}")
    if not out.flags.c_contiguous or not out.flags.writeable:
        raise ParameterError("out must be C-contiguous and writeable")
    if np.may_share_memory(out, V):
        raise ParameterError("out must not share memory with V (smoothing reads old positions)")
    return out


def smooth_boundary(
    V: np.ndarray,
    bnbr: np.ndarray,
    coeff: float,
    mask: np.ndarray | None,
    out: np.ndarray,
) -> None:
    """Move each boundary vertex ``coeff`` of the way to the midpoint of its boundary neighbours.

    Parameters
    ----------
    V : (n, 3) float64
        Old positions (read only).
    bnbr : (n, 2) int64
        Boundary neighbours (``cabbage.mesh.adjacency.boundary_neighbours``), -1 for interior
        vertices; a vertex moves only if both entries are set.
    coeff : float
        Fraction in [0, 1] (SPEC: about 0.05-0.1).
    mask : (n,) bool or None
        Only vertices with ``mask[v]`` move; None means all.
    out : (n, 3) float64, C-contiguous, not sharing memory with ``V``
        Rows of the vertices that move are overwritten; all other rows are left untouched.
    """
    V = _positions(V)
    n = V.shape[0]
    bnbr = _index_array(bnbr, (n, 2), "bnbr")
    _smooth_boundary_kernel(
        V,
        bnbr,
        _fraction(coeff, "boundary smoothing coefficient"),
        _flags(mask, n, "mask"),
        _target(out, V),
    )


def smooth_odt(
    V: np.ndarray,
    F: np.ndarray,
    vb: np.ndarray,
    fptr: np.ndarray,
    fidx: np.ndarray,
    alpha: float,
    mask: np.ndarray | None,
    out: np.ndarray,
) -> None:
    """Move each interior vertex ``alpha`` of the way to its area-weighted face centre average.

    The face centre is the circumcentre for faces with no boundary vertex and the barycentre
    for faces touching the boundary.

    Parameters
    ----------
    V : (n, 3) float64
        Old positions (read only).
    F : (m, 3) int64
        Faces.
    vb : (n,) bool
        Boundary vertices (``boundary_vertex_mask``); they do not move here.
    fptr, fidx : (n + 1,), (3 m,) int64
        Vertex-face incidence CSR (``csr_vertex_faces``).
    alpha : float
        Fraction in [0, 1] (SPEC: 0.75).
    mask : (n,) bool or None
        Only vertices with ``mask[v]`` move; None means all.
    out : (n, 3) float64, C-contiguous, not sharing memory with ``V``
        Rows of the vertices that move are overwritten; all other rows are left untouched.
    """
    V = _positions(V)
    n = V.shape[0]
    F = _index_array(F, (-1, 3), "F")
    fptr = _index_array(fptr, (n + 1,), "fptr")
    fidx = _index_array(fidx, (-1,), "fidx")
    if fptr[-1] != fidx.shape[0]:
        raise MeshError(f"fptr ends at {fptr[-1]} but fidx has {fidx.shape[0]} entries")
    _smooth_odt_kernel(
        V,
        F,
        _flags(vb, n, "vb"),
        fptr,
        fidx,
        _fraction(alpha, "ODT smoothing alpha"),
        _flags(mask, n, "mask"),
        _target(out, V),
    )


def smooth(
    V: np.ndarray,
    F: np.ndarray,
    vb: np.ndarray,
    bnbr: np.ndarray,
    fptr: np.ndarray,
    fidx: np.ndarray,
    alpha: float,
    boundary_coeff: float,
    mask: np.ndarray | None = None,
) -> np.ndarray:
    """One feature-aware smoothing pass: boundary and ODT updates, both from the old ``V``.

    Parameters
    ----------
    V : (n, 3) float64
        Positions, in units of L0 (not modified).
    F : (m, 3) int64
        Faces.
    vb : (n,) bool
        Boundary vertices (``boundary_vertex_mask``).
    bnbr : (n, 2) int64
        Boundary neighbours (``boundary_neighbours``).
    fptr, fidx : (n + 1,), (3 m,) int64
        Vertex-face incidence CSR (``csr_vertex_faces``).
    alpha : float
        Interior (ODT) fraction in [0, 1], SPEC default 0.75.
    boundary_coeff : float
        Boundary fraction in [0, 1], about 0.05-0.1.
    mask : (n,) bool, optional
        Only vertices with ``mask[v]`` move; default all.

    Returns
    -------
    (n, 3) float64
        The smoothed positions (a new array).
    """
    V = _positions(V)
    out = V.copy()
    smooth_boundary(V, bnbr, boundary_coeff, mask, out)
    smooth_odt(V, F, vb, fptr, fidx, alpha, mask, out)
    return out
