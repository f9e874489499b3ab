"""Time per call of the force and smoothing kernels on noisy triangulated grids.

Run ``python benchmarks/bench_forces.py`` from the repository root.  Meshes of about 3k, 10k,
30k and 100k vertices (a square grid of unit spacing with alternating diagonals and 0.1 of 3D
noise); each kernel is compiled once beforehand, then timed as the best of several repeats of
a batch of calls.  Printed: wall-clock milliseconds per call, launcher overhead included, and
in parentheses the process CPU milliseconds (closer to the kernel's own cost when other jobs
share the machine; the kernels are single-threaded).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from cabbage.forces.bending import add_bending_forces, bending_energy, dihedral_angles
from cabbage.forces.external import add_gravity, add_torque
from cabbage.forces.stretch import add_stretch_forces, stretch_energy
from cabbage.mesh.adjacency import (
    boundary_neighbours,
    boundary_vertex_mask,
    csr_vertex_faces,
    edge_table,
)
from cabbage.smoothing import smooth, smooth_boundary, smooth_odt


def noisy_grid(n_target: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    side = int(round(np.sqrt(n_target)))
    x, y = np.meshgrid(np.arange(side, dtype=float), np.arange(side, dtype=float), indexing="ij")
    V = np.stack([x.ravel(), y.ravel(), np.zeros(side * side)], axis=1)
    V += 0.1 * np.random.default_rng(seed).normal(size=V.shape)
    i, j = np.meshgrid(np.arange(side - 1), np.arange(side - 1), indexing="ij")
    i, j = i.ravel(), j.ravel()
    a, b, c, d = i * side + j, (i + 1) * side + j, (i + 1) * side + j + 1, i * side + j + 1
    odd = (i + j) % 2 == 1
    F = np.concatenate(
        [
            np.stack([a, b, np.where(odd, c, d)], axis=1),
            np.stack([np.where(odd, a, b), c, d], axis=1),
        ]
    )
    return V, F.astype(np.int64)


def best_ms(
    fn: Callable[[], object], min_time: float = 0.2, repeats: int = 3
) -> tuple[float, float]:
    """Best wall-clock and process-CPU milliseconds per call over ``repeats`` batches."""
    fn()  # compile / warm caches
    calls = 1
    while True:
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        if time.perf_counter() - t0 >= min_time / repeats or calls >= 1 << 14:
            break
        calls *= 2
    wall = cpu = np.inf
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(calls):
            fn()
        wall = min(wall, (time.perf_counter() - t0) / calls)
        cpu = min(cpu, (time.process_time() - c0) / calls)
    return 1e3 * wall, 1e3 * cpu


def time_size(size: int) -> tuple[int, int, int, dict[str, tuple[float, float]]]:
    """Milliseconds per call of every kernel on a noisy grid of about ``size`` vertices."""
    V, F = noisy_grid(size)
    n = V.shape[0]
    t = edge_table(F, n)
    E, EO = t.E, t.EO
    vb = boundary_vertex_mask(t.E, t.EF, n)
    bnbr = boundary_neighbours(t.E, t.EF, n)
    fptr, fidx = csr_vertex_faces(F, n)
    g = np.random.default_rng(1).uniform(size=n)
    out = np.zeros_like(V)
    sm = V.copy()
    down = np.array([0.0, 0.0, -1.0])
    centre = V.mean(axis=0)
    kernels = {
        "stretch_energy": lambda: stretch_energy(V, E, 1.0, 2.0),
        "add_stretch_forces": lambda: add_stretch_forces(V, E, 1.0, 2.0, out),
        "dihedral_angles": lambda: dihedral_angles(V, E, EO),
        "bending_energy": lambda: bending_energy(V, E, EO, 0.01, 1.0),
        "add_bending_forces": lambda: add_bending_forces(V, E, EO, 0.01, 1.0, out),
        "add_gravity": lambda: add_gravity(g, 0.1, down, out),
        "add_torque": lambda: add_torque(V, g, 0.1, centre, down, out),
        "smooth_boundary": lambda: smooth_boundary(V, bnbr, 0.08, None, sm),
        "smooth_odt": lambda: smooth_odt(V, F, vb, fptr, fidx, 0.75, None, sm),
        "smooth": lambda: smooth(V, F, vb, bnbr, fptr, fidx, 0.75, 0.08),
    }
    return n, E.shape[0], F.shape[0], {k: best_ms(f) for k, f in kernels.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[3_000, 10_000, 30_000, 100_000])
    args = parser.parse_args()

    rows = [time_size(size) for size in args.sizes]

    names = list(rows[0][3])
    print(f"{'kernel':<20}" + "".join(f"{f'{r[0]} v':>16}" for r in rows))
    print(f"{'(edges, faces)':<20}" + "".join(f"{f'{r[1]},{r[2]}':>16}" for r in rows))
    for name in names:
        cells = (f"{r[3][name][0]:.2f} ({r[3][name][1]:.2f})" for r in rows)
        print(f"{name:<20}" + "".join(f"{c:>16}" for c in cells))


if __name__ == "__main__":
    main()
