"""``cabbage cad``: turn a grown open surface into a closed NURBS solid (.3dm, STEP, STL)."""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from cabbage.errors import MeshError, ParameterError


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "cad",
        help="convert a grown surface into a closed NURBS solid",
        description="Quad-remesh a grown open surface with its rim kept, offset it into a closed "
        "solid of the given thickness with crisp rim edges, and write it as a closed NURBS "
        "polysurface (.3dm, one patch per quad), optionally STEP, STL and OBJ.",
    )
    p.add_argument("input", metavar="INPUT", help="grown triangle mesh (.obj .ply .stl .off)")
    p.add_argument("--thickness", type=float, required=True,
                   help="solid thickness, in the mesh's length unit")
    p.add_argument("--out", required=True, metavar="FILE.3dm", help="Rhino .3dm output")
    p.add_argument("--side", choices=("outer", "inner", "both"), default="both",
                   help="material on the side the faces' winding points to (outer), the other "
                   "side (inner), or centred (both, the default; the only one for Möbius bands)")
    p.add_argument("--subdivide", type=int, default=0, metavar="N",
                   help="rounds of Loop subdivision before quad remeshing (0-3, default 0)")
    p.add_argument("--fraction", type=float, default=0.3,
                   help="quad vertex count as a fraction of the triangle mesh's (0.2-0.5)")
    p.add_argument("--flat", action="store_true",
                   help="bilinear patches that follow the quad mesh exactly, instead of smooth "
                   "bicubic ones")
    p.add_argument("--quads", metavar="QUADS.obj", default=None, help="also write the quad sheet")
    p.add_argument("--solid-mesh", metavar="SOLID.obj", default=None,
                   help="also write the thickened quad mesh")
    p.add_argument("--stl", metavar="FILE.stl", default=None,
                   help="also write a watertight STL of the solid for 3D printing")
    p.add_argument("--step", metavar="FILE.step", default=None,
                   help="also write the solid as STEP (AP214 B-spline B-rep)")
    p.add_argument("--quiet", action="store_true", help="no summary")
    p.set_defaults(func=run)
    return p


def _read(path: str) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh with ``cabbage.mesh.io.read_mesh`` (raises MeshError)."""
    from cabbage.mesh.io import read_mesh

    if not os.path.exists(path):
        raise MeshError(f"input mesh not found: {path}")
    mesh = read_mesh(path)
    return np.asarray(mesh.V, dtype=np.float64), np.asarray(mesh.F, dtype=np.int64)


def run(args: argparse.Namespace) -> int:
    from cabbage.cad.pipeline import convert, write_outputs

    if Path(args.out).suffix.lower() != ".3dm":
        raise ParameterError(f"--out must end in .3dm, got {args.out}")
    t0 = time.perf_counter()
    V, F = _read(args.input)
    result = convert(V, F, args.thickness, side=args.side, subdivide=args.subdivide,
                     fraction=args.fraction, smooth=not args.flat)
    written = write_outputs(result, out_3dm=args.out, quads_obj=args.quads,
                            solid_obj=args.solid_mesh, stl=args.stl, step=args.step)
    if not args.quiet:
        sheet = result.sheet
        share = sheet.V.shape[0] / result.input_vertices
        print(f"quad sheet: {sheet.V.shape[0]} vertices ({share:.0%}"
              f" of {result.input_vertices}), {sheet.Q.shape[0]} quads, rim within "
              f"{sheet.boundary_deviation:.3g} ({sheet.boundary_deviation / sheet.mean_edge:.2f} "
              "edge lengths)")
        kind = "bicubic" if result.smooth else "bilinear"
        print(f"solid: {result.solid.Q.shape[0]} {kind} NURBS patches, volume {result.volume:.6g} "
              f"(area x thickness {result.area * args.thickness:.6g})")
        for path in (args.out, args.quads, args.solid_mesh, args.stl, args.step):
            if path:
                print(f"wrote {path} ({os.path.getsize(path) / 1e6:.2f} MB)")
        print(f"done in {time.perf_counter() - t0:.1f} s "
              f"({', '.join(f'{k} {v:.1f}s' for k, v in {**result.timings, **written}.items())})")
    return 0
