"""The simulation's parameters: one validated, frozen object.

Every field has a meaning, a unit, a default (the paper's value where it gives one) and the range
the engine handles.  Lengths are in units of the rest edge length ``L0`` (SPEC section 0), so the
same values behave the same on a mesh of any size.  :meth:`Params.validate` refuses a value
outside its range with a :class:`~cabbage.errors.ParameterError` naming the field and range.
"""

from __future__ import annotations

import dataclasses
import decimal
import functools
import math
import textwrap
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from cabbage.errors import ParameterError

SOURCE_MODES = ("boundary", "picked", "both")

#: The growth methods (the paper's two): ``shell`` -- Cabbage-Shell, stretch and bending forces
#: (SPEC section 1); ``collision`` -- Cabbage-Collision, vertex-vertex repulsion within ``L0``
#: drives the growth instead (SPEC section 2).
METHODS = ("shell", "collision")

#: The fields only one method uses; every other field applies to both (growth factors, splits,
#: external forces, integration, smoothing, corrective collision, remeshing, guards).  An app
#: hides or disables the sliders of the fields the chosen method does not use
#: (:func:`method_fields`, :func:`unused_fields`).
METHOD_FIELDS: dict[str, tuple[str, ...]] = {
    "shell": ("stretch_stiffness", "bending_stiffness", "bending_stiffness_end",
              "bending_ramp_steps"),
    "collision": ("growth_collision_stiffness", "growth_collision_threshold"),
}


class FieldSpec(NamedTuple):
    """How one parameter is shown and checked."""

    default: Any
    low: float | None
    high: float | None
    unit: str
    doc: str
    #: the range the paper explores / a slider should offer (within ``low``..``high``)
    typical: tuple[float, float] | None = None


def _f(default: Any, low: float | None, high: float | None, unit: str, doc: str,
       typical: tuple[float, float] | None = None) -> Any:
    return field(default=default, metadata={"spec": FieldSpec(default, low, high, unit, doc,
                                                              typical)})


#: Largest bending_stiffness * dt the explicit step takes (SPEC pitfalls).  It is the bound
#: past which the step always explodes, not a guarantee below it: close to it, a tight fold can
#: still grow an exploding edge, which the stability guards then report.
BENDING_DT_LIMIT = 5e-3


