"""Meshes as other tools and scanners write them, made here (nothing is downloaded).

* :func:`write_exported_obj`: a wavy quad sheet written the way DCC exporters do: two objects
  (``o`` / ``g``), each with its own vertex block and faces that use negative (relative)
  indices, ``v/vt/vn`` corners, quads and one hexagon, ``s``/``usemtl``/``mtllib`` lines,
  vertices repeated at identical positions along the seam between the objects (as exporters
  split a mesh at texture seams), unreferenced vertices, a point and a line element.
* :func:`scan_like`: a noisy range-scan sheet with holes, bowtie vertices, small floating
  pieces, duplicate and degenerate faces, a non-manifold "fin" edge and unreferenced vertices.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def wavy_grid(nx: int, ny: int, seed: int = 0) -> np.ndarray:
    """(ny + 1, nx + 1, 3) points of a gently curved sheet over [0, nx] x [0, ny]."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(np.arange(nx + 1, dtype=float), np.arange(ny + 1, dtype=float))
    z = 0.3 * np.sin(0.4 * x) * np.cos(0.3 * y) + 0.02 * rng.standard_normal(x.shape)
    return np.stack([x, y, z], axis=2)


def write_exported_obj(path: Path, nx: int = 16, ny: int = 10, seed: int = 0) -> dict:
    """Write the exporter-style OBJ; returns what a reader must find.

    Returns
    -------
    dict with ``seam_duplicates`` (vertices repeated at identical positions), ``polygons``
    (faces with more than three corners), ``triangles`` (the triangle count after
    triangulation), ``positions`` (the distinct grid points) and ``unreferenced``.
    """
    P = wavy_grid(nx, ny, seed)
    split = nx // 2  # column shared by both objects: written twice
    lines = ["# exported by a test: two objects, relative indices", "mtllib sheet.mtl"]
    quads = hexagons = 0
    for name, cols in (("left", range(0, split + 1)), ("right", range(split, nx + 1))):
        cols = list(cols)
        lines += [f"o {name}", f"g {name}_group", "usemtl skin", "s 1"]
        block = {}
        for j in range(ny + 1):
            for i in cols:
                block[(i, j)] = len(block)
                x, y, z = P[j, i]
                lines.append(f"v {x:.6f} {y:.6f} {z:.6f} 0.8 0.7 0.6")  # with a vertex colour
        count = len(block)
        for k in range(count):
            lines.append(f"vt {k / count:.5f} {0.5:.5f}")
            lines.append("vn 0 0 1")
        lines.append("vp 0.5")

        def rel(i, j, block=block, count=count):
            r = block[(i, j)] - count  # negative: counted back from the last vertex so far
            return f"{r}/{r}/{r}"

        cells = [(i, j) for j in range(ny) for i in cols[:-1]]
        skip = set()
        if name == "right":  # one hexagon from two quads side by side
            i0, j0 = cols[1], ny // 2
            corners = [(i0, j0), (i0 + 1, j0), (i0 + 2, j0), (i0 + 2, j0 + 1), (i0 + 1, j0 + 1),
                       (i0, j0 + 1)]
            lines.append("f " + " ".join(rel(*c) for c in corners))
            hexagons += 1
            skip = {(i0, j0), (i0 + 1, j0)}
        for i, j in cells:
            if (i, j) in skip:
                continue
            lines.append(f"f {rel(i, j)} {rel(i + 1, j)} {rel(i + 1, j + 1)} {rel(i, j + 1)}")
            quads += 1
    lines.append("v 50 50 50")  # unreferenced
    lines.append("v 51 50 50")
    lines.append("p -1")
    lines.append("l -1 -2")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return {
        "seam_duplicates": ny + 1,
        "polygons": quads + hexagons,
        "triangles": 2 * quads + 4 * hexagons,
        "positions": (nx + 1) * (ny + 1),
        "unreferenced": 2,
    }


