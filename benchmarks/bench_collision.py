"""Benchmark of corrective collision (SPEC section 1, stage 7) on wavy sheets.

Prints the time per call at about 3k, 10k, 30k and 100k vertices for the broad phase
(``build_hash``), the narrow phase (``collision_forces``: eq. 10-11 over the hash) and the whole
``corrective_collision`` pass (normals, tangent radii, hash, forces, smoothing).  Two scenes:

* ``wavy``: one buckled sheet, ``z = 2 sin(x / 3) sin(y / 4)`` over a triangular lattice of edge
  ``L0``: a smooth surface does not collide with itself, the common case (no contacts);
* ``layers``: the same sheet and a copy 0.15 ``L0`` above it, split evenly (every vertex is in
  contact: the worst case).

Run from the repository root: ``python benchmarks/bench_collision.py``.  Each figure is the
fastest of several calls after a warm-up call (numba compile excluded), as wall-clock time and
as the CPU time of the calling thread (the kernels are serial; on a machine shared with other
work the CPU time is the figure that does not depend on how long the thread waited for a core).
"""

from __future__ import annotations

import time

import numpy as np

from cabbage.collision.corrective import (
    CELL_PER_REACH,
    collision_forces,
    corrective_collision,
    tangent_radii,
)
from cabbage.collision.spatial_hash import build_hash
from cabbage.mesh.adjacency import csr_one_ring, csr_vertex_faces, edge_table, vertex_normals


def wavy_sheet(n_target: int, z_offset: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A triangular lattice of about ``n_target`` vertices, edge 1, buckled in z."""
    side = max(int(round(np.sqrt(n_target * np.sqrt(3) / 2))), 2)
    nx = side
    ny = max(int(round(n_target / nx)), 2)
    j, i = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    x = (i + 0.5 * (j % 2)).ravel().astype(float)
    y = (j * np.sqrt(3) / 2).ravel()
    z = 2.0 * np.sin(x / 3.0) * np.sin(y / 4.0) + z_offset
    V = np.stack([x, y, z], axis=1)
    jj, ii = np.meshgrid(np.arange(ny - 1), np.arange(nx - 1), indexing="ij")
    a = (jj * nx + ii).ravel()
    b, c = a + 1, a + nx
    d = c + 1
    even = (jj.ravel() % 2) == 0
    F1 = np.where(even[:, None], np.stack([a, b, c], 1), np.stack([a, b, d], 1))
    F2 = np.where(even[:, None], np.stack([b, d, c], 1), np.stack([a, d, c], 1))
    return V, np.vstack([F1, F2]).astype(np.int64)


def scene(kind: str, n_target: int) -> tuple[np.ndarray, np.ndarray]:
    if kind == "wavy":
        return wavy_sheet(n_target)
    V1, F1 = wavy_sheet(n_target // 2)
    V2, F2 = wavy_sheet(n_target // 2, z_offset=0.15)
    return np.vstack([V1, V2]), np.vstack([F1, F2 + V1.shape[0]])


def best_time(fn, repeats: int) -> tuple[float, float]:
    """Fastest of ``repeats`` calls in ms, as (wall clock, CPU time of this thread).

    The minimum is the figure least disturbed by other load; the thread's CPU time leaves out
    the time the thread waited for a core, so on a shared machine it is the fairer number.
    """
    fn()  # warm-up (compile, caches)
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.thread_time()
        fn()
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - t0)
    return 1e3 * min(wall), 1e3 * min(cpu)


def main() -> None:
    print("time per call in ms, wall / CPU (the fastest of several calls, numba compile excluded)")
    print("  broad  = build_hash;  narrow = collision_forces (eq. 10-11 over the hash);")
    print("  total  = corrective_collision (normals, radii, hash, forces, response);")
    print("  total* = the same with precomputed normals passed in")
    head = ("scene", "n", "pairs", "broad", "narrow", "total", "total*")
    print(f"{head[0]:7s} {head[1]:>7s} {head[2]:>6s}" + "".join(f" {h:>13s}" for h in head[3:]))
    for kind in ("wavy", "layers"):
        for n_target in (3_000, 10_000, 30_000, 100_000):
            V, F = scene(kind, n_target)
            n = V.shape[0]
            E = edge_table(F, n).E
            ptr, idx = csr_one_ring(E, n)
            fptr, fidx = csr_vertex_faces(F, n)
            N = vertex_normals(V, F, fptr, fidx)
            rt = tangent_radii(V, ptr, idx, 0.9)
            cell = CELL_PER_REACH * max(0.25, float(rt.max()))
            grid = build_hash(V, cell)
            args = (V, F, E, ptr, idx, fptr, fidx, 0.25, 0.9, 0.3)
            res = corrective_collision(*args)
            reps = 15 if n <= 30_000 else 7
            times = [
                best_time(lambda: build_hash(V, cell), reps),  # noqa: B023 - called right here
                best_time(lambda: collision_forces(V, N, ptr, idx, 0.25, rt, 0.3, grid), reps),  # noqa: B023
                best_time(lambda: corrective_collision(*args), reps),  # noqa: B023
                best_time(lambda: corrective_collision(*args, normals=N), reps),  # noqa: B023
            ]
            cols = "".join(f" {w:6.1f} /{c:5.1f}" for w, c in times)
            print(f"{kind:7s} {n:7d} {res.n_pairs:6d}{cols}")


if __name__ == "__main__":
    main()
