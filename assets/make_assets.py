"""Regenerate the example meshes in ``assets/meshes/``: the four canonical initial surfaces.

Run from the repository root: ``python assets/make_assets.py``.  Each file is what
``cabbage shape KIND --out assets/meshes/KIND.obj`` writes (no seed, default size).
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from cabbage.mesh.io import write_mesh  # noqa: E402
from cabbage.mesh.shapes import SHAPES, make_shape  # noqa: E402


def main() -> None:
    out_dir = os.path.join(os.path.dirname(os.path.abspath(__file__)), "meshes")
    os.makedirs(out_dir, exist_ok=True)
    for kind in SHAPES:
        V, F = make_shape(kind)
        path = os.path.join(out_dir, f"{kind}.obj")
        write_mesh(path, V, F)
        print(f"{kind}: {V.shape[0]} vertices, {F.shape[0]} faces -> {path}")


if __name__ == "__main__":
    main()
