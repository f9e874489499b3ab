"""The CAD stage end to end: grown triangle mesh -> quad sheet -> closed solid -> files.

``convert`` runs the geometry (input checks, optional Loop subdivision, the quad sheet of paired
triangles, the shell with its check on the final patches, the NURBS polysurface) and
``write_outputs`` writes whichever files were asked for.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cabbage.cad.offset import SIDES, Solid, sheet_area, signed_volume
from cabbage.cad.quads import QuadMesh, quad_remesh
from cabbage.cad.subdivide import loop_subdivide_clean
from cabbage.cad.topology import boundary_loops, orient_polygons, polygon_edges
from cabbage.errors import MeshError, ParameterError
from cabbage.mesh.io import SinglePrecisionError, single_precision_problem

#: Fewest vertices an input may have (a coarser sheet cannot be quad-remeshed usefully).
MIN_VERTICES = 100
#: Thinnest solid accepted, over the part's bounding-box diagonal: far thinner (1e-9 of it)
#: openNURBS no longer tells the two faces apart ("a Brep face does not match a quad").
MIN_RELATIVE_THICKNESS = 1e-6


@dataclass
class CadResult:
    """Everything the CAD stage made.

    Attributes
    ----------
    sheet : QuadMesh
        The quad sheet on the (subdivided, relieved) input surface.
    solid : Solid
        The closed quad solid.
    brep : rhino3dm.Brep
        The closed NURBS polysurface, one patch per quad of ``solid`` (bicubic if ``smooth``,
        else bilinear).
    smooth : bool
        Whether the patches are the bicubic ones of ``cabbage.cad.bezier``.
    nets : (m, p+1, p+1, 3) float64
        The control nets per quad of ``solid`` (4 x 4 bicubic, or 2 x 2 bilinear).
    input_vertices : int
        Vertices of the triangle mesh that was converted (after subdivision).
    area : float
        Area of the quad sheet.
    volume : float
        Volume enclosed by the sampled patches (the STL).
    tessellation : tuple of (k, 3) float64 and (t, 3) int64
        The patches sampled and welded: the watertight, checked mesh written as STL.
    thinned : int
        Sheet vertices at crumpled points where the shell had to be thinner (0 mostly).
    thinnest : float
        The smallest fraction of the thickness left there (1 when nothing was thinned).
    kept_midpoints : int
        With ``subdivide``: vertices of the last round that kept (or moved towards) their
        midpoint positions because Loop's smoothing made faces cross there.
    side : str
        Where the material is (``"outer"``, ``"inner"``, ``"both"``).
    timings : dict of str to float
        Seconds per stage.
    """

    sheet: QuadMesh
    solid: Solid
    brep: object
    smooth: bool
    nets: np.ndarray
    input_vertices: int
    area: float
    volume: float
    tessellation: tuple[np.ndarray, np.ndarray]
    thinned: int = 0
    thinnest: float = 1.0
    kept_midpoints: int = 0
    side: str = "both"
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def thickness(self) -> float:
        """The solid's thickness."""
        return self.solid.thickness


