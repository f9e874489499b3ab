"""Exceptions raised by Cabbage.  Each carries a one-line message meant for the user."""

from __future__ import annotations


class CabbageError(Exception):
    """Base class of every error Cabbage raises on purpose."""


class MeshError(CabbageError, ValueError):
    """A mesh (file, array or upload) that Cabbage refuses; the message names the problem."""


class RepairableMeshError(MeshError):
    """A mesh refused for a defect that :func:`cabbage.mesh.prepare.prepare_mesh` (the
    ``cabbage prepare`` command) repairs: degenerate or duplicate faces, non-manifold edges,
    bowtie vertices, several pieces, non-finite coordinates."""


class ParameterError(CabbageError, ValueError):
    """A parameter outside what the engine handles; the message names the field and range."""


class SimulationError(CabbageError, RuntimeError):
    """A step failed its stability guards; the simulation was rolled back to its last good state.

    Attributes
    ----------
    step : int
        The step that failed (for a stall: the step at which the run gave up).
    check : str
        Which guard failed (``"non-finite"``, ``"exploding-edge"``, ...; ``"stall"`` when
        growth stalled).
    cause : str
        The parameter most likely responsible, the one the message blames; several names
        are comma-separated (``"k_split,k_collapse"``), and it is empty when the message
        blames none.
    """

    def __init__(self, message: str, step: int = -1, check: str = "", cause: str = "") -> None:
        super().__init__(message)
        self.step = step
        self.check = check
        self.cause = cause
