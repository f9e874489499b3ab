"""``cabbage cad``: turn a grown open surface into a closed NURBS solid (.3dm, STEP, STL)."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

from cabbage.atomic import writable_problem
from cabbage.errors import MeshError, ParameterError

#: The length units the files may declare (cabbage.cad.nurbs.UNITS_3DM and
#: cabbage.cad.step.STEP_UNITS; named here so that the parser does not load the CAD stage).
UNITS = ("mm", "cm", "m")


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "cad",
        help="convert a grown surface into a closed NURBS solid",
        description="Pair the triangles of a grown open surface into quads, offset them into a "
        "closed shell of the given thickness with crisp rim edges, check the final patches for "
        "crossings, and write a closed NURBS polysurface (.3dm, one patch per quad), optionally "
        "STEP, STL and OBJ.",
    )
    p.add_argument("input", metavar="INPUT", help="grown triangle mesh (.obj .ply .stl .off .glb)")
    p.add_argument("--thickness", type=float, default=None,
                   help="solid thickness in the mesh's length unit (default: the shell_thickness "
                   "a PLY written by cabbage grow records)")
    p.add_argument("--out", required=True, metavar="FILE.3dm", help="Rhino .3dm output")
    p.add_argument("--side", choices=("outer", "inner", "both"), default="both",
                   help="material on the side the faces' winding points to (outer), the other "
                   "side (inner), or centred (both, the default; the only one for Möbius bands)")
    p.add_argument("--subdivide", type=int, default=0, metavar="N",
                   help="rounds of Loop subdivision first (0-3, default 0): smoother, 4x the "
                   "patches per round")
    p.add_argument("--fine", action="store_true",
                   help="a quad per two grown triangles everywhere (by default the quads are "
                   "larger where the sheet is open and smooth)")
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
    p.add_argument("--units", choices=UNITS, default="mm",
                   help="the length unit the .3dm and STEP files declare for the mesh's "
                   "coordinates as they are (default mm)")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    p.set_defaults(func=run)
    return p


def _read(path: str):
    """Read a triangle mesh with ``cabbage.mesh.io.read_mesh`` (raises MeshError)."""
    from cabbage.mesh.io import read_mesh

    if not os.path.exists(path):
        raise MeshError(f"input mesh not found: {path}")
    return read_mesh(path)


def _check_outputs(args: argparse.Namespace) -> None:
    if Path(args.out).suffix.lower() != ".3dm":
        raise ParameterError(f"--out must end in .3dm, got {args.out}")
    for flag, path, ext in (("--quads", args.quads, ".obj"), ("--solid-mesh", args.solid_mesh,
                            ".obj"), ("--stl", args.stl, ".stl"), ("--step", args.step, ".step")):
        if path is not None and Path(path).suffix.lower() not in (ext, ".stp" if ext == ".step"
                                                                  else ext):
            raise ParameterError(f"{flag} must end in {ext}, got {path}")
    named = [(flag, path) for flag, path in (("--out", args.out), ("--quads", args.quads),
             ("--solid-mesh", args.solid_mesh), ("--stl", args.stl), ("--step", args.step))
             if path is not None]
    seen: dict[str, str] = {}
    for flag, path in named + [("INPUT", args.input)]:
        key = os.path.realpath(path)
        if key in seen and flag == "INPUT":
            raise ParameterError(f"{seen[key]} would overwrite the input mesh ({path}); "
                                 "write the outputs to other files")
        if key in seen:
            raise ParameterError(f"{seen[key]} and {flag} name the same file ({path}); "
                                 "give each output its own file")
        seen[key] = flag
    for path in (args.out, args.quads, args.solid_mesh, args.stl, args.step):
        problem = None if path is None else writable_problem(path)
        if problem is not None:
            raise ParameterError(f"cannot write {path}: {problem}")


def _thickness(args: argparse.Namespace, mesh) -> float:
    if args.thickness is not None:
        return float(args.thickness)
    if mesh.shell_thickness is not None:
        return float(mesh.shell_thickness)
    ignored = [n for n in mesh.notes if "shell_thickness" in n]
    what = f"records no valid shell_thickness ({ignored[0]})" if ignored else \
        "records no shell_thickness"
    raise ParameterError(
        f"no --thickness given and {os.path.basename(args.input)} {what} "
        "(grow with --set shell_thickness=T, or pass --thickness)"
    )


class _Progress:
    """A stage-by-stage progress bar on stderr (only on a terminal)."""

    def __init__(self, enabled: bool) -> None:
        self.bar = None
        if enabled and sys.stderr.isatty():
            from tqdm import tqdm

            from cabbage.cad.pipeline import STAGES

            self.stages = list(STAGES) + ["write"]
            self.bar = tqdm(total=len(self.stages), file=sys.stderr, dynamic_ncols=True,
                            bar_format="{desc:<34} {bar} {elapsed}")

    def __call__(self, stage: str) -> None:
        if self.bar is None:
            return
        if stage.startswith("bisect"):
            self.bar.set_description_str(f"refused: searching ({stage[7:]})")
            return
        if stage in self.stages:
            self.bar.n = self.stages.index(stage)
        self.bar.set_description_str({"check": "checking the input", "subdivide": "subdividing",
                                      "quads": "quad sheet", "shell": "shell and its check",
                                      "nurbs": "NURBS patches", "write": "writing files"}
                                     .get(stage, stage))
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.n = self.bar.total
            self.bar.refresh()
            self.bar.close()


def run(args: argparse.Namespace) -> int:
    from cabbage.cad.pipeline import STL_ADVICE, convert, write_outputs
    from cabbage.mesh.io import single_precision_problem

    _check_outputs(args)
    t0 = time.perf_counter()
    mesh = _read(args.input)
    thickness = _thickness(args, mesh)
    if args.stl:  # refused before the conversion when the input already cannot be held
        problem = single_precision_problem(mesh.V, mesh.F, ".stl", STL_ADVICE)
        if problem:
            raise ParameterError(f"--stl '{args.stl}': {problem}")
    progress = _Progress(not args.quiet)
    try:
        result = convert(np.asarray(mesh.V, dtype=np.float64), np.asarray(mesh.F, dtype=np.int64),
                         thickness, side=args.side, subdivide=args.subdivide,
                         smooth=not args.flat, progress=progress, coarse=not args.fine)
        progress("write")
        try:
            written = write_outputs(result, out_3dm=args.out, quads_obj=args.quads,
                                    solid_obj=args.solid_mesh, stl=args.stl, step=args.step,
                                    shell_thickness=mesh.shell_thickness, units=args.units)
        except OSError as err:  # the disk filled up, or the folder went away meanwhile
            name = err.filename or args.out
            raise MeshError(f"cannot write {name}: {err.strerror or err}") from None
    finally:
        progress.close()
    if not args.quiet:
        print(summary(result, args, mesh.V.shape[0], time.perf_counter() - t0, written))
    return 0


def summary(result, args: argparse.Namespace, n_input: int, seconds: float,
            written: dict[str, float]) -> str:
    """The lines printed after a conversion."""
    sheet = result.sheet
    per_k = 1000.0 / max(n_input, 1)
    lines = [f"quad sheet: {sheet.Q.shape[0]:,} quads on {sheet.V.shape[0]:,} vertices "
             f"(from {result.input_vertices:,}), rim within {sheet.boundary_deviation:.3g} "
             f"({sheet.boundary_deviation / sheet.mean_edge:.2f} edge lengths)"]
    if result.kept_midpoints:
        lines.append(f"  subdivision: {result.kept_midpoints:,} vertices kept on the input "
                     "surface (midpoints) where Loop's smoothing made sheets cross")
    if sheet.coarsened:
        lines.append(f"  {sheet.coarsened:,} grown vertices merged where the sheet is open and "
                     "smooth")
    if sheet.relieved:
        lines.append(f"  {sheet.relieved} crumpled points refined and smoothed (moved at most "
                     f"{sheet.relief_move:.2f} edge lengths)")
    kind = "bicubic" if result.smooth else "bilinear"
    n_patch = result.solid.Q.shape[0]
    lines.append(f"solid: {n_patch:,} {kind} NURBS patches ({n_patch * per_k:,.0f} per 1,000 "
                 f"input vertices), thickness {result.thickness:g} ({args.side}), volume "
                 f"{result.volume:.6g} (area x thickness {result.area * result.thickness:.6g})")
    if result.thinned:
        lines.append(f"  thinner at {result.thinned} vertices at crumpled points and rim quads "
                     f"(down to {result.thinnest:.0%} of the thickness) so that the shell does "
                     "not cross itself there")
    if args.out or args.step:
        size = float(np.ptp(result.solid.V, axis=0).max())
        others = ", ".join(u for u in UNITS if u != args.units)
        lines.append(f"units: {args.units}, so the solid is {size:.4g} {args.units} across "
                     f"(--units {others} for a mesh modelled in those)")
    for path in (args.out, args.quads, args.solid_mesh, args.stl, args.step):
        if path:
            mb = os.path.getsize(path) / 1e6
            lines.append(f"wrote {path} ({mb:.2f} MB, {mb * per_k:.2f} MB per 1,000 input "
                         "vertices)")
    stages = ", ".join(f"{k} {v:.1f}s" for k, v in {**result.timings, **written}.items())
    lines.append(f"done in {seconds:.1f} s ({stages})")
    return "\n".join(lines)