@dataclass(frozen=True)
class Params:
    """Parameters of a growth run, either method (all lengths in units of L0)."""

    # growth factors (SPEC 1.2)
    cutoff: float = _f(0.5, 0.01, 0.99, "", "cutoff p of the growth curve: where g crosses the "
                       "identity; larger confines growth closer to the sources", (0.1, 0.9))
    steepness: float = _f(0.5, 0.0, 0.95, "", "steepness s of the growth curve: 0 gives g = x, "
                          "towards 1 a step at the cutoff", (0.0, 0.9))
    sources: str = _f("boundary", None, None, "", "growth sources: 'boundary' (every boundary "
                      "vertex, re-assigned each step), 'picked', or 'both'")
    geodesic_refresh: int = _f(10, 1, 1000, "steps", "recompute geodesic distances at least "
                               "every N steps (1 = every step); in between, growth factors are "
                               "carried through splits by interpolation", (1, 20))
    geodesic_refresh_vertices: int = _f(500, 0, 10_000_000, "vertices", "on large meshes "
                                        "lengthen the refresh interval to one step per this "
                                        "many vertices (0 = off), so that geodesics do not "
                                        "dominate the step", (0, 5000))
    geodesic_growth_tol: float = _f(0.3, 0.0, 10.0, "", "also recompute when the vertex count "
                                    "grew by more than this fraction since the last solve")
    # splits (SPEC 1.3)
    k_split: float = _f(1.0, 0.5, 4.0, "L0", "split factor k: split when length > k L0 / "
                        "(1 + mean g); larger delays buckling", (1.0, 2.0))
    # growth method (SPEC 1 or 2)
    method: str = _f("shell", None, None, "", "growth method: 'shell' (Cabbage-Shell: stretch "
                     "and bending forces expand the surface) or 'collision' (Cabbage-Collision: "
                     "vertex-vertex repulsion within L0 replaces them)")
    # forces of Cabbage-Shell (SPEC 1.4)
    stretch_stiffness: float = _f(2.0, 0.0, 8.0, "1/time", "Hooke stiffness of every edge",
                                  (0.5, 4.0))
    bending_stiffness: float = _f(0.01, 0.0, 0.2, "L0^2/time", "Discrete Shells bending "
                                  "coefficient; larger delays buckling, smaller crumples",
                                  (0.005, 0.03))
    bending_stiffness_end: float | None = _f(None, 0.0, 0.2, "L0^2/time", "if set, bending "
                                             "stiffness ramps linearly to this value over "
                                             "bending_ramp_steps (a low start buckles sooner)")
    bending_ramp_steps: int = _f(200, 1, 1_000_000, "steps", "length of the bending ramp")
    # growth-driving collision of Cabbage-Collision (SPEC 2)
    growth_collision_stiffness: float = _f(2.0, 0.0, 8.0, "1/time", "collision method: "
                                           "stiffness k of the repulsion k (L0 - distance) "
                                           "that pushes a vertex away from every vertex "
                                           "closer than L0, one-ring and beyond; k dt <= 0.1",
                                           (0.5, 4.0))
    growth_collision_threshold: float = _f(0.1, 0.0, 0.99, "", "collision method: only "
                                           "vertices whose growth factor is above this feel "
                                           "the repulsion; the paper tunes it as low as 0.1",
                                           (0.0, 0.5))
    # external forces, both methods (SPEC 1.4)
    gravity: float = _f(0.0, 0.0, 2.0, "L0/time^2", "gravity strength, scaled by 1 - g",
                        (0.0, 0.5))
    gravity_direction: tuple[float, float, float] = _f((0.0, 0.0, -1.0), None, None, "",
                                                       "gravity direction (normalised)")
    torque: float = _f(0.0, 0.0, 2.0, "L0/time^2", "strength of the rotational force about the "
                       "torque axis, scaled by g", (0.0, 0.5))
    torque_axis: tuple[float, float, float] = _f((0.0, 0.0, 1.0), None, None, "",
                                                 "torque axis direction")
    torque_center: tuple[float, float, float] = _f((0.0, 0.0, 0.0), None, None, "L0",
                                                   "a point on the torque axis")
    # integration (SPEC 1.5)
    dt: float = _f(0.01, 1e-5, 0.05, "time", "explicit Euler time step; with "
                   "bending_stiffness * dt at most 0.005 (explicit integration explodes "
                   "beyond); collision is clean up to about 0.02", (0.002, 0.02))
    # smoothing (SPEC 1.6)
    alpha: float = _f(0.75, 0.0, 1.0, "", "ODT smoothing strength of interior vertices",
                      (0.25, 1.0))
    boundary_smoothing: float = _f(0.05, 0.0, 0.5, "", "boundary smoothing coefficient",
                                   (0.0, 0.2))
    # corrective collision (SPEC 1.7)
    collision: bool = _f(True, None, None, "", "corrective collision on/off")
    collision_stiffness: float = _f(0.5, 0.1, 1.0, "L0", "collision response k", (0.1, 1.0))
    rn_factor: float = _f(0.25, 0.05, 1.0, "L0", "normal radius of the collision ellipsoids",
                          (0.1, 0.5))
    rt_factor: float = _f(0.9, 0.3, 1.5, "", "tangent radius / median incident edge length",
                          (0.5, 1.5))
    shell_thickness: float | None = _f(None, None, None, "mesh units", "thickness of the "
                                       "shell the form is grown for, in the output mesh's "
                                       "length unit (not L0); the collision's normal radius "
                                       "grows to keep the sheets that far apart (at least "
                                       "2.5 x thickness / L0; at most 0.12 L0 thick) and "
                                       "cabbage cad uses it as its thickness; unset = off")
    rim_spheres: bool = _f(True, None, None, "", "boundary vertices collide as spheres of "
                           "radius max(rn, rt) instead of thin ellipsoids, so rim flaps that "
                           "meet edge-on are held apart (false: rn on every vertex)")
    # remeshing (SPEC 1.8)
    k_collapse: float = _f(0.2, 0.0, 0.3, "L0", "collapse edges shorter than this", (0.1, 0.3))
    fold_limit: float = _f(2.6, 1.0, 3.1416, "rad", "a hinge may not fold past this dihedral "
                           "angle within a step (its motion is undone); pi = off")
    flip_fold_cos: float = _f(0.0, -1.0, 1.0, "", "refuse flips whose new faces meet at a "
                              "dihedral angle with cosine below this (no folding flips)")
    # symmetry breaking
    seed: int = _f(0, 0, 2**63 - 1, "", "seed of the initial out-of-plane jitter (the same seed "
                   "and scene give the same mesh, bit for bit)")
    jitter: float = _f(0.01, 0.0, 0.2, "L0", "amplitude of a random displacement along the "
                       "vertex normals applied once at the start: a perfectly flat sheet has no "
                       "reason to buckle out of its plane")
    # guards and monitoring
    max_edge: float = _f(8.0, 2.0, 1000.0, "L0", "an edge longer than this is an explosion")
    min_face_quality: float = _f(1e-4, 0.0, 0.1, "", "a face of quality (2r/R) below this is "
                                 "degenerate (growth makes faces of 0.2-0.3 in passing)")
    monitor_interval: int = _f(0, 0, 1_000_000, "steps", "check self-intersection every N steps "
                               "and record the first step it happens (0 = off)")
    crossing_guard: bool = _f(True, None, None, "", "never accept a state with crossing "
                              "faces: every step is checked exactly (cheap local certificates, "
                              "exact tests where they cannot decide) and a step that made faces "
                              "cross is grown again with their vertices held back (false: no "
                              "check, for the speed/accuracy study)")
    crossing_guard_rounds: int = _f(8, 1, 100, "", "how many times the crossing guard may grow "
                                    "a step again, holding back more vertices each time, before "
                                    "it holds back every vertex for that step")
    strict: bool = _f(False, None, None, "", "check self-intersection every step exactly and "
                      "retry a step that made faces cross with a smaller time step")
    strict_retries: int = _f(4, 0, 20, "", "how many times strict mode halves dt before giving "
                             "up on a step")

    def __post_init__(self) -> None:
        # numpy scalars (a seed from np.arange, a value read from an array) as Python ones
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if type(value).__module__ == "numpy" and getattr(value, "ndim", None) == 0:
                value = value.item()
                object.__setattr__(self, f.name, value)
            default = f.metadata["spec"].default
            if (isinstance(default, int) and not isinstance(default, bool)
                    and isinstance(value, float) and value.is_integer()):
                object.__setattr__(self, f.name, int(value))  # seed=3.0 as seed=3, as --set does
            elif f.name.endswith(("_direction", "_axis", "_center")) and not isinstance(
                    value, (str, bytes)):
                try:  # a vector given as an array or with numpy entries: a tuple of floats
                    object.__setattr__(self, f.name, tuple(float(x) for x in value))
                except (TypeError, ValueError):
                    pass  # (validate names what is wrong)
        self.validate()

    @classmethod
    def unchecked(cls, **values: Any) -> Params:
        """Parameters WITHOUT validation -- for tests that force an instability on purpose."""
        obj = object.__new__(cls)
        for f in dataclasses.fields(cls):
            object.__setattr__(obj, f.name, values.pop(f.name, f.default))
        if values:
            raise ParameterError(f"unknown parameter {sorted(values)[0]!r}")
        return obj

    # ------------------------------------------------------------------ specs and validation
    @classmethod
    def field_specs(cls) -> dict[str, FieldSpec]:
        """Every field's :class:`FieldSpec` (default, range, unit, meaning)."""
        return {f.name: f.metadata["spec"] for f in dataclasses.fields(cls)}

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """All field names."""
        return tuple(f.name for f in dataclasses.fields(cls))

    def validate(self) -> Params:
        """Return ``self`` when every field is in range, else raise :class:`ParameterError`."""
        for name, spec in self.field_specs().items():
            value = getattr(self, name)
            if name in ("sources", "method"):
                allowed = SOURCE_MODES if name == "sources" else METHODS
                if value not in allowed:
                    raise ParameterError(
                        f"{name} must be one of {', '.join(allowed)}, got {value!r}"
                    )
                continue
            if name.endswith(("_direction", "_axis", "_center")):
                try:
                    vec = tuple(float(x) for x in value)
                except (TypeError, ValueError):
                    raise ParameterError(f"{name} must be three numbers, got {value!r}") from None
                if len(vec) != 3 or not all(math.isfinite(x) for x in vec):
                    raise ParameterError(f"{name} must be three finite numbers, got {value!r}")
                if not name.endswith("_center") and math.hypot(*vec) == 0.0:
                    raise ParameterError(f"{name} must not be the zero vector")
                continue
            if value is None and spec.default is None:
                continue
            if isinstance(spec.default, bool):
                if not isinstance(value, bool):
                    raise ParameterError(f"{name} must be true or false, got {value!r}")
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParameterError(f"{name} must be a number {allowed_values(name)}, "
                                     f"got {value!r}")
            if not math.isfinite(value):
                raise ParameterError(f"{name} must be a finite number {allowed_values(name)}, "
                                     f"got {value}")
            if isinstance(spec.default, int) and int(value) != value:
                raise ParameterError(f"{name} must be a whole number {allowed_values(name)}, "
                                     f"got {value}")
            if (spec.low is not None and value < spec.low) or (
                spec.high is not None and value > spec.high
            ):
                raise ParameterError(
                    f"{name} = {value} is outside the allowed range {_range_text(spec)}"
                )
        if self.shell_thickness is not None and not self.shell_thickness > 0.0:
            raise ParameterError(
                f"shell_thickness must be a positive length (or unset), got {self.shell_thickness}"
            )
        # coupled limits: explicit Euler stability of the forces the method uses (SPEC pitfalls)
        if self.method == "collision":
            kc = self.growth_collision_stiffness * self.dt
            if kc > 0.1:
                raise ParameterError(
                    f"growth_collision_stiffness * dt = {kc:.3g} exceeds 0.1: explicit "
                    "integration would explode; lower dt or growth_collision_stiffness"
                )
            return self
        if self.stretch_stiffness * self.dt > 0.1:
            raise ParameterError(
                f"stretch_stiffness * dt = {self.stretch_stiffness * self.dt:.3g} exceeds 0.1: "
                "explicit integration would explode; lower dt or stretch_stiffness"
            )
        for name in ("bending_stiffness", "bending_stiffness_end"):
            kb = getattr(self, name)
            # (a relative allowance for rounding: 0.1 * 0.05 is 0.005000000000000001)
            if kb is not None and kb * self.dt > BENDING_DT_LIMIT * (1.0 + 1e-9):
                raise ParameterError(
                    f"{name} * dt = {kb * self.dt:.3g} exceeds {BENDING_DT_LIMIT}: explicit "
                    f"integration would explode; lower dt or {name}"
                )
        return self

    def unused_fields(self) -> tuple[str, ...]:
        """The fields the chosen ``method`` ignores (see :func:`unused_fields`)."""
        return unused_fields(self.method)

    def replace(self, **changes: Any) -> Params:
        """A validated copy with ``changes`` applied; unknown names are refused."""
        unknown = sorted(set(changes) - set(self.names()))
        if unknown:
            raise ParameterError(unknown_parameter(unknown[0]))
        coerced = {k: coerce(k, v) for k, v in changes.items()}
        return dataclasses.replace(self, **coerced)

    def bending_at(self, step: int) -> float:
        """Bending stiffness in effect at ``step`` (the optional linear ramp)."""
        if self.bending_stiffness_end is None:
            return self.bending_stiffness
        t = min(max(step / self.bending_ramp_steps, 0.0), 1.0)
        return self.bending_stiffness + t * (self.bending_stiffness_end - self.bending_stiffness)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (tuples as lists; ``None`` fields omitted) for TOML and JSON."""
        out: dict[str, Any] = {}
        for name in self.names():
            v = getattr(self, name)
            if v is None:
                continue
            out[name] = list(v) if isinstance(v, tuple) else v
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Params:
        """Validated parameters from a dict (e.g. a scene file's ``[params]`` table)."""
        return cls().replace(**d)


#: Recommended parameter sets (overrides of :class:`Params`), from the measurements in
#: docs/tradeoff.md.  ``preview``: for exploring parameters interactively -- the same growth
#: dynamics (dt unchanged) with geodesics refreshed rarely and no self-intersection
#: monitoring, about 1.5 times faster per step.  ``final``: geodesics refreshed twice as often
#: as the default (carrying error below the heat method's own error) and strict mode, so that
#: no state with crossing faces is ever accepted (a step that cannot avoid one stops the run
#: with SimulationError); about twice the cost of the default.
PRESETS: dict[str, dict[str, Any]] = {
    "preview": {"geodesic_refresh": 50, "geodesic_growth_tol": 1.0, "monitor_interval": 0},
    "final": {"geodesic_refresh": 5, "strict": True},
}


def preset(name: str) -> dict[str, Any]:
    """The overrides of preset ``name`` (a copy); ParameterError naming the allowed ones."""
    if name not in PRESETS:
        raise ParameterError(f"unknown preset {name!r}; allowed: {', '.join(PRESETS)}")
    return dict(PRESETS[name])


def _check_method(method: str) -> str:
    if method not in METHODS:
        raise ParameterError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    return method


def method_fields(method: str) -> tuple[str, ...]:
    """Every :class:`Params` field growth with ``method`` uses, in field order.

    All fields except those :data:`METHOD_FIELDS` assigns to the other methods; ``method``
    itself is included.  ParameterError for an unknown method.
    """
    unused = set(unused_fields(method))
    return tuple(name for name in Params.names() if name not in unused)


def unused_fields(method: str) -> tuple[str, ...]:
    """The :class:`Params` fields growth with ``method`` ignores (the other methods' own).

    An app hides or disables their sliders; changing them while ``method`` is in effect
    changes nothing until the method is switched.  ParameterError for an unknown method.
    """
    _check_method(method)
    return tuple(name for other, names in METHOD_FIELDS.items() if other != method
                 for name in names)


def allowed_values(name: str) -> str:
    """The values field ``name`` takes, as words for a message: ``in [0.0, 1.0] L0``."""
    spec = Params.field_specs()[name]
    if spec.low is None and spec.high is None:
        return (f"(a positive length in {spec.unit or 'mesh units'}, or none)"
                if spec.default is None else "")
    return f"in {_range_text(spec)}" + (" or none" if spec.default is None else "")


def _range_text(spec: FieldSpec) -> str:
    """``[low, high] unit`` of a field with a range."""
    unit = f" {spec.unit}" if spec.unit else ""
    low = "-inf" if spec.low is None else spec.low
    high = "inf" if spec.high is None else spec.high
    return f"[{low}, {high}]{unit}"


def _fields_doc() -> str:
    """The "Attributes" section of :class:`Params`' docstring, from the field specs (so that
    ``help(Params)`` gives every field's default, range, unit and meaning)."""
    lines = ["", "", "    Attributes", "    ----------"]
    for name, spec in Params.field_specs().items():
        allowed = (", ".join(SOURCE_MODES) if name == "sources" else
                   ", ".join(METHODS) if name == "method" else
                   "true or false" if isinstance(spec.default, bool) else
                   "three numbers" if isinstance(spec.default, tuple) else
                   allowed_values(name).removeprefix("in ").strip("()"))
        lines.append(f"    {name} : default {spec.default!r}" + (f"; {allowed}" if allowed else ""))
        lines.append(textwrap.fill(f"{spec.doc[:1].upper()}{spec.doc[1:]}.", width=92,
                                   initial_indent=" " * 8, subsequent_indent=" " * 8))
    return "\n".join(lines)


def unknown_parameter(name: str, where: str = "") -> str:
    """``unknown parameter 'bending_stifness'[ where] (did you mean 'bending_stiffness'?);
    allowed: ...``: the message for a name no field has, with the close ones first."""
    import difflib

    close = difflib.get_close_matches(str(name), Params.names(), n=2, cutoff=0.75)
    hint = (f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else "")
    return (f"unknown parameter {name!r}{where}{hint}; allowed: "
            f"{', '.join(Params.names())}")


def is_whole(value: Any) -> bool:
    """A Python or numpy number, not a bool, with a whole value: 3, np.int64(3), 3.0; not 2.5,
    nan or inf (vertex ids, steps and limits given from Python)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(
            value, (int, float, np.integer, np.floating)):
        return False
    return isinstance(value, (int, np.integer)) or (math.isfinite(value) and int(value) == value)


def coerce(name: str, value: Any) -> Any:
    """Convert a value (possibly a command-line string) to the type of field ``name``."""
    spec = Params.field_specs().get(name)
    if spec is None:
        raise ParameterError(unknown_parameter(name))
    d = spec.default
    if isinstance(value, str):
        text = value.strip()
        if name in ("sources", "method"):
            return text
        if isinstance(d, bool):
            low = text.lower()
            if low in ("1", "true", "yes", "on"):
                return True
            if low in ("0", "false", "no", "off"):
                return False
            raise ParameterError(f"{name} must be true or false, got {value!r}")
        if isinstance(d, tuple):
            parts = [p for p in text.replace(",", " ").split() if p]
            try:
                return tuple(float(p) for p in parts)
            except ValueError:
                raise ParameterError(f"{name} must be three numbers like 0,0,1") from None
        if text.lower() == "none" and d is None:
            return None
        whole = isinstance(d, int) and not isinstance(d, bool)
        if whole:
            try:
                return int(text)  # exact, however large (a float would round above 2**53)
            except ValueError:
                pass
        try:
            num = float(text)
        except ValueError:
            kind = "a whole number" if whole else "a number"
            raise ParameterError(
                f"{name} must be {kind} {allowed_values(name)}, got {value!r}"
            ) from None
        if whole:
            if not num.is_integer():
                raise ParameterError(f"{name} must be a whole number {allowed_values(name)}, "
                                     f"got {value!r}")
            exact = decimal.Decimal(text.replace("_", ""))  # "9007199254740993.0" exactly
            return int(exact) if exact == exact.to_integral_value() else int(num)
        return num
    if isinstance(d, tuple) and isinstance(value, list):
        return tuple(value)
    if isinstance(d, int) and not isinstance(d, bool) and isinstance(value, float):
        if value.is_integer():
            return int(value)
    if isinstance(d, float) and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


Params.__doc__ = (Params.__doc__ or "") + _fields_doc()


def _init_naming_unknown_fields(init: Any) -> Any:
    """``Params.__init__`` refusing an unknown name as ``replace`` does ("did you mean ...?"),
    where the generated one raised a bare ``TypeError``."""
    names = frozenset(f.name for f in dataclasses.fields(Params))

    @functools.wraps(init)
    def checked(self: Params, *args: Any, **kwargs: Any) -> None:
        unknown = sorted(set(kwargs) - names)
        if unknown:
            raise ParameterError(unknown_parameter(unknown[0]))
        init(self, *args, **kwargs)

    return checked


Params.__init__ = _init_naming_unknown_fields(Params.__init__)  # type: ignore[method-assign]
