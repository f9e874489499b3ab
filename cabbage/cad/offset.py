"""Offset a quad sheet into a closed solid of given thickness (SPEC section 4).

The solid is the boundary of the thickened sheet, built as the orientation double cover of the
sheet: every sheet vertex ``v`` has two copies, ``v`` (displaced by ``d_plus`` along its unit
normal ``n_v``) and ``v + n`` (displaced by ``d_minus``).  Each quad gives a front face on the
side its own winding points to and a reversed back face on the other side; each boundary edge
gives a wall quad joining the two sheets, which meets them at a crisp (creased) rim.  Because the
side of each corner is taken from the winding of the face *relative to its vertex umbrella*
(``cabbage.cad.topology.umbrella_signs``), the same construction closes a Möbius band: with a
centred thickness its two offset sheets join into one closed orientable surface.

Sides (the sheet's normal is the direction its consistent winding points to):

* ``outer``: the sheet is one face of the solid, the other is offset by ``+thickness``.
* ``inner``: the other face is offset by ``-thickness``.
* ``both``: the faces are at ``+-thickness / 2`` (the only choice for a non-orientable sheet).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from cabbage.cad.checks import triangulate_quads
from cabbage.cad.topology import polygon_edges, umbrella_signs
from cabbage.errors import MeshError, ParameterError

SIDES = ("outer", "inner", "both")


@dataclass(frozen=True)
class Solid:
    """A closed quad mesh bounding a thickened sheet.

    Attributes
    ----------
    V : (2 n, 3) float64
        Vertex positions: rows ``0..n-1`` on the ``+`` side, ``n..2n-1`` on the ``-`` side.
    Q : (m', 4) int64
        Outward-wound quads: front faces, back faces, then rim walls.
    n_front : int
        Number of front (``+`` side) quads; the next ``n_front`` are back quads.
    n_wall : int
        Number of wall quads (one per boundary edge of the sheet).
    thickness : float
        The thickness it was built with (input length units).
    base : (n, 3) float64
        The sheet's vertices: solid vertex ``v`` and ``v + n`` are ``base[v]`` moved along
        ``normals[v]``.
    normals : (n, 3) float64
        Unit vertex normals of the sheet (``sheet_normals``).
    displacement : (2 n, 3) float64
        ``V - [base; base]``: each solid vertex's offset from its sheet vertex.
    """

    V: np.ndarray
    Q: np.ndarray
    n_front: int
    n_wall: int
    thickness: float
    base: np.ndarray
    normals: np.ndarray
    displacement: np.ndarray

    def triangles(self) -> np.ndarray:
        """(2 m', 3) int64 triangles of the solid, each quad split in two.

        A front quad and its back quad are split along the same diagonal of their sheet quad
        (the shorter one on the sheet), so that for any thickness the two triangulated faces
        are offsets of one triangulated sheet and cannot cross for want of agreement.
        """
        m = self.n_front
        sheet = self.Q[:m] % (self.V.shape[0] // 2)
        d02 = np.linalg.norm(self.base[sheet[:, 0]] - self.base[sheet[:, 2]], axis=1)
        d13 = np.linalg.norm(self.base[sheet[:, 1]] - self.base[sheet[:, 3]], axis=1)
        use02 = np.ones(self.Q.shape[0], dtype=bool)
        use02[:m] = d02 <= d13
        use02[m : 2 * m] = ~use02[:m]  # the back quad runs q3 q2 q1 q0: q0-q2 is its 1-3
        return triangulate_quads(self.Q, use02=use02)


def _vertex_face_csr(P: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertex-face CSR of polygon faces ``P`` (m, k): ``fptr`` (n+1,), ``fidx`` (k m,)."""
    m, k = P.shape
    flat = P.reshape(-1)
    order = np.argsort(flat, kind="stable")
    fidx = (order // k).astype(np.int64)
    fptr = np.zeros(n + 1, dtype=np.int64)
    np.add.at(fptr, flat + 1, 1)
    return np.cumsum(fptr), fidx


def sheet_normals(V: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit vertex normals of a polygon sheet and the umbrella sign of every face corner.

    Parameters
    ----------
    V : (n, 3) float64
    P : (m, k) int64, k = 3 or 4

    Returns
    -------
    N : (n, 3) float64
        Unit normals: the area-weighted sum of the incident face normals, each signed by its
        umbrella sign.  On a consistently wound sheet this is the winding's normal.
    S : (m, k) int8
        Umbrella signs (+1 / -1) of each corner.

    Raises
    ------
    MeshError
        At a non-manifold vertex or a vertex whose normal vanishes.
    """
    n = V.shape[0]
    P = np.ascontiguousarray(P, dtype=np.int64)
    fptr, fidx = _vertex_face_csr(P, n)
    S, bad = umbrella_signs(P, fptr, fidx, np.int64(n))
    if bad:
        raise MeshError(f"sheet has {bad} non-manifold vertices (faces meet only at a vertex)")
    if P.shape[1] == 4:
        A = 0.5 * np.cross(V[P[:, 2]] - V[P[:, 0]], V[P[:, 3]] - V[P[:, 1]])
    else:
        A = 0.5 * np.cross(V[P[:, 1]] - V[P[:, 0]], V[P[:, 2]] - V[P[:, 0]])
    N = np.zeros((n, 3))
    for i in range(P.shape[1]):
        np.add.at(N, P[:, i], S[:, i, None] * A)
    norm = np.linalg.norm(N, axis=1)
    used = fptr[1:] > fptr[:-1]
    if np.any(norm[used] <= 1e-300):
        raise MeshError("sheet has a vertex whose normal vanishes (a degenerate fold)")
    N[used] /= norm[used, None]
    return N, S


@njit(cache=True)
def _corner_normals(V, P, S, fptr, fidx, v, out):  # pragma: no cover - compiled
    # unit normals of the corner triangles (prev, v, next) of the faces around v, signed by
    # their umbrella signs, into out[:k]; returns k
    k = 0
    deg = P.shape[1]
    for t in range(fptr[v], fptr[v + 1]):
        f = fidx[t]
        c = 0
        for i in range(deg):
            if P[f, i] == v:
                c = i
        a = P[f, (c + 1) % deg]
        b = P[f, (c + deg - 1) % deg]
        x = np.cross(V[a] - V[v], V[b] - V[v])
        norm = np.sqrt(x @ x)
        if norm > 0.0:
            out[k] = x * (S[f, c] / norm)
            k += 1
    return k


@njit(cache=True)
def _min_dot(buf, k, c):  # pragma: no cover - compiled
    # the smallest dot of c with buf[:k] (2 when k == 0)
    d = 2.0
    for t in range(k):
        d = min(d, buf[t] @ c)
    return d


@njit(cache=True)
def _cap_centre(buf, k, start, iterations):  # pragma: no cover - compiled
    # the centre of the smallest spherical cap holding the unit vectors buf[:k], by the
    # Badoiu-Clarkson iteration from the unit vector start
    c = start.copy()
    for it in range(iterations):
        j = 0
        dm = 2.0
        for t in range(k):
            d = buf[t] @ c
            if d < dm:
                dm = d
                j = t
        c = c + (buf[j] - c) / (it + 2.0)
        c /= np.sqrt(c @ c)
    return c


@njit(cache=True)
def _take_cap_centre(buf, k, N, v, d0, iterations):  # pragma: no cover - compiled
    # N[v] becomes the centre of the smallest cap holding buf[:k] when that makes a larger
    # smallest dot than d0 (N[v]'s); returns the smallest dot of the normal kept
    c = _cap_centre(buf, k, N[v], iterations)
    d1 = _min_dot(buf, k, c)
    if d1 > d0:
        N[v] = c
        return d1
    return d0


@njit(cache=True)
def _minimax_normals(V, P, S, N, fptr, fidx, good, iterations):  # pragma: no cover - compiled
    # where the smallest dot of N[v] with its corner normals is below `good`, replace N[v] by
    # the centre of the smallest spherical cap holding the corner normals (Badoiu-Clarkson
    # iteration), if that is better.  Returns the smallest dot per vertex.
    n = V.shape[0]
    worst = np.ones(n)
    buf = np.empty((64, 3))
    for v in range(n):
        cnt = fptr[v + 1] - fptr[v]
        if cnt == 0:
            continue
        if cnt > buf.shape[0]:
            buf = np.empty((2 * cnt, 3))
        k = _corner_normals(V, P, S, fptr, fidx, v, buf)
        if k == 0:
            continue
        d0 = _min_dot(buf, k, N[v])
        worst[v] = d0 if d0 >= good else _take_cap_centre(buf, k, N, v, d0, iterations)
    return worst


def offset_normals(
    V: np.ndarray, P: np.ndarray, good: float = 0.5, start: np.ndarray | None = None,
    keep: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertex normals for offsetting a polygon sheet, and how well they fit its corners.

    The area-weighted normals of ``sheet_normals``, except at vertices where one of them makes
    an angle of more than ``arccos(good)`` with the normal of a corner triangle
    ``(prev, v, next)`` of a face around it (a sharp crease or cone): there the normal is the
    centre of the smallest spherical cap that holds all the corner normals (the direction
    farthest from the worst of them).  A corner whose normal turns against the vertex normal
    folds over in the offset at any thickness.  ``start`` (n, 3) gives the normals to begin
    with instead of the area-weighted ones (any sign: each is turned to the side of its
    area-weighted one), e.g. the grown surface's normals at the vertices of its quad sheet.
    ``keep`` (n,) bool marks vertices whose ``start`` normals are used as they are (turned to
    the winding's side only), e.g. ones already fitted to the patches (``transverse_normals``).

    Returns
    -------
    N : (n, 3) float64
        Unit normals.
    S : (m, k) int8
        Umbrella signs of each corner.
    worst : (n,) float64
        Smallest dot product of ``N[v]`` with a corner normal at ``v`` (at most 1; not above
        0 where no direction has every corner of the umbrella on its positive side).
    """
    N, S = sheet_normals(V, P)
    if start is not None:
        start = np.asarray(start, dtype=np.float64)
        flip = np.einsum("ij,ij->i", start, N) < 0
        N = np.where(flip[:, None], -start, start)
        N = N / np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)
    n = V.shape[0]
    P = np.ascontiguousarray(P, dtype=np.int64)
    fptr, fidx = _vertex_face_csr(P, n)
    given = N.copy()
    worst = _minimax_normals(
        np.ascontiguousarray(V, dtype=np.float64), P, S.astype(np.float64), N, fptr, fidx,
        float(good), 200,
    )
    if keep is not None and start is not None:
        keep = np.asarray(keep, dtype=bool)
        N[keep] = given[keep]
    return N, S, worst


@njit(cache=True)
def _cap_centres(N, C, Q, S, fptr, fidx, todo, iterations):  # pragma: no cover - compiled
    # for each vertex v in todo: the centre of the smallest spherical cap holding the unit
    # normals C[q, t] (times the umbrella sign of v's corner in q) of every sampled triangle t
    # of every patch q around v (Badoiu-Clarkson, from N[v]), put into N[v] when it makes a
    # larger smallest dot than N[v] did; returns the smallest dot per vertex of todo
    out = np.empty(todo.shape[0])
    per = C.shape[1]
    buf = np.empty((64 * per, 3))
    for i in range(todo.shape[0]):
        v = todo[i]
        cnt = (fptr[v + 1] - fptr[v]) * per
        if cnt > buf.shape[0]:
            buf = np.empty((2 * cnt, 3))
        k = 0
        for e in range(fptr[v], fptr[v + 1]):
            q = fidx[e]
            sign = 1.0
            for c in range(Q.shape[1]):
                if Q[q, c] == v:
                    sign = S[q, c]
            for t in range(per):
                buf[k] = sign * C[q, t]
                k += 1
        if k == 0:
            out[i] = 1.0
            continue
        out[i] = _take_cap_centre(buf, k, N, v, _min_dot(buf, k, N[v]), iterations)
    return out


def transverse_normals(
    V: np.ndarray, Q: np.ndarray, N: np.ndarray, C: np.ndarray, todo: np.ndarray,
    iterations: int = 400,
) -> np.ndarray:
    """Offset normals fitted to the sampled patches at the vertices ``todo``.

    Each sample of a patch moves with the thickness along the blend of its corners' normals,
    so a patch is offset without turning over (no crossing of the shell's two faces at small
    thicknesses) when every corner's normal makes an acute angle with every sampled triangle
    of the patch (a convex blend of such normals does too).  At each vertex of ``todo`` the
    normal becomes the centre of the smallest spherical cap holding the normals of the
    sampled triangles of its patches, when that is better than the normal it has.

    Parameters
    ----------
    V : (n, 3) float64
    Q : (m, 4) int64
        The sheet.
    N : (n, 3) float64
        Its unit offset normals (changed copy returned).
    C : (m, k, 3) float64
        Unit normals of the ``k`` sampled triangles of each sheet patch, wound like ``Q``.
    todo : (t,) int64
        The vertices to fit.

    Returns
    -------
    (n, 3) float64
        The normals, changed at (some of) ``todo``.
    """
    Q = np.ascontiguousarray(Q, dtype=np.int64)
    n = V.shape[0]
    _, S = sheet_normals(V, Q)
    fptr, fidx = _vertex_face_csr(Q, n)
    # the same sign convention as thicken: S relative to the normals' side
    out = np.ascontiguousarray(N, dtype=np.float64).copy()
    _cap_centres(out, np.ascontiguousarray(C, dtype=np.float64), Q, S.astype(np.float64),
                 fptr, fidx, np.ascontiguousarray(todo, dtype=np.int64), int(iterations))
    return out


def thicken(
    V: np.ndarray,
    Q: np.ndarray,
    thickness: float,
    side: str = "both",
    orientable: bool = True,
    normals: np.ndarray | None = None,
    keep: np.ndarray | None = None,
) -> Solid:
    """Offset the quad sheet ``(V, Q)`` into a closed solid.

    Parameters
    ----------
    V : (n, 3) float64
        Sheet vertices.
    Q : (m, 4) int64
        Sheet quads, consistently wound if the sheet is orientable.
    thickness : float
        Solid thickness (input length units), > 0.
    side : {"outer", "inner", "both"}
        Where the material goes relative to the sheet's winding normal.
    orientable : bool
        Whether ``Q`` is consistently wound; one-sided offsets need it.
    normals : (n, 3) float64, optional
        Normals to start ``offset_normals`` from (any sign), e.g. ``QuadMesh.normals``.
    keep : (n,) bool, optional
        Vertices whose ``normals`` are used as they are (``offset_normals``).

    Returns
    -------
    Solid

    Raises
    ------
    ParameterError
        For a non-positive thickness or an unknown side.
    MeshError
        For a one-sided offset of a non-orientable sheet, or a closed sheet.
    """
    if not thickness > 0.0 or not np.isfinite(thickness):
        raise ParameterError(f"thickness must be a positive number, got {thickness}")
    if side not in SIDES:
        raise ParameterError(f"side must be one of {', '.join(SIDES)}, got {side!r}")
    if not orientable and side != "both":
        raise MeshError(
            f"side {side!r} needs an orientable sheet; this one is non-orientable "
            "(a Möbius band has no outer side): use --side both"
        )
    V = np.ascontiguousarray(V, dtype=np.float64)
    Q = np.ascontiguousarray(Q, dtype=np.int64)
    n, m = V.shape[0], Q.shape[0]
    N, S, _ = offset_normals(V, Q, start=normals, keep=keep)
    d_plus, d_minus = {
        "outer": (thickness, 0.0),
        "inner": (0.0, -thickness),
        "both": (0.5 * thickness, -0.5 * thickness),
    }[side]
    D = np.concatenate([d_plus * N, d_minus * N])
    X = np.concatenate([V, V]) + D
    front = Q + n * (S < 0)
    back = (Q + n * (S > 0))[:, ::-1]
    edges = polygon_edges(Q, n)
    h = edges.EH[edges.EH[:, 1] < 0, 0]
    if h.size == 0:
        raise MeshError("sheet is closed (no boundary): the CAD stage needs an open surface")
    f, i = h // 4, h % 4
    j = (i + 1) % 4
    a, b = Q[f, i], Q[f, j]
    sa, sb = S[f, i], S[f, j]
    ap = a + n * (sa < 0)
    bp = b + n * (sb < 0)
    am = a + n * (sa > 0)
    bm = b + n * (sb > 0)
    walls = np.stack([bp, ap, am, bm], axis=1)
    QS = np.ascontiguousarray(np.concatenate([front, back, walls]), dtype=np.int64)
    return Solid(V=X, Q=QS, n_front=m, n_wall=int(walls.shape[0]), thickness=float(thickness),
                 base=V, normals=N, displacement=D)


def signed_volume(V: np.ndarray, T: np.ndarray) -> float:
    """Signed volume of a closed triangle mesh ``(V (n,3), T (m,3))`` (positive if outward).

    Summed about the centre of the bounding box, not the origin: the sum is the same, but a
    solid far from the origin would lose it to cancellation.
    """
    V = np.asarray(V, dtype=np.float64)
    if V.size:
        V = V - 0.5 * (V.min(axis=0) + V.max(axis=0))
    a, b, c = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def sheet_area(V: np.ndarray, Q: np.ndarray) -> float:
    """Area of a quad sheet, from its triangulation along the shorter diagonals."""
    T = triangulate_quads(Q, V)
    return float(0.5 * np.linalg.norm(
        np.cross(V[T[:, 1]] - V[T[:, 0]], V[T[:, 2]] - V[T[:, 0]]), axis=1
    ).sum())
