"""STEP export of a closed quad solid through gmsh's OpenCASCADE kernel (optional ``[step]``).

Each quad becomes an OpenCASCADE B-spline face filled from its four straight edges (the
bilinear patch through its corners, the same surface as in the ``.3dm``); faces share their
edges, so the surface loop closes without sewing and bounds one volume.
"""

from __future__ import annotations

import numpy as np

from cabbage.cad.quads import _quiet_stdout
from cabbage.cad.topology import polygon_edges
from cabbage.errors import MeshError


def step_available() -> bool:
    """Whether the optional STEP writer (the ``gmsh`` package) is installed."""
    try:
        import gmsh  # noqa: F401
    except ImportError:
        return False
    return True


def write_step(path: str, V: np.ndarray, Q: np.ndarray) -> float:
    """Write the closed quad solid ``(V (n,3) float64, Q (m,4) int64)`` as a STEP solid.

    Returns
    -------
    float
        The volume OpenCASCADE computes for the solid (input length units cubed).

    Raises
    ------
    MeshError
        If gmsh is not installed or OpenCASCADE refuses the geometry.
    """
    try:
        import gmsh
    except ImportError as exc:
        raise MeshError(
            "STEP export needs the optional gmsh package: pip install 'cabbage[step]'"
        ) from exc
    V = np.asarray(V, dtype=np.float64)
    Q = np.asarray(Q, dtype=np.int64)
    E = polygon_edges(Q, V.shape[0]).E
    key = {(int(a), int(b)): i for i, (a, b) in enumerate(E)}
    gmsh.initialize(["-noenv"], readConfigFiles=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        occ = gmsh.model.occ
        pts = [occ.addPoint(float(x), float(y), float(z)) for x, y, z in V]
        curves = [occ.addBSpline([pts[a], pts[b]], degree=1) for a, b in E]
        faces = []
        for q in Q:
            loop = []
            for i in range(4):
                a, b = int(q[i]), int(q[(i + 1) % 4])
                c = curves[key[(min(a, b), max(a, b))]]
                loop.append(c if a < b else -c)
            faces.append(occ.addBSplineFilling(occ.addCurveLoop(loop), type="Stretch"))
        volume_tag = occ.addVolume([occ.addSurfaceLoop(faces)])
        occ.synchronize()
        volume = float(occ.getMass(3, volume_tag))
        with _quiet_stdout():
            gmsh.write(str(path))
    except Exception as exc:  # gmsh raises bare Exception
        raise MeshError(f"STEP export failed: {exc}") from exc
    finally:
        gmsh.finalize()
    return volume


def read_step_volume(path: str) -> tuple[int, float]:
    """Read a STEP file with gmsh: (number of volumes, total volume)."""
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
