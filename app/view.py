"""Turn simulation snapshots into what the browser shows, and push it.

Two persistent scene nodes per browser tab, updated in place (never re-created, so click
bindings survive):

* ``/cabbage/mesh``    the surface and its boundary as one compact GLB (:func:`display_glb`),
* ``/cabbage/picked``  the user's picked sources, larger and red.

The GLB is what crosses the network every frame, so it is small: positions quantised to 16 bits
(glTF's ``KHR_mesh_quantization``, the node's scale and offset restore them), the colour as
8-bit linear-light RGB vertex colours (no texture: the viewer would show no surface until its
image had decoded), 16-bit triangle indices below 65,535 vertices, no normals (the viewer
computes them from the faces), and the boundary edges as a line primitive indexing the same
vertices (orange where the boundary is a growth source, grey where it is not).  About 24 bytes
per vertex before viser's zstd (16.5 after it on a grown 30k form), against 52 for float
positions, normals and RGBA colours.
Growth sources always are boundary vertices (modes ``boundary`` and ``both``) or picked
ones, so the boundary's colour and the red dots show them all.

The browser shades by winding.  The engine keeps the winding of its input through splits,
flips and collapses, so a consistently wound start stays consistent and the faces go out as
they are; :func:`winding_needs_fix` tells (the app asks every two seconds) when they are
inconsistent yet orientable -- an uploaded mesh wound at random -- and then
:func:`orient_faces` re-winds every component consistently, for display only.  A Möbius band
has no consistent winding; its seam stays where the engine has it.

Building a :class:`Frame` (:func:`build_frame`) is pure and testable; :class:`MeshView` only
assigns the frame's buffers to the scene handles.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import struct

import numpy as np
from numba import njit

from cabbage.mesh.adjacency import csr_vertex_faces, vertex_normals
from cabbage.metrics import face_quality

__all__ = [
    "BACKGROUND_INDICES",
    "COLOURINGS",
    "Colouring",
    "Frame",
    "MeshView",
    "RENDER_PROBE_JS",
    "apply_colormap",
    "build_frame",
    "colormap_bytes",
    "colour_index",
    "colour_values",
    "display_glb",
    "display_mesh",
    "encode_glb",
    "gaussian_curvature",
    "half_edge_twins",
    "inconsistent_edges",
    "legend_html",
    "mesh_stats",
    "orient_faces",
    "srgb_to_linear",
    "winding_needs_fix",
]

# Colormap anchors (RGB 0..255, evenly spaced), interpolated linearly.
# Sequential blue-green-yellow (samples of the viridis map) and a blue-grey-red diverging map.
_SEQUENTIAL = np.array(
    [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], dtype=np.float64
)
_DIVERGING = np.array([[59, 76, 192], [221, 221, 221], [180, 4, 38]], dtype=np.float64)
# Dark red through orange to pale yellow, for quality (bad faces stand out dark).
_QUALITY = np.array(
    [[60, 10, 10], [180, 40, 30], [240, 140, 40], [250, 230, 150]], dtype=np.float64
)


@dataclasses.dataclass(frozen=True)
class Colouring:
    """One way of colouring the mesh: a name, a colormap and how the value range is chosen."""

    name: str
    anchors: np.ndarray  # (k, 3) float64 RGB 0..255
    doc: str


COLOURINGS: dict[str, Colouring] = {
    c.name: c
    for c in (
        Colouring("growth factor", _SEQUENTIAL, "g(v) in [0, 1]; 1 at the growth sources"),
        Colouring(
            "curvature",
            _DIVERGING,
            "Gaussian curvature (angle defect per area, 1/length²); 0 on the boundary",
        ),
        Colouring(
            "face quality", _QUALITY, "2 r_in / r_circ of the incident faces (1 = equilateral)"
        ),
    )
}


def apply_colormap(values: np.ndarray, lo: float, hi: float, anchors: np.ndarray) -> np.ndarray:
    """Map scalars to RGBA colours.

    Parameters
    ----------
    values : (n,) float array
        Values to colour; NaN is drawn grey.
    lo, hi : float
        Values mapped to the first and last anchor; values outside are clamped.
    anchors : (k, 3) float array
        RGB colours (0..255) at evenly spaced positions of ``[lo, hi]``.

    Returns
    -------
    (n, 4) uint8 array
        RGBA colours, alpha 255.
    """
    values = np.asarray(values, dtype=np.float64)
    span = hi - lo if hi > lo else 1.0
    x = np.clip((values - lo) / span, 0.0, 1.0)
    x = np.where(np.isfinite(x), x, 0.0)
    pos = np.linspace(0.0, 1.0, len(anchors))
    out = np.empty((len(values), 4), dtype=np.uint8)
    for k in range(3):
        out[:, k] = np.rint(np.interp(x, pos, anchors[:, k])).astype(np.uint8)
    out[~np.isfinite(values), :3] = 128
    out[:, 3] = 255
    return out


_C = np.arange(256) / 255.0
#: sRGB byte -> linear-light byte
_SRGB_TO_LINEAR = np.rint(
    255.0 * np.where(_C <= 0.04045, _C / 12.92, ((_C + 0.055) / 1.055) ** 2.4)
).astype(np.uint8)


def srgb_to_linear(rgba: np.ndarray) -> np.ndarray:
    """Convert sRGB-encoded RGBA bytes to linear-light bytes (glTF vertex colours are linear).

    Parameters
    ----------
    rgba : (n, 4) uint8 array

    Returns
    -------
    (n, 4) uint8 array
        RGB through the inverse sRGB transfer function (a 256-entry table); alpha unchanged.
    """
    out = rgba.copy()
    out[:, :3] = _SRGB_TO_LINEAR[rgba[:, :3]]
    return out


def gaussian_curvature(V: np.ndarray, F: np.ndarray, boundary: np.ndarray) -> np.ndarray:
    """Discrete Gaussian curvature: angle defect over a third of the incident area.

    Parameters
    ----------
    V : (n, 3) float64 array
    F : (m, 3) int64 array
    boundary : (n,) bool array
        Boundary vertices, where the interior angle defect is meaningless; they get 0.

    Returns
    -------
    (n,) float64 array
        ``(2 pi - sum of incident angles) / (sum of incident areas / 3)``, unit 1/length².
    """
    n = len(V)
    P = V[F]  # (m, 3, 3)
    angles = np.empty((len(F), 3))
    for k in range(3):
        u = P[:, (k + 1) % 3] - P[:, k]
        w = P[:, (k + 2) % 3] - P[:, k]
        cross = np.linalg.norm(np.cross(u, w), axis=1)
        angles[:, k] = np.arctan2(cross, np.einsum("ij,ij->i", u, w))
    area = 0.5 * np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1)
    angle_sum = np.bincount(F.ravel(), weights=angles.ravel(), minlength=n)
    area_sum = np.bincount(F.ravel(), weights=np.repeat(area / 3.0, 3), minlength=n)
    K = np.divide(2.0 * np.pi - angle_sum, area_sum, out=np.zeros(n), where=area_sum > 0)
    K[boundary] = 0.0
    return K


def colour_values(
    V: np.ndarray, F: np.ndarray, growth: np.ndarray, boundary: np.ndarray, kind: str
) -> tuple[np.ndarray, float, float]:
    """The per-vertex scalar a colouring shows and the range its legend spans.

    Parameters
    ----------
    V : (n, 3) float64, F : (m, 3) int64, growth : (n,) float64, boundary : (n,) bool
    kind : str
        A key of :data:`COLOURINGS`.

    Returns
    -------
    values : (n,) float64 array
    lo, hi : float
        Legend range: ``[0, 1]`` for growth and quality, symmetric about 0 for curvature: the
        :data:`CURVATURE_PERCENTILE` th percentile of ``|K|`` inside, stronger values at the
        end colours.
    """
    if kind == "growth factor":
        return np.asarray(growth, dtype=np.float64), 0.0, 1.0
    if kind == "face quality":
        q = face_quality(V, F)
        n = len(V)
        s = np.bincount(F.ravel(), weights=np.repeat(q, 3), minlength=n)
        c = np.bincount(F.ravel(), minlength=n)
        return np.divide(s, c, out=np.zeros(n), where=c > 0), 0.0, 1.0
    if kind == "curvature":
        K = gaussian_curvature(V, F, boundary)
        interior = K[~boundary]
        r = (float(np.percentile(np.abs(interior), CURVATURE_PERCENTILE)) if interior.size
             else 0.0)
        r = r if r > 0 else 1.0
        return K, -r, r
    raise ValueError(f"unknown colouring {kind!r}; allowed: {', '.join(COLOURINGS)}")


#: Percentile of the interior ``|K|`` that ends the curvature colour range.  Grown forms have
#: heavy tails (median 6, 90th percentile 35, 98th 97 on the default form at 30,000 vertices):
#: at the 98th, five vertices in six took less than a quarter of the range and showed almost
#: white; at the 90th, the tenth beyond it shows in the end colours, marked ≤ and ≥.
CURVATURE_PERCENTILE = 90


def legend_html(kind: str, lo: float, hi: float) -> str:
    """An HTML colour bar for the panel: the colouring's name, gradient and range labels."""
    anchors = COLOURINGS[kind].anchors
    stops = ", ".join(f"rgb({int(r)},{int(g)},{int(b)})" for r, g, b in anchors)
    mid = 0.5 * (lo + hi)
    ends = ("≤ ", "≥ ") if kind == "curvature" else ("", "")  # clipped there

    def fmt(x: float) -> str:
        return f"{x:.3g}"

    return (
        '<div style="font-size:0.8em;padding:0 0.2em">'
        f'<div style="margin-bottom:2px">{kind}</div>'
        f'<div class="cabbage-legend" style="height:12px;border-radius:3px;'
        f'background:linear-gradient(to right, {stops})"></div>'
        '<div style="display:flex;justify-content:space-between">'
        f"<span>{ends[0]}{fmt(lo)}</span><span>{fmt(mid)}</span><span>{ends[1]}{fmt(hi)}</span>"
        "</div></div>"
    )


