"""NURBS polysurfaces from closed quad meshes, written as Rhino ``.3dm`` (rhino3dm).

One bilinear NURBS patch per quad (degree 1 x 1, its four control points the quad's corners),
assembled by openNURBS (``Brep.CreateFromMesh``) into one closed polysurface whose adjacent
patches share their edges exactly, so Rhino opens it as a closed solid.  rhino3dm (8.x) offers
no way to join separately made surfaces into one Brep, so smooth (bicubic) patches cannot be
assembled into a closed solid with it; the bilinear patches follow the quad mesh exactly.

openNURBS leaves the edge tolerances of such a Brep unset, which ``Brep.IsValid`` rejects.  The
tolerances of edges between exactly shared patch boundaries are 0, so we set them to 0 in the
Brep's serialised form (and fix the chunk checksums) before adding it to the file.
"""

from __future__ import annotations

import base64
import struct
import zlib
from dataclasses import dataclass

import numpy as np

from cabbage.errors import MeshError

_UNSET = struct.pack("<d", -1.23432101234321e308)  # ON_UNSET_VALUE
_TCODE_CRC = 0x8000
_TCODE_SHORT = 0x80000000


def _set_unset_edge_tolerances(raw: bytearray) -> int:
    """Replace every ON_UNSET_VALUE double in a serialised Brep by 0.0, fixing CRCs.

    Returns the number of values replaced.  Every chunk that encloses a replaced value and
    carries a CRC (found by checking its stored CRC before the change) gets a new CRC, innermost
    first.
    """
    hits = []
    start = raw.find(_UNSET)
    while start >= 0:
        hits.append(start)
        start = raw.find(_UNSET, start + 1)
    if not hits:
        return 0
    lo, hi = hits[0], hits[-1] + 8
    buf = np.frombuffer(bytes(raw), dtype=np.uint8)
    size = buf.size
    # typecodes with the CRC bit and without the short bit, at every byte offset before lo
    idx = np.arange(0, max(min(lo, size - 12), 0))
    code = (
        buf[idx].astype(np.uint32)
        | (buf[idx + 1].astype(np.uint32) << 8)
        | (buf[idx + 2].astype(np.uint32) << 16)
        | (buf[idx + 3].astype(np.uint32) << 24)
    )
    cand = idx[((code & _TCODE_CRC) != 0) & ((code & _TCODE_SHORT) == 0)]
    length = np.zeros(cand.size, dtype=np.uint64)
    for byte in range(8):
        length |= buf[cand + 4 + byte].astype(np.uint64) << np.uint64(8 * byte)
    length = length.astype(np.int64)  # negative for absurd values
    end = cand + 12 + length
    keep = (length >= 4) & (end <= size) & (end >= hi)
    chunks = []
    for i, stop in zip(cand[keep].tolist(), end[keep].tolist(), strict=True):
        (crc,) = struct.unpack_from("<I", raw, stop - 4)
        if zlib.crc32(raw[i + 12 : stop - 4]) == crc:
            chunks.append((i, stop))
    for h in hits:
        raw[h : h + 8] = struct.pack("<d", 0.0)
    for i, end in sorted(chunks, key=lambda c: c[1] - c[0]):
        struct.pack_into("<I", raw, end - 4, zlib.crc32(raw[i + 12 : end - 4]))
    return len(hits)


def quads_to_brep(V: np.ndarray, Q: np.ndarray):
    """One closed Brep with a bilinear NURBS face per quad of a closed quad mesh.

    Parameters
    ----------
    V : (n, 3) float64
        Vertices.
    Q : (m, 4) int64
        Closed, outward-wound quads.

    Returns
    -------
    rhino3dm.Brep
        Valid (``IsValid``) and closed (``IsSolid``).

    Raises
    ------
    MeshError
        If openNURBS cannot make a valid closed Brep of it.
    """
    import rhino3dm

    mesh = rhino3dm.Mesh()
    for x, y, z in np.asarray(V, dtype=np.float64):
        mesh.Vertices.Add(float(x), float(y), float(z))
    for a, b, c, d in np.asarray(Q, dtype=np.int64):
        mesh.Faces.AddFace(int(a), int(b), int(c), int(d))
    brep = rhino3dm.Brep.CreateFromMesh(mesh, True)
    if brep is None:
        raise MeshError("openNURBS could not make a polysurface of the quad mesh")
    enc = brep.Encode()
    raw = bytearray(base64.b64decode(enc["data"]))
    _set_unset_edge_tolerances(raw)
    enc = dict(enc)
    enc["data"] = base64.b64encode(bytes(raw)).decode("ascii")
    fixed = rhino3dm.CommonObject.Decode(enc)
    if fixed is None or not fixed.IsValid:
        log = "" if fixed is None else fixed.IsValidWithLog[1].splitlines()[0]
        raise MeshError(f"the NURBS polysurface is not valid: {log}")
    if not fixed.IsSolid:
        raise MeshError("the NURBS polysurface is not closed")
    return fixed


