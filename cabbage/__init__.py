"""Cabbage: differential growth of open surfaces.

The public API, imported lazily so that ``cabbage --help`` stays fast::

    from cabbage import Simulation, Params, Scene, make_shape, read_mesh, write_mesh
"""

from __future__ import annotations

import importlib
import os
import warnings
from typing import Any

# The engine's parallel kernels run on numba's OpenMP pool.  With libgomp's default (active)
# wait policy its idle threads spin after every parallel loop and slow the serial kernels that
# follow by up to a third on two cores; passive waiting gives that time back.  Set before numba
# first loads libgomp; a value the user exported wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
# pymeshlab (``cabbage prepare``) loads an old TBB library; numba then finds it, warns that it is
# too old and uses its OpenMP pool as always.  The warning says nothing the user can act on.
warnings.filterwarnings("ignore", message="The TBB threading layer requires TBB version")

__version__ = "0.1.0"

_EXPORTS = {
    "Simulation": "cabbage.simulation",
    "Snapshot": "cabbage.simulation",
    "StepStats": "cabbage.simulation",
    "Params": "cabbage.params",
    "Scene": "cabbage.scene",
    "SurfaceMesh": "cabbage.mesh.surface",
    "make_shape": "cabbage.mesh.shapes",
    "SHAPES": "cabbage.mesh.shapes",
    "read_mesh": "cabbage.mesh.io",
    "write_mesh": "cabbage.mesh.io",
    "check_mesh": "cabbage.mesh.check",
    "mesh_metrics": "cabbage.metrics",
    "self_intersecting_faces": "cabbage.intersect",
    "CabbageError": "cabbage.errors",
    "MeshError": "cabbage.errors",
    "ParameterError": "cabbage.errors",
    "SimulationError": "cabbage.errors",
}

__all__ = [  # noqa: RUF022
    "CabbageError",
    "MeshError",
    "ParameterError",
    "Params",
    "SHAPES",
    "Scene",
    "Simulation",
    "SimulationError",
    "Snapshot",
    "StepStats",
    "SurfaceMesh",
    "check_mesh",
    "make_shape",
    "mesh_metrics",
    "read_mesh",
    "self_intersecting_faces",
    "write_mesh",
]

def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'cabbage' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
