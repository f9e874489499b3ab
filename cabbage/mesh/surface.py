"""The mutable surface mesh: preallocated arrays, a corner table and persistent vertex ids.

A :class:`SurfaceMesh` stores a manifold triangle surface with boundary, orientable or not.
Connectivity is a *corner table*: corner ``c = 3 f + k`` is vertex ``F[f, k]`` of face ``f``;
``O[c]`` is the corner across the edge opposite ``c`` (the edge from ``F[f, (k+1) % 3]`` to
``F[f, (k+2) % 3]``), or ``-1`` when that edge is on the boundary.  ``O`` is an involution and
says nothing about orientation, so a Möbius band is stored as it is, without cutting it open.

Beside it the mesh keeps, per vertex, one incident corner (``vcorner``), the valence (number of
incident edges), an alive flag, a persistent id and a matrix of attributes whose behaviour
under a split or a collapse is declared by a rule (:data:`SPLIT_MEAN`, ...).  Arrays have a
capacity larger than their use (``nv``, ``nf`` slots are in use); :meth:`SurfaceMesh.reserve`
grows them before a batch of operations.  Operations leave tombstones (``valive``/``falive``
false) that :meth:`SurfaceMesh.compact` removes, after which every other stage sees dense
``(V, F)`` arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit, prange

from cabbage.errors import MeshError

# Attribute rules.  A split creates a vertex on edge (a, b); a collapse merges b into a.
SPLIT_MEAN = 0  #: new vertex gets the mean of the two endpoints
SPLIT_ZERO = 1  #: new vertex gets 0 (flags such as "picked": a split keeps the flag where it was)
SPLIT_MAX = 2  #: new vertex gets the larger value
SPLIT_MIN = 3  #: new vertex gets the smaller value
COLLAPSE_KEEP = 0  #: survivor keeps its own value
COLLAPSE_MEAN = 1  #: survivor gets the mean
COLLAPSE_MAX = 2  #: survivor gets the larger value (hands a flag to the survivor)
COLLAPSE_MIN = 3  #: survivor gets the smaller value


@njit(cache=True)
def _corner_opposites(F, n_vertices):  # pragma: no cover - compiled
    # F: (m, 3) int64.  Returns O (3m,) and the number of edges with more than two faces.
    m = F.shape[0]
    keys = np.empty(3 * m, dtype=np.int64)
    for f in range(m):
        for k in range(3):
            a = F[f, (k + 1) % 3]
            b = F[f, (k + 2) % 3]
            if a > b:
                a, b = b, a
            keys[3 * f + k] = a * n_vertices + b
    order = np.argsort(keys, kind="mergesort")
    O = np.full(3 * m, -1, dtype=np.int64)
    bad = 0
    i = 0
    while i < 3 * m:
        j = i + 1
        while j < 3 * m and keys[order[j]] == keys[order[i]]:
            j += 1
        if j - i == 2:
            O[order[i]] = order[i + 1]
            O[order[i + 1]] = order[i]
        elif j - i > 2:
            bad += 1
        i = j
    return O, bad


@njit(cache=True)
def _vertex_info(F, O, nf, valive, nv):  # pragma: no cover - compiled
    # One incident corner per vertex and the valence (number of distinct incident edges).
    vcorner = np.full(valive.shape[0], -1, dtype=np.int64)
    valence = np.zeros(valive.shape[0], dtype=np.int64)
    for f in range(nf):
        for k in range(3):
            c = 3 * f + k
            v = F[f, k]
            if vcorner[v] < 0:
                vcorner[v] = c
            # each edge (a, b) opposite c: count it once per edge
            o = O[c]
            if o < 0 or c < o:
                a = F[f, (k + 1) % 3]
                b = F[f, (k + 2) % 3]
                valence[a] += 1
                valence[b] += 1
    return vcorner, valence


@njit(cache=True)
def _compact(V, F, O, vcorner, valence, valive, falive, vid, attr, nv, nf):  # pragma: no cover
    # Re-index alive vertices and faces densely, in their current order.
    vmap = np.full(nv, -1, dtype=np.int64)
    nv2 = 0
    for v in range(nv):
        if valive[v]:
            vmap[v] = nv2
            nv2 += 1
    fmap = np.full(nf, -1, dtype=np.int64)
    nf2 = 0
    for f in range(nf):
        if falive[f]:
            fmap[f] = nf2
            nf2 += 1
    for v in range(nv):
        w = vmap[v]
        if w >= 0:
            for d in range(3):
                V[w, d] = V[v, d]
            vid[w] = vid[v]
            valence[w] = valence[v]
            for j in range(attr.shape[1]):
                attr[w, j] = attr[v, j]
            c = vcorner[v]
            vcorner[w] = 3 * fmap[c // 3] + c % 3
            valive[w] = True
    for v in range(nv2, nv):
        valive[v] = False
    for f in range(nf):
        g = fmap[f]
        if g >= 0:
            for k in range(3):
                F[g, k] = vmap[F[f, k]]
                o = O[3 * f + k]
                O[3 * g + k] = -1 if o < 0 else 3 * fmap[o // 3] + o % 3
            falive[g] = True
    for f in range(nf2, nf):
        falive[f] = False
    return nv2, nf2


@njit(cache=True)
def _permute(V, F, O, vcorner, valence, vid, attr, nv, nf, p, pf):  # pragma: no cover
    # Reorder a compact mesh in place: new vertex i is old vertex p[i], new face j old face
    # pf[j]; every index (faces, opposite corners, vertex corners) follows.
    q = np.empty(nv, dtype=np.int64)
    for i in range(nv):
        q[p[i]] = i
    qf = np.empty(nf, dtype=np.int64)
    for j in range(nf):
        qf[pf[j]] = j
    V2 = V[:nv].copy()
    vid2 = vid[:nv].copy()
    val2 = valence[:nv].copy()
    attr2 = attr[:nv].copy()
    vc2 = vcorner[:nv].copy()
    for i in range(nv):
        o = p[i]
        for d in range(3):
            V[i, d] = V2[o, d]
        vid[i] = vid2[o]
        valence[i] = val2[o]
        for j in range(attr.shape[1]):
            attr[i, j] = attr2[o, j]
        c = vc2[o]
        vcorner[i] = 3 * qf[c // 3] + c % 3
    F2 = F[:nf].copy()
    O2 = O[: 3 * nf].copy()
    for j in range(nf):
        g = pf[j]
        for k in range(3):
            F[j, k] = q[F2[g, k]]
            o = O2[3 * g + k]
            O[3 * j + k] = -1 if o < 0 else 3 * qf[o // 3] + o % 3


def morton_order(P: np.ndarray, bits: int = 21) -> np.ndarray:
    """A permutation that sorts points ``P`` (n, 3) along a Z-order (Morton) curve of their
    bounding box, so that points near in space are mostly near in the order (stable, exact)."""
    P = np.asarray(P, dtype=np.float64)
    if P.shape[0] == 0:
        return np.zeros(0, dtype=np.int64)
    lo = P.min(axis=0)
    span = float((P.max(axis=0) - lo).max()) or 1.0
    top = (1 << bits) - 1
    q = np.clip(((P - lo) / span * top).astype(np.int64), 0, top)
    code = np.zeros(P.shape[0], dtype=np.int64)
    for b in range(bits):
        for a in range(3):
            code |= ((q[:, a] >> b) & 1) << (3 * b + a)
    return np.argsort(code, kind="stable").astype(np.int64)


@dataclass
class SurfaceMesh:
    """A manifold triangle surface with boundary in preallocated, numba-friendly arrays.

    Attributes
    ----------
    V : (cap_v, 3) float64
        Positions; rows ``[0, nv)`` are slots in use (alive or tombstoned).
    F : (cap_f, 3) int64
        Faces; rows ``[0, nf)`` in use.
    O : (3 cap_f,) int64
        Opposite corner across the edge opposite each corner, ``-1`` on the boundary.
    vcorner : (cap_v,) int64
        One corner incident to each vertex.
    valence : (cap_v,) int64
        Number of edges at each vertex.
    valive, falive : bool arrays
        Alive flags (tombstones between :meth:`compact` calls).
    vid : (cap_v,) int64
        Persistent vertex ids: a split gives the new vertex a fresh id, a collapse keeps the
        survivor's.
    attr : (cap_v, k) float64
        Per-vertex attributes, named by ``attr_names``, carried through operations by
        ``split_rules`` / ``collapse_rules``.
    """

    V: np.ndarray
    F: np.ndarray
    O: np.ndarray
    vcorner: np.ndarray
    valence: np.ndarray
    valive: np.ndarray
    falive: np.ndarray
    vid: np.ndarray
    attr: np.ndarray
    nv: int
    nf: int
    next_id: int
    attr_names: list[str] = field(default_factory=list)
    split_rules: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    collapse_rules: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_arrays(
        cls,
        V: np.ndarray,
        F: np.ndarray,
        *,
        ids: np.ndarray | None = None,
        capacity: int | None = None,
    ) -> SurfaceMesh:
        """Build from positions ``V`` (n, 3) and faces ``F`` (m, 3).

        Raises :class:`MeshError` for arrays that are not a manifold triangle surface (use
        :func:`cabbage.mesh.check.check_mesh` first for a detailed diagnosis of files).
        """
        V = np.asarray(V, dtype=np.float64)
        F = np.asarray(F, dtype=np.int64)
        if V.ndim != 2 or V.shape[1] != 3 or V.shape[0] == 0:
            raise MeshError(f"vertices must be a non-empty (n, 3) array, got shape {V.shape}")
        if F.ndim != 2 or F.shape[1] != 3 or F.shape[0] == 0:
            raise MeshError(f"faces must be a non-empty (m, 3) array, got shape {F.shape}")
        n, m = V.shape[0], F.shape[0]
        if F.min() < 0 or F.max() >= n:
            raise MeshError(f"face indices must lie in 0..{n - 1}")
        cap_v = max(capacity or 0, 2 * n, 16)
        cap_f = max(2 * cap_v, 2 * m, 32)
        Vc = np.zeros((cap_v, 3))
        Vc[:n] = V
        Fc = np.zeros((cap_f, 3), dtype=np.int64)
        Fc[:m] = F
        O0, bad = _corner_opposites(np.ascontiguousarray(F), np.int64(n))
        if bad:
            raise MeshError(f"{bad} edge(s) are shared by more than two faces (non-manifold)")
        Oc = np.full(3 * cap_f, -1, dtype=np.int64)
        Oc[: 3 * m] = O0
        valive = np.zeros(cap_v, dtype=np.bool_)
        valive[:n] = True
        falive = np.zeros(cap_f, dtype=np.bool_)
        falive[:m] = True
        vcorner, valence = _vertex_info(Fc, Oc, np.int64(m), valive, np.int64(n))
        if np.any(vcorner[:n] < 0):
            raise MeshError(
                f"{int(np.sum(vcorner[:n] < 0))} vertex(es) are not used by any face"
            )
        vid = np.full(cap_v, -1, dtype=np.int64)
        if ids is None:
            vid[:n] = np.arange(n)
            next_id = n
        else:
            ids = np.asarray(ids, dtype=np.int64)
            if ids.shape != (n,) or len(np.unique(ids)) != n:
                raise MeshError("vertex ids must be n distinct integers")
            vid[:n] = ids
            next_id = int(ids.max()) + 1
        return cls(
            V=Vc, F=Fc, O=Oc, vcorner=vcorner, valence=valence, valive=valive,
            falive=falive, vid=vid, attr=np.zeros((cap_v, 0)), nv=n, nf=m,
            next_id=next_id,
        )

    def copy(self) -> SurfaceMesh:
        """A deep copy (used to keep the last good state)."""
        return SurfaceMesh(
            V=self.V.copy(), F=self.F.copy(), O=self.O.copy(), vcorner=self.vcorner.copy(),
            valence=self.valence.copy(), valive=self.valive.copy(), falive=self.falive.copy(),
            vid=self.vid.copy(), attr=self.attr.copy(), nv=self.nv, nf=self.nf,
            next_id=self.next_id, attr_names=list(self.attr_names),
            split_rules=self.split_rules.copy(), collapse_rules=self.collapse_rules.copy(),
        )

    # ------------------------------------------------------------------ attributes
    def add_attribute(
        self, name: str, split_rule: int, collapse_rule: int, value: float | np.ndarray = 0.0
    ) -> None:
        """Declare a per-vertex attribute and how splits and collapses carry it."""
        if name in self.attr_names:
            raise ValueError(f"attribute {name!r} exists already")
        col = np.zeros((self.V.shape[0], 1))
        col[: self.nv, 0] = value
        self.attr = np.ascontiguousarray(np.concatenate([self.attr, col], axis=1))
        self.attr_names.append(name)
        self.split_rules = np.append(self.split_rules, np.int64(split_rule))
        self.collapse_rules = np.append(self.collapse_rules, np.int64(collapse_rule))

    def attribute_index(self, name: str) -> int:
        """Column of attribute ``name`` in :attr:`attr`."""
        try:
            return self.attr_names.index(name)
        except ValueError:
            raise KeyError(f"no attribute {name!r}; have {self.attr_names}") from None

    def attribute(self, name: str) -> np.ndarray:
        """View of attribute ``name`` over the slots in use, (nv,) float64."""
        return self.attr[: self.nv, self.attribute_index(name)]

    # ------------------------------------------------------------------ capacity
    def reserve(self, extra_vertices: int, extra_faces: int) -> None:
        """Grow the arrays so that ``extra_vertices`` / ``extra_faces`` more slots fit."""
        need_v = self.nv + extra_vertices
        if need_v > self.V.shape[0]:
            cap = max(need_v, int(1.5 * self.V.shape[0]))
            self.V = _grow(self.V, cap)
            self.vcorner = _grow(self.vcorner, cap, -1)
            self.valence = _grow(self.valence, cap)
            self.valive = _grow(self.valive, cap, False)
            self.vid = _grow(self.vid, cap, -1)
            self.attr = _grow(self.attr, cap)
        need_f = self.nf + extra_faces
        if need_f > self.F.shape[0]:
            cap = max(need_f, int(1.5 * self.F.shape[0]))
            self.F = _grow(self.F, cap)
            self.falive = _grow(self.falive, cap, False)
            self.O = _grow(self.O, 3 * cap, -1)

    # ------------------------------------------------------------------ views
    @property
    def n_vertices(self) -> int:
        """Number of alive vertices."""
        return int(np.count_nonzero(self.valive[: self.nv]))

    @property
    def n_faces(self) -> int:
        """Number of alive faces."""
        return int(np.count_nonzero(self.falive[: self.nf]))

    def compact(self) -> None:
        """Remove tombstones in place: alive vertices and faces become ``[0, nv)``, ``[0, nf)``."""
        nv, nf = _compact(
            self.V, self.F, self.O, self.vcorner, self.valence, self.valive, self.falive,
            self.vid, self.attr, np.int64(self.nv), np.int64(self.nf),
        )
        self.nv, self.nf = int(nv), int(nf)

    def reorder(self) -> None:
        """Renumber vertices along a Morton curve of their positions and faces by their first
        vertex, so that what is near in space is near in memory (every neighbourhood kernel
        then reads memory mostly in order).  The surface, ids and attributes are unchanged;
        only slot numbers move.  Compacts first when needed."""
        if not self.is_compact():
            self.compact()
        p = morton_order(self.V[: self.nv])
        q = np.empty_like(p)
        q[p] = np.arange(p.shape[0])
        pf = np.argsort(q[self.F[: self.nf]].min(axis=1), kind="stable").astype(np.int64)
        _permute(self.V, self.F, self.O, self.vcorner, self.valence, self.vid, self.attr,
                 np.int64(self.nv), np.int64(self.nf), p, pf)

    def is_compact(self) -> bool:
        """True when no tombstones are in use."""
        return bool(self.valive[: self.nv].all() and self.falive[: self.nf].all())

    def to_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Plain ``(V (n, 3) float64, F (m, 3) int64)`` copies of the alive part."""
        if not self.is_compact():
            m = self.copy()
            m.compact()
            return m.to_arrays()
        return self.V[: self.nv].copy(), self.F[: self.nf].copy()

    def positions(self) -> np.ndarray:
        """View of the positions in use, (nv, 3); valid as dense array after :meth:`compact`."""
        return self.V[: self.nv]

    def faces(self) -> np.ndarray:
        """View of the faces in use, (nf, 3)."""
        return self.F[: self.nf]

    def ids(self) -> np.ndarray:
        """View of the persistent ids in use, (nv,)."""
        return self.vid[: self.nv]

    def index_of_id(self, vertex_id: int) -> int:
        """Current slot of persistent id ``vertex_id`` or -1 if it no longer exists."""
        hit = np.flatnonzero((self.vid[: self.nv] == vertex_id) & self.valive[: self.nv])
        return int(hit[0]) if hit.size else -1


