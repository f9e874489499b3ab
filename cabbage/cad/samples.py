"""Analytic open surfaces for testing and benchmarking the CAD stage.

Each returns ``V`` (n, 3) float64 and ``F`` (m, 3) int64 with nearly equilateral triangles.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import Delaunay


def ruffled_disk(
    h: float = 0.04, amplitude: float = 0.25, waves: int = 5
) -> tuple[np.ndarray, np.ndarray]:
    """A leaf-like ruffled disk of radius 1: ``z = amplitude * r**3 * sin(waves * theta)``.

    Parameters
    ----------
    h : float
        Target edge length in the plane (unit radius); 0.04 gives about 2,300 vertices.
    amplitude : float
        Height of the ruffles at the rim, in units of the radius.
    waves : int
        Number of waves around the rim.

    Returns
    -------
    V : (n, 3) float64
    F : (m, 3) int64
    """
    pts = [np.zeros((1, 2))]
    rings = max(int(round(1.0 / h)), 2)
    for i in range(1, rings + 1):
        r = i / rings
        count = max(int(round(2.0 * np.pi * r / h)), 6)
        t = (np.arange(count) + 0.5 * (i % 2)) * (2.0 * np.pi / count)
        pts.append(np.c_[r * np.cos(t), r * np.sin(t)])
    xy = np.concatenate(pts)
    F = Delaunay(xy).simplices.astype(np.int64)
    r = np.hypot(xy[:, 0], xy[:, 1])
    th = np.arctan2(xy[:, 1], xy[:, 0])
    V = np.c_[xy, amplitude * r**3 * np.sin(waves * th)]
    return np.ascontiguousarray(V), np.ascontiguousarray(F)


def _strip(nu: int, nv: int, periodic: bool, twist: bool) -> np.ndarray:
    """Faces of an ``nu`` x ``nv`` grid strip; vertex (i, j) has index ``i * nv + j``."""
    faces = []
    cols = nu if periodic else nu - 1
    for i in range(cols):
        i1 = (i + 1) % nu
        for j in range(nv - 1):
            a, b = i * nv + j, i * nv + j + 1
            if periodic and i1 == 0 and twist:
                c, d = i1 * nv + (nv - 1 - j), i1 * nv + (nv - 2 - j)
            else:
                c, d = i1 * nv + j, i1 * nv + j + 1
            if (i + j) % 2 == 0:
                faces += [(a, c, d), (a, d, b)]
            else:
                faces += [(a, c, b), (b, c, d)]
    return np.asarray(faces, dtype=np.int64)


def curled_strip(
    width: float = 1.0, turns: float = 1.6, r0: float = 0.25, pitch: float = 0.12, h: float = 0.04
) -> tuple[np.ndarray, np.ndarray]:
    """A strip rolled into an Archimedean spiral: a tight curl whose turns are ``pitch`` apart.

    The spiral ``r(phi) = r0 + pitch * phi / (2 pi)`` for ``phi`` in ``[0, 2 pi turns]`` is swept
    along z over ``[0, width]``.  One-sided offsets towards the next turn intersect once the
    thickness exceeds about ``pitch``.

    Returns
    -------
    V : (n, 3) float64
    F : (m, 3) int64
    """
    phi_max = 2.0 * np.pi * turns
    # arc length parametrisation, approximately
    phi = np.linspace(0.0, phi_max, 4000)
    r = r0 + pitch * phi / (2.0 * np.pi)
    ds = np.hypot(r, pitch / (2.0 * np.pi))
    s = np.r_[0.0, np.cumsum(0.5 * (ds[1:] + ds[:-1]) * np.diff(phi))]
    nu = max(int(round(s[-1] / h)) + 1, 3)
    nv = max(int(round(width / h)) + 1, 2)
    pu = np.interp(np.linspace(0.0, s[-1], nu), s, phi)
    ru = r0 + pitch * pu / (2.0 * np.pi)
    z = np.linspace(0.0, width, nv)
    V = np.zeros((nu * nv, 3))
    V[:, 0] = np.repeat(ru * np.cos(pu), nv)
    V[:, 1] = np.repeat(ru * np.sin(pu), nv)
    V[:, 2] = np.tile(z, nu)
    return V, _strip(nu, nv, periodic=False, twist=False)


def mobius_band(radius: float = 1.0, half_width: float = 0.3, h: float = 0.05):
    """A Möbius band (non-orientable), one boundary loop.

    Returns
    -------
    V : (n, 3) float64
    F : (m, 3) int64
    """
    nu = max(int(round(2.0 * np.pi * radius / h)), 8)
    nv = max(int(round(2.0 * half_width / h)) + 1, 3)
    u = np.arange(nu) * (2.0 * np.pi / nu)
    v = np.linspace(-half_width, half_width, nv)
    U = np.repeat(u, nv)
    W = np.tile(v, nu)
    V = np.c_[
        (radius + W * np.cos(U / 2)) * np.cos(U),
        (radius + W * np.cos(U / 2)) * np.sin(U),
        W * np.sin(U / 2),
    ]
    return V, _strip(nu, nv, periodic=True, twist=True)
