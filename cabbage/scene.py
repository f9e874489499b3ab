"""Scene files: a whole growth setup in TOML, reproducible bit for bit.

A scene names the initial surface (a built-in shape with its seed, a mesh file, or the mesh
inline), the parameters, the picked sources and a schedule of changes at given steps (parameter
changes, picks and unpicks).  The same scene on the same machine gives the same mesh, bit for bit:
every stage is deterministic and every random choice is seeded.

Example::

    picked = [0, 17]        # persistent vertex ids (initially the vertex indices); top-level
                            # keys come before the first [table]

    [scene]
    shape = "disk"          # disk | annulus | mobius | punctured-torus
    shape_seed = 7          # random variation of the shape (omit for the canonical one)
    max_vertices = 3000

    [params]
    bending_stiffness = 0.01
    cutoff = 0.5

    [[schedule]]
    step = 100
    set = { bending_stiffness = 0.02 }

    [[schedule]]
    step = 150
    pick = [812]
"""

from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from cabbage.atomic import atomic_write_text
from cabbage.errors import MeshError, ParameterError
from cabbage.params import Params, is_whole

SCENE_KEYS = ("shape", "shape_seed", "vertices", "mesh", "mesh_sha256", "max_vertices",
              "max_steps")
EVENT_KEYS = ("step", "set", "pick", "unpick")


