"""Reading and writing triangle meshes (OBJ, PLY, STL, OFF, GLB) without changing topology.

Reading goes through trimesh with processing switched off, so vertices are neither merged nor
reordered and face winding is left as it is (a Möbius band cannot be wound consistently, and
"fixing" it would be wrong).  The exceptions are deliberate:

* STL stores every triangle with its own three corners, so identical corner positions are merged
  (exactly equal coordinates only) to recover the shared vertices;
* a GLB (or an OBJ with several objects) holding several meshes is flattened into one, with each
  node's transform applied; ``check_mesh`` then refuses it if the pieces are not connected.

Writing is done here for OBJ, PLY and OFF (full float64 precision; PLY is binary little-endian
and carries the per-vertex growth factor as a ``float growth`` property and the source flag as a
``uchar source`` property) and through trimesh for GLB (vertex colours from the growth factor
when given) and STL.  Every write is atomic: the data goes to a temporary file in the target's
directory, which then replaces the target with ``os.replace``; when anything fails the target
is untouched and the temporary file removed.
"""

from __future__ import annotations

import functools
import os
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import BinaryIO

import numpy as np

from cabbage.errors import MeshError

#: Extensions ``read_mesh`` accepts.
READ_FORMATS: tuple[str, ...] = (".obj", ".ply", ".stl", ".off", ".glb")
#: Extensions ``write_mesh`` accepts.
WRITE_FORMATS: tuple[str, ...] = (".obj", ".ply", ".glb", ".off", ".stl")


@dataclass
class MeshData:
    """A mesh as read from a file.

    Attributes
    ----------
    V : (n, 3) float64
        Vertex positions.
    F : (m, 3) int64
        Triangles (winding as in the file).
    growth : (n,) float64 or None
        Per-vertex growth factor, when the file carries one (our PLY files do).
    sources : (n,) bool or None
        Per-vertex growth-source flag, when the file carries one.
    shell_thickness : float or None
        The ``shell_thickness`` the mesh was grown for (a ``comment shell_thickness T`` line
        of our PLY files), in the mesh's length unit.

    ``V, F = read_mesh(path)`` unpacks the geometry alone.
    """

    V: np.ndarray
    F: np.ndarray
    growth: np.ndarray | None = None
    sources: np.ndarray | None = None
    shell_thickness: float | None = None

    def __iter__(self) -> Iterator[np.ndarray]:
        yield self.V
        yield self.F


def _ext(path: str) -> str:
    return os.path.splitext(path)[1].lower()


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    msg = text[0] if text else type(exc).__name__
    return msg if len(msg) <= 160 else msg[:157] + "..."


# --------------------------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------------------------


def read_mesh(path: str | os.PathLike) -> MeshData:
    """Read a triangle mesh, keeping its vertices, faces and winding as stored.

    Parameters
    ----------
    path : str or path-like
        A ``.obj``, ``.ply``, ``.stl``, ``.off`` or ``.glb`` file.  Polygons with more than three
        corners are triangulated by the loader.

    Returns
    -------
    MeshData
        ``V`` (n, 3) float64, ``F`` (m, 3) int64, and ``growth`` / ``sources`` when the file
        has vertex properties of those names (PLY).

    Raises
    ------
    MeshError
        Missing, empty, unreadable or unsupported file, or one without triangles.  Whether the
        mesh is a valid surface is ``check_mesh``'s business.
    """
    path = os.fspath(path)
    name = os.path.basename(path) or path
    ext = _ext(path)
    if ext not in READ_FORMATS:
        raise MeshError(
            f"cannot read {name!r}: unsupported format; allowed: {', '.join(READ_FORMATS)}"
        )
    if not os.path.exists(path):
        raise MeshError(f"cannot read {name!r}: no such file")
    if os.path.isdir(path):
        raise MeshError(f"cannot read {name!r}: it is a directory")
    if os.path.getsize(path) == 0:
        raise MeshError(f"cannot read {name!r}: the file is empty")

    import trimesh

    kwargs = {"process": False}
    if ext == ".obj":
        kwargs.update(maintain_order=True, skip_materials=True, group_material=False)
    try:
        loaded = trimesh.load(path, file_type=ext[1:], **kwargs)
    except Exception as exc:  # trimesh raises many kinds; all mean "not a mesh we can read"
        raise MeshError(f"cannot read {name!r}: {_first_line(exc)}") from None

    if isinstance(loaded, trimesh.Scene):
        V, F = _flatten_scene(loaded)
        metadata = {}
    elif isinstance(loaded, trimesh.Trimesh):
        V = np.asarray(loaded.vertices, dtype=np.float64)
        F = np.asarray(loaded.faces, dtype=np.int64)
        metadata = loaded.metadata
    else:
        raise MeshError(f"cannot read {name!r}: it holds no triangle mesh")
    if F.size == 0:
        raise MeshError(f"cannot read {name!r}: it holds no triangles")
    V = np.ascontiguousarray(V, dtype=np.float64).reshape(-1, 3)
    F = np.ascontiguousarray(F, dtype=np.int64).reshape(-1, 3)

    if ext == ".stl":
        V, F = _merge_identical(V, F)

    growth = sources = None
    raw = metadata.get("_ply_raw") if ext == ".ply" else None
    if raw is not None and "vertex" in raw:
        data = raw["vertex"]["data"]
        names = data.dtype.names or ()
        if "growth" in names:
            growth = np.ascontiguousarray(data["growth"], dtype=np.float64).reshape(-1)
        if "source" in names:
            sources = np.ascontiguousarray(data["source"]).reshape(-1) != 0
        for values, what in ((growth, "growth"), (sources, "source")):
            if values is not None and values.shape[0] != V.shape[0]:
                raise MeshError(
                    f"cannot read {name!r}: {values.shape[0]} '{what}' values for "
                    f"{V.shape[0]} vertices"
                )
    shell = _ply_shell_thickness(path) if ext == ".ply" else None
    return MeshData(V, F, growth, sources, shell)


