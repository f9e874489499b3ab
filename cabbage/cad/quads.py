"""Boundary-constrained quad remeshing of a grown triangle mesh (SPEC section 4).

Instant Meshes (``pynanoinstantmeshes``) with ``align_to_boundaries`` builds a field-aligned
quad-dominant mesh and splits it into a pure quad mesh.  We then check what it returned
(manifold, same topology as the input, no self-intersection) and put its vertices back onto
the input surface and its boundary vertices onto the input's boundary polyline, so that the rim
of the quad mesh follows the grown rim within a small fraction of an edge length.
"""

from __future__ import annotations

import contextlib
import os
import sys
from dataclasses import dataclass

import numpy as np

from cabbage.cad.checks import self_intersecting_faces, triangulate_quads
from cabbage.cad.project import closest_points_on_mesh, closest_points_on_segments
from cabbage.cad.topology import (
    boundary_halfedges,
    boundary_loops,
    orient_polygons,
    polygon_edges,
)
from cabbage.errors import MeshError, ParameterError


@dataclass(frozen=True)
class QuadMesh:
    """A pure quad mesh and what was measured on it.

    Attributes
    ----------
    V : (n, 3) float64
        Vertex positions, on the input surface.
    Q : (m, 4) int64
        Quads, consistently wound where the surface is orientable.
    orientable : bool
        Whether the quads could be wound consistently.
    boundary_deviation : float
        Largest distance from a quad boundary vertex to the input boundary polyline (length
        units of the input).
    mean_edge : float
        Mean quad edge length.
    """

    V: np.ndarray
    Q: np.ndarray
    orientable: bool
    boundary_deviation: float
    mean_edge: float


@contextlib.contextmanager
def _quiet_stdout():
    """Silence C/C++ output on file descriptor 1 (Instant Meshes logs its progress there)."""
    sys.stdout.flush()
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):
        fd = 1
    saved = os.dup(fd)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)


def euler_characteristic(P: np.ndarray, n_vertices: int) -> int:
    """V - E + F of polygon faces ``P`` (m, k), counting only referenced vertices."""
    used = np.unique(P).size
    return used - polygon_edges(P, n_vertices).E.shape[0] + P.shape[0]