@dataclass
class Scene:
    """A reproducible growth setup.

    Attributes
    ----------
    shape : str or None
        Built-in initial shape (``cabbage.mesh.shapes.SHAPES``); ignored when a mesh is given.
    shape_seed : int or None
        Seed of the shape's random variation (None: the canonical shape).
    vertices : int or None
        Approximate vertex count of the built-in shape (None: its coarse default).
    mesh : str or None
        Path of an initial mesh file (relative paths are relative to the scene file).
    mesh_sha256 : str or None
        SHA-256 of that file's bytes, filled when the file is first read and written with the
        scene; reading a file that no longer matches adds a note to :attr:`load_notes` (the
        run would not reproduce the saved one).
    mesh_data : tuple of arrays or None
        The initial mesh inline, ``(V, F)`` (used for uploads, written into the TOML).
    params : Params
    picked : list of int
        Persistent vertex ids picked as sources from the start.
    schedule : list of dict
        Events ``{"step": N, "set": {...}}``, ``{"step": N, "pick": [...]}``,
        ``{"step": N, "unpick": [...]}``, applied before step ``N + 1`` runs.
    max_vertices, max_steps : int or None
        Stop criteria used by ``cabbage grow --scene``.
    """

    shape: str | None = "disk"
    shape_seed: int | None = None
    vertices: int | None = None
    mesh: str | None = None
    mesh_data: tuple[np.ndarray, np.ndarray] | None = None
    mesh_sha256: str | None = field(default=None, compare=False)
    params: Params = field(default_factory=Params)
    picked: list[int] = field(default_factory=list)
    schedule: list[dict[str, Any]] = field(default_factory=list)
    max_vertices: int | None = None
    max_steps: int | None = None
    base_dir: Path | None = None
    #: what reading the initial mesh file noted (welding, triangulation, unreferenced
    #: vertices, a closed surface), filled by :meth:`initial_arrays`
    load_notes: list[str] = field(default_factory=list, compare=False, repr=False)
    #: whether that file no longer matched ``mesh_sha256`` (its note is ``load_notes[0]``)
    mesh_changed: bool = field(default=False, compare=False, repr=False)

    # ------------------------------------------------------------------ TOML
    def to_dict(self) -> dict[str, Any]:
        """Plain-data form of the scene (what :meth:`to_toml` writes)."""
        head: dict[str, Any] = {}
        if self.mesh_data is not None:
            V, F = self.mesh_data
            head["mesh_vertices"] = np.asarray(V, dtype=float).tolist()
            head["mesh_faces"] = np.asarray(F, dtype=np.int64).tolist()
        elif self.mesh is not None:
            # resolved against the scene's own folder, so that the scene stays valid wherever
            # it is written (save() makes it relative again when the mesh is beside it)
            p = self.mesh_path()
            head["mesh"] = os.path.abspath(p) if p is not None else self.mesh
            if self.mesh_sha256 is not None:
                head["mesh_sha256"] = self.mesh_sha256
        else:
            head["shape"] = self.shape
            if self.shape_seed is not None:
                head["shape_seed"] = int(self.shape_seed)
            if self.vertices is not None:
                head["vertices"] = int(self.vertices)
        if self.max_vertices is not None:
            head["max_vertices"] = int(self.max_vertices)
        if self.max_steps is not None:
            head["max_steps"] = int(self.max_steps)
        out: dict[str, Any] = {"scene": head, "params": self.params.to_dict()}
        if self.picked:
            out["picked"] = [int(i) for i in self.picked]
        if self.schedule:
            out["schedule"] = [_plain_event(e) for e in self.schedule]
        return out

    def to_toml(self) -> str:
        """The scene as TOML text; an inline mesh is written one vertex or face per line (the
        TOML writer gives every number a line of its own: 2,473 lines for 162 vertices)."""
        return _dumps(self.to_dict())

    @classmethod
    def from_dict(cls, data: dict[str, Any], base_dir: Path | None = None) -> Scene:
        """Validated scene from plain data; :class:`ParameterError` names what is wrong."""
        unknown = sorted(set(data) - {"scene", "params", "picked", "schedule"})
        if unknown:
            raise ParameterError(
                f"unknown scene table {unknown[0]!r}; allowed: scene, params, picked, schedule"
            )
        head = data.get("scene", {})
        if not isinstance(head, dict):
            raise ParameterError("[scene] must be a table of key = value (shape, mesh, "
                                 f"max_vertices, ...), got {type(head).__name__} {head!r}")
        head = dict(head)
        bad = sorted(set(head) - set(SCENE_KEYS) - {"mesh_vertices", "mesh_faces"})
        if bad:
            top = (f" ({bad[0]!r} goes at the top of the file, before [scene])"
                   if bad[0] in ("picked", "params", "schedule") else "")
            raise ParameterError(
                f"unknown key {bad[0]!r} in [scene]; allowed: {', '.join(SCENE_KEYS)}, and "
                f"mesh_vertices with mesh_faces (a mesh written into the scene){top}"
            )
        scene = cls(base_dir=base_dir)
        starts = [k for k in ("shape", "mesh", "mesh_vertices") if k in head]
        if len(starts) > 1:  # it silently took the mesh
            raise ParameterError(
                f"[scene] gives both {starts[0]} and {starts[1]}: a scene starts from one "
                "shape or one mesh; keep one of them")
        shape_only = [k for k in ("shape_seed", "vertices") if k in head]
        if shape_only and starts and starts[0] != "shape":
            raise ParameterError(
                f"[scene] {shape_only[0]} applies to a built-in shape, not to a mesh; drop it")
        if "mesh_sha256" in head and "mesh" not in head:
            raise ParameterError("[scene] mesh_sha256 checks a mesh file: it goes with mesh")
        if "mesh_vertices" in head or "mesh_faces" in head:
            try:
                V = np.asarray(head["mesh_vertices"], dtype=float)
                F = np.asarray(head["mesh_faces"], dtype=np.int64)
            except (KeyError, ValueError, TypeError):
                raise MeshError("inline scene mesh needs mesh_vertices and mesh_faces "
                                "as lists of 3-number rows") from None
            scene.mesh_data = (V, F)
            scene.shape = None
        elif "mesh" in head:
            scene.mesh = str(head["mesh"])
            scene.shape = None
            if "mesh_sha256" in head:
                digest = head["mesh_sha256"]
                if not (isinstance(digest, str) and len(digest) == 64
                        and all(c in "0123456789abcdef" for c in digest)):
                    raise ParameterError("[scene] mesh_sha256 must be the 64 lowercase hex "
                                         f"digits of a SHA-256, got {str(digest)[:70]!r}")
                scene.mesh_sha256 = digest
        else:
            from cabbage.mesh.shapes import SHAPES

            shape = head.get("shape", "disk")
            if shape not in SHAPES:
                raise ParameterError(f"shape = {shape!r}; allowed: {', '.join(SHAPES)}")
            scene.shape = shape
            scene.shape_seed = _opt_int(head, "shape_seed", 0)
            scene.vertices = _opt_int(head, "vertices", 4)
        scene.max_vertices = _opt_int(head, "max_vertices", 4)
        scene.max_steps = _opt_int(head, "max_steps", 0)
        params = data.get("params", {})
        if not isinstance(params, dict):
            raise ParameterError("[params] must be a table of parameter = value")
        misplaced = sorted(set(params) & {"picked", "schedule", "scene"})
        if misplaced:  # TOML puts a key written below [params] into [params]
            raise ParameterError(
                f"{misplaced[0]!r} is in [params], which holds only parameters: write it at "
                "the top of the file, before [scene]" + (
                    "" if misplaced[0] != "schedule" else
                    " (or as [[schedule]] tables at the end)"))
        in_scene = sorted((set(params) & set(SCENE_KEYS)) - set(Params.names()))
        if in_scene:
            raise ParameterError(f"{in_scene[0]!r} is in [params], which holds only "
                                 "parameters: it belongs in [scene]")
        scene.params = Params.from_dict(params)
        picked = data.get("picked", [])
        if not isinstance(picked, list) or not all(_is_int(i) for i in picked):
            raise ParameterError("picked must be a list of vertex ids (whole numbers)")
        scene.picked = [int(i) for i in picked]
        schedule = data.get("schedule", [])
        if not isinstance(schedule, list):
            raise ParameterError("schedule must be an array of tables ([[schedule]])")
        scene.schedule = [check_event(e) for e in schedule]
        return scene

    @classmethod
    def from_toml(cls, text: str, base_dir: Path | None = None) -> Scene:
        """Parse TOML text; malformed TOML is a :class:`ParameterError` naming line and column."""
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            raise ParameterError(f"scene is not valid TOML: {err}") from None
        return cls.from_dict(data, base_dir=base_dir)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Scene:
        """Read a scene file."""
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as err:
            raise ParameterError(f"cannot read scene '{p}': {err.strerror or err}") from None
        except UnicodeDecodeError:
            raise ParameterError(f"scene '{p}' is not a text file (TOML in UTF-8)") from None
        return cls.from_toml(text, base_dir=p.resolve().parent)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the scene atomically (temporary file in the same folder, then rename).

        A mesh file in the scene's folder or below it is named relative to the folder (the
        two move together); any other by its absolute path."""
        data = self.to_dict()
        head = data["scene"]
        if "mesh" in head:
            # both resolved: a folder reached through a link is the folder it links to
            folder = os.path.realpath(os.path.dirname(os.path.abspath(path)))
            try:
                rel = Path(os.path.relpath(os.path.realpath(head["mesh"]), folder))
            except ValueError:  # another drive (Windows): no relative path exists
                rel = Path(os.pardir)
            if rel.parts and rel.parts[0] != os.pardir:
                head["mesh"] = rel.as_posix()
        write_text_atomic(Path(path), _dumps(data))

    # ------------------------------------------------------------------ building
    def mesh_path(self) -> Path | None:
        """The mesh file the scene starts from (a relative ``mesh`` is read from the scene's
        folder), or None for a built-in shape or inline mesh data."""
        if self.mesh is None or self.mesh_data is not None:
            return None
        p = Path(self.mesh)
        return self.base_dir / p if not p.is_absolute() and self.base_dir is not None else p

    def initial_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """The initial surface ``(V, F)`` the scene describes."""
        if self.mesh_data is not None:
            from cabbage.mesh.check import check_mesh

            V, F = self.mesh_data
            self.load_notes = list(check_mesh(V, F).notes)
            return np.asarray(V, dtype=float), np.asarray(F, dtype=np.int64)
        p = self.mesh_path()
        if p is not None:
            from cabbage.mesh.check import check_mesh
            from cabbage.mesh.io import read_mesh

            data = read_mesh(p)
            summary = check_mesh(data.V, data.F)
            self.load_notes = list(data.notes) + list(summary.notes)
            digest = _file_sha256(p)
            if self.mesh_sha256 is None:
                self.mesh_sha256 = digest
            elif digest != self.mesh_sha256:
                self.mesh_changed = True
                self.load_notes.insert(0, (
                    f"the mesh file {os.path.normpath(p)} has changed since the scene was "
                    "saved (its SHA-256 differs), so this run will not repeat the saved one"))
                self.mesh_sha256 = digest  # a scene saved from this run names what it read
            return data.V, data.F
        from cabbage.mesh.shapes import make_shape

        return make_shape(self.shape or "disk", seed=self.shape_seed, vertices=self.vertices)

    def build(self):  # -> Simulation (import cycle kept lazy)
        """A :class:`~cabbage.simulation.Simulation` at step 0 of this scene."""
        from cabbage.simulation import Simulation

        V, F = self.initial_arrays()
        sim = Simulation.from_arrays(V, F, params=self.params, picked=self.picked)
        sim.schedule_events(self.schedule)
        sim.origin = self
        return sim


def _dumps(data: dict[str, Any]) -> str:
    """TOML text of a scene's plain data, an inline mesh a vertex or face per line."""
    head = data["scene"]
    rows = {}
    for key in ("mesh_vertices", "mesh_faces"):
        if key in head:
            rows[key] = head[key]
            head[key] = f"@@{key}@@"  # a placeholder the writer quotes, replaced below
    text = tomli_w.dumps(data)
    for key, values in rows.items():
        lines = ",\n".join("  [" + ", ".join(repr(x) for x in row) + "]" for row in values)
        text = text.replace(f'"@@{key}@@"', f"[\n{lines},\n]" if values else "[]", 1)
    return text


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _opt_int(d: dict[str, Any], key: str, low: int) -> int | None:
    if key not in d:
        return None
    v = d[key]
    if not _is_int(v) or v < low:
        raise ParameterError(f"{key} must be a whole number >= {low}, got {v!r}")
    return int(v)