def _grid_faces(nx: int, ny: int) -> np.ndarray:
    idx = np.arange((nx + 1) * (ny + 1)).reshape(ny + 1, nx + 1)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    return np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def scan_like(n: int = 60, seed: int = 0) -> tuple[np.ndarray, np.ndarray, dict]:
    """A messy range scan: ``(V, F, defects)``; ``defects`` counts what was planted.

    The main sheet is an ``n x n`` noisy height field over [0, 1]^2 with three round holes.
    Planted: two small fans touching the sheet at a single vertex each (bowties), twenty small
    floating pieces, three duplicate faces, four degenerate faces (a repeated vertex or three
    collinear points), one fin triangle on an interior edge (a non-manifold edge) and five
    unreferenced vertices.
    """
    rng = np.random.default_rng(seed)
    G = wavy_grid(n, n, seed).reshape(-1, 3) / n
    G[:, 2] += 0.002 * rng.standard_normal(G.shape[0])
    F = _grid_faces(n, n)
    centroid = G[F].mean(axis=1)
    holes = [(0.3, 0.3, 0.06), (0.7, 0.4, 0.05), (0.45, 0.75, 0.07)]
    keep = np.ones(F.shape[0], dtype=bool)
    for cx, cy, r in holes:
        keep &= np.hypot(centroid[:, 0] - cx, centroid[:, 1] - cy) > r
    F = F[keep]
    V = [G]
    faces = [F]
    nv = G.shape[0]

    def add(points: np.ndarray, tri: np.ndarray) -> None:
        nonlocal nv
        V.append(points)
        faces.append(tri + nv)
        nv += points.shape[0]

    # bowties: a small fan hanging below the sheet, sharing one sheet vertex
    for corner in (n // 5 * (n + 1) + n // 5 * 4, (n // 2) * (n + 1) + n // 2 + 3):
        p = G[corner]
        ring = p + np.array([[0.02, 0.0, -0.03], [0.0, 0.02, -0.03], [-0.02, 0.0, -0.03]])
        add(ring, np.array([[0, 1, 2]]))  # a floating triangle...
        faces.append(np.array([[corner, nv - 3, nv - 2], [corner, nv - 2, nv - 1]]))  # ...joined
    # floating pieces: small patches around the sheet
    for _k in range(20):
        c = rng.uniform([0, 0, 0.2], [1, 1, 0.4])
        m = int(rng.integers(1, 4))
        pts = c + 0.01 * rng.standard_normal((m + 2, 3))
        add(pts, np.array([[0, i + 1, i + 2] for i in range(m)]))
    # a fin: a third face on an interior edge of the sheet
    a, b = F[len(F) // 2, 0], F[len(F) // 2, 1]
    add((G[a] + G[b]) / 2 + np.array([[0.0, 0.0, 0.05]]), np.zeros((0, 3), dtype=np.int64))
    faces.append(np.array([[a, b, nv - 1]]))
    # duplicate faces and degenerate faces
    faces.append(F[[10, 200, 400]])
    faces.append(np.array([[F[5, 0], F[5, 0], F[5, 1]], [F[6, 1], F[6, 2], F[6, 2]]]))
    line = G[0] + np.array([[0.0, 0.0, 0.5], [0.1, 0.0, 0.5], [0.2, 0.0, 0.5]])
    add(line, np.array([[0, 1, 2]]))  # collinear: zero area
    add(line[:1] + 0.3, np.array([[0, 0, 0]]))
    # unreferenced vertices
    V.append(rng.uniform(size=(5, 3)) + 2.0)
    defects = {"holes": len(holes), "bowties": 2, "pieces": 20, "duplicates": 3,
               "degenerate": 4, "fins": 1, "unreferenced": 5,
               "sheet_area_box": (0.0, 1.0)}
    return np.concatenate(V), np.concatenate(faces).astype(np.int64), defects


def write_off(path: Path, V: np.ndarray, polys: list[list[int]]) -> None:
    """An ASCII OFF file with a comment, polygons of any size and face colours."""
    lines = ["OFF", "# written by a test", f"{len(V)} {len(polys)} 0"]
    lines += [f"{x!r} {y!r} {z!r}" for x, y, z in V.tolist()]
    lines += [f"{len(p)} " + " ".join(str(i) for i in p) + " 255 128 0" for p in polys]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
