"""STEP (ISO 10303-21, AP214) export of a closed quad solid as one B-spline B-rep.

The file is written directly: one ``B_SPLINE_SURFACE_WITH_KNOTS`` face per quad (the bicubic
nets of ``cabbage.cad.bezier`` or bilinear patches through the quad's corners), shared
``EDGE_CURVE`` boundaries (the patches' common boundary curves), one ``CLOSED_SHELL`` and one
``MANIFOLD_SOLID_BREP``, lengths in millimetres.  No CAD kernel is needed to write it; the
optional ``gmsh`` package (``pip install 'cabbage[step]'``) reads it back through OpenCASCADE
in ``read_step_volume``, which the tests use as an independent check.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time

import numpy as np

from cabbage.cad.topology import polygon_edges
from cabbage.errors import MeshError, ParameterError


def step_available() -> bool:
    """Whether STEP files can be read back (the optional ``gmsh`` package is installed)."""
    try:
        import gmsh  # noqa: F401
    except ImportError:
        return False
    return True


def _nets_or_bilinear(V: np.ndarray, Q: np.ndarray, nets: np.ndarray | None) -> np.ndarray:
    """Control nets (m, p+1, p+1, 3): the given bicubic ones or 2 x 2 bilinear ones."""
    if nets is not None:
        return np.asarray(nets, dtype=np.float64)
    B = np.empty((Q.shape[0], 2, 2, 3))
    B[:, 0, 0], B[:, 1, 0], B[:, 1, 1], B[:, 0, 1] = V[Q[:, 0]], V[Q[:, 1]], V[Q[:, 2]], V[Q[:, 3]]
    return B


#: The length units a STEP file may declare: their SI prefix.
STEP_UNITS = {"mm": ".MILLI.", "cm": ".CENTI.", "m": "$"}


def write_step(
    path: str, V: np.ndarray, Q: np.ndarray, nets: np.ndarray | None = None, name: str = "cabbage",
    units: str = "mm",
) -> int:
    """Write the closed, outward-wound quad solid ``(V, Q)`` as a STEP B-spline solid.

    Parameters
    ----------
    path : str
        Output ``.step`` file.
    V : (n, 3) float64
        Vertices, in ``units``.
    Q : (m, 4) int64
        Closed, outward-wound quads.
    nets : (m, 4, 4, 3) float64, optional
        Bicubic Bézier nets per quad (``B[q, i, j]``, ``i`` from corner 0 to 1, ``j`` from 0 to
        3) whose boundary rows agree between neighbours; bilinear patches when omitted.
    name : str
        Product name in the file.
    units : {"mm", "cm", "m"}
        The length unit the file declares.

    Returns
    -------
    int
        Number of faces written.

    Raises
    ------
    MeshError
        If the quads are not closed (an edge not shared by exactly two quads).
    """
    V = np.asarray(V, dtype=np.float64)
    Q = np.asarray(Q, dtype=np.int64)
    B = _nets_or_bilinear(V, Q, nets)
    deg = B.shape[1] - 1
    edges = polygon_edges(Q, V.shape[0])
    if edges.max_faces_per_edge != 2 or np.any(edges.EH[:, 1] < 0):
        raise MeshError("STEP export needs a closed quad solid (every edge on two quads)")
    E = edges.E
    nv = V.shape[0]
    key = E[:, 0] * np.int64(nv) + E[:, 1]

    lines: list[str] = []

    def add(text: str) -> int:
        lines.append(text)
        return len(lines)

    def pt(p) -> int:
        return add(f"CARTESIAN_POINT('',({p[0]:.15E},{p[1]:.15E},{p[2]:.15E}))")

    # context, units, product
    app = add("APPLICATION_CONTEXT('automotive_design')")
    add("APPLICATION_PROTOCOL_DEFINITION('international standard','automotive_design',2000,"
        f"#{app})")
    if units not in STEP_UNITS:
        raise ParameterError(f"units {units!r}: allowed {', '.join(STEP_UNITS)}")
    mm = add(f"( LENGTH_UNIT() NAMED_UNIT(*) SI_UNIT({STEP_UNITS[units]},.METRE.) )")
    rad = add("( NAMED_UNIT(*) PLANE_ANGLE_UNIT() SI_UNIT($,.RADIAN.) )")
    sr = add("( NAMED_UNIT(*) SI_UNIT($,.STERADIAN.) SOLID_ANGLE_UNIT() )")
    unc = add(f"UNCERTAINTY_MEASURE_WITH_UNIT(LENGTH_MEASURE(1.E-07),#{mm},"
              "'distance_accuracy_value','confusion accuracy')")
    ctx = add(f"( GEOMETRIC_REPRESENTATION_CONTEXT(3) GLOBAL_UNCERTAINTY_ASSIGNED_CONTEXT((#{unc}))"
              f" GLOBAL_UNIT_ASSIGNED_CONTEXT((#{mm},#{rad},#{sr})) "
              "REPRESENTATION_CONTEXT('Context #1','3D Context with UNIT and UNCERTAINTY') )")
    mctx = add(f"PRODUCT_CONTEXT('',#{app},'mechanical')")
    prod = add(f"PRODUCT('{name}','{name}','',(#{mctx}))")
    form = add(f"PRODUCT_DEFINITION_FORMATION('','',#{prod})")
    dctx = add(f"PRODUCT_DEFINITION_CONTEXT('part definition',#{app},'design')")
    pdef = add(f"PRODUCT_DEFINITION('design','',#{form},#{dctx})")
    pshape = add(f"PRODUCT_DEFINITION_SHAPE('','',#{pdef})")

    # vertices: the nets' corner points
    corner = np.zeros_like(V)
    corner[Q[:, 0]], corner[Q[:, 1]] = B[:, 0, 0], B[:, deg, 0]
    corner[Q[:, 2]], corner[Q[:, 3]] = B[:, deg, deg], B[:, 0, deg]
    vtx = np.array([add(f"VERTEX_POINT('',#{pt(p)})") for p in corner])

    # one edge curve per undirected edge, running E[e, 0] -> E[e, 1]
    rows = np.empty((E.shape[0], deg + 1, 3))
    sides = [
        (0, 1, lambda b: b[:, 0]),
        (1, 2, lambda b: b[deg, :]),
        (2, 3, lambda b: b[::-1, deg]),
        (3, 0, lambda b: b[0, ::-1]),
    ]
    for k0, k1, take in sides:
        a, b = Q[:, k0], Q[:, k1]
        e = np.searchsorted(key, np.minimum(a, b) * np.int64(nv) + np.maximum(a, b))
        row = np.stack([take(net) for net in B])
        fwd = a < b
        rows[e[fwd]] = row[fwd]
        rows[e[~fwd]] = row[~fwd][:, ::-1]
    mult = f"({deg + 1},{deg + 1})"
    ecurve = np.empty(E.shape[0], dtype=np.int64)
    for i in range(E.shape[0]):
        cps = ",".join(f"#{pt(p)}" for p in rows[i])
        c = add(f"B_SPLINE_CURVE_WITH_KNOTS('',{deg},({cps}),.UNSPECIFIED.,.F.,.F.,{mult},"
                "(0.,1.),.UNSPECIFIED.)")
        ecurve[i] = add(f"EDGE_CURVE('',#{vtx[E[i, 0]]},#{vtx[E[i, 1]]},#{c},.T.)")

    # faces
    faces = []
    for qi in range(Q.shape[0]):
        q = Q[qi]
        loop = []
        for k in range(4):
            a, b = int(q[k]), int(q[(k + 1) % 4])
            e = int(np.searchsorted(key, min(a, b) * nv + max(a, b)))
            loop.append(add(f"ORIENTED_EDGE('',*,*,#{ecurve[e]},{'.T.' if a < b else '.F.'})"))
        el = add("EDGE_LOOP('',(" + ",".join(f"#{x}" for x in loop) + "))")
        bound = add(f"FACE_OUTER_BOUND('',#{el},.T.)")
        grid = ",".join(
            "(" + ",".join(f"#{pt(B[qi, i, j])}" for j in range(deg + 1)) + ")"
            for i in range(deg + 1)
        )
        surf = add(f"B_SPLINE_SURFACE_WITH_KNOTS('',{deg},{deg},({grid}),.UNSPECIFIED.,.F.,.F.,"
                   f".F.,{mult},{mult},(0.,1.),(0.,1.),.UNSPECIFIED.)")
        faces.append(add(f"ADVANCED_FACE('',(#{bound}),#{surf},.T.)"))
    shell = add("CLOSED_SHELL('',(" + ",".join(f"#{f}" for f in faces) + "))")
    solid = add(f"MANIFOLD_SOLID_BREP('{name}',#{shell})")
    origin = pt((0.0, 0.0, 0.0))
    zdir = add("DIRECTION('',(0.,0.,1.))")
    xdir = add("DIRECTION('',(1.,0.,0.))")
    axis = add(f"AXIS2_PLACEMENT_3D('',#{origin},#{zdir},#{xdir})")
    rep = add(f"ADVANCED_BREP_SHAPE_REPRESENTATION('',(#{axis},#{solid}),#{ctx})")
    add(f"SHAPE_DEFINITION_REPRESENTATION(#{pshape},#{rep})")

    stamp = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime())
    with open(path, "w", encoding="ascii") as fh:
        fh.write("ISO-10303-21;\nHEADER;\n")
        fh.write(f"FILE_DESCRIPTION(('{name} solid'),'2;1');\n")
        fh.write(f"FILE_NAME('{name}.step','{stamp}',(''),(''),'cabbage','cabbage','');\n")
        fh.write("FILE_SCHEMA(('AUTOMOTIVE_DESIGN { 1 0 10303 214 1 1 1 1 }'));\nENDSEC;\nDATA;\n")
        for i, text in enumerate(lines, start=1):
            fh.write(f"#{i}={text};\n")
        fh.write("ENDSEC;\nEND-ISO-10303-21;\n")
    return len(faces)


@contextlib.contextmanager
def _quiet_stdout():
    """Silence C/C++ output on file descriptor 1 (OpenCASCADE logs its progress there)."""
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


def read_step_volume(path: str) -> tuple[int, float]:
    """Read a STEP file with gmsh (OpenCASCADE): (number of volumes, total volume)."""
    import gmsh

    gmsh.initialize(["-noenv"], readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        with _quiet_stdout():
            gmsh.model.occ.importShapes(str(path))
        gmsh.model.occ.synchronize()
        vols = gmsh.model.getEntities(3)
        return len(vols), float(sum(gmsh.model.occ.getMass(3, t) for _, t in vols))
    finally:
        gmsh.finalize()