def check_event(e: Any) -> dict[str, Any]:
    """A scene event (``{"step": N, "set"|"pick"|"unpick": ...}``) checked and normalised.

    Raises
    ------
    ParameterError
        For an unknown key, a step that is not a whole number >= 0, or a parameter name or
        value that :class:`~cabbage.params.Params` refuses.
    """
    if not isinstance(e, dict):
        raise ParameterError("each [[schedule]] entry must be a table")
    bad = sorted(set(e) - set(EVENT_KEYS))
    if bad:
        raise ParameterError(
            f"unknown key {bad[0]!r} in [[schedule]]; allowed: {', '.join(EVENT_KEYS)}"
        )
    step = e.get("step")
    if not is_whole(step) or step < 0:
        raise ParameterError(f"[[schedule]] step must be a whole number >= 0, got {step!r}")
    out: dict[str, Any] = {"step": int(step)}
    if "set" in e:
        if not isinstance(e["set"], dict):
            raise ParameterError("[[schedule]] set must be a table of parameter = value")
        Params().replace(**e["set"])  # validates names and values
        out["set"] = dict(e["set"])
    for key in ("pick", "unpick"):
        if key in e:
            ids = e[key]
            # (from Python: a tuple or an array of ids, numpy ids, as pick() takes them)
            ids = ids.tolist() if isinstance(ids, np.ndarray) else ids
            if not isinstance(ids, (list, tuple)) or not all(is_whole(i) for i in ids):
                raise ParameterError(f"[[schedule]] {key} must be a list of vertex ids")
            out[key] = [int(i) for i in ids]
    return out


def _plain_event(e: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {"step": int(e["step"])}
    if "set" in e:
        out["set"] = {
            k: (list(v) if isinstance(v, tuple) else v)
            for k, v in e["set"].items()
            if v is not None and not (isinstance(v, float) and math.isnan(v))
        }
    for key in ("pick", "unpick"):
        if key in e:
            out[key] = [int(i) for i in e[key]]
    return out


def _file_sha256(path: Path) -> str:
    """SHA-256 of a file's bytes, as 64 lowercase hex digits."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (:func:`cabbage.atomic.atomic_write_text`)."""
    atomic_write_text(path, text)
