"""The parallel kernels give the same result, bit for bit, whatever the number of threads.

Every parallel kernel either gathers (each output row written by one iteration, in a fixed
order) or accumulates over fixed edge chunks (``cabbage.forces.chunks``), so one thread and
all threads must agree exactly; a kernel that raced or reduced in thread order would not.
"""

from __future__ import annotations

import numba
import numpy as np

from cabbage.collision.corrective import corrective_collision
from cabbage.forces.bending import add_bending_forces
from cabbage.forces.stretch import add_stretch_forces
from cabbage.mesh.adjacency import (
    boundary_neighbours,
    boundary_vertex_mask,
    csr_one_ring,
    csr_vertex_faces,
    edge_table,
    vertex_normals,
)
from cabbage.mesh.shapes import make_shape
from cabbage.params import Params
from cabbage.simulation import Simulation
from cabbage.smoothing import smooth


def _crumpled(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    V, F = make_shape("disk", vertices=2000)
    rng = np.random.default_rng(seed)
    V = V + rng.normal(0, 0.15, V.shape) * np.array([1, 1, 4]) * np.median(
        np.linalg.norm(V[F[:, 0]] - V[F[:, 1]], axis=1))
    return V, F


def _with_threads(n: int, fn):
    old = numba.get_num_threads()
    numba.set_num_threads(n)
    try:
        return fn()
    finally:
        numba.set_num_threads(old)


def _kernels(V: np.ndarray, F: np.ndarray) -> dict[str, np.ndarray]:
    t = edge_table(F, V.shape[0])
    ptr, idx = csr_one_ring(t.E, np.int64(V.shape[0]))
    fptr, fidx = csr_vertex_faces(F, np.int64(V.shape[0]))
    L0 = float(np.median(np.linalg.norm(V[t.E[:, 0]] - V[t.E[:, 1]], axis=1)))
    Vs = V / L0
    f = np.zeros_like(Vs)
    add_stretch_forces(Vs, t.E, 1.0, 2.0, f)
    add_bending_forces(Vs, t.E, t.EO, 0.02, 1.0, f)
    vb = boundary_vertex_mask(t.E, t.EF, np.int64(V.shape[0]))
    bn = boundary_neighbours(t.E, t.EF, np.int64(V.shape[0]))
    res = corrective_collision(Vs, F, t.E, ptr, idx, fptr, fidx, 0.25, 0.9, 0.5)
    return {
        "forces": f,
        "normals": vertex_normals(Vs, F, fptr, fidx),
        "smooth": smooth(Vs, F, vb, bn, fptr, fidx, 0.75, 0.1),
        "collision": res.V_new,
        "pairs": np.array([res.n_pairs, res.n_colliding_vertices]),
    }


def test_kernels_do_not_depend_on_the_thread_count():
    V, F = _crumpled()
    one = _with_threads(1, lambda: _kernels(V, F))
    many = _with_threads(numba.config.NUMBA_NUM_THREADS, lambda: _kernels(V, F))
    assert one["pairs"][0] > 0  # the crumpled disk does collide
    for key in one:
        assert np.array_equal(one[key], many[key]), key


def test_growth_does_not_depend_on_the_thread_count():
    def grow():
        V, F = make_shape("annulus")
        sim = Simulation.from_arrays(V, F, params=Params(seed=5))
        sim.run(max_steps=60)
        s = sim.snapshot()
        return s.V, s.F

    V1, F1 = _with_threads(1, grow)
    V2, F2 = _with_threads(numba.config.NUMBA_NUM_THREADS, grow)
    assert np.array_equal(F1, F2) and np.array_equal(V1, V2)