@njit(cache=True)
def _half_edge_twins(F, n_vertices):  # pragma: no cover - compiled
    # F: (m, 3) int64.  Half-edge h = 3 f + k runs F[f, k] -> F[f, (k + 1) % 3].
    # Returns twin (3 m,) int64: the other face's half-edge on the same edge, -1 on the
    # boundary (and for the third and later faces of a non-manifold edge).
    # Open addressing on the key min * n + max: O(m), no sort.
    m = F.shape[0]
    nh = 3 * m
    size = 1
    while size < 2 * nh:
        size *= 2
    mask = size - 1
    keys = np.full(size, -1, dtype=np.int64)
    vals = np.empty(size, dtype=np.int64)
    twin = np.full(nh, -1, dtype=np.int64)
    for h in range(nh):
        f = h // 3
        k = h - 3 * f
        a = F[f, k]
        b = F[f, (k + 1) % 3]
        if a > b:
            a, b = b, a
        key = a * n_vertices + b
        mixed = key * np.int64(-7046029254386353131)  # 0x9E3779B97F4A7C15, Fibonacci hashing
        slot = (mixed ^ (mixed >> 32)) & mask
        while True:
            if keys[slot] == -1:
                keys[slot] = key
                vals[slot] = h
                break
            if keys[slot] == key:
                g = vals[slot]
                if g >= 0:
                    twin[g] = h
                    twin[h] = g
                    vals[slot] = -2  # paired; later faces on this edge stay unpaired
                break
            slot = (slot + 1) & mask
    return twin


