"""Time per step and per stage at 3k, 10k, 30k and 100k vertices, for both growth methods.

For each method (``--methods``, default ``shell collision``) grows the default disk
(127 vertices) and reports, for ``--steps-per-size`` steps from each size on (the collision
method grows about 4 % a step, the shell method 1 %; the mean vertex count of those steps is
printed):

* the mean wall time per step and per stage (``StepStats.stage_seconds``) and steps per second;
* the mean CPU time (``time.process_time``) per step and of the force kernels inside it, timed
  around the calls the step makes: ``shell`` = stretch + bending, ``repulsion`` = the
  growth-driving repulsion of Cabbage-Collision including the spatial hash it builds,
  ``corrective`` = the corrective collision (which hashes the positions itself with the shell
  method and reuses the repulsion's hash with the collision method);

plus the time to 3,000 vertices, the cold numba compile time of the first step and the peak
resident memory.  For cost comparisons on a shared machine run it with one thread and compare
the CPU columns (``NUMBA_NUM_THREADS=1 python benchmarks/bench_methods.py``): CPU time does not
count the time the process waited for a core.

    python benchmarks/bench_methods.py [--sizes 3000 10000 30000 100000] [--methods shell collision]
"""

from __future__ import annotations

import argparse
import os
import resource
import time
from collections import defaultdict

import numpy as np

import cabbage.simulation as simmod
from cabbage.mesh.shapes import make_shape
from cabbage.params import Params
from cabbage.simulation import STAGES, Simulation

#: the step's force kernels, timed in CPU seconds: name in the table -> functions of simmod
KERNELS = {
    "shell": ("add_stretch_forces", "add_bending_forces"),
    "repulsion": ("add_repulsion_forces",),
    "corrective": ("corrective_collision",),
}


def instrument() -> dict[str, float]:
    """Wrap the step's force kernels so that their CPU time adds into the returned dict."""
    spent: dict[str, float] = defaultdict(float)
    for label, names in KERNELS.items():
        for name in names:
            fn = getattr(simmod, name)

            def timed(*a, _fn=fn, _label=label, **k):
                c = time.process_time()
                try:
                    return _fn(*a, **k)
                finally:
                    spent[_label] += time.process_time() - c

            setattr(simmod, name, timed)
    return spent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[3000, 10000, 30000, 100000])
    ap.add_argument("--kind", default="disk")
    ap.add_argument("--methods", nargs="+", default=["shell", "collision"],
                    choices=["shell", "collision"])
    ap.add_argument("--set", action="append", default=[], help="KEY=VALUE parameter changes")
    ap.add_argument("--steps-per-size", type=int, default=10)
    args = ap.parse_args()
    changes = dict(kv.split("=", 1) for kv in args.set)
    print(f"NUMBA_NUM_THREADS={os.environ.get('NUMBA_NUM_THREADS', '(all cores)')}, load "
          f"average {os.getloadavg()[0]:.1f} at the start")
    V, F = make_shape(args.kind)
    for method in args.methods:
        t = time.perf_counter()
        warm = Simulation.from_arrays(V, F, params=Params(method=method))
        warm.step()
        print(f"[{method}] first step incl. numba load/compile: {time.perf_counter() - t:.2f} s")
    spent = instrument()
    for method in args.methods:
        params = Params(method=method).replace(**changes)
        sim = Simulation.from_arrays(V, F, params=params)
        t0 = time.perf_counter()
        c0 = time.process_time()
        sim.run(max_vertices=3000)
        print(f"[{method}] {args.kind} to 3,000 vertices: {sim.step_count} steps in "
              f"{time.perf_counter() - t0:.2f} s wall, {time.process_time() - c0:.2f} s CPU")
        for size in args.sizes:
            if sim.n_vertices < size:
                sim.run(max_vertices=size)
            spent.clear()
            c0 = time.process_time()
            stats = [sim.step() for _ in range(args.steps_per_size)]
            cpu = (time.process_time() - c0) / len(stats)
            per = np.mean([s.seconds for s in stats])
            stage = {k: np.mean([s.stage_seconds.get(k, 0.0) for s in stats]) for k in STAGES}
            pairs = np.mean([s.collision_pairs for s in stats])
            rep = np.mean([s.repulsion_pairs for s in stats])
            kern = {k: 1e3 * v / len(stats) for k, v in spent.items() if v > 0}
            n_mean = np.mean([s.n_vertices for s in stats])
            print(f"[{method}] {n_mean:>8,.0f} vertices (steps {stats[0].step}-{stats[-1].step}):"
                  f" {1e3 * per:7.1f} ms/step wall = {1 / per:6.1f} steps/s, CPU "
                  f"{1e3 * cpu:7.1f} ms/step | CPU ms (us/vertex): " + " ".join(
                      f"{k} {v:.1f} ({1e3 * v / n_mean:.2f})" for k, v in kern.items())
                  + " | wall ms: " + " ".join(
                      f"{k} {1e3 * v:.1f}" for k, v in stage.items() if v > 0)
                  + f" | collision pairs {pairs:.0f}, repulsion pairs {rep:.0f}", flush=True)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"peak resident memory: {rss:.0f} MB; load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
