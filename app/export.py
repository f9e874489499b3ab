"""Files the panel's download buttons produce from a snapshot.

* PLY (binary, little endian): positions as doubles plus per-vertex ``growth`` (float),
  ``source`` and ``picked`` (0/1 bytes) and the persistent vertex ``id`` (int);
* OBJ: positions and 1-based faces, nothing else;
* GLB: the mesh as the browser shows it (vertex colours of the chosen colouring, normals);
* PNG: a screenshot image array encoded with Pillow;
* 3DM: the CAD stage's closed NURBS solid (:mod:`cabbage.cad`), built in a worker process.
"""

from __future__ import annotations

import io
from typing import Any

import numpy as np
from cabbage.app.view import (
    COLOURINGS,
    apply_colormap,
    colour_values,
    display_mesh,
    encode_glb,
    srgb_to_linear,
)

from cabbage.errors import MeshError
from cabbage.mesh.io import single_precision_problem

__all__ = ["cad_3dm_bytes", "cad_worker_pool", "default_thickness", "glb_bytes", "obj_bytes",
           "ply_bytes", "png_bytes"]

#: Default CAD thickness as a fraction of the mean edge length of the mesh (grown forms take
#: 0.1-0.2 of it: docs/cad.md).
THICKNESS_PER_EDGE = 0.1


def ply_bytes(snapshot, shell_thickness: float | None = None) -> bytes:
    """A binary PLY of the snapshot with its growth factors, sources, picks and vertex ids.

    Parameters
    ----------
    snapshot : cabbage.simulation.Snapshot
    shell_thickness : float, optional
        Recorded as a ``comment shell_thickness T`` line (``cabbage cad`` reads it).

    Returns
    -------
    bytes
        ``element vertex`` with ``double x, y, z``, ``float growth``, ``uchar source``,
        ``uchar picked``, ``int id``; ``element face`` with ``list uchar int vertex_indices``.
    """
    V = np.asarray(snapshot.V, dtype=np.float64)
    F = np.asarray(snapshot.F, dtype=np.int64)
    n, m = len(V), len(F)
    vdt = np.dtype(
        [("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("growth", "<f4"),
         ("source", "u1"), ("picked", "u1"), ("id", "<i4")]
    )
    verts = np.empty(n, dtype=vdt)
    verts["x"], verts["y"], verts["z"] = V[:, 0], V[:, 1], V[:, 2]
    verts["growth"] = snapshot.growth
    verts["source"] = np.asarray(snapshot.sources, dtype=bool)
    verts["picked"] = np.asarray(snapshot.picked, dtype=bool)
    verts["id"] = snapshot.ids
    fdt = np.dtype([("count", "u1"), ("idx", "<i4", (3,))])
    faces = np.empty(m, dtype=fdt)
    faces["count"] = 3
    faces["idx"] = F
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"comment cabbage differential growth, step {int(snapshot.step)}\n"
        + (f"comment shell_thickness {float(shell_thickness)!r}\n" if shell_thickness else "")
        + f"element vertex {n}\n"
        "property double x\nproperty double y\nproperty double z\n"
        "property float growth\nproperty uchar source\nproperty uchar picked\nproperty int id\n"
        f"element face {m}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    return header.encode("ascii") + verts.tobytes() + faces.tobytes()


def obj_bytes(snapshot) -> bytes:
    """A Wavefront OBJ of the snapshot (``v x y z`` lines, 1-based ``f a b c`` lines)."""
    buf = io.StringIO()
    buf.write(f"# cabbage differential growth, step {int(snapshot.step)}\n")
    np.savetxt(buf, np.asarray(snapshot.V, dtype=np.float64), fmt="v %.17g %.17g %.17g")
    np.savetxt(buf, np.asarray(snapshot.F, dtype=np.int64) + 1, fmt="f %d %d %d")
    return buf.getvalue().encode("ascii")


def glb_bytes(snapshot, colouring: str = "growth factor") -> bytes:
    """A GLB of the snapshot coloured like the browser's view (``colouring``: see COLOURINGS).

    Raises MeshError when its 32-bit coordinates cannot hold the shape (a mesh far from the
    origin; see :func:`cabbage.mesh.io.single_precision_problem`).
    """
    V = np.asarray(snapshot.V, dtype=np.float64)
    problem = single_precision_problem(V, snapshot.F, ".glb")
    if problem:
        raise MeshError(problem)
    boundary = np.zeros(len(V), dtype=bool)
    boundary[np.asarray(snapshot.boundary_edges, dtype=np.int64).ravel()] = True
    values, lo, hi = colour_values(V, snapshot.F, snapshot.growth, boundary, colouring)
    rgba = srgb_to_linear(apply_colormap(values, lo, hi, COLOURINGS[colouring].anchors))
    Fo, N = display_mesh(V, snapshot.F)
    return encode_glb(V, Fo, rgba, N)


def png_bytes(image: np.ndarray) -> bytes:
    """Encode an (h, w, 3) or (h, w, 4) uint8 image as PNG."""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def default_thickness(snapshot) -> float:
    """The CAD thickness used when none is set: 0.3 of the mean edge length (input units)."""
    V, F = np.asarray(snapshot.V), np.asarray(snapshot.F)
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    return THICKNESS_PER_EDGE * float(np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1).mean())


#: How often (seconds) a CAD worker looks whether the app that started it is still there.
PARENT_POLL = 0.5


def _exit_with_parent(parent: int) -> None:
    """In a CAD worker: end this process once ``parent`` (the app) is gone.

    A worker blocks on its pool's queue, which it holds both ends of, so the app's death (even
    by SIGKILL, which runs no cleanup) never wakes it; a daemon thread watches the parent id
    instead (an orphan is re-parented).  A conversion under way holds the interpreter in long
    compiled calls; the watch acts between them.
    """
    import os
    import threading
    import time

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL)
        os._exit(1)

    threading.Thread(target=watch, name="cabbage-cad-parent-watch", daemon=True).start()


def cad_worker_pool() -> Any:
    """A one-worker process pool for :func:`cad_3dm_bytes` whose worker ends with the app."""
    import concurrent.futures
    import multiprocessing
    import os

    return concurrent.futures.ProcessPoolExecutor(
        max_workers=1, mp_context=multiprocessing.get_context("spawn"),
        initializer=_exit_with_parent, initargs=(os.getpid(),))


def cad_3dm_bytes(
    V: np.ndarray, F: np.ndarray, thickness: float, shell_thickness: float | None = None
) -> bytes:
    """The closed NURBS solid of a grown surface as a Rhino ``.3dm`` file.

    Parameters
    ----------
    V : (n, 3) float64, F : (m, 3) int64
        The grown open surface.
    thickness : float
        Solid thickness, in the unit of ``V``.
    shell_thickness : float, optional
        The growth's ``Params.shell_thickness``, recorded in the file with the thickness.

    Returns
    -------
    bytes
        The ``.3dm`` file (:func:`cabbage.cad.convert` then :func:`cabbage.cad.write_outputs`).

    Raises
    ------
    MeshError, ParameterError
        What the CAD stage refuses (a closed surface, a thickness it cannot offset safely...).
    """
    import os
    import tempfile

    from cabbage.cad import convert, write_outputs

    result = convert(np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64),
                     float(thickness))
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "solid.3dm")
        write_outputs(result, out_3dm=path, shell_thickness=shell_thickness)
        with open(path, "rb") as fh:
            return fh.read()