@njit(cache=True)
def _orient_faces(F, twin):  # pragma: no cover - compiled
    # F: (m, 3) int64 faces; twin: (3 m,) from _half_edge_twins.
    # Returns a copy of F in which, on each orientable component, neighbouring faces traverse
    # their shared edge in opposite directions (depth first from the lowest face index; on a
    # Möbius band one seam of edges stays inconsistent).  Edge directions are read from the
    # vertices, because swapping two corners of a face renumbers its half-edges.
    m = F.shape[0]
    out = F.copy()
    seen = np.zeros(m, dtype=np.bool_)
    stack = np.empty(m, dtype=np.int64)
    for seed in range(m):
        if seen[seed]:
            continue
        seen[seed] = True
        top = 1
        stack[0] = seed
        while top > 0:
            top -= 1
            f = stack[top]
            for k in range(3):
                t = twin[3 * f + k]
                if t < 0:
                    continue
                g = t // 3
                if seen[g]:
                    continue
                a = F[f, k]
                b = F[f, (k + 1) % 3]
                df = 0
                dg = 0
                for j in range(3):
                    if out[f, j] == a and out[f, (j + 1) % 3] == b:
                        df = 1
                    elif out[f, j] == b and out[f, (j + 1) % 3] == a:
                        df = -1
                    if out[g, j] == a and out[g, (j + 1) % 3] == b:
                        dg = 1
                    elif out[g, j] == b and out[g, (j + 1) % 3] == a:
                        dg = -1
                if df == dg:
                    tmp = out[g, 1]
                    out[g, 1] = out[g, 2]
                    out[g, 2] = tmp
                seen[g] = True
                stack[top] = g
                top += 1
    return out


