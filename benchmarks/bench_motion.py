"""How far the growing surface moves in a step: what certificates carried from step to step
could rely on (docs/results.md, "How far the surface moves in a step").

Grows the default disk (the default parameters, crossing guard on) to ``--size`` vertices, then
follows every vertex by its persistent id over ``--steps`` further steps and prints, after each
step, against the state it started from (units of the rest length L0):

* the vertices born since (splits);
* the displacement of the vertices still there: median, 90th and 99th percentile, and the
  share that moved more than the crossing guard's slack (``GUARD_SLACK``);
* the change of each edge vector over its length (median, 90th percentile);
* per vertex the largest such change over the edges at it (its fan): the share above 10 %
  and above 20 %.

    python benchmarks/bench_motion.py [--size 30000] [--steps 4] [--kind disk]
"""

from __future__ import annotations

import argparse

import numpy as np

from cabbage.mesh.shapes import make_shape
from cabbage.simulation import GUARD_SLACK, Simulation


def _edges(F: np.ndarray) -> np.ndarray:
    E = np.sort(np.vstack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    return np.unique(E, axis=0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=int, default=30_000, help="grow to this many vertices first")
    ap.add_argument("--steps", type=int, default=4, help="steps to follow after that")
    ap.add_argument("--kind", default="disk", help="initial shape (cabbage.mesh.shapes)")
    args = ap.parse_args()
    if args.size < 200 or args.steps < 1:
        ap.error("--size must be >= 200 and --steps >= 1")
    V, F = make_shape(args.kind)
    sim = Simulation.from_arrays(V, F)
    sim.run(max_vertices=args.size)
    m = sim.mesh
    ids0 = m.vid[: m.nv].copy()
    V0 = m.V[: m.nv].copy()
    E = _edges(m.F[: m.nf])
    length = np.linalg.norm(V0[E[:, 1]] - V0[E[:, 0]], axis=1)
    print(f"{args.kind} grown to {m.nv:,} vertices (step {sim.step_count}); edge length median "
          f"{np.median(length):.3f} L0")
    print("after | new | displacement median / p90 / p99 (L0) | moved > slack | "
          "edge change / length median / p90 | fans > 10 % / > 20 %")
    for k in range(1, args.steps + 1):
        sim.step()
        ids = m.vid[: m.nv]
        where = np.full(max(int(ids.max()), int(ids0.max())) + 1, -1, dtype=np.int64)
        where[ids] = np.arange(ids.size)
        now = where[ids0]
        kept = now >= 0
        V1 = m.V[: m.nv]
        disp = np.linalg.norm(V1[now[kept]] - V0[kept], axis=1)
        ok = kept[E[:, 0]] & kept[E[:, 1]]
        a, b = E[ok, 0], E[ok, 1]
        change = np.linalg.norm((V1[now[b]] - V1[now[a]]) - (V0[b] - V0[a]), axis=1) / length[ok]
        fan = np.zeros(V0.shape[0])
        np.maximum.at(fan, a, change)
        np.maximum.at(fan, b, change)
        fan = fan[kept]
        p50, p90, p99 = np.percentile(disp, [50, 90, 99])
        print(f"{k:5d} | {ids.size - int(kept.sum()):,} | {p50:.4f} / {p90:.4f} / {p99:.4f} | "
              f"{np.mean(disp > GUARD_SLACK):.1%} | {np.median(change):.3f} / "
              f"{np.percentile(change, 90):.3f} | {np.mean(fan > 0.1):.1%} / "
              f"{np.mean(fan > 0.2):.1%}")


if __name__ == "__main__":
    main()
