"""Turn a messy mesh (a scan, a photogrammetry result, another tool's export) into one clean
surface that grows well.

:func:`prepare_mesh` runs these repairs in order, each through MeshLab's filters (pymeshlab)
where MeshLab has one, and records one line per repair that changed something:

1. drop faces that use a vertex with non-finite coordinates;
2. weld vertices at identical positions;
3. remove faces that repeat a vertex or have zero area, duplicate faces and unreferenced
   vertices;
4. split non-manifold edges and bowtie vertices (each fan of faces gets its own copy);
5. keep the largest connected piece (by area), unless ``keep_pieces``;
6. optionally fill holes of up to ``fill_holes`` boundary edges (never the longest boundary
   loop: the rim growth starts from);
7. remesh isotropically to about ``vertices`` vertices: the growth assumes nearly equilateral
   faces of one size (SPEC section 1).  A mesh much finer than that is first decimated by
   quadric edge collapse, so that the remesher starts near its target, and a rim much finer
   than the target is coarsened along each boundary loop (the remesher never collapses a
   boundary edge).

The result is checked with :func:`cabbage.mesh.check.check_mesh`, and its two-sided Hausdorff
distance to the repaired input surface (before remeshing) is measured by MeshLab's sampling
filter and reported relative to that surface's bounding-box diagonal.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from cabbage.errors import MeshError, ParameterError

#: Default target vertex count of the isotropic remeshing.
DEFAULT_VERTICES = 3000
#: Fewest target vertices accepted (0 means: do not remesh).
MIN_VERTICES = 50
#: Most target vertices accepted: a growth start is coarse (the first steps refine it about
#: sevenfold), and the shapes stop at the same count.
MAX_VERTICES = 200_000
#: The remesher may move the surface by at most this fraction of the bounding-box diagonal.
MAX_SURFACE_DISTANCE = 0.005
#: A remeshed count within this fraction of the target is accepted.
COUNT_TOLERANCE = 0.1


@dataclass
class PrepareResult:
    """What :func:`prepare_mesh` made.

    Attributes
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
        One clean manifold surface (``check_mesh`` passes on it).
    repairs : list of str
        One line per repair that changed something, in the order they ran.
    hausdorff : float
        Two-sided Hausdorff distance between the result and the repaired input surface, in
        the input's units (0 when nothing was remeshed).
    diagonal : float
        Bounding-box diagonal of the repaired input surface.
    notes : list of str
        Remarks on the result (a closed surface needs picked sources to grow).
    """

    V: np.ndarray
    F: np.ndarray
    repairs: list[str] = field(default_factory=list)
    hausdorff: float = 0.0
    diagonal: float = 0.0
    notes: list[str] = field(default_factory=list)

    @property
    def hausdorff_relative(self) -> float:
        """:attr:`hausdorff` as a fraction of :attr:`diagonal`."""
        return self.hausdorff / self.diagonal if self.diagonal > 0 else 0.0


def _measures(ms) -> dict:
    return ms.get_topological_measures()


def _counts(ms) -> tuple[int, int]:
    m = ms.current_mesh()
    return int(m.vertex_number()), int(m.face_number())


def _arrays(ms) -> tuple[np.ndarray, np.ndarray]:
    m = ms.current_mesh()
    return (np.ascontiguousarray(m.vertex_matrix(), dtype=np.float64),
            np.ascontiguousarray(m.face_matrix(), dtype=np.int64))


def _meshset(V: np.ndarray, F: np.ndarray):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F))
    return ms


def _area(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    return 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]),
                                axis=1)


def _plural(n: int, one: str, many: str | None = None) -> str:
    return f"{n} {one if n == 1 else (many or one + 's')}"


def _clean(ms, repairs: list[str]) -> None:
    """Degenerate and duplicate faces, unreferenced vertices (MeshLab's cleaning filters)."""
    _, nf0 = _counts(ms)
    ms.meshing_remove_duplicate_faces()
    _, nf1 = _counts(ms)
    ms.meshing_remove_null_faces()
    _, nf2 = _counts(ms)
    nv2, _ = _counts(ms)
    ms.meshing_remove_unreferenced_vertices()
    nv3, _ = _counts(ms)
    if nf0 - nf1:
        repairs.append(f"dropped {_plural(nf0 - nf1, 'duplicate face')}")
    if nf1 - nf2:
        repairs.append(f"dropped {_plural(nf1 - nf2, 'degenerate face')} (a repeated vertex "
                       "or zero area)")
    if nv2 - nv3:
        dropped = _plural(nv2 - nv3, "unreferenced vertex", "unreferenced vertices")
        repairs.append(f"dropped {dropped}")


def _make_manifold(ms, repairs: list[str]) -> None:
    """Split non-manifold edges, then bowtie vertices (MeshLab's repair filters).

    Each sheet on an edge shared by more than two faces, and each fan of faces around a bowtie
    vertex, gets its own copy of the shared vertices; pieces that come loose are dropped later
    with the other small pieces.  Whatever splitting cannot fix loses its faces.  The counts
    come from :mod:`cabbage.mesh.check` (MeshLab's own topology measures are not repeatable
    on such input).
    """
    from cabbage.mesh.check import count_nonmanifold

    V, F = _arrays(ms)
    bad_e, bad_v = count_nonmanifold(F, V.shape[0])
    if not bad_e and not bad_v:
        return
    if bad_e:
        ms.meshing_repair_non_manifold_edges(method="Split Vertices")
    ms.meshing_repair_non_manifold_vertices(vertdispratio=0)
    ms.meshing_remove_unreferenced_vertices()
    V, F = _arrays(ms)
    if count_nonmanifold(F, V.shape[0]) != (0, 0):
        ms.meshing_repair_non_manifold_edges(method="Remove Faces")
        ms.meshing_repair_non_manifold_vertices(vertdispratio=0)
        repairs.append("removed the faces around non-manifold edges that splitting left")
    if bad_e:
        repairs.append(f"split {_plural(bad_e, 'non-manifold edge')} (shared by more than two "
                       "faces)")
    if bad_v:
        repairs.append(f"split {_plural(bad_v, 'bowtie vertex', 'bowtie vertices')} (faces "
                       "meeting at a point only)")


def _separate_coincident(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Move apart vertices that share a position (the copies a split of a bowtie or of a
    non-manifold edge leaves), each by a thousandth of the way toward the centre of its own
    faces, so that welding on the next read does not join them again."""
    _, inverse, count = np.unique(V + 0.0, axis=0, return_inverse=True, return_counts=True)
    dup = count[inverse.ravel()] > 1
    if not dup.any():
        return V
    centre = np.zeros_like(V)
    np.add.at(centre, F.ravel(), np.repeat(V[F].mean(axis=1), 3, axis=0))
    degree = np.bincount(F.ravel(), minlength=V.shape[0]).astype(float)
    used = degree > 0
    centre[used] /= degree[used, None]
    V = V.copy()
    move = dup & used
    V[move] += 1e-3 * (centre[move] - V[move])
    return V


def _largest_piece(V, F, repairs: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Keep the connected piece (faces joined across edges) with the largest area."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from cabbage.mesh.adjacency import edge_table
    from cabbage.mesh.check import drop_unreferenced

    E, EF, _, _ = edge_table(F, V.shape[0])
    inner = EF[:, 1] >= 0
    m = F.shape[0]
    g = coo_matrix((np.ones(int(inner.sum()), dtype=np.int8), (EF[inner, 0], EF[inner, 1])),
                   shape=(m, m))
    count, label = connected_components(g, directed=False)
    if count <= 1:
        return V, F
    area = np.bincount(label, weights=_area(V, F), minlength=count)
    best = int(np.argmax(area))
    keep = label == best
    dropped = count - 1
    repairs.append(
        f"kept the largest piece ({int(keep.sum())} faces, {100 * area[best] / area.sum():.1f} % "
        f"of the area); dropped {_plural(dropped, 'smaller piece')} with "
        f"{int((~keep).sum())} faces"
    )
    V2, F2, _ = drop_unreferenced(V, F[keep])
    return V2, F2


def _loops(V, F) -> list[np.ndarray]:
    """The boundary loops (vertex ids in order) of a manifold mesh, which may still hold
    slivers: MeshLab's hole filling can make faces of zero area, which the remeshing removes
    (``check_mesh`` would refuse them)."""
    from cabbage.mesh.adjacency import edge_table
    from cabbage.mesh.check import _boundary_loops

    E, EF, _, _ = edge_table(F, V.shape[0])
    return _boundary_loops(E, EF, V.shape[0])


def _hole_sizes(V, F) -> list[int]:
    """Edge counts of the boundary loops (see :func:`_loops`)."""
    return [int(loop.size) for loop in _loops(V, F)]


#: The longest boundary loop counts as the rim (never filled) when its length is at least this
#: share of the bounding-box diagonal: a sheet's edge is (a disk's is pi times it), a pinhole
#: in a closed surface is not.
RIM_MIN_LENGTH = 0.5


def _rim_edges(V: np.ndarray, F: np.ndarray, loops: list[np.ndarray]) -> int:
    """Edges of the rim: of the boundary ``loops`` (:func:`_loops`), the longest in length,
    when it is at least ``RIM_MIN_LENGTH`` of the bounding-box diagonal; 0 when there is
    none."""
    if not loops:
        return 0
    used = np.unique(F)
    diagonal = float(np.linalg.norm(np.ptp(V[used], axis=0)))
    lengths = [float(np.linalg.norm(V[lp] - V[np.roll(lp, -1)], axis=1).sum()) for lp in loops]
    k = int(np.argmax(lengths))
    return int(loops[k].size) if lengths[k] >= RIM_MIN_LENGTH * diagonal else 0


def _remesh(V: np.ndarray, F: np.ndarray, target: int, diagonal: float, area: float,
            repairs: list[str], progress: Callable[[str], None] | None):
    """Decimate when far too fine, then isotropic remeshing toward ``target`` vertices.

    Returns the MeshSet holding the result as its current mesh.
    """
    import pymeshlab

    nf = F.shape[0]
    if nf > 8 * 2 * target:
        ms = _meshset(V, F)
        ms.meshing_decimation_quadric_edge_collapse(
            targetfacenum=int(4 * 2 * target), preserveboundary=False, boundaryweight=2.0,
            preservenormal=True, preservetopology=True, planarquadric=True, autoclean=True)
        V, F = _arrays(ms)
        repairs.append(f"decimated {nf:,} faces to {F.shape[0]:,} first (far finer than "
                       "the target)")
        if progress:
            progress(f"decimated {nf} faces to {F.shape[0]} before remeshing")
    # equilateral triangles of side L: about 2 per vertex, each sqrt(3)/4 L^2
    length = math.sqrt(2.0 * area / (math.sqrt(3.0) * target))
    # MeshLab's remesher never collapses a boundary edge: a rim much finer than the target
    # (a scan's cut edge) stayed, and made most of the result thin rim triangles
    V, F, merged = _coarsen_rim(V, F, RIM_SPACING * length)
    if merged:
        what = _plural(merged, "rim vertex", "rim vertices")
        repairs.append(f"coarsened the boundary: merged {what} into their neighbours (it was "
                       "far finer than the target)")
    # The remesher only splits edges longer than 4/3 L and collapses those shorter than 4/5 L,
    # so the vertex count it reaches is a step function of L: search L in a bracket.
    lo = hi = None
    best = None
    for _attempt in range(7):
        if progress:
            progress(f"remeshing with edge length {length:.4g}")
        ms = _meshset(V, F)
        ms.meshing_isotropic_explicit_remeshing(
            iterations=12, targetlen=pymeshlab.PureValue(length), featuredeg=90.0,
            checksurfdist=True, maxsurfdist=pymeshlab.PureValue(MAX_SURFACE_DISTANCE * diagonal),
            splitflag=True, collapseflag=True, swapflag=True, smoothflag=True,
            reprojectflag=True)
        got, _ = _counts(ms)
        if best is None or abs(got - target) < abs(best[1] - target):
            best = (ms, got, length)
        if abs(got - target) <= COUNT_TOLERANCE * target:
            break
        if got > target:
            lo = length  # too many vertices: longer edges
        else:
            hi = length
        if lo is not None and hi is not None:
            length = math.sqrt(lo * hi)
        else:
            step = math.sqrt(got / target)
            step = max(step, 1.1) if got > target else min(step, 1 / 1.1)
            length *= step
    ms, got, length = best
    repairs.append(f"remeshed isotropically to {got} vertices (target {target}, edge length "
                   f"{length:.4g})")
    return ms


#: Rim vertices closer than this fraction of the target edge length along a boundary loop are
#: merged into a neighbour before remeshing (the remesher splits what is then too long).
RIM_SPACING = 0.75
#: A rim merge is refused when it would turn a face's normal by more than this (cosine).
RIM_TURN_COS = 0.5


def _coarsen_rim(V: np.ndarray, F: np.ndarray,
                 spacing: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Merge boundary vertices along each loop into the previous kept one while they lie
    closer than ``spacing`` to it: ``(V, F, merged)``, unreferenced vertices left in ``V``.

    A merge of ``r`` into its loop neighbour ``k`` collapses the boundary edge ``(r, k)``: it
    is made only when ``r`` and ``k`` share exactly one neighbour (the edge's face; anything
    else would pinch the surface), when ``r`` is not the loop's last three vertices' worth
    short of closing it, and when no face of ``r`` that survives would turn over (its normal
    turning by more than ``acos(RIM_TURN_COS)``) or lose its area."""
    F = np.array(F, dtype=np.int64)
    loops = [loop for loop in _loops(V, F) if loop.size > 3]
    if not loops:
        return V, F, 0
    faces_of: dict[int, set[int]] = {}
    for f, row in enumerate(F.tolist()):
        for v in row:
            faces_of.setdefault(v, set()).add(f)
    alive = np.ones(F.shape[0], dtype=bool)

    def neighbours(v: int) -> set[int]:
        return {int(x) for f in faces_of[v] for x in F[f]} - {v}

    def normal(a, b, c):
        return np.cross(b - a, c - a)

    merged = 0
    for loop in loops:
        order = loop.tolist()
        left = len(order)
        kept = order[0]
        for r in order[1:]:
            if left <= 4 or np.linalg.norm(V[r] - V[kept]) >= spacing:
                kept = r
                continue
            if len(neighbours(r) & neighbours(kept)) != 1:
                kept = r
                continue
            gone = [f for f in faces_of[r] if kept in F[f]]
            stay = [f for f in faces_of[r] if kept not in F[f]]
            ok = True
            for f in stay:
                tri = V[F[f]]
                moved = np.where((F[f] == r)[:, None], V[kept], tri)
                n0, n1 = normal(*tri), normal(*moved)
                l0, l1 = np.linalg.norm(n0), np.linalg.norm(n1)
                if not (l1 > 1e-12 * max(l0, 1e-300) and n0 @ n1 > RIM_TURN_COS * l0 * l1):
                    ok = False
                    break
            if not ok:
                kept = r
                continue
            for f in gone:
                alive[f] = False
                for x in F[f].tolist():
                    faces_of[x].discard(f)
            for f in stay:
                F[f][F[f] == r] = kept
                faces_of[kept].add(f)
            faces_of[r] = set()
            merged += 1
            left -= 1
    return V, F[alive], merged


#: Vertices closer than this fraction of the bounding-box diagonal are taken for one vertex
#: that an exporter split with rounding: seams that nearly meet (two modelled objects whose
#: shared edge differs in the seventh digit).  Far below any edge a mesh that grows has.
NEAR_WELD = 1e-6


def _weld_near(V: np.ndarray, F: np.ndarray, repairs: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """``(V, F)`` with vertices closer than ``NEAR_WELD`` of the diagonal merged (each group
    into its first vertex); faces left with a repeated vertex are dropped."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = V.shape[0]
    tol = NEAR_WELD * float(np.linalg.norm(np.ptp(V, axis=0))) if n else 0.0
    if not tol > 0.0:
        return V, F
    pairs = cKDTree(V).query_pairs(tol, output_type="ndarray")
    if not len(pairs):
        return V, F
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    k, label = connected_components(graph, directed=False)
    first = np.full(k, n, dtype=np.int64)
    np.minimum.at(first, label, np.arange(n))
    kept = np.sort(first)  # the first vertex of each group, in the input's order
    rank = np.empty(k, dtype=np.int64)
    rank[np.searchsorted(kept, first)] = np.arange(k)
    F = rank[label][F]
    collapsed = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0])
    F = F[~collapsed]
    line = (f"welded {_plural(n - k, 'vertex', 'vertices')} less than {tol:.2g} from another "
            "(seams that nearly meet)")
    if collapsed.any():
        line += f"; dropped {_plural(int(collapsed.sum()), 'face')} that shrank to an edge"
    repairs.append(line)
    return V[kept], F


def _consistent_winding(F: np.ndarray, n: int, repairs: list[str]) -> np.ndarray:
    """``F`` with faces re-wound to agree with their neighbours, where the surface is
    orientable (each piece keeps the winding most of its faces had); a non-orientable surface
    (a Möbius band), whose winding cannot agree everywhere, is left as it is."""
    from cabbage.cad.topology import orient_polygons

    oriented, orientable = orient_polygons(F, n)
    if not orientable:
        return F
    flipped = int(np.count_nonzero((oriented != F).any(axis=1)))
    if flipped:
        repairs.append(f"re-wound {_plural(flipped, 'face')} to agree with their neighbours "
                       "(consistent face winding)")
    return oriented


def check_options(vertices: int, fill_holes: int | None) -> None:
    """Refuse a target or hole size out of range (:class:`ParameterError`), before any work."""
    if vertices != 0 and not MIN_VERTICES <= vertices <= MAX_VERTICES:
        raise ParameterError(f"--vertices must be 0 (no remeshing) or between {MIN_VERTICES} "
                             f"and {MAX_VERTICES}, got {vertices}")
    if fill_holes is not None and fill_holes < 3:
        raise ParameterError(f"--fill-holes must be at least 3 boundary edges, got {fill_holes}")


def prepare_mesh(
    V: np.ndarray,
    F: np.ndarray,
    *,
    vertices: int = DEFAULT_VERTICES,
    fill_holes: int | None = None,
    keep_pieces: bool = False,
    welded: int = 0,
    progress: Callable[[str], None] | None = None,
) -> PrepareResult:
    """Repair ``(V, F)`` into one clean surface and remesh it (see the module docstring).

    Parameters
    ----------
    V : (n, 3) array_like of float
    F : (m, 3) array_like of int
    vertices : int
        Target vertex count of the isotropic remeshing (at least 50), or 0 to keep the
        triangles as they are after the repairs.
    fill_holes : int or None
        Fill holes bounded by at most this many edges (MeshLab's hole filling), except the
        longest boundary loop, the rim.  None leaves every boundary open (the boundary is
        where growth starts).
    keep_pieces : bool
        Keep every connected piece instead of only the largest one (growth needs one).
    welded : int
        Vertices the reader already welded (reported with the welding done here).
    progress : callable, optional
        Called with a short message at the slow stages.

    Returns
    -------
    PrepareResult

    Raises
    ------
    ParameterError
        For a target or hole size out of range.
    MeshError
        When nothing usable is left (every face degenerate, nothing but pieces too small, ...),
        or the result still fails ``check_mesh``.
    """
    check_options(vertices, fill_holes)
    V = np.asarray(V, dtype=np.float64).reshape(-1, 3)
    F = np.asarray(F, dtype=np.int64).reshape(-1, 3)
    repairs: list[str] = []
    if F.size == 0:
        raise MeshError("nothing usable: the mesh has no faces")
    out = (F < 0) | (F >= V.shape[0])
    if out.any():
        bad = out.any(axis=1)
        F = F[~bad]
        repairs.append(f"dropped {_plural(int(bad.sum()), 'face')} with vertex indices out of "
                       "range")
    finite = np.isfinite(V).all(axis=1)
    if not finite.all():
        bad = ~finite[F].all(axis=1)
        F = F[~bad]
        V = np.where(finite[:, None], V, 0.0)
        repairs.append(f"dropped {_plural(int(bad.sum()), 'face')} on "
                       f"{_plural(int((~finite).sum()), 'vertex', 'vertices')} with non-finite "
                       "coordinates")
    if F.size == 0:
        raise MeshError("nothing usable is left: no face has finite coordinates")

    from cabbage.mesh.io import weld_identical

    n0 = V.shape[0]
    V, F, _ = weld_identical(V + 0.0, F)  # + 0.0 folds -0.0 into 0.0
    welded += n0 - V.shape[0]
    if welded:
        repairs.append(f"welded {_plural(welded, 'vertex', 'vertices')} at identical positions")
    V, F = _weld_near(V, F, repairs)

    ms = _meshset(V, F)
    _clean(ms, repairs)
    if _counts(ms)[1] == 0:
        raise MeshError("nothing usable is left: every face is degenerate")
    _make_manifold(ms, repairs)
    _clean(ms, [])
    V, F = _arrays(ms)
    if F.shape[0] == 0:
        raise MeshError("nothing usable is left after removing non-manifold faces")
    if not keep_pieces:
        V, F = _largest_piece(V, F, repairs)
    unfilled = None
    if fill_holes is not None:
        loops = _loops(V, F)
        before = [int(loop.size) for loop in loops]
        # the rim growth starts from is never closed (closing it made a capped, self-crossing
        # surface of an open sheet): the longest loop, when it is as long as a sheet's edge
        # (a closed surface with pinholes has none, and they all close)
        rim = _rim_edges(V, F, loops)
        small = [k for k in before if k <= fill_holes and (not rim or k < rim)]
        if not small:
            unfilled = f"no hole of at most {fill_holes} edges to fill (" + (
                "the surface has no boundary" if not before else
                f"its only boundary loop has {before[0]} edges and is its rim"
                if len(before) == 1 else
                f"the smallest of its {len(before)} boundary loops has {min(before)} edges"
                if min(before) > fill_holes else
                f"the longest of its boundary loops, {rim} edges, is the rim, which stays "
                "open") + ")"
        if small:
            ms = _meshset(V, F)
            # MeshLab fills loops of fewer than maxholesize edges
            ms.meshing_close_holes(maxholesize=int(max(small)) + 1, newfaceselected=False,
                                   selfintersection=False)  # max(small) + 1 <= rim
            V, F = _arrays(ms)
            after = _hole_sizes(V, F)
            kept = (f"; kept the rim ({rim} edges) open" if rim and fill_holes >= rim else "")
            repairs.append(f"filled {_plural(len(before) - len(after), 'hole')} of at most "
                           f"{fill_holes} edges{kept}; {_plural(len(after), 'boundary loop')} "
                           "left")
    if F.shape[0] == 0:
        raise MeshError("nothing usable is left: no face remains")

    area = float(_area(V, F).sum())
    diagonal = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    if not area > 0 or not diagonal > 0:
        raise MeshError("nothing usable is left: the surface has no area")
    hausdorff = 0.0
    if vertices:
        import pymeshlab

        ms = _remesh(V, F, vertices, diagonal, area, repairs, progress)
        ms.meshing_remove_null_faces()
        ms.meshing_remove_unreferenced_vertices()
        # coarse edges across tightly folded sheets can pinch the remeshed surface into
        # bowties: split them as on the input
        after: list[str] = []
        _make_manifold(ms, after)
        repairs.extend(f"after remeshing: {line}" for line in after)
        if progress:
            progress("measuring the Hausdorff distance")
        result_id = ms.current_mesh_id()
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F))
        source_id = ms.current_mesh_id()
        samples = max(20000, 4 * F.shape[0])
        h1 = ms.get_hausdorff_distance(sampledmesh=result_id, targetmesh=source_id,
                                       sampleface=True, samplevert=True, samplenum=samples)
        h2 = ms.get_hausdorff_distance(sampledmesh=source_id, targetmesh=result_id,
                                       sampleface=True, samplevert=True, samplenum=samples)
        hausdorff = float(max(h1["max"], h2["max"]))
        ms.set_current_mesh(result_id)
        V, F = _arrays(ms)
        if not keep_pieces:
            V, F = _largest_piece(V, F, [])
    V = _separate_coincident(V, F)
    F = _consistent_winding(F, V.shape[0], repairs)
    from cabbage.mesh.check import CLOSED_NOTE, check_mesh  # (numba: not for the CLI's parser)

    summary = check_mesh(V, F, single_component=not keep_pieces)
    notes = [n for n in summary.notes if n == CLOSED_NOTE] + ([unfilled] if unfilled else [])
    if keep_pieces and summary.components > 1:
        notes.append(f"{summary.components} pieces kept: growth needs one connected surface "
                     "(leave out --keep-pieces to keep only the largest)")
    return PrepareResult(V=V, F=F, repairs=repairs, hausdorff=hausdorff, diagonal=diagonal,
                         notes=notes)
