"""Validation of raw input meshes: is ``(V, F)`` one connected manifold triangle surface?

``check_mesh`` refuses, with a one-line ``MeshError`` naming the first problem it finds, in this
order: arrays of the wrong shape, an empty mesh, non-finite coordinates, face indices out of
range, degenerate faces (a repeated vertex or zero area), duplicate faces, edges shared by more
than two faces, non-manifold ("bowtie") vertices, and several connected components.  A mesh
that passes gets a ``MeshSummary``: counts, Euler characteristic, boundary loops,
orientability (by propagating face orientation across edges, so a Möbius band is recognised as
it is, not cut open) and notes.

Unreferenced vertices are not an error: they are counted, reported in the notes and left out
of every count (the Euler characteristic is that of the surface the faces describe).
``drop_unreferenced`` removes them; the loaders and the ``cabbage check`` command say when they
do.  A closed surface is valid (``closed=True``) but has no boundary to grow from, so the notes
say that growth needs picked sources; ``allow_closed=False`` refuses it instead.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from cabbage.errors import MeshError, RepairableMeshError
from cabbage.mesh.adjacency import boundary_neighbours, edge_table

#: Relative area below which a face counts as degenerate: ``|cross| / max_edge**2``.
DEGENERATE_AREA = 1e-12

CLOSED_NOTE = "closed surface: no boundary, so growth needs picked sources"
#: A start with more vertices than this is far finer than growth starts from (it refines
#: about sevenfold in its first steps): check notes it, the app's upload remeshes it.
FINE_START = 20_000
#: Largest coordinate magnitude accepted (mesh units): far beyond any real unit (1e12 mm is a
#: million kilometres), and small enough that squared distances stay finite in the viewer's
#: 32-bit floats.
MAX_COORDINATE = 1e12
#: Smallest size accepted, as the bounding-box diagonal over the largest coordinate
#: magnitude: below it the positions carry too few significant digits to describe the shape.
MIN_RELATIVE_SIZE = 1e-9


@dataclass
class MeshSummary:
    """What ``check_mesh`` found out about a valid surface.

    Attributes
    ----------
    n_vertices : int
        Vertices referenced by a face (unreferenced ones are counted in ``unreferenced``).
    n_faces, n_edges : int
        Face and edge counts.
    euler : int
        Euler characteristic ``n_vertices - n_edges + n_faces``.
    boundary_loops : list of (k,) int64 arrays
        Each boundary loop as its vertices in order along the loop (indices into the input).
    orientable : bool
        Whether the faces can be wound consistently (False for a Möbius band).
    consistent_winding : bool
        Whether they are: every interior edge is traversed in opposite directions by its two
        faces (only possible when ``orientable``).
    closed : bool
        No boundary edge at all.
    components : int
        Connected components (1 unless ``single_component=False`` let more through).
    unreferenced : int
        Vertices no face uses.
    lone_faces : int
        Faces that share no edge with another face (pieces of one face: most of the faces of
        an STL read without merging its vertices).
    notes : list of str
        Remarks for the user (closed surface, unreferenced vertices).
    """

    n_vertices: int
    n_faces: int
    n_edges: int
    euler: int
    boundary_loops: list[np.ndarray]
    orientable: bool
    closed: bool
    components: int
    consistent_winding: bool = False
    unreferenced: int = 0
    lone_faces: int = 0
    notes: list[str] = field(default_factory=list)

    @property
    def loop_lengths(self) -> list[int]:
        """Number of vertices (= edges) of each boundary loop."""
        return [int(loop.size) for loop in self.boundary_loops]

    @property
    def topology(self) -> str:
        """A name for the surface type, from Euler characteristic, loops and orientability."""
        b = len(self.boundary_loops)
        key = (self.components, self.euler, b, self.orientable)
        names = {
            (1, 1, 1, True): "disk",
            (1, 0, 2, True): "annulus",
            (1, 0, 1, False): "Möbius band",
            (1, -1, 1, True): "punctured torus",
            (1, 2, 0, True): "sphere",
            (1, 0, 0, True): "torus",
        }
        if key in names:
            return names[key]
        kind = "orientable" if self.orientable else "non-orientable"
        return f"{kind} surface (Euler characteristic {self.euler}, {b} boundary loops)"

    def to_dict(self) -> dict:
        """JSON-ready dictionary (``cabbage check --json``)."""
        return {
            "vertices": self.n_vertices,
            "faces": self.n_faces,
            "edges": self.n_edges,
            "euler": self.euler,
            "boundary_loops": self.loop_lengths,
            "orientable": self.orientable,
            "consistent_winding": self.consistent_winding,
            "closed": self.closed,
            "components": self.components,
            "unreferenced": self.unreferenced,
            "topology": self.topology,
            "notes": list(self.notes),
        }


def _as_arrays(V, F) -> tuple[np.ndarray, np.ndarray]:
    V = np.asarray(V)
    F = np.asarray(F)
    if V.ndim != 2 or V.shape[1] != 3 or not np.issubdtype(V.dtype, np.number):
        raise MeshError(f"vertices must be an (n, 3) array of numbers, got shape {V.shape}")
    if F.size == 0:
        F = F.reshape(0, 3)
    if F.ndim != 2 or F.shape[1] != 3:
        raise MeshError(f"faces must be an (m, 3) array of vertex indices, got shape {F.shape}")
    if not np.issubdtype(F.dtype, np.integer):
        if not np.issubdtype(F.dtype, np.floating) or not np.all(np.isfinite(F)):
            raise MeshError("faces must hold integer vertex indices")
        if np.any(F != np.round(F)):
            raise MeshError("faces must hold integer vertex indices, found fractional values")
    return V.astype(np.float64, copy=False), F.astype(np.int64, copy=False)


def _corner_of(F, faces, verts):
    """(k,) column of ``verts[i]`` in ``F[faces[i]]`` (the vertex must be in the face)."""
    return np.argmax(F[faces] == verts[:, None], axis=1)


def _components(n_nodes, a, b):
    if n_nodes == 0:
        return 0, np.zeros(0, dtype=np.int64)
    g = coo_matrix((np.ones(a.size, dtype=np.int8), (a, b)), shape=(n_nodes, n_nodes))
    count, labels = connected_components(g, directed=False)
    return int(count), labels.astype(np.int64)


def check_mesh(
    V: np.ndarray,
    F: np.ndarray,
    *,
    allow_closed: bool = True,
    single_component: bool = True,
) -> MeshSummary:
    """Validate a triangle mesh and describe it.

    Parameters
    ----------
    V : (n, 3) array_like of float
        Vertex positions.
    F : (m, 3) array_like of int
        Triangles as vertex indices ``0..n-1``; winding may be inconsistent (Möbius band).
    allow_closed : bool
        Accept a surface without boundary (with a note).  False refuses it.
    single_component : bool
        Refuse a mesh of several connected components (the default: growth expects one
        surface).  False accepts it and reports the count.

    Returns
    -------
    MeshSummary

    Raises
    ------
    MeshError
        With a one-line message naming the first problem found (see the module docstring).
    """
    V, F = _as_arrays(V, F)
    n, m = V.shape[0], F.shape[0]
    if n == 0:
        raise MeshError("empty mesh: no vertices")
    if m == 0:
        raise MeshError("empty mesh: no faces")

    bad = ~np.isfinite(V).all(axis=1)
    if bad.any():
        raise RepairableMeshError(
            f"{int(bad.sum())} vertices have non-finite coordinates (NaN or inf), "
            f"first at index {int(np.argmax(bad))}"
        )

    used = np.zeros(n, dtype=bool)
    used[F[(F >= 0) & (F < n)]] = True
    if used.any():
        U = V[used]
        big = float(np.abs(U).max())
        if big > MAX_COORDINATE:
            raise MeshError(f"coordinates up to {big:.3g} mesh units; allowed within "
                            f"±{MAX_COORDINATE:.0e}: rescale the mesh")
        size = float(np.linalg.norm(U.max(axis=0) - U.min(axis=0)))
        if size <= MIN_RELATIVE_SIZE * big:
            raise MeshError(f"the mesh is {size:.3g} mesh units across at coordinates up to "
                            f"{big:.3g}, too small to resolve; allowed: a size above "
                            f"{MIN_RELATIVE_SIZE:.0e} of the largest coordinate (move it "
                            "near the origin or scale it up)")

    out = (F < 0) | (F >= n)
    if out.any():
        f, k = np.argwhere(out)[0]
        raise MeshError(
            f"face {f} refers to vertex {F[f, k]}, but vertex indices must be in 0..{n - 1}"
            f" ({int(out.any(axis=1).sum())} faces out of range)"
        )

    rep = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0])
    if rep.any():
        f = int(np.argmax(rep))
        raise RepairableMeshError(
            f"face {f} is degenerate: it repeats a vertex ({F[f].tolist()}); "
            f"{int(rep.sum())} such faces"
        )
    P0, P1, P2 = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    cross = np.linalg.norm(np.cross(P1 - P0, P2 - P0), axis=1)
    longest2 = np.max(
        np.stack(
            [((P1 - P0) ** 2).sum(1), ((P2 - P1) ** 2).sum(1), ((P0 - P2) ** 2).sum(1)], axis=1
        ),
        axis=1,
    )
    flat = cross <= DEGENERATE_AREA * longest2
    if flat.any():
        f = int(np.argmax(flat))
        raise RepairableMeshError(
            f"face {f} is degenerate: zero area (vertices {F[f].tolist()} are collinear or "
            f"coincide); {int(flat.sum())} such faces"
        )

    key_f = np.sort(F, axis=1)
    _, first, inv, cnt = np.unique(
        _row_keys(key_f, n), return_index=True, return_inverse=True, return_counts=True
    )
    inv = inv.ravel()
    dup = cnt[inv] > 1
    if dup.any():
        f2 = int(np.nonzero(dup & (np.arange(m) != first[inv]))[0][0])
        f1 = int(first[inv[f2]])
        raise RepairableMeshError(
            f"faces {f1} and {f2} are duplicates (both use vertices {key_f[f2].tolist()})"
        )

    half = np.stack([F, np.roll(F, -1, axis=1)], axis=2).reshape(-1, 2)
    ekeys = np.sort(half, axis=1)
    _, efirst, ecnt = np.unique(_row_keys(ekeys, n), return_index=True, return_counts=True)
    if (ecnt > 2).any():
        i = int(np.argmax(ecnt > 2))
        uniq = ekeys[efirst]
        raise RepairableMeshError(
            f"edge ({uniq[i, 0]}, {uniq[i, 1]}) is shared by {ecnt[i]} faces (non-manifold "
            f"edge); a surface allows at most 2; {int((ecnt > 2).sum())} such edges"
        )

    E, EF, _, _ = edge_table(F, n)
    inner = np.nonzero(EF[:, 1] >= 0)[0]
    f0, f1 = EF[inner, 0], EF[inner, 1]
    fans = _fans(F, n, E, EF)
    if (fans > 1).any():
        v = int(np.argmax(fans > 1))
        raise RepairableMeshError(
            f"vertex {v} is non-manifold: its faces form {fans[v]} separate fans (a 'bowtie'); "
            f"{int((fans > 1).sum())} such vertices"
        )

    components, face_group = _components(m, f0, f1)
    if components > 1 and single_component:
        sizes = np.sort(np.bincount(face_group))[::-1]
        shown = ", ".join(str(s) for s in sizes[:5]) + (", ..." if sizes.size > 5 else "")
        raise RepairableMeshError(
            f"mesh has {components} connected components (faces: {shown}); "
            "one connected surface is expected"
        )

    # Orientation: node f is face f as given, node f + m the face flipped.  An edge traversed in
    # opposite directions by its two faces says "same flag", in the same direction "opposite
    # flags".  Orientable iff no face ends up in the group of its own flipped copy.
    a = E[inner, 0]
    b = E[inner, 1]
    fwd0 = F[f0, (_corner_of(F, f0, a) + 1) % 3] == b
    fwd1 = F[f1, (_corner_of(F, f1, a) + 1) % 3] == b
    same = fwd0 == fwd1
    src = np.concatenate([f0, f0 + m])
    dst = np.concatenate([np.where(same, f1 + m, f1), np.where(same, f1, f1 + m)])
    _, side = _components(2 * m, src, dst)
    orientable = bool(np.all(side[:m] != side[m:]))

    loops = _boundary_loops(E, EF, n)
    used = np.zeros(n, dtype=bool)
    used[F.ravel()] = True
    n_used = int(used.sum())
    unreferenced = n - n_used
    notes = []
    closed = len(loops) == 0
    if closed:
        if not allow_closed:
            raise MeshError(
                "closed surface: it has no boundary to grow from; pick growth sources or "
                "give an open surface"
            )
        notes.append(CLOSED_NOTE)
    if m == 1:
        notes.append("a single triangle cannot grow: each split's new corner is removed as an "
                     "ear; start from two or more faces (a quad of two grows)")
    if n - unreferenced > FINE_START:
        notes.append(f"{n - unreferenced:,} vertices is far more than growth starts from (it "
                     "refines about sevenfold in its first steps): coarsen it with cabbage "
                     "prepare IN --vertices 300 --out OUT")
    if unreferenced:
        notes.append(
            f"{unreferenced} unreferenced vertices (first at index {int(np.argmax(~used))}) "
            "are ignored and dropped on load"
        )
    return MeshSummary(
        n_vertices=n_used,
        n_faces=m,
        n_edges=int(E.shape[0]),
        euler=n_used - int(E.shape[0]) + m,
        boundary_loops=loops,
        orientable=orientable,
        closed=closed,
        components=components,
        consistent_winding=bool(not same.any()),
        unreferenced=unreferenced,
        lone_faces=int(np.count_nonzero(np.bincount(face_group) == 1)),
        notes=notes,
    )


def _row_keys(A: np.ndarray, n: int) -> np.ndarray:
    """One int64 per row of ``A`` (k, c) with entries in ``0..n-1``, ordered as the rows are
    lexicographically (``np.unique(A, axis=0)`` sorts rows as a slow structured type); the rows
    themselves (as a void view) when ``n ** c`` does not fit."""
    A = np.ascontiguousarray(A, dtype=np.int64)
    c = A.shape[1]
    if max(int(n), 1) ** c >= 2**63:
        return A.view(np.dtype((np.void, 8 * c))).ravel()
    key = A[:, 0].copy()
    for j in range(1, c):
        key = key * np.int64(n) + A[:, j]
    return key


def _fans(F, n, E, EF) -> np.ndarray:
    """(n,) number of separate fans of faces around each vertex (edges with at most 2 faces).

    Corners (3 f + k) of the same vertex are joined across each interior edge; a manifold vertex
    has all its corners in one group.
    """
    m = F.shape[0]
    inner = np.nonzero(EF[:, 1] >= 0)[0]
    f0, f1 = EF[inner, 0], EF[inner, 1]
    links_a, links_b = [], []
    for end in (0, 1):
        v = E[inner, end]
        links_a.append(3 * f0 + _corner_of(F, f0, v))
        links_b.append(3 * f1 + _corner_of(F, f1, v))
    _, corner_group = _components(3 * m, np.concatenate(links_a), np.concatenate(links_b))
    # distinct (vertex, group) pairs, counted per vertex
    pairs = np.unique(F.ravel().astype(np.int64) * np.int64(3 * m) + corner_group)
    return np.bincount(pairs // np.int64(3 * m), minlength=n)


def nonmanifold_edges(F: np.ndarray) -> np.ndarray:
    """(m,) bool: the faces of ``F`` (m, 3) that have an edge shared by more than two faces
    (:func:`count_nonmanifold` counts the edges)."""
    F = np.asarray(F, dtype=np.int64).reshape(-1, 3)
    half = np.sort(np.stack([F, np.roll(F, -1, axis=1)], axis=2).reshape(-1, 2), axis=1)
    _, inverse, count = np.unique(half, axis=0, return_inverse=True, return_counts=True)
    return (count[inverse.ravel()] > 2).reshape(-1, 3).any(axis=1)


def count_nonmanifold(F: np.ndarray, n: int) -> tuple[int, int]:
    """(edges shared by more than two faces, bowtie vertices) of ``F`` (m, 3) on ``n`` vertices.

    A bowtie is a vertex whose faces form more than one fan; it is counted on the faces that
    touch no non-manifold edge, so a fin on an edge does not count as a bowtie too.
    """
    F = np.asarray(F, dtype=np.int64).reshape(-1, 3)
    half = np.sort(np.stack([F, np.roll(F, -1, axis=1)], axis=2).reshape(-1, 2), axis=1)
    _, count = np.unique(half, axis=0, return_counts=True)
    on_bad = nonmanifold_edges(F)
    rest = F[~on_bad]
    E, EF, _, _ = edge_table(rest, n)
    return int((count > 2).sum()), int((_fans(rest, n, E, EF) > 1).sum())


def _boundary_loops(E, EF, n) -> list[np.ndarray]:
    """Boundary loops in order; assumes every boundary vertex has two boundary neighbours."""
    bn = boundary_neighbours(E, EF, n)
    on = bn[:, 0] >= 0
    seen = np.zeros(n, dtype=bool)
    loops = []
    nxt_a, nxt_b = bn[:, 0].tolist(), bn[:, 1].tolist()
    for start in np.nonzero(on)[0].tolist():
        if seen[start]:
            continue
        loop = [start]
        seen[start] = True
        prev, cur = start, nxt_a[start]
        while cur != start and len(loop) <= n:
            loop.append(cur)
            seen[cur] = True
            cur, prev = (nxt_b[cur] if nxt_a[cur] == prev else nxt_a[cur]), cur
        loops.append(np.array(loop, dtype=np.int64))
    return loops


def drop_unreferenced(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Remove vertices that no face uses.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64, indices in ``0..n-1``

    Returns
    -------
    V2 : (k, 3) float64
        The referenced vertices, in their original order.
    F2 : (m, 3) int64
        ``F`` re-indexed into ``V2``.
    kept : (k,) int64
        Original index of each vertex of ``V2`` (use it to carry per-vertex data along).
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    used = np.zeros(V.shape[0], dtype=bool)
    used[F.ravel()] = True
    kept = np.nonzero(used)[0].astype(np.int64)
    new_index = np.cumsum(used, dtype=np.int64) - 1
    return V[kept], new_index[F], kept
