"""Benchmark of corrective collision (SPEC section 1, stage 7) on wavy sheets.

Prints the time per call at about 3k, 10k, 30k and 100k vertices for the broad phase
(``build_hash``), the narrow phase (``collision_forces``: eq. 10-11 over the hash) and the whole
``corrective_collision`` pass (normals, tangent radii, hash, forces, smoothing).  Two scenes:

* ``wavy``: one buckled sheet, ``z = 2 sin(x / 3) sin(y / 4)`` over a triangular lattice of edge
  ``L0`` (a few contacts: none between non-adjacent vertices of a smooth surface);
* ``layers``: the same sheet and a copy 0.15 ``L0`` above it, split evenly (every vertex is in
  contact: the worst case).

Run from the repository root: ``python benchmarks/bench_collision.py``.  Timings are the
fastest of several calls after a warm-up call (numba compile excluded).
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


CLOCK = time.perf_counter


def best_time(fn, repeats: int) -> float:
    """Fastest of ``repeats`` calls, ms (the minimum is robust to other load on the machine)."""
    fn()  # warm-up (compile, caches)
    ts = []
    for _ in range(repeats):
        t0 = CLOCK()
        fn()
        ts.append(CLOCK() - t0)
    return 1e3 * min(ts)


def main() -> None:
    print(
        f"{'scene':8s} {'n':>7s} {'pairs':>7s} {'broad ms':>9s} {'narrow ms':>10s} {'total ms':>9s}"
    )
    for kind in ("wavy", "layers"):
        for n_target in (3_000, 10_000, 30_000, 100_000):
            V, F = scene(kind, n_target)
            n = V.shape[0]
            E = edge_table(F, n).E
            ptr, idx = csr_one_ring(E, n)
            fptr, fidx = csr_vertex_faces(F, n)
            N = vertex_normals(V, F, fptr, fidx)
            rt = tangent_radii(V, ptr, idx, 0.9)
            reach = CELL_PER_REACH * max(0.25, float(rt.max()))
            repeats = 20 if n <= 30_000 else 7
            grid = build_hash(V, reach)
            res = corrective_collision(V, F, E, ptr, idx, fptr, fidx, 0.25, 0.9, 0.3)
            t_broad = best_time(lambda V=V, reach=reach: build_hash(V, reach), repeats)
            t_narrow = best_time(
                lambda V=V, N=N, ptr=ptr, idx=idx, rt=rt, grid=grid: collision_forces(
                    V, N, ptr, idx, 0.25, rt, 0.3, grid
                ),
                repeats,
            )
            t_total = best_time(
                lambda V=V, F=F, E=E, ptr=ptr, idx=idx, fptr=fptr, fidx=fidx: corrective_collision(
                    V, F, E, ptr, idx, fptr, fidx, 0.25, 0.9, 0.3
                ),
                repeats,
            )
            print(
                f"{kind:8s} {n:7d} {res.n_pairs:7d} {t_broad:9.2f} {t_narrow:10.2f} {t_total:9.2f}"
            )


if __name__ == "__main__":
    main()
