"""Small hand-made meshes for tests (independent of cabbage.mesh.shapes)."""

from __future__ import annotations

import numpy as np


def grid(nx: int = 6, ny: int = 6, noise: float = 0.0, seed: int = 0):
    """Triangulated rectangle of (nx+1)(ny+1) vertices with alternating diagonals."""
    rng = np.random.default_rng(seed)
    xs, ys = np.meshgrid(np.arange(nx + 1, dtype=float), np.arange(ny + 1, dtype=float))
    xs = xs + 0.5 * (np.arange(ny + 1)[:, None] % 2)  # shear every other row: near-equilateral
    ys = ys * np.sqrt(3) / 2
    V = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
    V[:, :2] += noise * rng.standard_normal((V.shape[0], 2))
    F = []
    idx = lambda i, j: j * (nx + 1) + i  # noqa: E731
    for j in range(ny):
        for i in range(nx):
            a, b, c, d = idx(i, j), idx(i + 1, j), idx(i, j + 1), idx(i + 1, j + 1)
            if j % 2 == 0:
                F += [(a, b, c), (b, d, c)]
            else:
                F += [(a, b, d), (a, d, c)]
    return V, np.array(F, dtype=np.int64)


def strip(n: int = 12, w: int = 2, twist: bool = False, radius: float = 3.0):
    """Annulus (twist=False) or Möbius band (twist=True) of n columns and w rows of quads."""
    rows = w + 1
    V = []
    for i in range(n):
        t = 2 * np.pi * i / n
        for j in range(rows):
            s = (j / w - 0.5) * 1.5
            ang = t / 2 if twist else 0.0
            r = radius + s * np.cos(ang)
            V.append((r * np.cos(t), r * np.sin(t), s * np.sin(ang)))
    V = np.array(V)
    F = []
    for i in range(n):
        i2 = (i + 1) % n
        for j in range(w):
            j0, j1 = j, j + 1
            if twist and i2 == 0:
                k0, k1 = w - j0, w - j1
            else:
                k0, k1 = j0, j1
            a, b = i * rows + j0, i * rows + j1
            c, d = i2 * rows + k0, i2 * rows + k1
            F += [(a, c, b), (b, c, d)]
    return V, np.array(F, dtype=np.int64)
