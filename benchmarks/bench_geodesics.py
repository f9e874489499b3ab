"""Geodesic distance: cost and accuracy of the heat-method backends of ``cabbage.growth``.

Prints, for meshes of about 3k, 10k, 30k and 100k vertices:

* the build time (assembly and factorisation, once per mesh) and the time of one distance
  solve, for potpourri3d's heat method (``use_robust=True``, what the paper used), this
  project's own scipy heat method, and potpourri3d's fast marching;
* their accuracy on a flat disk with every boundary vertex a source, against the analytic
  distance ``R - r``;
* their accuracy on a Moebius band (non-orientable) from three boundary points, against the exact
  polyhedral geodesic distance of ``pygeodesic`` (MMP algorithm) when it is installed.
  ``pygeodesic`` is a benchmark-only extra: ``pip install pygeodesic``.

Errors are given as a fraction of the largest true distance; "refresh" is build plus one
solve, what the simulation pays each time it recomputes (the mesh changes between refreshes).

Run from the repository root::

    python benchmarks/bench_geodesics.py            # all sizes (a few minutes)
    python benchmarks/bench_geodesics.py --quick    # 3k and 10k only

The machine is shared: times are the best of a few repeats.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import potpourri3d as pp3d
from scipy.spatial import Delaunay

from cabbage.growth import GeodesicSolver
from cabbage.mesh.adjacency import boundary_vertex_mask, edge_table


def disk(n_target: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Flat disk of unit edge spacing: rings k = 1..K of round(2 pi k) points, Delaunay."""
    K = max(2, int(round(np.sqrt(n_target / np.pi))))
    rings = [np.zeros((1, 2))]
    for k in range(1, K + 1):
        m = int(round(2 * np.pi * k))
        a = np.arange(m) * 2 * np.pi / m + 0.5 * k
        rings.append(k * np.stack([np.cos(a), np.sin(a)], axis=1))
    P = np.concatenate(rings)
    F = Delaunay(P).simplices.astype(np.int64)
    V = np.column_stack([P, np.zeros(len(P))])
    return V, F, np.arange(len(P) - rings[-1].shape[0], len(P)), float(K)


def mobius(n_target: int) -> tuple[np.ndarray, np.ndarray]:
    """Moebius band: a strip of nu x nv vertices whose ends are glued with a half twist."""
    nv = max(4, int(round(np.sqrt(n_target / 10.0))))
    nu = max(8, int(round(n_target / nv)))
    width = (nv - 1) * 2 * np.pi / nu  # roughly square cells
    u = np.repeat(np.arange(nu) * 2 * np.pi / nu, nv)
    w = np.tile(np.linspace(-width / 2, width / 2, nv), nu)
    rad = 1.0 + w * np.cos(u / 2)
    V = np.column_stack([rad * np.cos(u), rad * np.sin(u), w * np.sin(u / 2)]) * (nu / (2 * np.pi))
    i, j = np.meshgrid(np.arange(nu), np.arange(nv - 1), indexing="ij")
    i, j = i.ravel(), j.ravel()
    a, d = i * nv + j, i * nv + j + 1
    last = i == nu - 1
    b = np.where(last, nv - 1 - j, (i + 1) * nv + j)  # the seam flips across the strip
    c = np.where(last, nv - 2 - j, (i + 1) * nv + j + 1)
    F = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])]).astype(np.int64)
    return V, F


def best_of(fn, repeats: int) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def run_backends(V, F, src, reference, repeats):
    """Rows (name, build s, solve s, max err, mean err) for each method."""
    scale = float(reference.max())
    rows = []
    for backend in ("potpourri3d", "scipy"):
        build, solver = best_of(lambda b=backend: GeodesicSolver(V, F, backend=b), repeats)
        solve, d = best_of(lambda s=solver: s.distance(src), max(3, repeats))
        err = np.abs(d - reference) / scale
        rows.append((f"heat/{solver.backend}", build, solve, err.max(), err.mean()))
    build, fmm = best_of(lambda: pp3d.MeshFastMarchingDistanceSolver(V, F), repeats)
    curves = [[(int(v), [])] for v in src]
    solve, d = best_of(lambda: np.asarray(fmm.compute_distance(curves)), 1)
    err = np.abs(d - reference) / scale
    rows.append(("fast marching (pp3d)", build, solve, err.max(), err.mean()))
    return rows


def print_rows(title, rows):
    print(title)
    head = ["build s", "solve s", "refresh s", "max err", "mean err"]
    print(f"  {'method':<22}" + "".join(f"{h:>11}" for h in head))
    for name, build, solve, emax, emean in rows:
        print(
            f"  {name:<22}{build:>11.3f}{solve:>11.4f}{build + solve:>11.3f}"
            f"{emax:>11.2%}{emean:>11.3%}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="only the 3k and 10k meshes")
    parser.add_argument(
        "--exact-max", type=int, default=30_000,
        help="largest Moebius band for the exact reference (30k takes about a minute)",
    )
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    sizes = [3_000, 10_000] if args.quick else [3_000, 10_000, 30_000, 100_000]
    try:
        from pygeodesic.geodesic import PyGeodesicAlgorithmExact
    except ImportError:
        PyGeodesicAlgorithmExact = None
        print("pygeodesic not installed: Moebius rows are skipped (pip install pygeodesic)")

    GeodesicSolver(*disk(100)[:2]).distance(np.array([0]))  # warm up numba and imports
    for n in sizes:
        repeats = 3 if n <= 30_000 else 2
        V, F, src, R = disk(n)
        r = np.linalg.norm(V[:, :2], axis=1)
        rows = run_backends(V, F, src, R - r, repeats)
        print_rows(f"flat disk, {len(V)} vertices, {len(src)} boundary sources, vs R - r", rows)

        if PyGeodesicAlgorithmExact is None or n > args.exact_max:
            continue
        V, F = mobius(n)
        et = edge_table(F, len(V))
        boundary = np.flatnonzero(boundary_vertex_mask(et.E, et.EF, len(V)))
        src = boundary[:: len(boundary) // 3][:3]  # three points, paths cross the twist
        t0 = time.perf_counter()
        exact, _ = PyGeodesicAlgorithmExact(V, F).geodesicDistances(src, None)
        t_exact = time.perf_counter() - t0
        rows = run_backends(V, F, src, exact, repeats)
        print_rows(
            f"Moebius band, {len(V)} vertices, {len(src)} boundary points, vs exact "
            f"(pygeodesic, {t_exact:.2f} s)",
            rows,
        )


if __name__ == "__main__":
    main()
