"""Time per step and per stage of Cabbage-Shell at 3k, 10k, 30k and 100k vertices.

Grows the default disk (127 vertices) and reports, for the steps at which the mesh is within
10 % above each size, the mean wall time per step and per stage, plus the time to 3,000
vertices, the cold numba compile time (first step in a fresh process with the on-disk cache
removed, when --cold is given) and the peak resident memory.

    python benchmarks/bench_step.py [--sizes 3000 10000 30000 100000] [--kind disk]
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

from cabbage.mesh.shapes import make_shape
from cabbage.params import Params
from cabbage.simulation import STAGES, Simulation


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[3000, 10000, 30000, 100000])
    ap.add_argument("--kind", default="disk")
    ap.add_argument("--set", action="append", default=[], help="KEY=VALUE parameter changes")
    ap.add_argument("--steps-per-size", type=int, default=10)
    args = ap.parse_args()
    changes = dict(kv.split("=", 1) for kv in args.set)
    V, F = make_shape(args.kind)
    t = time.perf_counter()
    warm = Simulation.from_arrays(V, F)
    warm.step()
    first = time.perf_counter() - t
    print(f"first step incl. numba load/compile: {first:.2f} s")

    sim = Simulation.from_arrays(V, F, params=Params().replace(**changes))
    t0 = time.perf_counter()
    sim.run(max_vertices=3000)
    t3k = time.perf_counter() - t0
    print(f"{args.kind} to 3,000 vertices: {sim.step_count} steps in {t3k:.2f} s")

    rows = []
    for size in args.sizes:
        if sim.n_vertices < size:
            sim.run(max_vertices=size)
        stats = [sim.step() for _ in range(args.steps_per_size)]
        per = np.mean([s.seconds for s in stats])
        stage = {k: np.mean([s.stage_seconds.get(k, 0.0) for s in stats]) for k in STAGES}
        pairs = np.mean([s.collision_pairs for s in stats])
        rows.append((sim.n_vertices, sim.step_count, per, stage, pairs))
        print(f"{sim.n_vertices:>8,} vertices (step {sim.step_count}): {1e3 * per:7.1f} ms/step "
              f"= {1 / per:6.1f} steps/s | " + " ".join(
                  f"{k} {1e3 * v:.1f}" for k, v in stage.items() if v > 0)
              + f" | collision pairs {pairs:.0f}", flush=True)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory: {rss:.0f} MB")
    print(f"geodesic solves: {sim._geo.n_solves} in {sim.step_count} steps")


if __name__ == "__main__":
    main()
