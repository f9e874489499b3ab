"""Reading and writing triangle meshes (OBJ, PLY, STL, OFF, GLB) without changing topology.

Reading keeps the vertex order and the face winding as stored (a Möbius band cannot be wound
consistently, and "fixing" it would be wrong).  OBJ and OFF are parsed here, PLY, STL and GLB
through trimesh with processing switched off.  Everything the formats allow loads:

* OBJ: negative (relative) indices, ``v/vt/vn``, ``v//vn`` and ``v/vt`` corners, polygons,
  groups and objects (all flattened into one mesh), line continuations, points and lines
  (ignored), extra vertex columns (colours, ``w``);
* OFF, COFF, NOFF, STOFF ...: comments, polygons, face colours;
* PLY (ASCII or binary) with polygons; STL (ASCII or binary); GLB with several meshes, each
  node's transform applied;
* polygons with more than three corners are triangulated: a quad along its shorter diagonal,
  larger polygons by ear clipping in their best-fit plane.

Then vertices at exactly identical positions are welded into one (keeping the first), which
recovers the shared vertices of an STL file and closes the cracks that exporters leave along
texture and normal seams; :attr:`MeshData.welded` counts them and :attr:`MeshData.notes` says so.
Vertices no face uses are kept (``check_mesh`` notes them).  A mesh that is still not one clean
surface after this is ``check_mesh``'s business, and ``cabbage prepare`` repairs it.

Writing is done here for OBJ, PLY and OFF (full float64 precision; PLY is binary little-endian
and carries the per-vertex growth factor as a ``float growth`` property and the source flag as a
``uchar source`` property) and through trimesh for GLB (vertex colours from the growth factor
when given) and STL.  Every write is atomic: the data goes to a temporary file in the target's
directory, which then replaces the target with ``os.replace``; when anything fails the target
is untouched and the temporary file removed.
"""

from __future__ import annotations

import functools
import math
import numbers
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import BinaryIO

import numpy as np

