"""Discrete Shells bending (Grinspun et al. 2003) with the dihedral-angle gradient of
Tamstorf & Grinspun, "Discrete bending forces and their Jacobians" (SPEC section 1, stage 4).

Per interior edge the energy is ``kb * 3 |e_rest|^2 / (A1_rest + A2_rest) * (theta - 0)^2``.
The rest values come from ``L0`` (SPEC): rest edge ``L0``, rest areas of the equilateral
triangle of side ``L0`` (``sqrt(3)/4 L0^2`` each), rest dihedral angle 0.  The weight is therefore
``2 sqrt(3) kb`` whatever ``L0`` is.

The edge's own geometry fixes the signs, not the faces' winding, so the same formula serves a
non-orientable surface such as the Möbius band (SPEC section 3).  For edge ``i`` with ``x0 =
V[E[i,0]]``, ``x1 = V[E[i,1]]``, ``x2 = V[EO[i,0]]``, ``x3 = V[EO[i,1]]``::

    e0 = x1 - x0, e1 = x2 - x0, e2 = x3 - x0, e3 = x2 - x1, e4 = x3 - x1
    N1 = e0 x e1, N2 = e2 x e0
    theta = atan2(((N1 x N2) . e0) / (|N1| |N2| |e0|), (N1 . N2) / (|N1| |N2|))

Sign convention: ``theta`` is the angle that turns ``n1 = N1/|N1|`` into ``n2 = N2/|N2|`` about
the axis ``e0/|e0|``, right-handed, in (-pi, pi]; it is 0 when the two faces are coplanar and
lie on opposite sides of the edge.  Example: with ``x0 = (-1/2, 0, 0)``, ``x1 = (1/2, 0, 0)``,
``x2 = (0, h, 0)`` and ``x3 = (0, -h cos a, h sin a)`` (the second wing lifted by ``a`` toward
``+z = n1``), ``theta = -a``.  Swapping the two columns of ``EO`` or the direction of the edge
flips the sign of ``theta`` and leaves energy and forces unchanged.

Gradient (SPEC, checked against finite differences in ``tests/test_forces.py``)::

    d theta/d x2 = -|e0| N1/|N1|^2,   d theta/d x3 = -|e0| N2/|N2|^2
    d theta/d x0 = -(e0.e3)/|e0| N1/|N1|^2 - (e0.e4)/|e0| N2/|N2|^2
    d theta/d x1 =  (e0.e1)/|e0| N1/|N1|^2 + (e0.e2)/|e0| N2/|N2|^2

and the force on each of the four vertices is ``-2 w theta d theta/d x``.

Boundary edges (``EO[i, 1] == -1``) carry no bending.  Interior edges with a degenerate face
(``|N| <= 1e-12 |e0| |e_side|``, i.e. the face's angle at ``x0`` has a sine below 1e-12) are
skipped as well: their angle and gradient are not defined.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from cabbage.errors import MeshError, ParameterError
from cabbage.forces.chunks import N_CHUNKS, add_chunks, chunk_range
from cabbage.forces.stretch import _edges, _force_buffer, _nonnegative, _positions

# Faces whose sine of the angle at x0 is below this are treated as degenerate and skipped.
_DEGENERATE_SINE = 1e-12


def bending_weight(kb: float, L0: float) -> float:
    """The per-edge energy weight ``kb * 3 L0^2 / (2 * sqrt(3)/4 L0^2) = 2 sqrt(3) kb``."""
    rest_area = np.sqrt(3.0) / 4.0 * L0 * L0
    return kb * 3.0 * L0 * L0 / (2.0 * rest_area)


@njit(cache=True, inline="always")
def hinge_vectors(V, a, b, c, d):  # pragma: no cover - compiled
    """The vectors of hinge ``x0 = V[a] -> x1 = V[b]`` with wings ``x2 = V[c]``, ``x3 = V[d]``.

    Returns ``e0 = x1 - x0``, ``N1 = e0 x e1``, ``N2 = e2 x e0`` (nine floats) with
    ``e1 = x2 - x0``, ``e2 = x3 - x0``; the squared lengths of ``e0``, ``e1``, ``e2``; and the
    products ``e0 . e1``, ``e0 . e2``.  The angle between ``N1`` and ``N2`` about ``e0`` is the
    signed dihedral angle of SPEC section 1.
    """
    e0x = V[b, 0] - V[a, 0]
    e0y = V[b, 1] - V[a, 1]
    e0z = V[b, 2] - V[a, 2]
    e1x = V[c, 0] - V[a, 0]
    e1y = V[c, 1] - V[a, 1]
    e1z = V[c, 2] - V[a, 2]
    e2x = V[d, 0] - V[a, 0]
    e2y = V[d, 1] - V[a, 1]
    e2z = V[d, 2] - V[a, 2]
    n1x = e0y * e1z - e0z * e1y
    n1y = e0z * e1x - e0x * e1z
    n1z = e0x * e1y - e0y * e1x
    n2x = e2y * e0z - e2z * e0y
    n2y = e2z * e0x - e2x * e0z
    n2z = e2x * e0y - e2y * e0x
    return (
        e0x, e0y, e0z, n1x, n1y, n1z, n2x, n2y, n2z,
        e0x * e0x + e0y * e0y + e0z * e0z,
        e1x * e1x + e1y * e1y + e1z * e1z,
        e2x * e2x + e2y * e2y + e2z * e2z,
        e0x * e1x + e0y * e1y + e0z * e1z,
        e0x * e2x + e0y * e2y + e0z * e2z,
    )  # fmt: skip


@njit(cache=True, inline="always")
def _degenerate(l0sq, n1sq, n2sq, e1sq, e2sq):  # pragma: no cover - compiled
    # a zero-length hinge or a wing with (numerically) no area
    tol = _DEGENERATE_SINE * _DEGENERATE_SINE * l0sq
    return l0sq <= 0.0 or n1sq <= tol * e1sq or n2sq <= tol * e2sq


@njit(cache=True)
def _edge_theta(V, a, b, c, d):  # pragma: no cover - compiled
    # Dihedral angle of hinge x0=V[a] -> x1=V[b] with wings x2=V[c], x3=V[d]; nan if degenerate.
    e0x, e0y, e0z, n1x, n1y, n1z, n2x, n2y, n2z, l0sq, e1sq, e2sq, _, _ = hinge_vectors(
        V, a, b, c, d)
    n1sq = n1x * n1x + n1y * n1y + n1z * n1z
    n2sq = n2x * n2x + n2y * n2y + n2z * n2z
    if _degenerate(l0sq, n1sq, n2sq, e1sq, e2sq):
        return np.nan
    # (N1 x N2) . e0 / |e0| and N1 . N2 share the positive factor |N1||N2|, which atan2 ignores.
    cx = n1y * n2z - n1z * n2y
    cy = n1z * n2x - n1x * n2z
    cz = n1x * n2y - n1y * n2x
    sine = (cx * e0x + cy * e0y + cz * e0z) / np.sqrt(l0sq)
    cosine = n1x * n2x + n1y * n2y + n1z * n2z
    return np.arctan2(sine, cosine)


@njit(cache=True)
def _dihedral_kernel(V, E, EO, out):  # pragma: no cover - compiled
    # V: (n, 3) float64, E, EO: (e, 2) int64, out: (e,) float64 (overwritten)
    for i in range(E.shape[0]):
        if EO[i, 0] < 0 or EO[i, 1] < 0:
            out[i] = np.nan
        else:
            out[i] = _edge_theta(V, E[i, 0], E[i, 1], EO[i, 0], EO[i, 1])


@njit(cache=True)
def _bending_energy_kernel(V, E, EO, w):  # pragma: no cover - compiled
    # V: (n, 3) float64, E, EO: (e, 2) int64, w: float64 per-edge weight -> float64
    total = 0.0
    for i in range(E.shape[0]):
        if EO[i, 0] < 0 or EO[i, 1] < 0:
            continue
        theta = _edge_theta(V, E[i, 0], E[i, 1], EO[i, 0], EO[i, 1])
        if theta == theta:  # skip nan (degenerate face)
            total += w * theta * theta
    return total


@njit(cache=True, parallel=True)
def _bending_forces_kernel(V, E, EO, w, out):  # pragma: no cover - compiled
    # V: (n, 3) float64, E, EO: (e, 2) int64, w: float64, out: (n, 3) float64 (accumulated).
    # Fixed edge chunks in parallel (cabbage.forces.chunks): chunk 0 into out, the rest into
    # buffers added in order afterwards.
    m = E.shape[0]
    bufs = np.zeros((N_CHUNKS - 1, V.shape[0], 3))
    for chunk in prange(N_CHUNKS):
        lo, hi = chunk_range(m, chunk, N_CHUNKS)
        if chunk == 0:
            _bending_range(V, E, EO, w, lo, hi, out)
        else:
            _bending_range(V, E, EO, w, lo, hi, bufs[chunk - 1])
    add_chunks(out, bufs)


@njit(cache=True)
def _bending_range(V, E, EO, w, lo, hi, out):  # pragma: no cover - compiled
    # the bending forces of hinges lo .. hi - 1, added into out (n, 3)
    for i in range(lo, hi):
        i0 = E[i, 0]
        i1 = E[i, 1]
        i2 = EO[i, 0]
        i3 = EO[i, 1]
        if i2 < 0 or i3 < 0:
            continue
        (e0x, e0y, e0z, n1x, n1y, n1z, n2x, n2y, n2z,
         l0sq, e1sq, e2sq, d01, d02) = hinge_vectors(V, i0, i1, i2, i3)  # fmt: skip
        n1sq = n1x * n1x + n1y * n1y + n1z * n1z
        n2sq = n2x * n2x + n2y * n2y + n2z * n2z
        if _degenerate(l0sq, n1sq, n2sq, e1sq, e2sq):
            continue
        l0 = np.sqrt(l0sq)
        cx = n1y * n2z - n1z * n2y
        cy = n1z * n2x - n1x * n2z
        cz = n1x * n2y - n1y * n2x
        theta = np.arctan2((cx * e0x + cy * e0y + cz * e0z) / l0, n1x * n2x + n1y * n2y + n1z * n2z)
        # force = -2 w theta grad(theta); fold the common factor into the N/|N|^2 scalings
        s = -2.0 * w * theta
        a1 = s / n1sq
        a2 = s / n2sq
        # e0.e3 = e0.e1 - |e0|^2 and e0.e4 = e0.e2 - |e0|^2 (e3 = e1 - e0, e4 = e2 - e0)
        c0_1 = -(d01 - l0sq) / l0 * a1
        c0_2 = -(d02 - l0sq) / l0 * a2
        c1_1 = d01 / l0 * a1
        c1_2 = d02 / l0 * a2
        c2 = -l0 * a1
        c3 = -l0 * a2
        out[i0, 0] += c0_1 * n1x + c0_2 * n2x
        out[i0, 1] += c0_1 * n1y + c0_2 * n2y
        out[i0, 2] += c0_1 * n1z + c0_2 * n2z
        out[i1, 0] += c1_1 * n1x + c1_2 * n2x
        out[i1, 1] += c1_1 * n1y + c1_2 * n2y
        out[i1, 2] += c1_1 * n1z + c1_2 * n2z
        out[i2, 0] += c2 * n1x
        out[i2, 1] += c2 * n1y
        out[i2, 2] += c2 * n1z
        out[i3, 0] += c3 * n2x
        out[i3, 1] += c3 * n2y
        out[i3, 2] += c3 * n2z


def _hinges(V: np.ndarray, E: np.ndarray, EO: np.ndarray) -> tuple[np.ndarray, ...]:
    V = _positions(V)
    E = _edges(E)
    EO = _edges(EO, "EO")
    if EO.shape[0] != E.shape[0]:
        raise MeshError(f"EO has {EO.shape[0]} rows but E has {E.shape[0]}; pass one edge table")
    return V, E, EO


def dihedral_angles(V: np.ndarray, E: np.ndarray, EO: np.ndarray) -> np.ndarray:
    """Signed dihedral angle of every edge, 0 where the two faces are coplanar.

    Parameters
    ----------
    V : (n, 3) float64
        Vertex positions.
    E : (e, 2) int64
        Edge endpoints; the edge direction ``E[i,0] -> E[i,1]`` is the rotation axis.
    EO : (e, 2) int64
        The vertex opposite edge ``i`` in each of its faces, ``-1`` where there is no face.

    Returns
    -------
    (e,) float64
        Angles in radians in (-pi, pi], sign as in the module docstring.  ``nan`` for boundary
        edges (``EO[i, 1] == -1``) and for edges with a degenerate face, where no angle is
        defined; use ``np.isfinite`` to select the rest.
    """
    V, E, EO = _hinges(V, E, EO)
    out = np.empty(E.shape[0], dtype=np.float64)
    _dihedral_kernel(V, E, EO, out)
    return out


def bending_energy(V: np.ndarray, E: np.ndarray, EO: np.ndarray, kb: float, L0: float) -> float:
    """Discrete Shells bending energy ``sum 2 sqrt(3) kb theta^2`` over interior edges.

    Parameters
    ----------
    V : (n, 3) float64
        Vertex positions, in units of L0.
    E, EO : (e, 2) int64
        Edge table (``edge_table(F, n)``).
    kb : float
        Bending stiffness, >= 0 (SPEC range 5e-3 to 3e-2).
    L0 : float
        Rest edge length, > 0 (1 in the simulation's units).

    Returns
    -------
    float
        Energy; boundary edges and edges with a degenerate face contribute nothing.
    """
    V, E, EO = _hinges(V, E, EO)
    w = bending_weight(_nonnegative(kb, "bending stiffness"), _positive_length(L0))
    return float(_bending_energy_kernel(V, E, EO, w))


def add_bending_forces(
    V: np.ndarray, E: np.ndarray, EO: np.ndarray, kb: float, L0: float, out: np.ndarray
) -> None:
    """Add the bending forces (minus the gradient of :func:`bending_energy`) into ``out``.

    Parameters
    ----------
    V : (n, 3) float64
        Vertex positions, in units of L0.
    E, EO : (e, 2) int64
        Edge table (``edge_table(F, n)``).
    kb : float
        Bending stiffness, >= 0.
    L0 : float
        Rest edge length, > 0.
    out : (n, 3) float64, C-contiguous
        Force accumulator; the forces are added to what it holds.
    """
    V, E, EO = _hinges(V, E, EO)
    w = bending_weight(_nonnegative(kb, "bending stiffness"), _positive_length(L0))
    _bending_forces_kernel(V, E, EO, w, _force_buffer(out, V.shape[0]))


def _positive_length(L0: float) -> float:
    L0 = float(L0)
    if not np.isfinite(L0) or L0 <= 0.0:
        raise ParameterError(f"L0 must be a finite number > 0, got {L0}")
    return L0
