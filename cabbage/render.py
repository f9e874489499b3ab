"""Offscreen pictures of a mesh with matplotlib (for docs, reports and datasets).

Faces are shaded by a headlight with two-sided Lambert shading (``|n . l|``, so a Möbius band
needs no consistent orientation) and tinted by a per-vertex scalar such as the growth factor.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def render_mesh(
    V: np.ndarray,
    F: np.ndarray,
    path: str | os.PathLike[str],
    scalar: np.ndarray | None = None,
    *,
    elev: float = 35.0,
    azim: float = -60.0,
    size: int = 900,
    title: str | None = None,
    boundary_edges: np.ndarray | None = None,
    cmap: str = "viridis",
) -> Path:
    """Render ``(V (n,3), F (m,3))`` to a PNG at ``path`` and return the path.

    ``scalar`` (n,) in [0, 1] colours the faces (mean of their corners) through ``cmap``;
    ``boundary_edges`` (b, 2) are drawn as dark lines.  The write is atomic.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    V = np.asarray(V, dtype=float)
    F = np.asarray(F, dtype=np.int64)
    tri = V[F]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    e, a = np.radians(elev), np.radians(azim)
    light = np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    shade = 0.35 + 0.65 * np.abs(n @ light)
    if scalar is None:
        base = np.tile([0.55, 0.75, 0.45], (F.shape[0], 1))
    else:
        s = np.clip(np.asarray(scalar, dtype=float)[F].mean(axis=1), 0.0, 1.0)
        base = plt.get_cmap(cmap)(s)[:, :3]
    colours = np.clip(base * shade[:, None], 0.0, 1.0)

    fig = plt.figure(figsize=(size / 100, size / 100), dpi=100)
    ax = fig.add_subplot(projection="3d")
    ax.add_collection3d(Poly3DCollection(tri, facecolors=colours, edgecolors="none",
                                         linewidths=0.0))
    if boundary_edges is not None and len(boundary_edges):
        segs = V[np.asarray(boundary_edges, dtype=np.int64)]
        ax.add_collection3d(Line3DCollection(segs, colors=(0.15, 0.1, 0.1), linewidths=0.8))
    lo, hi = V.min(axis=0), V.max(axis=0)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_box_aspect((1, 1, 1), zoom=1.35)
    ax.view_init(elev=elev, azim=azim)
    ax.set_axis_off()
    if title:
        ax.set_title(title)
    fig.subplots_adjust(0, 0, 1, 1)
    out = Path(path)
    tmp = out.with_name(f".{out.name}.tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    os.replace(tmp, out)
    return out