@njit(cache=True)
def _mesh_stats(V, F, twin, out):  # pragma: no cover - compiled
    # V: (n, 3) float64, F: (m, 3) int64, twin: (3 m,) int64.
    # out: (4,) float64 <- (sum of face quality, sum of theta^2 over interior edges,
    #                       number of interior edges, number of edges).
    # Face quality (b + c - a)(c + a - b)(a + b - c) / (a b c); theta the dihedral angle of
    # SPEC section 1 (edge x0 -> x1, opposite x2, x3, N1 = e0 x (x2 - x0),
    # N2 = (x3 - x0) x e0), whose square needs only |theta| = atan2(|N1 x N2|, N1 . N2).
    m = F.shape[0]
    qsum = 0.0
    for f in range(m):
        i = F[f, 0]
        j = F[f, 1]
        k = F[f, 2]
        a = np.sqrt((V[j, 0] - V[k, 0]) ** 2 + (V[j, 1] - V[k, 1]) ** 2 + (V[j, 2] - V[k, 2]) ** 2)
        b = np.sqrt((V[k, 0] - V[i, 0]) ** 2 + (V[k, 1] - V[i, 1]) ** 2 + (V[k, 2] - V[i, 2]) ** 2)
        c = np.sqrt((V[i, 0] - V[j, 0]) ** 2 + (V[i, 1] - V[j, 1]) ** 2 + (V[i, 2] - V[j, 2]) ** 2)
        den = a * b * c
        if den > 0.0:
            q = (b + c - a) * (c + a - b) * (a + b - c) / den
            qsum += min(max(q, 0.0), 1.0)
    tsum = 0.0
    n_int = 0
    n_edges = 0
    for h in range(3 * m):
        t = twin[h]
        if t >= 0 and t < h:
            continue  # each interior edge once
        n_edges += 1
        if t < 0:
            continue
        f = h // 3
        k = h - 3 * f
        g = t // 3
        kt = t - 3 * g
        x0 = F[f, k]
        x1 = F[f, (k + 1) % 3]
        x2 = F[f, (k + 2) % 3]
        x3 = F[g, (kt + 2) % 3]
        e0x = V[x1, 0] - V[x0, 0]
        e0y = V[x1, 1] - V[x0, 1]
        e0z = V[x1, 2] - V[x0, 2]
        ux = V[x2, 0] - V[x0, 0]
        uy = V[x2, 1] - V[x0, 1]
        uz = V[x2, 2] - V[x0, 2]
        wx = V[x3, 0] - V[x0, 0]
        wy = V[x3, 1] - V[x0, 1]
        wz = V[x3, 2] - V[x0, 2]
        n1x = e0y * uz - e0z * uy
        n1y = e0z * ux - e0x * uz
        n1z = e0x * uy - e0y * ux
        n2x = wy * e0z - wz * e0y
        n2y = wz * e0x - wx * e0z
        n2z = wx * e0y - wy * e0x
        cx = n1y * n2z - n1z * n2y
        cy = n1z * n2x - n1x * n2z
        cz = n1x * n2y - n1y * n2x
        theta = np.arctan2(
            np.sqrt(cx * cx + cy * cy + cz * cz), n1x * n2x + n1y * n2y + n1z * n2z
        )
        tsum += theta * theta
        n_int += 1
    out[0] = qsum
    out[1] = tsum
    out[2] = n_int
    out[3] = n_edges


def half_edge_twins(F: np.ndarray, n_vertices: int) -> np.ndarray:
    """The twin of every half-edge (``3 f + k`` runs ``F[f, k] -> F[f, (k + 1) % 3]``).

    Parameters
    ----------
    F : (m, 3) int64 array
    n_vertices : int

    Returns
    -------
    (3 m,) int64 array
        The half-edge of the neighbouring face on the same edge, ``-1`` on the boundary.
    """
    F = np.ascontiguousarray(F, dtype=np.int64)
    return _half_edge_twins(F, np.int64(n_vertices))


def orient_faces(F: np.ndarray, n_vertices: int) -> np.ndarray:
    """Re-wind faces consistently per connected component (for display only).

    Parameters
    ----------
    F : (m, 3) int64 array
    n_vertices : int

    Returns
    -------
    (m, 3) int64 array
        The same triangles, some with two corners swapped, so that on an orientable component
        every interior edge is traversed in opposite directions by its two faces.
    """
    F = np.ascontiguousarray(F, dtype=np.int64)
    if len(F) == 0:
        return F.copy()
    return _orient_faces(F, half_edge_twins(F, n_vertices))


@njit(cache=True)
def _inconsistent_edges(F, twin):  # pragma: no cover - compiled
    # Interior edges whose two faces traverse them in the same direction.
    bad = 0
    for h in range(twin.shape[0]):
        t = twin[h]
        if t < h:
            continue  # boundary (-1) or counted from the other side
        f = h // 3
        k = h - 3 * f
        g = t // 3
        j = t - 3 * g
        if F[f, k] == F[g, j]:  # both half-edges start at the same vertex
            bad += 1
    return bad


def inconsistent_edges(F: np.ndarray, n_vertices: int) -> int:
    """Interior edges that both their faces traverse in the same direction (0: the faces are
    consistently wound)."""
    F = np.ascontiguousarray(F, dtype=np.int64)
    return int(_inconsistent_edges(F, half_edge_twins(F, n_vertices))) if len(F) else 0


def winding_needs_fix(F: np.ndarray, n_vertices: int) -> bool:
    """Whether :func:`orient_faces` would improve the faces' winding for display.

    False when the winding is consistent already (the engine keeps the winding of its input,
    so a consistently wound start stays so) and when no winding is consistent (a Möbius band:
    its seam stays where the engine has it rather than moving between frames).
    """
    if inconsistent_edges(F, n_vertices) == 0:
        return False
    return inconsistent_edges(orient_faces(F, n_vertices), n_vertices) == 0


def mesh_stats(V: np.ndarray, F: np.ndarray, twin: np.ndarray | None = None) -> dict[str, float]:
    """Quality numbers for the plots in one pass (tested against :mod:`cabbage.metrics`).

    Parameters
    ----------
    V : (n, 3) float64 array
    F : (m, 3) int64 array
    twin : (3 m,) int64 array, optional
        :func:`half_edge_twins` of ``F`` if already built.

    Returns
    -------
    dict
        ``face_quality_mean`` (2 r_in / r_circ), ``dihedral_sq_mean`` (mean of theta^2 over
        interior edges, rad^2; NaN without interior edges), ``valence_mean`` (2 edges / used
        vertices) and ``edges``.
    """
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    if len(F) == 0:
        nan = float("nan")
        return {"face_quality_mean": nan, "dihedral_sq_mean": nan, "valence_mean": nan,
                "edges": 0}
    twin = half_edge_twins(F, len(V)) if twin is None else twin
    out = np.zeros(4)
    _mesh_stats(V, F, twin, out)
    used = np.count_nonzero(np.bincount(F.ravel(), minlength=len(V)))
    return {
        "face_quality_mean": float(out[0] / len(F)),
        "dihedral_sq_mean": float(out[1] / out[2]) if out[2] else float("nan"),
        "valence_mean": float(2.0 * out[3] / used),
        "edges": int(out[3]),
    }


