"""Grow each initial shape and render pictures for docs/results.md.

    python docs/make_growth_figures.py            # writes docs/img/growth_*.png
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from cabbage.mesh.shapes import SHAPES, make_shape
from cabbage.metrics import mesh_metrics
from cabbage.params import Params
from cabbage.render import render_mesh
from cabbage.simulation import Simulation

OUT = Path(__file__).parent / "img"


def main() -> None:
    OUT.mkdir(exist_ok=True)
    table = {}
    for kind in SHAPES:
        V, F = make_shape(kind)
        sim = Simulation.from_arrays(V, F, params=Params())
        for target in (3000, 15000) if kind == "disk" else (3000, 10000):
            t = time.perf_counter()
            sim.run(max_vertices=target)
            s = sim.snapshot()
            m = mesh_metrics(s.V, s.F)
            table[f"{kind}-{target}"] = {
                "steps": sim.step_count,
                "seconds": round(time.perf_counter() - t, 2),
                **{k: m[k] for k in ("vertices", "self_intersecting_faces", "face_quality_mean",
                                     "dihedral_sq_mean", "valence_mean", "area")},
            }
            render_mesh(s.V, s.F, OUT / f"growth_{kind}_{target}.png", s.growth,
                        boundary_edges=s.boundary_edges,
                        title=f"{kind}, step {sim.step_count}, {s.n_vertices:,} vertices")
            print(kind, target, table[f"{kind}-{target}"], flush=True)
    (OUT / "growth_metrics.json").write_text(json.dumps(table, indent=1))


if __name__ == "__main__":
    main()
