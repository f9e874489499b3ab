"""The CAD stage end to end: grown triangle mesh -> quad sheet -> closed solid -> files.

``convert`` runs the geometry (input checks, optional Loop subdivision, boundary-constrained
quad remeshing, offset with the safe-thickness check, NURBS polysurface) and ``write_outputs``
writes whichever files were asked for.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cabbage.cad.offset import SIDES, Solid, safe_thicken, sheet_area, signed_volume
from cabbage.cad.quads import QuadMesh, quad_remesh
from cabbage.cad.subdivide import loop_subdivide
from cabbage.cad.topology import boundary_loops, orient_polygons, polygon_edges
from cabbage.errors import MeshError, ParameterError

#: Fewest vertices an input may have (a coarser sheet cannot be quad-remeshed usefully).
MIN_VERTICES = 100


@dataclass
class CadResult:
    """Everything the CAD stage made.

    Attributes
    ----------
    sheet : QuadMesh
        The quad sheet on the (subdivided) input surface.
    solid : Solid
        The closed quad solid.
    brep : rhino3dm.Brep
        The closed NURBS polysurface, one patch per quad of ``solid`` (bicubic if ``smooth``,
        else bilinear).
    smooth : bool
        Whether the patches are the bicubic ones of ``cabbage.cad.bezier``.
    nets : (m, 4, 4, 3) float64 or None
        The bicubic control nets per quad of ``solid`` (None when not ``smooth``).
    input_vertices : int
        Vertices of the triangle mesh that was quad-remeshed (after subdivision).
    area : float
        Area of the quad sheet.
    volume : float
        Volume of the triangulated quad solid.
    timings : dict of str to float
        Seconds per stage.
    """

    sheet: QuadMesh
    solid: Solid
    brep: object
    smooth: bool
    nets: np.ndarray | None
    input_vertices: int
    area: float
    volume: float
    timings: dict[str, float] = field(default_factory=dict)


def check_input(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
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
        pieces), a closed surface, or fewer than ``MIN_VERTICES`` vertices.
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
    F, orientable = orient_polygons(F, n)
    return V, F, orientable


def convert(
    V: np.ndarray,
    F: np.ndarray,
    thickness: float,
    side: str = "both",
    subdivide: int = 0,
    fraction: float = 0.3,
    smooth: bool = True,
) -> CadResult:
    """Convert a grown open triangle mesh into a closed NURBS solid.

    Parameters
    ----------
    V : (n, 3) float64
        Triangle mesh vertices (the result's length unit is the input's).
    F : (m, 3) int64
        Triangles of a manifold, open surface (orientable, or non-orientable with
        ``side="both"``).
    thickness : float
        Solid thickness, > 0, in the input's length unit.
    side : {"outer", "inner", "both"}
        Material on the side the input's face winding points to, the other side, or centred.
    subdivide : int
        Rounds of Loop subdivision before quad remeshing (0 to 3).
    fraction : float
        Quad vertex count as a fraction of the (subdivided) triangle mesh's, in [0.2, 0.5].
    smooth : bool
        Bicubic patches, C1 across edges between regular vertices and creased at the rim
        (default); False gives bilinear patches that follow the quad mesh exactly.

    Returns
    -------
    CadResult

    Raises
    ------
    MeshError
        For a mesh it cannot convert, or a thickness at which the shell self-intersects (the
        message gives the largest safe thickness).
    ParameterError
        For parameters out of range.
    """
    from cabbage.cad.bezier import bezier_nets, bezier_solid_mesh
    from cabbage.cad.checks import self_intersecting_faces
    from cabbage.cad.nurbs import quads_to_brep, smooth_brep

    if side not in SIDES:
        raise ParameterError(f"side must be one of {', '.join(SIDES)}, got {side!r}")
    if not thickness > 0.0 or not np.isfinite(thickness):
        raise ParameterError(f"thickness must be a positive number, got {thickness}")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    V, F, orientable = check_input(V, F)
    if not orientable and side != "both":
        raise MeshError(
            f"side {side!r} needs an orientable surface; this one is non-orientable "
            "(a Möbius band has no outer side): use --side both"
        )
    timings["check"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    V, F = loop_subdivide(V, F, subdivide)
    timings["subdivide"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    sheet = quad_remesh(V, F, fraction=fraction)
    timings["quads"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    solid = safe_thicken(sheet.V, sheet.Q, thickness, side, sheet.orientable)
    timings["offset"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    nets = None
    if smooth:
        nets = bezier_nets(solid)
        Vs, Ts = bezier_solid_mesh(nets, res=2)
        if self_intersecting_faces(Vs, Ts).any():
            raise MeshError(
                f"the smooth patches of the {thickness:g} thick shell intersect each other; "
                "use a smaller thickness or flat patches (--flat)"
            )
        brep = smooth_brep(solid.V, solid.Q, nets)
    else:
        brep = quads_to_brep(solid.V, solid.Q)
    timings["nurbs"] = time.perf_counter() - t0
    return CadResult(
        sheet=sheet,
        solid=solid,
        brep=brep,
        smooth=bool(smooth),
        nets=nets,
        input_vertices=int(V.shape[0]),
        area=sheet_area(sheet.V, sheet.Q),
        volume=signed_volume(solid.V, solid.triangles()),
        timings=timings,
    )


def write_obj(path: str | Path, V: np.ndarray, P: np.ndarray) -> None:
    """Write a polygon mesh ``(V (n,3), P (m,k))`` as Wavefront OBJ (1-based indices)."""
    with open(path, "w", encoding="ascii") as fh:
        fh.write("# written by cabbage cad\n")
        np.savetxt(fh, V, fmt="v %.9g %.9g %.9g")
        np.savetxt(fh, np.asarray(P, dtype=np.int64) + 1, fmt="f" + " %d" * P.shape[1])


def write_stl(path: str | Path, V: np.ndarray, T: np.ndarray) -> None:
    """Write triangles ``(V (n,3), T (m,3))`` as binary STL."""
    import trimesh

    trimesh.Trimesh(V, T, process=False).export(str(path), file_type="stl")


def write_outputs(
    result: CadResult,
    out_3dm: str | Path | None = None,
    quads_obj: str | Path | None = None,
    solid_obj: str | Path | None = None,
    stl: str | Path | None = None,
    step: str | Path | None = None,
) -> dict[str, float]:
    """Write the requested files; returns seconds spent per file kind.

    ``out_3dm``: the closed NURBS polysurface (plus the quad sheet on a hidden layer);
    ``quads_obj``: the quad sheet; ``solid_obj``: the thickened quad mesh; ``stl``: the
    watertight triangulated solid for 3D printing; ``step``: the solid as STEP (the same
    patches as the ``.3dm``).
    """
    from cabbage.cad.nurbs import write_3dm

    timings: dict[str, float] = {}
    if out_3dm is not None:
        t0 = time.perf_counter()
        write_3dm(str(out_3dm), result.brep, (result.sheet.V, result.sheet.Q))
        timings["3dm"] = time.perf_counter() - t0
    if quads_obj is not None:
        write_obj(quads_obj, result.sheet.V, result.sheet.Q)
    if solid_obj is not None:
        write_obj(solid_obj, result.solid.V, result.solid.Q)
    if stl is not None:
        t0 = time.perf_counter()
        write_stl(stl, result.solid.V, result.solid.triangles())
        timings["stl"] = time.perf_counter() - t0
    if step is not None:
        from cabbage.cad.step import write_step

        t0 = time.perf_counter()
        write_step(str(step), result.solid.V, result.solid.Q, result.nets)
        timings["step"] = time.perf_counter() - t0
    return timings
