"""Time the CAD stage on grown disks and report patches and file sizes per 1,000 input vertices.

Usage: python benchmarks/bench_cad.py [--sizes 3000,10000,30000] [--thickness 0.1] [--step]
                                      [--repeat N] [--mesh FILE ...]

Grows the default disk (``cabbage grow --init disk``, default parameters) to each size, then
converts it at ``--thickness`` mean edge lengths, centred, with bicubic patches, and writes the
.3dm and the STL (and STEP with ``--step``).  Prints, per input, the seconds of each stage
(``convert`` is input checks to the finished Brep; ``write`` the files), the patch count and
the file sizes, both absolute and per 1,000 input vertices, and the load average of the
machine (other jobs share it: timings are upper bounds).  ``--repeat`` converts each form that
many times and reports the fastest.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np

from cabbage.cad.pipeline import convert, write_outputs
from cabbage.mesh.io import read_mesh


def grow_disk(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The default disk grown to ``n`` vertices (what ``cabbage grow --init disk`` makes)."""
    from cabbage.mesh.shapes import make_shape
    from cabbage.simulation import Simulation

    V, F = make_shape("disk")
    sim = Simulation.from_arrays(V, F)
    sim.run(max_vertices=n)
    snap = sim.snapshot()
    return np.asarray(snap.V), np.asarray(snap.F)


def mean_edge(V: np.ndarray, F: np.ndarray) -> float:
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    return float(np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1).mean())


def run_one(label: str, V: np.ndarray, F: np.ndarray, rel: float, step: bool,
            repeat: int) -> dict:
    """Convert and write one form; print and return the figures."""
    t = rel * mean_edge(V, F)
    best = None
    for _ in range(max(repeat, 1)):
        t0 = time.perf_counter()
        result = convert(V, F, t)
        seconds = time.perf_counter() - t0
        if best is None or seconds < best[0]:
            best = (seconds, result)
    seconds, result = best
    with tempfile.TemporaryDirectory() as d:
        paths = {"out_3dm": os.path.join(d, "solid.3dm"), "stl": os.path.join(d, "solid.stl")}
        if step:
            paths["step"] = os.path.join(d, "solid.step")
        t1 = time.perf_counter()
        written = write_outputs(result, **paths)
        t_write = time.perf_counter() - t1
        sizes = {k: os.path.getsize(p) / 1e6 for k, p in paths.items()}
    n = V.shape[0]
    per_k = 1000.0 / n
    patches = result.solid.Q.shape[0]
    q = result.sheet
    print(f"{label}: {n:,} vertices, thickness {t:.4g} ({rel:g} mean edge), "
          f"{q.Q.shape[0]:,} quads ({q.relieved} crumpled points relieved, {result.thinned} "
          f"vertices thinned), {patches:,} patches ({patches * per_k:.0f} per 1,000 vertices)")
    stages = ", ".join(f"{k} {v:.1f}" for k, v in result.timings.items())
    files = ", ".join(f"{k} {v:.1f}" for k, v in written.items())
    print(f"  seconds: convert {seconds:.1f} ({stages}); write {t_write:.1f} ({files}); "
          f"total {seconds + t_write:.1f}")
    print("  MB: " + ", ".join(f"{k.replace('out_', '')} {v:.1f} ({v * per_k:.2f} per 1,000)"
                                for k, v in sizes.items()))
    print(f"  volume / (area x thickness) = {result.volume / (result.area * t):.3f}")
    return {"vertices": n, "convert": seconds, "write": t_write, "patches": patches,
            "sizes": sizes}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="3000,10000,30000",
                    help="vertex counts of the grown disks (comma separated; empty: none)")
    ap.add_argument("--thickness", type=float, default=0.1, help="in mean edge lengths")
    ap.add_argument("--step", action="store_true", help="also write and time STEP")
    ap.add_argument("--repeat", type=int, default=1, help="conversions per form (fastest kept)")
    ap.add_argument("--mesh", nargs="*", default=[], help="also run on these mesh files")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    # warm the numba caches so the first row is not a compile time
    convert(*grow_disk(400), 0.002)
    for n in [int(x) for x in args.sizes.split(",") if x.strip()]:
        V, F = grow_disk(n)
        run_one(f"disk {n}", V, F, args.thickness, args.step, args.repeat)
    for path in args.mesh:
        m = read_mesh(path)
        run_one(path, m.V, m.F, args.thickness, args.step, args.repeat)
    print(f"load average {os.getloadavg()[0]:.1f} afterwards")


if __name__ == "__main__":
    main()