def display_mesh(
    V: np.ndarray, F: np.ndarray, twin: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Faces re-wound for display and the matching unit vertex normals.

    Parameters
    ----------
    V : (n, 3) float64 array
    F : (m, 3) int64 array
    twin : (3 m,) int64 array, optional
        :func:`half_edge_twins` of ``F`` if already built.

    Returns
    -------
    Fo : (m, 3) int64 array
        :func:`orient_faces` of ``F``.
    N : (n, 3) float64 array
        Area-weighted vertex normals agreeing with the winding of ``Fo``.
    """
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    n = len(V)
    if len(F) == 0:
        return F.copy(), np.tile([0.0, 0.0, 1.0], (n, 1))
    twin = half_edge_twins(F, n) if twin is None else twin
    Fo = _orient_faces(F, twin)
    fptr, fidx = csr_vertex_faces(Fo, np.int64(n))
    return Fo, vertex_normals(V, Fo, fptr, fidx)


def _pad4(b: bytes, fill: bytes) -> bytes:
    return b + fill * (-len(b) % 4)


def encode_glb(
    V: np.ndarray, F: np.ndarray, rgba: np.ndarray, normals: np.ndarray | None = None
) -> bytes:
    """A binary glTF 2.0 (GLB) of one double-sided triangle mesh with vertex colours.

    Parameters
    ----------
    V : (n, 3) float array
        Positions, stored as float32.
    F : (m, 3) int array
        Triangles, stored as uint32.
    rgba : (n, 4) uint8 array
        Vertex colours (``COLOR_0``, normalised unsigned bytes).
    normals : (n, 3) float array, optional
        Unit vertex normals; without them viewers shade flat.

    Returns
    -------
    bytes
        The GLB file.
    """
    pos = np.ascontiguousarray(V, dtype=np.float32)
    idx = np.ascontiguousarray(F, dtype=np.uint32)
    col = np.ascontiguousarray(rgba, dtype=np.uint8)
    if pos.ndim != 2 or pos.shape[1] != 3 or col.shape != (len(pos), 4):
        raise ValueError("encode_glb: V must be (n, 3) and rgba (n, 4) uint8")
    blobs = [idx.tobytes(), pos.tobytes(), col.tobytes()]
    attributes = {"POSITION": 1, "COLOR_0": 2}
    accessors = [
        {"bufferView": 0, "componentType": 5125, "count": int(idx.size), "type": "SCALAR"},
        {
            "bufferView": 1,
            "componentType": 5126,
            "count": len(pos),
            "type": "VEC3",
            "min": pos.min(axis=0).tolist() if len(pos) else [0, 0, 0],
            "max": pos.max(axis=0).tolist() if len(pos) else [0, 0, 0],
        },
        {
            "bufferView": 2,
            "componentType": 5121,
            "normalized": True,
            "count": len(col),
            "type": "VEC4",
        },
    ]
    if normals is not None:
        nrm = np.ascontiguousarray(normals, dtype=np.float32)
        blobs.append(nrm.tobytes())
        attributes["NORMAL"] = 3
        accessors.append(
            {"bufferView": 3, "componentType": 5126, "count": len(nrm), "type": "VEC3"}
        )
    views = []
    offset = 0
    for i, blob in enumerate(blobs):
        view = {"buffer": 0, "byteOffset": offset, "byteLength": len(blob)}
        view["target"] = 34963 if i == 0 else 34962
        views.append(view)
        offset += len(blob) + (-len(blob) % 4)
    gltf = {
        "asset": {"version": "2.0", "generator": "cabbage"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": "cabbage"}],
        "meshes": [
            {"primitives": [{"attributes": attributes, "indices": 0, "material": 0, "mode": 4}]}
        ],
        "materials": [
            {
                "pbrMetallicRoughness": {
                    "baseColorFactor": [1.0, 1.0, 1.0, 1.0],
                    "metallicFactor": 0.0,
                    "roughnessFactor": 0.8,
                },
                "doubleSided": True,
            }
        ],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": offset}],
    }
    js = _pad4(json.dumps(gltf, separators=(",", ":")).encode(), b" ")
    binary = b"".join(_pad4(b, b"\0") for b in blobs)
    total = 12 + 8 + len(js) + 8 + len(binary)
    return b"".join(
        [
            struct.pack("<III", 0x46546C67, 2, total),
            struct.pack("<II", len(js), 0x4E4F534A),
            js,
            struct.pack("<II", len(binary), 0x004E4942),
            binary,
        ]
    )


def colour_index(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Scalars as 8-bit positions in a colormap: 0 at ``lo``, 255 at ``hi``, clamped; NaN -> 0.

    Parameters
    ----------
    values : (n,) float array
    lo, hi : float

    Returns
    -------
    (n,) uint8 array
    """
    values = np.asarray(values, dtype=np.float64)
    span = hi - lo if hi > lo else 1.0
    x = np.clip((values - lo) * (255.0 / span), 0.0, 255.0)
    return np.rint(np.where(np.isfinite(x), x, 0.0)).astype(np.uint8)


@functools.lru_cache(maxsize=8)
def colormap_bytes(colouring: str) -> np.ndarray:
    """The colouring's colormap as 256 sRGB bytes (row ``i`` is index ``i``), (256, 3) uint8."""
    out = apply_colormap(np.linspace(0.0, 1.0, 256), 0.0, 1.0,
                         COLOURINGS[colouring].anchors)[:, :3]
    out.flags.writeable = False
    return out


@functools.lru_cache(maxsize=8)
def _linear_colormap(colouring: str) -> np.ndarray:
    out = _SRGB_TO_LINEAR[colormap_bytes(colouring)]  # glTF vertex colours are linear
    out.flags.writeable = False
    return out


#: Largest quantised coordinate (int16, symmetric so that -1 and 1 are exact).
_QMAX = 32767


def quantise_positions(V: np.ndarray, bbox: np.ndarray | None = None
                       ) -> tuple[np.ndarray, np.ndarray, float]:
    """Positions as int16 about the bounding-box centre, one scale for all axes.

    ``bbox`` (2, 3), the min and max corner, if already known.

    Returns
    -------
    q : (n, 3) int16
    centre : (3,) float64
    scale : float
        ``V`` is ``centre + scale * q / 32767`` up to ``scale / 65534`` per coordinate.
    """
    V = np.asarray(V, dtype=np.float64)
    if len(V) == 0:
        return np.zeros((0, 3), np.int16), np.zeros(3), 1.0
    lo, hi = (V.min(axis=0), V.max(axis=0)) if bbox is None else bbox
    centre = 0.5 * (lo + hi)
    scale = max(0.5 * float((hi - lo).max()), 1e-30)
    q = np.rint((V - centre) * (_QMAX / scale))
    return np.clip(q, -_QMAX, _QMAX).astype(np.int16), centre, scale


def _linear_rgb(rgb: tuple[int, int, int]) -> list[float]:
    c = np.asarray(rgb, dtype=np.float64) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4).tolist()


