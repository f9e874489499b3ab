"""Benchmark of exact self-intersection detection (``cabbage.intersect``).

Prints the time per call of ``self_intersecting_faces`` and ``any_self_intersection`` at about
5k, 50k and 150k faces on three scenes, none of which self-intersects, then the time of the
whole ``mesh_metrics`` on the first scene:

* ``ruffled``: the typical grown sheet -- a jittered triangular lattice of edge 1 cut to a disk,
  buckled out of plane with ruffles whose amplitude grows toward the rim and small bumps (mean
  squared dihedral angle about 0.015 rad^2; SPEC section 1 expects about 0.02 of grown meshes);
* ``layers``: two copies of the ruffled sheet 0.15 apart (every face has close neighbours from
  the other sheet, so the broad phase passes many more pairs to the exact test);
* ``tilted-flat``: a flat lattice rotated off the coordinate axes, so that adjacent faces are
  coplanar only up to rounding and their orientation tests fall through the floating-point
  filter to exact expansion arithmetic (the worst case of the predicates).

Run from the repository root: ``python benchmarks/bench_intersect.py``.  Each number is the
fastest of several calls after a warm-up call (numba compile excluded), as wall time and as
process CPU time; the minimum is robust to other load on the machine.
"""

from __future__ import annotations

import os
import time

import numpy as np

from cabbage.intersect import any_self_intersection, self_intersecting_faces
from cabbage.metrics import mesh_metrics


def lattice_disk(n_faces: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A jittered triangular lattice of edge 1 cut to a disk of about ``n_faces`` faces."""
    rng = np.random.default_rng(seed)
    radius = np.sqrt(n_faces * np.sqrt(3) / 4 / np.pi)  # face area sqrt(3)/4
    side = int(2 * radius) + 3
    j, i = np.meshgrid(np.arange(side), np.arange(side), indexing="ij")
    x = (i + 0.5 * (j % 2)).ravel() - side / 2
    y = (j * np.sqrt(3) / 2).ravel() - side * np.sqrt(3) / 4
    V = np.stack([x, y, np.zeros_like(x)], axis=1)
    V[:, :2] += rng.uniform(-0.1, 0.1, (V.shape[0], 2))
    jj, ii = np.meshgrid(np.arange(side - 1), np.arange(side - 1), indexing="ij")
    a = (jj * side + ii).ravel()
    b, c = a + 1, a + side
    d = c + 1
    even = (jj.ravel() % 2) == 0
    F1 = np.where(even[:, None], np.stack([a, b, c], 1), np.stack([a, b, d], 1))
    F2 = np.where(even[:, None], np.stack([b, d, c], 1), np.stack([a, d, c], 1))
    F = np.vstack([F1, F2])
    keep = np.linalg.norm(V[F, :2].mean(axis=1), axis=1) < radius
    F = F[keep]
    used = np.unique(F)
    remap = np.full(V.shape[0], -1)
    remap[used] = np.arange(used.size)
    return V[used], remap[F].astype(np.int64)


def ruffled(n_faces: int) -> tuple[np.ndarray, np.ndarray]:
    V, F = lattice_disk(n_faces)
    rng = np.random.default_rng(1)
    x, y = V[:, 0], V[:, 1]
    r = np.hypot(x, y)
    t = np.arctan2(y, x)
    u = r / r.max()
    # A graph z(x, y), hence embedded: two families of rim ruffles growing toward the rim on a
    # shallow bowl, bumps of wavelength about 13 edges, and a little vertex noise.  Mean squared
    # dihedral angle about 0.015 rad^2, face quality about 0.98, as grown meshes have.
    V[:, 2] = (
        0.04 * r * u * np.sin(7 * t)
        + 0.02 * r * u**2 * np.sin(19 * t + 1.0)
        + 0.0005 * r**2
        + 1.5 * (0.3 + 0.7 * u**2) * np.sin(x / 2) * np.sin(y / 2.3)
        + rng.uniform(-0.06, 0.06, len(V))
    )
    return V, F


def layers(n_faces: int) -> tuple[np.ndarray, np.ndarray]:
    V, F = ruffled(n_faces // 2)
    return np.vstack([V, V + [0, 0, 0.15]]), np.vstack([F, F + V.shape[0]])


def tilted_flat(n_faces: int) -> tuple[np.ndarray, np.ndarray]:
    V, F = lattice_disk(n_faces)
    c, s = np.cos(0.7), np.sin(0.7)
    R = np.array([[1, 0, 0], [0, c, -s], [0, s, c]]) @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return V @ R.T + [0.1, 0.2, 0.3], F


SCENES = {"ruffled": ruffled, "layers": layers, "tilted-flat": tilted_flat}


def best_time(fn, repeats: int) -> tuple[float, float]:
    """Fastest of ``repeats`` calls after a warm-up: (wall ms, process CPU ms).

    On a machine shared with other jobs the CPU time (``time.process_time``) is the better
    measure of the work done; on an idle machine the two agree (the kernels are serial).
    """
    fn()
    wall = cpu = np.inf
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall = min(wall, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return 1e3 * wall, 1e3 * cpu


def main() -> None:
    print(f"load average: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    head = ("scene", "faces", "crossing", "faces_ms", "faces_cpu", "any_ms", "any_cpu")
    print(f"{head[0]:12s}" + "".join(f"{h:>10s}" for h in head[1:]))
    for name, make in SCENES.items():
        for target in (5_000, 50_000, 150_000):
            V, F = make(target)
            crossing = int(self_intersecting_faces(V, F).sum())
            repeats = 7 if target <= 50_000 else 3
            tf = best_time(lambda V=V, F=F: self_intersecting_faces(V, F), repeats)
            ta = best_time(lambda V=V, F=F: any_self_intersection(V, F), repeats)
            row = (F.shape[0], crossing, *tf, *ta)
            print(f"{name:12s}{row[0]:10d}{row[1]:10d}" + "".join(f"{x:10.1f}" for x in row[2:]))
    print("\nmesh_metrics (all metrics, intersection test included) on the ruffled sheet")
    print(f"{'faces':>8s}{'wall_ms':>10s}{'cpu_ms':>10s}{'dihedral_sq_mean':>18s}")
    for target in (5_000, 50_000, 150_000):
        V, F = ruffled(target)
        wall, cpu = best_time(lambda V=V, F=F: mesh_metrics(V, F), 3)
        d2 = mesh_metrics(V, F)["dihedral_sq_mean"]
        print(f"{F.shape[0]:8d}{wall:10.1f}{cpu:10.1f}{d2:18.4f}")


if __name__ == "__main__":
    main()
