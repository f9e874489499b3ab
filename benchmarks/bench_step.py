"""Time per step of Cabbage-Shell at 3k, 10k, 30k and 100k vertices, with and without the
crossing guard, and as the previous release stepped (no guard, no memory reordering).

Each variant grows the default disk (127 vertices) on its own; for the steps at which the mesh
is within 10 % above each size it reports the mean wall time per step (both cores, as users
run it), the CPU time per step (the sum over threads: what a loaded machine cannot hide) and
the time by stage.  Also the time to 3,000 vertices, the crossing guard's repair rounds, the
cold numba compile time (``--cold``) and the peak resident memory.

    python benchmarks/bench_step.py [--sizes 3000 10000 30000 100000] [--kind disk]
        [--variants previous unguarded guarded] [--steps-per-size 10]

``previous`` is today's engine with the two things this release added switched off: the
crossing guard (``crossing_guard = false``) and the renumbering of the mesh along a Morton
curve as it grows (``cabbage.simulation.REORDER_GROWTH``), which is what the previous release
ran.  ``unguarded`` keeps the renumbering, ``guarded`` is the default.
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np

import cabbage.simulation as simulation
from cabbage.mesh.shapes import make_shape
from cabbage.params import Params
from cabbage.simulation import STAGES, Simulation

VARIANTS = {
    "previous": {"crossing_guard": False, "reorder": False},
    "unguarded": {"crossing_guard": False, "reorder": True},
    "guarded": {"crossing_guard": True, "reorder": True},
}


def run_variant(name: str, kind: str, sizes: list[int], steps_per_size: int,
                changes: dict[str, str]) -> list[dict]:
    spec = VARIANTS[name]
    simulation.REORDER_GROWTH = 1.1 if spec["reorder"] else float("inf")
    V, F = make_shape(kind)
    params = Params().replace(crossing_guard=spec["crossing_guard"], **changes)
    sim = Simulation.from_arrays(V, F, params=params)
    t0 = time.perf_counter()
    sim.run(max_vertices=3000)
    t3k = time.perf_counter() - t0
    print(f"[{name}] {kind} to 3,000 vertices: {sim.step_count} steps in {t3k:.2f} s",
          flush=True)
    rows = []
    for size in sizes:
        if sim.n_vertices < size:
            sim.run(max_vertices=size)
        wall, cpu, stats = [], [], []
        for _ in range(steps_per_size):
            c = time.process_time()
            w = time.perf_counter()
            stats.append(sim.step())
            wall.append(time.perf_counter() - w)
            cpu.append(time.process_time() - c)
        stage = {k: float(np.mean([s.stage_seconds.get(k, 0.0) for s in stats])) for k in STAGES}
        row = {
            "variant": name, "size": size, "vertices": sim.n_vertices, "step": sim.step_count,
            "wall": float(np.mean(wall)), "cpu": float(np.mean(cpu)), "stage": stage,
            "rounds": int(sum(s.guard_rounds for s in stats)),
            "queried": float(np.mean([s.guard_queried for s in stats])),
        }
        rows.append(row)
        print(f"[{name}] {row['vertices']:>8,} vertices (step {row['step']}): "
              f"{1e3 * row['wall']:7.1f} ms/step wall = {1 / row['wall']:6.1f} steps/s, "
              f"{1e3 * row['cpu']:7.1f} ms CPU | "
              + " ".join(f"{k} {1e3 * v:.1f}" for k, v in stage.items() if v > 0)
              + (f" | guard rounds {row['rounds']}, searched {row['queried']:.0f}"
                 if spec["crossing_guard"] else ""), flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[3000, 10000, 30000, 100000])
    ap.add_argument("--kind", default="disk")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--set", action="append", default=[], help="KEY=VALUE parameter changes")
    ap.add_argument("--steps-per-size", type=int, default=10)
    args = ap.parse_args()
    changes = dict(kv.split("=", 1) for kv in args.set)
    V, F = make_shape(args.kind)
    t = time.perf_counter()
    Simulation.from_arrays(V, F).step()
    print(f"first step incl. numba load/compile: {time.perf_counter() - t:.2f} s")
    table = {}
    for name in args.variants:
        for row in run_variant(name, args.kind, args.sizes, args.steps_per_size, changes):
            table[(name, row["size"])] = row
    print("\nper size: wall ms/step (CPU ms/step), and the ratios")
    print("| size | " + " | ".join(args.variants) + " | guarded / unguarded | guarded / "
          "previous |")
    for size in args.sizes:
        cells = []
        for name in args.variants:
            r = table.get((name, size))
            cells.append(f"{1e3 * r['wall']:.1f} ({1e3 * r['cpu']:.1f})" if r else "-")
        g, u, p = (table.get((k, size)) for k in ("guarded", "unguarded", "previous"))
        ratio_u = f"{g['wall'] / u['wall']:.2f} ({g['cpu'] / u['cpu']:.2f})" if g and u else "-"
        ratio_p = f"{g['wall'] / p['wall']:.2f} ({g['cpu'] / p['cpu']:.2f})" if g and p else "-"
        print(f"| {size:,} | " + " | ".join(cells) + f" | {ratio_u} | {ratio_p} |")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory: {rss:.0f} MB")


if __name__ == "__main__":
    main()
