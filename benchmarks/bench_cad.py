"""Time the CAD stage on analytic leaf-like sheets and report file sizes.

Usage: python benchmarks/bench_cad.py [--step] [--sizes 0.04,0.02] [--mesh FILE]

Prints, per input, the seconds spent in each stage (input check, subdivision, quad remeshing,
offset with the safe-thickness check, NURBS assembly, file writing) and the size of every file.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np

from cabbage.cad.pipeline import convert, write_outputs
from cabbage.cad.samples import ruffled_disk
from cabbage.cad.topology import boundary_halfedges


def run_one(label: str, V: np.ndarray, F: np.ndarray, thickness: float, step: bool) -> None:
    t0 = time.perf_counter()
    result = convert(V, F, thickness, side="outer")
    t_convert = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as d:
        paths = {
            "3dm": os.path.join(d, "solid.3dm"),
            "quads.obj": os.path.join(d, "quads.obj"),
            "solid.obj": os.path.join(d, "solid.obj"),
            "stl": os.path.join(d, "solid.stl"),
        }
        if step:
            paths["step"] = os.path.join(d, "solid.step")
        t1 = time.perf_counter()
        written = write_outputs(result, out_3dm=paths["3dm"], quads_obj=paths["quads.obj"],
                                solid_obj=paths["solid.obj"], stl=paths["stl"],
                                step=paths.get("step"))
        t_write = time.perf_counter() - t1
        sizes = {k: os.path.getsize(p) / 1e6 for k, p in paths.items()}
    q = result.sheet
    print(f"{label}: {V.shape[0]} tri vertices -> {q.V.shape[0]} quad vertices "
          f"({q.V.shape[0] / V.shape[0]:.0%}), {result.solid.Q.shape[0]} patches; "
          f"rim deviation {q.boundary_deviation / q.mean_edge:.2f} edge lengths; "
          f"volume / (area x t) = {result.volume / (result.area * thickness):.4f}")
    stages = ", ".join(f"{k} {v:.2f}" for k, v in {**result.timings, **written}.items())
    print(f"  seconds: convert {t_convert:.2f} ({stages}); writing {t_write:.2f}")
    print("  MB: " + ", ".join(f"{k} {v:.2f}" for k, v in sizes.items()))


def _section(V: np.ndarray, T: np.ndarray, normal: np.ndarray) -> list[np.ndarray]:
    """Segments (2, 3) where the triangles ``(V, T)`` cross the plane ``x . normal = 0``."""
    d = V @ normal
    segs = []
    for tri in T[(d[T].min(axis=1) < 0) & (d[T].max(axis=1) > 0)]:
        pts = []
        for i in range(3):
            a, b = tri[i], tri[(i + 1) % 3]
            if (d[a] < 0) != (d[b] < 0):
                t = d[a] / (d[a] - d[b])
                pts.append(V[a] + t * (V[b] - V[a]))
        if len(pts) == 2:
            segs.append(np.array(pts))
    return segs


def render(result, path: str, crest: bool = True) -> None:
    """Save a picture: the quad sheet, the smooth closed solid, and a section through its rim.

    ``crest``: the section runs along a crest of the analytic ruffled disk; otherwise it is the
    vertical plane through the rim vertex of largest x, along x.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from cabbage.cad.bezier import bezier_nets, bezier_solid_mesh

    Vs, Ts = bezier_solid_mesh(bezier_nets(result.solid), res=3)
    light = np.array([0.3, -0.5, 0.8])
    light /= np.linalg.norm(light)
    n_q, n_p = result.sheet.Q.shape[0], result.solid.Q.shape[0]
    panels = [
        (f"quad sheet: {n_q} quads", result.sheet.V, result.sheet.Q, True, None),
        (f"closed solid: {n_p} bicubic NURBS patches", Vs, Ts, False, None),
    ]
    fig = plt.figure(figsize=(15, 5.2), dpi=110)
    for k, (title, V, P, edges, _) in enumerate(panels):
        ax = fig.add_subplot(1, 3, k + 1, projection="3d")
        poly = V[P]
        if P.shape[1] == 4:
            nrm = np.cross(poly[:, 2] - poly[:, 0], poly[:, 3] - poly[:, 1])
        else:
            nrm = np.cross(poly[:, 1] - poly[:, 0], poly[:, 2] - poly[:, 0])
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True) + 1e-300
        shade = 0.3 + 0.7 * np.abs(nrm @ light)
        base = np.array([0.45, 0.72, 0.38]) if edges else np.array([0.88, 0.64, 0.36])
        lo, hi = V.min(axis=0), V.max(axis=0)
        c, r = 0.5 * (lo + hi), 0.5 * (hi - lo).max() * 0.75
        coll = Poly3DCollection(poly, facecolors=np.clip(shade[:, None] * base, 0, 1),
                                edgecolors=(0.1, 0.2, 0.1, 0.6) if edges else "none",
                                linewidths=0.3 if edges else 0.0)
        ax.add_collection3d(coll)
        ax.set_xlim(c[0] - r, c[0] + r)
        ax.set_ylim(c[1] - r, c[1] + r)
        ax.set_zlim(c[2] - r, c[2] + r)
        ax.view_init(elev=28, azim=-60)
        ax.set_axis_off()
        ax.set_title(title)
    # a vertical section near the rim: the thickness and the creased rim wall
    if crest:  # along a crest of the ruffled disk, where the sheet is level across the plane
        th = np.pi / 10
        along = np.array([np.cos(th), np.sin(th), 0.0])
        normal = np.array([-np.sin(th), np.cos(th), 0.0])
        origin = np.zeros(3)
    else:
        rim = result.sheet.V[np.unique(boundary_halfedges(result.sheet.Q, result.sheet.V.shape[0]))]
        origin = rim[np.argmax(rim[:, 0])]
        along, normal = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    ax = fig.add_subplot(1, 3, 3)
    s_rim = float(origin @ along) if not crest else 1.0
    span = 0.2 * float(np.ptp(Vs, axis=0).max()) if not crest else 0.2
    z_lo, z_hi = np.inf, -np.inf
    for seg in _section(Vs - origin, Ts, normal):
        seg = seg + origin
        s_ = seg @ along
        if np.all(s_ > s_rim - span) and np.all(s_ < s_rim + 0.1 * span):
            ax.plot(s_, seg[:, 2], color=(0.55, 0.33, 0.12), lw=1.5)
            z_lo, z_hi = min(z_lo, seg[:, 2].min()), max(z_hi, seg[:, 2].max())
    ax.set_xlim(s_rim - span, s_rim + 0.1 * span)
    if np.isfinite(z_lo):
        mid = 0.5 * (z_lo + z_hi)
        ax.set_ylim(mid - 0.55 * span, mid + 0.55 * span)
    ax.set_aspect("equal")
    ax.set_title(f"section at the rim (thickness {result.solid.thickness:g})")
    ax.set_xlabel("x" if not crest else "distance from centre")
    ax.set_ylabel("z")
    fig.subplots_adjust(left=0, right=0.98, bottom=0.1, top=0.93, wspace=0.05)
    fig.savefig(path)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="0.04,0.02", help="edge lengths of the analytic disks")
    ap.add_argument("--step", action="store_true", help="also time the STEP export (gmsh)")
    ap.add_argument("--mesh", default=None, help="also run on this mesh file")
    ap.add_argument("--thickness", type=float, default=0.03)
    ap.add_argument("--picture", default=None, help="save a picture of the first input here")
    args = ap.parse_args()
    if args.picture and args.mesh:
        from cabbage.mesh.io import read_mesh

        m = read_mesh(args.mesh)
        render(convert(m.V, m.F, args.thickness, side="outer"), args.picture, crest=False)
    elif args.picture:
        render(convert(*ruffled_disk(h=0.04), args.thickness, side="outer"), args.picture)
    # warm the numba caches so the first row is not a compile time
    convert(*ruffled_disk(h=0.1), 0.03)
    for h in [float(x) for x in args.sizes.split(",") if x.strip()]:
        run_one(f"ruffled disk h={h}", *ruffled_disk(h=h), args.thickness, args.step)
    if args.mesh:
        from cabbage.mesh.io import read_mesh

        m = read_mesh(args.mesh)
        run_one(args.mesh, m.V, m.F, args.thickness, args.step)


if __name__ == "__main__":
    main()