def _ply_shell_thickness(path: str) -> float | None:
    """The value of a ``comment shell_thickness T`` line in a PLY header, if any."""
    import math

    with open(path, "rb") as fh:
        head = fh.read(4096)
    for line in head.split(b"end_header", 1)[0].splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] == b"comment" and parts[1] == b"shell_thickness":
            try:
                value = float(parts[2])
            except ValueError:
                return None
            return value if math.isfinite(value) and value > 0 else None
    return None


def _flatten_scene(scene) -> tuple[np.ndarray, np.ndarray]:
    """All triangle meshes of a scene as one ``(V, F)``, node transforms applied."""
    import trimesh

    Vs, Fs = [], []
    offset = 0
    for node in scene.graph.nodes_geometry:
        transform, geometry_name = scene.graph[node]
        geometry = scene.geometry.get(geometry_name)
        if not isinstance(geometry, trimesh.Trimesh) or len(geometry.faces) == 0:
            continue
        V = np.asarray(geometry.vertices, dtype=np.float64)
        T = np.asarray(transform, dtype=np.float64)
        Vs.append(V @ T[:3, :3].T + T[:3, 3])
        Fs.append(np.asarray(geometry.faces, dtype=np.int64) + offset)
        offset += V.shape[0]
    if not Vs:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return np.concatenate(Vs), np.concatenate(Fs)