def check_input(
    V: np.ndarray, F: np.ndarray, crossings: bool = True
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Validate a triangle mesh for the CAD stage and wind it consistently.

    Returns
    -------
    V : (n, 3) float64
    F : (m, 3) int64
        Re-wound consistently where orientable (keeping the majority winding).
    orientable : bool

    Raises
    ------
    MeshError
        For what ``cabbage.mesh.check.check_mesh`` refuses (wrong shapes, non-finite positions,
        out-of-range indices, degenerate faces, non-manifold edges or vertices, several
        pieces), a closed surface, fewer than ``MIN_VERTICES`` vertices, or (``crossings``)
        faces that cross each other.
    """
    from cabbage.mesh.check import check_mesh

    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F)
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3:
        raise MeshError(f"expected V (n, 3) and triangles F (m, 3), got {V.shape} and {F.shape}")
    summary = check_mesh(V, F, allow_closed=True)  # finite, indices, manifold, one piece
    if summary.closed:
        raise MeshError("mesh is closed (no boundary): the CAD stage needs an open surface")
    F = F.astype(np.int64)
    used, inv = np.unique(F, return_inverse=True)
    V, F = np.ascontiguousarray(V[used]), inv.reshape(F.shape).astype(np.int64)
    n = V.shape[0]
    if n < MIN_VERTICES:
        raise MeshError(
            f"mesh is too coarse for the CAD stage: {n} vertices, at least {MIN_VERTICES} needed"
        )
    if polygon_edges(F, n).max_faces_per_edge > 2:
        raise MeshError("mesh is non-manifold: an edge is shared by more than two faces")
    boundary_loops(F, n)  # raises at a non-manifold boundary vertex
    if crossings:
        from cabbage.cad.checks import self_intersecting_faces

        hit = int(np.count_nonzero(self_intersecting_faces(V, F)))
        if hit:
            raise MeshError(
                f"mesh has {hit} faces that cross other faces (its sheets pass through each "
                "other); the CAD stage needs a surface free of crossings"
            )
    F, orientable = orient_polygons(F, n)
    return V, F, orientable


#: Added to the refusal of a punctured torus that no thickness can offset: measured on
#: tori grown to 5,000 and 10,000 vertices (docs/cad.md), those grown with the shell method or
#: the collision method's defaults crumple so, those grown as the savoy scene is convert.
#: What to do when the STL's 32-bit coordinates cannot hold the solid.
STL_ADVICE = "leave out --stl (the .3dm and STEP files keep full precision)"

TORUS_HINT = ("; grown punctured tori often crumple like this: grow one with the collision "
              "method and growth_collision_threshold = 0, as the savoy scene is (--set "
              "method=collision --set growth_collision_threshold=0), which converted in every "
              "trial")


def _punctured_torus(P: np.ndarray, n: int) -> bool:
    """Whether the sheet ``P`` is a punctured torus (Euler characteristic -1, one rim)."""
    from cabbage.cad.quads import euler_characteristic

    return euler_characteristic(P, n) == -1 and len(boundary_loops(P, n)) == 1


#: Names of the stages ``convert`` reports to its ``progress`` callback, in order.
STAGES = ("check", "subdivide", "quads", "shell", "nurbs")


def convert(
    V: np.ndarray,
    F: np.ndarray,
    thickness: float,
    side: str = "both",
    subdivide: int = 0,
    smooth: bool = True,
    progress: Callable[[str], None] | None = None,
    coarse: bool = True,
) -> CadResult:
    """Convert a grown open triangle mesh into a closed NURBS solid.

    Parameters
    ----------
    V : (n, 3) float64
        Triangle mesh vertices (the result's length unit is the input's).
    F : (m, 3) int64
        Triangles of a manifold, open surface free of crossings (orientable, or
        non-orientable with ``side="both"``).
    thickness : float
        Solid thickness, > 0, in the input's length unit.
    side : {"outer", "inner", "both"}
        Material on the side the input's face winding points to, the other side, or centred.
    subdivide : int
        Rounds of Loop subdivision before quad remeshing (0 to 3).
    smooth : bool
        Bicubic patches through the quad sheet's vertices, smooth at the vertices and creased
        at the rim (default); False gives bilinear patches that follow the quad mesh exactly.
    progress : callable, optional
        Called with each stage's name (``STAGES``) as it starts, and with
        ``"bisect i/n"`` during the search for the largest safe thickness.
    coarse : bool
        Larger quads where the sheet is open and smooth (default); False keeps a quad per
        two grown triangles everywhere.

    Returns
    -------
    CadResult

    Raises
    ------
    MeshError
        For a mesh it cannot convert, or a thickness at which the shell crosses itself (the
        message gives the largest thickness that works, which was checked).
    ParameterError
        For parameters out of range.
    """
    from cabbage.cad.nurbs import quads_to_brep, smooth_brep
    from cabbage.cad.shell import ShellFamily, refusal

    if side not in SIDES:
        raise ParameterError(f"side must be one of {', '.join(SIDES)}, got {side!r}")
    if isinstance(thickness, bool) or not isinstance(thickness, (int, float)) or not (
        np.isfinite(thickness) and thickness > 0.0
    ):
        raise ParameterError(f"thickness must be a positive number, got {thickness}")

    def stage(name: str) -> None:
        if progress is not None:
            progress(name)

    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    stage("check")
    V, F, orientable = check_input(V, F)
    size = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    if thickness < MIN_RELATIVE_THICKNESS * size:
        raise ParameterError(
            f"thickness {thickness:g} is too thin for a part {size:.4g} across (its bounding "
            f"box diagonal): at least {MIN_RELATIVE_THICKNESS * size:.3g}, a millionth of its "
            "size, keeps the two faces of the solid apart in a CAD program")
    if not orientable and side != "both":
        raise MeshError(
            f"side {side!r} needs an orientable surface; this one is non-orientable "
            "(a Möbius band has no outer side): use --side both"
        )
    timings["check"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    stage("subdivide")
    V, F, kept_midpoints = loop_subdivide_clean(V, F, subdivide)
    timings["subdivide"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    stage("quads")
    sheet = quad_remesh(V, F, coarse=coarse)
    timings["quads"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    stage("shell")
    family = ShellFamily(sheet, side, smooth)
    result = family.fit(float(thickness))
    if not result.ok:
        def bisect(i: int, n: int) -> None:
            stage(f"bisect {i}/{n}")

        hint = (f" (after --subdivide {subdivide}: Loop subdivision crumples tight folds "
                "further; convert without it)" if subdivide else "")
        if not hint and _punctured_torus(sheet.Q, sheet.V.shape[0]):
            hint = TORUS_HINT
        safe = family.largest_safe(float(thickness), progress=bisect)
        unfit = 0 if safe > 0.0 else int(np.count_nonzero(family.sheet_defects()))
        raise refusal(result, side, safe, hint, floor=min(family.search_floor(), thickness),
                      unfit=unfit)
    timings["shell"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    stage("nurbs")
    solid = family.solid(float(thickness))
    nets = family.nets(float(thickness))
    brep = smooth_brep(solid.V, solid.Q, nets) if smooth else quads_to_brep(solid.V, solid.Q)
    timings["nurbs"] = time.perf_counter() - t0
    Vt, Tt = family.tessellation(float(thickness))
    return CadResult(
        sheet=sheet,
        solid=solid,
        brep=brep,
        smooth=bool(smooth),
        nets=nets,
        input_vertices=int(V.shape[0]),
        area=sheet_area(sheet.V, sheet.Q),
        volume=signed_volume(Vt, Tt),
        tessellation=(Vt, Tt),
        thinned=family.thinned[0],
        thinnest=family.thinned[1],
        kept_midpoints=kept_midpoints,
        side=side,
        timings=timings,
    )


def _atomic(path: str | Path, write: Callable[[str], None]) -> None:
    """Run ``write`` on a temporary file beside ``path``, then move it over ``path``."""
    import os
    import tempfile

    path = str(path)
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)),
                               prefix="." + os.path.basename(path) + ".", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_obj(path: str | Path, V: np.ndarray, P: np.ndarray) -> None:
    """Write a polygon mesh ``(V (n,3), P (m,k))`` as Wavefront OBJ (1-based indices)."""
    def write(target: str) -> None:
        with open(target, "w", encoding="ascii") as fh:
            fh.write("# written by cabbage cad\n")
            np.savetxt(fh, V, fmt="v %.17g %.17g %.17g")
            np.savetxt(fh, np.asarray(P, dtype=np.int64) + 1, fmt="f" + " %d" * P.shape[1])

    _atomic(path, write)


def write_stl(path: str | Path, V: np.ndarray, T: np.ndarray) -> None:
    """Write triangles ``(V (n,3), T (m,3))`` as binary STL."""
    import trimesh

    mesh = trimesh.Trimesh(V, T, process=False)
    _atomic(path, lambda target: mesh.export(target, file_type="stl"))


def write_outputs(
    result: CadResult,
    out_3dm: str | Path | None = None,
    quads_obj: str | Path | None = None,
    solid_obj: str | Path | None = None,
    stl: str | Path | None = None,
    step: str | Path | None = None,
    shell_thickness: float | None = None,
    units: str = "mm",
) -> dict[str, float]:
    """Write the requested files (each atomically); returns seconds spent per file kind.

    ``out_3dm``: the closed NURBS polysurface (plus the quad sheet on a hidden layer), with the
    thickness, side and (if given) the growth's ``shell_thickness`` as attribute user text
    (``cabbage.thickness`` ...); ``quads_obj``: the quad sheet; ``solid_obj``: the thickened
    quad mesh; ``stl``: the patches sampled and welded (``CadResult.tessellation``: watertight
    and checked to be free of crossings) for 3D printing; ``step``: the solid as STEP (the same
    patches as the ``.3dm``).  ``units`` (``"mm"``, ``"cm"`` or ``"m"``): the length unit the
    ``.3dm`` and STEP files declare for the coordinates as they are.
    """
    from cabbage.cad.nurbs import write_3dm

    if stl is not None:  # refused before anything is written
        problem = single_precision_problem(*result.tessellation, ".stl", STL_ADVICE)
        if problem:
            raise SinglePrecisionError(f"cannot write {Path(stl).name!r}: {problem}")
    timings: dict[str, float] = {}
    if out_3dm is not None:
        t0 = time.perf_counter()
        text = {"cabbage.thickness": f"{result.thickness!r}", "cabbage.side": result.side}
        if shell_thickness is not None:
            text["cabbage.shell_thickness"] = f"{float(shell_thickness)!r}"
        write_3dm(str(out_3dm), result.brep, (result.sheet.V, result.sheet.Q), user_text=text,
                  units=units)
        timings["3dm"] = time.perf_counter() - t0
    if quads_obj is not None:
        write_obj(quads_obj, result.sheet.V, result.sheet.Q)
    if solid_obj is not None:
        write_obj(solid_obj, result.solid.V, result.solid.Q)
    if stl is not None:
        t0 = time.perf_counter()
        write_stl(stl, *result.tessellation)
        timings["stl"] = time.perf_counter() - t0
    if step is not None:
        from cabbage.cad.step import write_step

        t0 = time.perf_counter()
        nets = result.nets if result.smooth else None
        _atomic(step, lambda target: write_step(target, result.solid.V, result.solid.Q, nets,
                                                units=units))
        timings["step"] = time.perf_counter() - t0
    return timings