def display_glb(
    V: np.ndarray, F: np.ndarray, index: np.ndarray, colouring: str,
    lines: np.ndarray | None = None, line_rgb: tuple[int, int, int] = (255, 120, 30),
    bbox: np.ndarray | None = None,
) -> bytes:
    """The compact GLB the browser shows: quantised positions, vertex colours, optional lines.

    Parameters
    ----------
    V : (n, 3) float array
        Positions (quantised to int16 with :func:`quantise_positions`).
    F : (m, 3) int array
        Triangles, wound for display; uint16 indices when ``n < 65535``, else uint32.
    index : (n,) uint8 array
        Each vertex's position in the colouring's colormap (:func:`colour_index`).
    colouring : str
        A key of :data:`COLOURINGS`: the colormap (:func:`colormap_bytes`) that turns the
        index into each vertex's colour.
    lines : (b, 2) int array, optional
        Edges drawn as a line primitive over the same vertices, in ``line_rgb``.
    bbox : (2, 3) array, optional
        The positions' min and max corner, if already known.

    Returns
    -------
    bytes
        A glTF 2.0 binary that requires ``KHR_mesh_quantization``: one interleaved vertex
        buffer (int16 x, y, z normalised and two pad bytes, then the linear-light colour as
        uint8 r, g, b normalised and a pad byte: 12 bytes a vertex, every attribute on a 4-byte
        boundary as glTF requires), the node's translation and uniform scale undoing the
        quantisation.  No texture: three.js loads a glTF's textures
        asynchronously, and the viewer drops the old mesh when a new GLB arrives, so with a
        colormap texture the surface was missing from every render until the image had
        decoded: in headless Chromium (software WebGL) nine renders in ten of a streaming tab
        were empty and most frames were never drawn.  Vertex colours parse without waiting.
    """
    q, centre, scale = quantise_positions(V, bbox)
    n = len(q)
    index = np.asarray(index, dtype=np.uint8)
    if index.shape != (n,):
        raise ValueError("display_glb: index must have one entry per vertex")
    inter = np.zeros((n, 6), dtype=np.int16)
    inter[:, :3] = q
    rgb = inter.view(np.uint8)[:, 8:11]
    rgb[:] = _linear_colormap(colouring)[index]
    small = n < 65535
    itype, icode = (np.uint16, 5123) if small else (np.uint32, 5125)
    tri = np.ascontiguousarray(F, dtype=itype)
    blobs = [tri.tobytes(), inter.tobytes()]
    has_lines = lines is not None and len(lines) > 0
    if has_lines:
        blobs.append(np.ascontiguousarray(lines, dtype=itype).tobytes())
    views = []
    offset = 0
    for i, blob in enumerate(blobs):
        view = {"buffer": 0, "byteOffset": offset, "byteLength": len(blob)}
        if i == 1:
            view.update(target=34962, byteStride=12)
        elif i == 0 or (has_lines and i == 2):
            view["target"] = 34963
        views.append(view)
        offset += len(blob) + (-len(blob) % 4)
    # glTF: the bounds of a normalised accessor are the stored integers (viewers scale them)
    qmin = q.min(axis=0).astype(int).tolist() if n else [0] * 3
    qmax = q.max(axis=0).astype(int).tolist() if n else [0] * 3
    accessors = [
        {"bufferView": 0, "componentType": icode, "count": int(tri.size), "type": "SCALAR"},
        {"bufferView": 1, "byteOffset": 0, "componentType": 5122, "normalized": True,
         "count": n, "type": "VEC3", "min": qmin, "max": qmax},
        {"bufferView": 1, "byteOffset": 8, "componentType": 5121, "normalized": True,
         "count": n, "type": "VEC3"},
    ]
    primitives = [{"attributes": {"POSITION": 1, "COLOR_0": 2}, "indices": 0,
                   "material": 0, "mode": 4}]
    materials = [{
        "pbrMetallicRoughness": {"metallicFactor": 0.0, "roughnessFactor": 0.8},
        "doubleSided": True,
    }]
    if has_lines:
        accessors.append({"bufferView": 2, "componentType": icode,
                          "count": int(2 * len(lines)), "type": "SCALAR"})
        primitives.append({"attributes": {"POSITION": 1}, "indices": 3, "material": 1,
                           "mode": 1})
        materials.append({"pbrMetallicRoughness": {
            "baseColorFactor": [*_linear_rgb(line_rgb), 1.0], "metallicFactor": 0.0,
            "roughnessFactor": 1.0}})
    gltf = {
        "asset": {"version": "2.0", "generator": "cabbage"},
        "extensionsUsed": ["KHR_mesh_quantization"],
        "extensionsRequired": ["KHR_mesh_quantization"],
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": "cabbage", "translation": centre.tolist(),
                   "scale": [scale, scale, scale]}],
        "meshes": [{"primitives": primitives}],
        "materials": materials,
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": offset}],
    }
    js = _pad4(json.dumps(gltf, separators=(",", ":")).encode(), b" ")
    binary = b"".join(_pad4(b, b"\0") for b in blobs)
    total = 12 + 8 + len(js) + 8 + len(binary)
    return b"".join([
        struct.pack("<III", 0x46546C67, 2, total),
        struct.pack("<II", len(js), 0x4E4F534A),
        js,
        struct.pack("<II", len(binary), 0x004E4942),
        binary,
    ])