def _grow(a: np.ndarray, cap: int, fill: float | int | bool = 0) -> np.ndarray:
    shape = (cap,) + a.shape[1:]
    out = np.full(shape, fill, dtype=a.dtype)
    out[: a.shape[0]] = a
    return out


@njit(cache=True, parallel=True)
def edges_from_corners(F, O, nf):  # pragma: no cover - compiled
    """Edge tables of a compact mesh straight from its corner table, O(m).

    Returns ``E`` (e, 2), ``EF`` (e, 2), ``EO`` (e, 2) with the conventions of
    :mod:`cabbage.mesh.adjacency` (``E[i, 0] < E[i, 1]``; ``-1`` where there is no second face),
    edges in corner storage order.  An edge is owned by its boundary corner or by the lower of
    its two corners; faces are counted and filled in parallel from a prefix sum of the owned
    corners, so the tables do not depend on the number of threads.
    """
    start = np.empty(nf + 1, dtype=np.int64)
    start[0] = 0
    for f in prange(nf):
        own = 0
        for k in range(3):
            c = 3 * f + k
            if O[c] < 0 or c < O[c]:
                own += 1
        start[f + 1] = own
    for f in range(nf):
        start[f + 1] += start[f]
    ne = start[nf]
    E = np.empty((ne, 2), dtype=np.int64)
    EF = np.empty((ne, 2), dtype=np.int64)
    EO = np.empty((ne, 2), dtype=np.int64)
    for f in prange(nf):
        i = start[f]
        for k in range(3):
            c = 3 * f + k
            o = O[c]
            if o < 0 or c < o:
                a = F[f, (k + 1) % 3]
                b = F[f, (k + 2) % 3]
                if a > b:
                    a, b = b, a
                E[i, 0] = a
                E[i, 1] = b
                EF[i, 0] = f
                EO[i, 0] = F[f, k]
                if o >= 0:
                    EF[i, 1] = o // 3
                    EO[i, 1] = F[o // 3, o % 3]
                else:
                    EF[i, 1] = -1
                    EO[i, 1] = -1
                i += 1
    return E, EF, EO


def boundary_edges_from_corners(F: np.ndarray, O: np.ndarray, nf: int) -> np.ndarray:
    """Boundary edges ``(b, 2)`` of a compact mesh, ``[i, 0] < [i, 1]``, in corner order.

    The rows of ``edges_from_corners``'s ``E`` with no second face, without building the rest.
    """
    c = np.flatnonzero(O[: 3 * nf] < 0)
    f, k = c // 3, c % 3
    a = F[f, (k + 1) % 3]
    b = F[f, (k + 2) % 3]
    return np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1).astype(np.int64)


def count_edges(mesh: SurfaceMesh) -> int:
    """Number of edges of the alive faces."""
    c = np.flatnonzero(np.repeat(mesh.falive[: mesh.nf], 3))
    o = mesh.O[c]
    return int(np.count_nonzero((o < 0) | (c < o)))
