"""Boundary-constrained quad remeshing of a grown triangle mesh (SPEC section 4).

Instant Meshes (``pynanoinstantmeshes``) with ``align_to_boundaries`` builds a field-aligned
quad-dominant mesh and splits it into a pure quad mesh.  It needs an orientable surface; a
Möbius band is instead remeshed isotropically and each triangle split into three quads.  We
then check what came back (manifold, same topology as the input, no self-intersection) and
put its vertices back onto the input surface and its boundary vertices onto the input's
boundary polyline, so that the rim of the quad mesh follows the grown rim within a small
fraction of an edge length.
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
    from cabbage.cad.offset import sheet_normals

    sheet_normals(Vq, Qo)  # raises at a non-manifold vertex
    return Qo, orientable


def _split_quads(Vd: np.ndarray, Fd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split every triangle ``(a, b, c)`` of ``(Vd, Fd)`` into three quads around its centroid.

    The quads are ``(a, m_ab, o, m_ca)``, ``(b, m_bc, o, m_ab)``, ``(c, m_ca, o, m_bc)`` with
    edge midpoints ``m`` and centroid ``o``; each is a convex quad with the triangle's winding,
    and the split needs no consistent orientation.
    """
    nd = Vd.shape[0]
    E = polygon_edges(Fd, nd).E
    key = E[:, 0] * np.int64(nd) + E[:, 1]
    a, b, c = Fd[:, 0], Fd[:, 1], Fd[:, 2]
    lo = np.minimum(np.stack([a, b, c], 1), np.stack([b, c, a], 1))
    hi = np.maximum(np.stack([a, b, c], 1), np.stack([b, c, a], 1))
    m = nd + np.searchsorted(key, lo * np.int64(nd) + hi)  # (f, 3): m_ab, m_bc, m_ca
    o = nd + E.shape[0] + np.arange(Fd.shape[0])
    Q = np.concatenate([
        np.stack([a, m[:, 0], o, m[:, 2]], 1),
        np.stack([b, m[:, 1], o, m[:, 0]], 1),
        np.stack([c, m[:, 2], o, m[:, 1]], 1),
    ])
    Vq = np.concatenate([Vd, 0.5 * (Vd[E[:, 0]] + Vd[E[:, 1]]), Vd[Fd].mean(axis=1)])
    return Vq, Q


def _split_candidates(V: np.ndarray, F: np.ndarray, target: float):
    """Quad meshes from an isotropic remesh whose triangles are each split into three quads.

    Used where Instant Meshes cannot work (a non-orientable surface): MeshLab's isotropic
    explicit remeshing to about ``target / 6`` vertices (edge length from the area, surface
    distance bounded), then ``_split_quads``.  Yields ``(Vq, Q)`` for a few edge lengths.
    """
    import pymeshlab

    n = V.shape[0]
    E = polygon_edges(F, n).E
    mean_edge = float(np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1).mean())
    for scale in (1.0, 0.9, 1.1):
        length = scale * mean_edge * np.sqrt(n / max(target / 6.0, 1.0))
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(V, F.astype(np.int32)))
        ms.meshing_isotropic_explicit_remeshing(
            iterations=6,
            targetlen=pymeshlab.PureValue(length),
            featuredeg=180,
            checksurfdist=True,
            maxsurfdist=pymeshlab.PureValue(0.2 * length),
        )
        mesh = ms.current_mesh()
        Vd, Fd = _clean_triangles(
            np.asarray(mesh.vertex_matrix(), dtype=np.float64),
            np.asarray(mesh.face_matrix(), dtype=np.int64),
        )
        yield _split_quads(Vd, Fd)