@dataclasses.dataclass(frozen=True)
class Frame:
    """Everything a browser tab shows for one snapshot, ready to assign to scene handles."""

    step: int
    n_vertices: int
    n_faces: int
    n_sources: int  # growth sources, picked ones included
    n_picked: int
    n_boundary: int  # boundary edges
    glb: bytes  # the surface and its boundary (display_glb)
    picked: np.ndarray  # (p, 3) float32 picked sources
    marker_size: float  # world-space point size, about half the mean edge length
    legend: str  # HTML colour bar
    colouring: str
    bbox: np.ndarray  # (2, 3) float64 min and max corner
    twin: np.ndarray | None = None  # half-edge twins of the snapshot's faces (for stats)


_BOUNDARY_RGB = (255, 120, 30)  # a boundary that is a growth source
_BOUNDARY_IDLE_RGB = (150, 150, 150)  # a boundary that is not (sources = picked)
_PICKED_RGB = (230, 20, 60)


def build_frame(snapshot, colouring: str = "growth factor", boundary: bool = True,
                sources_mode: str | None = None, orient: bool = True) -> Frame:
    """Build the display data of a simulation snapshot.

    Parameters
    ----------
    snapshot : cabbage.simulation.Snapshot
        Needs ``V`` (n, 3), ``F`` (m, 3), ``growth`` (n,), ``sources`` (n,) bool, ``picked``
        (n,) bool, ``boundary_edges`` (b, 2) and ``step``.
    colouring : str
        A key of :data:`COLOURINGS`.
    boundary : bool
        Draw the boundary edges.
    sources_mode : str, optional
        The growth-source mode, to colour the boundary (grey when it is not a source);
        default: read from ``snapshot.sources``.
    orient : bool
        Re-wind the faces consistently (:func:`orient_faces`); skip it when the engine's own
        winding is known to be consistent (:func:`winding_needs_fix`), as it keeps it.

    Returns
    -------
    Frame
    """
    V = np.ascontiguousarray(snapshot.V, dtype=np.float64)
    F = np.ascontiguousarray(snapshot.F, dtype=np.int64)
    n = len(V)
    BE = np.asarray(snapshot.boundary_edges, dtype=np.int64).reshape(-1, 2)
    on_boundary = np.zeros(n, dtype=bool)
    on_boundary[BE.ravel()] = True
    values, lo, hi = colour_values(V, F, snapshot.growth, on_boundary, colouring)
    twin = half_edge_twins(F, n) if orient and len(F) else None
    Fo = _orient_faces(F, twin) if twin is not None else F
    bbox = np.stack([V.min(axis=0), V.max(axis=0)]) if n else np.zeros((2, 3))
    if sources_mode is None:
        growing = bool(len(BE)) and bool(np.asarray(snapshot.sources)[BE[0, 0]])
    else:
        growing = sources_mode != "picked"
    glb = display_glb(V, Fo, colour_index(values, lo, hi), colouring,
                      lines=BE if boundary else None,
                      line_rgb=_BOUNDARY_RGB if growing else _BOUNDARY_IDLE_RGB,
                      bbox=bbox if n else None)
    if len(BE):
        mean_edge = float(np.linalg.norm(V[BE[:, 0]] - V[BE[:, 1]], axis=1).mean())
    elif len(F):
        mean_edge = float(np.linalg.norm(V[F[:, 0]] - V[F[:, 1]], axis=1).mean())
    else:
        mean_edge = 1.0
    picked = np.asarray(snapshot.picked, dtype=bool)
    return Frame(
        step=int(snapshot.step),
        n_vertices=n,
        n_faces=len(F),
        n_sources=int(np.count_nonzero(snapshot.sources)),
        n_picked=int(np.count_nonzero(picked)),
        n_boundary=len(BE),
        glb=glb,
        picked=V[picked].astype(np.float32),
        marker_size=0.5 * mean_edge,
        legend=legend_html(colouring, lo, hi),
        colouring=colouring,
        bbox=bbox,
        twin=twin if orient else None,
    )


