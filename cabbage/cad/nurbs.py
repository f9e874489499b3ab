"""NURBS polysurfaces from closed quad meshes, written as Rhino ``.3dm`` (rhino3dm).

One NURBS patch per quad, assembled into one closed polysurface whose adjacent patches share
their edges exactly, so Rhino opens it as a closed solid.  ``quads_to_brep`` makes bilinear
patches (degree 1 x 1 through the quad's corners) with openNURBS' ``Brep.CreateFromMesh``;
``smooth_brep`` turns that Brep into one of bicubic patches (see the note above it), since
rhino3dm (8.x) has no way to join separately made surfaces into one Brep.

openNURBS leaves the edge tolerances of such a Brep unset, which ``Brep.IsValid`` rejects.  The
tolerances of edges between exactly shared patch boundaries are 0, so we set them to 0 in the
Brep's serialised form (and fix the chunk checksums) before adding it to the file.
"""

from __future__ import annotations

import base64
import functools
import struct
import zlib
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from cabbage.errors import MeshError, ParameterError

_UNSET = struct.pack("<d", -1.23432101234321e308)  # ON_UNSET_VALUE


def _set_unset_edge_tolerances(raw: bytearray) -> int:
    """Set every ON_UNSET_VALUE double in the edge array of a serialised Brep to 0.0.

    Fixes the CRC of the edge-array chunk; returns the number of values replaced.
    """
    _, _, _, arrays = _brep_layout(raw)
    p0, p1 = arrays[4]  # m_E
    body = bytearray(raw[p0 + 12 : p1 - 4])
    count = 0
    at = body.find(_UNSET)
    while at >= 0:
        body[at : at + 8] = struct.pack("<d", 0.0)
        count += 1
        at = body.find(_UNSET, at + 8)
    raw[p0 + 12 : p1 - 4] = body
    struct.pack_into("<I", raw, p1 - 4, zlib.crc32(bytes(body)))
    return count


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
    V, centre = _centred(V)
    enc, raw = _bilinear_archive(V, Q)
    enc["data"] = base64.b64encode(bytes(raw)).decode("ascii")
    return _moved_back(_decoded_solid(enc, ""), centre)


