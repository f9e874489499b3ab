"""``cabbage metrics``: the paper's quality metrics of a mesh file."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import numpy as np

from cabbage.errors import MeshError

#: Rows of the text table: (key, label, format).  Floats in units of the file's coordinates.
_ROWS: tuple[tuple[str, str, str], ...] = (
    ("vertices", "vertices", "d"),
    ("faces", "faces", "d"),
    ("edges", "edges", "d"),
    ("isolated_vertices", "isolated vertices", "d"),
    ("boundary_edges", "boundary edges", "d"),
    ("nonmanifold_edges", "non-manifold edges", "d"),
    ("boundary_loops", "boundary loops", "d"),
    ("euler", "Euler characteristic", "d"),
    ("components", "connected components", "d"),
    ("self_intersecting_faces", "self-intersecting faces", "d"),
    ("degenerate_faces", "degenerate faces", "d"),
    ("face_quality_mean", "face quality mean (2 r_in / r_circ)", ".4f"),
    ("face_quality_min", "face quality min", ".4f"),
    ("dihedral_sq_mean", "dihedral angle^2 mean (rad^2)", ".5f"),
    ("dihedral_abs_max", "dihedral angle |max| (rad)", ".4f"),
    ("valence_mean", "valence mean", ".3f"),
    ("valence_min", "valence min", "d"),
    ("valence_max", "valence max", "d"),
    ("edge_length_mean", "edge length mean", ".6g"),
    ("edge_length_std", "edge length std", ".6g"),
    ("edge_length_min", "edge length min", ".6g"),
    ("edge_length_max", "edge length max", ".6g"),
    ("area", "area", ".6g"),
)


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``metrics`` subcommand to ``sub``."""
    p = sub.add_parser(
        "metrics",
        help="quality metrics of a mesh file: face quality, dihedral angles, valence, "
        "self-intersections",
        description="Read a mesh and print the paper's quality metrics (face quality "
        "2 r_in / r_circ, mean squared dihedral angle over interior edges, mean valence, "
        "number of self-intersecting faces decided exactly) and basic statistics.  Exit "
        "status 0, or 2 with a one-line reason for a file that cannot be read.",
    )
    p.add_argument("file", metavar="FILE", help="mesh file (.obj, .ply, .stl, .off, .glb)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument(
        "--no-intersections",
        action="store_true",
        help="skip the self-intersection test (the slowest metric)",
    )
    p.set_defaults(func=run)
    return p


def format_table(metrics: dict[str, Any]) -> str:
    """The metrics as aligned ``label  value`` lines (``n/a`` where undefined or skipped)."""
    width = max(len(label) for _, label, _ in _ROWS)
    lines = []
    for key, label, fmt in _ROWS:
        value = metrics.get(key)
        text = "n/a" if value is None else format(value, fmt)
        lines.append(f"{label:<{width}}  {text}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Read ``args.file``, compute :func:`cabbage.metrics.mesh_metrics`, print it; status 0.

    What the reader did to the file's data (welding duplicate vertices, triangulating
    polygons) is noted on stderr, so that ``--json`` keeps stdout to the JSON object.
    """
    from cabbage.mesh.io import read_mesh
    from cabbage.metrics import mesh_metrics

    data = read_mesh(args.file)
    bad = int((~np.isfinite(data.V).all(axis=1)).sum())
    if bad:
        raise MeshError(f"{args.file}: {bad} vertices have NaN or infinite coordinates; "
                        "repair it with cabbage prepare")
    metrics = mesh_metrics(data.V, data.F, intersections=not args.no_intersections)
    for note in data.notes:
        print(f"cabbage metrics: note: {note}", file=sys.stderr)
    if args.json:
        print(json.dumps({"file": str(args.file), **metrics}, allow_nan=False))
    else:
        print(f"file: {args.file}")
        print(format_table(metrics))
    return 0