_EMPTY_POINTS = np.zeros((1, 3), dtype=np.float32)

#: A page script for tests and benchmarks (``page.add_init_script``): records in
#: ``window.__renders``, per WebGL render of the viewer (a ``clear`` starts one), the time
#: (``performance.now()``, ms) and the largest index count drawn in the render before it --
#: the surface's triangles; viser's background plane draws :data:`BACKGROUND_INDICES`.
RENDER_PROBE_JS = """(() => {
    window.__renders = [];
    let largest = 0;
    for (const C of [WebGLRenderingContext, WebGL2RenderingContext]) {
        const clear = C.prototype.clear, draw = C.prototype.drawElements;
        C.prototype.clear = function (mask) {
            window.__renders.push([performance.now(), largest]);
            largest = 0;
            return clear.call(this, mask);
        };
        C.prototype.drawElements = function (mode, count, type, offset) {
            largest = Math.max(largest, count);
            return draw.call(this, mode, count, type, offset);
        };
    }
})();"""
#: Indices viser's background plane draws (two triangles): a render drawing no more drew no
#: surface.
BACKGROUND_INDICES = 6


def configure_scene(scene) -> None:
    """Lights for the mesh, once per server: no shadows or environment map (software WebGL
    takes seconds a frame with them and they add nothing to reading the shape), a fill light
    so that folds facing away from the key light do not turn black."""
    scene.configure_environment_map(None)
    scene.configure_default_lights(enabled=True, cast_shadow=False)
    scene.add_light_ambient("/cabbage/fill", intensity=0.9)


class MeshView:
    """The persistent scene nodes that show the growing mesh, on one server or one tab.

    Parameters
    ----------
    target : viser.ViserServer or viser.ClientHandle
        Whose ``scene`` the nodes are added to and whose ``atomic()`` groups an update.
    """

    def __init__(self, target) -> None:
        self.target = target
        self.show_picked = True
        empty = display_glb(np.eye(3), np.array([[0, 1, 2]]), np.zeros(3, np.uint8),
                            "growth factor")
        scene = target.scene
        self.mesh = scene.add_glb(
            "/cabbage/mesh", empty, visible=False, cast_shadow=False, receive_shadow=False
        )
        self.picked = scene.add_point_cloud(
            "/cabbage/picked",
            _EMPTY_POINTS,
            _PICKED_RGB,
            point_size=0.1,
            point_shape="circle",
            precision="float16",
            visible=False,
        )
        self.frame: Frame | None = None

    def show(self, frame: Frame) -> None:
        """Assign a frame's buffers to the scene nodes, grouped so the tab applies them at once."""
        with self.target.atomic():
            self.mesh.glb_data = frame.glb
            self.mesh.visible = True
            has_p = self.show_picked and len(frame.picked) > 0
            if has_p:
                self.picked.points = frame.picked
                # a few picks stand out as large dots; a picked region as a dense carpet
                factor = 2.5 if len(frame.picked) <= 20 else 1.2
                self.picked.point_size = factor * frame.marker_size
            self.picked.visible = has_p
        self.frame = frame
