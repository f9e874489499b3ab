"""CAD stage: grown open surface -> quad sheet -> closed solid -> NURBS (.3dm, STEP), STL, OBJ.

``convert(V, F, thickness, side="both", subdivide=0, smooth=True)`` runs the geometry and
``write_outputs(result, out_3dm=..., quads_obj=..., solid_obj=..., stl=..., step=...)`` writes
the files; see ``docs/cad.md``.
"""

from __future__ import annotations

from cabbage.cad.pipeline import CadResult, check_input, convert, write_outputs

__all__ = ["CadResult", "check_input", "convert", "write_outputs"]