def _clean_triangles(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop unreferenced vertices of a triangle mesh."""
    used, inv = np.unique(F, return_inverse=True)
    return np.ascontiguousarray(V[used]), inv.reshape(F.shape).astype(np.int64)


def _instant_candidates(V: np.ndarray, F: np.ndarray, target: float, tries: int):
    """Quad meshes from Instant Meshes for a few targets near ``target`` vertices."""
    import pynanoinstantmeshes

    # Instant Meshes splits its quad-dominant result once into pure quads (about 4x vertices)
    for attempt in range(tries):
        scale = (1.0, 0.85, 1.15, 0.7, 1.3)[attempt % 5]
        with _quiet_stdout():
            Vq, Q = pynanoinstantmeshes.remesh(
                V.astype(np.float32),
                F.astype(np.uint32),
                vertex_count=max(int(target / 4.0 * scale), 8),
                align_to_boundaries=True,
                deterministic=True,
            )
        yield np.asarray(Vq, dtype=np.float64), np.asarray(Q, dtype=np.int64)


def quad_remesh(
    V: np.ndarray,
    F: np.ndarray,
    fraction: float = 0.3,
    tries: int = 4,
    check_intersections: bool = True,
    method: str = "auto",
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
    method : {"auto", "instant", "split"}
        ``instant``: Instant Meshes (field-aligned, mostly regular quads; orientable surfaces
        only).  ``split``: decimate and split each triangle into three quads (any surface,
        less regular quads).  ``auto``: Instant Meshes for orientable surfaces, the split for
        non-orientable ones or when Instant Meshes fails.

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
    if not 0.2 <= fraction <= 0.5:
        raise ParameterError(f"quad fraction must be in [0.2, 0.5], got {fraction}")
    if method not in ("auto", "instant", "split"):
        raise ParameterError(f"quad method must be auto, instant or split, got {method!r}")
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    n = V.shape[0]
    euler = euler_characteristic(F, n)
    loops = len(boundary_loops(F, n))
    B = boundary_halfedges(F, n)
    A, Bend = np.ascontiguousarray(V[B[:, 0]]), np.ascontiguousarray(V[B[:, 1]])
    target = fraction * n
    orientable_input = orient_polygons(F, n)[1]
    sources = []
    if method == "instant" or (method == "auto" and orientable_input):
        sources.append(_instant_candidates(V, F, target, tries))
    if method == "split" or method == "auto":
        sources.append(_split_candidates(V, F, target))
    last = "no attempt"
    best: tuple[int, QuadMesh] | None = None
    for Vq, Q in (cand for source in sources for cand in source):
        try:
            Vq, Q = _clean(Vq, Q)
            Qo, orientable = _validate(Vq, Q, euler, loops)
            if not orientable_input and not 0.15 <= Vq.shape[0] / n <= 0.6:
                raise MeshError(f"quad mesh has {Vq.shape[0]} vertices, far from the target")
        except MeshError as exc:
            last = str(exc)
            continue
        # back onto the surface and the rim onto the input rim; where that makes the quads
        # cross (closest points can jump between the layers of a tight curl), the rim alone,
        # then the positions as remeshed
        qb = np.unique(boundary_halfedges(Qo, Vq.shape[0]))
        rim = np.zeros(Vq.shape[0], dtype=bool)
        rim[qb] = True
        projected = closest_points_on_mesh(Vq, V, F)
        for base in (projected, Vq):
            X = base.copy()
            X[qb], _ = closest_points_on_segments(np.ascontiguousarray(X[qb]), A, Bend)
            for Xv in [X, base] if base is Vq else [X]:
                Xv = _untangle(Xv, Qo, V, F, rim)
                E = polygon_edges(Qo, Xv.shape[0]).E
                mean_edge = float(np.linalg.norm(Xv[E[:, 0]] - Xv[E[:, 1]], axis=1).mean())
                dev = boundary_deviation(Xv, Qo, V, F)
                if dev >= mean_edge:
                    last = "quad rim more than one edge length from the input rim"
                    continue
                if check_intersections and self_intersecting_faces(
                    Xv, triangulate_quads(Qo, Xv)
                ).any():
                    last = "quad mesh intersects itself"
                    continue
                folds = int(folded_corners(Xv, Qo).sum())
                result = QuadMesh(
                    V=Xv, Q=Qo, orientable=orientable, boundary_deviation=dev, mean_edge=mean_edge
                )
                if folds == 0:
                    return result
                if best is None or folds < best[0]:
                    best = (folds, result)
                last = "quad mesh has folded vertex umbrellas"
                break  # the next variants only move vertices less carefully
    if best is not None:
        return best[1]  # a few sharp folds: the offset's safety check decides
    raise MeshError(
        f"quad remeshing failed ({last}); try --subdivide 1 or a finer input mesh"
    )


def folded_corners(X: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """(m, 4) bool: quad corners whose corner triangle turns against the vertex normal.

    The corner triangle of corner ``c`` is ``(Q[c-1], Q[c], Q[c+1])``; its normal, signed by the
    corner's umbrella sign, should point to the same side as the vertex normal.  A corner that
    does not marks a folded vertex umbrella (faces sharing the vertex overlap), which the
    self-intersection test does not see but the offset turns into crossings.
    """
    from cabbage.cad.offset import sheet_normals

    N, S = sheet_normals(X, Q)
    out = np.zeros(Q.shape, dtype=bool)
    for c in range(4):
        v, a, b = Q[:, c], Q[:, (c + 1) % 4], Q[:, (c - 1) % 4]
        n = np.cross(X[a] - X[v], X[b] - X[v])
        out[:, c] = np.einsum("ij,ij->i", n, N[v]) * S[:, c] <= 0.0
    return out


def _untangle(
    X: np.ndarray, Q: np.ndarray, V: np.ndarray, F: np.ndarray, rim: np.ndarray, rounds: int = 6
) -> np.ndarray:
    """Move vertices at and around folded corners to their neighbours' mean, back on the surface.

    Parameters: ``X`` (n', 3) quad positions, ``Q`` (m', 4), the input surface ``(V, F)``, and
    ``rim`` (n',) bool for quad vertices on the rim (left in place).  Returns new positions.
    """
    X = X.copy()
    E = polygon_edges(Q, X.shape[0]).E
    for _ in range(rounds):
        bad = np.unique(Q[folded_corners(X, Q)])
        if bad.size == 0:
            break
        # grow the region by one ring so the neighbours make room too
        sel = np.zeros(X.shape[0], dtype=bool)
        sel[bad] = True
        ring = sel[E[:, 0]] | sel[E[:, 1]]
        sel[E[ring].reshape(-1)] = True
        sel &= ~rim
        acc = np.zeros_like(X)
        cnt = np.zeros(X.shape[0])
        np.add.at(acc, E[:, 0], X[E[:, 1]])
        np.add.at(acc, E[:, 1], X[E[:, 0]])
        np.add.at(cnt, E.reshape(-1), 1.0)
        idx = np.flatnonzero(sel)
        X[idx] = closest_points_on_mesh(acc[idx] / cnt[idx, None], V, F)
    return X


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
