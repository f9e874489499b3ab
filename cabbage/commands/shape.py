"""``cabbage shape``: write one of the four initial surfaces to a mesh file."""

from __future__ import annotations

import argparse
import os

from cabbage.atomic import writable_problem
from cabbage.errors import MeshError, ParameterError

#: Largest --seed (the seeds of Params, 64-bit).
SEED_MAX = 2**63 - 1


def register(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``shape`` subcommand to ``sub``."""
    from cabbage.mesh.io import WRITE_FORMATS
    from cabbage.mesh.shapes import COARSE_VERTICES, SHAPES

    p = sub.add_parser(
        "shape",
        help="write an initial surface (disk, annulus, mobius, punctured-torus)",
        description="Build a nearly isotropic initial surface and write it; the format follows "
        f"the extension of --out ({', '.join(WRITE_FORMATS)}). Without --seed the canonical "
        "shape; with --seed N a reproducible random variant (size, aspect, hole size, twist, "
        f"resolution within {COARSE_VERTICES[0]}-{COARSE_VERTICES[1]} vertices, gentle noise).",
    )
    p.add_argument("kind", choices=SHAPES, help="surface type")
    p.add_argument("--seed", type=int, default=None, help="random variant N (default: canonical)")
    p.add_argument(
        "--vertices",
        type=int,
        default=None,
        metavar="N",
        help="approximate vertex count (default: coarse, about 100-300)",
    )
    p.add_argument("--out", required=True, metavar="FILE", help="output mesh file")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Build the shape, write it, print one line; exit status 0."""
    from cabbage.mesh.io import WRITE_FORMATS, write_mesh
    from cabbage.mesh.shapes import make_shape

    problem = writable_problem(args.out)
    if problem is not None:
        raise ParameterError(f"cannot write {args.out}: {problem}")
    ext = os.path.splitext(args.out)[1].lower()
    if ext not in WRITE_FORMATS:
        raise MeshError(
            f"cannot write {os.path.basename(args.out)!r}: unsupported format "
            f"{ext or '(no extension)'}; allowed: {', '.join(WRITE_FORMATS)}"
        )
    if args.seed is not None and not 0 <= args.seed <= SEED_MAX:
        raise ParameterError(f"--seed must be a non-negative integer up to {SEED_MAX}, got "
                             f"{args.seed}")
    V, F = make_shape(args.kind, seed=args.seed, vertices=args.vertices)
    write_mesh(args.out, V, F)
    print(f"{args.kind}: {V.shape[0]} vertices, {F.shape[0]} faces -> {args.out}")
    return 0
