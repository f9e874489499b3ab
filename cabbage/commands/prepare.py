"""``cabbage prepare``: repair a messy mesh into one clean surface that grows well."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from cabbage.atomic import writable_problem
from cabbage.errors import ParameterError


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``prepare`` subcommand to ``sub``."""
    from cabbage.mesh.io import READ_FORMATS, WRITE_FORMATS
    from cabbage.mesh.prepare import DEFAULT_VERTICES, MAX_VERTICES, MIN_VERTICES

    p = sub.add_parser(
        "prepare",
        help="repair a scan or another tool's mesh into one clean surface that grows well",
        description="Read a mesh (" + ", ".join(READ_FORMATS) + "), weld duplicate vertices, "
        "drop degenerate faces and unreferenced vertices, split bowtie vertices and "
        "non-manifold edges, keep the largest piece, optionally fill small holes, and remesh "
        "isotropically (MeshLab's filters). Prints one line per repair and the Hausdorff "
        "distance to the input surface. Exit status 0, or 2 with a one-line reason when "
        "nothing usable is left.",
    )
    p.add_argument("input", metavar="INPUT", help="mesh file to repair")
    p.add_argument("--out", required=True, metavar="OUTPUT",
                   help="repaired mesh (" + " ".join(WRITE_FORMATS) + "), written atomically")
    p.add_argument("--vertices", type=int, default=DEFAULT_VERTICES, metavar="N",
                   help=f"remesh to about N nearly equilateral triangles' vertices (default "
                        f"{DEFAULT_VERTICES}, {MIN_VERTICES} to {MAX_VERTICES}; 0 keeps the "
                        "triangles as they are)")
    p.add_argument("--fill-holes", type=int, default=None, metavar="SIZE",
                   help="fill holes bounded by at most SIZE edges, never the rim (the longest "
                        "boundary loop, when it is as long as a sheet's edge); default: fill "
                        "none, the boundary is where growth starts")
    p.add_argument("--keep-pieces", action="store_true",
                   help="keep every connected piece, not only the largest (growth needs one)")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Prepare ``args.input`` into ``args.out``; one printed line per repair."""
    from cabbage.commands.check import CROSSING_NOTE
    from cabbage.intersect import count_self_intersections
    from cabbage.mesh.io import WRITE_FORMATS, read_mesh, write_mesh
    from cabbage.mesh.prepare import check_options, prepare_mesh

    out = Path(args.out)
    if out.suffix.lower() not in WRITE_FORMATS:
        raise ParameterError(f"--out '{args.out}': unsupported format; allowed: "
                             f"{', '.join(WRITE_FORMATS)}")
    if os.path.realpath(args.input) == os.path.realpath(out):
        raise ParameterError(f"--out '{args.out}' is the input mesh, which it would overwrite: "
                             "write the prepared mesh to another file")
    problem = writable_problem(out)
    if problem is not None:
        raise ParameterError(f"--out '{args.out}': {problem}")
    check_options(args.vertices, args.fill_holes)  # before the file is read
    data = read_mesh(args.input)
    for note in data.notes:
        if not note.startswith("welded"):  # welding is reported with the repairs
            print(note)

    def progress(message: str) -> None:
        if sys.stderr.isatty():
            print(f"... {message}", file=sys.stderr)

    result = prepare_mesh(data.V, data.F, vertices=args.vertices, fill_holes=args.fill_holes,
                          keep_pieces=args.keep_pieces, welded=data.welded, progress=progress)
    for line in result.repairs:
        print(line)
    crossing = count_self_intersections(result.V, result.F)
    if not result.repairs:
        print("nothing to repair" if not crossing else "nothing that prepare repairs")
    if crossing:
        print(f"note: {crossing} faces cross another face; {CROSSING_NOTE}")
    if args.vertices:
        print(f"Hausdorff distance to the input surface: {result.hausdorff:.4g} "
              f"({100 * result.hausdorff_relative:.2f} % of its bounding-box diagonal)")
    for note in result.notes:
        print(f"note: {note}")
    write_mesh(out, result.V, result.F)
    print(f"wrote {args.out}: {result.V.shape[0]} vertices, {result.F.shape[0]} faces")
    return 0