def _centred(V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``V`` moved so that its bounding box is centred on the origin, and the centre.

    openNURBS makes the Brep of a mesh whose vertices it stores in single precision: a form far
    from the origin (a leaf 1.4 wide at 1e5) would lose its shape there, so the Brep is built
    about the origin and moved back in double precision.
    """
    V = np.asarray(V, dtype=np.float64)
    centre = 0.5 * (V.min(axis=0) + V.max(axis=0)) if V.size else np.zeros(3)
    return V - centre, centre


def _moved_back(brep, centre: np.ndarray):
    """``brep`` translated by ``centre`` (in double precision), still valid and closed."""
    import rhino3dm

    if np.any(centre != 0.0):
        brep.Translate(rhino3dm.Vector3d(*(float(c) for c in centre)))
        if not (brep.IsValid and brep.IsSolid):  # pragma: no cover - a translation keeps both
            raise MeshError("the NURBS polysurface is not valid after moving it into place")
    return brep


def _bilinear_archive(V: np.ndarray, Q: np.ndarray) -> tuple[dict, bytearray]:
    """openNURBS' closed bilinear Brep of the quads, serialised, with edge tolerances set."""
    import rhino3dm

    mesh = rhino3dm.Mesh()
    for x, y, z in np.asarray(V, dtype=np.float64).tolist():
        mesh.Vertices.Add(x, y, z)
    for a, b, c, d in np.asarray(Q, dtype=np.int64).tolist():
        mesh.Faces.AddFace(a, b, c, d)
    brep = rhino3dm.Brep.CreateFromMesh(mesh, True)
    if brep is None:
        raise MeshError("openNURBS could not make a polysurface of the quad mesh")
    enc = dict(brep.Encode())
    raw = bytearray(base64.b64decode(enc["data"]))
    _set_unset_edge_tolerances(raw)
    return enc, raw


def _decoded_solid(enc: dict, kind: str):
    """Decode a serialised Brep and insist that it is valid and closed."""
    import rhino3dm

    brep = rhino3dm.CommonObject.Decode(enc)
    if brep is None or not brep.IsValid:
        log = "no object" if brep is None else brep.IsValidWithLog[1].splitlines()[0]
        raise MeshError(f"the {kind}NURBS polysurface is not valid: {log}")
    if not brep.IsSolid:
        raise MeshError(f"the {kind}NURBS polysurface is not closed")
    return brep


#: The length units a ``.3dm`` may declare, by their short names (rhino3dm's UnitSystem),
#: and the model's absolute tolerance in each: 0.001 mm whatever the unit.
UNITS_3DM = {"mm": "Millimeters", "cm": "Centimeters", "m": "Meters"}
_TOLERANCE_3DM = {"mm": 1e-3, "cm": 1e-4, "m": 1e-6}


def write_3dm(
    path: str, brep, sheet=None, name: str = "cabbage solid",
    user_text: dict[str, str] | None = None, units: str = "mm",
) -> None:
    """Write ``brep`` (and optionally the quad sheet as a mesh) to a Rhino 7 ``.3dm`` file.

    The file is written next to ``path`` and moved over it when complete.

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
    user_text : dict of str to str, optional
        Attribute user text of the solid (Rhino: Properties > Attribute User Text), e.g.
        ``{"cabbage.thickness": "0.02"}``.
    units : {"mm", "cm", "m"}
        The model's length unit (the coordinates are taken as they are, in it).
    """
    import os
    import tempfile

    import rhino3dm

    if units not in UNITS_3DM:
        raise ParameterError(f"units {units!r}: allowed {', '.join(UNITS_3DM)}")
    model = rhino3dm.File3dm()
    model.Settings.ModelUnitSystem = getattr(rhino3dm.UnitSystem, UNITS_3DM[units])
    model.Settings.ModelAbsoluteTolerance = _TOLERANCE_3DM[units]
    layer = rhino3dm.Layer()
    layer.Name = "solid"
    solid_layer = model.Layers.Add(layer)
    attr = rhino3dm.ObjectAttributes()
    attr.LayerIndex = solid_layer
    attr.Name = name
    for key, value in (user_text or {}).items():
        attr.SetUserString(str(key), str(value))
    model.Objects.AddBrep(brep, attr)
    if sheet is not None:
        Vs, Qs = sheet
        mesh = rhino3dm.Mesh()
        mesh.Vertices.UseDoublePrecisionVertices = True  # (single precision loses a far form)
        for x, y, z in np.asarray(Vs, dtype=np.float64).tolist():
            mesh.Vertices.AddPoint3d(x, y, z)
        for a, b, c, d in np.asarray(Qs, dtype=np.int64).tolist():
            mesh.Faces.AddFace(a, b, c, d)
        layer = rhino3dm.Layer()
        layer.Name = "quad mesh"
        layer.Visible = False
        mattr = rhino3dm.ObjectAttributes()
        mattr.LayerIndex = model.Layers.Add(layer)
        mattr.Name = "quad sheet"
        model.Objects.AddMesh(mesh, mattr)
    folder = os.path.dirname(os.path.abspath(str(path)))
    fd, tmp = tempfile.mkstemp(dir=folder, prefix="." + os.path.basename(str(path)) + ".",
                               suffix=".tmp")
    os.close(fd)
    try:
        if not model.Write(tmp, 7):
            raise OSError(f"could not write {path}")
        os.chmod(tmp, 0o644)
        os.replace(tmp, str(path))
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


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
        Enclosed volume, integrated exactly over the patches (single-span, non-rational).
    degree : int
        Largest patch degree found.
    """

    n_breps: int
    valid: bool
    solid: bool
    n_faces: int
    volume: float
    degree: int


def _bernstein(p: int, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bernstein basis of degree ``p`` and its derivative at ``t`` (k,): two (k, p+1) arrays."""
    from math import comb

    t = np.asarray(t, dtype=np.float64)[:, None]
    i = np.arange(p + 1)[None, :]
    c = np.array([comb(p, j) for j in range(p + 1)], dtype=np.float64)[None, :]
    basis = c * t**i * (1.0 - t) ** (p - i)
    if p == 0:
        return basis, np.zeros_like(basis)
    lower = np.concatenate(
        [np.zeros((t.shape[0], 1)), _bernstein(p - 1, t[:, 0])[0], np.zeros((t.shape[0], 1))],
        axis=1,
    )
    return basis, p * (lower[:, :-1] - lower[:, 1:])


def bezier_flux(P: np.ndarray) -> float:
    """(1/3) * integral of x . (x_u x x_v) over a Bézier patch with control net P (p+1, q+1, 3).

    Summed over the outward-oriented patches of a closed surface this is the enclosed volume
    (divergence theorem).  The integrand is a polynomial of degree at most 3p - 1 in u and
    3q - 1 in v, so Gauss-Legendre with ``ceil(3p/2)`` x ``ceil(3q/2)`` points is exact.
    """
    p, q = P.shape[0] - 1, P.shape[1] - 1
    gu, wu = np.polynomial.legendre.leggauss(max((3 * p + 1) // 2, 1))
    gv, wv = np.polynomial.legendre.leggauss(max((3 * q + 1) // 2, 1))
    u, v = 0.5 * (gu + 1.0), 0.5 * (gv + 1.0)
    bu, du = _bernstein(p, u)
    bv, dv = _bernstein(q, v)
    x = np.einsum("ai,bj,ijc->abc", bu, bv, P)
    xu = np.einsum("ai,bj,ijc->abc", du, bv, P)
    xv = np.einsum("ai,bj,ijc->abc", bu, dv, P)
    f = np.einsum("abc,abc->ab", x, np.cross(xu, xv))
    return float(0.25 * np.einsum("a,b,ab->", wu, wv, f) / 3.0)


def _xyz(p) -> tuple[float, float, float]:
    """Euclidean point of a (possibly homogeneous) rhino3dm control point."""
    w = getattr(p, "W", 1.0) or 1.0
    return (p.X / w, p.Y / w, p.Z / w)


def read_3dm(path: str) -> BrepReport:
    """Read a ``.3dm`` back and report on its Breps (see ``BrepReport``).

    Raises
    ------
    MeshError
        If the file cannot be read or holds a rational or multi-span patch (whose volume this
        does not integrate).
    """
    import rhino3dm

    model = rhino3dm.File3dm.Read(str(path))
    if model is None:
        raise MeshError(f"rhino3dm cannot read {path}")
    breps = [o.Geometry for o in model.Objects if isinstance(o.Geometry, rhino3dm.Brep)]
    volume = 0.0
    n_faces = 0
    degree = 0
    for brep in breps:
        # the flux about the Brep's own centre: the same volume, without the cancellation a
        # solid far from the origin would suffer
        box = brep.GetBoundingBox()
        centre = 0.5 * (np.array(_xyz(box.Min)) + np.array(_xyz(box.Max)))
        for face in brep.Faces:
            s = face.UnderlyingSurface().ToNurbsSurface()
            p, q = s.Degree(0), s.Degree(1)
            nu, nv = s.Points.CountU, s.Points.CountV
            if s.IsRational or nu != p + 1 or nv != q + 1:
                raise MeshError("read_3dm integrates only single-span non-rational patches")
            P = np.array(
                [[_xyz(s.Points[i, j]) for j in range(nv)] for i in range(nu)], dtype=np.float64
            )
            flux = bezier_flux(P - centre)
            volume += -flux if face.OrientationIsReversed else flux
            n_faces += 1
            degree = max(degree, p, q)
    return BrepReport(
        n_breps=len(breps),
        valid=all(b.IsValid for b in breps),
        solid=all(b.IsSolid for b in breps),
        n_faces=n_faces,
        volume=abs(volume),
        degree=degree,
    )


# ----------------------------------------------------------------------------- smooth patches
#
# rhino3dm cannot join surfaces, so a closed Brep of bicubic patches is made by taking the
# closed bilinear Brep openNURBS builds from the quad mesh (its vertices, edges, trims, loops and
# faces are right) and replacing, in its serialised form, each bilinear surface by the bicubic
# patch over the same quad and parameter domain, each straight edge curve by the patches' shared
# cubic boundary curve, and each vertex point by the patches' corner point.  The trims, which
# run along the borders of each patch's parameter rectangle, stay valid unchanged.

_TCODE_CLASS = 0x00027FFA
_TCODE_CLASS_DATA = 0x0002FFFC
_TCODE_ANON = 0x40008000


def _chunk(code: int, body: bytes) -> bytes:
    """An anonymous (CRC-carrying) chunk around ``body``."""
    return struct.pack("<Iq", code, len(body) + 4) + body + struct.pack("<I", zlib.crc32(body))


def _brep_layout(raw: bytes) -> tuple[int, int, int, list[tuple[int, int]]]:
    """Offsets in a serialised Brep: (data start, data end, end of arrays, the 8 array chunks).

    The arrays are m_C2, m_C3, m_S, m_V, m_E, m_T, m_L, m_F in ``ON_Brep::Write`` order.
    """
    code, length = struct.unpack_from("<Iq", raw, 0)
    if code != _TCODE_CLASS:
        raise MeshError("unexpected openNURBS archive layout (class chunk)")
    o = 12
    _, length = struct.unpack_from("<Iq", raw, o)  # class UUID chunk
    o += 12 + length
    code, length = struct.unpack_from("<Iq", raw, o)
    if code != _TCODE_CLASS_DATA:
        raise MeshError("unexpected openNURBS archive layout (class data chunk)")
    start, end = o, o + 12 + length
    p = o + 12 + 1  # one chunk-version byte
    arrays = []
    for _ in range(8):
        code, length = struct.unpack_from("<Iq", raw, p)
        if code != _TCODE_ANON:
            raise MeshError("unexpected openNURBS archive layout (Brep arrays)")
        arrays.append((p, p + 12 + length))
        p += 12 + length
    return start, end, p, arrays


def _array_objects(raw: bytes, span: tuple[int, int]) -> tuple[bytes, list[bytes]]:
    """The chunk-version byte and the serialised objects of an ON_ObjectArray chunk."""
    body = raw[span[0] + 12 : span[1] - 4]
    count = struct.unpack_from("<i", body, 1)[0]
    q = 5
    objs = []
    for _ in range(count):
        flag = struct.unpack_from("<i", body, q)[0]
        q += 4
        if not flag:
            raise MeshError("unexpected empty object in the Brep's arrays")
        _, length = struct.unpack_from("<Iq", body, q)
        objs.append(bytes(body[q : q + 12 + length]))
        q += 12 + length
    return bytes(body[:1]), objs


def _object_array(version: bytes, objs: list[bytes]) -> bytes:
    parts = [version, struct.pack("<i", len(objs))]
    for o in objs:
        parts.append(struct.pack("<i", 1))
        parts.append(o)
    return _chunk(_TCODE_ANON, b"".join(parts))


# the 8 symmetries of a square acting on the first two axes of an array
_SYMMETRIES = [
    (k, t) for t in (False, True) for k in range(4)
]


def _encoded(obj) -> np.ndarray:
    """The serialised bytes of a rhino3dm object as a (L,) uint8 array."""
    return np.frombuffer(base64.b64decode(obj.Encode()["data"]), dtype=np.uint8)


def _crc_span(raw: np.ndarray) -> tuple[int, int]:
    """(start, end) of the CRC-covered bytes of an object's class-data chunk (CRC at end)."""
    buf = raw.tobytes()
    _, length = struct.unpack_from("<Iq", buf, 12)  # class UUID chunk
    o = 12 + 12 + length
    code, length = struct.unpack_from("<Iq", buf, o)
    if code != _TCODE_CLASS_DATA:
        raise MeshError("unexpected openNURBS archive layout (object data chunk)")
    start = o + 12
    end = start + length - 4
    if zlib.crc32(buf[start:end]) != struct.unpack_from("<I", buf, end)[0]:
        raise MeshError("unexpected openNURBS archive layout (object CRC)")
    return start, end


def _offset(raw: np.ndarray, value: float) -> int:
    """Byte offset of the one float64 ``value`` in ``raw`` (a marker in a template)."""
    pattern = struct.pack("<d", value)
    buf = raw.tobytes()
    at = buf.find(pattern)
    if at < 0 or buf.find(pattern, at + 1) >= 0:
        raise MeshError("unexpected openNURBS archive layout (template marker)")
    return at


class _Layout(NamedTuple):
    """Where the knots and control points sit in a serialised NURBS object."""

    template: np.ndarray  # (L,) uint8
    knots: list[int]  # offsets of the knots (u knots, then v knots for surfaces)
    points: int  # offset of the first control point (3 doubles each, contiguous, u-major)
    crc: tuple[int, int]


@functools.lru_cache(maxsize=4)
def _marker_layout(degree: int, surface: bool) -> _Layout:
    """Layout of a non-rational single-span NURBS surface or curve of the given degree."""
    import rhino3dm

    k = degree + 1
    knots_u = [7.125 + 0.125 * n for n in range(2 * degree)]  # distinct markers
    knots_v = [11.125 + 0.125 * n for n in range(2 * degree)]

    def cv(i: int, j: int = 0) -> float:
        return 1000.25 + 64 * i + 4 * j

    if surface:
        obj = rhino3dm.NurbsSurface.Create(3, False, k, k, k, k)
        for i in range(k):
            for j in range(k):
                obj.Points[i, j] = rhino3dm.Point4d(cv(i, j), 0.5, 0.5, 1.0)
        for n, val in enumerate(knots_u):
            obj.KnotsU[n] = val
        for n, val in enumerate(knots_v):
            obj.KnotsV[n] = val
    else:
        obj = rhino3dm.NurbsCurve.Create(False, degree, [rhino3dm.Point3d(cv(i), 0.5, 0.5)
                                                         for i in range(k)])
        for n, val in enumerate(knots_u):
            obj.Knots[n] = val
    raw = _encoded(obj)
    knots = [_offset(raw, val) for val in (knots_u + knots_v if surface else knots_u)]
    points = _offset(raw, cv(0, 0))
    grid = [(i, j) for i in range(k) for j in range(k)] if surface else [(i, 0) for i in range(k)]
    for n, (i, j) in enumerate(grid):
        if _offset(raw, cv(i, j)) != points + 24 * n:
            raise MeshError("unexpected openNURBS archive layout (control points)")
    return _Layout(raw, knots, points, _crc_span(raw))


def _read_doubles(rows: np.ndarray, offsets: list[int] | int, count: int = 1) -> np.ndarray:
    """float64 values at byte ``offsets`` of every row of ``rows`` (m, L) uint8."""
    if isinstance(offsets, int):
        block = np.ascontiguousarray(rows[:, offsets : offsets + 8 * count])
        return block.view("<f8")
    return np.stack([np.ascontiguousarray(rows[:, o : o + 8]).view("<f8")[:, 0] for o in offsets],
                    axis=1)


def _write_objects(layout: _Layout, knots: np.ndarray, points: np.ndarray) -> list[bytes]:
    """Serialised objects from a template: ``knots`` (m, nk), ``points`` (m, c, 3) float64."""
    m = points.shape[0]
    rows = np.tile(layout.template, (m, 1))
    for n, o in enumerate(layout.knots):
        rows[:, o : o + 8] = np.ascontiguousarray(knots[:, n : n + 1], dtype="<f8").view(np.uint8)
    flat = np.ascontiguousarray(points.reshape(m, -1), dtype="<f8").view(np.uint8)
    rows[:, layout.points : layout.points + flat.shape[1]] = flat
    a, b = layout.crc
    out = []
    for r in rows:
        buf = bytearray(r.tobytes())
        struct.pack_into("<I", buf, b, zlib.crc32(bytes(buf[a:b])))
        out.append(bytes(buf))
    return out


def smooth_brep(V: np.ndarray, Q: np.ndarray, B: np.ndarray):
    """One closed Brep with a bicubic NURBS face per quad.

    Parameters
    ----------
    V : (n, 3) float64
        Vertices of a closed, outward-wound quad mesh.
    Q : (m, 4) int64
        Its quads.
    B : (m, 4, 4, 3) float64
        Bicubic Bézier nets per quad (``cabbage.cad.bezier.solid_nets``) whose boundary rows
        agree between neighbours; ``B[q, i, j]`` runs ``i`` from corner 0 to 1, ``j`` from 0 to 3.

    Returns
    -------
    rhino3dm.Brep
        Valid and closed.

    Raises
    ------
    MeshError
        If openNURBS cannot make a valid closed Brep of it.
    """
    from scipy.spatial import cKDTree

    V, centre = _centred(V)
    B = np.asarray(B, dtype=np.float64) - centre
    enc, raw = _bilinear_archive(V, Q)
    data_start, data_end, arrays_end, arrays = _brep_layout(raw)
    tree = cKDTree(V)
    scale = float(np.ptp(V, axis=0).max())

    def vid(points: np.ndarray) -> np.ndarray:
        d, i = tree.query(points)
        if np.any(d > 1e-6 * scale):
            raise MeshError("Brep vertices do not match the quad mesh")
        return i

    n, m = V.shape[0], Q.shape[0]
    local = np.stack([np.stack([Q[:, 0], Q[:, 3]], 1), np.stack([Q[:, 1], Q[:, 2]], 1)], 1)
    # directed boundary rows of every patch, keyed by start * n + end
    sides = np.stack([B[:, :, 0], B[:, 3, :], B[:, ::-1, 3], B[:, 0, ::-1]], axis=1)
    side_key = (Q * np.int64(n) + np.roll(Q, -1, axis=1)).reshape(-1)
    side_order = np.argsort(side_key, kind="stable")
    side_sorted = side_key[side_order]
    side_rows = sides.reshape(-1, 4, 3)
    corner = np.zeros_like(V)
    corner[Q[:, 0]], corner[Q[:, 1]] = B[:, 0, 0], B[:, 3, 0]
    corner[Q[:, 2]], corner[Q[:, 3]] = B[:, 3, 3], B[:, 0, 3]

    # surfaces: read the bilinear ones (corners, domains), then write bicubic ones
    s_ver, s_objs = _array_objects(raw, arrays[2])
    old = _marker_layout(1, surface=True)
    if any(len(o) != old.template.size for o in s_objs):
        raise MeshError("unexpected openNURBS archive layout (bilinear surfaces)")
    rows_s = np.frombuffer(b"".join(s_objs), dtype=np.uint8).reshape(len(s_objs), -1)
    corners = _read_doubles(rows_s, old.points, 12).reshape(-1, 3)  # (4 m, 3), u-major
    dom = _read_doubles(rows_s, old.knots)  # (m, 4): u0, u1, v0, v1
    ids_all = vid(corners).reshape(-1, 2, 2)
    # each face's quad: the one with the same four corners
    keys = np.concatenate([np.sort(Q, axis=1), np.sort(ids_all.reshape(-1, 4), axis=1)])
    uniq, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    quad_of = np.full(uniq.shape[0], -1, dtype=np.int64)
    quad_of[inv[:m]] = np.arange(m)
    qi = quad_of[inv[m:]]
    if np.any(qi < 0):
        raise MeshError("a Brep face does not match a quad")
    # and how the face's parameter square lies on the quad's (one of 8 symmetries)
    sym = np.full(qi.size, -1, dtype=np.int64)
    for s_idx, (k, t) in enumerate(_SYMMETRIES):
        A = np.swapaxes(local[qi], 1, 2) if t else local[qi]
        hit = (sym < 0) & np.all(np.rot90(A, k, axes=(1, 2)) == ids_all, axis=(1, 2))
        sym[hit] = s_idx
    if np.any(sym < 0):
        raise MeshError("a Brep face is wound unlike its quad")
    nets = np.empty((len(s_objs), 4, 4, 3))
    for s_idx, (k, t) in enumerate(_SYMMETRIES):
        sel = np.flatnonzero(sym == s_idx)
        if sel.size:
            A = np.swapaxes(B[qi[sel]], 1, 2) if t else B[qi[sel]]
            nets[sel] = np.rot90(A, k, axes=(1, 2))
    knots_s = np.repeat(dom, 3, axis=1)  # clamped cubic: u0 u0 u0 u1 u1 u1 v0 ... v1
    new_surfs = _write_objects(_marker_layout(3, surface=True), knots_s, nets.reshape(-1, 16, 3))

    # edge curves: straight lines -> the patches' shared cubic boundary curves
    c_ver, c_objs = _array_objects(raw, arrays[1])
    old_c = _marker_layout(1, surface=False)
    if any(len(o) != old_c.template.size for o in c_objs):
        raise MeshError("unexpected openNURBS archive layout (edge curves)")
    rows_c = np.frombuffer(b"".join(c_objs), dtype=np.uint8).reshape(len(c_objs), -1)
    ab_all = vid(_read_doubles(rows_c, old_c.points, 6).reshape(-1, 3)).reshape(-1, 2)
    span = _read_doubles(rows_c, old_c.knots)  # (e, 2)
    fwd = ab_all[:, 0] * np.int64(n) + ab_all[:, 1]
    at = np.minimum(np.searchsorted(side_sorted, fwd), side_sorted.size - 1)
    found = side_sorted[at] == fwd
    back = ab_all[:, 1] * np.int64(n) + ab_all[:, 0]
    at_b = np.minimum(np.searchsorted(side_sorted, back), side_sorted.size - 1)
    if np.any(~found & (side_sorted[at_b] != back)):
        raise MeshError("a Brep edge does not match a quad edge")
    curve_pts = np.where(found[:, None, None], side_rows[side_order[at]],
                         side_rows[side_order[at_b]][:, ::-1])
    knots_c = np.repeat(span, 3, axis=1)
    new_curves = _write_objects(_marker_layout(3, surface=False), knots_c, curve_pts)

    # vertex points: records (index int, point 3 doubles, edge count int, edges ints, tol double)
    p0, p1 = arrays[3]
    vbody = bytearray(raw[p0 + 12 : p1 - 4])
    count = struct.unpack_from("<i", vbody, 1)[0]
    q = 5
    offsets, points_old = [], []
    for _ in range(count):
        offsets.append(q + 4)
        points_old.append(struct.unpack_from("<3d", vbody, q + 4))
        ne = struct.unpack_from("<i", vbody, q + 28)[0]
        q += 4 + 24 + 4 + 4 * ne + 8
    if q != len(vbody):
        raise MeshError("unexpected openNURBS archive layout (Brep vertices)")
    for at, v in zip(offsets, vid(np.asarray(points_old, dtype=np.float64)), strict=True):
        struct.pack_into("<3d", vbody, at, *corner[v].tolist())

    parts = [
        bytes(raw[arrays[0][0] : arrays[0][1]]),
        _object_array(c_ver, new_curves),
        _object_array(s_ver, new_surfs),
        _chunk(_TCODE_ANON, bytes(vbody)),
    ] + [bytes(raw[a:b]) for a, b in arrays[4:]]
    content = bytes(raw[data_start + 12 : data_start + 13]) + b"".join(parts)
    content += bytes(raw[arrays_end:data_end])
    data_chunk = struct.pack("<Iq", _TCODE_CLASS_DATA, len(content)) + content
    inner = bytes(raw[12:data_start]) + data_chunk + bytes(raw[data_end:])
    out = struct.pack("<Iq", _TCODE_CLASS, len(inner)) + inner
    solid = _decoded_solid({**enc, "data": base64.b64encode(out).decode()}, "smooth ")
    return _moved_back(solid, centre)
