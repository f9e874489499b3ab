"""Optional external forces, modulated by the growth factor (SPEC section 1, stage 4).

* Gravity pulls the slow-growing parts: ``strength * (1 - g[v]) * d`` with ``d`` the unit
  direction of gravity.
* Torque turns the fast-growing parts about a user axis: ``strength * g[v] * t(v)`` with
  ``t(v) = unit(a x r(v))``, ``a`` the unit axis direction and ``r(v)`` the component of
  ``V[v] - axis_point`` perpendicular to the axis.  The force is *unit-tangential*: its size does
  not depend on the distance to the axis, so far vertices are not flung out.  It turns
  right-handed about ``a``.  Vertices on the axis (``|r| <= 1e-12``) get no torque force.

Neither term derives from an energy that the simulation tracks; both are plain force fields.
A term that is switched off is simply not called (the launcher decides).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from cabbage.errors import ParameterError
from cabbage.forces.stretch import _force_buffer, _positions

# Distance from the axis below which a vertex gets no torque force (units of L0).
_ON_AXIS = 1e-12


@njit(cache=True)
def _gravity_kernel(g, strength, d, out):  # pragma: no cover - compiled
    # g: (n,) float64, strength: float64, d: (3,) float64 unit, out: (n, 3) float64 (accumulated)
    for v in range(g.shape[0]):
        s = strength * (1.0 - g[v])
        out[v, 0] += s * d[0]
        out[v, 1] += s * d[1]
        out[v, 2] += s * d[2]


@njit(cache=True)
def _torque_kernel(V, g, strength, p, a, out):  # pragma: no cover - compiled
    # V: (n, 3) float64, g: (n,) float64, p: (3,) point on the axis, a: (3,) unit axis,
    # out: (n, 3) float64 (accumulated)
    for v in range(V.shape[0]):
        rx = V[v, 0] - p[0]
        ry = V[v, 1] - p[1]
        rz = V[v, 2] - p[2]
        # a x r equals a x r_perp: the axial part of r drops out of the cross product
        tx = a[1] * rz - a[2] * ry
        ty = a[2] * rx - a[0] * rz
        tz = a[0] * ry - a[1] * rx
        t = np.sqrt(tx * tx + ty * ty + tz * tz)  # = |r_perp| because |a| = 1
        if t <= _ON_AXIS:
            continue
        s = strength * g[v] / t
        out[v, 0] += s * tx
        out[v, 1] += s * ty
        out[v, 2] += s * tz


def _growth(g: np.ndarray, n: int | None = None) -> np.ndarray:
    g = np.ascontiguousarray(g, dtype=np.float64)
    if g.ndim != 1 or (n is not None and g.shape[0] != n):
        want = "(n,)" if n is None else f"({n},)"
        raise ParameterError(f"growth factors g must have shape {want}, got {g.shape}")
    return g


def _unit(x: np.ndarray, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    if x.shape != (3,) or not np.all(np.isfinite(x)):
        raise ParameterError(f"{name} must be 3 finite numbers, got {x.tolist()}")
    biggest = float(np.abs(x).max())
    if biggest == 0.0:
        raise ParameterError(f"{name} must be a non-zero vector")
    x = x / biggest  # scaled first, so that neither 1e-200 nor 1e200 under- or overflows
    return np.ascontiguousarray(x / float(np.linalg.norm(x)))


def _strength(value: float, name: str) -> float:
    value = float(value)
    if not np.isfinite(value):
        raise ParameterError(f"{name} strength must be a finite number, got {value}")
    return value


def add_gravity(g: np.ndarray, strength: float, direction: np.ndarray, out: np.ndarray) -> None:
    """Add gravity ``strength * (1 - g[v]) * unit(direction)`` to every vertex.

    Parameters
    ----------
    g : (n,) float64
        Growth factors in [0, 1]; vertices with ``g = 1`` feel no gravity.
    strength : float
        Force per vertex at ``g = 0``, in units of stiffness times L0.
    direction : (3,) float
        Direction of gravity; normalised here, must be non-zero (e.g. ``(0, 0, -1)``).
    out : (n, 3) float64, C-contiguous
        Force accumulator; the forces are added to what it holds.
    """
    g = _growth(g)
    _gravity_kernel(
        g,
        _strength(strength, "gravity"),
        _unit(direction, "gravity direction"),
        _force_buffer(out, g.shape[0]),
    )


def add_torque(
    V: np.ndarray,
    g: np.ndarray,
    strength: float,
    axis_point: np.ndarray,
    axis_dir: np.ndarray,
    out: np.ndarray,
) -> None:
    """Add a unit-tangential swirl ``strength * g[v] * unit(a x r(v))`` about a user axis.

    Parameters
    ----------
    V : (n, 3) float64
        Vertex positions, in units of L0.
    g : (n,) float64
        Growth factors in [0, 1]; vertices with ``g = 0`` feel no torque.
    strength : float
        Force per vertex at ``g = 1``; a negative value turns the other way.
    axis_point : (3,) float
        Any point on the axis, in units of L0.
    axis_dir : (3,) float
        Direction of the axis; normalised here, must be non-zero.  The force turns
        right-handed about it.
    out : (n, 3) float64, C-contiguous
        Force accumulator; the forces are added to what it holds.
    """
    V = _positions(V)
    g = _growth(g, V.shape[0])
    p = np.asarray(axis_point, dtype=np.float64).reshape(-1)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ParameterError(f"torque axis point must be 3 finite numbers, got {p.tolist()}")
    _torque_kernel(
        V,
        g,
        _strength(strength, "torque"),
        np.ascontiguousarray(p),
        _unit(axis_dir, "torque axis direction"),
        _force_buffer(out, V.shape[0]),
    )
