"""The shell of a quad sheet at any thickness, and the largest thickness it can take.

A ``ShellFamily`` holds everything about the solid that does not depend on the thickness: its
quads, the sheet's patches and, per unit of thickness, how far every control point and every
sample of every patch moves.  The patches at thickness ``t`` are ``nets0 + t * nets1`` (the
nets are affine in the thickness, ``cabbage.cad.bezier``), so a family checks any thickness
in about a second on a 30,000-vertex sheet.

The check is made on the final geometry: every patch (bicubic or bilinear, as written to the
files) is sampled on a ``CHECK_RES`` x ``CHECK_RES`` grid, the samples are welded into one
triangle mesh, and the shell is refused if

* a triangle crosses another triangle it shares no vertex with (``cabbage.intersect``, exact), or
* a triangle of one of the two faces of the shell turned against the same triangle of the
  sheet (the offset folded over where the sheet is curved more tightly than the thickness).

Front and back patches are split along matching diagonals (``bezier.back_flags``), so the two
faces of a thin shell are offsets of one tessellation and cannot cross for want of agreement.
The same welded mesh is the STL the CAD stage writes.

``ShellFamily.fit`` may make the shell thinner where it fails at a crumpled point
(``QuadMesh.crumpled``: the relieved regions and the rim quads), never elsewhere;
``largest_safe`` searches for the largest thickness ``fit`` passes, on a ladder of thicknesses
fixed by the form's mean edge length (not by the thickness asked).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cabbage.cad.bezier import (
    back_flags,
    bilinear_nets,
    grid_triangles,
    sample_patches,
    solid_nets,
)
from cabbage.cad.offset import Solid, thicken, transverse_normals
from cabbage.cad.quads import QuadMesh
from cabbage.errors import MeshError

#: Samples per patch side for the check (and the STL): 2 gives 8 triangles per patch.
CHECK_RES = 2
#: Bisection steps when a thickness is refused, on a logarithmic scale between two rungs of
#: the search's ladder (a factor 2 apart): the answer is within a factor 2**(1/256) (0.27 %).
BISECTION_STEPS = 8
#: Where the search for the largest thickness starts, in mean edge lengths of the sheet.
SEARCH_START = 0.125
#: The thinnest thickness the search tries, in mean edge lengths (2**-10).
SEARCH_FLOOR = 2.0**-10
#: Rounds of halving the offsets at crumpled points before a thickness is refused (3: the
#: shell keeps at least an eighth of the thickness there).
THIN_ROUNDS = 3
#: At most this share of the sheet's vertices (plus ten) may be thinned.
THIN_SHARE = 0.01
#: Rounds of fitting the offset normals to the sampled patches where a patch turns against
#: its offset direction (``ShellFamily``, ``offset.transverse_normals``).
NORMAL_ROUNDS = 3
#: Steps and target cosine of ``ShellFamily._nudge``.
NUDGE_STEPS = 60
NUDGE_MARGIN = 0.1
#: ``ShellFamily.sheet_defects`` marks a patch where the cosine between a sample's offset
#: direction and the normal of a sampled sheet triangle at it is at most this: where the
#: direction turns against the triangle, the shell crosses itself at any thickness.
TRANSVERSE_MIN = 0.0


@dataclass(frozen=True)
class ShellCheck:
    """What the check found at one thickness.

    Attributes
    ----------
    thickness : float
    crossing : int
        Triangles of the sampled shell that cross another one.
    inverted : int
        Triangles of the two faces that turned against the sheet.
    """

    thickness: float
    crossing: int
    inverted: int

    @property
    def ok(self) -> bool:
        """No crossing and no inverted triangle."""
        return self.crossing == 0 and self.inverted == 0


class ShellFamily:
    """The shells of one quad sheet at every thickness (see the module docstring).

    Parameters
    ----------
    sheet : QuadMesh
    side : {"outer", "inner", "both"}
    smooth : bool
        Bicubic patches (``bezier.solid_nets``) or bilinear ones through the quad corners.

    Attributes
    ----------
    scale : (n,) float64
        Per sheet vertex, the fraction of the thickness its offsets get: 1, except at the
        crumpled points ``fit`` thinned.
    """

    def __init__(self, sheet: QuadMesh, side: str = "both", smooth: bool = True) -> None:
        self.sheet = sheet
        self.side = side
        self.smooth = bool(smooth)
        n = sheet.V.shape[0]
        self._build(sheet.normals, None)
        # where a patch turns against its offset direction, fit the normals of its corners to
        # the sampled patches around them (``offset.transverse_normals``), a few rounds (the
        # bicubic patches follow their corners' tangent planes)
        keep = np.zeros(n, dtype=bool)
        turned = self._turned()
        best = (int(np.count_nonzero(turned)), self._unit.normals, None)
        for _ in range(NORMAL_ROUNDS):
            if not turned.any():
                break
            todo = np.unique(self.sheet.Q[turned])
            keep[todo] = True
            m = self._unit.n_front
            nt = self._sheet_normals[:m]
            nt = nt / np.maximum(np.linalg.norm(nt, axis=2, keepdims=True), 1e-300)
            N = transverse_normals(sheet.V, sheet.Q, self._unit.normals, nt, todo)
            N = self._nudge(N, np.flatnonzero(turned), nt)
            self._build(N, keep.copy())
            turned = self._turned()
            if np.count_nonzero(turned) < best[0]:
                best = (int(np.count_nonzero(turned)), self._unit.normals, keep.copy())
        if best[2] is None:
            keep[:] = False
            if NORMAL_ROUNDS and self._unit.normals is not best[1]:
                self._build(sheet.normals, None)  # no round did better: as it was
        elif self._unit.normals is not best[1]:
            keep = best[2]
            self._build(best[1], keep.copy())
        #: Sheet vertices whose offset normals were fitted to the patches around them.
        self.refitted = int(np.count_nonzero(keep))
        n = sheet.V.shape[0]
        self.crumpled = (np.zeros(n, dtype=bool) if sheet.crumpled is None
                         else np.asarray(sheet.crumpled, dtype=bool))
        self.scale = np.ones(n)
        self._set_scale(self.scale)

    # ----------------------------------------------------------------------------- geometry
    def _build(self, normals: np.ndarray, keep: np.ndarray | None) -> None:
        """The unit-thickness solid with these normals, and its sheet patches and samples."""
        sheet = self.sheet
        unit = thicken(sheet.V, sheet.Q, 1.0, self.side, sheet.orientable, normals=normals,
                       keep=keep)
        zero = dataclasses.replace(
            unit, V=np.concatenate([unit.base, unit.base]),
            displacement=np.zeros_like(unit.displacement), thickness=0.0,
        )
        self._unit = unit
        self.nets0 = self._nets(zero)
        self.flip = back_flags(unit)
        self.T_local = grid_triangles(CHECK_RES, self.flip)
        self.P0 = sample_patches(self.nets0, CHECK_RES)
        m2 = 2 * unit.n_front
        self._sheet_normals = self._triangle_normals(self.P0[:m2], self.T_local[:m2])
        self._labels: np.ndarray | None = None
        self.P1 = sample_patches(self._nets(unit) - self.nets0, CHECK_RES)

    def _nudge(self, N: np.ndarray, quads: np.ndarray, nt: np.ndarray,
               steps: int = NUDGE_STEPS) -> np.ndarray:
        """Normals turned so that the blended offset directions of ``quads`` make an acute
        angle with their sampled triangles (patch geometry held fixed).

        A sample's offset direction is the bilinear blend of its corners' (umbrella-signed)
        normals; where it makes less than ``NUDGE_MARGIN`` with a sampled triangle at it, each
        corner's normal is turned towards that triangle's normal in proportion to its weight
        in the blend, ``steps`` times (the cap centres of ``transverse_normals`` cannot do
        this where a vertex's patches spread over more than a hemisphere).
        """
        N = N.copy()
        Qf = self._unit.Q[quads]
        n = self.sheet.V.shape[0]
        corner = Qf % n
        sign = np.where(Qf >= n, -1.0, 1.0)  # the front uses a vertex's minus copy where its
        r1 = CHECK_RES + 1                    # umbrella sign is negative
        g = np.linspace(0.0, 1.0, r1)
        u, v = np.meshgrid(g, g, indexing="ij")
        u, v = u.ravel(), v.ravel()
        W = np.stack([(1 - u) * (1 - v), u * (1 - v), u * v, (1 - u) * v], axis=1)  # (k, 4)
        T = self.T_local[quads]  # (q, 8, 3) local sample indices
        nq = nt[quads]  # (q, 8, 3)
        for _ in range(steps):
            C = N[corner] * sign[..., None]  # (q, 4, 3)
            D = np.einsum("kc,qcx->qkx", W, C)  # (q, k, 3) blended directions
            D /= np.maximum(np.linalg.norm(D, axis=2, keepdims=True), 1e-300)
            push = np.zeros_like(N)
            worst = 1.0
            for c in range(3):
                s_idx = T[..., c]  # (q, 8)
                d = np.einsum("qtx,qtx->qt", np.take_along_axis(D, s_idx[..., None], 1), nq)
                worst = min(worst, float(d.min()))
                short = np.maximum(NUDGE_MARGIN - d, 0.0)  # (q, 8)
                w = W[s_idx] * short[..., None]  # (q, 8, 4)
                contrib = np.einsum("qtc,qtx->qcx", w, nq) * sign[..., None]
                np.add.at(push, corner.ravel(), contrib.reshape(-1, 3))
            if worst >= NUDGE_MARGIN:
                break
            N += 0.5 * push
            N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)
        return N

    def _turned(self) -> np.ndarray:
        """(q,) bool: sheet quads where a sample's offset direction makes no acute angle with a
        sampled triangle at it (``sheet_defects``)."""
        m = self._unit.n_front
        r1 = CHECK_RES + 1
        idx = np.arange(m)[:, None]
        T = self.T_local[:m]
        nt = self._sheet_normals[:m]
        nt = nt / np.maximum(np.linalg.norm(nt, axis=2, keepdims=True), 1e-300)
        # a sample's offset direction: front minus back displacement per unit thickness (the
        # same for every side); the back patch's samples run the other way along j
        back = self.P1[m : 2 * m].reshape(m, r1, r1, 3)[:, :, ::-1].reshape(m, r1 * r1, 3)
        D = self.P1[:m] - back
        D = D / np.maximum(np.linalg.norm(D, axis=2, keepdims=True), 1e-300)
        bad = np.zeros(m, dtype=bool)
        for c in range(3):
            dots = np.einsum("ijk,ijk->ij", D[idx, T[..., c]], nt)
            bad |= (dots <= TRANSVERSE_MIN).any(axis=1)
        return bad

    def _nets(self, solid: Solid) -> np.ndarray:
        return solid_nets(solid) if self.smooth else bilinear_nets(solid.V, solid.Q)

    def _set_scale(self, scale: np.ndarray) -> None:
        self.scale = np.asarray(scale, dtype=np.float64).copy()
        D = self._unit.displacement * np.concatenate([self.scale, self.scale])[:, None]
        solid = dataclasses.replace(self._unit, V=np.concatenate([self._unit.base] * 2) + D,
                                    displacement=D)
        self.nets1 = self._nets(solid) - self.nets0
        self.P1 = sample_patches(self.nets1, CHECK_RES)  # samples are linear in the nets

    @staticmethod
    def _triangle_normals(P: np.ndarray, T: np.ndarray) -> np.ndarray:
        idx = np.arange(P.shape[0])[:, None]
        a, b, c = P[idx, T[..., 0]], P[idx, T[..., 1]], P[idx, T[..., 2]]
        return np.cross(b - a, c - a)

    @property
    def n_patches(self) -> int:
        """Patches of every shell of the family (front, back, rim walls)."""
        return int(self._unit.Q.shape[0])

    def solid(self, thickness: float) -> Solid:
        """The quad solid at ``thickness`` (with the current ``scale``)."""
        D = (thickness * self._unit.displacement
             * np.concatenate([self.scale, self.scale])[:, None])
        return dataclasses.replace(self._unit, V=np.concatenate([self._unit.base] * 2) + D,
                                   displacement=D, thickness=float(thickness))

    def nets(self, thickness: float) -> np.ndarray:
        """The patches' control nets at ``thickness`` ((m, 4, 4, 3), or (m, 2, 2, 3) flat)."""
        return self.nets0 + thickness * self.nets1

    def samples(self, thickness: float) -> np.ndarray:
        """(m, (CHECK_RES+1)^2, 3) samples of every patch at ``thickness``."""
        return self.P0 + thickness * self.P1

    def tessellation(self, thickness: float) -> tuple[np.ndarray, np.ndarray]:
        """The welded samples at ``thickness``: watertight ``V`` (k, 3), ``T`` (8 m, 3)."""
        P = self.samples(thickness)
        m, k = P.shape[0], P.shape[1]
        flat = P.reshape(-1, 3)
        if self._labels is None:
            # samples shared by patches coincide at every thickness: weld by position and by
            # offset direction together, not at the first thickness asked (a huge one welded
            # nearly everything, a tiny one the front to the back, for every later check)
            self._labels = _weld_labels(self.P0.reshape(-1, 3), self.P1.reshape(-1, 3))
        label = self._labels
        first = np.full(label.max() + 1, -1, dtype=np.int64)
        first[label[::-1]] = np.arange(flat.shape[0])[::-1]
        T = (self.T_local + (np.arange(m) * k)[:, None, None]).reshape(-1, 3)
        return flat[first], label[T].astype(np.int64)

    # ----------------------------------------------------------------------------- checks
    def sheet_defects(self) -> np.ndarray:
        """(q,) bool: the sheet's quads whose patches no thickness can offset.

        A quad is marked when, on its sampled sheet patch, the offset direction at a sample
        (the blend of its corners' normals, along which the sample moves with the thickness)
        makes no acute angle (cosine at most ``TRANSVERSE_MIN``) with the normal of a sampled
        triangle there: such a patch is twisted (a quad folded sharply across both diagonals),
        and its two faces cross each other from the thinnest shell on.  A quad is also marked
        when its sampled patch crosses another one at zero thickness (the quad leaves the grown
        surface by more than the gap to a sheet close by).  The refusal names their number when
        no thickness works.
        """
        from cabbage.intersect import self_intersecting_pairs

        m = self._unit.n_front
        r1 = CHECK_RES + 1
        T = self.T_local[:m]
        bad = self._turned()
        flat = self.P0[:m].reshape(-1, 3)
        label = _weld_labels(flat)
        first = np.full(label.max() + 1, -1, dtype=np.int64)
        first[label[::-1]] = np.arange(flat.shape[0])[::-1]
        tri = label[(T + (np.arange(m) * r1 * r1)[:, None, None]).reshape(-1, 3)]
        pairs = np.asarray(self_intersecting_pairs(flat[first], tri), dtype=np.int64)
        bad[pairs.reshape(-1) // T.shape[1]] = True
        return bad

    def _defects(self, thickness: float) -> tuple[np.ndarray, np.ndarray]:
        """Crossing patch pairs (p, 2) and patches with an inverted triangle (q,)."""
        from cabbage.intersect import self_intersecting_pairs

        V, T = self.tessellation(thickness)
        per = self.T_local.shape[1]
        pairs = np.asarray(self_intersecting_pairs(V, T), dtype=np.int64).reshape(-1, 2) // per
        m2 = 2 * self._unit.n_front
        P = self.samples(thickness)[:m2]
        nt = self._triangle_normals(P, self.T_local[:m2])
        flipped = np.einsum("ijk,ijk->ij", nt, self._sheet_normals) <= 0
        return pairs, np.flatnonzero(flipped.any(axis=1))

    def check(self, thickness: float) -> ShellCheck:
        """Check the shell at ``thickness`` with the current ``scale`` (module docstring)."""
        from cabbage.cad.checks import self_intersecting_faces

        V, T = self.tessellation(thickness)
        crossing = int(np.count_nonzero(self_intersecting_faces(V, T)))
        m2 = 2 * self._unit.n_front
        P = self.samples(thickness)[:m2]
        nt = self._triangle_normals(P, self.T_local[:m2])
        inverted = int(np.count_nonzero(np.einsum("ijk,ijk->ij", nt, self._sheet_normals) <= 0))
        return ShellCheck(float(thickness), crossing, inverted)

    def fit(self, thickness: float, rounds: int = THIN_ROUNDS) -> ShellCheck:
        """Check the shell at ``thickness``, thinning it at crumpled points where it fails.

        Starts from full thickness everywhere.  Where the shell crosses itself or folds over
        and a patch involved touches a crumpled point's relieved region
        (``QuadMesh.crumpled``), the offsets of that region's vertices in the patches are
        halved, and the shell is checked again, up to ``rounds`` times, as long as no more
        than ``THIN_SHARE`` of the vertices (plus ten) are thinned.  A failure away from
        every crumpled point (sheets too close, a curl too tight) is not thinned: the check
        returned then fails.
        """
        if np.any(self.scale != 1.0):
            self._set_scale(np.ones_like(self.scale))
        quads = self._unit.Q % self.sheet.V.shape[0]
        for _ in range(rounds + 1):
            pairs, flipped = self._defects(thickness)
            if pairs.shape[0] == 0 and flipped.size == 0:
                return ShellCheck(float(thickness), 0, 0)
            patches = np.unique(np.concatenate([pairs.ravel(), flipped]))
            touch = self.crumpled[quads[patches]].any(axis=1)
            fixable = touch[np.searchsorted(patches, pairs)].any(axis=1).all() and bool(
                touch[np.searchsorted(patches, flipped)].all())
            if not fixable or _ == rounds:
                break
            verts = np.unique(quads[patches[touch]])
            verts = verts[self.crumpled[verts]]
            scale = self.scale.copy()
            scale[verts] *= 0.5
            if np.count_nonzero(scale < 1.0) > THIN_SHARE * scale.size + 10:
                break  # too much of the shell would be thinner than asked
            self._set_scale(scale)
        return self.check(thickness)

    def largest_safe(
        self, thickness: float, steps: int = BISECTION_STEPS,
        progress: Callable[[int, int], None] | None = None, unit: float | None = None,
    ) -> float:
        """The largest thickness below ``thickness`` that ``fit`` passes, to 4 digits (0: none).

        The search does not scale with the value asked: it runs on a ladder fixed by the form,
        ``unit * 2**k`` (``unit`` the sheet's mean edge length by default).  It starts at
        ``SEARCH_START`` of ``unit`` (or the highest rung below ``thickness``, if that is
        lower), climbs the ladder while the rungs pass, or walks down it until one passes (down
        to ``SEARCH_FLOOR`` of ``unit``: below that, 0 is returned), then bisects between the
        highest passing rung and the next one up ``steps`` times on a logarithmic scale (the
        answer is within a factor ``2**(1 / 2**steps)`` of the limit: 0.27 % for 8 steps).  A
        value not below ``thickness`` counts as failing without being checked, so the answer is
        the same for any ``thickness`` above the limit (when passing is monotone in the
        thickness).  The best passing value is rounded down to 4 significant digits and checked
        again (the unrounded value is returned if the rounded one should fail), so the number
        returned is one that was checked and passed.
        """
        thickness = float(thickness)
        unit = float(self.sheet.mean_edge if unit is None else unit)
        if not (unit > 0.0 and np.isfinite(unit) and thickness > 0.0):
            return 0.0
        calls = [0, 0]  # fits run, rungs of the ladder tried

        def ok(t: float, rung: bool = False) -> bool:
            if t >= thickness:
                return False
            calls[0] += 1
            calls[1] += rung
            if progress is not None:  # the total is known once the ladder is climbed
                progress(calls[0], max(calls[0], calls[1] + (0 if not rung else 1) + steps + 1))
            return bool(self.fit(t).ok)

        k_floor = int(np.floor(np.log2(SEARCH_FLOOR)))
        k = int(np.floor(np.log2(SEARCH_START)))
        top = int(np.ceil(np.log2(thickness / unit))) - 1  # the highest rung below thickness
        while unit * 2.0**top >= thickness:
            top -= 1
        k = min(k, top)
        if ok(unit * 2.0**k, True):
            while ok(unit * 2.0 ** (k + 1), True):
                k += 1
        else:
            while True:
                k -= 1
                if k < k_floor:
                    return 0.0
                if ok(unit * 2.0**k, True):
                    break
        lo, hi = float(k), float(k + 1)  # exponents: unit * 2**lo passes, unit * 2**hi fails
        for _ in range(steps):
            mid = 0.5 * (lo + hi)
            if ok(unit * 2.0**mid):
                lo = mid
            else:
                hi = mid
        best = unit * 2.0**lo
        shown = _round_down(best)
        if shown > 0.0 and ok(shown):
            return shown
        return best

    def search_floor(self, unit: float | None = None) -> float:
        """The thinnest thickness ``largest_safe`` tries (``SEARCH_FLOOR`` of ``unit``)."""
        return float(self.sheet.mean_edge if unit is None else unit) * SEARCH_FLOOR

    @property
    def thinned(self) -> tuple[int, float]:
        """Sheet vertices whose offsets ``fit`` thinned, and the smallest fraction left."""
        low = self.scale < 1.0
        return int(np.count_nonzero(low)), float(self.scale.min()) if low.any() else 1.0


def _round_down(x: float, digits: int = 4) -> float:
    """``x`` rounded down to ``digits`` significant digits."""
    if x <= 0.0:
        return 0.0
    e = int(np.floor(np.log10(x))) - digits + 1
    return float(np.floor(x / 10.0**e) * 10.0**e)


def _weld_labels(flat: np.ndarray, offsets: np.ndarray | None = None) -> np.ndarray:
    """Labels (k,) merging points closer than a round-off tolerance (shared patch samples);
    with ``offsets`` (k, 3) (their motion per unit thickness), only points close in both,
    each relative to its own extent."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    tol = 1e-9
    pts = flat / max(float(np.ptp(flat, axis=0).max()), 1e-300)
    if offsets is not None:
        pts = np.hstack([pts, offsets / max(float(np.ptp(offsets, axis=0).max()), 1e-300)])
    pairs = cKDTree(pts).query_pairs(tol, output_type="ndarray")
    graph = coo_matrix(
        (np.ones(pairs.shape[0]), (pairs[:, 0], pairs[:, 1])), shape=(flat.shape[0],) * 2
    )
    return connected_components(graph, directed=False)[1]


def refusal(check: ShellCheck, side: str, safe: float, hint: str = "",
            floor: float | None = None, unfit: int = 0) -> MeshError:
    """The one-line error for a shell that failed ``check``.

    ``safe``: the largest thickness that passed (0: none); ``hint``: what to try instead, added
    when no thickness works; ``floor``: the thinnest thickness the search tried (default: the
    thickness checked / 2**BISECTION_STEPS); ``unfit``: quads of the sheet whose patches no
    thickness can offset (``ShellFamily.sheet_defects``), named when no thickness works.
    """
    what = []
    if check.crossing:
        what.append(f"{check.crossing} crossing faces")
    if check.inverted:
        what.append(f"{check.inverted} folded faces")
    where = (f"thickness {check.thickness:g} ({side}) makes the shell cross itself "
             f"({' and '.join(what)}) where sheets come close or the sheet curls tightly")
    if safe > 0.0:
        return MeshError(f"{where}; the largest thickness that works is {safe:g}")
    if floor is None:
        floor = check.thickness / 2**BISECTION_STEPS
    one = unfit == 1
    why = (f" ({unfit} quad{'' if one else 's'} of the quad sheet {'is' if one else 'are'} "
           f"folded so sharply, or {'leaves' if one else 'leave'} the grown surface by so much, "
           f"that {'its' if one else 'their'} patches cross at any thickness)" if unfit else "")
    return MeshError(f"{where}; no thickness down to {floor:.3g} works: the sheet is folded "
                     f"too sharply somewhere{why}{hint}")
