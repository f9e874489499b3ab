"""Cost of the topology operations on a large mesh (issue: engine foundation).

Builds a jittered triangulated grid of about 100k vertices and times, each as one numba pass:
splits (every edge), Delaunay flips (after a jitter that breaks the Delaunay property),
collapses of short edges, ear removal, compaction, and the edge tables the force stages derive.
Prints operations per second.

    python benchmarks/bench_ops.py [--vertices 100000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from cabbage.mesh import ops
from cabbage.mesh.surface import SurfaceMesh, edges_from_corners


def grid(n_target: int, jitter: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    side = int(np.sqrt(n_target))
    i, j = np.meshgrid(np.arange(side), np.arange(side))
    x = i + 0.5 * (j % 2)
    y = j * np.sqrt(3) / 2
    V = np.stack([x.ravel(), y.ravel(), np.zeros(side * side)], axis=1).astype(float)
    rng = np.random.default_rng(seed)
    V[:, :2] += jitter * rng.standard_normal((V.shape[0], 2))
    idx = np.arange(side * side).reshape(side, side)
    a, b = idx[:-1, :-1], idx[:-1, 1:]
    c, d = idx[1:, :-1], idx[1:, 1:]
    even = (np.arange(side - 1) % 2 == 0)[:, None]
    f1 = np.where(even[..., None], np.stack([a, b, c], -1), np.stack([a, b, d], -1))
    f2 = np.where(even[..., None], np.stack([b, d, c], -1), np.stack([a, d, c], -1))
    F = np.concatenate([f1.reshape(-1, 3), f2.reshape(-1, 3)]).astype(np.int64)
    return V, F


def timed(label: str, fn, count_label: str) -> None:
    t = time.perf_counter()
    n = fn()
    dt = time.perf_counter() - t
    rate = n / dt if dt > 0 else float("inf")
    print(f"{label:<34} {n:>9,} {count_label:<11} {1e3 * dt:9.1f} ms  {rate:>12,.0f} /s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vertices", type=int, default=100_000)
    args = ap.parse_args()
    # warm the numba cache on a small mesh
    V, F = grid(400, 0.1)
    m = SurfaceMesh.from_arrays(V, F)
    ops.mesh_split_pass(m, 0.5, 1.0)
    ops.mesh_flip_pass(m)
    ops.mesh_collapse_pass(m, 0.3)
    ops.mesh_ear_pass(m)
    m.compact()
    edges_from_corners(m.F, m.O, np.int64(m.nf))

    V, F = grid(args.vertices, 0.12)
    t = time.perf_counter()
    m = SurfaceMesh.from_arrays(V, F)
    print(f"mesh: {m.nv:,} vertices, {m.nf:,} faces; from_arrays "
          f"{1e3 * (time.perf_counter() - t):.0f} ms")
    base = m.copy()
    timed("split pass (every edge)", lambda: ops.mesh_split_pass(m, 0.01, 1.0), "splits")
    m = base.copy()
    timed("Delaunay flip pass", lambda: ops.mesh_flip_pass(m), "flips")
    timed("collapse pass (edges < 0.75 L0)", lambda: ops.mesh_collapse_pass(m, 0.75), "collapses")
    timed("ear pass", lambda: ops.mesh_ear_pass(m), "ears")

    def compact() -> int:
        m.compact()
        return m.nv

    timed("compact", compact, "vertices")
    timed("edge tables from corners",
          lambda: edges_from_corners(m.F, m.O, np.int64(m.nf))[0].shape[0], "edges")
    # single-operation cost through the Python wrapper (what a script calling ops pays)
    m = base.copy()
    rng = np.random.default_rng(1)
    corners = 3 * rng.integers(0, m.nf, 2000)

    def singles() -> int:
        return sum(ops.mesh_split_edge(m, int(c)) >= 0 for c in corners)

    timed("mesh_split_edge x2000 (Python)", singles, "splits")


if __name__ == "__main__":
    main()
