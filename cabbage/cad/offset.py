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

from cabbage.cad.checks import self_intersecting_faces, triangulate_quads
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
    """

    V: np.ndarray
    Q: np.ndarray
    n_front: int
    n_wall: int
    thickness: float

    def triangles(self) -> np.ndarray:
        """(2 m', 3) int64 triangles of the solid, each quad split along its shorter diagonal."""
        return triangulate_quads(self.Q, self.V)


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


def thicken(
    V: np.ndarray, Q: np.ndarray, thickness: float, side: str = "both", orientable: bool = True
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
    N, S = sheet_normals(V, Q)
    d_plus, d_minus = {
        "outer": (thickness, 0.0),
        "inner": (0.0, -thickness),
        "both": (0.5 * thickness, -0.5 * thickness),
    }[side]
    X = np.concatenate([V + d_plus * N, V + d_minus * N])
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
    return Solid(V=X, Q=QS, n_front=m, n_wall=int(walls.shape[0]), thickness=float(thickness))


def signed_volume(V: np.ndarray, T: np.ndarray) -> float:
    """Signed volume of a closed triangle mesh ``(V (n,3), T (m,3))`` (positive if outward)."""
    a, b, c = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def sheet_area(V: np.ndarray, Q: np.ndarray) -> float:
    """Area of a quad sheet, from its triangulation along the shorter diagonals."""
    T = triangulate_quads(Q, V)
    return float(0.5 * np.linalg.norm(
        np.cross(V[T[:, 1]] - V[T[:, 0]], V[T[:, 2]] - V[T[:, 0]]), axis=1
    ).sum())


def solid_defects(solid: Solid, sheet_V: np.ndarray) -> tuple[int, int]:
    """Count the faults that make a solid unusable.

    Parameters
    ----------
    solid : Solid
    sheet_V : (n, 3) float64
        The sheet it was offset from.

    Returns
    -------
    inverted : int
        Front/back triangles whose normal turned against the sheet's (the offset folded over
        where the thickness exceeds the local radius of curvature).
    intersecting : int
        Triangles that cross another triangle of the solid.
    """
    T = solid.triangles()
    nsheet = 2 * (2 * solid.n_front)
    Ts = T[:nsheet]
    base = np.concatenate([sheet_V, sheet_V])
    def tri_n(X, U):
        return np.cross(X[U[:, 1]] - X[U[:, 0]], X[U[:, 2]] - X[U[:, 0]])
    nb = tri_n(base, Ts)
    no = tri_n(solid.V, Ts)
    # a sheet side with zero displacement is the sheet itself: only inversions count
    inverted = int(np.count_nonzero(np.einsum("ij,ij->i", nb, no) <= 0.0))
    intersecting = int(np.count_nonzero(self_intersecting_faces(solid.V, T)))
    return inverted, intersecting


def safe_thicken(
    V: np.ndarray,
    Q: np.ndarray,
    thickness: float,
    side: str = "both",
    orientable: bool = True,
    steps: int = 8,
) -> Solid:
    """``thicken``, refusing a thickness at which the solid folds or intersects itself.

    On refusal, bisects for the largest thickness in ``(0, thickness)`` that gives a clean solid
    (to ``thickness / 2**steps``) and names it in the message.

    Raises
    ------
    MeshError
        If the solid at ``thickness`` has inverted or self-intersecting faces.
    """
    solid = thicken(V, Q, thickness, side, orientable)
    inv, hit = solid_defects(solid, V)
    if inv == 0 and hit == 0:
        return solid
    lo, hi = 0.0, float(thickness)
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        a, b = solid_defects(thicken(V, Q, mid, side, orientable), V)
        if a == 0 and b == 0:
            lo = mid
        else:
            hi = mid
    what = []
    if hit:
        what.append(f"{hit} self-intersecting faces")
    if inv:
        what.append(f"{inv} folded faces")
    safe = f"the largest safe thickness is about {lo:.4g}" if lo > 0 else (
        f"even {thickness / 2**steps:.3g} is not safe: the sheet has folds too sharp to offset "
        "to this side (try --side both, --subdivide 1 or a larger --fraction)"
    )
    raise MeshError(
        f"thickness {thickness:g} ({side}) makes the shell intersect itself "
        f"({' and '.join(what)}) in tight curls; {safe}"
    )