def _merge_identical(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices with exactly equal coordinates, keeping first-occurrence order."""
    _, first, inverse = np.unique(V, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    order = np.argsort(first, kind="stable")  # unique rows in order of first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return V[first[order]], rank[inverse][F]


# --------------------------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------------------------


def _write_obj(fh: BinaryIO, V, F, growth, sources) -> None:
    fh.write(f"# cabbage mesh: {V.shape[0]} vertices, {F.shape[0]} faces\n".encode())
    lines = "\n".join(f"v {x!r} {y!r} {z!r}" for x, y, z in V.tolist())
    fh.write(lines.encode() + b"\n")
    fh.write("\n".join(f"f {a} {b} {c}" for a, b, c in (F + 1).tolist()).encode() + b"\n")


def _write_off(fh: BinaryIO, V, F, growth, sources) -> None:
    fh.write(f"OFF\n{V.shape[0]} {F.shape[0]} 0\n".encode())
    fh.write("\n".join(f"{x!r} {y!r} {z!r}" for x, y, z in V.tolist()).encode() + b"\n")
    fh.write("\n".join(f"3 {a} {b} {c}" for a, b, c in F.tolist()).encode() + b"\n")


def _write_ply(fh: BinaryIO, V, F, growth, sources, shell_thickness=None) -> None:
    fields = [("x", "<f8"), ("y", "<f8"), ("z", "<f8")]
    header = [
        "ply",
        "format binary_little_endian 1.0",
        "comment written by cabbage",
    ]
    if shell_thickness is not None:
        header.append(f"comment shell_thickness {float(shell_thickness)!r}")
    header += [
        f"element vertex {V.shape[0]}",
        "property double x",
        "property double y",
        "property double z",
    ]
    if growth is not None:
        fields.append(("growth", "<f4"))
        header.append("property float growth")
    if sources is not None:
        fields.append(("source", "u1"))
        header.append("property uchar source")
    header += [f"element face {F.shape[0]}", "property list uchar int vertex_indices"]
    header.append("end_header")
    vdata = np.zeros(V.shape[0], dtype=fields)
    vdata["x"], vdata["y"], vdata["z"] = V[:, 0], V[:, 1], V[:, 2]
    if growth is not None:
        vdata["growth"] = growth
    if sources is not None:
        vdata["source"] = sources.astype(np.uint8)
    fdata = np.zeros(F.shape[0], dtype=[("count", "u1"), ("index", "<i4", (3,))])
    fdata["count"] = 3
    fdata["index"] = F
    fh.write(("\n".join(header) + "\n").encode("ascii"))
    fh.write(vdata.tobytes())
    fh.write(fdata.tobytes())


# Anchor colours of a perceptually ordered dark-blue -> teal -> yellow ramp, sRGB 0-255.
_RAMP = np.array(
    [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], dtype=float
)


def growth_colours(growth: np.ndarray) -> np.ndarray:
    """(n, 4) uint8 RGBA colours for growth factors in [0, 1] (clipped), low dark, high yellow."""
    g = np.clip(np.asarray(growth, dtype=np.float64), 0.0, 1.0) * (len(_RAMP) - 1)
    i = np.minimum(g.astype(np.int64), len(_RAMP) - 2)
    t = (g - i)[:, None]
    rgb = (1 - t) * _RAMP[i] + t * _RAMP[i + 1]
    out = np.full((g.shape[0], 4), 255, dtype=np.uint8)
    out[:, :3] = np.round(rgb).astype(np.uint8)
    return out


def _trimesh_export(file_type: str) -> Callable:
    def write(fh: BinaryIO, V, F, growth, sources) -> None:
        import trimesh

        colours = None if growth is None else growth_colours(growth)
        mesh = trimesh.Trimesh(V, F, vertex_colors=colours, process=False, validate=False)
        fh.write(mesh.export(file_type=file_type))

    return write


_WRITERS: dict[str, Callable] = {
    ".obj": _write_obj,
    ".ply": _write_ply,
    ".off": _write_off,
    ".glb": _trimesh_export("glb"),
    ".stl": _trimesh_export("stl"),
}


def write_mesh(
    path: str | os.PathLike,
    V: np.ndarray,
    F: np.ndarray,
    growth: np.ndarray | None = None,
    sources: np.ndarray | None = None,
    shell_thickness: float | None = None,
) -> None:
    """Write a triangle mesh atomically; the format follows the extension.

    Parameters
    ----------
    path : str or path-like
        ``.obj``, ``.ply``, ``.glb``, ``.off`` or ``.stl``.  Its directory must exist.
    V : (n, 3) float
        Vertex positions.
    F : (m, 3) int
        Triangles, indices ``0..n-1``, written in the given order and winding.
    growth : (n,) float or None
        Growth factor per vertex: a ``float growth`` vertex property in PLY, vertex colours in
        GLB; OBJ, OFF and STL cannot hold it and ignore it.
    sources : (n,) bool or None
        Growth-source flag per vertex: a ``uchar source`` vertex property in PLY; ignored by
        the other formats.
    shell_thickness : float or None
        The shell thickness the mesh was grown for: a ``comment shell_thickness T`` header
        line in PLY (``cabbage cad`` uses it when no ``--thickness`` is given); ignored by the
        other formats.

    Raises
    ------
    MeshError
        Unsupported extension, missing directory, arrays of the wrong shape, or a failed write
        (the existing file, if any, is then left as it was).
    """
    path = os.fspath(path)
    name = os.path.basename(path) or path
    ext = _ext(path)
    if ext not in _WRITERS:
        raise MeshError(
            f"cannot write {name!r}: unsupported format; allowed: {', '.join(WRITE_FORMATS)}"
        )
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3:
        raise MeshError(
            f"cannot write {name!r}: need V (n, 3) and F (m, 3), got {V.shape} and {F.shape}"
        )
    n = V.shape[0]
    if F.size and (F.min() < 0 or F.max() >= n):
        raise MeshError(f"cannot write {name!r}: face indices must be in 0..{n - 1}")
    if growth is not None:
        growth = np.asarray(growth, dtype=np.float64).reshape(-1)
        if growth.shape[0] != n:
            raise MeshError(f"cannot write {name!r}: {growth.shape[0]} growth values for {n}")
    if sources is not None:
        sources = np.asarray(sources).reshape(-1).astype(bool)
        if sources.shape[0] != n:
            raise MeshError(f"cannot write {name!r}: {sources.shape[0]} source flags for {n}")
    directory = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(directory):
        raise MeshError(f"cannot write {name!r}: directory {directory!r} does not exist")
    writer = _WRITERS[ext]
    if ext == ".ply" and shell_thickness is not None:
        writer = functools.partial(_write_ply, shell_thickness=shell_thickness)
    try:
        _atomic_write(path, lambda fh: writer(fh, V, F, growth, sources))
    except OSError as exc:
        raise MeshError(f"cannot write {name!r}: {exc.strerror or _first_line(exc)}") from None


def _atomic_write(path: str, fill: Callable[[BinaryIO], None]) -> None:
    """Run ``fill`` on a temporary file beside ``path``, then move it over ``path``."""
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(
        dir=directory, prefix="." + os.path.basename(path) + ".", suffix=".tmp"
    )
    try:
        with os.fdopen(fd, "wb") as fh:
            fill(fh)
            fh.flush()
            os.fsync(fh.fileno())
        # mkstemp makes the file private; give it the old file's mode, or rw-r--r--
        mode = os.stat(path).st_mode & 0o777 if os.path.exists(path) else 0o644
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
