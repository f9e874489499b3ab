"""Grow every shipped scene, convert it into a closed solid and render pictures for docs/cad.md.

    python docs/make_cad_figures.py        # writes docs/img/cad_scenes.png, docs/img/cad_detail.png

Each scene is grown as ``cabbage grow --scene`` grows it and converted at 0.2 of its mean edge
length (0.1 where 0.2 is refused); the picture shows the sampled patches (the STL), the detail
the quads of one face of the kale solid at a rim and a section through the shell there.  Prints
the figures it shows (thickness, patches, seconds).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from cabbage.cad.pipeline import convert
from cabbage.errors import MeshError
from cabbage.scene import Scene

OUT = Path(__file__).parent / "img"
SCENES = Path(__file__).parents[1] / "assets" / "scenes"


def grow(path: Path) -> tuple[np.ndarray, np.ndarray]:
    scene = Scene.load(path)
    sim = scene.build()
    sim.run(max_vertices=scene.max_vertices, max_steps=scene.max_steps)
    snap = sim.snapshot()
    return np.asarray(snap.V), np.asarray(snap.F)


def mean_edge(V: np.ndarray, F: np.ndarray) -> float:
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    return float(np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1).mean())


def shaded(ax, V: np.ndarray, T: np.ndarray, colour, light=(0.3, -0.5, 0.8), edges=None):
    """Add the triangles ``(V, T)`` to a 3D axis, two-sided Lambert shading."""
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    tri = V[T]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    light = np.asarray(light) / np.linalg.norm(light)
    shade = 0.3 + 0.7 * np.abs(n @ light)
    ax.add_collection3d(Poly3DCollection(tri, facecolors=np.clip(shade[:, None] * colour, 0, 1),
                                         edgecolors="none", linewidths=0.0))
    if edges is not None:
        ax.add_collection3d(Line3DCollection(edges, colors=(0.1, 0.1, 0.1, 0.7), linewidths=0.4))


def frame(ax, lo: np.ndarray, hi: np.ndarray, elev: float = 32, azim: float = -60) -> None:
    c, r = 0.5 * (lo + hi), 0.5 * float((hi - lo).max())
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    ax.set_box_aspect((1, 1, 1), zoom=1.3)
    ax.view_init(elev=elev, azim=azim)
    ax.set_axis_off()


def section(V: np.ndarray, T: np.ndarray, origin: np.ndarray, normal: np.ndarray) -> list:
    """Segments where the triangles cross the plane through ``origin`` normal to ``normal``."""
    d = (V - origin) @ normal
    segs = []
    for tri in T[(d[T].min(axis=1) < 0) & (d[T].max(axis=1) > 0)]:
        pts = []
        for i in range(3):
            a, b = tri[i], tri[(i + 1) % 3]
            if (d[a] < 0) != (d[b] < 0):
                pts.append(V[a] + d[a] / (d[a] - d[b]) * (V[b] - V[a]))
        if len(pts) == 2:
            segs.append(np.array(pts))
    return segs


def main() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    OUT.mkdir(exist_ok=True)
    results = {}
    for path in sorted(SCENES.glob("*.toml")):
        t0 = time.perf_counter()
        V, F = grow(path)
        grown = time.perf_counter() - t0
        L = mean_edge(V, F)
        for rel in (0.2, 0.1):
            try:
                t0 = time.perf_counter()
                result = convert(V, F, rel * L)
                break
            except MeshError as err:
                print(f"{path.stem}: {rel} mean edge refused ({err})")
        seconds = time.perf_counter() - t0
        results[path.stem] = (V, F, result, rel)
        print(f"{path.stem}: {V.shape[0]:,} vertices grown in {grown:.1f} s, converted at "
              f"{rel} mean edge ({result.thickness:.4g}) in {seconds:.1f} s: "
              f"{result.solid.Q.shape[0]:,} patches, {result.thinned} vertices thinned")

    cols = (len(results) + 1) // 2
    fig = plt.figure(figsize=(5 * cols, 10), dpi=100)
    for k, (name, (V, _F, result, rel)) in enumerate(results.items()):
        ax = fig.add_subplot(2, cols, k + 1, projection="3d")
        Vt, Tt = result.tessellation
        shaded(ax, Vt, Tt, np.array([0.86, 0.66, 0.38]))
        frame(ax, Vt.min(axis=0), Vt.max(axis=0))
        ax.set_title(f"{name}: {V.shape[0]:,} vertices -> {result.solid.Q.shape[0]:,} "
                     f"patches,\nthickness {rel} mean edge ({result.thickness:.3g})", fontsize=10)
    fig.subplots_adjust(0, 0, 1, 0.95, 0.0, 0.05)
    fig.savefig(OUT / "cad_scenes.png")
    plt.close(fig)

    # detail: a rim of the kale solid, patch edges drawn, and a section through the shell
    V, F, result, rel = results["kale"]
    L = mean_edge(V, F)
    Vt, Tt = result.tessellation
    rim_pt = result.sheet.V[np.argmax(result.sheet.V[:, 0])]
    box = 4.0 * L
    inside = np.all(np.abs(Vt[Tt].mean(axis=1) - rim_pt) < box, axis=1)
    solid = result.solid
    q = solid.Q[: solid.n_front]
    keep = np.all(np.abs(solid.V[q].mean(axis=1) - rim_pt) < 0.9 * box, axis=1)
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fig = plt.figure(figsize=(14, 6.5), dpi=100)
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    poly = solid.V[q[keep]]
    nrm = np.cross(poly[:, 2] - poly[:, 0], poly[:, 3] - poly[:, 1])
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)
    light = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    shade = 0.3 + 0.7 * np.abs(nrm @ light)
    ax.add_collection3d(Poly3DCollection(
        poly, facecolors=np.clip(shade[:, None] * np.array([0.86, 0.66, 0.38]), 0, 1),
        edgecolors=(0.15, 0.1, 0.05, 0.9), linewidths=0.6))
    frame(ax, rim_pt - box, rim_pt + box, elev=20, azim=-20)
    ax.set_title(f"kale at its rim: the {keep.sum()} quads (patches) of one face of the shell",
                 fontsize=10)
    ax2 = fig.add_subplot(1, 2, 2)
    normal = np.array([0.0, 1.0, 0.0])
    for seg in section(Vt, Tt[inside], rim_pt, normal):
        ax2.plot(seg[:, 0], seg[:, 2], color=(0.55, 0.33, 0.12), lw=1.2)
    ax2.set_xlim(rim_pt[0] - box, rim_pt[0] + 0.3 * box)
    ax2.set_aspect("equal")
    ax2.set_xlabel("x")
    ax2.set_ylabel("z")
    ax2.set_title(f"section y = {rim_pt[1]:.3f} near the rim: the shell, "
                  f"{result.thickness:.3g} thick, closed by crisp rim walls", fontsize=10)
    fig.subplots_adjust(0.02, 0.08, 0.98, 0.92, 0.1)
    fig.savefig(OUT / "cad_detail.png")
    plt.close(fig)


if __name__ == "__main__":
    main()