def write_3dm(path: str, brep, sheet=None, name: str = "cabbage solid") -> None:
    """Write ``brep`` (and optionally the quad sheet as a mesh) to a Rhino 7 ``.3dm`` file.

    Parameters
    ----------
    path : str
        Output file.
    brep : rhino3dm.Brep
        The closed polysurface (layer "solid").
    sheet : tuple of ((n, 3) float64, (m, 4) int64), optional
        The quad sheet, added as a mesh on a hidden layer "quad mesh".
    name : str
        Object name of the solid.
    """
    import rhino3dm

    model = rhino3dm.File3dm()
    model.Settings.ModelUnitSystem = rhino3dm.UnitSystem.Millimeters
    layer = rhino3dm.Layer()
    layer.Name = "solid"
    solid_layer = model.Layers.Add(layer)
    attr = rhino3dm.ObjectAttributes()
    attr.LayerIndex = solid_layer
    attr.Name = name
    model.Objects.AddBrep(brep, attr)
    if sheet is not None:
        Vs, Qs = sheet
        mesh = rhino3dm.Mesh()
        for x, y, z in np.asarray(Vs, dtype=np.float64):
            mesh.Vertices.Add(float(x), float(y), float(z))
        for a, b, c, d in np.asarray(Qs, dtype=np.int64):
            mesh.Faces.AddFace(int(a), int(b), int(c), int(d))
        layer = rhino3dm.Layer()
        layer.Name = "quad mesh"
        layer.Visible = False
        mattr = rhino3dm.ObjectAttributes()
        mattr.LayerIndex = model.Layers.Add(layer)
        mattr.Name = "quad sheet"
        model.Objects.AddMesh(mesh, mattr)
    if not model.Write(str(path), 7):
        raise OSError(f"could not write {path}")


@dataclass(frozen=True)
class BrepReport:
    """What a ``.3dm`` file holds, read back with rhino3dm.

    Attributes
    ----------
    n_breps : int
    valid : bool
        Every Brep ``IsValid``.
    solid : bool
        Every Brep ``IsSolid``.
    n_faces : int
        Total Brep faces (NURBS patches).
    volume : float
        Enclosed volume, integrated over the patches' control nets (exact for bilinear patches).
    """

    n_breps: int
    valid: bool
    solid: bool
    n_faces: int
    volume: float


def _bilinear_flux(P: np.ndarray) -> float:
    """(1/3) * integral of x . (x_u x x_v) over a bilinear patch with corners P (2, 2, 3).

    The integrand is a polynomial of degree 2 in each parameter, so 2 x 2 Gauss points on
    [0, 1]^2 integrate it exactly.
    """
    g = np.array([0.5 - 0.5 / np.sqrt(3.0), 0.5 + 0.5 / np.sqrt(3.0)])
    total = 0.0
    for u in g:
        for v in g:
            x = (1 - u) * (1 - v) * P[0, 0] + u * (1 - v) * P[1, 0] + (1 - u) * v * P[0, 1]
            x = x + u * v * P[1, 1]
            xu = (1 - v) * (P[1, 0] - P[0, 0]) + v * (P[1, 1] - P[0, 1])
            xv = (1 - u) * (P[0, 1] - P[0, 0]) + u * (P[1, 1] - P[1, 0])
            total += 0.25 * float(x @ np.cross(xu, xv))
    return total / 3.0


def _xyz(p) -> tuple[float, float, float]:
    """Euclidean point of a (possibly homogeneous) rhino3dm control point."""
    w = getattr(p, "W", 1.0) or 1.0
    return (p.X / w, p.Y / w, p.Z / w)


def read_3dm(path: str) -> BrepReport:
    """Read a ``.3dm`` back and report on its Breps (see ``BrepReport``).

    Raises
    ------
    MeshError
        If the file cannot be read or holds a non-bilinear patch (volume not computable).
    """
    import rhino3dm

    model = rhino3dm.File3dm.Read(str(path))
    if model is None:
        raise MeshError(f"rhino3dm cannot read {path}")
    breps = [o.Geometry for o in model.Objects if isinstance(o.Geometry, rhino3dm.Brep)]
    volume = 0.0
    n_faces = 0
    for brep in breps:
        for face in brep.Faces:
            s = face.UnderlyingSurface().ToNurbsSurface()
            if s.Degree(0) != 1 or s.Degree(1) != 1 or s.Points.CountU != 2:
                raise MeshError("read_3dm only integrates bilinear patches")
            P = np.array(
                [[_xyz(s.Points[i, j]) for j in range(2)] for i in range(2)], dtype=np.float64
            )
            flux = _bilinear_flux(P)
            volume += -flux if face.OrientationIsReversed else flux
            n_faces += 1
    return BrepReport(
        n_breps=len(breps),
        valid=all(b.IsValid for b in breps),
        solid=all(b.IsSolid for b in breps),
        n_faces=n_faces,
        volume=abs(volume),
    )
