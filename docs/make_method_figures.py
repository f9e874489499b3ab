"""Cabbage-Shell and Cabbage-Collision side by side, for docs/methods.md.

Grows each canonical initial shape (``make_shape(kind)``) with both methods and the default
parameters to 3,000 and 10,000 vertices, and records after every step the vertex count, the
area over projected area (shadow on the plane z = 0, relative to the initial mesh's value, see
``cabbage.metrics.projected_area``), the mean squared dihedral angle and the CPU time of the
step.  Writes

* ``docs/img/method_{kind}_{method}_{target}.png`` -- the pictures;
* ``docs/img/method_buckling.png`` -- both buckling measures against vertex count and step;
* ``docs/img/method_cost.png`` -- CPU time per step against vertex count;
* ``docs/img/scene_{name}.png`` -- the shipped scenes that use the collision method
  (``assets/scenes/savoy.toml``, ``anemone.toml``), grown to their ``max_vertices``;
* ``docs/results/methods/curves.json`` and ``summary.json`` -- the numbers behind them.

``--scenes-only`` renders just the scenes; ``--replot`` redraws the plots and the onsets from
the saved curves.

Run with one thread so that CPU times compare (the machine may be shared)::

    NUMBA_NUM_THREADS=1 python docs/make_method_figures.py
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from cabbage.mesh.shapes import SHAPES, make_shape
from cabbage.metrics import mesh_metrics, projected_area
from cabbage.params import METHODS, Params
from cabbage.render import render_mesh
from cabbage.simulation import Simulation

ROOT = Path(__file__).parent
IMG = ROOT / "img"
OUT = ROOT / "results" / "methods"
TARGETS = (3000, 10000)
#: buckling onset: the first state with area over projected area (relative) above this
ONSET_RATIO = 1.05
#: ... and the first whose mean theta^2 exceeds its lowest value so far by this (rad^2): the
#: refinement burst of the first steps lowers theta^2 of a curved initial mesh (the punctured
#: torus starts at 0.14), so the rise from the minimum is what marks buckling
ONSET_THETA2 = 0.02


def measure(V: np.ndarray, F: np.ndarray) -> tuple[float, float]:
    m = mesh_metrics(V, F, intersections=False)
    return m["area"] / projected_area(V, F), float(m["dihedral_sq_mean"])


def grow(kind: str, method: str) -> dict:
    V0, F0 = make_shape(kind)
    sim = Simulation.from_arrays(V0, F0, params=Params(method=method))
    s = sim.snapshot()
    ratio0, _ = measure(s.V, s.F)
    curve = {"step": [0], "vertices": [s.n_vertices], "ratio": [1.0],
             "theta2": [measure(s.V, s.F)[1]], "cpu_ms": [None]}
    finals = {}
    while sim.n_vertices < TARGETS[-1]:
        c = time.process_time()
        stats = sim.step()
        cpu = time.process_time() - c
        s = sim.snapshot()
        ratio, theta2 = measure(s.V, s.F)
        curve["step"].append(stats.step)
        curve["vertices"].append(s.n_vertices)
        curve["ratio"].append(ratio / ratio0)
        curve["theta2"].append(theta2)
        curve["cpu_ms"].append(1e3 * cpu)
        for target in TARGETS:
            if target not in finals and s.n_vertices >= target:
                m = mesh_metrics(s.V, s.F)
                finals[target] = {
                    "step": stats.step, "vertices": s.n_vertices,
                    "ratio": ratio / ratio0, "theta2": theta2,
                    "face_quality_mean": m["face_quality_mean"],
                    "valence_mean": m["valence_mean"],
                    "self_intersecting_faces": m["self_intersecting_faces"],
                    "cpu_seconds": float(np.nansum(np.array(curve["cpu_ms"][1:], float)) / 1e3),
                    "guard_rounds": int(sum(h.guard_rounds for h in sim.history)),
                }
                render_mesh(s.V, s.F, IMG / f"method_{kind}_{method}_{target}.png", s.growth,
                            boundary_edges=s.boundary_edges,
                            title=f"{kind}, {method}: step {stats.step}, "
                                  f"{s.n_vertices:,} vertices")
    return {"curve": curve, "finals": finals, "onset": onsets(curve)}


def onsets(curve: dict) -> dict:
    """Step and vertex count at which each buckling measure first passes its onset mark."""
    ratio = np.asarray(curve["ratio"], dtype=float)
    theta2 = np.asarray(curve["theta2"], dtype=float)
    passed = {"ratio": ratio > ONSET_RATIO,
              "theta2": theta2 - np.minimum.accumulate(theta2) > ONSET_THETA2}
    out = {}
    for key, hit in passed.items():
        i = int(np.argmax(hit)) if hit.any() else None
        out[key] = None if i is None else {"step": curve["step"][i],
                                           "vertices": curve["vertices"][i]}
    return out


def plot(results: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = dict(zip(SHAPES, ("tab:blue", "tab:orange", "tab:green", "tab:red"), strict=True))
    styles = {"shell": "-", "collision": "--"}
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5))
    for (kind, method), r in results.items():
        c = r["curve"]
        kw = {"color": colours[kind], "ls": styles[method], "lw": 1.3,
              "label": f"{kind}, {method}"}
        axes[0, 0].plot(c["vertices"], c["ratio"], **kw)
        axes[0, 1].plot(c["step"], c["ratio"], **kw)
        axes[1, 0].plot(c["vertices"], c["theta2"], **kw)
        axes[1, 1].plot(c["step"], c["theta2"], **kw)
    for ax in axes[:, 0]:
        ax.set_xscale("log")
        ax.set_xlabel("vertices")
    for ax in axes[:, 1]:
        ax.set_xlabel("step")
    for ax in axes[0]:
        ax.set_ylabel("area / projected area (relative to the initial mesh)")
        ax.axhline(ONSET_RATIO, color="grey", lw=0.8, ls=":")
    for ax in axes[1]:
        ax.set_ylabel("mean θ² (rad²)")
    axes[0, 0].legend(fontsize=7, ncol=2)
    fig.suptitle("buckling: Cabbage-Shell (solid) and Cabbage-Collision (dashed), default "
                 "parameters, canonical initial meshes", fontsize=10)
    fig.tight_layout()
    fig.savefig(IMG / "method_buckling.png", dpi=100)
    plt.close(fig)

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4))
    edges = np.geomspace(600, 10000, 13)
    for (kind, method), r in results.items():
        c = r["curve"]
        n = np.asarray(c["vertices"][1:], dtype=float)
        ms = np.asarray(c["cpu_ms"][1:], dtype=float)
        kw = {"color": colours[kind], "ls": styles[method], "lw": 1.3,
              "label": f"{kind}, {method}"}
        # median per logarithmic bin of vertex counts: steps that refresh the geodesics cost
        # several times more than the others and would hide the trend
        mid, med = [], []
        for lo, hi in zip(edges[:-1], edges[1:], strict=True):
            sel = (n >= lo) & (n < hi)
            if sel.any():
                mid.append(np.sqrt(lo * hi))
                med.append(np.median(ms[sel]))
        ax.plot(mid, med, marker="o", ms=3, **kw)
        bx.plot(n, np.cumsum(ms) / 1e3, **kw)
    for a in (ax, bx):
        a.set_xscale("log")
        a.set_xlabel("vertices")
    ax.set_yscale("log")
    ax.set_ylabel("CPU ms per step, median per size bin")
    ax.set_title("cost per step (one thread, crossing guard on)", fontsize=10)
    bx.set_ylabel("CPU seconds from the start")
    bx.set_title("cost of growing to that size", fontsize=10)
    bx.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(IMG / "method_cost.png", dpi=100)
    plt.close(fig)


#: shipped scenes that use the collision method
SCENES = ("savoy", "anemone")


def render_scenes() -> dict:
    from cabbage.scene import Scene

    out = {}
    for name in SCENES:
        scene = Scene.load(ROOT.parent / "assets" / "scenes" / f"{name}.toml")
        sim = scene.build()
        c = time.process_time()
        sim.run(max_vertices=scene.max_vertices, max_steps=scene.max_steps)
        s = sim.snapshot()
        m = mesh_metrics(s.V, s.F)
        out[name] = {"steps": sim.step_count, "vertices": s.n_vertices,
                     "cpu_seconds": time.process_time() - c,
                     "area_over_projected": m["area"] / projected_area(s.V, s.F),
                     **{k: m[k] for k in ("face_quality_mean", "dihedral_sq_mean",
                                          "valence_mean", "self_intersecting_faces")}}
        render_mesh(s.V, s.F, IMG / f"scene_{name}.png", s.growth,
                    boundary_edges=s.boundary_edges,
                    title=f"{name}.toml: step {sim.step_count}, {s.n_vertices:,} vertices")
        print(name, json.dumps(out[name]), flush=True)
    (OUT / "scenes.json").write_text(json.dumps(out, indent=1))
    return out


def main() -> None:
    import sys

    IMG.mkdir(exist_ok=True)
    OUT.mkdir(parents=True, exist_ok=True)
    print(f"NUMBA_NUM_THREADS={os.environ.get('NUMBA_NUM_THREADS', '(all)')}, load average "
          f"{os.getloadavg()[0]:.1f}", flush=True)
    if "--scenes-only" in sys.argv[1:]:
        render_scenes()
        return
    if "--replot" in sys.argv[1:]:  # from the saved curves, no growth
        curves = json.loads((OUT / "curves.json").read_text())
        summary = json.loads((OUT / "summary.json").read_text())
        results = {}
        for key, curve in curves.items():
            kind, method = key.split("/")
            summary[key]["onset"] = onsets(curve)
            results[(kind, method)] = {"curve": curve}
        plot(results)
        (OUT / "summary.json").write_text(json.dumps(summary, indent=1))
        return
    warm = Simulation.from_arrays(*make_shape("disk"), params=Params(method="collision"))
    warm.run(max_steps=2)
    results = {}
    for kind in SHAPES:
        for method in METHODS:
            results[(kind, method)] = r = grow(kind, method)
            print(kind, method, json.dumps({"finals": r["finals"], "onset": r["onset"]}),
                  flush=True)
    plot(results)
    (OUT / "curves.json").write_text(json.dumps(
        {f"{k}/{m}": r["curve"] for (k, m), r in results.items()}))
    (OUT / "summary.json").write_text(json.dumps(
        {f"{k}/{m}": {"finals": r["finals"], "onset": r["onset"]}
         for (k, m), r in results.items()}, indent=1))
    render_scenes()
    print(f"load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
