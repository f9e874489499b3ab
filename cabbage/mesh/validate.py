"""Invariant checks for :class:`~cabbage.mesh.surface.SurfaceMesh` and topology summaries.

:func:`validate` is deliberately slow and obvious: it recomputes every derived quantity from the
faces alone and compares it with what the mesh stores.  Tests call it after every operation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cabbage.mesh.ops import RING_MAX, vertex_ring
from cabbage.mesh.surface import SurfaceMesh


@dataclass(frozen=True)
class Topology:
    """Topological summary of a surface."""

    vertices: int
    edges: int
    faces: int
    euler: int
    boundary_loops: int
    orientable: bool


def _alive_faces(mesh: SurfaceMesh) -> np.ndarray:
    return np.flatnonzero(mesh.falive[: mesh.nf])


def validate(mesh: SurfaceMesh, expected: Topology | None = None) -> list[str]:
    """Every broken invariant of ``mesh`` as a message; an empty list means valid.

    With ``expected`` (e.g. the :func:`topology` of the mesh before a sequence of operations)
    the Euler characteristic, the number of boundary loops and orientability must match it too.

    Checks: counts within capacity; alive faces reference alive vertices and no vertex twice;
    the corner table is an involution pairing exactly the corners of faces that share an edge
    (so no edge has more than two faces); no duplicate faces; every alive vertex is used, its
    stored corner is alive and at it, and its faces form one fan (manifold vertex); stored
    valences are the true ones; every boundary vertex has exactly two boundary edges; persistent
    ids are unique.
    """
    errs: list[str] = []
    nv, nf = mesh.nv, mesh.nf
    if nv > mesh.V.shape[0] or nf > mesh.F.shape[0] or mesh.O.shape[0] < 3 * mesh.F.shape[0]:
        return ["counts exceed capacity"]
    faces = _alive_faces(mesh)
    if faces.size == 0:
        return ["no faces"]
    F = mesh.F
    O = mesh.O
    FA = F[faces]
    if FA.min() < 0 or FA.max() >= nv:
        return ["face references a vertex slot out of range"]
    if not mesh.valive[FA].all():
        errs.append("alive face references a dead vertex")
    if np.any((FA[:, 0] == FA[:, 1]) | (FA[:, 1] == FA[:, 2]) | (FA[:, 0] == FA[:, 2])):
        errs.append("face with a repeated vertex")
    srt = np.sort(FA, axis=1)
    if np.unique(srt, axis=0).shape[0] != srt.shape[0]:
        errs.append("duplicate faces")
    # corner table against edges recomputed from faces
    edge_corners: dict[tuple[int, int], list[int]] = {}
    for f in faces:
        for k in range(3):
            a, b = int(F[f, (k + 1) % 3]), int(F[f, (k + 2) % 3])
            edge_corners.setdefault((min(a, b), max(a, b)), []).append(3 * int(f) + k)
    for (a, b), cs in edge_corners.items():
        if len(cs) > 2:
            errs.append(f"edge ({a}, {b}) has {len(cs)} faces (non-manifold)")
        elif len(cs) == 2:
            if O[cs[0]] != cs[1] or O[cs[1]] != cs[0]:
                errs.append(f"corner table does not pair the two faces of edge ({a}, {b})")
        else:
            if O[cs[0]] != -1:
                errs.append(f"boundary edge ({a}, {b}) has an opposite corner")
    # vertices
    alive_v = np.flatnonzero(mesh.valive[:nv])
    used = np.zeros(nv, dtype=bool)
    used[FA.ravel()] = True
    if not used[alive_v].all():
        errs.append(f"{int((~used[alive_v]).sum())} alive vertex(es) not used by a face")
    incident: dict[int, int] = {}
    nbrs: dict[int, set[int]] = {}
    bedges: dict[int, int] = {}
    for f in faces:
        for k in range(3):
            v = int(F[f, k])
            incident[v] = incident.get(v, 0) + 1
            nbrs.setdefault(v, set()).update((int(F[f, (k + 1) % 3]), int(F[f, (k + 2) % 3])))
    for (a, b), cs in edge_corners.items():
        if len(cs) == 1:
            bedges[a] = bedges.get(a, 0) + 1
            bedges[b] = bedges.get(b, 0) + 1
    buf = np.empty(RING_MAX, dtype=np.int64)
    for v in alive_v:
        v = int(v)
        if v not in incident:
            continue
        c = int(mesh.vcorner[v])
        if c < 0 or c // 3 >= nf or not mesh.falive[c // 3] or F[c // 3, c % 3] != v:
            errs.append(f"vertex {v} stores a corner that is not at it")
            continue
        cnt, _ = vertex_ring(F, O, mesh.vcorner, np.int64(v), buf)
        if cnt != incident[v]:
            errs.append(f"vertex {v} is non-manifold: its fan has {cnt} of {incident[v]} faces")
        if mesh.valence[v] != len(nbrs[v]):
            errs.append(f"vertex {v} stores valence {mesh.valence[v]}, true {len(nbrs[v])}")
        if bedges.get(v, 0) not in (0, 2):
            errs.append(f"boundary vertex {v} has {bedges[v]} boundary edges")
    ids = mesh.vid[alive_v]
    if np.unique(ids).shape[0] != ids.shape[0]:
        errs.append("persistent vertex ids are not unique")
    if expected is not None and not errs:
        t = topology(mesh)
        for name in ("euler", "boundary_loops", "orientable"):
            if getattr(t, name) != getattr(expected, name):
                errs.append(f"{name} changed from {getattr(expected, name)} to {getattr(t, name)}")
    return errs


def assert_valid(mesh: SurfaceMesh, expected: Topology | None = None) -> None:
    """Raise ``AssertionError`` listing the broken invariants, if any."""
    errs = validate(mesh, expected)
    if errs:
        raise AssertionError("; ".join(errs[:10]))


def topology(mesh: SurfaceMesh) -> Topology:
    """Euler characteristic, boundary loops and orientability of the alive part of ``mesh``."""
    faces = _alive_faces(mesh)
    FA = mesh.F[faces]
    return topology_of_faces(FA)


def topology_of_faces(F: np.ndarray) -> Topology:
    """Topological summary of faces ``F`` (m, 3) (vertex count = distinct referenced indices)."""
    F = np.asarray(F, dtype=np.int64)
    verts = np.unique(F)
    edges: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for f, (a, b, c) in enumerate(F.tolist()):
        for u, w in ((a, b), (b, c), (c, a)):
            edges.setdefault((min(u, w), max(u, w)), []).append((f, 1 if u < w else -1))
    # boundary loops: each boundary vertex has two boundary edges
    badj: dict[int, list[int]] = {}
    for (u, w), fs in edges.items():
        if len(fs) == 1:
            badj.setdefault(u, []).append(w)
            badj.setdefault(w, []).append(u)
    seen: set[int] = set()
    loops = 0
    for start in badj:
        if start in seen:
            continue
        loops += 1
        stack = [start]
        while stack:
            x = stack.pop()
            if x in seen:
                continue
            seen.add(x)
            stack.extend(y for y in badj[x] if y not in seen)
    # orientability: propagate a sign per face; a shared edge must be traversed oppositely
    m = F.shape[0]
    sign = np.zeros(m, dtype=np.int64)
    fadj: list[list[tuple[int, int]]] = [[] for _ in range(m)]
    for fs in edges.values():
        if len(fs) == 2:
            (f, d1), (g, d2) = fs
            # same traversal direction -> g must be flipped relative to f
            rel = -1 if d1 == d2 else 1
            fadj[f].append((g, rel))
            fadj[g].append((f, rel))
    orientable = True
    for s in range(m):
        if sign[s]:
            continue
        sign[s] = 1
        stack = [s]
        while stack and orientable:
            f = stack.pop()
            for g, rel in fadj[f]:
                want = sign[f] * rel
                if sign[g] == 0:
                    sign[g] = want
                    stack.append(g)
                elif sign[g] != want:
                    orientable = False
                    break
    nvv, ne = int(verts.shape[0]), len(edges)
    return Topology(nvv, ne, m, nvv - ne + m, loops, orientable)