def _clean(Vq: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop unreferenced vertices; refuse degenerate quads."""
    Q = np.asarray(Q, dtype=np.int64)
    s = np.sort(Q, axis=1)
    if np.any(s[:, 1:] == s[:, :-1]):
        raise MeshError("quad remeshing produced a degenerate quad")
    used, inv = np.unique(Q, return_inverse=True)
    return np.ascontiguousarray(Vq[used], dtype=np.float64), inv.reshape(Q.shape).astype(np.int64)


def _validate(
    Vq: np.ndarray, Q: np.ndarray, euler: int, loops: int
) -> tuple[np.ndarray, bool]:
    """Orient and check a candidate quad mesh; raise MeshError naming the first defect."""
    Qo, orientable = orient_polygons(Q, Vq.shape[0])
    if euler_characteristic(Qo, Vq.shape[0]) != euler:
        raise MeshError("quad mesh has a different topology (Euler characteristic)")
    if len(boundary_loops(Qo, Vq.shape[0])) != loops:
        raise MeshError("quad mesh has a different number of boundary loops")
    return Qo, orientable


def quad_remesh(
    V: np.ndarray,
    F: np.ndarray,
    fraction: float = 0.3,
    tries: int = 4,
    check_intersections: bool = True,
) -> QuadMesh:
    """Quad-remesh an open triangle mesh with its boundary constrained to the input boundary.

    Parameters
    ----------
    V : (n, 3) float64
        Triangle mesh vertices (any length unit).
    F : (m, 3) int64
        Triangles of a manifold open surface.
    fraction : float
        Target quad vertex count as a fraction of ``n``, in [0.2, 0.5] (default 0.3).
    tries : int
        Remeshing attempts with slightly different targets before giving up.
    check_intersections : bool
        Refuse a quad mesh whose (triangulated) surface intersects itself.

    Returns
    -------
    QuadMesh

    Raises
    ------
    ParameterError
        If ``fraction`` is outside [0.2, 0.5].
    MeshError
        If no attempt gives a manifold quad mesh of the input's topology.
    """
    import pynanoinstantmeshes

    if not 0.2 <= fraction <= 0.5:
        raise ParameterError(f"quad fraction must be in [0.2, 0.5], got {fraction}")
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    n = V.shape[0]
    euler = euler_characteristic(F, n)
    loops = len(boundary_loops(F, n))
    B = boundary_halfedges(F, n)
    A, Bend = np.ascontiguousarray(V[B[:, 0]]), np.ascontiguousarray(V[B[:, 1]])
    # Instant Meshes splits its quad-dominant result once into pure quads (about 4x vertices)
    target = fraction * n / 4.0
    last = "no attempt"
    for attempt in range(tries):
        scale = (1.0, 0.85, 1.15, 0.7, 1.3)[attempt % 5]
        with _quiet_stdout():
            Vq, Q = pynanoinstantmeshes.remesh(
                V.astype(np.float32),
                F.astype(np.uint32),
                vertex_count=max(int(target * scale), 8),
                align_to_boundaries=True,
                deterministic=True,
            )
        try:
            if Q.shape[0] == 0 or Q.shape[1] != 4:
                raise MeshError("quad remeshing returned no quads")
            Vq, Q = _clean(np.asarray(Vq, dtype=np.float64), Q)
            Qo, orientable = _validate(Vq, Q, euler, loops)
        except MeshError as exc:
            last = str(exc)
            continue
        # back onto the surface, then the rim onto the input rim
        Vq = closest_points_on_mesh(Vq, V, F)
        qb = np.unique(boundary_halfedges(Qo, Vq.shape[0]))
        snapped, _ = closest_points_on_segments(np.ascontiguousarray(Vq[qb]), A, Bend)
        Vq[qb] = snapped
        if check_intersections and self_intersecting_faces(Vq, triangulate_quads(Qo, Vq)).any():
            last = "quad mesh intersects itself"
            continue
        E = polygon_edges(Qo, Vq.shape[0]).E
        mean_edge = float(np.linalg.norm(Vq[E[:, 0]] - Vq[E[:, 1]], axis=1).mean())
        return QuadMesh(
            V=Vq,
            Q=Qo,
            orientable=orientable,
            boundary_deviation=boundary_deviation(Vq, Qo, V, F),
            mean_edge=mean_edge,
        )
    raise MeshError(
        f"quad remeshing failed after {tries} attempts ({last}); "
        "try --subdivide 1 or a finer input mesh"
    )


def boundary_deviation(Vq: np.ndarray, Q: np.ndarray, V: np.ndarray, F: np.ndarray) -> float:
    """Two-sided Hausdorff distance between the boundary polylines of two meshes.

    Distances are measured from the vertices of each boundary to the segments of the other, so
    this is exact for vertex-to-polyline distances and a close bound for the segment interiors.

    Parameters
    ----------
    Vq, Q : quad (or any polygon) mesh, (n', 3) float64 and (m', k) int64.
    V, F : triangle mesh, (n, 3) float64 and (m, 3) int64.

    Returns
    -------
    float
        In the length unit of the inputs.
    """
    Bq = boundary_halfedges(Q, Vq.shape[0])
    Bt = boundary_halfedges(F, V.shape[0])
    if Bq.shape[0] == 0 or Bt.shape[0] == 0:
        return float("inf")
    _, d1 = closest_points_on_segments(
        np.ascontiguousarray(Vq[np.unique(Bq)]),
        np.ascontiguousarray(V[Bt[:, 0]]),
        np.ascontiguousarray(V[Bt[:, 1]]),
    )
    _, d2 = closest_points_on_segments(
        np.ascontiguousarray(V[np.unique(Bt)]),
        np.ascontiguousarray(Vq[Bq[:, 0]]),
        np.ascontiguousarray(Vq[Bq[:, 1]]),
    )
    return float(max(d1.max(), d2.max()))