from cabbage.atomic import atomic_write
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
    welded : int
        Vertices merged into another at an identical position while reading.
    triangulated : int
        Polygons with more than three corners that were split into triangles.
    notes : list of str
        One line per thing the reader did to the file's data (welding, triangulation).
    shell_thickness : float or None
        The ``shell_thickness`` the mesh was grown for (a ``comment shell_thickness T`` line
        of our PLY files), in the mesh's length unit.

    ``V, F = read_mesh(path)`` unpacks the geometry alone.
    """

    V: np.ndarray
    F: np.ndarray
    growth: np.ndarray | None = None
    sources: np.ndarray | None = None
    welded: int = 0
    triangulated: int = 0
    notes: list[str] = field(default_factory=list)
    shell_thickness: float | None = None

    def __iter__(self) -> Iterator[np.ndarray]:
        yield self.V
        yield self.F


def _ext(path: str) -> str:
    return os.path.splitext(path)[1].lower()


def _starts_with(path: str, magic: bytes) -> bool:
    with open(path, "rb") as fh:
        return fh.read(len(magic)) == magic


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    msg = text[0] if text else type(exc).__name__
    return msg if len(msg) <= 160 else msg[:157] + "..."


# --------------------------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------------------------


def read_mesh(path: str | os.PathLike) -> MeshData:
    """Read a triangle mesh, keeping its vertex order and winding as stored.

    Parameters
    ----------
    path : str or path-like
        A ``.obj``, ``.ply``, ``.stl``, ``.off`` or ``.glb`` file (see the module docstring for
        what each may hold).

    Returns
    -------
    MeshData
        ``V`` (n, 3) float64, ``F`` (m, 3) int64, ``growth`` / ``sources`` when the file has
        vertex properties of those names (PLY), and what the reader did (``welded``,
        ``triangulated``, ``notes``).

    Raises
    ------
    MeshError
        Missing, empty, unreadable or unsupported file, or one without triangles.  Whether the
        mesh is a valid surface is ``check_mesh``'s business.
    """
    path = os.fspath(path)
    name = os.path.basename(path) or path
    ext = _ext(path)
    if os.path.isdir(path):  # before the extension: a folder has none, or not a mesh's
        raise MeshError(f"cannot read {os.path.normpath(path)!r}: it is a folder, not a mesh "
                        f"file ({', '.join(READ_FORMATS)})")
    if ext not in READ_FORMATS:
        raise MeshError(
            f"cannot read {name!r}: unsupported format; allowed: {', '.join(READ_FORMATS)}"
        )
    if not os.path.exists(path):
        # the whole path: a relative one (from a scene's folder) says where it was looked for
        raise MeshError(f"cannot read {os.path.normpath(path)!r}: no such file")
    if os.path.getsize(path) == 0:
        raise MeshError(f"cannot read {name!r}: the file is empty")

    growth = sources = None
    triangulated = 0
    try:
        if ext in (".obj", ".off"):
            with open(path, "rb") as fh:
                text = fh.read().decode("utf-8", errors="replace")
            V, polys = _parse_obj(text) if ext == ".obj" else _parse_off(text)
            F, triangulated = _triangulate(V, polys)
        else:
            try:
                V, F, growth, sources, triangulated = _load_with_trimesh(path, ext)
            except Exception as exc:
                mixed = (_read_mixed_binary_ply(path)
                         if ext == ".ply" and "unexpected length" in _first_line(exc) else None)
                if mixed is None:
                    raise
                V, polys, growth, sources = mixed
                F, triangulated = _triangulate(V, polys)
    except MeshError as exc:
        raise MeshError(f"cannot read {name!r}: {exc}") from None
    except UnicodeDecodeError:  # a header or a body that is not what it says
        raise MeshError(f"cannot read {name!r}: it is not a valid {ext[1:].upper()} file (its "
                        "contents do not match its header; truncated or corrupt?)") from None
    except Exception as exc:  # the loaders raise many kinds; all mean "not a mesh we can read"
        detail = _first_line(exc)
        if isinstance(exc, KeyError):  # a header that lacks what its data needs (PLY)
            detail = f"no {detail} where the file needs one"
        if ext == ".ply" and not _starts_with(path, b"ply"):
            detail = "it does not start with a PLY header ('ply', then 'format ...')"
        elif ext == ".ply" and "unexpected length" in detail:
            detail += (" (its data are shorter or longer than its header says, or laid out in "
                       "a way the reader cannot take: save it as ASCII PLY or OBJ)")
        elif isinstance(exc, (IndexError, TypeError, AttributeError)):
            # a reader tripping over what it did not expect: its words mean nothing to a user
            detail = "its contents do not match its format"
        raise MeshError(f"cannot read {name!r}: it is not a valid {ext[1:].upper()} file "
                        f"(truncated or corrupt?): {detail}") from None
    if F.size == 0:
        if ext == ".stl" and _stl_has_data(path):
            raise MeshError(f"cannot read {name!r}: no triangle in it could be read "
                            "(truncated or corrupt?)")
        raise MeshError(f"cannot read {name!r}: it holds no triangles")
    V = np.ascontiguousarray(V, dtype=np.float64).reshape(-1, 3)
    F = np.ascontiguousarray(F, dtype=np.int64).reshape(-1, 3)
    if F.min() < 0 or F.max() >= V.shape[0]:
        bad = int(F.max()) if F.max() >= V.shape[0] else int(F.min())
        obj = ext == ".obj" and bad >= 0
        raise MeshError(
            f"cannot read {name!r}: a face refers to vertex {bad + 1 if obj else bad}"
            f"{' (OBJ counts from 1)' if obj else ''}, but the file has {V.shape[0]} vertices"
        )
    for values, what in ((growth, "growth"), (sources, "source")):
        if values is not None and values.shape[0] != V.shape[0]:
            raise MeshError(
                f"cannot read {name!r}: {values.shape[0]} '{what}' values for "
                f"{V.shape[0]} vertices"
            )

    n_read = V.shape[0]
    V, F, kept = weld_identical(V, F)
    welded = n_read - V.shape[0]
    if growth is not None:
        growth = growth[kept]
    if sources is not None:
        sources = sources[kept]
    notes = []
    if triangulated:
        notes.append(f"triangulated {triangulated} polygons with more than three corners")
    if welded:
        notes.append(
            f"welded {welded} vertices at identical positions (split along texture or "
            "normal seams, or stored per triangle)"
        )
    shell = _ply_shell_thickness(path) if ext == ".ply" else None
    if isinstance(shell, str):
        notes.append(f"ignored the header's shell_thickness {shell!r}: not a positive number")
        shell = None
    return MeshData(V, F, growth, sources, welded=welded, triangulated=triangulated,
                    notes=notes, shell_thickness=shell)


#: struct codes of the PLY scalar types
_PLY_TYPES = {"char": "b", "uchar": "B", "int8": "b", "uint8": "B", "short": "h",
              "ushort": "H", "int16": "h", "uint16": "H", "int": "i", "uint": "I",
              "int32": "i", "uint32": "I", "float": "f", "float32": "f", "double": "d",
              "float64": "d"}


def _read_mixed_binary_ply(path: str):
    """(V, polygons, growth, sources) of a binary PLY whose faces have different numbers of
    corners, which trimesh cannot read (one size per binary face list); None for another
    layout (a list property outside the face element) or a file shorter or longer than its
    header says.  Faces are read record by record: each starts with its corner count."""
    import struct

    with open(path, "rb") as fh:
        data = fh.read()
    end = data.find(b"end_header")
    if end < 0:
        return None
    lines = data[:end].decode("ascii", errors="replace").splitlines()
    body = data.index(b"\n", end) + 1
    fmt = [x.split() for x in lines if x.startswith("format")]
    if not fmt or len(fmt[0]) < 2 or fmt[0][1] not in ("binary_little_endian",
                                                       "binary_big_endian"):
        return None
    order = "<" if fmt[0][1] == "binary_little_endian" else ">"
    elements: list[tuple[str, int, list[list[str]]]] = []
    for line in lines:
        w = line.split()
        if len(w) == 3 and w[0] == "element" and w[2].isdigit():
            elements.append((w[1], int(w[2]), []))
        elif len(w) >= 3 and w[0] == "property" and elements:
            elements[-1][2].append(w[1:])
    offset = body
    V = polys = None
    growth = sources = None
    for name, count, props in elements:
        lists = [p for p in props if p[0] == "list"]
        if any((p[0] == "list" and (len(p) != 4 or p[1] not in _PLY_TYPES
                                    or p[2] not in _PLY_TYPES))
               or (p[0] != "list" and (len(p) != 2 or p[0] not in _PLY_TYPES))
               for p in props):
            return None
        if not lists:  # fixed-size records: read at once
            dtype = np.dtype([(p[1], order + _PLY_TYPES[p[0]]) for p in props])
            if offset + count * dtype.itemsize > len(data):
                return None
            rec = np.frombuffer(data, dtype=dtype, count=count, offset=offset)
            offset += count * dtype.itemsize
            if name == "vertex":
                if not {"x", "y", "z"} <= set(dtype.names):
                    return None
                V = np.column_stack([rec[c].astype(np.float64) for c in "xyz"])
                if "growth" in dtype.names:
                    growth = rec["growth"].astype(np.float64)
                if "source" in dtype.names:
                    sources = rec["source"] != 0
            continue
        if name != "face":
            return None
        # the corner list (others, such as MeshLab's per-corner texcoord, are skipped)
        named = [p for p in lists if p[3] in ("vertex_indices", "vertex_index")]
        corners = named[0] if named else lists[0] if len(lists) == 1 else None
        if corners is None:
            return None
        polys = []
        for _ in range(count):
            for p in props:
                if p[0] != "list":
                    offset += struct.calcsize(order + _PLY_TYPES[p[0]])
                    continue
                c_fmt = order + _PLY_TYPES[p[1]]
                i_fmt = _PLY_TYPES[p[2]]
                if offset + struct.calcsize(c_fmt) > len(data):
                    return None
                (k,) = struct.unpack_from(c_fmt, data, offset)
                offset += struct.calcsize(c_fmt)
                size = k * struct.calcsize(order + i_fmt)
                if offset + size > len(data):
                    return None
                if p is corners:
                    polys.append(list(struct.unpack_from(f"{order}{k}{i_fmt}", data, offset)))
                offset += size
    if V is None or polys is None or offset != len(data):
        return None
    return V, polys, growth, sources


def _ascii_ply_shortfall(path: str) -> str | None:
    """Why an ASCII PLY is truncated (a clause: how many elements its header promises and how
    many its body holds), or None when it is not an ASCII PLY or holds all it promises.

    The body is read as a stream of numbers, record by record as the header lays them out (a
    list property's first number is its length), so a record cut short counts as missing.
    Only the header is read from a binary PLY (whose length trimesh checks itself).
    """
    with open(path, "rb") as fh:
        head = fh.read(65536)
        end = head.find(b"end_header")
        if not head.startswith(b"ply") or end < 0:
            return None
        lines = head[:end].decode("ascii", errors="replace").splitlines()
        if not any(line.split()[:2] == ["format", "ascii"] for line in lines):
            return None  # binary: trimesh checks its length itself
        data = head + fh.read()
    elements: list[tuple[str, int, list[bool]]] = []  # name, count, which properties are lists
    for line in lines:
        w = line.split()
        if len(w) == 3 and w[0] == "element" and w[2].isdigit():
            elements.append((w[1], int(w[2]), []))
        elif len(w) >= 3 and w[0] == "property" and elements:
            elements[-1][2].append(w[1] == "list")
    newline = data.find(b"\n", end)
    tokens = data[newline + 1:].split() if newline >= 0 else []
    at = 0
    for index, (element, count, props) in enumerate(elements):
        found, at = _ascii_ply_records(tokens, at, count, props)
        if found < 0:
            return None  # a list length that is not a number: corrupt, not truncated
        if found < count:
            later = [f"{c} {e}" for e, c, _ in elements[index + 1:] if c]
            rest = f" (before the {' and '.join(later)} elements)" if later else ""
            return (f"the file is truncated: its header promises {count} {element} elements, "
                    f"the file ends after {found}{rest}")
    return None


def _ascii_ply_records(tokens: list[bytes], at: int, count: int,
                       props: list[bool]) -> tuple[int, int]:
    """How many of the ``count`` records of a PLY element (``props``: which properties are
    lists) the ASCII ``tokens`` hold from ``tokens[at]`` on, and the token after them; -1
    records when a list length is not a whole number."""
    if not any(props):  # records of one size
        size = len(props)
        found = count if size == 0 else min(count, (len(tokens) - at) // size)
        return found, at + found * size
    if props == [True] and at < len(tokens):  # faces alone, usually all of one size: at once
        head = tokens[at]
        step = 1 + (int(head) if head.isdigit() else -1)
        stop = at + count * step
        if step > 0 and stop <= len(tokens) and all(t == head for t in tokens[at:stop:step]):
            return count, stop
    found = 0
    while found < count:
        for is_list in props:
            if at >= len(tokens):
                return found, at
            if is_list:
                try:
                    length = int(tokens[at])
                except ValueError:
                    return -1, at
                at += 1 + max(length, 0)
            else:
                at += 1
        if at > len(tokens):  # the file ends inside this record
            return found, len(tokens)
        found += 1
    return found, at


def _stl_has_data(path: str) -> bool:
    """Whether an STL that gave no triangle has some: an ASCII one with a facet, a binary one
    with bytes past its 84-byte header (an empty STL of either kind has none)."""
    with open(path, "rb") as fh:
        head = fh.read(4096)
    if head.lstrip().lower().startswith(b"solid"):
        with open(path, "rb") as fh:
            return b"facet" in fh.read().lower()
    return os.path.getsize(path) > 84


def _load_with_trimesh(path: str, ext: str):
    """(V, F, growth, sources, polygons triangulated) of a PLY, STL or GLB file through trimesh
    (no processing; a PLY's polygons are triangulated by :func:`_triangulate`)."""
    import trimesh

    # trimesh reads an ASCII PLY cut short without a word (it drops the element cut short, or
    # keeps a last face of fewer corners than its count says): say so first
    short = _ascii_ply_shortfall(path) if ext == ".ply" else None
    if short is not None:
        raise MeshError(short)
    loaded = trimesh.load(path, file_type=ext[1:], process=False)
    if isinstance(loaded, trimesh.Scene):
        V, F = _flatten_scene(loaded)
        metadata = {}
    elif isinstance(loaded, trimesh.Trimesh):
        V = np.asarray(loaded.vertices, dtype=np.float64)
        F = np.asarray(loaded.faces, dtype=np.int64)
        metadata = loaded.metadata
    else:
        raise MeshError("it holds no triangle mesh")
    growth = sources = None
    raw = metadata.get("_ply_raw") if ext == ".ply" else None
    triangulated = 0
    polys = _ply_polygons(raw) if raw is not None else None
    if polys is not None:  # polygons: triangulated as OBJ and OFF are (trimesh fans them)
        F, triangulated = _triangulate(V, polys)
    if raw is not None and "vertex" in raw:
        data = raw["vertex"]["data"]  # a record array (binary) or a dict of columns (ASCII)
        names = tuple(data.keys()) if isinstance(data, dict) else (data.dtype.names or ())
        if "growth" in names:
            growth = np.ascontiguousarray(data["growth"], dtype=np.float64).reshape(-1)
        if "source" in names:
            sources = np.ascontiguousarray(data["source"]).reshape(-1) != 0
    return V, F.reshape(-1, 3), growth, sources, triangulated


def _ply_polygons(raw: dict) -> list[list[int]] | np.ndarray | None:
    """A PLY's faces as polygons, when some have more than three corners (else None, and
    also when trimesh's raw record has a layout this does not know)."""
    face = raw.get("face") if isinstance(raw, dict) else None
    data = face.get("data") if isinstance(face, dict) else None
    if data is None:
        return None
    col = None
    for key in ("vertex_indices", "vertex_index"):
        try:
            col = data[key]
            break
        except (KeyError, ValueError, IndexError):
            continue
    if col is None:
        return None
    if isinstance(col, np.ndarray) and col.dtype.names and len(col.dtype.names) == 2:
        counts = np.asarray(col[col.dtype.names[0]]).reshape(-1)  # binary: (count, indices)
        idx = np.asarray(col[col.dtype.names[1]])
        if idx.ndim != 2 or not (counts == idx.shape[1]).all():
            return None
        col = idx
    if isinstance(col, np.ndarray) and col.dtype != object:
        if col.ndim != 2 or col.shape[1] <= 3:
            return None
        return col.astype(np.int64)  # every face of one size (quads: triangulated at once)
    polys = [np.asarray(p, dtype=np.int64).reshape(-1).tolist() for p in col]
    return polys if any(len(p) > 3 for p in polys) else None


def _ply_shell_thickness(path: str) -> float | str | None:
    """The value of a ``comment shell_thickness T`` line in a PLY header, if any; its text
    when it is not a positive number."""
    with open(path, "rb") as fh:
        head = fh.read(4096)
    for line in head.split(b"end_header", 1)[0].splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] == b"comment" and parts[1] == b"shell_thickness":
            text = parts[2].decode("utf-8", errors="replace")
            try:
                value = float(parts[2])
            except ValueError:
                return text
            return value if math.isfinite(value) and value > 0 else text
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
        F = np.asarray(geometry.faces, dtype=np.int64)
        if np.linalg.det(T[:3, :3]) < 0:  # a mirroring node turns the faces inside out
            F = F[:, ::-1]  # (glTF: the winding is then reversed)
        Fs.append(F + offset)
        offset += V.shape[0]
    if not Vs:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    return np.concatenate(Vs), np.concatenate(Fs)


def _logical_lines(text: str) -> Iterator[tuple[int, list[str]]]:
    """(line number, tokens) of each non-empty line, comments cut and ``\\`` continuations
    joined."""
    pending: list[str] = []
    start = 0
    for number, line in enumerate(text.splitlines(), 1):
        hash_at = line.find("#")
        if hash_at >= 0:
            line = line[:hash_at]
        line = line.rstrip()
        if not pending:
            start = number
        if line.endswith("\\"):
            pending.append(line[:-1])
            continue
        pending.append(line)
        tokens = " ".join(pending).split()
        pending = []
        if tokens:
            yield start, tokens
    if pending:
        tokens = " ".join(pending).split()
        if tokens:
            yield start, tokens


def _parse_obj(text: str) -> tuple[np.ndarray, list[list[int]]]:
    """Vertex positions and polygons (0-based position indices) of a Wavefront OBJ text.

    A corner ``i``, ``i/t``, ``i//n`` or ``i/t/n`` refers to position ``i``: 1-based, or, when
    negative, counted back from the last position defined so far.  Texture and normal indices,
    groups, objects, materials, smoothing groups, points and lines are read past.
    """
    coords: list[list[str]] = []
    polys: list[list[int]] = []
    for number, tokens in _logical_lines(text):
        key = tokens[0]
        if key == "v":
            if len(tokens) < 4:
                raise MeshError(f"line {number}: a vertex needs three coordinates")
            coords.append(tokens[1:4])
        elif key == "f" or key == "fo":
            n = len(coords)
            poly = []
            for corner in tokens[1:]:
                head = corner.split("/", 1)[0]
                try:
                    i = int(head)
                except ValueError:
                    raise MeshError(f"line {number}: face corner {corner!r} is not an "
                                    "index") from None
                if i == 0:
                    raise MeshError(f"line {number}: face index 0 (OBJ indices start at 1)")
                j = i - 1 if i > 0 else n + i
                if not 0 <= j < n and i < 0:
                    raise MeshError(f"line {number}: relative index {i} reaches before the "
                                    "first vertex")
                poly.append(j)
            if len(poly) >= 3:
                polys.append(poly)
    try:
        V = np.array(coords, dtype=np.float64).reshape(-1, 3)
    except ValueError:
        bad = next(c for c in coords if not all(_is_number(x) for x in c))
        raise MeshError(f"vertex coordinates {' '.join(bad)!r} are not numbers") from None
    return V, polys


def _is_number(x: str) -> bool:
    try:
        float(x)
    except ValueError:
        return False
    return True


def _parse_off(text: str) -> tuple[np.ndarray, list[list[int]]]:
    """Vertex positions and polygons of an OFF text (OFF, COFF, NOFF, STOFF, 4OFF ...)."""
    tokens_by_line = list(_logical_lines(text))
    if not tokens_by_line:
        raise MeshError("no OFF header")
    _, first = tokens_by_line[0]
    head = first[0]
    if not head.endswith("OFF"):
        text = head.isprintable() and "\ufffd" not in head  # not undecodable bytes
        raise MeshError(f"not an OFF file (it starts with {head[:24]!r})" if text
                        else "not an OFF file (it starts with bytes that are not text)")
    if "BINARY" in (t.upper() for t in first[1:]):
        raise MeshError("binary OFF is not supported; save it as ASCII OFF, PLY or OBJ")
    dims = 4 if "4" in head[:-3] else 3
    rest = first[1:]
    lines = [t for _, t in tokens_by_line[1:]]
    if not rest:
        if not lines:
            raise MeshError("no vertex and face counts after the header")
        rest = lines.pop(0)
    try:
        nv, nf = int(rest[0]), int(rest[1])
    except (ValueError, IndexError):
        raise MeshError("the counts line must read 'vertices faces edges'") from None
    if nv < 0 or nf < 0:
        raise MeshError("negative vertex or face count")
    if len(lines) < nv + nf:
        raise MeshError(f"the header promises {nv} vertices and {nf} faces, the file has "
                        f"{len(lines)} lines of them")
    try:
        V = np.array([t[:dims] for t in lines[:nv]], dtype=np.float64).reshape(-1, dims)[:, :3]
    except ValueError:
        raise MeshError("a vertex line does not hold numbers") from None
    polys = []
    for t in lines[nv: nv + nf]:
        try:
            k = int(t[0])
            poly = [int(x) for x in t[1: 1 + k]]
        except ValueError:
            raise MeshError(f"face line {' '.join(t)!r} does not hold indices") from None
        if len(poly) != k:
            raise MeshError(f"face line {' '.join(t)!r} has fewer than {k} indices")
        if k >= 3:
            polys.append(poly)
    return V, polys


def _triangulate(V: np.ndarray, polys: list[list[int]] | np.ndarray) -> tuple[np.ndarray, int]:
    """Triangles of ``polys``, and how many polygons had more than three corners.

    Triangles pass as they are; a quad splits along its shorter diagonal; a larger polygon is
    ear-clipped in the plane of its Newell normal (every polygon of k corners gives k - 2
    triangles; indices must be valid for ``V``).
    """
    if isinstance(polys, np.ndarray) and polys.ndim == 2 and polys.shape[1] == 4:
        return _split_quads(V, polys), polys.shape[0]
    if isinstance(polys, np.ndarray):
        polys = polys.tolist()
    tris = [p for p in polys if len(p) == 3]
    more = [p for p in polys if len(p) > 3]
    if not more:
        return np.array(tris, dtype=np.int64).reshape(-1, 3), 0
    n = V.shape[0]
    out = list(tris)
    for p in more:
        if min(p) < 0 or max(p) >= n:
            raise MeshError(f"a face refers to vertex {max(p) if max(p) >= n else min(p)}, but "
                            f"the file has {n} vertices")
        if len(p) == 4:
            a, b, c, d = p
            if np.sum((V[a] - V[c]) ** 2) <= np.sum((V[b] - V[d]) ** 2):
                out += [[a, b, c], [a, c, d]]
            else:
                out += [[a, b, d], [b, c, d]]
        else:
            out += _ear_clip(V, p)
    return np.array(out, dtype=np.int64).reshape(-1, 3), len(more)


def _split_quads(V: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Quads ``Q`` (k, 4) split along their shorter diagonals, as :func:`_triangulate` does one
    at a time (two triangles per quad, in order)."""
    Q = np.asarray(Q, dtype=np.int64)
    if Q.size and (Q.min() < 0 or Q.max() >= V.shape[0]):
        bad = int(Q.max()) if Q.max() >= V.shape[0] else int(Q.min())
        raise MeshError(f"a face refers to vertex {bad}, but the file has {V.shape[0]} "
                        "vertices")
    a, b, c, d = Q.T
    ac = ((V[a] - V[c]) ** 2).sum(axis=1) <= ((V[b] - V[d]) ** 2).sum(axis=1)
    T = np.empty((Q.shape[0], 2, 3), dtype=np.int64)
    T[ac, 0], T[ac, 1] = np.c_[a, b, c][ac], np.c_[a, c, d][ac]
    T[~ac, 0], T[~ac, 1] = np.c_[a, b, d][~ac], np.c_[b, c, d][~ac]
    return T.reshape(-1, 3)


def _ear_clip(V: np.ndarray, poly: list[int]) -> list[list[int]]:
    """Ear clipping of one polygon projected onto the plane of its Newell normal."""
    P = V[poly]
    normal = np.cross(P, np.roll(P, -1, axis=0)).sum(axis=0)
    if not np.linalg.norm(normal) > 0:
        return [[poly[0], poly[i], poly[i + 1]] for i in range(1, len(poly) - 1)]
    normal /= np.linalg.norm(normal)
    u = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(normal, u)
    xy = np.stack([P @ u, P @ w], axis=1)
    idx = list(range(len(poly)))
    out = []

    def cross2(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    guard = 0
    while len(idx) > 3 and guard < 10 * len(poly) ** 2:
        guard += 1
        m = len(idx)
        for k in range(m):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % m]
            if cross2(xy[i0], xy[i1], xy[i2]) <= 0:
                continue  # reflex (or flat) corner: not an ear
            inside = False
            for j in idx:
                if j in (i0, i1, i2):
                    continue
                if (cross2(xy[i0], xy[i1], xy[j]) >= 0 and cross2(xy[i1], xy[i2], xy[j]) >= 0
                        and cross2(xy[i2], xy[i0], xy[j]) >= 0):
                    inside = True
                    break
            if not inside:
                out.append([poly[i0], poly[i1], poly[i2]])
                idx.pop(k)
                break
        else:  # no ear found (self-overlapping polygon): fan the rest
            break
    out += [[poly[idx[0]], poly[idx[i]], poly[idx[i + 1]]] for i in range(1, len(idx) - 1)]
    return out


def weld_identical(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge vertices with exactly equal coordinates, keeping first-occurrence order.

    Returns
    -------
    V2 : (k, 3) float64
        One vertex per distinct position, in the order of first appearance.
    F2 : (m, 3) int64
        ``F`` re-indexed into ``V2``.
    kept : (k,) int64
        The original index of each vertex of ``V2`` (to carry per-vertex data along); ``n - k``
        vertices were welded.
    """
    V = np.asarray(V, dtype=np.float64)
    if V.shape[0] == 0:
        return V.reshape(0, 3), np.asarray(F, dtype=np.int64), np.zeros(0, dtype=np.int64)
    _, first, inverse = np.unique(V, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    order = np.argsort(first, kind="stable")  # unique rows in order of first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    kept = first[order].astype(np.int64)
    return V[kept], rank[inverse][np.asarray(F, dtype=np.int64)].astype(np.int64), kept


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
    from cabbage import __version__

    header = [
        "ply",
        "format binary_little_endian 1.0",
        f"comment written by cabbage {__version__}",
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


class SinglePrecisionError(MeshError):
    """A ``.glb`` or ``.stl`` refused because its 32-bit coordinates cannot hold the mesh."""


#: Formats that store coordinates as 32-bit floats.
SINGLE_PRECISION_FORMATS: tuple[str, ...] = (".glb", ".stl")
#: The most a 32-bit copy may move a vertex, as a fraction of the mesh's median edge.
_SINGLE_TOL = 0.01


def single_precision_problem(V: np.ndarray, F: np.ndarray, ext: str,
                             advice: str = "write .ply or .obj") -> str | None:
    """Why the mesh cannot be stored with 32-bit coordinates (a clause), or None when it can.

    A 32-bit float keeps about 7 significant digits: a leaf 1.4 units across placed 1e5 from
    the origin would have its vertices moved by up to 0.004, a tenth of its edges, and faces
    folded or collapsed.  Refused when a vertex would move by more than ``_SINGLE_TOL`` of the
    median edge (a sliver far shorter than the others is lost to 32 bits anywhere, as in any
    tool, and does not count).  ``advice``: what to do instead, for the message.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if not V.size or not F.size:
        return None
    err = float(np.abs(V.astype(np.float32).astype(np.float64) - V).max())
    if err == 0.0:
        return None
    lengths = np.linalg.norm(V[F] - V[np.roll(F, -1, axis=1)], axis=2).ravel()
    lengths = lengths[lengths > 0.0]
    if not lengths.size:
        return None
    typical = float(np.median(lengths))
    if err <= _SINGLE_TOL * typical:
        return None
    reach = float(np.abs(V).max())
    extent = float(np.ptp(V, axis=0).max())
    far = reach > 100.0 * extent
    return (f"{ext} stores coordinates in 32 bits, which would move vertices by up to "
            f"{err:.2g} ({err / typical:.2g} of the median edge) at coordinates up to "
            f"{reach:.3g}{' for a mesh ' + format(extent, '.3g') + ' across' if far else ''}; "
            f"{advice}" + (", or move the mesh nearer the origin" if far else ""))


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
        Growth factor per vertex, finite and in [0, 1]: a ``float growth`` vertex property in
        PLY, vertex colours in GLB; OBJ, OFF and STL cannot hold it and ignore it.
    sources : (n,) bool or None
        Growth-source flag per vertex: a ``uchar source`` vertex property in PLY; ignored by
        the other formats.
    shell_thickness : float or None
        The shell thickness the mesh was grown for, a positive finite length: a
        ``comment shell_thickness T`` header line in PLY (``cabbage cad`` uses it when no
        ``--thickness`` is given); ignored by the other formats.

    Raises
    ------
    MeshError
        Unsupported extension, missing directory, arrays of the wrong shape, non-finite
        positions, growth values that are not finite numbers in [0, 1] (one per vertex), a
        ``shell_thickness`` that is not a positive finite number, a ``.glb`` or ``.stl``
        whose 32-bit coordinates would move vertices by more than a hundredth of the median
        edge (a mesh far from the origin: a :class:`SinglePrecisionError`), or a failed write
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
    bad = int(np.count_nonzero(~np.isfinite(V).all(axis=1)))
    if bad:
        raise MeshError(f"cannot write {name!r}: {bad} vertices have NaN or infinite "
                        "coordinates")
    if ext in SINGLE_PRECISION_FORMATS:
        problem = single_precision_problem(V, F, ext)
        if problem:
            raise SinglePrecisionError(f"cannot write {name!r}: {problem}")
    if growth is not None:
        growth = _checked_growth(growth, n, name)
    if shell_thickness is not None:
        shell_thickness = _checked_shell_thickness(shell_thickness, name)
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


#: What ``write_mesh`` accepts as growth factors, for its messages.
_GROWTH_RULE = "growth must be finite numbers in [0, 1], one per vertex"


def _checked_growth(growth: object, n: int, name: str) -> np.ndarray:
    """``growth`` as (n,) float64 in [0, 1]; a :class:`MeshError` naming the problem else."""
    try:
        values = np.asarray(growth, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        got = repr(growth)
        got = got if len(got) <= 40 else got[:37] + "..."
        raise MeshError(f"cannot write {name!r}: {_GROWTH_RULE}; got {got}") from None
    if values.shape[0] != n:
        raise MeshError(f"cannot write {name!r}: {values.shape[0]} growth values for {n} "
                        f"vertices; {_GROWTH_RULE}")
    bad = ~np.isfinite(values) | (values < 0.0) | (values > 1.0)
    if bad.any():
        i = int(np.argmax(bad))
        raise MeshError(f"cannot write {name!r}: {_GROWTH_RULE}; vertex {i} has "
                        f"{float(values[i])!r} ({int(bad.sum())} such values)")
    return values


def _checked_shell_thickness(value: object, name: str) -> float:
    """``value`` as a positive finite float; a :class:`MeshError` naming the problem else."""
    if (isinstance(value, bool) or not isinstance(value, numbers.Real)
            or not math.isfinite(float(value)) or not float(value) > 0.0):
        raise MeshError(f"cannot write {name!r}: shell_thickness must be a positive finite "
                        f"number or None, got {value!r}")
    return float(value)


def _atomic_write(path: str, fill: Callable[[BinaryIO], None]) -> None:
    """Run ``fill`` on a temporary file beside ``path``, then move it over ``path``."""
    atomic_write(path, fill)
