"""``cabbage check``: validate a mesh file and describe its topology."""

from __future__ import annotations

import argparse
import json

import numpy as np

#: What a surface that crosses itself can and cannot do here.
CROSSING_NOTE = ("the surface passes through itself: cabbage grow refuses to start from it with "
                 "the crossing guard on (it keeps a surface from crossing itself but cannot undo "
                 "crossings), cabbage prepare does not undo them, and cabbage cad needs a "
                 "surface that does not cross itself; untangle it in a modelling tool, or grow "
                 "it with --set crossing_guard=false")


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``check`` subcommand to ``sub``."""
    from cabbage.mesh.io import READ_FORMATS

    p = sub.add_parser(
        "check",
        help="validate a mesh file: counts, Euler characteristic, boundary loops, orientability",
        description="Read a mesh (" + ", ".join(READ_FORMATS) + ") and check that it is one "
        "connected manifold triangle surface. Exit status 0 for a valid surface, 2 (with a "
        "one-line reason) for anything refused.",
    )
    p.add_argument("file", metavar="FILE", help="mesh file")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Read and check ``args.file``; print the summary; exit status 0."""
    from cabbage.errors import CabbageError
    from cabbage.intersect import count_self_intersections
    from cabbage.mesh.check import check_mesh
    from cabbage.mesh.io import read_mesh

    try:
        data = read_mesh(args.file)
        summary = check_mesh(data.V, data.F)
    except CabbageError as err:
        if args.json:  # scripts get an answer on stdout too (and the exit status 2)
            print(json.dumps({"file": args.file, "valid": False, "error": str(err)}))
        raise
    crossing = count_self_intersections(data.V, data.F)
    if args.json:
        out = summary.to_dict()
        out["file"] = args.file
        out["valid"] = True
        out["welded"] = data.welded
        out["triangulated"] = data.triangulated
        out["notes"] = list(data.notes) + out["notes"]
        out["has_growth"] = data.growth is not None
        out["sources"] = None if data.sources is None else int(np.count_nonzero(data.sources))
        out["self_intersecting_faces"] = crossing
        print(json.dumps(out))
        return 0
    lengths = summary.loop_lengths
    if lengths:
        loops = f"{len(lengths)} ({', '.join(str(n) for n in lengths)} vertices)"
    else:
        loops = "0"
    if summary.orientable:
        winding = ("consistent" if summary.consistent_winding
                   else "inconsistent; cabbage prepare re-winds it")
        orient = f"yes (face winding {winding})"
    else:
        orient = "no"
    vertices = str(summary.n_vertices)
    if summary.unreferenced:
        vertices += f" (+{summary.unreferenced} unreferenced)"
    lines = [
        f"file: {args.file}",
        f"vertices: {vertices}",
        f"faces: {summary.n_faces}",
        f"edges: {summary.n_edges}",
        f"Euler characteristic: {summary.euler}",
        f"boundary loops: {loops}",
        f"orientable: {orient}",
        f"components: {summary.components}",
        f"topology: {summary.topology}",
    ]
    if data.growth is not None:
        lines.append(
            f"growth: per-vertex values in [{data.growth.min():.3g}, {data.growth.max():.3g}]"
        )
    if data.sources is not None:
        lines.append(f"sources: {int(np.count_nonzero(data.sources))} vertices")
    lines.append(f"self-intersecting faces: {crossing}")
    lines += [f"note: {note}" for note in data.notes + summary.notes]
    if crossing:
        lines.append(f"note: {CROSSING_NOTE}")
    print("\n".join(lines))
    return 0
